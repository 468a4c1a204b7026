//! The run log: one row per command that used the archive, with its parameters and outcome.
//!
//! A run is begun before the work and finished after it; a row with no `finished_at_utc` is a
//! run still going or one that was killed — `status` shows which.

use rusqlite::params;
use serde::Serialize;

use super::{Archive, now_utc};
use crate::Result;

/// A row of the run log.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunRecord {
    /// Row id.
    pub id: i64,
    /// The command (`ingest`, `plots import`, ...).
    pub command: String,
    /// The haulm version that ran it.
    pub haulm_version: String,
    /// Its parameters, JSON.
    pub params_json: String,
    /// When it started (RFC 3339 UTC).
    pub started_at_utc: String,
    /// When it finished, if it did.
    pub finished_at_utc: Option<String>,
    /// How it ended (`ok`, `2 of 5 failed`, an error), if it did.
    pub outcome: Option<String>,
}

impl Archive {
    /// Record the start of a run; returns its id for [`Archive::finish_run`].
    pub fn begin_run(&self, command: &str, params_json: &str) -> Result<i64> {
        self.conn().execute(
            "INSERT INTO run (command, haulm_version, params_json, started_at_utc) \
             VALUES (?1, ?2, ?3, ?4)",
            params![command, crate::VERSION, params_json, now_utc()],
        )?;
        let id = self.conn().last_insert_rowid();
        self.run.set(Some(id));
        Ok(id)
    }

    /// Record how a run ended.
    pub fn finish_run(&self, run_id: i64, outcome: &str) -> Result<()> {
        self.conn().execute(
            "UPDATE run SET finished_at_utc = ?2, outcome = ?3 WHERE id = ?1",
            params![run_id, now_utc(), outcome],
        )?;
        if self.run.get() == Some(run_id) {
            self.run.set(None);
        }
        Ok(())
    }

    /// Every run of `command`, newest first (a refit reads the last calibrate's options).
    pub fn runs_of(&self, command: &str) -> Result<Vec<RunRecord>> {
        let mut st = self.conn().prepare_cached(
            "SELECT id, command, haulm_version, params_json, started_at_utc, finished_at_utc, \
             outcome FROM run WHERE command = ?1 ORDER BY id DESC",
        )?;
        let rows = st.query_map([command], run_row)?;
        Ok(rows.collect::<rusqlite::Result<_>>()?)
    }

    /// The last `n` runs, newest first.
    pub fn last_runs(&self, n: usize) -> Result<Vec<RunRecord>> {
        let mut st = self.conn().prepare_cached(
            "SELECT id, command, haulm_version, params_json, started_at_utc, finished_at_utc, \
             outcome FROM run ORDER BY id DESC LIMIT ?1",
        )?;
        let rows = st.query_map([n as i64], run_row)?;
        Ok(rows.collect::<rusqlite::Result<_>>()?)
    }
}

fn run_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<RunRecord> {
    Ok(RunRecord {
        id: r.get(0)?,
        command: r.get(1)?,
        haulm_version: r.get(2)?,
        params_json: r.get(3)?,
        started_at_utc: r.get(4)?,
        finished_at_utc: r.get(5)?,
        outcome: r.get(6)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_are_logged_newest_first() {
        let d = tempfile::tempdir().unwrap();
        let a = Archive::open(d.path()).unwrap();
        let r1 = a.begin_run("ingest", r#"{"reference":false}"#).unwrap();
        a.finish_run(r1, "ok").unwrap();
        let r2 = a.begin_run("status", "{}").unwrap();
        let runs = a.last_runs(10).unwrap();
        assert_eq!(runs.len(), 2);
        assert_eq!(runs[0].id, r2);
        assert_eq!(runs[0].outcome, None);
        assert_eq!(runs[1].command, "ingest");
        assert_eq!(runs[1].outcome.as_deref(), Some("ok"));
        assert_eq!(runs[1].haulm_version, crate::VERSION);
        assert!(runs[1].finished_at_utc.as_deref() >= Some(runs[1].started_at_utc.as_str()));
        assert_eq!(a.last_runs(1).unwrap().len(), 1);
    }
}
