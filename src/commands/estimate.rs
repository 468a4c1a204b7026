//! `haulm estimate [--plot ID] [--json]`: estimate dry matter for every weekly frame that has
//! no estimate under the current calibration version and parameters.
//!
//! Incremental: a second run with nothing new does nothing. A new calibration version (or
//! new parameters, or a new reference) makes every affected frame due again; the old rows
//! stay, traceable. Frames run in parallel (rayon, `--threads`); each plot's reference is
//! prepared once. Exit 1 when any frame estimated by this run was rejected (each reason is
//! counted in the summary and stored with the frame).

use clap::Args;

use super::init::ARCHIVE_NOTE;
use super::{Context, Outcome};
use crate::archive::Archive;
use crate::season::SeasonParams;
use crate::season::due::{estimate_due_with, summary_lines};
use crate::{Error, Result};

/// Arguments of `haulm estimate`.
#[derive(Debug, Args)]
#[command(after_help = ARCHIVE_NOTE)]
pub struct EstimateArgs {
    /// Only this plot.
    #[arg(long, value_name = "ID")]
    pub plot: Option<String>,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// How season pairs are registered: `fused` (GNSS, heading and soil geometry, each
    /// where it observes; the default) or `icp-gated` (the earlier ICP-only method with
    /// trust gates and a GNSS fallback, for comparison).
    #[arg(long, value_name = "METHOD", default_value = "fused", value_parser = ["fused", "icp-gated"])]
    pub registration: String,
}

/// Run `haulm estimate`.
pub fn run(ctx: &Context, args: EstimateArgs) -> Result<Outcome> {
    let archive = Archive::open_existing(&ctx.archive_dir)?;
    let mut season = SeasonParams::default();
    if args.registration == "icp-gated" {
        season.estimate.registration = crate::season::estimate::Registration::IcpGated;
    }
    let s = estimate_due_with(ctx, &archive, args.plot.as_deref(), &season)?;
    if args.json {
        let text = serde_json::to_string_pretty(&s)
            .map_err(|e| Error::Other(format!("cannot encode the summary: {e}")))?;
        println!("{text}");
    } else {
        for line in summary_lines(&s) {
            ctx.info(line);
        }
    }
    Ok(if s.rejected == 0 {
        Outcome::Success
    } else {
        Outcome::SomeFailed
    })
}
