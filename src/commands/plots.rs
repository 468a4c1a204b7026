//! `haulm plots import|list`.

use std::path::PathBuf;

use clap::{Args, Subcommand};

use super::init::ARCHIVE_NOTE;
use super::{Context, Outcome};
use crate::archive::Archive;
use crate::archive::plots::ImportOptions;
use crate::geo::geojson::DEFAULT_ID_PROPERTY;

/// Arguments of `haulm plots`.
#[derive(Debug, Args)]
#[command(after_help = ARCHIVE_NOTE)]
pub struct PlotsArgs {
    /// What to do with plots.
    #[command(subcommand)]
    pub action: PlotsAction,
}

/// `haulm plots` actions.
#[derive(Debug, Subcommand)]
pub enum PlotsAction {
    /// Import a GeoJSON FeatureCollection of Polygons in WGS84 (lon, lat). Re-importing the
    /// same file changes nothing; a changed polygon needs --replace.
    Import(ImportArgs),
    /// List the archived plots.
    List(ListArgs),
}

/// Arguments of `haulm plots import`.
#[derive(Debug, Args)]
pub struct ImportArgs {
    /// The GeoJSON file.
    pub file: PathBuf,
    /// The feature property holding each plot's id.
    #[arg(long, value_name = "NAME", default_value = DEFAULT_ID_PROPERTY)]
    pub id_property: String,
    /// Replace the polygon of plots already archived (their frames are re-assigned).
    #[arg(long)]
    pub replace: bool,
    /// Distance between plants along a row, metres, stored with the field (default the
    /// stored one; a new field takes the report's 0.33). It sets the cell a destructive
    /// sample's plants owned, their count when the sheet has none, and plants per m².
    #[arg(long, value_name = "M")]
    pub in_row_spacing: Option<f64>,
    /// Distance between rows (ridges), metres, stored with the field (default the stored
    /// one; a new field takes the report's 0.75).
    #[arg(long, value_name = "M")]
    pub row_spacing: Option<f64>,
}

/// Arguments of `haulm plots list`.
#[derive(Debug, Args)]
pub struct ListArgs {
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// Run `haulm plots`.
pub fn run(ctx: &Context, args: PlotsArgs) -> crate::Result<Outcome> {
    match args.action {
        PlotsAction::Import(a) => import(ctx, a),
        PlotsAction::List(a) => list(ctx, a),
    }
}

fn import(ctx: &Context, a: ImportArgs) -> crate::Result<Outcome> {
    let mut archive = Archive::open(&ctx.archive_dir)?;
    let params = serde_json::json!({
        "file": a.file, "id_property": a.id_property, "replace": a.replace,
        "in_row_spacing_m": a.in_row_spacing, "row_spacing_m": a.row_spacing,
    });
    // What is not given keeps the stored value.
    let stored = archive.plant_spacing()?;
    let spacing =
        (a.in_row_spacing.is_some() || a.row_spacing.is_some()).then(|| crate::geo::PlantSpacing {
            in_row_m: a.in_row_spacing.unwrap_or(stored.in_row_m),
            between_rows_m: a.row_spacing.unwrap_or(stored.between_rows_m),
        });
    let run = archive.begin_run("plots import", &params.to_string())?;
    let opts = ImportOptions {
        id_property: a.id_property,
        replace: a.replace,
        spacing,
    };
    match archive.import_plots(&a.file, &opts) {
        Ok(r) => {
            let mut parts = vec![format!("{} added", r.added.len())];
            if !r.replaced.is_empty() {
                parts.push(format!(
                    "{} replaced ({} frames re-assigned, {} references dropped)",
                    r.replaced.len(),
                    r.frames_reassigned,
                    r.references_dropped
                ));
            }
            if !r.renamed.is_empty() {
                parts.push(format!("{} renamed", r.renamed.len()));
            }
            parts.push(format!("{} unchanged", r.unchanged.len()));
            let summary = format!("plots {}: {}", a.file.display(), parts.join(", "));
            archive.finish_run(run, "ok")?;
            if r.field_created
                && let Some(f) = archive.field_frame()?
            {
                ctx.info(format!(
                    "field frame fixed at {:.7}°N {:.7}°E",
                    f.lat0_deg, f.lon0_deg
                ));
            }
            ctx.info(summary);
            if let Some(sp) = spacing
                && sp != stored
            {
                ctx.info(format!(
                    "plant spacing {:.3} m in the row × {:.3} m between rows (was {:.3} × \
                     {:.3}): refit the calibration (`haulm calibrate`) so samples' cells and \
                     counts follow",
                    sp.in_row_m, sp.between_rows_m, stored.in_row_m, stored.between_rows_m
                ));
            }
            Ok(Outcome::Success)
        }
        Err(e) => {
            archive.finish_run(run, &format!("error: {e}"))?;
            Err(e)
        }
    }
}

fn list(ctx: &Context, a: ListArgs) -> crate::Result<Outcome> {
    let archive = Archive::open_existing(&ctx.archive_dir)?;
    let plots = archive.plots()?;
    if a.json {
        let text = serde_json::to_string_pretty(&plots)
            .map_err(|e| crate::Error::Other(format!("cannot encode plots: {e}")))?;
        println!("{text}");
    } else {
        let sp = archive.plant_spacing()?;
        println!(
            "plant spacing: {:.3} m in the row × {:.3} m between rows ({:.2} plants/m²)",
            sp.in_row_m,
            sp.between_rows_m,
            sp.plants_per_m2()
        );
        println!(
            "{:<12} {:<24} {:<8} {:>10}",
            "id", "name", "role", "area_m2"
        );
        for p in &plots {
            println!(
                "{:<12} {:<24} {:<8} {:>10.2}",
                p.id, p.name, p.role, p.area_m2
            );
        }
    }
    Ok(Outcome::Success)
}
