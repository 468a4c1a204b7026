//! The season on a trial layout, against the simulator's truth: a measurement run, not a
//! test (`cargo bench --bench trial -- [OPTIONS]`).
//!
//! For each preset and seed it simulates a season and runs the real binary as a user's
//! weeks would: `plots import`, the bare-soil reference, then one `run-weekly` per drive in
//! date order with the sample sheets of the sampling dates reached so far among its paths
//! (so the calibration is refitted as samples arrive), a last `run-weekly` with the sheets of
//! sampling dates after the last drive (no bag: the lab's results arriving later), and
//! finally `season --json`. Then it
//! prints, per season:
//!
//! - the weekly dry matter's median |error| over the monitored plots, per week, and the
//!   median of those from the third week on; the healthy plots' median signed error per
//!   week;
//! - plot-weeks with a frame over the plot against plot-weeks with a value;
//! - for each blighted plot (kind and onset), the scan at which it was first flagged
//!   (`watch` or `alert`), counted from the first scan on or after the onset;
//! - for each healthy plot, its `watch` weeks and any `alert` before senescence;
//! - the calibration versions made and the current one's test RMSE, of the removal line
//!   and of the stand model (the ratio the season applies when it is fitted); the removal
//!   line's test RMSE per test date beside its floor: the same line fitted on the true
//!   in-view volumes of the same training samples.
//!
//! Options: `--preset NAME` (repeatable), `--seeds 11,12`, `--plots N`, `--weeks N`,
//! `--samples-per-date N`, `--keep DIR` (keep the seasons and archives).

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use haulm::sim::truth::Truth;
use haulm::stats::median;

mod common;
use common::{Options, plots_and_reference, s};

/// [`common::run`], exit 3 ("done, some frames rejected") being measured, not fatal.
fn run(args: &[String], archive: Option<&Path>) -> std::process::Output {
    common::run(args, archive, |c| matches!(c, Some(0) | Some(3)))
}

/// One season row of `haulm season --json`, as far as this run reads it.
struct Row {
    dm_g_m2: f64,
    flag: String,
}

fn season_rows(archive: &Path) -> BTreeMap<(String, String), Row> {
    let o = run(&["season".into(), "--json".into()], Some(archive));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("season json");
    v.as_array()
        .expect("season rows")
        .iter()
        .map(|r| {
            let key = (
                r["plot_id"].as_str().unwrap_or("").to_string(),
                r["date"].as_str().unwrap_or("").to_string(),
            );
            let row = Row {
                dm_g_m2: r["dm_g_m2"].as_f64().unwrap_or(f64::NAN),
                flag: r["flag"].as_str().unwrap_or("").to_string(),
            };
            (key, row)
        })
        .collect()
}

/// A sheet's sampling date, from the simulator's per-date file name `samples-YYYY-MM-DD.csv`.
fn sheet_date(sheet: &str) -> Option<&str> {
    let stem = Path::new(sheet).file_stem()?.to_str()?;
    stem.strip_prefix("samples-")
}

fn season(name: &str, sim: &Path, arch: &Path) {
    let truth = Truth::load(&sim.join("truth.json")).expect("truth");
    let ar = Some(arch);
    plots_and_reference(sim, &truth, arch);
    // Sheets arrive from the lab after their sampling date: each drive's run takes the
    // sheets dated up to it that were not given before.
    let mut given: BTreeSet<String> = BTreeSet::new();
    let sheets: Vec<String> = if truth.sample_sheets.is_empty() {
        vec!["samples/samples.csv".into()]
    } else {
        truth.sample_sheets.clone()
    };
    for (i, w) in truth.weeks.iter().enumerate() {
        let last = i + 1 == truth.weeks.len();
        let mut paths = vec![s(&sim.join(&w.bag))];
        for sh in &sheets {
            let due = match sheet_date(sh) {
                Some(d) => d <= w.date.as_str(),
                None => last,
            };
            if due && given.insert(sh.clone()) {
                paths.push(s(&sim.join(sh)));
            }
        }
        let mut a = vec!["run-weekly".to_string(), "-q".into()];
        a.extend(paths);
        run(&a, ar);
    }
    // A sampling date after the last drive: its sheet comes from the lab later, and the
    // user's next run (without a new bag) imports it and refits.
    let late: Vec<String> = sheets
        .iter()
        .filter(|sh| given.insert((*sh).clone()))
        .map(|sh| s(&sim.join(sh)))
        .collect();
    if !late.is_empty() {
        let mut a = vec!["run-weekly".to_string(), "-q".into()];
        a.extend(late);
        run(&a, ar);
    }
    let rows = season_rows(arch);

    // Dry matter per week over the monitored plots (sampling plots are in no week's plots),
    // and the healthy plots' median signed error (a bias the |error| hides: senescence).
    let blighted: BTreeSet<&str> = truth.blight.iter().map(|b| b.plot_id.as_str()).collect();
    let (mut weekly, mut healthy_bias) = (Vec::new(), Vec::new());
    let (mut with_frame, mut with_value) = (0usize, 0usize);
    let mut missing = Vec::new();
    for w in &truth.weeks {
        let scanned: BTreeSet<&str> = w
            .frames
            .iter()
            .filter_map(|f| f.plot_id.as_deref())
            .collect();
        let (mut ape, mut signed) = (Vec::new(), Vec::new());
        for p in &w.plots {
            let r = rows.get(&(p.plot_id.clone(), w.date.clone()));
            let value = r.map(|r| r.dm_g_m2).filter(|v| v.is_finite());
            if scanned.contains(p.plot_id.as_str()) {
                with_frame += 1;
                if value.is_some() {
                    with_value += 1;
                } else {
                    missing.push(format!("{} {}", p.plot_id, w.date));
                }
            }
            if let Some(v) = value.filter(|_| p.dm_g_m2 > 0.0) {
                ape.push(100.0 * (v - p.dm_g_m2).abs() / p.dm_g_m2);
                if !blighted.contains(p.plot_id.as_str()) {
                    signed.push(100.0 * (v - p.dm_g_m2) / p.dm_g_m2);
                }
            }
        }
        weekly.push(median(&ape));
        healthy_bias.push(median(&signed));
    }
    let from3: Vec<f64> = weekly
        .iter()
        .skip(2)
        .copied()
        .filter(|v| v.is_finite())
        .collect();
    println!(
        "{name}: weekly DM median |error| {} ; from week 3: median {:.1} %, max {:.1} %",
        weekly
            .iter()
            .map(|e| format!("{e:.1}"))
            .collect::<Vec<_>>()
            .join(" "),
        median(&from3),
        from3.iter().copied().fold(f64::NAN, f64::max)
    );
    println!(
        "{name}: healthy plots' weekly DM median signed error {} (%)",
        healthy_bias
            .iter()
            .map(|e| format!("{e:+.1}"))
            .collect::<Vec<_>>()
            .join(" ")
    );
    println!(
        "{name}: plot-weeks with a frame {with_frame}, with a value {with_value}{}",
        if missing.is_empty() {
            String::new()
        } else {
            format!(" (missing: {})", missing.join(", "))
        }
    );

    // Blight: the scan (1 = first on or after onset) of the first watch/alert.
    let flag_of = |plot: &str, date: &str| {
        rows.get(&(plot.to_string(), date.to_string()))
            .map_or("-", |r| r.flag.as_str())
            .to_string()
    };
    for b in &truth.blight {
        let after: Vec<&str> = truth
            .weeks
            .iter()
            .filter(|w| w.date >= b.onset_date)
            .map(|w| w.date.as_str())
            .collect();
        let first = after
            .iter()
            .position(|d| matches!(flag_of(&b.plot_id, d).as_str(), "watch" | "alert"));
        let series: Vec<String> = after.iter().map(|d| flag_of(&b.plot_id, d)).collect();
        println!(
            "{name}: blighted {} ({:?}, onset {}): {} [{}]",
            b.plot_id,
            b.kind,
            b.onset_date,
            first.map_or("never flagged".into(), |k| format!(
                "flagged at scan {}",
                k + 1
            )),
            series.join(" ")
        );
    }
    let mut healthy_watch = 0;
    let mut healthy_alert = Vec::new();
    let mut max_watch = 0;
    for p in truth.plots.iter().filter(|p| p.role != "sampling") {
        if blighted.contains(p.plot_id.as_str()) {
            continue;
        }
        let mut watches = 0;
        for w in &truth.weeks {
            let senescent = w
                .plots
                .iter()
                .find(|q| q.plot_id == p.plot_id)
                .is_some_and(|q| q.senescence > 0.0);
            match flag_of(&p.plot_id, &w.date).as_str() {
                "watch" => watches += 1,
                "alert" if !senescent => healthy_alert.push(format!("{} {}", p.plot_id, w.date)),
                _ => {}
            }
        }
        healthy_watch += watches;
        max_watch = max_watch.max(watches);
    }
    println!(
        "{name}: healthy plots: {healthy_watch} watch weeks (at most {max_watch} on one plot), alerts before senescence: {}",
        if healthy_alert.is_empty() {
            "none".to_string()
        } else {
            healthy_alert.join(", ")
        }
    );
    let o = run(&["calibrations".into(), "--json".into()], ar);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap_or_default();
    let versions = v.as_array().map_or(0, |a| a.len());
    let current = v
        .as_array()
        .and_then(|a| a.iter().find(|c| c["current"] == true).or(a.last()))
        .cloned()
        .unwrap_or_default();
    let g = |v: &serde_json::Value| v.as_f64().map_or("–".into(), |x| format!("{x:.1}"));
    println!(
        "{name}: calibration versions {versions}; current test RMSE {} g (removal line), {} g \
         (stand model)",
        g(&current["test"]["rmse_g"]),
        g(&current["stand"]["test"]["rmse_g"])
    );
    removal_by_date(name, &truth, &current);
}

/// The current removal line's test RMSE per test date, beside the floor a perfect volume
/// would reach: the same line (`LinearFit::fit_removal`) fitted on the same training
/// samples' true in-view volumes, predicting the same test samples. What is above the floor
/// is measurement; the floor itself is how well volume alone predicts these plants' dry
/// matter (it rises in senescence, where leaves are shed and the canopy's extent is kept).
fn removal_by_date(name: &str, truth: &Truth, current: &serde_json::Value) {
    let Some(samples) = current["samples"].as_array() else {
        return;
    };
    let seen = |id: &str| {
        truth.samples.iter().find(|t| t.sample_id == id).map(|t| {
            (
                t.removed_volume_in_view_l.unwrap_or(t.removed_volume_l),
                t.removed_dm_g,
            )
        })
    };
    let of_role = |role: &'static str| {
        samples
            .iter()
            .filter(move |x| x["role"] == role)
            .filter_map(move |x| {
                let id = x["sample_id"].as_str()?;
                let (v, dm) = seen(id)?;
                Some((
                    x["date"].as_str()?.to_string(),
                    v,
                    dm,
                    x["predicted_g"].as_f64()?,
                ))
            })
    };
    let (xs, ys): (Vec<f64>, Vec<f64>) = of_role("train").map(|(_, v, dm, _)| (v, dm)).unzip();
    let Ok(perfect) = haulm::calibration::ols::LinearFit::fit_removal(&xs, &ys) else {
        return;
    };
    let mut by_date: BTreeMap<String, (Vec<f64>, Vec<f64>)> = BTreeMap::new();
    for (date, v, dm, predicted) in of_role("test") {
        let e = by_date.entry(date).or_default();
        e.0.push(predicted - dm);
        e.1.push(perfect.predict(v) - dm);
    }
    let rmse = |e: &[f64]| (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt();
    let parts: Vec<String> = by_date
        .iter()
        .map(|(d, (h, f))| {
            format!(
                "{d} (n {}): {:.1} g, floor {:.1} g",
                h.len(),
                rmse(h),
                rmse(f)
            )
        })
        .collect();
    println!(
        "{name}: removal line test RMSE by date, haulm against a perfect volume's floor: {}",
        parts.join("; ")
    );
}

fn main() {
    let opts = Options::from_args(&[11]);
    let mut presets = opts.presets.clone();
    if presets.is_empty() {
        presets.push("sampling-plots".into());
    }
    for preset in &presets {
        for &seed in &opts.seeds {
            let name = format!("{preset}-seed{seed}");
            let dir = opts.root.join(&name);
            let sim = dir.join("sim");
            let t0 = std::time::Instant::now();
            if !sim.join("truth.json").exists() {
                opts.simulate(&sim, seed, Some(preset));
            }
            let arch = dir.join("archive");
            if arch.exists() {
                std::fs::remove_dir_all(&arch).expect("clear the previous archive");
            }
            season(&name, &sim, &arch);
            eprintln!("{name}: {:.0} s", t0.elapsed().as_secs_f64());
        }
    }
}
