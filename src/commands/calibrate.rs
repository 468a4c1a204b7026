//! `haulm calibrate`.

use clap::Args;

use super::{Context, Outcome};

/// Arguments of `haulm calibrate`.
#[derive(Debug, Args)]
pub struct CalibrateArgs {}

/// Run `haulm calibrate`.
pub fn run(_ctx: &Context, _args: CalibrateArgs) -> crate::Result<Outcome> {
    Err(crate::Error::Other("calibrate: not built yet".into()))
}
