//! `haulm export --format csv|geojson|gpkg [--out FILE]`: the season for spreadsheets and
//! GIS.
//!
//! CSV is long format, one row per plot-week and trait; GeoJSON is the plot polygons with
//! their latest values and flag (see [`crate::report::export`]); a GeoPackage holds the
//! plots, plot-weeks, samples, frames and scouting points as layers
//! ([`crate::report::gpkg`]). Without `--out` CSV and GeoJSON go to stdout; a GeoPackage
//! is a database file and needs `--out`.

use std::io::Write;
use std::path::PathBuf;

use clap::{Args, ValueEnum};

use super::init::ARCHIVE_NOTE;
use super::{Context, Outcome};
use crate::archive::Archive;
use crate::report::{export, gpkg, load};
use crate::{Error, Result};

/// Why a GeoPackage cannot go to stdout.
const NEEDS_OUT: &str = "a GeoPackage is a database file, not text: give --out FILE.gpkg";

/// Export formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Format {
    /// Long-format CSV: plot_id,date,days_after_reference,trait,value,lower,upper,unit,
    /// method,calibration_version,flag,qa.
    Csv,
    /// GeoJSON FeatureCollection of the plots (WGS84) with their latest values.
    Geojson,
    /// OGC GeoPackage (needs --out): layers plots, plot_weeks (dated, for QGIS's temporal
    /// controller), samples, frames and scouting_points, in WGS84.
    Gpkg,
}

/// Arguments of `haulm export`.
#[derive(Debug, Args)]
#[command(after_help = ARCHIVE_NOTE)]
pub struct ExportArgs {
    /// What to write.
    #[arg(long, value_enum)]
    pub format: Format,
    /// Output file [default: stdout; required for gpkg]. An existing file is replaced.
    #[arg(long, value_name = "FILE", required_if_eq("format", "gpkg"))]
    pub out: Option<PathBuf>,
}

/// The export's text.
pub fn render(archive: &Archive, format: Format) -> Result<String> {
    let model = load::load(archive)?;
    Ok(match format {
        Format::Csv => export::csv(&model),
        Format::Geojson => {
            let mut s = serde_json::to_string_pretty(&export::geojson(&model))
                .map_err(|e| Error::Other(format!("cannot encode GeoJSON: {e}")))?;
            s.push('\n');
            s
        }
        Format::Gpkg => {
            return Err(Error::Other(NEEDS_OUT.into()));
        }
    })
}

/// Run `haulm export`.
pub fn run(ctx: &Context, args: ExportArgs) -> Result<Outcome> {
    let archive = Archive::open_existing(&ctx.archive_dir)?;
    if args.format == Format::Gpkg {
        let path = args
            .out
            .as_deref()
            .ok_or_else(|| Error::Other(NEEDS_OUT.into()))?;
        let model = load::load(&archive)?;
        let w = gpkg::export(&archive, &model, path)?;
        let counts: Vec<String> = w.layers.iter().map(|(l, n)| format!("{l} {n}")).collect();
        ctx.info(format!("wrote {} ({})", path.display(), counts.join(", ")));
        return Ok(Outcome::Success);
    }
    let text = render(&archive, args.format)?;
    match &args.out {
        Some(path) => {
            if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
            }
            std::fs::write(path, &text).map_err(|e| Error::io(path, e))?;
            ctx.info(format!("wrote {}", path.display()));
        }
        None => {
            let mut out = std::io::stdout().lock();
            out.write_all(text.as_bytes())
                .and_then(|()| out.flush())
                .map_err(|e| Error::io("<stdout>", e))?;
        }
    }
    Ok(Outcome::Success)
}
