//! `haulm calibrate`: search the hyper-parameters, fit volume → dry matter, add a version.

use chrono::NaiveDate;
use clap::Args;

use super::{Context, Outcome};
use crate::archive::Archive;
use crate::calibration::run::{self, CalibrateOptions, TestRule, Timing};
use crate::calibration::{CalibrationVersion, Excluded};
use crate::{Error, Result};

/// Arguments of `haulm calibrate`.
#[derive(Debug, Args)]
pub struct CalibrateArgs {
    /// Hold out the samples of this date (YYYY-MM-DD) as the test set.
    #[arg(long, value_name = "DATE", conflicts_with = "test_from")]
    pub test_date: Option<NaiveDate>,
    /// Hold out the samples on or after this date as the test set.
    #[arg(long, value_name = "DATE")]
    pub test_from: Option<NaiveDate>,
    /// Leave a sample out (repeatable; each needs a --reason, in the same order).
    #[arg(long, value_name = "SAMPLE_ID")]
    pub exclude: Vec<String>,
    /// Why the matching --exclude is left out (stored with the version).
    #[arg(long, value_name = "TEXT")]
    pub reason: Vec<String>,
    /// A TOML file with `[search]` (the grid: exgr_th, c_th, volume_methods, small_clusters)
    /// and `[pipeline]` (stage parameters) overriding the report's defaults.
    #[arg(long, value_name = "FILE")]
    pub params: Option<std::path::PathBuf>,
    /// Print the whole calibration as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

/// The `--params` file.
#[derive(Debug, Default, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
struct ParamsFile {
    search: crate::calibration::SearchParams,
    pipeline: crate::pipeline::PipelineParams,
    stand: crate::calibration::stand::StandParams,
}

fn load_params(path: &std::path::Path) -> Result<ParamsFile> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    toml::from_str(&text).map_err(|e| Error::input(path, e.to_string().trim_end().to_string()))
}

/// Run `haulm calibrate`.
pub fn run(ctx: &Context, args: CalibrateArgs) -> Result<Outcome> {
    if args.exclude.len() != args.reason.len() {
        return Err(Error::Other(format!(
            "{} --exclude but {} --reason: give every excluded sample its reason",
            args.exclude.len(),
            args.reason.len()
        )));
    }
    let file = match &args.params {
        Some(p) => load_params(p)?,
        None => ParamsFile::default(),
    };
    let opts = CalibrateOptions {
        test: match (args.test_date, args.test_from) {
            (Some(d), _) => TestRule::Date(d),
            (None, Some(d)) => TestRule::From(d),
            (None, None) => TestRule::Sheet,
        },
        exclude: args
            .exclude
            .iter()
            .zip(&args.reason)
            .map(|(id, why)| Excluded {
                sample_id: id.clone(),
                reason: why.clone(),
            })
            .collect(),
        pipeline: file.pipeline,
        search: file.search,
        stand: file.stand,
    };
    let mut archive = Archive::open_existing(&ctx.archive_dir)?;
    // The options themselves, so a refit (`run-weekly` with a new sheet) can repeat them.
    let params = serde_json::to_string(&opts)
        .map_err(|e| Error::Other(format!("cannot record the options: {e}")))?;
    let run_id = archive.begin_run("calibrate", &params)?;
    let detail = |m: &str| ctx.detail(m);
    let result = run::calibrate(&mut archive, &opts, &detail);
    archive.finish_run(run_id, if result.is_ok() { "success" } else { "error" })?;
    let (v, timing) = result?;
    if args.json {
        let mut out = serde_json::to_value(&v)
            .map_err(|e| Error::Other(format!("cannot write JSON: {e}")))?;
        out["timing"] = serde_json::to_value(timing).unwrap_or_default();
        println!("{out}");
    } else {
        print_summary(&v, &timing);
    }
    Ok(Outcome::Success)
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".into(), |x| format!("{x:.digits$}"))
}

fn print_summary(v: &CalibrationVersion, t: &Timing) {
    let c = &v.calibration;
    let f = &c.fit;
    println!(
        "calibration version {} (current), {} candidates searched on {} samples in {:.1} s \
         (pipeline {:.1} s: {} change clouds computed, {} from the cache; search {:.1} s)",
        v.version,
        c.candidates.len(),
        t.samples,
        t.total_s,
        t.pipeline_s,
        t.change_clouds_computed,
        t.change_clouds_cached,
        t.search_s
    );
    println!(
        "chosen: ΔExGR_th = {}, C_th = {:.0}, {}, small clusters {} (LOOCV RMSE {:.2} g)",
        c.params.exgr_th,
        c.params.c_th,
        c.params.volume_method.as_str(),
        if c.params.small_clusters { "in" } else { "out" },
        c.loocv_rmse_g
    );
    if let Some(r) = c.lodo_rmse_g {
        println!(
            "  chosen by its error on each training date predicted from the others \
             (leave-one-date-out RMSE {r:.2} g), not the LOOCV minimum"
        );
    }
    for w in &c.widened {
        println!("  {w}");
    }
    for e in &c.grid_edge {
        println!(
            "  on the grid's edge: {e}; the best value may lie beyond it (widen the grid in --params)"
        );
    }
    if f.through_origin {
        println!(
            "DM [g] = {:.2} (± {:.2}) g/L · V [L], through the origin, s = {:.2} g, fitted on V \
             in [{:.3}, {:.3}] L",
            f.slope, f.se_slope, f.sigma, f.x_min, f.x_max
        );
        println!(
            "  through the origin: zero volume lies more than {} standard deviations from the \
             training volumes, too far for a line to fix an intercept (a line through them \
             would extrapolate it); cut plants of other sizes on a later date would fix one",
            crate::calibration::ols::ORIGIN_SDS
        );
    } else {
        println!(
            "DM [g] = {:.2} (± {:.2}) + {:.2} (± {:.2}) g/L · V [L], s = {:.2} g, fitted on V \
             in [{:.3}, {:.3}] L",
            f.intercept, f.se_intercept, f.slope, f.se_slope, f.sigma, f.x_min, f.x_max
        );
    }
    // A dry-matter range the training volumes barely span leaves the line's slope to noise:
    // say so, rather than let its test error speak for the pipeline.
    if !f.through_origin && f.slope.abs() < 2.0 * f.se_slope {
        println!(
            "  the slope is within two standard errors of zero: the training volumes span \
             {:.0}–{:.0} L, too little to fix a line; the intercept carries the prediction",
            f.x_min, f.x_max
        );
    }
    println!(
        "train: n = {}, R² = {}, RMSE = {} g;  test: n = {}, R² = {}, RMSE = {} g",
        c.train.n,
        opt(c.train.r2, 3),
        opt(c.train.rmse_g, 2),
        c.test.n,
        opt(c.test.r2, 3),
        opt(c.test.rmse_g, 2)
    );
    match &c.unsegmented.fit {
        Some(u) => println!(
            "unsegmented (fig. 11): DM = {:.2} + {:.2}·V; train R² = {}, RMSE = {} g; test R² \
             = {}, RMSE = {} g",
            u.intercept,
            u.slope,
            opt(c.unsegmented.train.r2, 3),
            opt(c.unsegmented.train.rmse_g, 2),
            opt(c.unsegmented.test.r2, 3),
            opt(c.unsegmented.test.rmse_g, 2)
        ),
        None => println!(
            "unsegmented (fig. 11): not fitted: {}",
            c.unsegmented.reason.as_deref().unwrap_or("unknown")
        ),
    }
    if let Some(s) = &v.stand {
        match &s.fit {
            Some(f) => println!(
                "stand model (plots): DM = {:.3} (± {:.3}) g/L · V over {} canopy shares \
                 ({:.1} s); train RMSE {} g, test RMSE {} g (n = {})",
                f.ratio_g_per_l,
                f.se_ratio_g_per_l,
                f.n,
                t.stand_s,
                opt(s.train.rmse_g, 2),
                opt(s.test.rmse_g, 2),
                s.test.n
            ),
            None => println!(
                "stand model (plots): not fitted: {}; plots use the removal line per plant",
                s.reason.as_deref().unwrap_or("unknown")
            ),
        }
        for x in &s.samples {
            let plants = format!(
                "{} plant{}{}",
                x.plants,
                if x.plants == 1 { "" } else { "s" },
                if x.plants_inferred {
                    ", inferred from the footprint and the plant spacing"
                } else {
                    ""
                }
            );
            match (x.share_l, x.method) {
                (Some(v), Some(m)) => println!(
                    "  {}: canopy share {v:.1} L {} ({plants}){}",
                    x.sample_id,
                    m.as_str(),
                    if x.screened {
                        format!("; {}", x.note)
                    } else {
                        String::new()
                    }
                ),
                _ => println!("no canopy share for {}: {}", x.sample_id, x.note),
            }
        }
    }
    for e in &v.excluded {
        println!("excluded {}: {}", e.sample_id, e.reason);
    }
}
