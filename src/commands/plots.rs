//! `haulm plots`.

use clap::Args;

use super::{Context, Outcome};

/// Arguments of `haulm plots`.
#[derive(Debug, Args)]
pub struct PlotsArgs {}

/// Run `haulm plots`.
pub fn run(_ctx: &Context, _args: PlotsArgs) -> crate::Result<Outcome> {
    Err(crate::Error::Other("plots: not built yet".into()))
}
