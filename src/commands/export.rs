//! `haulm export`.

use clap::Args;

use super::{Context, Outcome};

/// Arguments of `haulm export`.
#[derive(Debug, Args)]
pub struct ExportArgs {}

/// Run `haulm export`.
pub fn run(_ctx: &Context, _args: ExportArgs) -> crate::Result<Outcome> {
    Err(crate::Error::Other("export: not built yet".into()))
}
