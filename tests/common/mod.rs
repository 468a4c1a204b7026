//! Helpers shared by the integration tests: the binary, external test data, Python.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The `haulm` binary under test.
pub fn haulm() -> Command {
    Command::new(env!("CARGO_BIN_EXE_haulm"))
}

/// Run `haulm` with `args`, returning its output.
pub fn run(args: &[&str]) -> Output {
    haulm().args(args).output().expect("spawn haulm")
}

/// Run `haulm` on archive `arch` (whatever `$HAULM_ARCHIVE` says) with `args`, returning
/// its output whatever its exit status.
pub fn on(arch: &Path, args: &[&str]) -> Output {
    haulm()
        .arg("--archive")
        .arg(arch)
        .args(args)
        .env_remove("HAULM_ARCHIVE")
        .output()
        .expect("spawn haulm")
}

/// [`on`], asserting that it succeeded (the message carries its stderr).
pub fn on_ok(arch: &Path, args: &[&str]) -> Output {
    let o = on(arch, args);
    assert!(
        o.status.success(),
        "haulm {args:?} failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

/// Whether we run under CI, where missing external tools or data are failures.
pub fn under_ci() -> bool {
    std::env::var("CI")
        .map(|v| v == "true" || v == "1")
        .unwrap_or(false)
}

/// `../shared/testdata` beside the repository, if present. Under CI a missing copy
/// fails the test; elsewhere the test is skipped with a message.
pub fn testdata(sub: &str) -> Option<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/testdata")
        .join(sub);
    if dir.exists() {
        return Some(dir);
    }
    assert!(!under_ci(), "test data {} missing under CI", dir.display());
    eprintln!("skipping: test data {} not found", dir.display());
    None
}

/// The Python interpreter of the interop venv (`$HAULM_PYTHON`, set by `.ci/run`).
/// Under CI a missing venv fails the test; elsewhere it is skipped.
pub fn python() -> Option<PathBuf> {
    if let Ok(p) = std::env::var("HAULM_PYTHON") {
        let p = PathBuf::from(p);
        if p.exists() {
            return Some(p);
        }
    }
    assert!(!under_ci(), "HAULM_PYTHON not set or missing under CI");
    eprintln!("skipping: HAULM_PYTHON not set (run .ci/run to create the interop venv)");
    None
}

/// A fresh temporary directory, removed on drop.
pub fn tempdir() -> tempfile::TempDir {
    tempfile::tempdir().expect("tempdir")
}

/// A directory under Cargo's per-target temporary folder for a fixture held in a
/// `static` (which is never dropped, so a `TempDir` there would outlive every run). It is
/// emptied when made, so at most one copy is ever left behind.
pub fn fixture_dir(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("fixture dir");
    dir
}

/// Copy archive `from` to `to` for a second run on the same state. Its bags are
/// content-addressed and never written after ingest, so they are hard-linked (copied only
/// where the file system cannot link); the database and everything else is copied, since
/// the runs write to it. A season's bags are most of its size, and CI disks can be small.
pub fn copy_archive(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("archive copy");
    for entry in std::fs::read_dir(from).expect("read archive") {
        let entry = entry.expect("archive entry");
        let (src, dst) = (entry.path(), to.join(entry.file_name()));
        if entry.file_type().expect("file type").is_dir() {
            if entry.file_name() == "bags" {
                std::fs::create_dir_all(&dst).expect("bags dir");
                for bag in std::fs::read_dir(&src).expect("read bags") {
                    let bag = bag.expect("bag entry").path();
                    let link = dst.join(bag.file_name().expect("bag name"));
                    if bag.is_file() && std::fs::hard_link(&bag, &link).is_err() {
                        std::fs::copy(&bag, &link).expect("copy bag");
                    }
                }
            } else {
                copy_archive(&src, &dst);
            }
        } else {
            std::fs::copy(&src, &dst).expect("copy archive file");
        }
    }
}

/// Assert `got` is within `tol` of `want`, naming `what`.
#[track_caller]
pub fn assert_close(got: f64, want: f64, tol: f64, what: &str) {
    assert!(
        (got - want).abs() <= tol,
        "{what}: got {got}, want {want} ± {tol} (off by {})",
        (got - want).abs()
    );
}
