//! `haulm volume`.

use clap::Args;

use super::{Context, Outcome};

/// Arguments of `haulm volume`.
#[derive(Debug, Args)]
pub struct VolumeArgs {}

/// Run `haulm volume`.
pub fn run(_ctx: &Context, _args: VolumeArgs) -> crate::Result<Outcome> {
    Err(crate::Error::Other("volume: not built yet".into()))
}
