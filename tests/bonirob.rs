//! Real field RGB-D: the BoniRob "Sugar Beets 2016" sample (a Kinect v2 at 1.13 m over
//! sugar-beet seedlings, Leica RTK), written as an S21-style bag by the official Python mcap
//! writer (`tests/interop/bonirob_bag.py`), through `haulm volume` without `--params`.
//!
//! What must hold (the data's README and the registration's purpose): the soil is found at
//! ~1.13 m although the report's band is 1.6–1.8 m; consecutive frames 0.24–0.26 m apart by
//! RTK are registered to within 3 cm of that displacement, backwards along the image's y
//! (the robot drives forward, image up); that holds with the GNSS and, from the soil's
//! texture alone, without it (with the static-part mask on, so the robot's frame in view does not
//! pin the pair to identity);
//! frames 0.49 m apart are registered or refused with a reason; seedlings give under 0.5 L
//! of segmented volume (a negative control for false biomass).

use std::path::Path;

use crate::common::{haulm, python, tempdir, testdata};

/// Leica fixes: (unix s, lat, lon).
fn leica(dir: &Path) -> Vec<(f64, f64, f64)> {
    std::fs::read_to_string(dir.join("bonirob_test/gps/leica/gps.txt"))
        .expect("leica gps.txt")
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
            (v[0], v[1], v[2])
        })
        .collect()
}

/// The RTK distance between the camera stamps `a` and `b` (linear interpolation, local
/// equirectangular metres: fine over a metre).
fn rtk_distance(fixes: &[(f64, f64, f64)], a: f64, b: f64) -> f64 {
    let at = |t: f64| {
        let i = fixes
            .partition_point(|f| f.0 <= t)
            .clamp(1, fixes.len() - 1);
        let (f0, f1) = (fixes[i - 1], fixes[i]);
        let w = (t - f0.0) / (f1.0 - f0.0);
        (f0.1 + w * (f1.1 - f0.1), f0.2 + w * (f1.2 - f0.2))
    };
    let (p, q) = (at(a), at(b));
    let m_lat = 111_132.954 - 559.822 * (2.0 * p.0.to_radians()).cos();
    let m_lon = 111_412.84 * p.0.to_radians().cos();
    ((q.0 - p.0) * m_lat).hypot((q.1 - p.1) * m_lon)
}

fn stamps(dir: &Path) -> Vec<f64> {
    std::fs::read_to_string(dir.join("bonirob_test/camera/kinect/timestamp/timestamps.txt"))
        .expect("timestamps")
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.trim().parse().unwrap())
        .collect()
}

/// `haulm volume BAG BAG --before-frame i --after-frame j --json [--params P]`: (exit code,
/// JSON, stderr).
fn volume(
    bag: &Path,
    i: usize,
    j: usize,
    params: Option<&Path>,
) -> (i32, Option<serde_json::Value>, String) {
    let mut c = haulm();
    c.arg("volume");
    if let Some(p) = params {
        c.arg("--params").arg(p);
    }
    let out = c
        .arg(bag)
        .arg(bag)
        .args([
            "--before-frame",
            &i.to_string(),
            "--after-frame",
            &j.to_string(),
            "--json",
        ])
        .output()
        .expect("spawn haulm");
    (
        out.status.code().unwrap_or(-1),
        serde_json::from_slice(&out.stdout).ok(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn bonirob_kinect_pairs_register_to_rtk_without_params() {
    let Some(data) = testdata("bonirob-sugarbeets2016-sample") else {
        return;
    };
    let Some(py) = python() else { return };
    let dir = tempdir();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/interop/bonirob_bag.py");
    let fixes = leica(&data);
    let mask = dir.path().join("mask.toml");
    std::fs::write(&mask, "[mask]\ndetect_static = true\n").unwrap();
    let t = stamps(&data);
    for mode in ["gnss", "nognss"] {
        let bag = dir.path().join(format!("{mode}.mcap"));
        let st = std::process::Command::new(&py)
            .arg(&script)
            .arg(&data)
            .arg(&bag)
            .arg(mode)
            .status()
            .expect("python");
        assert!(st.success(), "bonirob_bag.py {mode}");
        for (i, j) in [(0usize, 1usize), (1, 2), (2, 3), (0, 2)] {
            let want = rtk_distance(&fixes, t[i], t[j]);
            // Without GNSS only the texture places the pair, and the robot's frame and wheels
            // in view would pin it to the identity: the static-part mask (opt-in) is on.
            let params = (mode == "nognss").then_some(mask.as_path());
            let (code, v, err) = volume(&bag, i, j, params);
            let what = format!("{mode} {i}→{j} (RTK {want:.3} m)");
            if j - i == 2 && code != 0 {
                // 0.49 m apart: refusing is allowed, with the axes nothing fixed.
                assert!(
                    err.contains("not registered: no source fixed"),
                    "{what}: {err}"
                );
                continue;
            }
            assert_eq!(code, 0, "{what}: {err}");
            let v = v.expect("json");
            let p = &v["pairs"][0];
            let h = p["ground_after"]["camera_height_m"].as_f64().unwrap();
            assert!((h - 1.13).abs() < 0.03, "{what}: camera height {h}");
            let m = &p["icp"]["transform"];
            let (x, y) = (m[0][3].as_f64().unwrap(), m[1][3].as_f64().unwrap());
            let got = x.hypot(y);
            // The figures, for `--nocapture` and closing notes.
            eprintln!(
                "{what}: registered ({x:.3}, {y:.3}) m, |{got:.3}| m, ground σ {}",
                p["icp"]["observability"]["ground_sigma_m"]
            );
            assert!(
                (got - want).abs() < 0.03 && y < 0.0 && x.abs() < 0.05,
                "{what}: registered ({x:.3}, {y:.3}) m, |{got:.3}|; {}",
                p["initial_transform"]
            );
            let obs = &p["icp"]["observability"];
            assert_eq!(
                obs["unconstrained"].as_array().map(Vec::len),
                Some(0),
                "{what}"
            );
            let soc = v["sum_of_columns_l"].as_f64().unwrap();
            assert!(soc < 0.5, "{what}: segmented volume {soc} L of seedlings");
        }
    }
}
