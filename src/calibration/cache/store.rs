//! The cache's table, `sample_change_cache`: the one place its SQL lives.

use rusqlite::{OptionalExtension, params};

use super::{Cached, decode, encode};
use crate::Result;
use crate::archive::Archive;

/// The cached cloud under `key`, if there is one that decodes.
pub fn get(archive: &Archive, key: &str) -> Result<Option<Cached>> {
    let blob: Option<Vec<u8>> = archive
        .conn()
        .query_row(
            "SELECT cloud FROM sample_change_cache WHERE key_sha256 = ?1",
            params![key],
            |r| r.get(0),
        )
        .optional()?;
    Ok(blob.and_then(|b| decode(&b)))
}

/// Store `c` under `key` (replacing any row with that key), and delete the rows made
/// with other parameters: they can never be hit again by these.
pub fn put(
    archive: &Archive,
    key: &str,
    params_key: &str,
    before: (&str, i64),
    after: (&str, i64),
    c: &Cached,
) -> Result<()> {
    let blob = encode(c)?;
    let conn = archive.conn();
    conn.execute(
        "DELETE FROM sample_change_cache WHERE params_sha256 <> ?1",
        params![params_key],
    )?;
    conn.execute(
        "INSERT OR REPLACE INTO sample_change_cache (key_sha256, params_sha256, \
         before_bag_sha256, before_stamp_ns, after_bag_sha256, after_stamp_ns, \
         haulm_version, points, cloud, created_utc) \
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)",
        params![
            key,
            params_key,
            before.0,
            before.1,
            after.0,
            after.1,
            crate::VERSION,
            c.cloud.change.len() as i64,
            blob,
            chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Millis, true),
        ],
    )?;
    Ok(())
}
