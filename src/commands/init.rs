//! `haulm init`.

use clap::Args;

use super::{Context, Outcome};

/// Arguments of `haulm init`.
#[derive(Debug, Args)]
pub struct InitArgs {}

/// Run `haulm init`.
pub fn run(_ctx: &Context, _args: InitArgs) -> crate::Result<Outcome> {
    Err(crate::Error::Other("init: not built yet".into()))
}
