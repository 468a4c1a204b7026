//! Reports an agronomist opens, and exports for spreadsheets and GIS.
//!
//! The season's numbers are loaded once into a [`model::ReportModel`] (plain data) and
//! rendered from it into static HTML that opens from disk, offline, in any browser:
//!
//! - `index.html` — the field: the stress section first (plots on `watch`/`alert`, why,
//!   since when, where to scout), a map of the plots to scale coloured by status, and the
//!   table of plots with their latest values and QA badge;
//! - `plots/<plot>.html` — one plot: dry matter with interval and field median, growth rate
//!   with flagged weeks, the latest Δz change map, a colour thumbnail, the weekly QA table;
//! - `calibration.html` — the current calibration like the seed report's figures 9–11, the
//!   fitted samples and the version history.
//!
//! Charts are PNG drawn by plotters with the embedded DejaVu Sans ([`font`]), so they render
//! on a machine without fonts; the pages state haulm's version, the calibration version and
//! when they were rendered. Every string from a user file is escaped ([`html::esc`]) and
//! file names derived from plot ids are sanitised ([`html::file_stem`]).
//!
//! Failure modes: an unwritable output directory is an [`Error::Io`](crate::Error::Io)
//! naming the file; a chart that cannot be drawn is an error naming the chart. An empty
//! season renders pages that say so rather than failing.

pub mod browser;
pub mod charts;
pub mod export;
pub mod font;
pub mod gpkg;
pub mod html;
pub mod load;
pub mod map;
pub mod model;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use chrono::{Duration, NaiveDate};
use rayon::prelude::*;

use html::{badge, esc, figure, file_stem, flag_pill, fmt_interval, fmt_opt, num, page, table};
use model::{ChangeMap, Flag, PlotView, ReportModel};

use crate::{Error, Result};

/// What [`render`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderSummary {
    /// The field page.
    pub index: PathBuf,
    /// Every HTML page written (index, calibration, one per plot).
    pub pages: Vec<PathBuf>,
    /// Every image written.
    pub images: Vec<PathBuf>,
    /// Plots on `watch` or `alert`, alerts first: (id, flag).
    pub flagged: Vec<(String, Flag)>,
    /// The model's notes (what could not be loaded).
    pub notes: Vec<String>,
}

fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    // Write beside, then rename: a browser open on the old page never sees half a file.
    let tmp = path.with_extension("tmp~");
    std::fs::write(&tmp, bytes).map_err(|e| Error::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}

/// The first date of the season (earliest week or sampling of any plot): the charts'
/// common time origin, so every plot's charts share an axis.
fn season_origin(m: &ReportModel) -> NaiveDate {
    m.plots
        .iter()
        .flat_map(|p| {
            p.weeks
                .iter()
                .map(|w| w.date)
                .chain(p.samplings.iter().copied())
        })
        .min()
        .unwrap_or_default()
}

/// Which part of the plot changed least, in words ("the north-west quarter"), from the
/// change map: where a scout should start looking. `None` without a usable map.
pub fn weakest_quarter(cm: &ChangeMap) -> Option<&'static str> {
    let mut sum = [0f64; 4];
    let mut cnt = [0u32; 4];
    for iy in 0..cm.ny {
        for ix in 0..cm.nx {
            if let Some(v) = cm.get(ix, iy) {
                let q = usize::from(ix * 2 >= cm.nx) + 2 * usize::from(iy * 2 >= cm.ny);
                sum[q] += f64::from(v);
                cnt[q] += 1;
            }
        }
    }
    // A quarter with too few cells says nothing (an edge of the footprint).
    let total: u32 = cnt.iter().sum();
    let (q, _) = (0..4)
        .filter(|&q| cnt[q] > 0 && f64::from(cnt[q]) >= 0.05 * f64::from(total))
        .map(|q| (q, sum[q] / f64::from(cnt[q])))
        .min_by(|a, b| a.1.total_cmp(&b.1))?;
    Some(match q {
        0 => "south-west quarter",
        1 => "south-east quarter",
        2 => "north-west quarter",
        _ => "north-east quarter",
    })
}

/// The mean of a ring's positions: where the stress section (and the GeoPackage's
/// scouting points) send a scout.
pub(crate) fn centroid(ring: &[[f64; 2]]) -> Option<[f64; 2]> {
    if ring.is_empty() {
        return None;
    }
    let n = ring.len() as f64;
    let (x, y) = ring
        .iter()
        .fold((0.0, 0.0), |a, p| (a.0 + p[0], a.1 + p[1]));
    Some([x / n, y / n])
}

/// A date for people; non-breaking spaces keep it on one line in narrow table columns.
fn date(d: NaiveDate) -> String {
    d.format("%-d\u{a0}%b\u{a0}%Y").to_string()
}

/// The stress section: one block per flagged plot with the reason, since when, where to
/// scout and when the next scan will tell more; or a calm line.
fn stress_section(m: &ReportModel, stems: &[String]) -> String {
    let flagged = m.flagged();
    let mut s = String::from("<h2>Stress: plots to scout</h2>\n");
    if flagged.is_empty() {
        let n = m.plots.len();
        s.push_str(&format!(
            "<div class=\"calm\">No plot is on watch or alert: all {n} plots grow as their \
             uncertainty explains.</div>\n"
        ));
        return s;
    }
    let share = flagged.len() as f64 / m.plots.len().max(1) as f64;
    if share > 0.5 {
        let _ = writeln!(
            s,
            "<p><strong>{} of {} plots are slowing down together.</strong> A field-wide \
             slowdown points to the season (senescence, drought, heat) rather than to \
             disease in one plot; scout a few of them to tell which.</p>",
            flagged.len(),
            m.plots.len()
        );
    }
    for p in flagged {
        let i = m.plots.iter().position(|q| q.id == p.id).unwrap_or(0);
        let f = p.flag();
        let last = p.weeks.last();
        let reason = last.map(|w| w.reason.as_str()).unwrap_or("");
        let since = p
            .flagged_since()
            .map(|d| format!("since the scan of {}", date(d)))
            .unwrap_or_default();
        let where_ = p.change_map.as_ref().and_then(weakest_quarter);
        let gps = centroid(&p.polygon_wgs84)
            .map(|c| format!(" (centre at {:.6}° N, {:.6}° E)", c[1], c[0]))
            .unwrap_or_default();
        let look = match where_ {
            Some(q) => format!(
                "Start in the {q} of the plot, where the canopy gained least, then walk the rest"
            ),
            None => "Walk the whole plot".into(),
        };
        let follow = last
            .map(|w| {
                format!(
                    " The next weekly scan ({}) will show whether it recovers.",
                    date(w.date + Duration::days(7))
                )
            })
            .unwrap_or_default();
        let _ = write!(
            s,
            "<div class=\"stress {cls}\">\n<h3>{pill} <a href=\"plots/{stem}.html\">{id}</a> {name} — {since}</h3>\n\
             <p><strong>Why:</strong> {reason}</p>\n\
             <p><strong>Please scout this plot</strong>{gps}. {look}; check leaves and stems for \
             late-blight lesions (dark, water-soaked patches, white sporulation on the leaf \
             underside in humid mornings) and note other causes of a slowdown (lodging, \
             drought, pests, sampling damage).{follow} This is a request to look, not a spray \
             advice.</p>\n</div>\n",
            cls = f.as_str(),
            pill = flag_pill(f),
            stem = esc(&stems[i]),
            id = esc(&p.id),
            name = if p.name != p.id {
                format!("({})", esc(&p.name))
            } else {
                String::new()
            },
            since = esc(&since),
            reason = if reason.is_empty() {
                "growth slowed by more than its uncertainty explains".to_string()
            } else {
                esc(reason)
            },
            gps = esc(&gps),
            look = esc(&look),
            follow = esc(&follow),
        );
    }
    s
}

/// Each plot's rank by dry matter among the plots scanned on the latest scan date (1 = the
/// most), `None` for plots without a value that date: "how does it compare with the field".
fn latest_ranks(m: &ReportModel) -> Vec<Option<usize>> {
    let last = m
        .plots
        .iter()
        .filter_map(|p| p.latest().map(|w| w.date))
        .max();
    let value = |p: &PlotView| {
        p.latest()
            .filter(|w| Some(w.date) == last)
            .and_then(|w| w.dm_g_m2)
            .map(|i| i.value)
    };
    m.plots
        .iter()
        .map(|p| {
            let v = value(p)?;
            Some(1 + m.plots.iter().filter_map(value).filter(|&o| o > v).count())
        })
        .collect()
}

fn index_page(m: &ReportModel, stems: &[String]) -> String {
    let mut b = stress_section(m, stems);
    b.push_str("<h2>Field map</h2>\n");
    b.push_str(&figure(
        "img/field-map.png",
        "map of the plots coloured by status",
        "Plots to scale in the archive's local frame (east/north in metres), coloured by their \
         latest flag: green none, amber watch, red alert.",
        760,
    ));
    b.push_str("<h2>Plots</h2>\n");
    let ranks = latest_ranks(m);
    let ranked = ranks.iter().flatten().count();
    let rows: Vec<Vec<String>> = m
        .plots
        .iter()
        .zip(stems)
        .zip(&ranks)
        .map(|((p, stem), rank)| {
            let l = p.latest();
            vec![
                format!("<a href=\"plots/{}.html\">{}</a>", esc(stem), esc(&p.id)),
                esc(&p.name),
                l.map(|w| date(w.date)).unwrap_or_else(|| "–".into()),
                num(l
                    .and_then(|w| w.days_after_reference)
                    .map(|d| d.to_string())
                    .unwrap_or_else(|| "–".into())),
                num(fmt_interval(l.and_then(|w| w.dm_g_m2), 1)),
                num(rank
                    .map(|r| format!("{r} of {ranked}"))
                    .unwrap_or_else(|| "–".into())),
                num(fmt_interval(l.and_then(|w| w.growth_rate), 2)),
                num(fmt_interval(l.and_then(|w| w.growth_delta), 2)),
                flag_pill(p.flag()),
                p.flagged_since().map(date).unwrap_or_else(|| "–".into()),
                l.map(|w| badge(w.qa.badge()))
                    .unwrap_or_else(|| badge(model::Badge::Poor)),
            ]
        })
        .collect();
    b.push_str(&table(
        &[
            "plot",
            "name",
            "latest scan",
            "days after reference",
            "dry matter g/m² [interval]",
            "rank in field",
            "growth g/m²/day",
            "Δ growth g/m²/day",
            "flag",
            "since",
            "QA",
        ],
        &rows,
    ));
    b.push_str(
        "<p class=\"note\">Dry matter is the plot's haulm dry matter per m² of (unsampled) plot \
         area; the interval combines the spread between the week's frames and the \
         calibration's prediction interval. Growth is the change per day since the previous \
         weekly scan; Δ growth its change from the week before. QA: good / fair / poor from \
         valid depth, alignment fitness and rejected frames.</p>\n",
    );
    page(
        &m.meta,
        &format!("{} — field report", m.meta.field_name),
        "",
        &b,
    )
}

fn plot_page(m: &ReportModel, p: &PlotView, stem: &str) -> String {
    let mut b = String::new();
    let f = p.flag();
    let since = p
        .flagged_since()
        .map(|d| format!(" since {}", date(d)))
        .unwrap_or_default();
    let _ = write!(
        b,
        "<p>{} {}{} · {} · area {:.1} m²",
        flag_pill(f),
        esc(&p.name),
        esc(&since),
        esc(&p.role),
        p.area_m2
    );
    if let Some(l) = p.latest() {
        let _ = write!(
            b,
            " · latest {}: <strong>{} g/m²</strong>",
            date(l.date),
            esc(&fmt_interval(l.dm_g_m2, 1))
        );
    }
    b.push_str("</p>\n");
    if let Some(w) = p.weeks.last().filter(|w| w.flag != Flag::None) {
        let _ = writeln!(b, "<p><strong>Why flagged:</strong> {}</p>", esc(&w.reason));
    }
    b.push_str("<h2>Dry matter over the season</h2>\n");
    b.push_str(&figure(
        &format!("../img/{stem}-dm.png"),
        "dry matter over the season",
        "Weekly dry matter (g/m²) with its interval band, the field median of all plots for \
         comparison, and destructive sampling dates (dashed). Flagged weeks are drawn in amber \
         (watch) or red (alert).",
        820,
    ));
    b.push_str("<h2>Growth rate</h2>\n");
    b.push_str(&figure(
        &format!("../img/{stem}-growth.png"),
        "growth rate per week",
        "Growth rate (g/m²/day) to each weekly scan from the previous one, with its interval; \
         flagged weeks coloured.",
        820,
    ));
    b.push_str("<h2>Latest change map and colour image</h2>\n<div class=\"row\">\n");
    match &p.change_map {
        Some(cm) => b.push_str(&figure(
            &format!("../img/{stem}-change.png"),
            "change map",
            &format!(
                "Height of the canopy above the bare-soil reference (Δz, cm), top-down, scan \
                 of {}; plot outline in black, grey = no data.",
                date(cm.date)
            ),
            520,
        )),
        None => b.push_str("<p class=\"note\">No change map for this plot yet.</p>\n"),
    }
    match &p.thumbnail {
        Some(t) => b.push_str(&figure(
            &format!("../img/{stem}-thumb.png"),
            "latest colour image",
            &format!("Colour image of {}.", date(t.date)),
            360,
        )),
        None => b.push_str("<p class=\"note\">No colour image stored for this plot.</p>\n"),
    }
    b.push_str("</div>\n<h2>Weekly values</h2>\n");
    let rows: Vec<Vec<String>> = p
        .weeks
        .iter()
        .map(|w| {
            vec![
                date(w.date),
                num(w
                    .days_after_reference
                    .map(|d| d.to_string())
                    .unwrap_or_else(|| "–".into())),
                num(fmt_interval(w.dm_g_m2, 1)),
                num(fmt_interval(w.volume_l, 2)),
                num(fmt_interval(w.growth_rate, 2)),
                num(fmt_interval(w.growth_delta, 2)),
                flag_pill(w.flag),
                esc(&w.reason),
                esc(&w
                    .calibration_version
                    .map(|v| format!("v{v}"))
                    .unwrap_or_else(|| "–".into())),
            ]
        })
        .collect();
    b.push_str(&table(
        &[
            "scan",
            "days after reference",
            "dry matter g/m²",
            "canopy volume L",
            "growth g/m²/day",
            "Δ growth",
            "flag",
            "reason",
            "calibration",
        ],
        &rows,
    ));
    if !p.samplings.is_empty() {
        let list: Vec<String> = p.samplings.iter().map(|d| date(*d)).collect();
        let _ = writeln!(
            b,
            "<p>Destructive sampling: {}. The sampled footprint is excluded from the series from \
             that date on, so a harvest does not read as a collapse.</p>",
            esc(&list.join(", "))
        );
    }
    b.push_str("<h2>Data quality per week</h2>\n");
    let rows: Vec<Vec<String>> = p
        .weeks
        .iter()
        .map(|w| {
            let why: Vec<String> =
                w.qa.rejections
                    .iter()
                    .map(|r| format!("{} × {}", r.count, esc(&r.reason)))
                    .collect();
            vec![
                date(w.date),
                num(w.qa.frames_used.to_string()),
                num(w.qa.frames_rejected.to_string()),
                if why.is_empty() {
                    "–".into()
                } else {
                    why.join("; ")
                },
                num(fmt_opt(w.qa.valid_depth_fraction.map(|v| v * 100.0), 0)),
                num(fmt_opt(w.qa.icp_fitness, 2)),
                num(fmt_opt(w.qa.icp_rmse_m.map(|v| v * 1000.0), 1)),
                badge(w.qa.badge()),
            ]
        })
        .collect();
    b.push_str(&table(
        &[
            "scan",
            "frames used",
            "rejected",
            "why rejected",
            "valid depth %",
            "ICP fitness",
            "ICP RMSE mm",
            "QA",
        ],
        &rows,
    ));
    page(&m.meta, &format!("Plot {}", p.id), "../", &b)
}

/// The stand model: what converts a plot's volume, and the canopy share of every sample.
fn stand_section(stand: Option<&crate::calibration::stand::StandCalibration>) -> String {
    let mut b = String::from("<h2>Plots: the stand model</h2>\n");
    let Some(s) = stand else {
        b.push_str(
            "<p class=\"note\">This version predates stand models: plots are converted with \
             the removal line, its intercept counted once per plant.</p>\n",
        );
        return b;
    };
    match &s.fit {
        Some(f) => {
            let _ = writeln!(
                b,
                "<p>Plots are converted with <strong>{:.3} ± {:.3} g per litre</strong> of \
                 standing canopy, the ratio of the samples' dry matter to the canopy over the \
                 cells their plants owned (the before scan against the plot's bare-soil \
                 reference, or, without one, the canopy over the soil the cut exposed times \
                 the cell's cover; ΔExGR_th = {:.2}, C_th = {}), fitted on {} samples. \
                 Training RMSE {} g; test \
                 RMSE {} g on {} samples.</p>",
                f.ratio_g_per_l,
                f.se_ratio_g_per_l,
                s.segment.dexgr_th,
                s.segment.c_th,
                f.n,
                fmt_opt(s.train.rmse_g, 1),
                fmt_opt(s.test.rmse_g, 1),
                s.test.n
            );
        }
        None => {
            let _ = writeln!(
                b,
                "<p class=\"note\">No stand model: {}. Plots are converted with the removal \
                 line, its intercept counted once per plant, which over-predicts closed \
                 canopies.</p>",
                esc(s.reason.as_deref().unwrap_or("unknown"))
            );
        }
    }
    let rows: Vec<Vec<String>> = s
        .samples
        .iter()
        .map(|x| {
            vec![
                esc(&x.sample_id),
                esc(x.role.as_str()),
                num(fmt_opt(x.share_l, 1)),
                match x.method {
                    Some(crate::calibration::stand::ShareMethod::Reference) => {
                        "bare-soil reference".into()
                    }
                    Some(crate::calibration::stand::ShareMethod::Pair) => {
                        "its own before/after pair".into()
                    }
                    None => "–".into(),
                },
                if x.plants == 0 {
                    "–".into()
                } else if x.plants_inferred {
                    format!("{} (from the footprint)", x.plants)
                } else {
                    x.plants.to_string()
                },
                num(format!("{:.1}", x.dry_g)),
                num(fmt_opt(x.predicted_g, 1)),
                if x.note.is_empty() {
                    "–".into()
                } else {
                    esc(&x.note)
                },
            ]
        })
        .collect();
    b.push_str(&table(
        &[
            "sample",
            "set",
            "canopy share L",
            "measured against",
            "plants",
            "observed g",
            "predicted g",
            "why no share",
        ],
        &rows,
    ));
    b
}

fn calibration_page(m: &ReportModel) -> String {
    let mut b = String::new();
    match &m.calibration {
        None => b.push_str(
            "<p>No calibration has been fitted yet: import destructive samples \
             (<code>haulm samples import</code>) and run <code>haulm calibrate</code>.</p>\n",
        ),
        Some(c) => {
            let v = &c.current;
            let _ = writeln!(
                b,
                "<p>Version <strong>v{}</strong> fitted {} on {} samples: dry matter = {:.2} g + \
                 {:.2} g/L × volume, volume method <strong>{}</strong>, ΔExGR_th = {:.2}, C_th = \
                 {:.0} points.</p>",
                v.version,
                esc(&v.created),
                v.n_samples,
                v.intercept_g,
                v.slope_g_per_l,
                esc(&v.method),
                v.delta_exgr_th,
                v.c_th
            );
            let stat = |r2: Option<f64>, e: Option<f64>| {
                format!("R² = {}, RMSE = {} g", fmt_opt(r2, 2), fmt_opt(e, 1))
            };
            let seg = &c.segmented;
            let _ = writeln!(
                b,
                "<p>Training: {}. Test: {}.</p>",
                stat(seg.train_r2, seg.train_rmse_g),
                stat(seg.test_r2, seg.test_rmse_g)
            );
            for w in &c.widened {
                let _ = writeln!(b, "<p class=\"note\">{}.</p>", esc(w));
            }
            for e in &c.grid_edge {
                let _ = writeln!(
                    b,
                    "<p class=\"note\">On the search grid's edge: {}. The best value may lie \
                     beyond it; widen the grid (<code>haulm calibrate --params</code>, \
                     <code>[search]</code>).</p>",
                    esc(e)
                );
            }
            b.push_str("<h2>Hyper-parameter search (cf. report figure 9)</h2>\n");
            b.push_str(&figure(
                "img/calibration-rmse.png",
                "LOOCV RMSE against C_th",
                "Leave-one-out RMSE of the linear fit on the training samples against the \
                 cluster size threshold C_th (log axis), one line per ΔExGR threshold; dashed \
                 without small clusters; the chosen combination ringed.",
                920,
            ));
            b.push_str("<h2>The chosen model (cf. report figure 10)</h2>\n<div class=\"row\">\n");
            b.push_str(&figure(
                "img/calibration-volume.png",
                "volume against observed dry matter",
                "a) Removed volume (segmented change cloud) against weighed dry matter, with the \
                 fitted line.",
                560,
            ));
            b.push_str(&figure(
                "img/calibration-predicted.png",
                "predicted against observed dry matter",
                "b) Predicted against observed dry matter with the 1:1 line.",
                560,
            ));
            b.push_str("</div>\n");
            match &c.unsegmented {
                Some(u) => {
                    b.push_str(
                        "<h2>Without segmentation (cf. report figure 11)</h2>\n\
                         <p class=\"note\">The same linear model on the whole change cloud's \
                         sum-of-columns volume: does segmentation earn its keep?</p>\n<div class=\"row\">\n",
                    );
                    b.push_str(&figure(
                        "img/calibration-unsegmented-volume.png",
                        "unsegmented volume against observed dry matter",
                        &format!(
                            "a) Unsegmented volume against weighed dry matter. Training {}; test {}.",
                            stat(u.train_r2, u.train_rmse_g),
                            stat(u.test_r2, u.test_rmse_g)
                        ),
                        560,
                    ));
                    b.push_str(&figure(
                        "img/calibration-unsegmented-predicted.png",
                        "unsegmented: predicted against observed dry matter",
                        "b) Predicted against observed dry matter with the 1:1 line.",
                        560,
                    ));
                    b.push_str("</div>\n");
                }
                None => b.push_str(
                    "<p class=\"note\">The unsegmented comparison (report figure 11) could not be \
                     fitted for this version.</p>\n",
                ),
            }
            b.push_str(&stand_section(c.stand.as_ref()));
            b.push_str("<h2>Samples</h2>\n");
            let rows: Vec<Vec<String>> = c
                .segmented
                .points
                .iter()
                .map(|p| {
                    vec![
                        esc(&p.sample_id),
                        num(format!("{:.3}", p.volume_l)),
                        num(format!("{:.1}", p.observed_g)),
                        num(fmt_opt(p.predicted_g, 1)),
                        if p.test {
                            "test".into()
                        } else {
                            "training".into()
                        },
                        p.excluded.as_deref().map(esc).unwrap_or_else(|| "–".into()),
                    ]
                })
                .collect();
            b.push_str(&table(
                &[
                    "sample",
                    "volume L",
                    "observed g",
                    "predicted g",
                    "set",
                    "excluded",
                ],
                &rows,
            ));
        }
    }
    b.push_str("<h2>Version history</h2>\n");
    if m.versions.is_empty() {
        b.push_str("<p class=\"note\">No versions yet.</p>\n");
    } else {
        let rows: Vec<Vec<String>> = m
            .versions
            .iter()
            .map(|v| {
                vec![
                    format!(
                        "v{}{}",
                        v.version,
                        if v.current { " (current)" } else { "" }
                    ),
                    esc(&v.created),
                    num(v.n_samples.to_string()),
                    esc(&v.method),
                    num(format!("{:.2}", v.delta_exgr_th)),
                    num(format!("{:.0}", v.c_th)),
                    num(format!("{:.2}", v.slope_g_per_l)),
                    num(format!("{:.2}", v.intercept_g)),
                    num(fmt_opt(v.r2, 2)),
                    num(fmt_opt(v.rmse_g, 1)),
                ]
            })
            .collect();
        b.push_str(&table(
            &[
                "version",
                "fitted",
                "samples",
                "method",
                "ΔExGR_th",
                "C_th",
                "slope g/L",
                "intercept g",
                "R²",
                "RMSE g",
            ],
            &rows,
        ));
    }
    page(&m.meta, "Calibration", "", &b)
}

/// One distinct file stem per plot (ids are unique in the archive, but two ids may
/// sanitise alike; [`file_stem`] hashes those apart, and a counter settles the rest).
fn stems(m: &ReportModel) -> Vec<String> {
    let mut seen = std::collections::HashSet::new();
    m.plots
        .iter()
        .map(|p| {
            let base = file_stem(&p.id);
            let mut s = base.clone();
            let mut k = 2;
            while !seen.insert(s.clone()) {
                s = format!("{base}-{k}");
                k += 1;
            }
            s
        })
        .collect()
}

/// Load the archive's season and render every page into `out_dir`: what `haulm report` and
/// `haulm run-weekly` call.
pub fn render_all(archive: &crate::archive::Archive, out_dir: &Path) -> Result<RenderSummary> {
    let model = load::load(archive)?;
    render(&model, out_dir)
}

/// Files to write: path and bytes.
type Files = Vec<(PathBuf, Vec<u8>)>;

/// Render every page and image of `model` into `out_dir`.
pub fn render(model: &ReportModel, out_dir: &Path) -> Result<RenderSummary> {
    font::ensure_registered()?;
    let stems = stems(model);
    let origin = season_origin(model);
    let median = model.field_median();
    let img = out_dir.join("img");
    let mut images = Vec::new();
    let mut pages = Vec::new();

    let put = |path: PathBuf, bytes: &[u8], list: &mut Vec<PathBuf>| -> Result<()> {
        write(&path, bytes)?;
        list.push(path);
        Ok(())
    };

    put(
        img.join("field-map.png"),
        &map::field_map(&model.plots)?,
        &mut images,
    )?;
    // Plot charts are independent: draw them on all cores.
    let per_plot: Vec<Result<Files>> = model
        .plots
        .par_iter()
        .zip(stems.par_iter())
        .map(|(p, stem)| {
            let mut v = vec![
                (
                    img.join(format!("{stem}-dm.png")),
                    charts::dry_matter(p, &median, origin)?,
                ),
                (
                    img.join(format!("{stem}-growth.png")),
                    charts::growth_rate(p, origin)?,
                ),
            ];
            if let Some(cm) = &p.change_map {
                v.push((
                    img.join(format!("{stem}-change.png")),
                    map::change_map(p, cm)?,
                ));
            }
            if let Some(t) = &p.thumbnail {
                v.push((img.join(format!("{stem}-thumb.png")), thumbnail_png(t)?));
            }
            Ok(v)
        })
        .collect();
    for r in per_plot {
        for (path, bytes) in r? {
            put(path, &bytes, &mut images)?;
        }
    }
    if let Some(c) = &model.calibration {
        put(
            img.join("calibration-rmse.png"),
            &charts::loocv_rmse(c)?,
            &mut images,
        )?;
        put(
            img.join("calibration-volume.png"),
            &charts::volume_vs_observed(&c.segmented)?,
            &mut images,
        )?;
        put(
            img.join("calibration-predicted.png"),
            &charts::predicted_vs_observed(&c.segmented)?,
            &mut images,
        )?;
        if let Some(u) = &c.unsegmented {
            put(
                img.join("calibration-unsegmented-volume.png"),
                &charts::volume_vs_observed(u)?,
                &mut images,
            )?;
            put(
                img.join("calibration-unsegmented-predicted.png"),
                &charts::predicted_vs_observed(u)?,
                &mut images,
            )?;
        }
    }
    let index = out_dir.join("index.html");
    put(
        index.clone(),
        index_page(model, &stems).as_bytes(),
        &mut pages,
    )?;
    put(
        out_dir.join("calibration.html"),
        calibration_page(model).as_bytes(),
        &mut pages,
    )?;
    for (p, stem) in model.plots.iter().zip(&stems) {
        put(
            out_dir.join("plots").join(format!("{stem}.html")),
            plot_page(model, p, stem).as_bytes(),
            &mut pages,
        )?;
    }
    write(&out_dir.join("fonts-LICENSE.txt"), font::LICENSE.as_bytes())?;
    Ok(RenderSummary {
        index,
        pages,
        images,
        flagged: model
            .flagged()
            .into_iter()
            .map(|p| (p.id.clone(), p.flag()))
            .collect(),
        notes: model.notes.clone(),
    })
}

/// The thumbnail as PNG, at most 480 px wide (a full S21 frame is 1024 wide).
fn thumbnail_png(t: &model::Thumbnail) -> Result<Vec<u8>> {
    let img = image::RgbImage::from_raw(t.width, t.height, t.rgb.clone()).ok_or_else(|| {
        Error::Other(format!(
            "thumbnail: {} bytes is not a {}×{} RGB image",
            t.rgb.len(),
            t.width,
            t.height
        ))
    })?;
    let img = if t.width > 480 {
        let h = (f64::from(t.height) * 480.0 / f64::from(t.width))
            .round()
            .max(1.0) as u32;
        image::imageops::resize(&img, 480, h, image::imageops::FilterType::Triangle)
    } else {
        img
    };
    charts::encode_png(img.width(), img.height(), img.as_raw(), "thumbnail")
}

#[cfg(test)]
pub(crate) mod tests {
    use super::model::*;
    use super::*;

    #[test]
    fn the_stand_section_names_the_ratio_and_every_share() {
        use crate::calibration::Role;
        use crate::calibration::stand::{StandCalibration, StandSample};
        let sample = |id: &str, role, share: Option<f64>, note: &str| StandSample {
            method: share.map(|_| crate::calibration::stand::ShareMethod::Reference),
            reference_share_l: share,
            pair_share_l: None,
            plants: 1,
            plants_inferred: false,
            screened: false,
            sample_id: id.into(),
            role,
            dry_g: 150.0,
            share_l: share,
            note: note.into(),
            predicted_g: None,
        };
        let s = StandCalibration::new(
            crate::pipeline::SegmentParams::default(),
            Default::default(),
            vec![
                sample("S1", Role::Train, Some(100.0), ""),
                sample("S2", Role::Train, Some(110.0), ""),
                sample("S3", Role::Train, Some(90.0), ""),
                sample(
                    "S<4>",
                    Role::Test,
                    None,
                    "plot P9 has no bare-soil reference",
                ),
            ],
        );
        let html = stand_section(Some(&s));
        assert!(html.contains("1.500 ± "), "{html}");
        assert!(html.contains("S&lt;4&gt;") && html.contains("no bare-soil reference"));
        assert!(html.contains("<td>bare-soil reference</td>"), "{html}");
        assert!(stand_section(None).contains("predates stand models"));
    }

    fn d0() -> NaiveDate {
        NaiveDate::from_ymd_opt(2026, 5, 20).expect("date")
    }

    /// A 3 m × 2 m plot at (x, y) with six weekly scans of logistic-ish growth.
    pub(crate) fn plot(id: &str, x: f64, y: f64) -> PlotView {
        let dm = [5.0, 20.0, 55.0, 110.0, 170.0, 220.0];
        let weeks: Vec<WeekView> = dm
            .iter()
            .enumerate()
            .map(|(i, &v)| {
                let g = (i > 0).then(|| (v - dm[i - 1]) / 7.0);
                let gp = (i > 1).then(|| (dm[i - 1] - dm[i - 2]) / 7.0);
                WeekView {
                    date: d0() + Duration::days(7 * i as i64),
                    days_after_reference: Some(21 + 7 * i as i64),
                    dm_g_m2: Some(Interval::new(v, v * 0.85, v * 1.15)),
                    volume_l: Some(Interval::new(v / 40.0, v / 45.0, v / 35.0)),
                    growth_rate: g.map(|g| Interval::new(g, g - 1.0, g + 1.0)),
                    growth_delta: g
                        .zip(gp)
                        .map(|(a, b)| Interval::new(a - b, a - b - 1.5, a - b + 1.5)),
                    flag: Flag::None,
                    reason: String::new(),
                    method: "columns".into(),
                    calibration_version: Some(2),
                    qa: Qa {
                        frames_used: 2,
                        frames_rejected: u32::from(i == 3),
                        rejections: if i == 3 {
                            vec![Rejection {
                                reason: "ICP did not converge".into(),
                                count: 1,
                            }]
                        } else {
                            vec![]
                        },
                        valid_depth_fraction: Some(0.93),
                        icp_fitness: Some(0.8),
                        icp_rmse_m: Some(0.004),
                    },
                }
            })
            .collect();
        let (nx, ny) = (100, 66);
        let dz: Vec<f32> = (0..nx * ny)
            .map(|k| {
                let (ix, iy) = (k % nx, k / nx);
                if (40..50).contains(&ix) && (20..30).contains(&iy) {
                    f32::NAN
                } else {
                    0.3 * ix as f32 / nx as f32
                }
            })
            .collect();
        let ring = vec![[x, y], [x + 3.0, y], [x + 3.0, y + 2.0], [x, y + 2.0]];
        let wgs = ring
            .iter()
            .map(|p| [12.0 + p[0] * 1.5e-5, 55.0 + p[1] * 9e-6])
            .collect();
        PlotView {
            id: id.into(),
            name: format!("{id} name"),
            role: "trial".into(),
            polygon_local: ring,
            polygon_wgs84: wgs,
            area_m2: 6.0,
            weeks,
            samplings: vec![d0() + Duration::days(24)],
            change_map: Some(ChangeMap {
                date: d0() + Duration::days(35),
                x0_m: x,
                y0_m: y,
                cell_m: 0.03,
                nx,
                ny,
                dz_m: dz,
            }),
            thumbnail: Some(Thumbnail {
                date: d0() + Duration::days(35),
                width: 64,
                height: 32,
                rgb: (0..64 * 32 * 3).map(|i| (i % 251) as u8).collect(),
            }),
        }
    }

    /// Three plots, the last alerted with a hostile name, and a calibration.
    pub(crate) fn model() -> ReportModel {
        let mut c = plot("C3", 8.0, 0.0);
        c.name = "<script>alert(1)</script>".into();
        for w in c.weeks.iter_mut().skip(4) {
            w.flag = Flag::Alert;
            w.reason = "growth fell 60 % below the field's this week".into();
        }
        let cands = [0.05, 0.1]
            .iter()
            .flat_map(|&th| {
                [1.0, 10.0, 100.0, 282.0, 1000.0]
                    .into_iter()
                    .flat_map(move |c_th| {
                        ["columns", "hull"].into_iter().map(move |m| Candidate {
                            delta_exgr_th: th,
                            c_th,
                            method: m.into(),
                            small_clusters: true,
                            loocv_rmse_g: 20.0 + c_th.ln().powi(2) - 30.0 * th,
                        })
                    })
            })
            .collect();
        let points = (0..12)
            .map(|i| {
                let v = 0.2 + 0.1 * i as f64;
                FitPoint {
                    sample_id: format!("S{i}"),
                    volume_l: v,
                    observed_g: 10.0 + 80.0 * v + if i % 2 == 0 { 4.0 } else { -4.0 },
                    predicted_g: Some(10.0 + 80.0 * v),
                    test: i % 4 == 0,
                    excluded: (i == 11).then(|| "bag unreadable".into()),
                }
            })
            .collect();
        let current = VersionView {
            version: 2,
            created: "2026-07-01 10:00".into(),
            n_samples: 11,
            method: "columns".into(),
            delta_exgr_th: 0.1,
            c_th: 282.0,
            slope_g_per_l: 80.0,
            intercept_g: 10.0,
            r2: Some(0.93),
            rmse_g: Some(4.2),
            current: true,
        };
        let mut old = current.clone();
        old.version = 1;
        old.current = false;
        ReportModel {
            meta: Meta {
                haulm_version: crate::VERSION.into(),
                calibration_version: Some(2),
                rendered_at: "2026-07-02 08:00 UTC".into(),
                field_name: "Test field".into(),
            },
            plots: vec![plot("A1", 0.0, 0.0), plot("B2", 4.0, 0.0), c],
            calibration: Some(CalibrationView {
                stand: None,
                grid_edge: vec!["ΔExGR_th = 0.2 is the grid's largest value (-0.2 … 0.2)".into()],
                widened: Vec::new(),
                current: current.clone(),
                candidates: cands,
                segmented: FitView {
                    slope_g_per_l: 80.0,
                    intercept_g: 10.0,
                    points,
                    train_r2: Some(0.95),
                    train_rmse_g: Some(4.0),
                    test_r2: Some(0.9),
                    test_rmse_g: Some(4.6),
                },
                unsegmented: None,
            }),
            versions: vec![current, old],
            notes: vec![],
        }
    }

    #[test]
    fn renders_every_page_and_image() {
        let m = model();
        let dir = tempfile::tempdir().expect("tmp");
        let s = render(&m, dir.path()).expect("render");
        assert_eq!(s.pages.len(), 2 + m.plots.len());
        // field map + 4 per plot + 3 calibration figures (no unsegmented fit here)
        assert_eq!(s.images.len(), 1 + 4 * m.plots.len() + 3);
        for i in &s.images {
            let bytes = std::fs::read(i).expect("read");
            let (w, h, _) = crate::report::charts::tests::decode(&bytes);
            assert!(w >= 64 && h >= 32, "{} is {w}×{h}", i.display());
        }
        assert_eq!(s.flagged, vec![("C3".to_string(), Flag::Alert)]);
        let index = std::fs::read_to_string(&s.index).expect("index");
        assert!(index.contains("&lt;script&gt;alert(1)&lt;/script&gt;"));
        assert!(!index.contains("<script>"));
        assert!(index.contains(crate::VERSION));
        assert!(index.contains("calibration v2"));
        assert!(index.contains("2026-07-02 08:00 UTC"));
        let cal = std::fs::read_to_string(dir.path().join("calibration.html")).expect("cal");
        assert!(
            cal.contains("On the search grid's edge: ΔExGR_th = 0.2 is the grid"),
            "the edge note is missing"
        );
        // The stress section comes before the map and names the alerted plot.
        let stress = index.find("Stress").expect("stress");
        assert!(stress < index.find("Field map").expect("map"));
        assert!(index.contains("plots/C3.html"));
        assert!(index.contains("not a spray"));
        let plot = std::fs::read_to_string(dir.path().join("plots/C3.html")).expect("plot");
        assert!(!plot.contains("<script>"));
        for img in [
            "../img/C3-dm.png",
            "../img/C3-growth.png",
            "../img/C3-change.png",
            "../img/C3-thumb.png",
        ] {
            assert!(plot.contains(img), "{img} missing");
        }
        assert!(dir.path().join("fonts-LICENSE.txt").exists());
    }

    #[test]
    fn weakest_quarter_finds_the_low_side() {
        // Δz rises west → east, so the western quarters are lowest; south is all NaN-free
        // but north-west has a hole, so the two west quarters compete on their means.
        let p = plot("A", 0.0, 0.0);
        let q = weakest_quarter(p.change_map.as_ref().expect("cm")).expect("q");
        assert!(q.contains("west"), "{q}");
        let mut cm = p.change_map.expect("cm");
        cm.dz_m.iter_mut().for_each(|v| *v = f32::NAN);
        assert_eq!(weakest_quarter(&cm), None);
    }

    #[test]
    fn empty_season_renders() {
        let mut m = model();
        m.plots.clear();
        m.calibration = None;
        m.versions.clear();
        let dir = tempfile::tempdir().expect("tmp");
        let s = render(&m, dir.path()).expect("render");
        assert_eq!(s.pages.len(), 2);
        let cal = std::fs::read_to_string(dir.path().join("calibration.html")).expect("cal");
        assert!(cal.contains("No calibration has been fitted yet"));
    }

    #[test]
    fn ranks_count_plots_ahead_on_the_latest_date() {
        let mut m = model();
        for (p, k) in m.plots.iter_mut().zip([1.0, 3.0, 2.0]) {
            for w in &mut p.weeks {
                w.dm_g_m2 = w.dm_g_m2.map(|i| Interval::bare(i.value * k));
            }
        }
        // The last plot has no value on the latest date: unranked.
        m.plots[2].weeks.last_mut().expect("w").dm_g_m2 = None;
        assert_eq!(latest_ranks(&m), vec![Some(2), Some(1), None]);
    }

    #[test]
    fn colliding_ids_get_distinct_files() {
        let mut m = model();
        m.plots[0].id = "a/b".into();
        m.plots[1].id = "a?b".into();
        let s = stems(&m);
        assert_ne!(s[0], s[1]);
    }
}
/// How long rendering a realistic season takes (printed, not asserted): 50 plots with a
/// 300×800-cell change map and a 480×255 thumbnail each. Run with
/// `cargo test --release --lib report::perf -- --ignored --nocapture`.
#[cfg(test)]
mod perf {
    #[test]
    #[ignore = "a measurement, not a check"]
    fn render_fifty_plots() {
        let mut m = super::tests::model();
        let base = m.plots[0].clone();
        m.plots = (0..50)
            .map(|k| {
                let mut p = base.clone();
                p.id = format!("P{k:02}");
                if let Some(cm) = &mut p.change_map {
                    (cm.nx, cm.ny) = (300, 800);
                    cm.dz_m = (0..300 * 800).map(|i| (i % 300) as f32 * 0.001).collect();
                }
                p.thumbnail = Some(super::model::Thumbnail {
                    date: p.weeks[0].date,
                    width: 480,
                    height: 255,
                    rgb: vec![100; 480 * 255 * 3],
                });
                for q in &mut p.polygon_local {
                    q[0] += 4.0 * k as f64;
                }
                p
            })
            .collect();
        let dir = tempfile::tempdir().expect("tmp");
        let t = std::time::Instant::now();
        let s = super::render(&m, dir.path()).expect("render");
        eprintln!(
            "rendered {} plots: {} pages, {} images in {:.2?}",
            m.plots.len(),
            s.pages.len(),
            s.images.len(),
            t.elapsed()
        );
    }
}
