//! `haulm simulate`.

use clap::Args;

use super::{Context, Outcome};

/// Arguments of `haulm simulate`.
#[derive(Debug, Args)]
pub struct SimulateArgs {}

/// Run `haulm simulate`.
pub fn run(_ctx: &Context, _args: SimulateArgs) -> crate::Result<Outcome> {
    Err(crate::Error::Other("simulate: not built yet".into()))
}
