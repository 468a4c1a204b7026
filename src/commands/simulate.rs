//! `haulm simulate`: write a synthetic season of a small potato field.
//!
//! The configuration is a preset ([`crate::sim::preset`], default `demo`), then a TOML
//! file's fields over it (`--config`), then the flags over both.

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use clap::Args;

use super::{Context, Outcome};
use crate::sim::SimConfig;
use crate::sim::preset::{PRESET_HELP, PRESETS, load_toml, preset, to_toml};
use crate::sim::season::{simulate_season_with, validate};

/// Arguments of `haulm simulate`.
#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Directory to write the season into (created if missing).
    #[arg(long, value_name = "DIR", required_unless_present = "print_config")]
    pub out: Option<PathBuf>,
    /// Named configuration to start from.
    #[arg(long, value_name = "NAME", long_help = PRESET_HELP,
          value_parser = clap::builder::PossibleValuesParser::new(PRESETS))]
    pub preset: Option<String>,
    /// A TOML file of simulator settings (any subset of the configuration's fields, e.g.
    /// `camera_height_m = 1.2` or `[layout] ridge_height_m = 0.18`), applied over the
    /// preset; `--print-config` shows every field.
    #[arg(long, value_name = "FILE.toml")]
    pub config: Option<PathBuf>,
    /// Seed: the same seed gives the same bytes (default: the preset's, 1).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Number of monitored plots (two rows each, three plants a row; default: the
    /// preset's, 6).
    #[arg(long)]
    pub plots: Option<usize>,
    /// Number of weekly drives (default: the preset's; demo 10, the others 12).
    #[arg(long)]
    pub weeks: Option<usize>,
    /// Destructive samples on each sampling date (default: the preset's, 3).
    #[arg(long)]
    pub samples_per_date: Option<usize>,
    /// Print the resulting configuration as TOML (what `--config` reads) and exit.
    #[arg(long)]
    pub print_config: bool,
}

/// The configuration the arguments describe.
///
/// # Errors
/// An unknown preset, a configuration file that cannot be read or parsed (named), or a
/// value out of range.
pub fn config(args: &SimulateArgs) -> crate::Result<SimConfig> {
    let mut cfg = preset(args.preset.as_deref().unwrap_or("demo"))?;
    if let Some(path) = &args.config {
        cfg = load_toml(&cfg, path)?;
    }
    if let Some(s) = args.seed {
        cfg.seed = s;
    }
    if let Some(p) = args.plots {
        cfg.plots = p;
    }
    if let Some(w) = args.weeks {
        cfg.weeks = w;
    }
    if let Some(n) = args.samples_per_date {
        cfg.samples_per_date = n;
    }
    validate(&cfg)?;
    Ok(cfg)
}

/// Run `haulm simulate`.
pub fn run(ctx: &Context, args: SimulateArgs) -> crate::Result<Outcome> {
    let cfg = config(&args)?;
    if args.print_config {
        print!("{}", to_toml(&cfg)?);
        return Ok(Outcome::Success);
    }
    let Some(out) = args.out else {
        return Err(crate::Error::Other(
            "simulate: --out DIR is required".into(),
        ));
    };
    let start = Instant::now();
    let total = (1 + cfg.weeks + cfg.sampling.dates * cfg.samples_per_date) as u64;
    let bar = ctx.progress(total, "simulate");
    let done = AtomicU64::new(0);
    let summary = simulate_season_with(&out, &cfg, &|what: &str| {
        done.fetch_add(1, Ordering::Relaxed);
        bar.inc(1);
        ctx.detail(format!("wrote {what}"));
    })?;
    bar.finish_and_clear();
    ctx.info(format!(
        "simulated {} plots × {} weeks ({}), {} samples: {} bags, {} frames, {:.0} MB in {:.1} s → {}",
        cfg.plots,
        cfg.weeks,
        args.preset.as_deref().unwrap_or("demo"),
        summary.samples,
        summary.bags,
        summary.frames,
        summary.bag_bytes as f64 / 1e6,
        start.elapsed().as_secs_f64(),
        out.display()
    ));
    Ok(Outcome::Success)
}
