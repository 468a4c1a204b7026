//! `haulm status`.

use clap::Args;

use super::{Context, Outcome};

/// Arguments of `haulm status`.
#[derive(Debug, Args)]
pub struct StatusArgs {}

/// Run `haulm status`.
pub fn run(_ctx: &Context, _args: StatusArgs) -> crate::Result<Outcome> {
    Err(crate::Error::Other("status: not built yet".into()))
}
