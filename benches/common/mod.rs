//! What the end-to-end measurement benches (`trial`, `registration`) share: the binary
//! under measurement, their command line, a simulated season and the archive set up on it.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use haulm::sim::truth::Truth;

/// Run the `haulm` binary with `args` on `archive` (if any); panic with its stderr unless
/// `accept(exit code)` says the outcome is one the bench measures. `HAULM_BIN` names another
/// build to run instead (an older one, for a before/after on the same seasons).
pub fn run(
    args: &[String],
    archive: Option<&Path>,
    accept: impl Fn(Option<i32>) -> bool,
) -> Output {
    let bin = std::env::var_os("HAULM_BIN")
        .unwrap_or_else(|| std::ffi::OsString::from(env!("CARGO_BIN_EXE_haulm")));
    let mut c = Command::new(bin);
    if let Some(a) = archive {
        c.arg("--archive").arg(a);
    }
    let o = c.args(args).output().expect("spawn haulm");
    if !accept(o.status.code()) {
        panic!(
            "haulm {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&o.stderr)
        );
    }
    o
}

/// A path as a command-line argument.
pub fn s(p: &Path) -> String {
    p.display().to_string()
}

/// The benches' options: `--preset NAME` (repeatable), `--seeds 1,2`, `--plots N`,
/// `--weeks N`, `--samples-per-date N` (passed on to `simulate`), `--keep DIR`.
pub struct Options {
    /// The presets named, in order (empty: the bench's default).
    pub presets: Vec<String>,
    /// The seeds.
    pub seeds: Vec<u64>,
    /// `--plots`, `--weeks` and `--samples-per-date` with their values, for `haulm simulate`.
    pub simulate_args: Vec<String>,
    /// Where the seasons are kept: `--keep`, else a temporary directory that lives as
    /// long as the options.
    pub root: PathBuf,
    _tmp: Option<tempfile::TempDir>,
}

impl Options {
    /// The options of this process's command line; `seeds` without `--seeds`.
    pub fn from_args(seeds: &[u64]) -> Self {
        let args: Vec<String> = std::env::args()
            .skip(1)
            .filter(|a| a != "--bench")
            .collect();
        let mut presets = Vec::new();
        let mut seeds = seeds.to_vec();
        let mut simulate_args = Vec::new();
        let mut keep: Option<PathBuf> = None;
        let mut i = 0;
        while i < args.len() {
            let v = args.get(i + 1).cloned().unwrap_or_default();
            match args[i].as_str() {
                "--preset" => presets.push(v),
                "--seeds" => seeds = v.split(',').map(|x| x.parse().expect("seed")).collect(),
                "--plots" | "--weeks" | "--samples-per-date" => {
                    simulate_args.extend([args[i].clone(), v])
                }
                "--keep" => keep = Some(PathBuf::from(v)),
                other => panic!("unknown option {other}"),
            }
            i += 2;
        }
        let (root, tmp) = match keep {
            Some(k) => (k, None),
            None => {
                let t = tempfile::tempdir().expect("tempdir");
                (t.path().to_path_buf(), Some(t))
            }
        };
        Options {
            presets,
            seeds,
            simulate_args,
            root,
            _tmp: tmp,
        }
    }

    /// `haulm simulate` of `seed` (and `preset`, else the default season) into `sim`, with
    /// `--plots`, `--weeks` and `--samples-per-date` as given.
    pub fn simulate(&self, sim: &Path, seed: u64, preset: Option<&str>) {
        let mut a = vec!["simulate".to_string(), "--out".into(), s(sim)];
        a.extend(["--seed".into(), seed.to_string()]);
        if let Some(p) = preset {
            a.extend(["--preset".into(), p.to_string()]);
        }
        a.extend(self.simulate_args.iter().cloned());
        run(&a, None, |c| c == Some(0));
    }
}

/// A new archive `archive` on the simulated season `sim`: its plots imported and its
/// bare-soil reference drive ingested (exit 3, some frame rejected, is measured, not fatal).
pub fn plots_and_reference(sim: &Path, truth: &Truth, archive: &Path) {
    let ok = |c| matches!(c, Some(0) | Some(3));
    run(
        &[
            "plots".into(),
            "import".into(),
            s(&sim.join("plots.geojson")),
        ],
        Some(archive),
        ok,
    );
    run(
        &[
            "ingest".into(),
            "--reference".into(),
            s(&sim.join(&truth.reference.bag)),
        ],
        Some(archive),
        ok,
    );
}
