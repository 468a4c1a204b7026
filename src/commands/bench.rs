//! `haulm bench`: the whole pipeline on one full-resolution (544 × 1024) simulated pair,
//! median wall time per stage with one thread and with all threads, and peak memory.
//!
//! The pair is the analytic plant-removal scene of [`crate::pipeline::synthetic`] (ridged
//! soil, a 0.25 m dome plant, depth noise and missing pixels; with `--moving`, the after
//! camera 0.3 m along the row and rotated 1°), so the figures do not depend on any bag.
//! Besides the wall-time medians it reports the process CPU time per pair (user + sys over
//! all threads, from `/proc/self/stat`) — on a loaded machine the wall time mostly measures
//! the other processes, the CPU time does not — and the speedup of all threads over one.
//!
//! `--sim-samples N` instead runs the field simulator's destructive samples
//! ([`crate::sim::sample_pair`]: full frames with stereo noise, missing depth and wind)
//! for seeds 1..=N, the stationary and the moving date, and prints per sample the truth's
//! removed volume beside haulm's volumes: segmented sum of columns and convex hull, and the
//! unsegmented sum of columns over the whole change cloud and over the sample's region (the
//! removed plants' footprint, [`crate::sim::SamplePair::removed_footprint`]).

use std::path::PathBuf;

use clap::Args;
use serde_json::json;

use super::{Context, Outcome};
use crate::pipeline::synthetic::{Camera, Noise, plant_pair};
use crate::pipeline::{self, PipelineParams};
use crate::{Error, Result};

/// Arguments of `haulm bench`.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Timed runs per thread setting (the median is reported).
    #[arg(long, default_value_t = 7)]
    pub repeat: usize,
    /// Move the "after" camera (0.3 m along y, 1° yaw), like the report's 16 August.
    #[arg(long)]
    pub moving: bool,
    /// Pipeline parameters (TOML); any subset, unknown keys are an error.
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Instead of timing, run the simulator's samples for seeds 1..=N (stationary and
    /// moving) and print the truth beside haulm's volumes.
    #[arg(long, value_name = "N")]
    pub sim_samples: Option<u64>,
    /// With `--sim-samples`: an ideal sensor and no wind (isolates the pipeline's own
    /// losses from the sensor's).
    #[arg(long, requires = "sim_samples")]
    pub ideal: bool,
}

/// CPU time (user + sys, all threads) of this process so far, seconds, where /proc has it.
pub fn cpu_seconds() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name (which may contain spaces): utime and
    // stime are fields 14 and 15 of the whole line, i.e. 12 and 13 after ")".
    let rest = s.get(s.rfind(')')? + 1..)?;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    // USER_HZ is 100 on every Linux ABI haulm runs on.
    Some(ticks / 100.0)
}

/// Peak resident memory of this process (`VmHWM`), MiB, where /proc has it.
pub fn peak_memory_mib() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// Reset this process's peak resident memory to its current size (Linux ≥ 4.0:
/// `/proc/self/clear_refs` ← 5), so [`peak_memory_mib`] then measures what follows.
/// Returns whether it worked.
pub fn reset_peak_memory() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

/// Read a `--params` TOML file.
pub fn read_params(path: Option<&PathBuf>) -> Result<PipelineParams> {
    let Some(path) = path else {
        return Ok(PipelineParams::default());
    };
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let p: PipelineParams = toml::from_str(&text).map_err(|e| Error::input(path, e.to_string()))?;
    p.validate()
        .map_err(|e| Error::input(path, e.to_string()))?;
    Ok(p)
}

/// Run `haulm bench`.
pub fn run(ctx: &Context, args: BenchArgs) -> Result<Outcome> {
    let p = read_params(args.params.as_ref())?;
    if let Some(n) = args.sim_samples {
        return sim_samples(ctx, n, &p, args.json, !args.ideal);
    }
    let repeat = args.repeat.max(1);
    let noise = Noise {
        depth_sigma_m: 0.003,
        missing: 0.03,
        seed: 1,
    };
    let mut after_cam = Camera::s21();
    if args.moving {
        after_cam.y = 0.3;
        after_cam.yaw = 1f64.to_radians();
    }
    ctx.info("rendering a 544 × 1024 pair…");
    let (before, after, truth_l) = plant_pair(&noise, &after_cam);
    let all = rayon::current_num_threads();
    let mut settings = vec![1usize];
    if all > 1 {
        settings.push(all);
    }
    let mut tables = Vec::new();
    let mut last = None;
    for &threads in &settings {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|e| Error::Other(format!("bench: thread pool: {e}")))?;
        let mut runs: Vec<Vec<(String, f64)>> = Vec::new();
        // One untimed warm-up run, then `repeat` timed ones.
        let mut cpu0 = None;
        // The peak of the runs only (the rendered pair stays resident, counted in it).
        let reset = reset_peak_memory();
        for i in 0..=repeat {
            if i == 1 {
                cpu0 = cpu_seconds();
            }
            // The previous result is dropped first: one pair's memory at a time.
            drop(last.take());
            let mut times = pipeline::StageTimes::new();
            let r = pool
                .install(|| pipeline::run_pair_timed(&before, &after, &p, &mut times))?
                .0;
            if i > 0 {
                runs.push(times.iter().map(|(k, v)| (k.to_string(), v)).collect());
            }
            last = Some(r);
        }
        let cpu_ms = match (cpu0, cpu_seconds()) {
            (Some(a), Some(b)) => Some((b - a) * 1e3 / repeat as f64),
            _ => None,
        };
        let names: Vec<String> = runs[0].iter().map(|s| s.0.clone()).collect();
        let med: Vec<(String, f64)> = names
            .iter()
            .enumerate()
            .map(|(k, n)| {
                let v: Vec<f64> = runs.iter().map(|r| r[k].1).collect();
                (n.clone(), crate::stats::median(&v))
            })
            .collect();
        let peak_runs = if reset { peak_memory_mib() } else { None };
        tables.push((threads, med, cpu_ms, peak_runs));
    }
    let total = |m: &[(String, f64)]| m.iter().find(|s| s.0 == "total").map(|s| s.1);
    // Wall-time speedup of each setting over one thread (1.0 for the first row).
    let base = total(&tables[0].1);
    let speedup: Vec<Option<f64>> = tables.iter().map(|t| Some(base? / total(&t.1)?)).collect();
    let r = last.ok_or_else(|| Error::Other("bench: no run".into()))?;
    // The larger setting's peak of the runs, else (no reset) the process's whole peak.
    let peak = tables
        .iter()
        .filter_map(|t| t.3)
        .reduce(f64::max)
        .or_else(peak_memory_mib);
    if args.json {
        let t: Vec<_> = tables
            .iter()
            .zip(&speedup)
            .map(|((n, m, cpu, peak_runs), su)| json!({
                "threads": n,
                "median_ms": m.iter().map(|(k, v)| (k.clone(), json!(v))).collect::<serde_json::Map<_, _>>(),
                "cpu_ms_per_pair": cpu,
                "speedup_vs_1_thread": su,
                "peak_memory_mib_runs": peak_runs,
            }))
            .collect();
        let out = json!({
            "pixels": before.depth.metres.len(),
            "repeat": repeat,
            "moving": args.moving,
            "timings": t,
            "peak_memory_mib": peak,
            "truth_removed_l": truth_l,
            "volumes": r.volumes,
            "icp": r.icp,
            "counts": r.counts,
        });
        println!(
            "{}",
            serde_json::to_string_pretty(&out).map_err(|e| Error::Other(e.to_string()))?
        );
        return Ok(Outcome::Success);
    }
    println!(
        "haulm bench: 544×1024 pair{}, median of {repeat} runs",
        if args.moving { " (moving)" } else { "" }
    );
    print!("{:<30}", "stage (ms)");
    for (n, _, _, _) in &tables {
        print!(
            "{:>12}",
            format!("{n} thread{}", if *n == 1 { "" } else { "s" })
        );
    }
    println!();
    for k in 0..tables[0].1.len() {
        print!("{:<30}", tables[0].1[k].0);
        for (_, m, _, _) in &tables {
            print!("{:>12.1}", m[k].1);
        }
        println!();
    }
    print!("{:<30}", "CPU per pair (user+sys)");
    for (_, _, cpu, _) in &tables {
        match cpu {
            Some(c) => print!("{c:>12.1}"),
            None => print!("{:>12}", "?"),
        }
    }
    println!();
    print!("{:<30}", "speedup vs 1 thread (wall)");
    for su in &speedup {
        match su {
            Some(s) => print!("{:>11.2}×", s),
            None => print!("{:>12}", "?"),
        }
    }
    println!();
    print!("{:<30}", "peak memory of the runs (MiB)");
    for (_, _, _, pk) in &tables {
        match pk {
            Some(m) => print!("{m:>12.0}"),
            None => print!("{:>12}", "?"),
        }
    }
    println!();
    match peak {
        Some(m) => {
            println!("peak memory (VmHWM of the runs, the rendered pair resident): {m:.0} MiB")
        }
        None => println!("peak memory: unknown (no /proc/self/status)"),
    }
    let v = r.volumes;
    println!(
        "truth {truth_l:.3} L; sum of columns {:.3} L, convex hull {:.3} L, unsegmented {:.3} L",
        v.sum_of_columns_l, v.convex_hull_l, v.unsegmented_sum_of_columns_l
    );
    println!(
        "ICP: {} iterations, fitness {:.3}, RMSE {:.2} mm, coarse shift [{:.3}, {:.3}] m",
        r.icp.iterations,
        r.icp.fitness,
        1e3 * r.icp.inlier_rmse_m,
        r.icp.coarse_shift_m[0],
        r.icp.coarse_shift_m[1]
    );
    Ok(Outcome::Success)
}

/// One simulated sample through the pipeline.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SimSampleRow {
    /// Simulator seed.
    pub seed: u64,
    /// Whether the robot moved between the frames (the 16 August case).
    pub moving: bool,
    /// The truth's removed canopy volume, litres.
    pub truth_l: f64,
    /// Segmented sum of columns (3.4, the default), litres.
    pub sum_of_columns_l: f64,
    /// Segmented convex hull (3.4), litres.
    pub convex_hull_l: f64,
    /// Unsegmented sum of columns over the whole change cloud (4.2), litres.
    pub unsegmented_l: f64,
    /// Unsegmented sum of columns over the sample's region (the removed plants' footprint
    /// with the simulator's 2 cm margin), litres.
    pub unsegmented_region_l: f64,
    /// ICP fitness.
    pub icp_fitness: f64,
    /// The coarse search's xy shift, metres.
    pub coarse_shift_m: [f64; 2],
}

fn sim_samples(
    ctx: &Context,
    n: u64,
    p: &PipelineParams,
    json_out: bool,
    noise: bool,
) -> Result<Outcome> {
    let mut rows = Vec::new();
    for moving in [false, true] {
        for seed in 1..=n.max(1) {
            ctx.info(format!(
                "simulating sample seed {seed}{}…",
                if moving { " (moving)" } else { "" }
            ));
            let s = crate::sim::sample_pair(&crate::sim::SamplePairOptions {
                seed,
                moving,
                noise,
                ..Default::default()
            });
            let r = pipeline::run_pair(&s.before, &s.after, p)?;
            let f = s.removed_footprint;
            let region = (0..r.change.len()).filter(|&i| {
                let [x, y] = r.change.xy[i];
                x >= f[0] && x <= f[1] && y >= f[2] && y <= f[3]
            });
            rows.push(SimSampleRow {
                seed,
                moving,
                truth_l: s.removed_volume_l,
                sum_of_columns_l: r.volumes.sum_of_columns_l,
                convex_hull_l: r.volumes.convex_hull_l,
                unsegmented_l: r.volumes.unsegmented_sum_of_columns_l,
                unsegmented_region_l: pipeline::sum_of_columns_l(&r.change, region),
                icp_fitness: r.icp.fitness,
                coarse_shift_m: r.icp.coarse_shift_m,
            });
        }
    }
    let rel = |v: f64, t: f64| if t > 0.0 { (v - t) / t } else { f64::NAN };
    let med = |f: &dyn Fn(&SimSampleRow) -> f64| {
        let v: Vec<f64> = rows.iter().map(|r| rel(f(r), r.truth_l).abs()).collect();
        crate::stats::median(&v)
    };
    let summary = json!({
        "median_abs_rel_error": {
            "sum_of_columns": med(&|r| r.sum_of_columns_l),
            "convex_hull": med(&|r| r.convex_hull_l),
            "unsegmented": med(&|r| r.unsegmented_l),
            "unsegmented_region": med(&|r| r.unsegmented_region_l),
        }
    });
    if json_out {
        let out = json!({ "samples": rows, "summary": summary, "params": p });
        println!(
            "{}",
            serde_json::to_string_pretty(&out).map_err(|e| Error::Other(e.to_string()))?
        );
        return Ok(Outcome::Success);
    }
    println!(
        "| seed | date | truth L | segmented SoC L (err) | hull L (err) | unsegmented SoC L (err) | unsegmented, region L (err) |"
    );
    println!("|---|---|---|---|---|---|---|");
    for r in &rows {
        let c = |v: f64| format!("{v:.2} ({:+.1} %)", 100.0 * rel(v, r.truth_l));
        println!(
            "| {} | {} | {:.2} | {} | {} | {} | {} |",
            r.seed,
            if r.moving { "moving" } else { "stationary" },
            r.truth_l,
            c(r.sum_of_columns_l),
            c(r.convex_hull_l),
            c(r.unsegmented_l),
            c(r.unsegmented_region_l),
        );
    }
    println!("median |error|: {}", summary["median_abs_rel_error"]);
    Ok(Outcome::Success)
}
