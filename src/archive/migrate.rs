//! Schema migrations: an ordered, append-only list of SQL files from `schema/`.
//!
//! # Method
//!
//! cargo's scheme (`util/sqlite.rs`): in one exclusive transaction read `PRAGMA user_version`,
//! run every migration past it, set `user_version` to the list's length, commit. An archive
//! whose `user_version` is past the list was written by a newer haulm and is refused: the
//! archive is a data product, and an older binary must not write into a schema it does not know.
//!
//! # Rules
//!
//! Never edit, reorder or remove an entry once merged; fix forward with a new file. Adding a
//! migration is one line appended to [`MIGRATIONS`] plus its `schema/NNNN_what.sql` file.
//! Connection pragmas (WAL, foreign keys, busy timeout) are not migrations: they are set on
//! every connection by [`super::Archive::open`].

use std::path::Path;

use rusqlite::{Connection, TransactionBehavior};

use crate::{Error, Result};

/// One migration: its name (the file stem) and its SQL.
pub type Migration = (&'static str, &'static str);

/// Every migration, in order. **Append only.**
pub const MIGRATIONS: &[Migration] = &[
    ("0001_init", include_str!("../../schema/0001_init.sql")),
    (
        "0002_calibration",
        include_str!("../../schema/0002_calibration.sql"),
    ),
    ("0003_season", include_str!("../../schema/0003_season.sql")),
    (
        "0004_sample_plants",
        include_str!("../../schema/0004_sample_plants.sql"),
    ),
    (
        "0005_sample_plants_in_sheet",
        include_str!("../../schema/0005_sample_plants_in_sheet.sql"),
    ),
    (
        "0006_season_change_map",
        include_str!("../../schema/0006_season_change_map.sql"),
    ),
    (
        "0007_sample_change_cache",
        include_str!("../../schema/0007_sample_change_cache.sql"),
    ),
    (
        "0008_field_plant_spacing",
        include_str!("../../schema/0008_field_plant_spacing.sql"),
    ),
    (
        "0009_season_reference_fix",
        include_str!("../../schema/0009_season_reference_fix.sql"),
    ),
    (
        "0010_calibration_through_origin",
        include_str!("../../schema/0010_calibration_through_origin.sql"),
    ),
];

/// The schema version this haulm writes: the number of migrations it knows.
pub fn current_version() -> i64 {
    MIGRATIONS.len() as i64
}

/// Bring `conn` up to date with [`MIGRATIONS`]. Returns how many were applied.
pub fn migrate(conn: &mut Connection, db_path: &Path) -> Result<usize> {
    migrate_with(conn, db_path, MIGRATIONS)
}

/// Bring `conn` up to date with `migrations` (tests pass shorter or longer lists).
pub fn migrate_with(
    conn: &mut Connection,
    db_path: &Path,
    migrations: &[Migration],
) -> Result<usize> {
    // Exclusive: two processes opening a fresh archive at once must not both run 0001.
    let tx = conn.transaction_with_behavior(TransactionBehavior::Exclusive)?;
    let version: i64 = tx.query_row("PRAGMA user_version", [], |r| r.get(0))?;
    let known = migrations.len() as i64;
    if version > known {
        return Err(Error::Archive {
            path: db_path.to_path_buf(),
            reason: format!(
                "made by a newer haulm (schema version {version}; this haulm {} knows up to \
                 {known}); upgrade haulm to use it",
                crate::VERSION
            ),
        });
    }
    if version < 0 {
        return Err(Error::Archive {
            path: db_path.to_path_buf(),
            reason: format!("not a haulm archive (user_version {version})"),
        });
    }
    let pending = &migrations[version as usize..];
    for (name, sql) in pending {
        tx.execute_batch(sql).map_err(|e| Error::Archive {
            path: db_path.to_path_buf(),
            reason: format!("migration {name} failed: {e}"),
        })?;
    }
    if !pending.is_empty() {
        tx.pragma_update(None, "user_version", known)?;
    }
    tx.commit()?;
    Ok(pending.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mem() -> Connection {
        let c = Connection::open_in_memory().unwrap();
        c.pragma_update(None, "foreign_keys", "ON").unwrap();
        c
    }

    fn tables(c: &Connection) -> Vec<String> {
        let mut st = c
            .prepare("SELECT name FROM sqlite_schema WHERE type = 'table' ORDER BY name")
            .unwrap();
        st.query_map([], |r| r.get(0))
            .unwrap()
            .collect::<rusqlite::Result<_>>()
            .unwrap()
    }

    #[test]
    fn all_apply_then_second_run_is_a_no_op() {
        let mut c = mem();
        let p = Path::new(":memory:");
        assert_eq!(migrate(&mut c, p).unwrap(), MIGRATIONS.len());
        let v: i64 = c
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .unwrap();
        assert_eq!(v, current_version());
        let before = tables(&c);
        for t in ["bag", "field", "frame", "plot", "reference", "run"] {
            assert!(
                before.iter().any(|x| x == t),
                "table {t} missing: {before:?}"
            );
        }
        assert_eq!(migrate(&mut c, p).unwrap(), 0);
        assert_eq!(tables(&c), before);
        let problems: i64 = c
            .query_row("SELECT count(*) FROM pragma_foreign_key_check", [], |r| {
                r.get(0)
            })
            .unwrap();
        assert_eq!(problems, 0);
    }

    #[test]
    fn every_table_is_strict() {
        let mut c = mem();
        migrate(&mut c, Path::new(":memory:")).unwrap();
        let lax: Vec<String> = {
            let mut st = c
                .prepare(
                    "SELECT name FROM pragma_table_list WHERE schema = 'main' \
                     AND type = 'table' AND name NOT LIKE 'sqlite_%' AND strict = 0",
                )
                .unwrap();
            st.query_map([], |r| r.get(0))
                .unwrap()
                .collect::<rusqlite::Result<_>>()
                .unwrap()
        };
        assert!(lax.is_empty(), "not STRICT: {lax:?}");
    }

    #[test]
    fn an_archive_of_an_older_set_gets_only_the_new_migrations_and_keeps_its_rows() {
        let mut c = mem();
        let p = Path::new(":memory:");
        let older = &MIGRATIONS[..1];
        migrate_with(&mut c, p, older).unwrap();
        c.execute(
            "INSERT INTO run (command, haulm_version, params_json, started_at_utc) \
             VALUES ('plots', '0.0.1', '{}', '2026-04-01T00:00:00Z')",
            [],
        )
        .unwrap();
        let newer: Vec<Migration> = MIGRATIONS
            .iter()
            .copied()
            .chain([(
                "9999_test",
                "-- test: a later migration adds a table\nCREATE TABLE later (x INTEGER) STRICT;",
            )])
            .collect();
        assert_eq!(migrate_with(&mut c, p, &newer).unwrap(), newer.len() - 1);
        let v: i64 = c
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .unwrap();
        assert_eq!(v, newer.len() as i64);
        let runs: i64 = c
            .query_row("SELECT count(*) FROM run", [], |r| r.get(0))
            .unwrap();
        assert_eq!(runs, 1);
        assert!(tables(&c).iter().any(|t| t == "later"));
        // And the full set applied twice over the extended one is still a no-op... for the
        // extended set; the shipped set now sees a newer archive and refuses it.
        let err = migrate(&mut c, p).unwrap_err().to_string();
        assert!(err.contains("newer haulm"), "{err}");
    }

    #[test]
    fn a_newer_archive_is_refused_and_left_untouched() {
        let mut c = mem();
        c.pragma_update(None, "user_version", current_version() + 3)
            .unwrap();
        let err = migrate(&mut c, Path::new("/x/haulm.sqlite"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("/x/haulm.sqlite"), "{err}");
        assert!(err.contains("newer haulm"), "{err}");
        assert!(tables(&c).is_empty());
    }

    #[test]
    fn a_failing_migration_rolls_back_entirely() {
        let mut c = mem();
        let bad: Vec<Migration> = MIGRATIONS
            .iter()
            .copied()
            .chain([(
                "9999_bad",
                "CREATE TABLE ok (x INTEGER) STRICT; SELEKT nonsense;",
            )])
            .collect();
        let err = migrate_with(&mut c, Path::new(":memory:"), &bad)
            .unwrap_err()
            .to_string();
        assert!(err.contains("9999_bad"), "{err}");
        assert!(tables(&c).is_empty(), "{:?}", tables(&c));
        let v: i64 = c
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .unwrap();
        assert_eq!(v, 0);
    }

    #[test]
    fn every_schema_file_is_registered_in_order() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("schema");
        let mut files: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .filter_map(|e| {
                let p = e.unwrap().path();
                (p.extension()? == "sql").then(|| p.file_stem()?.to_str().map(String::from))?
            })
            .collect();
        files.sort();
        let names: Vec<&str> = MIGRATIONS.iter().map(|m| m.0).collect();
        assert_eq!(files, names);
        for (name, sql) in MIGRATIONS {
            assert!(
                sql.trim_start().starts_with("--"),
                "{name} must open with a comment saying why it exists"
            );
        }
    }
}
