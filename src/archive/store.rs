//! The content-addressed bag store: `bags/<sha256>.mcap`.
//!
//! # Method
//!
//! A bag is copied to `bags/tmp/<sha256>.<pid>.<nanos>.part` while its SHA-256 is computed
//! again (so a file that changed since it was first hashed is caught), fsynced, and renamed to
//! its final name only after the database transaction that records it has committed; then the
//! directory is fsynced. The writer holds an exclusive advisory lock on its `.part` file for
//! the copy's whole life, so a cleaner can tell a live copy (locked) from one left by a killed
//! process (lock released by the kernel); where `/proc` exists it also spares copies whose
//! writer (the pid in the name) still runs, which covers the instant between create and lock.
//!
//! # Failure modes
//!
//! - Killed while copying: an unlocked `.part` whose bag has no row; removed at next open.
//! - Killed between commit and rename: an unlocked, complete `.part` whose bag *has* a row and
//!   no final file; renamed into place at next open ([`clean_stale`]).

use std::fs::{self, File, OpenOptions};
use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

use crate::{Error, Result};

const BUF: usize = 1 << 20;

/// Lowercase hex of a digest.
fn hex(bytes: &[u8]) -> String {
    use std::fmt::Write as _;
    let mut s = String::with_capacity(bytes.len() * 2);
    for b in bytes {
        let _ = write!(s, "{b:02x}");
    }
    s
}

/// SHA-256 (hex) and size of a file, streamed in 1 MiB blocks.
pub fn sha256_file(path: &Path) -> Result<(String, u64)> {
    let mut f = File::open(path).map_err(|e| Error::io(path, e))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; BUF];
    let mut size = 0u64;
    loop {
        let n = f.read(&mut buf).map_err(|e| Error::io(path, e))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
        size += n as u64;
    }
    Ok((hex(&h.finalize()), size))
}

/// Whether `s` looks like a SHA-256 hex digest.
pub fn is_sha256(s: &str) -> bool {
    s.len() == 64
        && s.bytes()
            .all(|b| b.is_ascii_hexdigit() && !b.is_ascii_uppercase())
}

/// A bag copied into the store's temporary directory, not yet under its final name. Dropping
/// it without [`Staged::commit`] removes the copy.
#[derive(Debug)]
pub struct Staged {
    tmp: PathBuf,
    // Held open for the advisory lock.
    file: Option<File>,
}

/// Copy `src` into `tmp_dir`, checking that it still hashes to `sha256`.
pub fn stage(tmp_dir: &Path, src: &Path, sha256: &str) -> Result<Staged> {
    fs::create_dir_all(tmp_dir).map_err(|e| Error::io(tmp_dir, e))?;
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    let tmp = tmp_dir.join(format!("{sha256}.{}.{nanos}.part", std::process::id()));
    let mut out = OpenOptions::new()
        .read(true)
        .write(true)
        .create_new(true)
        .open(&tmp)
        .map_err(|e| Error::io(&tmp, e))?;
    // From here on, Drop removes the file.
    let mut staged = Staged { tmp, file: None };
    out.lock().map_err(|e| Error::io(&staged.tmp, e))?;
    let mut input = File::open(src).map_err(|e| Error::io(src, e))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; BUF];
    loop {
        let n = input.read(&mut buf).map_err(|e| Error::io(src, e))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
        out.write_all(&buf[..n])
            .map_err(|e| Error::io(&staged.tmp, e))?;
    }
    out.sync_all().map_err(|e| Error::io(&staged.tmp, e))?;
    staged.file = Some(out);
    let got = hex(&h.finalize());
    if got != sha256 {
        return Err(Error::bag(
            src,
            "the file changed while it was being ingested (its SHA-256 differs between two reads)",
        ));
    }
    Ok(staged)
}

impl Staged {
    /// Move the copy to `dest` (its final, content-addressed name) and make the rename durable.
    pub fn commit(mut self, dest: &Path) -> Result<()> {
        let renamed = fs::rename(&self.tmp, dest);
        self.file = None;
        // Called after the database commit: if the rename failed, keep the complete copy
        // for the next open to move into place (clean_stale) rather than deleting it.
        self.tmp = PathBuf::new();
        renamed.map_err(|e| Error::io(dest, e))?;
        if let Some(dir) = dest.parent() {
            sync_dir(dir)?;
        }
        Ok(())
    }
}

impl Drop for Staged {
    fn drop(&mut self) {
        if !self.tmp.as_os_str().is_empty() {
            let _ = fs::remove_file(&self.tmp);
        }
    }
}

/// fsync a directory so a rename in it survives a power cut.
pub fn sync_dir(dir: &Path) -> Result<()> {
    match File::open(dir).and_then(|d| d.sync_all()) {
        Ok(()) => Ok(()),
        // Some file systems refuse fsync on directories; the rename is still atomic there.
        Err(e) if e.kind() == io::ErrorKind::InvalidInput => Ok(()),
        Err(e) => Err(Error::io(dir, e)),
    }
}

/// Whether process `pid` runs, where the system says (`/proc`); `None` elsewhere.
fn pid_alive(pid: u32) -> Option<bool> {
    Path::new("/proc/self")
        .exists()
        .then(|| Path::new(&format!("/proc/{pid}")).exists())
}

/// What [`clean_stale`] did.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Cleaned {
    /// Copies of killed ingests whose bag was never committed: removed.
    pub removed: usize,
    /// Complete copies whose bag was committed but not yet renamed: moved into place.
    pub recovered: usize,
}

/// Remove (or finish) the temporary copies that killed processes left in `tmp_dir`.
/// `committed(sha)` says whether the database records that bag; `dest(sha)` is its final path.
pub fn clean_stale(
    tmp_dir: &Path,
    committed: impl Fn(&str) -> Result<bool>,
    dest: impl Fn(&str) -> PathBuf,
) -> Result<Cleaned> {
    let mut done = Cleaned::default();
    let entries = match fs::read_dir(tmp_dir) {
        Ok(e) => e,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(done),
        Err(e) => return Err(Error::io(tmp_dir, e)),
    };
    for entry in entries {
        let path = entry.map_err(|e| Error::io(tmp_dir, e))?.path();
        let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
            continue;
        };
        if !name.ends_with(".part") {
            continue;
        }
        let Ok(f) = OpenOptions::new().read(true).write(true).open(&path) else {
            continue; // vanished: its writer committed or cleaned it meanwhile
        };
        if f.try_lock().is_err() {
            continue; // a live ingest holds it
        }
        let mut parts = name.split('.');
        let sha = parts.next().unwrap_or("");
        // The writer locks its copy right after creating it; in that instant the lock is
        // free, so a copy whose writer is still alive is left alone too.
        let pid = parts.next().and_then(|p| p.parse::<u32>().ok());
        if pid.is_some_and(|p| p == std::process::id() || pid_alive(p) == Some(true)) {
            continue;
        }
        let final_path = dest(sha);
        if is_sha256(sha) && committed(sha)? && !final_path.exists() {
            f.sync_all().map_err(|e| Error::io(&path, e))?;
            fs::rename(&path, &final_path).map_err(|e| Error::io(&final_path, e))?;
            if let Some(d) = final_path.parent() {
                sync_dir(d)?;
            }
            done.recovered += 1;
        } else {
            fs::remove_file(&path).map_err(|e| Error::io(&path, e))?;
            done.removed += 1;
        }
    }
    Ok(done)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sha256_of_known_strings() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("abc");
        fs::write(&p, b"abc").unwrap();
        let (h, n) = sha256_file(&p).unwrap();
        assert_eq!(
            h,
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        assert_eq!(n, 3);
        fs::write(&p, b"").unwrap();
        assert_eq!(
            sha256_file(&p).unwrap().0,
            "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
        );
        assert!(is_sha256(&h));
        assert!(!is_sha256("abc"));
    }

    #[test]
    fn stage_commit_and_drop() {
        let d = tempfile::tempdir().unwrap();
        let src = d.path().join("x.mcap");
        let data: Vec<u8> = (0..3_000_000u32).map(|i| (i % 251) as u8).collect();
        fs::write(&src, &data).unwrap();
        let (sha, _) = sha256_file(&src).unwrap();
        let tmp = d.path().join("tmp");
        let dest = d.path().join(format!("{sha}.mcap"));
        let s = stage(&tmp, &src, &sha).unwrap();
        assert_eq!(fs::read_dir(&tmp).unwrap().count(), 1);
        s.commit(&dest).unwrap();
        assert_eq!(fs::read(&dest).unwrap(), data);
        assert_eq!(fs::read_dir(&tmp).unwrap().count(), 0);
        // Dropped without commit: gone.
        let s = stage(&tmp, &src, &sha).unwrap();
        drop(s);
        assert_eq!(fs::read_dir(&tmp).unwrap().count(), 0);
        // Wrong expected hash: refused, nothing left.
        let e = stage(&tmp, &src, &"0".repeat(64)).unwrap_err().to_string();
        assert!(e.contains("changed while"), "{e}");
        assert_eq!(fs::read_dir(&tmp).unwrap().count(), 0);
    }

    /// Above Linux's pid_max (2^22): no process has it.
    const DEAD: u32 = 4_194_305;

    #[test]
    fn clean_stale_keeps_live_removes_dead_and_recovers_committed() {
        let d = tempfile::tempdir().unwrap();
        let tmp = d.path().join("tmp");
        fs::create_dir_all(&tmp).unwrap();
        let (a, b) = ("a".repeat(64), "b".repeat(64));
        // A dead, uncommitted copy and a dead, committed one.
        fs::write(tmp.join(format!("{a}.{DEAD}.1.part")), b"partial").unwrap();
        fs::write(tmp.join(format!("{b}.{DEAD}.2.part")), b"complete").unwrap();
        // A live one (locked by this process through another handle).
        let src = d.path().join("live");
        fs::write(&src, b"live").unwrap();
        let (c, _) = sha256_file(&src).unwrap();
        let live = stage(&tmp, &src, &c).unwrap();
        let dest = |s: &str| d.path().join(format!("{s}.mcap"));
        let got = clean_stale(&tmp, |s| Ok(s == b), dest).unwrap();
        assert_eq!(
            got,
            Cleaned {
                removed: 1,
                recovered: 1
            }
        );
        assert_eq!(fs::read(dest(&b)).unwrap(), b"complete");
        assert!(!dest(&a).exists());
        assert_eq!(
            fs::read_dir(&tmp).unwrap().count(),
            1,
            "the live copy stays"
        );
        live.commit(&dest(&c)).unwrap();
        assert_eq!(fs::read(dest(&c)).unwrap(), b"live");
        // An unlocked copy whose writer still runs (here: pid 1, or ourselves) is spared.
        if pid_alive(1) == Some(true) {
            fs::write(tmp.join(format!("{a}.1.3.part")), b"just created").unwrap();
            let got = clean_stale(&tmp, |_| Ok(false), dest).unwrap();
            assert_eq!(got, Cleaned::default());
            assert_eq!(fs::read_dir(&tmp).unwrap().count(), 1);
        }
    }
}
