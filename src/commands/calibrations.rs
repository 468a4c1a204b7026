//! `haulm calibrations`: the calibration versions, oldest first; the newest is current.

use clap::Args;

use super::{Context, Outcome};
use crate::archive::Archive;
use crate::calibration::store;
use crate::{Error, Result};

/// Arguments of `haulm calibrations`.
#[derive(Debug, Args)]
pub struct CalibrationsArgs {
    /// Print every version in full as a JSON array.
    #[arg(long)]
    pub json: bool,
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".into(), |x| format!("{x:.digits$}"))
}

/// The axes a version's choice lies on the grid's edge of, for the listing ("-": none).
fn edge_axes(edges: &[String]) -> String {
    let axes: Vec<&str> = edges
        .iter()
        .map(|e| e.split_whitespace().next().unwrap_or("?"))
        .collect();
    if axes.is_empty() {
        "-".into()
    } else {
        axes.join(",")
    }
}

/// Run `haulm calibrations`.
pub fn run(ctx: &Context, args: CalibrationsArgs) -> Result<Outcome> {
    let archive = Archive::open_existing(&ctx.archive_dir)?;
    let versions = store::versions(&archive)?;
    if args.json {
        let s = serde_json::to_string(&versions)
            .map_err(|e| Error::Other(format!("cannot write JSON: {e}")))?;
        println!("{s}");
        return Ok(Outcome::Success);
    }
    if versions.is_empty() {
        ctx.info("no calibration yet; import samples and run `haulm calibrate`");
        return Ok(Outcome::Success);
    }
    println!(
        "{:>3}  {:<24} {:>6} {:>6} {:<14} {:<5} {:>8} {:>8} {:>6} {:>9} {:>6} {:>9} {:>13}  {:<4}",
        "ver",
        "created",
        "ΔExGR",
        "C_th",
        "volume",
        "small",
        "slope",
        "icpt_g",
        "trR²",
        "trRMSE_g",
        "teR²",
        "teRMSE_g",
        "stand_g/L",
        "edge"
    );
    for v in &versions {
        let c = &v.calibration;
        println!(
            "{:>3}{} {:<24} {:>6} {:>6.0} {:<14} {:<5} {:>8.2} {:>8.2} {:>6} {:>9} {:>6} {:>9} {:>13}  {}",
            v.version,
            if v.current { "*" } else { " " },
            v.created_at,
            c.params.exgr_th,
            c.params.c_th,
            c.params.volume_method.as_str(),
            if c.params.small_clusters { "in" } else { "out" },
            c.fit.slope,
            c.fit.intercept,
            opt(c.train.r2, 3),
            opt(c.train.rmse_g, 2),
            opt(c.test.r2, 3),
            opt(c.test.rmse_g, 2),
            v.stand
                .as_ref()
                .and_then(|s| s.fit.as_ref())
                .map_or("-".into(), |f| format!(
                    "{:.3}±{:.3}",
                    f.ratio_g_per_l, f.se_ratio_g_per_l
                )),
            edge_axes(&c.grid_edge)
        );
    }
    ctx.info("* current; slope and icpt_g: the removal line; stand_g/L: the plots' ratio");
    if versions.iter().any(|v| !v.calibration.grid_edge.is_empty()) {
        ctx.info(
            "edge: the chosen value lies on the search grid's edge after widening, so the best \
             may lie beyond it (`haulm calibrate --params` with a wider [search] grid)",
        );
    }
    Ok(Outcome::Success)
}
