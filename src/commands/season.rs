//! `haulm season [--plot ID] [--json]`: the weekly series per plot — dry matter with its
//! 95 % interval, growth rate, its change, and the deceleration flag with its reason.
//!
//! The series is that of the latest estimates under the calibration in force (or, before any
//! calibration module is wired, of the latest estimates at all). Flags compare each plot with
//! the rest of the field, so they are computed on the whole field before `--plot` filters.

use std::fmt::Write as _;

use clap::Args;

use super::init::ARCHIVE_NOTE;
use super::{Context, Outcome};
use crate::archive::Archive;
use crate::calibration::calibration_in_force;
use crate::season::estimate::DryMatterModel as _;
use crate::season::job::season_rows;
use crate::season::{SeasonParams, SeasonRow};
use crate::{Error, Result};

/// Arguments of `haulm season`.
#[derive(Debug, Args)]
#[command(after_help = ARCHIVE_NOTE)]
pub struct SeasonArgs {
    /// Only this plot.
    #[arg(long, value_name = "ID")]
    pub plot: Option<String>,
    /// Print a JSON list of plot-weeks instead of the table.
    #[arg(long)]
    pub json: bool,
    /// The series as an older calibration version estimated it (`v1` or `1`; see
    /// `haulm calibrations`) [default: the version in force].
    #[arg(long, value_name = "VERSION")]
    pub calibration: Option<String>,
}

fn num(v: Option<f64>, prec: usize) -> String {
    match v {
        Some(v) => format!("{v:+.prec$}"),
        None => "—".into(),
    }
}

fn pm(v: Option<f64>, s: Option<f64>) -> String {
    match (v, s) {
        (Some(v), Some(s)) => format!("{} ± {:.1}", num(Some(v), 1), s),
        (Some(v), None) => num(Some(v), 1),
        _ => "—".into(),
    }
}

/// The table, one line per plot-week, the reason last.
pub fn table(rows: &[SeasonRow]) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<10} {:<8} {:<10} {:>24} {:>16} {:>16} {:<5} {:>5}  reason",
        "plot", "week", "date", "dm g/m² [95 %]", "rate g/m²/d ±1σ", "delta ±1σ", "flag", "frm"
    );
    for r in rows {
        let dm = if r.dm_g_m2.is_finite() {
            format!(
                "{:.1} [{:.1}–{:.1}]",
                r.dm_g_m2, r.dm_low_g_m2, r.dm_high_g_m2
            )
        } else {
            "—".into()
        };
        let _ = writeln!(
            out,
            "{:<10} {:<8} {:<10} {:>24} {:>16} {:>16} {:<5} {:>5}  {}",
            r.plot_id,
            r.week,
            r.date,
            dm,
            pm(r.growth_rate_g_m2_day, r.growth_rate_sigma_g_m2_day),
            pm(r.growth_delta_g_m2_day, r.growth_delta_sigma_g_m2_day),
            r.flag,
            format!("{}/{}", r.frames_used, r.frames_used + r.frames_rejected),
            r.reason
        );
    }
    out
}

/// Run `haulm season`.
pub fn run(ctx: &Context, args: SeasonArgs) -> Result<Outcome> {
    let archive = Archive::open_existing(&ctx.archive_dir)?;
    if let Some(id) = &args.plot
        && archive.plot(id)?.is_none()
    {
        return Err(Error::Archive {
            path: archive.db_path(),
            reason: format!("no plot {id:?} (see `haulm status`)"),
        });
    }
    let version = match &args.calibration {
        Some(v) => {
            let n: i64 = v.trim_start_matches('v').parse().map_err(|_| {
                Error::Other(format!("--calibration {v}: expected a version such as v2"))
            })?;
            if !crate::calibration::store::versions(&archive)?
                .iter()
                .any(|c| c.version == n)
            {
                return Err(Error::Archive {
                    path: archive.db_path(),
                    reason: format!("no calibration version v{n} (see `haulm calibrations`)"),
                });
            }
            Some(format!("v{n}"))
        }
        None => calibration_in_force(&archive)?.map(|c| c.version()),
    };
    let rows = season_rows(
        &archive,
        version.as_deref(),
        &SeasonParams::default(),
        args.plot.as_deref(),
    )?;
    if args.json {
        let text = serde_json::to_string_pretty(&rows)
            .map_err(|e| Error::Other(format!("cannot encode the season: {e}")))?;
        println!("{text}");
    } else if rows.is_empty() {
        ctx.info("no estimates yet: run `haulm estimate` (or `haulm run-weekly BAGS…`)");
    } else {
        print!("{}", table(&rows));
    }
    Ok(Outcome::Success)
}
