//! `index.html`: the stress section, the field map and the table of plots.

use std::fmt::Write as _;

use chrono::Duration;

use crate::report::html::{badge, esc, figure, flag_pill, fmt_interval, num, page, table};
use crate::report::model::{self, PlotView, ReportModel};
use crate::report::weakest_quarter;

use super::{centroid, date};

/// The stress section: one block per flagged plot with the reason, since when, where to
/// scout and when the next scan will tell more; or a calm line.
pub(crate) fn stress_section(m: &ReportModel, stems: &[String]) -> String {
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
pub(crate) fn latest_ranks(m: &ReportModel) -> Vec<Option<usize>> {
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
    let values: Vec<Option<f64>> = m.plots.iter().map(value).collect();
    crate::season::ranks_descending(&values)
}

pub(crate) fn index_page(m: &ReportModel, stems: &[String]) -> String {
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
