//! `haulm bench`.

use clap::Args;

use super::{Context, Outcome};

/// Arguments of `haulm bench`.
#[derive(Debug, Args)]
pub struct BenchArgs {}

/// Run `haulm bench`.
pub fn run(_ctx: &Context, _args: BenchArgs) -> crate::Result<Outcome> {
    Err(crate::Error::Other("bench: not built yet".into()))
}
