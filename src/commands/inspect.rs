//! `haulm inspect`.

use clap::Args;

use super::{Context, Outcome};

/// Arguments of `haulm inspect`.
#[derive(Debug, Args)]
pub struct InspectArgs {}

/// Run `haulm inspect`.
pub fn run(_ctx: &Context, _args: InspectArgs) -> crate::Result<Outcome> {
    Err(crate::Error::Other("inspect: not built yet".into()))
}
