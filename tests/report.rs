//! Integration tests: report pages in a real browser, exports read by independent readers.

use std::path::Path;
use std::process::Command;

use chrono::{Duration, NaiveDate};
use haulm::report::model::*;
use haulm::report::{browser, export, render};

use crate::common;

fn d0() -> NaiveDate {
    NaiveDate::from_ymd_opt(2026, 5, 18).expect("date")
}

/// A hand-made season: four 3 m × 6 m plots in a row, eight weekly scans, one plot that
/// stops growing after week 5 (alert), a hostile plot name, a calibration with candidates.
fn season() -> ReportModel {
    let dm = |i: usize, stall: bool| {
        let t = i as f64;
        let v = 300.0 / (1.0 + (-(t - 4.0) / 1.2).exp());
        if stall && i > 5 {
            300.0 / (1.0 + (-(5.0_f64 - 4.0) / 1.2).exp()) - 5.0 * (t - 5.0)
        } else {
            v
        }
    };
    let plots = (0..4)
        .map(|k| {
            let stall = k == 2;
            let x = 4.0 * k as f64;
            let values: Vec<f64> = (0..8).map(|i| dm(i, stall)).collect();
            let weeks = values
                .iter()
                .enumerate()
                .map(|(i, &v)| {
                    let g = (i > 0).then(|| (v - values[i - 1]) / 7.0);
                    let gp = (i > 1).then(|| (values[i - 1] - values[i - 2]) / 7.0);
                    let flag = if stall && i >= 7 {
                        Flag::Alert
                    } else if stall && i == 6 {
                        Flag::Watch
                    } else {
                        Flag::None
                    };
                    WeekView {
                        date: d0() + Duration::days(7 * i as i64),
                        days_after_reference: Some(14 + 7 * i as i64),
                        dm_g_m2: Some(Interval::new(v, 0.88 * v, 1.12 * v)),
                        volume_l: Some(Interval::new(v * 0.45, v * 0.4, v * 0.5)),
                        growth_rate: g.map(|g| Interval::new(g, g - 1.2, g + 1.2)),
                        growth_delta: g.zip(gp).map(|(a, b)| Interval::new(a - b, a - b - 1.7, a - b + 1.7)),
                        canopy_cover: Some((0.3 + 0.1 * i as f64).min(0.97)),
                        flag,
                        reason: if flag == Flag::None {
                            String::new()
                        } else {
                            "growth fell below the field's, by more than its interval, \"this plot alone\"".into()
                        },
                        method: "columns".into(),
                        calibration_version: Some(1),
                        qa: Qa {
                            frames_used: 2,
                            frames_rejected: u32::from(i == 3),
                            rejections: if i == 3 {
                                vec![Rejection { reason: "too little valid depth".into(), count: 1 }]
                            } else {
                                vec![]
                            },
                            valid_depth_fraction: Some(0.9),
                            icp_fitness: Some(0.75),
                            icp_rmse_m: Some(0.005),
                            weak: None,
                        },
                    }
                })
                .collect();
            let ring = vec![[x, 0.0], [x + 3.0, 0.0], [x + 3.0, 6.0], [x, 6.0]];
            let (nx, ny) = (300, 600);
            PlotView {
                id: format!("P{k}"),
                name: if k == 1 { "<script>alert(1)</script>".into() } else { format!("Plot, {k}") },
                role: "trial".into(),
                polygon_wgs84: ring.iter().map(|p| [9.5 + p[0] * 1.6e-5, 56.2 + p[1] * 9e-6]).collect(),
                polygon_local: ring,
                area_m2: 18.0,
                weeks,
                samplings: vec![d0() + Duration::days(30), d0() + Duration::days(44)],
                change_map: Some(ChangeMap {
                    date: d0() + Duration::days(49),
                    x0_m: x,
                    y0_m: 0.0,
                    cell_m: 0.01,
                    nx,
                    ny,
                    dz_m: (0..nx * ny)
                        .map(|c| {
                            let (ix, iy) = ((c % nx) as f32, (c / nx) as f32);
                            0.25 * ((ix / 30.0).sin() * (iy / 40.0).cos()).abs()
                        })
                        .collect(),
                }),
                thumbnail: Some(Thumbnail {
                    date: d0() + Duration::days(49),
                    width: 1024,
                    height: 544,
                    rgb: (0..1024 * 544).flat_map(|i| [(i % 97) as u8, 120, 40]).collect(),
                }),
            }
        })
        .collect();
    let candidates = [0.0, 0.05, 0.1, 0.15, 0.2]
        .iter()
        .flat_map(|&th| {
            (0..9).flat_map(move |j| {
                let c_th = 10f64.powf(0.4 * j as f64);
                ["columns", "hull"].into_iter().flat_map(move |m| {
                    [true, false].into_iter().map(move |small| Candidate {
                        delta_exgr_th: th,
                        c_th,
                        method: m.into(),
                        small_clusters: small,
                        loocv_rmse_g: 18.0
                            + 10.0 * (th - 0.1).abs()
                            + (c_th.log10() - 2.4).powi(2)
                            + if small { 0.0 } else { 1.5 },
                    })
                })
            })
        })
        .collect();
    let current = VersionView {
        version: 1,
        created: "2026-06-20 12:00".into(),
        n_samples: 20,
        method: "columns".into(),
        delta_exgr_th: 0.1,
        c_th: 10f64.powf(2.4),
        slope_g_per_l: 2.1,
        intercept_g: 3.0,
        r2: Some(0.88),
        rmse_g: Some(18.5),
        current: true,
    };
    ReportModel {
        meta: Meta {
            haulm_version: haulm::VERSION.into(),
            calibration_version: Some(1),
            rendered_at: "2026-07-06 07:00 UTC".into(),
            field_name: "Foulum, trial 7".into(),
        },
        plots,
        calibration: Some(CalibrationView {
            stand: None,
            grid_edge: Vec::new(),
            widened: Vec::new(),
            current: current.clone(),
            candidates,
            segmented: fit(2.1, 3.0, 1.0, (0.9, 16.0, 0.86, 18.5)),
            unsegmented: Some(fit(1.4, 5.0, 1.5, (0.85, 19.0, 0.8, 20.5))),
        }),
        versions: vec![current],
        notes: vec![],
    }
}

/// Twenty samples around the line `a + b·V` (V = `k`·(5…81) L), every fifth a test
/// sample, sample 7 excluded; stats are (train R², RMSE, test R², RMSE).
fn fit(b: f64, a: f64, k: f64, stats: (f64, f64, f64, f64)) -> FitView {
    FitView {
        slope_g_per_l: b,
        intercept_g: a,
        points: (0..20)
            .map(|i| {
                let v = k * (5.0 + 4.0 * i as f64);
                FitPoint {
                    sample_id: format!("S{i:02}"),
                    volume_l: v,
                    observed_g: a + b * v + if i % 3 == 0 { 9.0 } else { -5.0 },
                    predicted_g: Some(a + b * v),
                    test: i % 5 == 0,
                    excluded: (i == 7).then(|| "plants not found in the after scan".into()),
                }
            })
            .collect(),
        train_r2: Some(stats.0),
        train_rmse_g: Some(stats.1),
        test_r2: Some(stats.2),
        test_rmse_g: Some(stats.3),
    }
}

#[test]
fn pages_load_in_chromium_without_console_errors() {
    let Some(chromium) = browser::find_chromium() else {
        assert!(!common::under_ci(), "chromium missing under CI");
        eprintln!("skipping: chromium not installed");
        return;
    };
    let dir = common::tempdir();
    let s = render(&season(), dir.path()).expect("render");
    // `screenshots` checks each page's images and console before shooting it.
    let shots = browser::screenshots(&chromium, dir.path(), &s, &dir.path().join("shots"))
        .expect("every page loads cleanly");
    let names: Vec<_> = shots
        .iter()
        .filter_map(|(p, _)| p.file_name()?.to_str())
        .collect();
    assert_eq!(names, ["index.png", "plot.png", "calibration.png"]);
    for (p, _) in &shots {
        let img = image::open(p).expect("screenshot decodes").to_rgb8();
        // Cropped to the content, which runs well below the header (charts, tables).
        assert!(
            img.height() > 600 && img.height() < 6000,
            "{}: {} px",
            p.display(),
            img.height()
        );
        assert_eq!(img.width(), 1280);
    }
    // The plot shot is of the alerted plot (P2), the first a scout should see.
    assert!(
        shots[1].1.dom.contains("<h1>Plot P2</h1>"),
        "plot shot is not of P2"
    );
    // The hostile name is text in the DOM, not a script element.
    let dom = &shots[0].1.dom;
    assert!(dom.contains("Stress: plots to scout"), "page did not load");
    assert!(dom.contains("&lt;script&gt;alert(1)&lt;/script&gt;"));
    assert!(!dom.contains("<script>alert(1)"));
}

fn python() -> Option<std::path::PathBuf> {
    // Any python3 reads csv/json; the CI venv when set.
    if let Ok(p) = std::env::var("HAULM_PYTHON") {
        return Some(p.into());
    }
    let ok = Command::new("python3")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        assert!(!common::under_ci(), "python3 missing under CI");
        eprintln!("skipping: no python3");
        return None;
    }
    Some("python3".into())
}

fn py(python: &Path, script: &str, arg: &Path) -> String {
    let out = Command::new(python)
        .arg("-c")
        .arg(script)
        .arg(arg)
        .output()
        .expect("run python");
    assert!(
        out.status.success(),
        "python failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8")
}

#[test]
fn csv_export_reads_back_in_python() {
    let Some(python) = python() else { return };
    let m = season();
    let dir = common::tempdir();
    let path = dir.path().join("season.csv");
    std::fs::write(&path, export::csv(&m)).expect("write");
    let out = py(
        &python,
        r#"
import csv, json, sys
with open(sys.argv[1], newline='', encoding='utf-8') as f:
    rows = list(csv.DictReader(f))
print(json.dumps({"header": list(rows[0].keys()), "rows": rows}))
"#,
        &path,
    );
    let v: serde_json::Value = serde_json::from_str(&out).expect("json");
    let header: Vec<&str> = v["header"]
        .as_array()
        .expect("h")
        .iter()
        .filter_map(|x| x.as_str())
        .collect();
    assert_eq!(header, export::CSV_HEADER);
    let rows = v["rows"].as_array().expect("rows");
    // 4 plots × 8 weeks: dm + volume + cover each week, growth from week 2, delta from week 3.
    assert_eq!(rows.len(), 4 * (8 + 8 + 8 + 7 + 6));
    let pick = |plot: &str, date: &str, trait_: &str| {
        rows.iter()
            .find(|r| r["plot_id"] == plot && r["date"] == date && r["trait"] == trait_)
            .unwrap_or_else(|| panic!("no row {plot} {date} {trait_}"))
    };
    let w = &m.plots[2].weeks[7];
    let date = w.date.format("%Y-%m-%d").to_string();
    let r = pick("P2", &date, "dry_matter");
    let f = |k: &str| r[k].as_str().expect("s").parse::<f64>().expect("number");
    let dm = w.dm_g_m2.expect("dm");
    common::assert_close(f("value"), dm.value, 1e-9, "dm value");
    common::assert_close(f("lower"), dm.lower.expect("l"), 1e-9, "dm lower");
    common::assert_close(f("upper"), dm.upper.expect("u"), 1e-9, "dm upper");
    assert_eq!(r["unit"], "g/m2");
    assert_eq!(r["flag"], "alert");
    assert_eq!(r["qa"], "good");
    assert_eq!(r["calibration_version"], "1");
    assert_eq!(r["days_after_reference"], "63");
    let g = pick("P2", &date, "growth_rate");
    assert_eq!(g["unit"], "g/m2/day");
    assert!(
        g["value"].as_str().expect("s").parse::<f64>().expect("n") < 0.0,
        "the stalled plot shrinks"
    );
    // The week with a rejected frame is `fair`.
    let d3 = m.plots[0].weeks[3].date.format("%Y-%m-%d").to_string();
    assert_eq!(pick("P0", &d3, "canopy_volume")["qa"], "fair");
}

#[test]
fn geojson_export_reads_back_in_python_and_ogr() {
    let m = season();
    let dir = common::tempdir();
    let path = dir.path().join("plots.geojson");
    std::fs::write(
        &path,
        serde_json::to_string_pretty(&export::geojson(&m)).expect("json"),
    )
    .expect("write");
    if let Some(python) = python() {
        let out = py(
            &python,
            r#"
import json, sys
g = json.load(open(sys.argv[1], encoding='utf-8'))
assert g["type"] == "FeatureCollection"
res = []
for f in g["features"]:
    ring = f["geometry"]["coordinates"][0]
    assert ring[0] == ring[-1], "ring not closed"
    a = sum(ring[i][0]*ring[i+1][1] - ring[i+1][0]*ring[i][1] for i in range(len(ring)-1))
    res.append({"id": f["properties"]["plot_id"], "name": f["properties"]["name"], "flag": f["properties"]["flag"],
                "dm": f["properties"]["dm_g_m2"], "ccw": a > 0, "lon0": ring[0][0], "lat0": ring[0][1]})
print(json.dumps(res))
"#,
            &path,
        );
        let v: serde_json::Value = serde_json::from_str(&out).expect("json");
        let feats = v.as_array().expect("array");
        assert_eq!(feats.len(), 4);
        for (f, p) in feats.iter().zip(&m.plots) {
            assert_eq!(f["id"], p.id.as_str());
            assert_eq!(f["name"], p.name.as_str());
            assert_eq!(f["flag"], p.flag().as_str());
            assert_eq!(f["ccw"], true);
            common::assert_close(
                f["dm"].as_f64().expect("dm"),
                p.latest().expect("l").dm_g_m2.expect("dm").value,
                1e-9,
                "dm",
            );
            // WGS84 lon, lat order: this field is at ~9.5° E, 56.2° N.
            common::assert_close(f["lon0"].as_f64().expect("lon"), 9.5, 0.01, "lon");
            common::assert_close(f["lat0"].as_f64().expect("lat"), 56.2, 0.01, "lat");
        }
    }
    let ogr = Command::new("ogrinfo").arg("--version").output();
    if ogr.as_ref().map(|o| o.status.success()).unwrap_or(false) {
        let out = Command::new("ogrinfo")
            .args(["-ro", "-al", "-so"])
            .arg(&path)
            .output()
            .expect("ogrinfo");
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "ogrinfo: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(text.contains("Feature Count: 4"), "{text}");
        assert!(text.contains("Geometry: Polygon"), "{text}");
        assert!(text.contains("flag: String"), "{text}");
        assert!(text.contains("dm_g_m2: Real"), "{text}");
        assert!(text.contains("WGS 84"), "{text}");
    } else {
        assert!(!common::under_ci(), "ogrinfo missing under CI");
        eprintln!("skipping ogrinfo: not installed");
    }
}

#[test]
fn report_and_export_commands_on_an_archive_with_plots_only() {
    let d = common::tempdir();
    let arch = d.path().join("arch");
    let f = haulm::geo::LocalFrame::new(55.3264, 11.3916, 0.0);
    let ring = |e: f64| -> Vec<[f64; 2]> {
        [[e, 0.0], [e + 3.0, 0.0], [e + 3.0, 8.0], [e, 8.0], [e, 0.0]]
            .iter()
            .map(|c| {
                let (lat, lon, _) = f.to_wgs84(c[0], c[1], 0.0);
                [lon, lat]
            })
            .collect()
    };
    let fc = serde_json::json!({"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"plot_id": "../A1", "name": "<script>alert(1)</script>"},
         "geometry": {"type": "Polygon", "coordinates": [ring(0.0)]}},
        {"type": "Feature", "properties": {"plot_id": "B2", "name": "B, two"},
         "geometry": {"type": "Polygon", "coordinates": [ring(4.0)]}},
    ]});
    let plots = d.path().join("plots.geojson");
    std::fs::write(&plots, fc.to_string()).expect("write");
    common::on_ok(&arch, &["plots", "import", plots.to_str().expect("utf-8")]);

    let o = common::on_ok(&arch, &["report"]);
    let index = std::path::PathBuf::from(String::from_utf8_lossy(&o.stdout).trim());
    assert_eq!(
        index,
        arch.join("reports/index.html"),
        "default --out is <archive>/reports"
    );
    let html = std::fs::read_to_string(&index).expect("index");
    assert!(html.contains("&lt;script&gt;alert(1)&lt;/script&gt;") && !html.contains("<script>"));
    assert!(html.contains(haulm::VERSION) && html.contains("no calibration yet"));
    browser::check_images(&index).expect("images");
    // The plot id with a path in it became a safe file name inside plots/.
    let plots_dir: Vec<_> = std::fs::read_dir(arch.join("reports/plots"))
        .expect("dir")
        .collect();
    assert_eq!(plots_dir.len(), 2);

    let out = d.path().join("x/plots.geojson");
    common::on_ok(
        &arch,
        &[
            "export",
            "--format",
            "geojson",
            "--out",
            out.to_str().expect("utf-8"),
        ],
    );
    let g: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).expect("read")).expect("json");
    let feats = g["features"].as_array().expect("features");
    assert_eq!(feats.len(), 2);
    assert_eq!(feats[0]["properties"]["plot_id"], "../A1");
    assert_eq!(feats[0]["properties"]["flag"], "none");
    assert!(feats[0]["properties"]["dm_g_m2"].is_null(), "no season yet");
    // Coordinates come back as imported (lon, lat), to well under a millimetre.
    let c0 = &feats[0]["geometry"]["coordinates"][0][0];
    let r0 = ring(0.0)[0];
    common::assert_close(c0[0].as_f64().expect("lon"), r0[0], 1e-9, "lon");
    common::assert_close(c0[1].as_f64().expect("lat"), r0[1], 1e-9, "lat");

    let o = common::on_ok(&arch, &["export", "--format", "csv"]);
    assert_eq!(
        String::from_utf8_lossy(&o.stdout),
        format!("{}\r\n", export::CSV_HEADER.join(","))
    );
}

/// How long rendering a realistic season takes (printed, not asserted): 50 plots with a
/// 300×800-cell change map and a 480×255 thumbnail each. Run with
/// `cargo test --release --test integration report::render_fifty_plots -- --ignored
/// --nocapture`.
#[test]
#[ignore = "a measurement, not a check"]
fn render_fifty_plots() {
    let mut m = season();
    let base = m.plots[0].clone();
    m.plots = (0..50)
        .map(|k| {
            let mut p = base.clone();
            p.id = format!("P{k:02}");
            if let Some(cm) = &mut p.change_map {
                (cm.nx, cm.ny) = (300, 800);
                cm.dz_m = (0..300 * 800).map(|i| (i % 300) as f32 * 0.001).collect();
            }
            p.thumbnail = Some(Thumbnail {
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
    let dir = common::tempdir();
    let t = std::time::Instant::now();
    let s = render(&m, dir.path()).expect("render");
    eprintln!(
        "rendered {} plots: {} pages, {} images in {:.2?}",
        m.plots.len(),
        s.pages.len(),
        s.images.len(),
        t.elapsed()
    );
}
