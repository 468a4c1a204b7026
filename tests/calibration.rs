//! Integration tests: destructive samples through the real binary — sheet import, the
//! hyper-parameter search and fit, versions.
//!
//! The sample bags are rendered from analytic scenes (`pipeline::synthetic`): ridged soil, two
//! neighbouring plants, and a removed plant (a dome) of known volume, seen by the S21 model at
//! full resolution. Dry weights are a known line of the true volume, so the fit has a truth.

use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::OnceLock;

use haulm::bag::topics::Topics;
use haulm::bag::write::{BagWriter, ColorEncoding, Fix};
use haulm::frame::Frame;
use haulm::pipeline::synthetic::{self, Camera, GREEN, Noise, Scene, Solid, Terrain};

use crate::common::{fixture_dir, on, tempdir};

/// Truth of the synthetic sheet: dry matter = A + B · true volume.
const TRUE_INTERCEPT_G: f64 = 6.0;
const TRUE_SLOPE_G_PER_L: f64 = 4.0;
const LAT0: f64 = 55.3264;
const LON0: f64 = 11.3916;

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

#[track_caller]
fn ok(o: Output) -> Output {
    assert!(
        o.status.success(),
        "haulm failed: {}\n{}",
        text(&o.stderr),
        text(&o.stdout)
    );
    o
}

/// One rendered sample: the plant dome (radius, height) and its true volume.
struct SampleBags {
    id: String,
    date: &'static str,
    volume_l: f64,
}

struct Fixture {
    root: PathBuf,
    plots: PathBuf,
    samples: Vec<SampleBags>,
}

fn write_bag(path: &Path, frame: &Frame) {
    let mut w = BagWriter::create(path, &Topics::default()).unwrap();
    let fix = Fix {
        lat_deg: LAT0,
        lon_deg: LON0,
        alt_m: 40.0,
        status: 0,
        covariance: [0.0004, 0.0, 0.0, 0.0, 0.0004, 0.0, 0.0, 0.0, 0.0016],
        covariance_type: 2,
    };
    w.write_fix(frame.stamp_ns - 50_000_000, &fix).unwrap();
    w.write_frame(frame, ColorEncoding::Rgb8).unwrap();
    w.write_fix(frame.stamp_ns + 50_000_000, &fix).unwrap();
    w.finish().unwrap();
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let root = fixture_dir("calibration-fixture");
        std::fs::create_dir_all(root.join("bags")).unwrap();
        // Six removals of growing plants; the last two on a later date (the test set).
        let plants = [
            (0.13, 0.16),
            (0.16, 0.22),
            (0.19, 0.26),
            (0.22, 0.30),
            (0.17, 0.24),
            (0.21, 0.31),
        ];
        let neighbours = haulm::pipeline::synthetic::neighbours();
        let mut samples = Vec::new();
        for (i, &(r, h)) in plants.iter().enumerate() {
            let centre = [0.04 * i as f64 - 0.1, 0.03 * (i % 3) as f64 - 0.03];
            let plant = Solid::Dome {
                centre,
                z0: 0.0,
                r,
                h,
                rgb: GREEN,
            };
            let before_scene = Scene {
                terrain: Terrain::RIDGED,
                solids: [neighbours.clone(), vec![plant]].concat(),
            };
            let after_scene = Scene {
                terrain: Terrain::RIDGED,
                solids: neighbours.clone(),
            };
            let noise = Noise {
                depth_sigma_m: 0.002,
                missing: 0.02,
                seed: 11 + i as u64,
            };
            let after_cam = Camera {
                x: 0.01,
                y: -0.008,
                yaw: 0.004,
                ..Camera::s21()
            };
            let mut before = synthetic::render(&before_scene, &Camera::s21(), &noise);
            let mut after = synthetic::render(
                &after_scene,
                &after_cam,
                &Noise {
                    seed: noise.seed + 100,
                    ..noise
                },
            );
            let (date, day_ns) = if i < 4 {
                ("2021-08-11", 1_628_668_800_000_000_000i64)
            } else {
                ("2021-08-16", 1_629_100_800_000_000_000i64)
            };
            before.stamp_ns = day_ns + 36_000_000_000_000 + i as i64 * 600_000_000_000;
            after.stamp_ns = before.stamp_ns + 120_000_000_000;
            let id = format!("S{:02}", i + 1);
            let (bp, ap) = (
                root.join(format!("bags/{id}_before.mcap")),
                root.join(format!("bags/{id}_after.mcap")),
            );
            write_bag(&bp, &before);
            write_bag(&ap, &after);
            samples.push(SampleBags {
                id,
                date,
                volume_l: haulm::pipeline::synthetic::dome_above_ridged_soil_l(centre, 0.0, r, h),
            });
        }
        let plots = root.join("plots.geojson");
        std::fs::write(&plots, plot_geojson()).unwrap();
        Fixture {
            root,
            plots,
            samples,
        }
    })
}

/// One 6 × 6 m plot `P1` centred on the sampling position.
fn plot_geojson() -> String {
    let f = haulm::geo::LocalFrame::new(LAT0, LON0, 0.0);
    let ring: Vec<[f64; 2]> = [
        [-3.0, -3.0],
        [3.0, -3.0],
        [3.0, 3.0],
        [-3.0, 3.0],
        [-3.0, -3.0],
    ]
    .iter()
    .map(|c| {
        let (lat, lon, _) = f.to_wgs84(c[0], c[1], 0.0);
        [lon, lat]
    })
    .collect();
    serde_json::json!({
        "type": "FeatureCollection",
        "features": [{
            "type": "Feature",
            "properties": { "plot_id": "P1", "name": "plot one" },
            "geometry": { "type": "Polygon", "coordinates": [ring] }
        }]
    })
    .to_string()
}

/// The sheet for `fx`'s samples, with the true dry weights (plus a fixed ±1 g lab error).
fn sheet(fx: &Fixture) -> String {
    let mut s = String::from(
        "sample_id,plot_id,date,fresh_weight_g,dry_weight_g,before_scan,after_scan,note\n",
    );
    for (i, b) in fx.samples.iter().enumerate() {
        let dry = TRUE_INTERCEPT_G + TRUE_SLOPE_G_PER_L * b.volume_l + [1.0, -1.0][i % 2];
        s.push_str(&format!(
            "{},P1,{},{:.1},{:.2},bags/{}_before.mcap,bags/{}_after.mcap,\"dome, {:.2} L\"\n",
            b.id,
            b.date,
            dry * 7.0,
            dry,
            b.id,
            b.id,
            b.volume_l
        ));
    }
    s
}

fn archive_with_samples(fx: &Fixture) -> (tempfile::TempDir, PathBuf) {
    let d = tempdir();
    let arch = d.path().join("arch");
    ok(on(&arch, &["plots", "import", fx.plots.to_str().unwrap()]));
    let csv = fx.root.join("samples.csv");
    if !csv.exists() {
        std::fs::write(&csv, sheet(fx)).unwrap();
    }
    ok(on(&arch, &["samples", "import", csv.to_str().unwrap()]));
    (d, arch)
}

#[test]
fn calibrate_fits_the_synthetic_samples_and_refits_add_versions() {
    let fx = fixture();
    let (_d, arch) = archive_with_samples(fx);
    // Re-importing the same sheet is a no-op.
    let csv = fx.root.join("samples.csv");
    let again = ok(on(
        &arch,
        &["samples", "import", "--json", csv.to_str().unwrap()],
    ));
    let again: serde_json::Value = serde_json::from_slice(&again.stdout).unwrap();
    assert_eq!(
        (again["added"].as_u64(), again["unchanged"].as_u64()),
        (Some(0), Some(6))
    );

    // A smaller grid than the report's 340 candidates keeps the test fast; the code path is
    // the same (the full grid is pinned by unit tests).
    let params = fx.root.join("grid.toml");
    std::fs::write(&params, "[search]\nexgr_th = [0.1, 0.2]\n").unwrap();
    let params = params.to_str().unwrap();
    let out = ok(on(
        &arch,
        &[
            "calibrate",
            "--test-from",
            "2021-08-16",
            "--params",
            params,
            "--json",
        ],
    ));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["version"], 1);
    for k in ["exgr_th", "c_th", "volume_method", "small_clusters"] {
        assert!(
            !v["params"][k].is_null(),
            "params.{k} missing: {}",
            v["params"]
        );
    }
    assert_eq!(v["train"]["n"], 4);
    assert_eq!(v["test"]["n"], 2);
    // A choice on the ΔExGR_th edge widens the grid one value at a time, at most twice.
    let widened = v["widened"].as_array().unwrap().len();
    assert!(widened <= 2, "{}", v["widened"]);
    assert_eq!(
        v["candidates"].as_array().unwrap().len(),
        (2 + widened) * 17 * 2 * 2
    );
    assert_eq!(v["params"]["volume_method"], "sum_of_columns");
    assert!(
        v["candidates"][0]["loocv_rmse_g"].is_number()
            || v["candidates"][0]["loocv_rmse_g"].is_null()
    );
    let slope = v["slope"].as_f64().unwrap();
    let intercept = v["intercept"].as_f64().unwrap();
    let train_r2 = v["train"]["r2"].as_f64().unwrap();
    let test_rmse = v["test"]["rmse_g"].as_f64().unwrap();
    for s in v["samples"].as_array().unwrap() {
        eprintln!(
            "{} {}: V {:.3} L (unsegmented {:.3}), dry {:.1} g, predicted {:.1} g",
            s["sample_id"],
            s["role"],
            s["volume_l"].as_f64().unwrap(),
            s["unsegmented_volume_l"].as_f64().unwrap(),
            s["dry_g"].as_f64().unwrap(),
            s["predicted_g"].as_f64().unwrap()
        );
    }
    eprintln!(
        "synthetic fit: DM = {intercept:.2} + {slope:.2} V; train R² {train_r2:.4}, RMSE {}; \
         test R² {}, RMSE {test_rmse:.2} g; params {}; timing {}",
        v["train"]["rmse_g"], v["test"]["r2"], v["params"], v["timing"]
    );
    // The sum of columns sees the dome from above: it can miss what the camera cannot see
    // (the flanks near the soil, occluded cells) but adds nothing, so the measured volume is
    // 60–105 % of the true one and the slope between the truth and 1/0.6 of it.
    assert!(
        slope > TRUE_SLOPE_G_PER_L / 1.05 && slope < TRUE_SLOPE_G_PER_L / 0.6,
        "slope {slope} vs true {TRUE_SLOPE_G_PER_L}"
    );
    assert!(train_r2 > 0.95, "train R² {train_r2}");
    // The lab error is ±1 g; allow the volume error of two unseen samples on top.
    assert!(test_rmse < 5.0, "test RMSE {test_rmse} g");
    // The chosen candidate's LOOCV RMSE is the smallest of the eligible ones.
    let best = v["loocv_rmse_g"].as_f64().unwrap();
    let min = v["candidates"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| c["eligible"] == true)
        .filter_map(|c| c["loocv_rmse_g"].as_f64())
        .fold(f64::INFINITY, f64::min);
    assert_eq!(best, min);
    // Every test sample has a prediction interval around its prediction.
    for s in v["samples"].as_array().unwrap() {
        let (lo, p, hi) = (
            s["low_g"].as_f64().unwrap(),
            s["predicted_g"].as_f64().unwrap(),
            s["high_g"].as_f64().unwrap(),
        );
        assert!(lo < p && p < hi, "{s}");
    }

    // A refit with an exclusion adds version 2, which becomes current; version 1 stays.
    ok(on(
        &arch,
        &[
            "calibrate",
            "--test-from",
            "2021-08-16",
            "--params",
            params,
            "--exclude",
            "S02",
            "--reason",
            "bag dropped on the way",
        ],
    ));
    let list = ok(on(&arch, &["calibrations", "--json"]));
    let list: serde_json::Value = serde_json::from_slice(&list.stdout).unwrap();
    let list = list.as_array().unwrap();
    assert_eq!(list.len(), 2);
    assert_eq!(
        (list[0]["current"].as_bool(), list[1]["current"].as_bool()),
        (Some(false), Some(true))
    );
    assert_eq!(list[0]["slope"].as_f64(), Some(slope));
    assert_eq!(list[1]["excluded"][0]["sample_id"], "S02");
    assert_eq!(list[1]["excluded"][0]["reason"], "bag dropped on the way");
    assert_eq!(list[1]["train"]["n"], 3);
    let table = text(&ok(on(&arch, &["calibrations"])).stdout);
    assert!(table.lines().count() >= 3, "{table}");
}

#[test]
fn a_bad_sheet_imports_nothing_and_names_every_line_and_column() {
    let fx = fixture();
    let d = tempdir();
    let arch = d.path().join("arch");
    ok(on(&arch, &["plots", "import", fx.plots.to_str().unwrap()]));
    let csv = d.path().join("bad.csv");
    let bags = fx.root.join("bags");
    let b = |s: &str| bags.join(s).display().to_string();
    std::fs::write(
        &csv,
        format!(
            "sample_id,plot_id,date,fresh_weight_g,dry_weight_g,before_scan,after_scan\n\
             S01,P1,2021-08-11,500,40,{},{}\n\
             S02,P1,2021-08-11,500,-4,{},{}\n\
             S03,P9,2021-08-11,500,40,{},{}\n\
             S04,P1,2021-08-11,500,40,{},/nowhere/after.mcap\n",
            b("S01_before.mcap"),
            b("S01_after.mcap"),
            b("S02_before.mcap"),
            b("S02_after.mcap"),
            b("S03_before.mcap"),
            b("S03_after.mcap"),
            b("S04_before.mcap"),
        ),
    )
    .unwrap();
    let o = on(&arch, &["samples", "import", csv.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    let err = text(&o.stderr);
    assert!(err.contains(&csv.display().to_string()), "{err}");
    assert!(
        err.contains("line 3, column 5 (dry_weight_g): -4 g is negative"),
        "{err}"
    );
    assert!(
        err.contains("line 5, column 7 (after_scan): bag /nowhere/after.mcap not found"),
        "{err}"
    );
    assert!(err.contains("nothing imported"), "{err}");
    // The sheet's own errors come first; once fixed, the unknown plot is named.
    let listed = ok(on(&arch, &["samples", "list", "--json"]));
    assert_eq!(text(&listed.stdout).trim(), "[]");
    std::fs::write(
        &csv,
        format!(
            "sample_id,plot_id,date,fresh_weight_g,dry_weight_g,before_scan,after_scan\n\
             S01,P1,2021-08-11,500,40,{},{}\n\
             S03,P9,2021-08-11,500,40,{},{}\n",
            b("S01_before.mcap"),
            b("S01_after.mcap"),
            b("S03_before.mcap"),
            b("S03_after.mcap"),
        ),
    )
    .unwrap();
    let o = on(&arch, &["samples", "import", csv.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    let err = text(&o.stderr);
    assert!(
        err.contains("line 3, column 2 (plot_id): unknown plot \"P9\""),
        "{err}"
    );
    assert_eq!(
        text(&ok(on(&arch, &["samples", "list", "--json"])).stdout).trim(),
        "[]"
    );
}

#[test]
fn too_few_training_samples_store_no_version() {
    let fx = fixture();
    let (_d, arch) = archive_with_samples(fx);
    // Everything from the first date on is test: no training sample.
    let o = on(&arch, &["calibrate", "--test-from", "2021-08-11"]);
    assert_eq!(o.status.code(), Some(1));
    let err = text(&o.stderr);
    assert!(
        err.contains("0 training samples") && err.contains("at least 3"),
        "{err}"
    );
    let o = on(&arch, &["calibrate", "--exclude", "S77", "--reason", "x"]);
    assert!(
        text(&o.stderr).contains("S77: no such sample"),
        "{}",
        text(&o.stderr)
    );
    let o = on(&arch, &["calibrate", "--exclude", "S01"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(text(&o.stderr).contains("reason"), "{}", text(&o.stderr));
    let list = ok(on(&arch, &["calibrations", "--json"]));
    assert_eq!(text(&list.stdout).trim(), "[]");
}

/// A calibrate's JSON without what differs between equal runs (version number, when, timing).
fn comparable(mut v: serde_json::Value) -> serde_json::Value {
    let m = v.as_object_mut().unwrap();
    for k in ["version", "created_at", "current", "timing"] {
        m.remove(k);
    }
    v
}

#[test]
fn a_calibrate_after_one_more_sample_computes_only_its_change_cloud() {
    let fx = fixture();
    let d = tempdir();
    let arch = d.path().join("arch");
    ok(on(&arch, &["plots", "import", fx.plots.to_str().unwrap()]));
    // The sheet's scan paths are relative to it: both sheets sit beside the bags' folder.
    let full = fx.root.join("samples-all-six.csv");
    std::fs::write(&full, sheet(fx)).unwrap();
    let five = fx.root.join("samples-first-five.csv");
    let text: String = sheet(fx)
        .lines()
        .take(6)
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(&five, text).unwrap();
    let grid = fx.root.join("cache-grid.toml");
    std::fs::write(&grid, "[search]\nexgr_th = [0.1, 0.2]\n").unwrap();
    let calibrate = |arch: &Path, extra: &[&str]| -> serde_json::Value {
        let mut args = vec![
            "calibrate",
            "--test-from",
            "2021-08-16",
            "--params",
            grid.to_str().unwrap(),
            "--json",
        ];
        args.extend_from_slice(extra);
        serde_json::from_slice(&ok(on(arch, &args)).stdout).unwrap()
    };
    let counts = |v: &serde_json::Value| {
        (
            v["timing"]["change_clouds_computed"].as_u64().unwrap(),
            v["timing"]["change_clouds_cached"].as_u64().unwrap(),
        )
    };
    ok(on(&arch, &["samples", "import", five.to_str().unwrap()]));
    assert_eq!(counts(&calibrate(&arch, &[])), (5, 0));
    ok(on(&arch, &["samples", "import", full.to_str().unwrap()]));
    let added = calibrate(&arch, &[]);
    assert_eq!(counts(&added), (1, 5), "{}", added["timing"]);

    // The same as a calibrate that computed every change cloud.
    let d2 = tempdir();
    let fresh = d2.path().join("arch");
    ok(on(&fresh, &["plots", "import", fx.plots.to_str().unwrap()]));
    ok(on(&fresh, &["samples", "import", full.to_str().unwrap()]));
    let uncached = calibrate(&fresh, &[]);
    assert_eq!(counts(&uncached), (6, 0));
    assert_eq!(comparable(added), comparable(uncached));

    // Segmentation is after the change cloud: a new C_th still finds every cloud; a
    // parameter of an earlier stage invalidates them all.
    let with_params = |name: &str, toml: &str| -> serde_json::Value {
        let path = fx.root.join(name);
        std::fs::write(&path, toml).unwrap();
        let args = ["calibrate", "--params", path.to_str().unwrap(), "--json"];
        serde_json::from_slice(&ok(on(&arch, &args)).stdout).unwrap()
    };
    let v = with_params(
        "cache-seg.toml",
        "[search]\nexgr_th = [0.1, 0.2]\n[pipeline.segment]\nc_th = 100\n",
    );
    assert_eq!(counts(&v), (0, 6));
    let v = with_params(
        "cache-ground.toml",
        "[search]\nexgr_th = [0.1, 0.2]\n[pipeline.ground]\nseed = 1\n",
    );
    assert_eq!(counts(&v), (6, 0));
}
