//! `haulm bench`: the whole pipeline on one full-resolution (544 × 1024) simulated pair,
//! median wall time per stage with one thread and with all threads, and peak memory.
//!
//! The pair is the analytic plant-removal scene of [`crate::pipeline::synthetic`] (ridged
//! soil, a 0.25 m dome plant, depth noise and missing pixels; with `--moving`, the after
//! camera 0.3 m along the row and rotated 1°), so the figures do not depend on any bag.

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
}

/// Peak resident memory of this process (`VmHWM`), MiB, where /proc has it.
pub fn peak_memory_mib() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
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

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Run `haulm bench`.
pub fn run(ctx: &Context, args: BenchArgs) -> Result<Outcome> {
    let p = read_params(args.params.as_ref())?;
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
        for i in 0..=repeat {
            let r = pool.install(|| pipeline::run_pair(&before, &after, &p))?;
            if i > 0 {
                runs.push(r.stages_ms.clone());
            }
            last = Some(r);
        }
        let names: Vec<String> = runs[0].iter().map(|s| s.0.clone()).collect();
        let med: Vec<(String, f64)> = names
            .iter()
            .enumerate()
            .map(|(k, n)| {
                let mut v: Vec<f64> = runs.iter().map(|r| r[k].1).collect();
                (n.clone(), median(&mut v))
            })
            .collect();
        tables.push((threads, med));
    }
    let r = last.ok_or_else(|| Error::Other("bench: no run".into()))?;
    let peak = peak_memory_mib();
    if args.json {
        let t: Vec<_> = tables
            .iter()
            .map(|(n, m)| json!({"threads": n, "median_ms": m.iter().map(|(k, v)| (k.clone(), json!(v))).collect::<serde_json::Map<_, _>>()}))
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
    for (n, _) in &tables {
        print!(
            "{:>12}",
            format!("{n} thread{}", if *n == 1 { "" } else { "s" })
        );
    }
    println!();
    for k in 0..tables[0].1.len() {
        print!("{:<30}", tables[0].1[k].0);
        for (_, m) in &tables {
            print!("{:>12.1}", m[k].1);
        }
        println!();
    }
    match peak {
        Some(m) => println!("peak memory (VmHWM): {m:.0} MiB"),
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
