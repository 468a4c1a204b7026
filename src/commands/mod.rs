//! One file per CLI verb: `run(ctx, args)` does the I/O around the library.

pub mod bag_opts;
pub mod bench;
pub mod calibrate;
pub mod calibrations;
pub mod demo;
pub mod estimate;
pub mod export;
pub mod ingest;
pub mod init;
pub mod inspect;
pub mod plots;
pub mod report;
pub mod run_weekly;
pub mod samples;
pub mod season;
pub mod simulate;
pub mod status;
pub mod volume;

use std::io::IsTerminal;
use std::path::PathBuf;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// How much a command prints besides its result.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verbosity {
    /// Errors only.
    Quiet,
    /// Results, summaries and progress bars on a terminal.
    Normal,
    /// More detail; the level counts the `-v`s.
    Verbose(u8),
}

/// What every command gets from the global flags.
#[derive(Debug, Clone)]
pub struct Context {
    /// The archive directory (`--archive`, `$HAULM_ARCHIVE`, `./haulm-archive`).
    pub archive_dir: PathBuf,
    /// Verbosity from `-q`/`-v`.
    pub verbosity: Verbosity,
}

/// The CLI's side of an estimate run: lines on stderr by verbosity, a bar on a terminal.
impl crate::season::due::Report for Context {
    fn info(&self, line: &str) {
        Context::info(self, line);
    }
    fn warn(&self, line: &str) {
        eprintln!("{line}");
    }
    fn frames(&self, n: u64, what: &str) -> Box<dyn Fn() + Sync + '_> {
        /// Clears the bar when the run drops its tick.
        struct Clear(ProgressBar);
        impl Drop for Clear {
            fn drop(&mut self) {
                self.0.finish_and_clear();
            }
        }
        let bar = Clear(self.progress(n, what));
        Box::new(move || bar.0.inc(1))
    }
}

impl Context {
    /// A context for tests and library callers: quiet, archive in `dir`.
    pub fn quiet(dir: impl Into<PathBuf>) -> Self {
        Context {
            archive_dir: dir.into(),
            verbosity: Verbosity::Quiet,
        }
    }

    /// Print a line of progress or summary to stderr unless quiet.
    pub fn info(&self, msg: impl AsRef<str>) {
        if self.verbosity != Verbosity::Quiet {
            eprintln!("{}", msg.as_ref());
        }
    }

    /// Print a detail line to stderr with `-v`.
    pub fn detail(&self, msg: impl AsRef<str>) {
        if matches!(self.verbosity, Verbosity::Verbose(_)) {
            eprintln!("{}", msg.as_ref());
        }
    }

    /// A progress bar of `len` steps; hidden when quiet or when stderr is not a terminal
    /// (cron mail and CI logs stay clean).
    pub fn progress(&self, len: u64, what: &str) -> ProgressBar {
        if self.verbosity == Verbosity::Quiet || !std::io::stderr().is_terminal() {
            return ProgressBar::hidden();
        }
        let bar = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr());
        if let Ok(style) =
            ProgressStyle::with_template("{msg:>12} [{bar:30}] {pos}/{len} {elapsed}/{eta}")
        {
            bar.set_style(style.progress_chars("=> "));
        }
        bar.set_message(what.to_string());
        bar
    }
}

/// How a command ended when it did not fail outright.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Everything went well: exit 0.
    Success,
    /// The command finished, but some input failed or frames were rejected, each named on
    /// stderr: exit 3 (see [`crate::cli::EXIT_CODES`]).
    SomeFailed,
    /// Every input failed (each already named on stderr), so nothing was done: exit 1.
    AllFailed,
}
