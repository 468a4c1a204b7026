//! `haulm demo [--out DIR]`: a simulated season run end to end, with a report to open.
//!
//! The steps are the library calls the other commands make, in the order a user would run
//! them on real data (README, "Quick start"):
//!
//! 1. simulate a small season (`crate::sim`): plots, a bare-soil reference drive, weekly
//!    drives, two destructive sampling dates, one blighted plot;
//! 2. create the archive in `DIR/archive`;
//! 3. import the plots; 4. ingest the reference drive; 5. ingest the weekly drives;
//! 6. import the samples; 7. calibrate; 8. estimate; 9. render the reports into
//!    `DIR/reports`; optionally 10. screenshots of each page type (`--screenshots`).
//!
//! `DIR` is refused if it exists and was not made by a previous demo (a marker file says
//! so); a previous demo in it is replaced.

use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::Args;

use super::{Context, Outcome, Verbosity};
use crate::archive::{Archive, BagKind, plots::ImportOptions};
use crate::calibration::run::{self as calibration_run, CalibrateOptions};
use crate::report::{self, browser};
use crate::sim::SimConfig;
use crate::sim::season::simulate_season_with;
use crate::{Error, Result};

/// The marker file that makes a directory a demo directory.
const MARKER: &str = ".haulm-demo";

/// Arguments of `haulm demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Directory for the simulated season, the archive and the reports.
    #[arg(long, value_name = "DIR", default_value = "haulm-demo")]
    pub out: PathBuf,
    /// Number of plots.
    #[arg(long, value_name = "N", default_value_t = SimConfig::default().plots)]
    pub plots: usize,
    /// Number of weekly drives.
    #[arg(long, value_name = "N", default_value_t = SimConfig::default().weeks)]
    pub weeks: usize,
    /// Seed of the simulation.
    #[arg(long, value_name = "N", default_value_t = SimConfig::default().seed)]
    pub seed: u64,
    /// Also take a screenshot of each page type into DIR with headless Chromium (the
    /// README's `reports/`; needs `chromium` on PATH or $HAULM_CHROMIUM).
    #[arg(long, value_name = "DIR")]
    pub screenshots: Option<PathBuf>,
}

/// What the demo did, for the summary and for tests.
#[derive(Debug, Clone)]
pub struct DemoSummary {
    /// The field page.
    pub index: PathBuf,
    /// The archive.
    pub archive: PathBuf,
    /// Plots on watch or alert at the end.
    pub flagged: Vec<(String, report::model::Flag)>,
    /// The blighted plots of the simulation (the truth).
    pub blighted: Vec<String>,
    /// The calibration's (version, test R², test RMSE g).
    pub calibration: (i64, Option<f64>, Option<f64>),
    /// Per simulated week: its date and the median absolute percentage error of the plots'
    /// estimated dry matter (g/m²) against the simulator's truth (`NaN`: no estimate).
    pub weekly_mdape: Vec<(String, f64)>,
    /// Screenshots written.
    pub screenshots: Vec<PathBuf>,
}

/// Make `dir` a fresh demo directory: create it, or clear a previous demo in it; refuse
/// anything else so a typo never deletes a user's files.
fn prepare_dir(dir: &Path) -> Result<()> {
    if dir.exists() {
        let empty = std::fs::read_dir(dir)
            .map_err(|e| Error::io(dir, e))?
            .next()
            .is_none();
        if !empty && !dir.join(MARKER).exists() {
            return Err(Error::input(
                dir,
                "exists and is not a haulm demo directory; choose another --out",
            ));
        }
        for sub in ["season", "archive", "reports"] {
            let p = dir.join(sub);
            if p.exists() {
                std::fs::remove_dir_all(&p).map_err(|e| Error::io(&p, e))?;
            }
        }
    }
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let marker = dir.join(MARKER);
    std::fs::write(
        &marker,
        "made by `haulm demo`; the directory is replaced by the next demo\n",
    )
    .map_err(|e| Error::io(&marker, e))
}

/// `*.mcap` files of `dir` whose name starts with `prefix`, sorted.
fn bags(dir: &Path, prefix: &str) -> Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension().is_some_and(|x| x == "mcap")
                && p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with(prefix))
        })
        .collect();
    v.sort();
    Ok(v)
}

/// Run the demo; `ctx` only gives the verbosity (the archive is `out/archive`).
pub fn demo(ctx: &Context, args: &DemoArgs) -> Result<DemoSummary> {
    const STEPS: usize = 9;
    let t0 = Instant::now();
    let step = |n: usize, what: &str| {
        ctx.info(format!(
            "[{n}/{STEPS}] {what} ({:.1} s)",
            t0.elapsed().as_secs_f64()
        ))
    };
    let out = &args.out;
    prepare_dir(out)?;
    let season_dir = out.join("season");
    let archive_dir = out.join("archive");
    let sub = Context {
        archive_dir: archive_dir.clone(),
        // The commands' own chatter is detail here; the demo prints the steps.
        verbosity: match ctx.verbosity {
            Verbosity::Verbose(n) => Verbosity::Verbose(n),
            _ => Verbosity::Quiet,
        },
    };

    let cfg = SimConfig {
        seed: args.seed,
        plots: args.plots,
        weeks: args.weeks,
        ..SimConfig::default()
    };
    step(
        1,
        &format!("simulating {} plots × {} weeks", cfg.plots, cfg.weeks),
    );
    let bar = ctx.progress((cfg.weeks + 1) as u64, "simulate");
    let sim = simulate_season_with(&season_dir, &cfg, &|_| bar.inc(1))?;
    bar.finish_and_clear();
    ctx.detail(format!(
        "  {} bags, {} frames, {} samples",
        sim.bags, sim.frames, sim.samples
    ));

    step(
        2,
        &format!("creating the archive {}", archive_dir.display()),
    );
    let mut archive = Archive::open(&archive_dir)?;

    step(3, "importing the plots");
    let plots =
        archive.import_plots(&season_dir.join("plots.geojson"), &ImportOptions::default())?;
    ctx.detail(format!("  {} plots", plots.added.len()));

    step(4, "ingesting the bare-soil reference drive");
    let bag_dir = season_dir.join("bags");
    for b in bags(&bag_dir, "reference")? {
        let r = super::ingest::ingest_file(&mut archive, &b, BagKind::Reference)?;
        ctx.detail(format!(
            "  {}: references for {} plots",
            b.display(),
            r.references_set.len()
        ));
    }

    step(5, "ingesting the weekly drives");
    let weekly = bags(&bag_dir, "week")?;
    let bar = ctx.progress(weekly.len() as u64, "ingest");
    for b in &weekly {
        super::ingest::ingest_file(&mut archive, b, BagKind::Weekly)?;
        bar.inc(1);
    }
    bar.finish_and_clear();

    step(6, "importing the destructive samples");
    let detail = |m: &str| sub.detail(m);
    let sheet = season_dir.join("samples").join("samples.csv");
    let r = crate::calibration::import::import_sheet(&mut archive, &sheet, &detail)?;
    ctx.detail(format!(
        "  {}: {} samples added, {} unchanged, {} bags ingested",
        sheet.display(),
        r.added,
        r.unchanged,
        r.bags_ingested
    ));

    step(7, "calibrating (hyper-parameter search, fit, test)");
    let run_id = archive.begin_run("calibrate", "{\"by\":\"demo\"}")?;
    let detail = |m: &str| sub.detail(m);
    let result = calibration_run::calibrate(&mut archive, &CalibrateOptions::default(), &detail);
    archive.finish_run(run_id, if result.is_ok() { "success" } else { "error" })?;
    let (version, _) = result?;
    let cal = &version.calibration;

    step(8, "estimating every weekly frame");
    let est = crate::season::due::estimate_due(ctx, &archive, None)?;
    ctx.detail(format!(
        "  {} frames: {} accepted, {} rejected",
        est.estimated, est.accepted, est.rejected
    ));

    let rows = crate::season::job::season_rows(
        &archive,
        Some(&est.calibration_version),
        &crate::season::SeasonParams::default(),
        None,
    )?;
    let weekly_mdape = sim
        .truth
        .weeks
        .iter()
        .map(|w| {
            let ape: Vec<f64> = w
                .plots
                .iter()
                .filter_map(|p| {
                    let r = rows
                        .iter()
                        .find(|r| r.plot_id == p.plot_id && r.date.to_string() == w.date)?;
                    (r.dm_g_m2.is_finite() && p.dm_g_m2 > 0.0)
                        .then(|| 100.0 * (r.dm_g_m2 - p.dm_g_m2).abs() / p.dm_g_m2)
                })
                .collect();
            (w.date.clone(), crate::stats::median(&ape))
        })
        .collect();

    step(9, "rendering the reports");
    let rendered = report::render_all(&archive, &out.join("reports"))?;

    let mut screenshots = Vec::new();
    if let Some(dir) = &args.screenshots {
        let chromium = browser::find_chromium().ok_or_else(|| {
            Error::Other("--screenshots needs chromium on PATH (or $HAULM_CHROMIUM)".into())
        })?;
        ctx.info("taking screenshots with headless Chromium");
        screenshots = browser::screenshots(&chromium, &out.join("reports"), &rendered, dir)?
            .into_iter()
            .map(|(p, _)| p)
            .collect();
    }
    ctx.info(format!("done in {:.1} s", t0.elapsed().as_secs_f64()));
    Ok(DemoSummary {
        index: rendered.index,
        archive: archive_dir,
        flagged: rendered.flagged,
        blighted: sim.truth.blight.iter().map(|b| b.plot_id.clone()).collect(),
        calibration: (version.version, cal.test.r2, cal.test.rmse_g),
        weekly_mdape,
        screenshots,
    })
}

/// Run `haulm demo`.
pub fn run(ctx: &Context, args: DemoArgs) -> Result<Outcome> {
    let s = demo(ctx, &args)?;
    let fmt = |v: Option<f64>, dp: usize| v.map_or("–".to_string(), |x| format!("{x:.dp$}"));
    println!("{}", s.index.display());
    ctx.info(format!(
        "calibration v{}: test R² {}, RMSE {} g",
        s.calibration.0,
        fmt(s.calibration.1, 2),
        fmt(s.calibration.2, 1)
    ));
    let weeks: Vec<String> = s
        .weekly_mdape
        .iter()
        .map(|(d, e)| format!("{} {e:.1} %", d.get(5..).unwrap_or(d)))
        .collect();
    ctx.info(format!(
        "dry matter against the simulator's truth, median |error| of the plots per week: {}",
        weeks.join(", ")
    ));
    if s.flagged.is_empty() {
        ctx.info("no plot flagged");
    } else {
        let list: Vec<String> = s
            .flagged
            .iter()
            .map(|(id, f)| format!("{id} ({})", f.as_str()))
            .collect();
        ctx.info(format!("flagged: {}", list.join(", ")));
    }
    ctx.info(format!(
        "simulated blight in: {}",
        if s.blighted.is_empty() {
            "none".to_string()
        } else {
            s.blighted.join(", ")
        }
    ));
    for p in &s.screenshots {
        ctx.info(format!("screenshot {}", p.display()));
    }
    ctx.info(format!(
        "open {} in a browser; the archive is {} (try `haulm --archive {} season`)",
        s.index.display(),
        s.archive.display(),
        s.archive.display()
    ));
    Ok(Outcome::Success)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refuses_a_foreign_directory_and_replaces_its_own() {
        let d = tempfile::tempdir().expect("tmp");
        let foreign = d.path().join("mine");
        std::fs::create_dir_all(&foreign).expect("mkdir");
        std::fs::write(foreign.join("thesis.tex"), "precious").expect("write");
        let e = prepare_dir(&foreign).expect_err("refused");
        assert!(e.to_string().contains("not a haulm demo"), "{e}");
        assert!(foreign.join("thesis.tex").exists(), "nothing deleted");

        let demo = d.path().join("demo");
        prepare_dir(&demo).expect("fresh");
        std::fs::create_dir_all(demo.join("archive")).expect("mkdir");
        std::fs::write(demo.join("archive/old"), "x").expect("write");
        prepare_dir(&demo).expect("again");
        assert!(!demo.join("archive").exists(), "previous demo replaced");
        assert!(demo.join(MARKER).exists());
    }

    #[test]
    fn finds_bags_by_prefix_in_order() {
        let d = tempfile::tempdir().expect("tmp");
        for n in [
            "week_2021-06-29.mcap",
            "week_2021-06-22.mcap",
            "reference_x.mcap",
            "week_a.txt",
        ] {
            std::fs::write(d.path().join(n), "").expect("write");
        }
        let w = bags(d.path(), "week").expect("bags");
        let names: Vec<_> = w.iter().filter_map(|p| p.file_name()?.to_str()).collect();
        assert_eq!(names, ["week_2021-06-22.mcap", "week_2021-06-29.mcap"]);
    }
}
