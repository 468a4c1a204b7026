//! `plots/<plot>.html`: one plot's season, change map, thumbnail and weekly QA.

use std::fmt::Write as _;

use crate::report::html::{badge, esc, figure, flag_pill, fmt_interval, fmt_opt, num, page, table};
use crate::report::model::{Flag, PlotView, ReportModel};

use super::date;

pub(crate) fn plot_page(m: &ReportModel, p: &PlotView, stem: &str) -> String {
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
                num(fmt_opt(w.canopy_cover.map(|c| 100.0 * c), 0)),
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
            "canopy cover %",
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
            let mut why: Vec<String> =
                w.qa.rejections
                    .iter()
                    .map(|r| format!("{} × {}", r.count, esc(&r.reason)))
                    .collect();
            if let Some(weak) = &w.qa.weak {
                why.push(format!("weak value, wider interval: {}", esc(weak)));
            }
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
            "why rejected or weak",
            "valid depth %",
            "ICP fitness",
            "ICP RMSE mm",
            "QA",
        ],
        &rows,
    ));
    page(&m.meta, &format!("Plot {}", p.id), "../", &b)
}
