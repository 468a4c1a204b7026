//! Registration against the simulator's true poses, per season and per condition: a
//! measurement run, not a test (`cargo bench --bench registration -- [OPTIONS]`).
//!
//! For each simulator preset and seed it runs the real binary end to end — `simulate`,
//! `plots import`, `ingest` (reference and weekly bags), `samples import`, `calibrate`,
//! `estimate` — once with the fused registration and once with the earlier ICP-only one
//! (`--registration icp-gated`), then reads every weekly frame's outcome from the archive
//! and compares each accepted frame's transform (scan ground frame → reference ground frame)
//! with the one the true camera poses give: the error at the scan camera's nadir (metres)
//! and in yaw (degrees). It prints one line per season and method, and, for the fused
//! method, one per condition (heading from the track or from the rows).
//!
//! Options: `--preset NAME` (repeatable; default: the simulator's default season),
//! `--seeds 1,2,3`, `--plots N`, `--weeks N`, `--keep DIR` (keep the simulated seasons).

use std::path::Path;

use haulm::geo::GroundPose;
use haulm::sim::truth::{FrameTruth, Truth, true_reference_from_scan};
use haulm::stats::median;

mod common;
use common::{Options, plots_and_reference, s};

/// [`common::run`]: `estimate` and `volume` exit 1 (or 3) when some frames were rejected,
/// and that is what is measured; `calibrate` may find too few samples in a short season,
/// which registration does not need.
fn run(args: &[String], archive: Option<&Path>) -> std::process::Output {
    let measured = args[0] == "estimate" || args[0] == "volume" || args[0] == "calibrate";
    common::run(args, archive, |c| measured || c == Some(0))
}

#[derive(Default)]
struct Stats {
    frames: usize,
    accepted: usize,
    err_m: Vec<f64>,
    err_deg: Vec<f64>,
    reasons: std::collections::BTreeMap<String, usize>,
    /// Each accepted frame's error and what identifies it, for the worst few.
    frames_by_error: Vec<(f64, String)>,
}

impl Stats {
    fn line(&self, what: &str) -> String {
        let max = self.err_m.iter().copied().fold(f64::NAN, f64::max);
        format!(
            "{what:<44} {:>4}/{:<4} {:>6.1} %  err median {:>5.1} mm  max {:>6.1} mm  yaw median {:.2}°",
            self.accepted,
            self.frames,
            100.0 * self.accepted as f64 / self.frames.max(1) as f64,
            1e3 * median(&self.err_m),
            1e3 * max,
            median(&self.err_deg),
        )
    }

    /// The `n` frames with the largest errors, one line each.
    fn worst(&self, n: usize) -> Vec<String> {
        let mut v = self.frames_by_error.clone();
        v.sort_by(|a, b| b.0.total_cmp(&a.0));
        v.into_iter()
            .take(n)
            .map(|(e, what)| format!("    {:.1} mm: {what}", 1e3 * e))
            .collect()
    }
}

fn pose(t: &FrameTruth) -> GroundPose {
    GroundPose {
        east_m: t.east_m,
        north_m: t.north_m,
        yaw_rad: t.yaw_rad,
    }
}

/// One weekly frame's outcome, with where it and its reference are in the archive.
struct Row {
    stamp: i64,
    ref_stamp: i64,
    outcome: serde_json::Value,
}

/// Outcomes of every weekly frame.
fn outcomes(archive: &Path) -> Vec<Row> {
    let db = rusqlite::Connection::open(archive.join("haulm.sqlite")).expect("open archive");
    let mut st = db
        .prepare(
            "SELECT f.stamp_ns, r.stamp_ns, e.outcome_json FROM season_estimate e \
             JOIN frame f ON f.id = e.frame_id JOIN frame r ON r.id = e.reference_frame_id",
        )
        .expect("query");
    st.query_map([], |row| {
        Ok(Row {
            stamp: row.get(0)?,
            ref_stamp: row.get(1)?,
            outcome: serde_json::from_str(&row.get::<_, String>(2)?).expect("outcome json"),
        })
    })
    .expect("rows")
    .map(|r| r.expect("row"))
    .collect()
}

/// The camera → ground transforms of a scan and its reference, as the estimate stored
/// them: the true scan → reference transform goes through them, so a ground plane fitted a
/// degree off moves neither frame's truth.
fn grounds(o: &serde_json::Value) -> Option<[[[f64; 4]; 4]; 2]> {
    serde_json::from_value(o["alignment"]["grounds"].clone()).ok()
}

fn evaluate(truth: &Truth, archive: &Path) -> (Stats, Vec<(String, Stats)>) {
    let by_stamp: std::collections::HashMap<i64, &FrameTruth> = truth
        .weeks
        .iter()
        .flat_map(|w| &w.frames)
        .chain(&truth.reference.frames)
        .map(|f| (f.stamp_ns, f))
        .collect();
    let mut all = Stats::default();
    let mut cond: std::collections::BTreeMap<String, Stats> = Default::default();
    for row in outcomes(archive) {
        let (stamp, ref_stamp, o) = (row.stamp, row.ref_stamp, &row.outcome);
        all.frames += 1;
        let accepted = o["status"] == "accepted";
        let heading = o["alignment"]["heading_from"]
            .as_str()
            .filter(|h| !h.is_empty())
            .unwrap_or("rejected")
            .to_string();
        let c = cond.entry(format!("  heading from {heading}")).or_default();
        c.frames += 1;
        if !accepted {
            let why = o["kind"].as_str().unwrap_or("?").to_string();
            *all.reasons.entry(why).or_default() += 1;
            continue;
        }
        all.accepted += 1;
        c.accepted += 1;
        let (Some(ts), Some(tr)) = (by_stamp.get(&stamp), by_stamp.get(&ref_stamp)) else {
            continue;
        };
        let Some(m) = o["alignment"]["transform"].as_array() else {
            continue;
        };
        let g = |i: usize, j: usize| m[i][j].as_f64().unwrap_or(f64::NAN);
        // True scan-ground → reference-ground: through both frames' ground fits and true
        // camera poses; without the fits, from the level poses (approximate by h·sin(tilt)).
        let want: nalgebra::Matrix4<f64> = match grounds(o) {
            Some(g) => true_reference_from_scan(ts, tr, &g),
            None => pose(ts).into_frame_of(&pose(tr)).to_homogeneous(),
        };
        let (ex, ey) = (g(0, 3) - want[(0, 3)], g(1, 3) - want[(1, 3)]);
        let yaw_est = g(1, 0).atan2(g(0, 0));
        let yaw_true = want[(1, 0)].atan2(want[(0, 0)]);
        let dyaw = (yaw_est - yaw_true + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        let what = format!(
            "frame {stamp} (ref {ref_stamp}) x {:+.1} y {:+.1} mm, yaw {:+.2}°; {}",
            1e3 * ex,
            1e3 * ey,
            dyaw.to_degrees(),
            o["alignment"]["note"].as_str().unwrap_or("")
        );
        for st in [&mut all, c] {
            st.err_m.push(ex.hypot(ey));
            st.err_deg.push(dyaw.to_degrees().abs());
        }
        all.frames_by_error.push((ex.hypot(ey), what));
    }
    (all, cond.into_iter().collect())
}

/// Each destructive sample through `haulm volume`: the unsegmented removed volume against
/// the simulator's truth over the cells both frames see (what a pipeline can measure; the
/// whole plants' where the truth file predates it), per sample, and the median and largest
/// |error| per kind of pair; the error against the whole plants' volume beside it.
fn samples(name: &str, sim: &Path, truth: &Truth) {
    let mut errs: std::collections::BTreeMap<&str, (Vec<f64>, Vec<f64>)> = Default::default();
    for smp in &truth.samples {
        let o = run(
            &[
                "volume".into(),
                s(&sim.join(&smp.before_scan)),
                s(&sim.join(&smp.after_scan)),
                "--json".into(),
            ],
            None,
        );
        let kind = if smp.moving { "moving" } else { "standing" };
        let v: Option<serde_json::Value> = serde_json::from_slice(&o.stdout).ok();
        let got = v
            .as_ref()
            .and_then(|v| v["unsegmented_sum_of_columns_l"].as_f64());
        let seen = smp.removed_volume_in_view_l.unwrap_or(smp.removed_volume_l);
        let e = got.map_or(f64::INFINITY, |g| g / seen - 1.0);
        let e_whole = got.map_or(f64::INFINITY, |g| g / smp.removed_volume_l - 1.0);
        println!(
            "  sample {} ({kind}): truth {:.2} L in view ({:.2} L whole), unsegmented {} \
             ({:+.1} %, {:+.1} % of the whole)",
            smp.sample_id,
            seen,
            smp.removed_volume_l,
            got.map_or("refused".into(), |g| format!("{g:.2} L")),
            100.0 * e,
            100.0 * e_whole
        );
        let entry = errs.entry(kind).or_default();
        entry.0.push(e.abs());
        entry.1.push(e_whole.abs());
    }
    for (kind, (e, whole)) in errs {
        let max = |e: &[f64]| e.iter().copied().fold(0.0, f64::max);
        println!(
            "{:<44} {} samples, unsegmented |error| median {:.1} %, max {:.1} % \
             (of the whole plants: {:.1} %, {:.1} %)",
            format!("{name} {kind} sample pairs"),
            e.len(),
            100.0 * median(&e),
            100.0 * max(&e),
            100.0 * median(&whole),
            100.0 * max(&whole)
        );
    }
}

fn main() {
    let opts = Options::from_args(&[1]);
    let mut presets: Vec<Option<String>> = opts.presets.iter().cloned().map(Some).collect();
    if presets.is_empty() {
        presets.push(None);
    }
    for preset in &presets {
        for &seed in &opts.seeds {
            let name = format!("{}-seed{seed}", preset.as_deref().unwrap_or("default"));
            let dir = opts.root.join(&name);
            let sim = dir.join("sim");
            let t0 = std::time::Instant::now();
            opts.simulate(&sim, seed, preset.as_deref());
            let truth = Truth::load(&sim.join("truth.json")).expect("truth");
            for (method, flag) in [("fused", "fused"), ("icp-only (gated)", "icp-gated")] {
                let arch = dir.join(format!("archive-{flag}"));
                let ar = Some(arch.as_path());
                plots_and_reference(&sim, &truth, &arch);
                let mut ing = vec!["ingest".to_string()];
                ing.extend(truth.weeks.iter().map(|w| s(&sim.join(&w.bag))));
                run(&ing, ar);
                run(
                    &[
                        "samples".into(),
                        "import".into(),
                        s(&sim.join("samples/samples.csv")),
                    ],
                    ar,
                );
                run(&["calibrate".into()], ar);
                run(
                    &["estimate".into(), "--registration".into(), flag.into()],
                    ar,
                );
                let (all, cond) = evaluate(&truth, &arch);
                println!("{}", all.line(&format!("{name} {method}")));
                if flag == "fused" {
                    for (c, st) in &cond {
                        println!("{}", st.line(c));
                    }
                    println!("  worst frames:");
                    for l in all.worst(3) {
                        println!("{l}");
                    }
                }
                if !all.reasons.is_empty() {
                    println!("  rejected: {:?}", all.reasons);
                }
            }
            samples(&name, &sim, &truth);
            eprintln!("{name}: {:.0} s", t0.elapsed().as_secs_f64());
        }
    }
}
