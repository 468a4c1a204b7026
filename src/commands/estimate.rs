//! `haulm estimate`.

use clap::Args;

use super::{Context, Outcome};

/// Arguments of `haulm estimate`.
#[derive(Debug, Args)]
pub struct EstimateArgs {}

/// Run `haulm estimate`.
pub fn run(_ctx: &Context, _args: EstimateArgs) -> crate::Result<Outcome> {
    Err(crate::Error::Other("estimate: not built yet".into()))
}
