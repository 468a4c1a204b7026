//! `haulm status [--json]`: plots and references, bags and frames per day, unassigned frames,
//! the last runs.

use clap::Args;

use super::init::ARCHIVE_NOTE;
use super::{Context, Outcome};
use crate::archive::Archive;

/// Arguments of `haulm status`.
#[derive(Debug, Args)]
#[command(after_help = ARCHIVE_NOTE)]
pub struct StatusArgs {
    /// Print JSON (the same content) instead of text.
    #[arg(long)]
    pub json: bool,
    /// How many recent runs to show.
    #[arg(long, default_value_t = 5, value_name = "N")]
    pub runs: usize,
}

fn stamp(ns: i64) -> String {
    chrono::DateTime::from_timestamp(
        ns.div_euclid(1_000_000_000),
        ns.rem_euclid(1_000_000_000) as u32,
    )
    .map(|t| t.format("%Y-%m-%d %H:%M:%S").to_string())
    .unwrap_or_else(|| format!("{ns} ns"))
}

/// Run `haulm status`.
pub fn run(ctx: &Context, args: StatusArgs) -> crate::Result<Outcome> {
    let archive = Archive::open_existing(&ctx.archive_dir)?;
    let s = archive.status(args.runs)?;
    if args.json {
        let text = serde_json::to_string_pretty(&s)
            .map_err(|e| crate::Error::Other(format!("cannot encode the status: {e}")))?;
        println!("{text}");
        return Ok(Outcome::Success);
    }
    println!("archive {} (schema {})", s.archive, s.schema_version);
    match &s.field {
        Some(f) => println!("field origin {:.7}°N {:.7}°E", f.lat0_deg, f.lon0_deg),
        None => println!("no plots yet: run `haulm plots import FILE.geojson`"),
    }
    if !s.plots.is_empty() {
        println!();
        println!(
            "{:<12} {:<20} {:>9} {:>7}  reference",
            "plot", "name", "area_m2", "frames"
        );
        for p in &s.plots {
            let reference = match &p.reference {
                Some(r) => format!(
                    "{} ({:.2} m from centre, bag {}, {} in history)",
                    stamp(r.stamp_ns),
                    r.distance_m,
                    &r.bag_sha256[..12.min(r.bag_sha256.len())],
                    r.history
                ),
                None => "none".to_string(),
            };
            println!(
                "{:<12} {:<20} {:>9.2} {:>7}  {reference}",
                p.id, p.name, p.area_m2, p.frames
            );
        }
        if !s.plots_without_reference.is_empty() {
            println!(
                "plots without a reference: {}",
                s.plots_without_reference.join(", ")
            );
        }
    }
    println!();
    println!(
        "{} bags ({:.1} MB), {} frames, {} over no plot",
        s.bags,
        s.stored_bytes as f64 / 1e6,
        s.frames,
        s.unassigned_frames
    );
    if !s.days.is_empty() {
        println!(
            "{:<10}  {:<28} {:>7} {:>10}",
            "date", "bags", "frames", "unassigned"
        );
        for d in &s.days {
            let bags: Vec<String> = d.bags.iter().map(|(k, n)| format!("{n} {k}")).collect();
            println!(
                "{:<10}  {:<28} {:>7} {:>10}",
                d.date,
                bags.join(", "),
                d.frames,
                d.unassigned
            );
        }
    }
    if !s.runs.is_empty() {
        println!();
        println!("last runs:");
        for r in &s.runs {
            println!(
                "  #{} {} {} (haulm {}): {}",
                r.id,
                r.started_at_utc,
                r.command,
                r.haulm_version,
                r.outcome.as_deref().unwrap_or(match r.finished_at_utc {
                    Some(_) => "finished",
                    None => "running or killed",
                })
            );
        }
    }
    let _ = ctx;
    Ok(Outcome::Success)
}
