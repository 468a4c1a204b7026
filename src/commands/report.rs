//! `haulm report [--out DIR]`: render the HTML reports of the archive.

use std::path::PathBuf;

use clap::Args;

use super::init::ARCHIVE_NOTE;
use super::{Context, Outcome};
use crate::archive::Archive;
use crate::report::{self, RenderSummary};

/// Arguments of `haulm report`.
#[derive(Debug, Args)]
#[command(after_help = ARCHIVE_NOTE)]
pub struct ReportArgs {
    /// Output directory [default: <archive>/reports].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// Print what was rendered: the index path on stdout (for scripts), the rest on stderr.
pub fn print_summary(ctx: &Context, s: &RenderSummary) {
    println!("{}", s.index.display());
    ctx.info(format!(
        "rendered {} pages and {} images",
        s.pages.len(),
        s.images.len()
    ));
    for n in &s.notes {
        ctx.info(format!("note: {n}"));
    }
    for (id, flag) in &s.flagged {
        ctx.info(format!("  {}: {id}", flag.as_str()));
    }
}

/// Run `haulm report`.
pub fn run(ctx: &Context, args: ReportArgs) -> crate::Result<Outcome> {
    let archive = Archive::open_existing(&ctx.archive_dir)?;
    let out = args.out.unwrap_or_else(|| archive.dir().join("reports"));
    let s = report::render_all(&archive, &out)?;
    print_summary(ctx, &s);
    Ok(Outcome::Success)
}
