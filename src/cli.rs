//! Command-line interface: the clap types and the single dispatch.
//!
//! Each verb's arguments live beside its implementation in `commands/<verb>.rs`; this file
//! only lists them, so `haulm --help` is the table of contents.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

use crate::commands::{self, Context, Outcome, Verbosity};

/// The exit codes, for `--help` and the README: cron and systemd can tell them apart.
pub const EXIT_CODES: &str = "Exit status:
  0  all went well
  1  an error: nothing was done (the message names the file or archive and the reason)
  2  usage: unknown command, bad or missing arguments
  3  done, but some inputs failed or frames were rejected (each named on stderr)

With -q only routine lines and progress are silenced: errors (stderr) and, from run-weekly,
the plots on watch or alert (stdout) are always printed.";

/// Season-long potato growth monitoring from MultiSense S21 stereo scans.
#[derive(Debug, Parser)]
#[command(name = "haulm", version, about, propagate_version = true, after_help = EXIT_CODES)]
pub struct Cli {
    /// Archive directory [default: $HAULM_ARCHIVE, else ./haulm-archive].
    #[arg(long, global = true, env = "HAULM_ARCHIVE", value_name = "DIR")]
    pub archive: Option<PathBuf>,
    /// Worker threads for parallel stages [default: all cores].
    #[arg(long, global = true, value_name = "N")]
    pub threads: Option<usize>,
    /// Quiet: no progress or routine lines; errors, and run-weekly's flagged plots, still print.
    #[arg(short, long, global = true, conflicts_with = "verbose")]
    pub quiet: bool,
    /// Print more detail (repeat for more).
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    pub verbose: u8,
    /// The command to run.
    #[command(subcommand)]
    pub command: Command,
}

/// Every command haulm knows.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Show a bag's topics, time span and the frames haulm finds in it.
    Inspect(commands::inspect::InspectArgs),
    /// Write a synthetic season of a small potato field (bags, plots, samples, truth).
    Simulate(commands::simulate::SimulateArgs),
    /// Run the report's pipeline on two bags: change cloud and removed volume.
    Volume(commands::volume::VolumeArgs),
    /// Time each pipeline stage on a full-resolution simulated frame pair.
    Bench(commands::bench::BenchArgs),
    /// Create an archive.
    Init(commands::init::InitArgs),
    /// Import plot polygons (GeoJSON) into the archive.
    Plots(commands::plots::PlotsArgs),
    /// Ingest bags (files or directories) into the archive.
    Ingest(commands::ingest::IngestArgs),
    /// Show plots, references, bags, frames and recent runs of the archive.
    Status(commands::status::StatusArgs),
    /// Import destructive samples (CSV) into the archive.
    Samples(commands::samples::SamplesArgs),
    /// Search hyper-parameters and fit volume → dry matter on the samples.
    Calibrate(commands::calibrate::CalibrateArgs),
    /// List calibration versions.
    Calibrations(commands::calibrations::CalibrationsArgs),
    /// Estimate dry matter for every weekly frame not yet estimated.
    Estimate(commands::estimate::EstimateArgs),
    /// Print the weekly series: dry matter, growth rate, delta, flag.
    Season(commands::season::SeasonArgs),
    /// The weekly job: ingest new bags, estimate, render reports.
    RunWeekly(commands::run_weekly::RunWeeklyArgs),
    /// Render the HTML reports.
    Report(commands::report::ReportArgs),
    /// Export the season as CSV, GeoJSON or a GeoPackage.
    Export(commands::export::ExportArgs),
    /// Simulate a season and run it end to end, with a report to open.
    Demo(commands::demo::DemoArgs),
}

/// Parse, run, and turn the outcome into an exit code.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let ctx = Context {
        archive_dir: cli
            .archive
            .clone()
            .unwrap_or_else(|| PathBuf::from("haulm-archive")),
        verbosity: if cli.quiet {
            Verbosity::Quiet
        } else if cli.verbose > 0 {
            Verbosity::Verbose(cli.verbose)
        } else {
            Verbosity::Normal
        },
    };
    if let Some(n) = cli.threads {
        if n == 0 {
            eprintln!("error: --threads must be at least 1");
            return ExitCode::from(2);
        }
        if let Err(e) = rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
        {
            eprintln!("error: cannot start {n} worker threads: {e}");
            return ExitCode::from(1);
        }
    }
    match dispatch(&ctx, cli.command) {
        Ok(Outcome::Success) => ExitCode::SUCCESS,
        Ok(Outcome::SomeFailed) => ExitCode::from(3),
        Ok(Outcome::AllFailed) => ExitCode::from(1),
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(1)
        }
    }
}

/// The single router from a parsed command to its implementation.
pub fn dispatch(ctx: &Context, command: Command) -> crate::Result<Outcome> {
    match command {
        Command::Inspect(a) => commands::inspect::run(ctx, a),
        Command::Simulate(a) => commands::simulate::run(ctx, a),
        Command::Volume(a) => commands::volume::run(ctx, a),
        Command::Bench(a) => commands::bench::run(ctx, a),
        Command::Init(a) => commands::init::run(ctx, a),
        Command::Plots(a) => commands::plots::run(ctx, a),
        Command::Ingest(a) => commands::ingest::run(ctx, a),
        Command::Status(a) => commands::status::run(ctx, a),
        Command::Samples(a) => commands::samples::run(ctx, a),
        Command::Calibrate(a) => commands::calibrate::run(ctx, a),
        Command::Calibrations(a) => commands::calibrations::run(ctx, a),
        Command::Estimate(a) => commands::estimate::run(ctx, a),
        Command::Season(a) => commands::season::run(ctx, a),
        Command::RunWeekly(a) => commands::run_weekly::run(ctx, a),
        Command::Report(a) => commands::report::run(ctx, a),
        Command::Export(a) => commands::export::run(ctx, a),
        Command::Demo(a) => commands::demo::run(ctx, a),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn cli_definition_is_consistent() {
        Cli::command().debug_assert();
    }
}
