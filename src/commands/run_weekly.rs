//! `haulm run-weekly`.

use clap::Args;

use super::{Context, Outcome};

/// Arguments of `haulm run-weekly`.
#[derive(Debug, Args)]
pub struct RunWeeklyArgs {}

/// Run `haulm run-weekly`.
pub fn run(_ctx: &Context, _args: RunWeeklyArgs) -> crate::Result<Outcome> {
    Err(crate::Error::Other("run-weekly: not built yet".into()))
}
