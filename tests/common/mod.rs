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

/// Assert `got` is within `tol` of `want`, naming `what`.
#[track_caller]
pub fn assert_close(got: f64, want: f64, tol: f64, what: &str) {
    assert!(
        (got - want).abs() <= tol,
        "{what}: got {got}, want {want} ± {tol} (off by {})",
        (got - want).abs()
    );
}
