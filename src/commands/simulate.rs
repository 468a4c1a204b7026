//! `haulm simulate`: write a synthetic season of a small potato field.

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use clap::Args;

use super::{Context, Outcome};
use crate::sim::SimConfig;
use crate::sim::season::simulate_season_with;

/// Arguments of `haulm simulate`.
#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Directory to write the season into (created if missing).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Seed: the same seed gives the same bytes.
    #[arg(long, default_value_t = SimConfig::default().seed)]
    pub seed: u64,
    /// Number of plots (two rows each, three plants a row).
    #[arg(long, default_value_t = SimConfig::default().plots)]
    pub plots: usize,
    /// Number of weekly drives.
    #[arg(long, default_value_t = SimConfig::default().weeks)]
    pub weeks: usize,
    /// Destructive samples on each of the two sampling dates.
    #[arg(long, default_value_t = SimConfig::default().samples_per_date)]
    pub samples_per_date: usize,
}

/// Run `haulm simulate`.
pub fn run(ctx: &Context, args: SimulateArgs) -> crate::Result<Outcome> {
    if args.plots == 0 {
        return Err(crate::Error::Other(
            "simulate: --plots must be at least 1".into(),
        ));
    }
    if args.weeks == 0 {
        return Err(crate::Error::Other(
            "simulate: --weeks must be at least 1".into(),
        ));
    }
    let cfg = SimConfig {
        seed: args.seed,
        plots: args.plots,
        weeks: args.weeks,
        samples_per_date: args.samples_per_date,
        ..SimConfig::default()
    };
    let start = Instant::now();
    let total = (1 + cfg.weeks + 2 * cfg.samples_per_date) as u64;
    let bar = ctx.progress(total, "simulate");
    let done = AtomicU64::new(0);
    let summary = simulate_season_with(&args.out, &cfg, &|what: &str| {
        done.fetch_add(1, Ordering::Relaxed);
        bar.inc(1);
        ctx.detail(format!("wrote {what}"));
    })?;
    bar.finish_and_clear();
    ctx.info(format!(
        "simulated {} plots × {} weeks, {} samples: {} bags, {} frames, {:.0} MB in {:.1} s → {}",
        cfg.plots,
        cfg.weeks,
        summary.samples,
        summary.bags,
        summary.frames,
        summary.bag_bytes as f64 / 1e6,
        start.elapsed().as_secs_f64(),
        args.out.display()
    ));
    Ok(Outcome::Success)
}
