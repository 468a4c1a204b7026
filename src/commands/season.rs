//! `haulm season`.

use clap::Args;

use super::{Context, Outcome};

/// Arguments of `haulm season`.
#[derive(Debug, Args)]
pub struct SeasonArgs {}

/// Run `haulm season`.
pub fn run(_ctx: &Context, _args: SeasonArgs) -> crate::Result<Outcome> {
    Err(crate::Error::Other("season: not built yet".into()))
}
