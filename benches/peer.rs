//! `haulm volume` against the Open3D peer (`../shared/peer/peer_open3d.py`) on the same
//! pairs, back to back: haulm 5 times (a fresh process each, as a user runs it), then the
//! peer with its own `--bench 3` at its defaults and at its faster settings
//! (`--plane-prob 0.99 --link grid`). Prints per-stage medians and the ratios.
//!
//! ```text
//! cargo build --release
//! cargo bench --bench peer -- [--peer-python PY] [--runs N] [--against OLD_HAULM] BEFORE.mcap AFTER.mcap [B A ...]
//! ```
//!
//! `--against OLD_HAULM` also runs another haulm binary (an older build), alternating with
//! this one run by run, and prints both medians side by side: a change's effect measured
//! under the same load.
//!
//! Without `--peer-python` (or `PEER_PYTHON`) the peer is skipped with a message. Only the
//! ratio of runs taken together means something on a shared machine: the load average at
//! the start and end is printed beside it.

use std::path::{Path, PathBuf};
use std::process::Command;

use haulm::stats::median;
use serde_json::Value;

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next().map(str::to_owned))
        .unwrap_or_else(|| "?".into())
}

fn run_json(cmd: &mut Command) -> Result<Value, String> {
    let out = cmd.output().map_err(|e| format!("{cmd:?}: {e}"))?;
    if !out.status.success() {
        return Err(format!(
            "{cmd:?} failed: {}",
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    serde_json::from_slice(&out.stdout).map_err(|e| format!("{cmd:?}: bad JSON: {e}"))
}

struct Args {
    haulm: PathBuf,
    against: Option<PathBuf>,
    peer_python: Option<PathBuf>,
    peer_script: PathBuf,
    runs: usize,
    pairs: Vec<(PathBuf, PathBuf)>,
}

fn parse() -> Result<Args, String> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut a = Args {
        haulm: root.join("target/release/haulm"),
        against: None,
        peer_python: std::env::var_os("PEER_PYTHON").map(PathBuf::from),
        peer_script: root.join("../shared/peer/peer_open3d.py"),
        runs: 5,
        pairs: Vec::new(),
    };
    let mut bags = Vec::new();
    let mut it = std::env::args().skip(1);
    while let Some(s) = it.next() {
        let mut val = |name: &str| it.next().ok_or(format!("{name} needs a value"));
        match s.as_str() {
            "--haulm" => a.haulm = val("--haulm")?.into(),
            "--against" => a.against = Some(val("--against")?.into()),
            "--peer-python" => a.peer_python = Some(val("--peer-python")?.into()),
            "--peer-script" => a.peer_script = val("--peer-script")?.into(),
            "--runs" => a.runs = val("--runs")?.parse().map_err(|e| format!("--runs: {e}"))?,
            // cargo bench passes this to every bench binary.
            "--bench" => {}
            _ => bags.push(PathBuf::from(s)),
        }
    }
    if bags.is_empty() || bags.len() % 2 != 0 {
        return Err("give BEFORE AFTER bag pairs".into());
    }
    a.pairs = bags
        .chunks(2)
        .map(|c| (c[0].clone(), c[1].clone()))
        .collect();
    Ok(a)
}

/// Median of each stage over the runs, in the first run's order.
fn stage_medians(runs: &[Value], key: &str) -> Vec<(String, f64)> {
    let Some(first) = runs.first().and_then(|r| r[key].as_object()) else {
        return Vec::new();
    };
    first
        .keys()
        .map(|k| {
            let v: Vec<f64> = runs.iter().filter_map(|r| r[key][k].as_f64()).collect();
            (k.clone(), median(&v))
        })
        .collect()
}

fn main() {
    let a = match parse() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("peer bench: {e}");
            std::process::exit(2);
        }
    };
    for (before, after) in &a.pairs {
        println!(
            "pair {} → {}  (load {} at start)",
            before.display(),
            after.display(),
            loadavg()
        );
        let volume = |haulm: &Path| {
            run_json(
                Command::new(haulm)
                    .args([
                        "volume",
                        "--json",
                        "--before-frame",
                        "0",
                        "--after-frame",
                        "0",
                    ])
                    .arg(before)
                    .arg(after),
            )
            .unwrap_or_else(|e| {
                eprintln!("haulm: {e}");
                std::process::exit(1);
            })
        };
        let (mut runs, mut old) = (Vec::new(), Vec::new());
        for _ in 0..a.runs.max(1) {
            if let Some(h) = &a.against {
                old.push(volume(h));
            }
            runs.push(volume(&a.haulm));
        }
        let stages = stage_medians(&runs, "stages_ms");
        let old_stages = stage_medians(&old, "stages_ms");
        let read_of = |runs: &[Value]| {
            median(
                &runs
                    .iter()
                    .filter_map(|r| r["read_ms"].as_f64())
                    .collect::<Vec<_>>(),
            )
        };
        let read = read_of(&runs);
        let total = stages
            .iter()
            .find(|s| s.0 == "total")
            .map_or(f64::NAN, |s| s.1);
        println!("  haulm volume, median of {} runs (ms):", runs.len());
        if old.is_empty() {
            for (k, v) in &stages {
                println!("    {k:<30} {v:9.1}");
            }
            println!(
                "    {:<30} {read:9.1}  (outside total)",
                "bag read + assemble"
            );
        } else {
            println!("    {:<30} {:>9} {:>9}", "stage", "against", "this");
            for (k, v) in &stages {
                let o = old_stages
                    .iter()
                    .find(|s| &s.0 == k)
                    .map_or(f64::NAN, |s| s.1);
                println!("    {k:<30} {o:9.1} {v:9.1}");
            }
            println!(
                "    {:<30} {:9.1} {read:9.1}  (outside total)",
                "bag read + assemble",
                read_of(&old)
            );
        }
        let Some(py) = &a.peer_python else {
            println!("  peer skipped: no --peer-python (or PEER_PYTHON) given");
            continue;
        };
        for (name, extra) in [
            ("defaults", &[][..]),
            (
                "--plane-prob 0.99 --link grid",
                &["--plane-prob", "0.99", "--link", "grid"][..],
            ),
        ] {
            let r = run_json(
                Command::new(py)
                    .arg(&a.peer_script)
                    .arg(before)
                    .arg(after)
                    .args(["--index", "0", "--bench", "3", "--json"])
                    .args(extra),
            );
            match r {
                Ok(v) => {
                    let peer = v["median_ms"]["total"].as_f64().unwrap_or(f64::NAN);
                    println!(
                        "  peer ({name}), median of 3: total {peer:.1} ms, load {:.0} ms; \
                         ratio {:.1}×",
                        v["load_ms"].as_f64().unwrap_or(f64::NAN),
                        peer / total
                    );
                }
                Err(e) => println!("  peer ({name}) failed: {e}"),
            }
        }
        println!("  (load {} at end)", loadavg());
    }
}
