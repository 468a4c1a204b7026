//! rosbag2 bags: a folder holding `metadata.yaml` and its storage files, and the sqlite3
//! storage that ROS 2 Humble's `ros2 bag record` writes by default (MCAP became the default
//! only in Iron).
//!
//! # Layout
//!
//! A bag folder holds `metadata.yaml` and one or more storage files: `NAME_0.db3`,
//! `NAME_1.db3`, … for sqlite3 (a split bag, one recording), `NAME_0.mcap`, … for MCAP. The
//! files are read in the order of `metadata.yaml`'s `relative_file_paths`; without it, in
//! the order of their trailing number. A lone `.db3` file is a bag by itself.
//!
//! Each `.db3` has a `topics` table (`id`, `name`, `type`, `serialization_format`) and a
//! `messages` table (`id`, `topic_id`, `timestamp` = receive time in ns, `data` = the CDR
//! bytes, exactly what an MCAP message of the same bag would hold). Messages are read in
//! `id` order, which is the order the recorder wrote them: the analogue of an MCAP file's
//! order. Topic ids are per file, so each file's table is read on its own.
//!
//! # Failure modes
//!
//! Every error names the folder or file: a folder without `metadata.yaml` and without
//! storage files; a compressed bag (`compression_format` set: decompress it first with
//! `ros2 bag decompress`); a storage file listed but missing; a file that is not SQLite or
//! lacks rosbag2's tables.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};

use rusqlite::{Connection, OpenFlags};

use crate::{Error, Result};

/// The first 16 bytes of every SQLite 3 database file.
pub const SQLITE_MAGIC: &[u8; 16] = b"SQLite format 3\0";

/// What a path given as a bag turned out to be.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BagPath {
    /// One MCAP file.
    Mcap(PathBuf),
    /// sqlite3 storage: the `.db3` files of one recording, in order.
    Sqlite {
        /// The folder (or the lone `.db3` file) the user named.
        bag: PathBuf,
        /// The storage files, in recording order.
        files: Vec<PathBuf>,
    },
}

impl BagPath {
    /// Whether this is sqlite3 storage.
    pub fn is_sqlite(&self) -> bool {
        matches!(self, BagPath::Sqlite { .. })
    }
}

fn starts_with_sqlite_magic(path: &Path) -> bool {
    let mut head = [0u8; 16];
    File::open(path)
        .and_then(|mut f| f.read_exact(&mut head))
        .is_ok()
        && &head == SQLITE_MAGIC
}

/// Whether `dir` is a rosbag2 bag folder (holds `metadata.yaml`, or `.db3` files).
pub fn is_bag_folder(dir: &Path) -> bool {
    if dir.join("metadata.yaml").is_file() {
        return true;
    }
    std::fs::read_dir(dir).is_ok_and(|rd| {
        rd.flatten().any(|e| {
            e.path()
                .extension()
                .is_some_and(|x| x.eq_ignore_ascii_case("db3"))
        })
    })
}

/// Resolve a path given as a bag: a folder (rosbag2 layout), a `.db3` file (by its SQLite
/// magic, whatever its name), or anything else, taken as MCAP (the MCAP reader then says
/// why it is not one).
pub fn resolve(path: &Path) -> Result<BagPath> {
    if path.is_dir() {
        return resolve_folder(path);
    }
    if starts_with_sqlite_magic(path) {
        return Ok(BagPath::Sqlite {
            bag: path.to_path_buf(),
            files: vec![path.to_path_buf()],
        });
    }
    Ok(BagPath::Mcap(path.to_path_buf()))
}

/// `metadata.yaml`'s `storage_identifier`, `compression_format` and `relative_file_paths`,
/// read line by line (the file is machine-written, two-space YAML; no YAML parser needed
/// for three keys).
#[derive(Debug, Default)]
struct Metadata {
    storage: Option<String>,
    compression: Option<String>,
    files: Vec<String>,
}

fn unquote(v: &str) -> String {
    v.trim().trim_matches(|c| c == '\'' || c == '"').to_string()
}

fn read_metadata(path: &Path) -> Result<Metadata> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut m = Metadata::default();
    let mut in_files = false;
    for line in text.lines() {
        let t = line.trim_start();
        let indent = line.len() - t.len();
        if in_files {
            if let Some(item) = t.strip_prefix("- ") {
                m.files.push(unquote(item));
                continue;
            }
            in_files = false;
        }
        // the keys sit one level under rosbag2_bagfile_information
        if indent != 2 {
            continue;
        }
        if let Some(v) = t.strip_prefix("storage_identifier:") {
            m.storage = Some(unquote(v));
        } else if let Some(v) = t.strip_prefix("compression_format:") {
            m.compression = Some(unquote(v));
        } else if let Some(v) = t.strip_prefix("relative_file_paths:") {
            in_files = v.trim().is_empty();
            if let Some(list) = v.trim().strip_prefix('[') {
                m.files = list
                    .trim_end_matches(']')
                    .split(',')
                    .map(unquote)
                    .filter(|s| !s.is_empty())
                    .collect();
            }
        }
    }
    Ok(m)
}

/// The trailing `_N` of a storage file's stem, for ordering split files without metadata.
fn split_index(p: &Path) -> u64 {
    p.file_stem()
        .and_then(|s| s.to_str())
        .and_then(|s| s.rsplit('_').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or(0)
}

fn resolve_folder(dir: &Path) -> Result<BagPath> {
    let meta_path = dir.join("metadata.yaml");
    let meta = if meta_path.is_file() {
        Some(read_metadata(&meta_path)?)
    } else {
        None
    };
    if let Some(c) = meta.as_ref().and_then(|m| m.compression.as_deref())
        && !c.is_empty()
    {
        return Err(Error::bag(
            dir,
            format!(
                "the bag's files are compressed ({c}); decompress it first with `ros2 bag decompress`"
            ),
        ));
    }
    let listed: Vec<PathBuf> = meta
        .as_ref()
        .map(|m| m.files.iter().map(|f| dir.join(f)).collect())
        .unwrap_or_default();
    let files = if listed.is_empty() {
        let mut found: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(|e| Error::io(dir, e))?
            .flatten()
            .map(|e| e.path())
            .filter(|p| {
                p.is_file()
                    && p.extension().is_some_and(|x| {
                        x.eq_ignore_ascii_case("db3") || x.eq_ignore_ascii_case("mcap")
                    })
            })
            .collect();
        found.sort_by_key(|p| (split_index(p), p.clone()));
        found
    } else {
        listed
    };
    if files.is_empty() {
        return Err(Error::bag(
            dir,
            "is a directory without a bag in it (no metadata.yaml listing storage files, no *.db3 or *.mcap)",
        ));
    }
    for f in &files {
        if !f.is_file() {
            return Err(Error::bag(
                dir,
                format!(
                    "metadata.yaml lists {}, which is missing",
                    f.file_name().unwrap_or_default().to_string_lossy()
                ),
            ));
        }
    }
    let sqlite: Vec<bool> = files.iter().map(|f| starts_with_sqlite_magic(f)).collect();
    if sqlite.iter().all(|&s| s) {
        return Ok(BagPath::Sqlite {
            bag: dir.to_path_buf(),
            files,
        });
    }
    if sqlite.iter().any(|&s| s) {
        return Err(Error::bag(
            dir,
            "the folder mixes sqlite3 and other storage files; a bag has one storage",
        ));
    }
    match files.as_slice() {
        [one] => Ok(BagPath::Mcap(one.clone())),
        _ => Err(Error::bag(
            dir,
            format!(
                "a split MCAP bag ({} files): give its files one at a time",
                files.len()
            ),
        )),
    }
}

/// One topic of a sqlite3 storage file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topic {
    /// Topic name.
    pub name: String,
    /// Message type (`sensor_msgs/msg/Image`).
    pub type_name: String,
    /// Serialization format (`cdr`).
    pub serialization: String,
}

/// One message as the storage holds it.
#[derive(Debug)]
pub struct Message<'a> {
    /// The topic.
    pub topic: &'a Topic,
    /// Receive time, ns since the epoch (rosbag2's `timestamp`, MCAP's log time).
    pub timestamp: i64,
    /// The serialized message.
    pub data: &'a [u8],
}

/// An open sqlite3 bag: its storage files, read only.
pub struct SqliteBag {
    /// The folder or file the user named (errors name it).
    pub path: PathBuf,
    files: Vec<(PathBuf, Connection, HashMap<i64, Topic>)>,
}

fn sql_err(path: &Path, e: rusqlite::Error) -> Error {
    Error::bag(path, format!("not a readable rosbag2 sqlite3 file: {e}"))
}

impl SqliteBag {
    /// Open the storage files of `bag` (named in errors), read only.
    pub fn open(bag: &Path, files: &[PathBuf]) -> Result<Self> {
        let mut open = Vec::with_capacity(files.len());
        for f in files {
            let conn = Connection::open_with_flags(
                f,
                OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
            )
            .map_err(|e| sql_err(f, e))?;
            let topics = read_topics(f, &conn)?;
            open.push((f.clone(), conn, topics));
        }
        Ok(SqliteBag {
            path: bag.to_path_buf(),
            files: open,
        })
    }

    /// Total size of the storage files, bytes.
    pub fn size_bytes(&self) -> u64 {
        self.files
            .iter()
            .map(|(p, ..)| std::fs::metadata(p).map_or(0, |m| m.len()))
            .sum()
    }

    /// The storage files' names, in order.
    pub fn file_names(&self) -> Vec<String> {
        self.files
            .iter()
            .map(|(p, ..)| {
                p.file_name()
                    .unwrap_or_default()
                    .to_string_lossy()
                    .into_owned()
            })
            .collect()
    }

    /// Every topic of every file (by name) with its message count.
    pub fn topics(&self) -> Result<BTreeMap<String, (Topic, u64)>> {
        let mut out: BTreeMap<String, (Topic, u64)> = BTreeMap::new();
        for (path, conn, topics) in &self.files {
            for t in topics.values() {
                out.entry(t.name.clone()).or_insert_with(|| (t.clone(), 0));
            }
            let mut st = conn
                .prepare("SELECT topic_id, COUNT(*) FROM messages GROUP BY topic_id")
                .map_err(|e| sql_err(path, e))?;
            let rows = st
                .query_map([], |r| Ok((r.get::<_, i64>(0)?, r.get::<_, i64>(1)?)))
                .map_err(|e| sql_err(path, e))?;
            for row in rows {
                let (id, n) = row.map_err(|e| sql_err(path, e))?;
                if let Some(t) = topics.get(&id) {
                    out.entry(t.name.clone())
                        .or_insert_with(|| (t.clone(), 0))
                        .1 += n as u64;
                }
            }
        }
        Ok(out)
    }

    /// The `ros2msg` definition of `type_name` when the bag stores one (rosbag2 from Iron
    /// on has a `message_definitions` table; Humble's bags have none).
    pub fn message_definition(&self, type_name: &str) -> Option<(String, String)> {
        for (_, conn, _) in &self.files {
            let r = conn.query_row(
                "SELECT encoding, encoded_message_definition FROM message_definitions WHERE topic_type = ?1",
                [type_name],
                |r| Ok((r.get::<_, String>(0)?, r.get::<_, String>(1)?)),
            );
            if let Ok(d) = r {
                return Some(d);
            }
        }
        None
    }

    /// Stream the messages of the topics `only` lets through (all when `None`), file by
    /// file, each in recording (`id`) order.
    pub fn for_each(
        &self,
        only: Option<&dyn Fn(&str) -> bool>,
        mut f: impl FnMut(Message) -> Result<()>,
    ) -> Result<()> {
        for (path, conn, topics) in &self.files {
            let ids: Vec<i64> = topics
                .iter()
                .filter(|(_, t)| only.is_none_or(|k| k(&t.name)))
                .map(|(id, _)| *id)
                .collect();
            if ids.is_empty() {
                continue;
            }
            let sql = if only.is_some() {
                let list: Vec<String> = ids.iter().map(|i| i.to_string()).collect();
                format!(
                    "SELECT topic_id, timestamp, data FROM messages WHERE topic_id IN ({}) ORDER BY id",
                    list.join(",")
                )
            } else {
                "SELECT topic_id, timestamp, data FROM messages ORDER BY id".to_string()
            };
            let mut st = conn.prepare(&sql).map_err(|e| sql_err(path, e))?;
            let mut rows = st.query([]).map_err(|e| sql_err(path, e))?;
            while let Some(row) = rows.next().map_err(|e| sql_err(path, e))? {
                let id: i64 = row.get(0).map_err(|e| sql_err(path, e))?;
                let timestamp: i64 = row.get(1).map_err(|e| sql_err(path, e))?;
                let data = row
                    .get_ref(2)
                    .map_err(|e| sql_err(path, e))?
                    .as_blob()
                    .map_err(|e| Error::bag(path, format!("message data is not a blob: {e}")))?;
                let Some(topic) = topics.get(&id) else {
                    return Err(Error::bag(
                        path,
                        format!("message on topic id {id}, which the topics table lacks"),
                    ));
                };
                f(Message {
                    topic,
                    timestamp,
                    data,
                })?;
            }
        }
        Ok(())
    }
}

fn read_topics(path: &Path, conn: &Connection) -> Result<HashMap<i64, Topic>> {
    let mut st = conn
        .prepare("SELECT id, name, type, serialization_format FROM topics")
        .map_err(|e| sql_err(path, e))?;
    let rows = st
        .query_map([], |r| {
            Ok((
                r.get::<_, i64>(0)?,
                Topic {
                    name: r.get(1)?,
                    type_name: r.get(2)?,
                    serialization: r.get(3)?,
                },
            ))
        })
        .map_err(|e| sql_err(path, e))?;
    rows.collect::<rusqlite::Result<_>>()
        .map_err(|e| sql_err(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metadata_lists_files_in_order_and_names_compression() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("metadata.yaml"),
            "rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: sqlite3\n  \
             relative_file_paths:\n  - b_0.db3\n  - b_1.db3\n  compression_format: ''\n  \
             topics_with_message_count:\n  - message_count: 3\n",
        )
        .unwrap();
        let m = read_metadata(&dir.path().join("metadata.yaml")).unwrap();
        assert_eq!(m.files, vec!["b_0.db3", "b_1.db3"]);
        assert_eq!(m.storage.as_deref(), Some("sqlite3"));
        assert_eq!(m.compression.as_deref(), Some(""));
        // listed but absent
        let e = resolve(dir.path()).unwrap_err().to_string();
        assert!(e.contains("lists b_0.db3, which is missing"), "{e}");
        let e = resolve(&dir.path().join("nothing")).unwrap();
        assert!(!e.is_sqlite());
    }

    #[test]
    fn split_files_sort_by_their_number_not_their_name() {
        let mut v = vec![
            PathBuf::from("r_10.db3"),
            PathBuf::from("r_2.db3"),
            PathBuf::from("r_0.db3"),
        ];
        v.sort_by_key(|p| (split_index(p), p.clone()));
        assert_eq!(
            v,
            vec![
                PathBuf::from("r_0.db3"),
                PathBuf::from("r_2.db3"),
                PathBuf::from("r_10.db3")
            ]
        );
    }
}
