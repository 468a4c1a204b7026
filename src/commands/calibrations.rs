//! `haulm calibrations`.

use clap::Args;

use super::{Context, Outcome};

/// Arguments of `haulm calibrations`.
#[derive(Debug, Args)]
pub struct CalibrationsArgs {}

/// Run `haulm calibrations`.
pub fn run(_ctx: &Context, _args: CalibrationsArgs) -> crate::Result<Outcome> {
    Err(crate::Error::Other("calibrations: not built yet".into()))
}
