//! `haulm init`: create an archive (or bring an existing one up to this haulm's schema).

use clap::Args;

use super::{Context, Outcome};
use crate::archive::{Archive, migrate};

/// The archive behaviour every archive command shares, shown in their `--help`.
pub const ARCHIVE_NOTE: &str = "The archive (--archive DIR, else $HAULM_ARCHIVE, else \
./haulm-archive) is created on first use by init, plots import, ingest and run-weekly, so a \
cron job needs no separate `haulm init`; the other commands refuse a missing archive, naming \
the path. An archive made by a newer haulm is refused.";

/// Arguments of `haulm init`.
#[derive(Debug, Args)]
#[command(after_help = ARCHIVE_NOTE)]
pub struct InitArgs {}

/// Run `haulm init`.
pub fn run(ctx: &Context, _args: InitArgs) -> crate::Result<Outcome> {
    let existed = ctx.archive_dir.join(crate::archive::DB_NAME).exists();
    let archive = Archive::open(&ctx.archive_dir)?;
    let run = archive.begin_run("init", "{}")?;
    archive.finish_run(run, "ok")?;
    ctx.info(format!(
        "{} {} (schema version {})",
        if existed {
            "archive up to date:"
        } else {
            "created archive"
        },
        archive.dir().display(),
        migrate::current_version()
    ));
    Ok(Outcome::Success)
}
