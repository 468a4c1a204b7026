//! The rosbag2 sqlite3 source: the same CDR messages as an MCAP bag, from `*.db3` files
//! ([`crate::bag::rosbag2`]). There is no chunk index, so the GNSS pass reads the GNSS
//! topic alone (one query) and random access is a scan that skips the pixels of the
//! frames not wanted.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use super::super::rosbag2::SqliteBag;
use super::prescan::FixCollector;
use super::{BagStats, Chan, Msg, Prescan, ReadOptions, Storage, TopicInfo};
use crate::Result;

/// An open sqlite3 bag and what its last scan counted.
pub(super) struct SqliteSource {
    bag: SqliteBag,
    counts: BTreeMap<(String, String, String), u64>,
    start: Option<u64>,
    end: Option<u64>,
}

impl SqliteSource {
    pub(super) fn open(bag: &Path, files: &[PathBuf]) -> Result<Self> {
        Ok(SqliteSource {
            bag: SqliteBag::open(bag, files)?,
            counts: BTreeMap::new(),
            start: None,
            end: None,
        })
    }

    /// Every message in recording order.
    pub(super) fn scan(&mut self, mut f: impl FnMut(&Chan, Msg) -> Result<()>) -> Result<()> {
        let mut chans: BTreeMap<String, (Chan, u64)> = BTreeMap::new();
        let (mut start, mut end) = (None::<u64>, None::<u64>);
        self.bag.for_each(None, |m| {
            let (ch, n) = chans.entry(m.topic.name.clone()).or_insert_with(|| {
                (
                    Chan {
                        topic: m.topic.name.clone(),
                        schema: m.topic.type_name.clone(),
                        encoding: m.topic.serialization.clone(),
                    },
                    0,
                )
            });
            *n += 1;
            let t = m.timestamp.max(0) as u64;
            start = Some(start.map_or(t, |s| s.min(t)));
            end = Some(end.map_or(t, |s| s.max(t)));
            f(
                ch,
                Msg {
                    log_time: t,
                    data: m.data,
                },
            )
        })?;
        self.counts = chans
            .into_values()
            .map(|(c, n)| ((c.topic, c.schema, c.encoding), n))
            .collect();
        self.start = start;
        self.end = end;
        Ok(())
    }

    /// The channels (from the topics tables) and the GNSS track (from the GNSS topic's
    /// messages alone).
    pub(super) fn prescan(&mut self, opts: &ReadOptions) -> Result<Prescan> {
        let topics = self.bag.topics()?;
        let mut channels = BTreeMap::new();
        let mut present = BTreeSet::new();
        for (name, (t, n)) in &topics {
            channels.insert(name.clone(), (t.type_name.clone(), t.serialization.clone()));
            if *n > 0 {
                present.insert(name.clone());
            }
        }
        let mut fixes = FixCollector::new(&opts.topics.gnss);
        let gnss = opts.topics.gnss.clone();
        let only = move |t: &str| t == gnss;
        self.bag.for_each(Some(&only), |m| {
            fixes.take(&m.topic.name, m.data);
            Ok(())
        })?;
        Ok(fixes.finish(channels, present, Vec::new(), opts))
    }

    pub(super) fn topics(&self) -> Result<Vec<TopicInfo>> {
        Ok(self
            .bag
            .topics()?
            .into_values()
            .map(|(t, n)| TopicInfo {
                topic: t.name,
                schema: t.type_name,
                message_encoding: t.serialization,
                count: n,
            })
            .collect())
    }

    pub(super) fn stats(&self) -> BagStats {
        BagStats {
            path: self.bag.path.clone(),
            storage: Storage::Sqlite3,
            size: self.bag.size_bytes(),
            counts: self.counts.clone(),
            start: self.start,
            end: self.end,
        }
    }
}
