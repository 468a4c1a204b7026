//! `haulm report`.

use clap::Args;

use super::{Context, Outcome};

/// Arguments of `haulm report`.
#[derive(Debug, Args)]
pub struct ReportArgs {}

/// Run `haulm report`.
pub fn run(_ctx: &Context, _args: ReportArgs) -> crate::Result<Outcome> {
    Err(crate::Error::Other("report: not built yet".into()))
}
