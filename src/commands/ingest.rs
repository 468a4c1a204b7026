//! `haulm ingest`.

use clap::Args;

use super::{Context, Outcome};

/// Arguments of `haulm ingest`.
#[derive(Debug, Args)]
pub struct IngestArgs {}

/// Run `haulm ingest`.
pub fn run(_ctx: &Context, _args: IngestArgs) -> crate::Result<Outcome> {
    Err(crate::Error::Other("ingest: not built yet".into()))
}
