//! The GNSS pre-scan: fixes are few and small, so every source reads them first (MCAP
//! through the chunk index when it can, sqlite3 by topic), and they make the [`Track`]
//! that gives each frame its position and heading.

use std::collections::{BTreeMap, BTreeSet};

use super::super::gnss::Track;
use super::super::ros::NavSatFix;
use super::{Prescan, ReadOptions};

/// Collects the fixes of the GNSS topic while a source streams its messages.
pub(super) struct FixCollector {
    topic: String,
    fixes: Vec<NavSatFix>,
    bad: usize,
    first_bad: Option<String>,
}

impl FixCollector {
    /// Collect fixes on `topic`.
    pub(super) fn new(topic: &str) -> Self {
        FixCollector {
            topic: topic.to_string(),
            fixes: Vec::new(),
            bad: 0,
            first_bad: None,
        }
    }

    /// One message; anything not on the GNSS topic is ignored.
    pub(super) fn take(&mut self, topic: &str, data: &[u8]) {
        if topic != self.topic {
            return;
        }
        match NavSatFix::decode(data) {
            Ok(f) => self.fixes.push(f),
            Err(e) => {
                self.bad += 1;
                self.first_bad.get_or_insert_with(|| e.to_string());
            }
        }
    }

    /// The pre-scan's result: the channels and topics the source found, its warnings so
    /// far, and the track.
    pub(super) fn finish(
        self,
        channels: BTreeMap<String, (String, String)>,
        present: BTreeSet<String>,
        mut warnings: Vec<String>,
        opts: &ReadOptions,
    ) -> Prescan {
        if let Some(e) = self.first_bad {
            warnings.push(format!("{} GNSS fixes undecodable (first: {e})", self.bad));
        }
        let n = self.fixes.len();
        let track = Track::new(&self.fixes, opts.track);
        if let Some(t) = &track
            && t.dropped > 0
        {
            warnings.push(format!(
                "{} of {n} GNSS fixes unusable (NO_FIX, non-finite or 0°, 0°) and skipped",
                t.dropped
            ));
        }
        Prescan {
            channels,
            present,
            track,
            fixes: n,
            warnings,
        }
    }
}
