//! `haulm samples`.

use clap::Args;

use super::{Context, Outcome};

/// Arguments of `haulm samples`.
#[derive(Debug, Args)]
pub struct SamplesArgs {}

/// Run `haulm samples`.
pub fn run(_ctx: &Context, _args: SamplesArgs) -> crate::Result<Outcome> {
    Err(crate::Error::Other("samples: not built yet".into()))
}
