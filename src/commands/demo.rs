//! `haulm demo`.

use clap::Args;

use super::{Context, Outcome};

/// Arguments of `haulm demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {}

/// Run `haulm demo`.
pub fn run(_ctx: &Context, _args: DemoArgs) -> crate::Result<Outcome> {
    Err(crate::Error::Other("demo: not built yet".into()))
}
