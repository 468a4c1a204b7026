//! `calibration.html`: the current calibration (the seed report's figures 9–11), the stand
//! model, the fitted samples and the version history.

use std::fmt::Write as _;

use crate::report::html::{esc, figure, fmt_opt, num, page, table};
use crate::report::model::ReportModel;

/// The stand model: what converts a plot's volume, and the canopy share of every sample.
pub(crate) fn stand_section(stand: Option<&crate::calibration::stand::StandCalibration>) -> String {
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

pub(crate) fn calibration_page(m: &ReportModel) -> String {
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
