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
mod pages;
mod render;

use model::ChangeMap;

pub use render::{RenderSummary, render, render_all};

/// Which part of the plot changed least, in words ("the north-west quarter"), from the
/// change map: where a scout should start looking. `None` without a usable map.
pub fn weakest_quarter(cm: &ChangeMap) -> Option<&'static str> {
    crate::canopy::change_map::weakest_quarter(cm.nx, cm.ny, |ix, iy| cm.get(ix, iy).map(f64::from))
}

#[cfg(test)]
pub(crate) mod tests {
    use chrono::{Duration, NaiveDate};

    use super::model::*;
    use super::pages::calibration::stand_section;
    use super::pages::index::latest_ranks;
    use super::render::stems;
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
                    canopy_cover: Some((0.4 + 0.1 * i as f64).min(0.98)),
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
                        weak: None,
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
