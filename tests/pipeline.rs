//! Integration tests: pipeline (`haulm volume`, `haulm bench`) on bags of analytic scenes.

use std::path::Path;

use haulm::bag::{BagWriter, ColorEncoding, Topics};
use haulm::frame::Frame;
use haulm::pipeline::synthetic::{Camera, Noise, plant_pair};

use crate::common::{assert_close, haulm, python, tempdir};

fn write_bag(path: &Path, frames: &[Frame]) {
    let mut w = BagWriter::create(path, &Topics::default()).expect("create bag");
    for (k, f) in frames.iter().enumerate() {
        let mut f = f.clone();
        f.stamp_ns = 1_700_000_000_000_000_000 + k as i64 * 100_000_000;
        w.write_frame(&f, ColorEncoding::Bgr8).expect("write frame");
    }
    w.finish().expect("finish bag");
}

#[test]
fn volume_on_two_bags_reports_json_and_dumps_ply_readable_by_plyfile() {
    let dir = tempdir();
    let noise = Noise {
        depth_sigma_m: 0.003,
        missing: 0.02,
        seed: 9,
    };
    let (before, after, truth) = plant_pair(&noise, &Camera::s21());
    let (bp, ap) = (
        dir.path().join("before.mcap"),
        dir.path().join("after.mcap"),
    );
    write_bag(&bp, &[before]);
    write_bag(&ap, &[after]);
    let dump = dir.path().join("dump");
    let out = haulm()
        .args([
            "volume",
            bp.to_str().unwrap(),
            ap.to_str().unwrap(),
            "--json",
            "--dump",
        ])
        .arg(&dump)
        .output()
        .expect("spawn");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    let unseg = v["unsegmented_sum_of_columns_l"].as_f64().unwrap();
    assert_close(
        unseg,
        truth,
        0.1 * truth,
        "unsegmented sum of columns, litres",
    );
    let soc = v["sum_of_columns_l"].as_f64().unwrap();
    assert!(
        soc > 0.8 * truth && soc <= unseg * 1.05,
        "segmented {soc} vs truth {truth}"
    );
    assert!(v["convex_hull_l"].as_f64().unwrap() > 0.0);
    let pairs = v["pairs"].as_array().unwrap();
    assert_eq!(pairs.len(), 1);
    assert!(pairs[0]["icp"]["fitness"].as_f64().unwrap() > 0.9);
    assert!(pairs[0]["ground_after"]["inlier_ratio"].as_f64().unwrap() > 0.2);
    assert_eq!(v["params"]["segment"]["c_th"], 282);
    assert!(v["stages_ms"]["total"].as_f64().unwrap() > 0.0);
    let change_points = pairs[0]["counts"]["change_points"].as_u64().unwrap();
    let segmented = pairs[0]["counts"]["segmented_points"].as_u64().unwrap();
    for s in ["before", "after", "aligned", "change", "segmented"] {
        assert!(dump.join(format!("pair-0-0-{s}.ply")).exists(), "{s}.ply");
    }
    let Some(py) = python() else { return };
    let script = r#"
import sys
from plyfile import PlyData
d = sys.argv[1]
for name in ["before", "change", "segmented"]:
    v = PlyData.read(f"{d}/pair-0-0-{name}.ply")["vertex"]
    print(name, v.count, ",".join(p.name for p in v.properties))
"#;
    let out = std::process::Command::new(py)
        .arg("-c")
        .arg(script)
        .arg(&dump)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let lines: Vec<&str> = text.lines().collect();
    let before_n = pairs[0]["counts"]["before_points"].as_u64().unwrap();
    assert_eq!(
        lines[0],
        format!("before {before_n} x,y,z,red,green,blue,exgr")
    );
    assert_eq!(lines[1], format!("change {change_points} x,y,z,dz,dexgr"));
    assert_eq!(
        lines[2],
        format!("segmented {segmented} x,y,z,dz,dexgr,cluster")
    );
}

#[test]
fn volume_rejects_unknown_parameter_keys_and_missing_bags_by_name() {
    let dir = tempdir();
    let params = dir.path().join("p.toml");
    std::fs::write(&params, "[segment]\nc_thresh = 3\n").unwrap();
    let bag = dir.path().join("nope.mcap");
    let out = haulm()
        .args([
            "volume",
            bag.to_str().unwrap(),
            bag.to_str().unwrap(),
            "--params",
        ])
        .arg(&params)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("p.toml") && err.contains("c_thresh"), "{err}");
    let out = haulm()
        .args(["volume", bag.to_str().unwrap(), bag.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("nope.mcap"));
}

#[test]
fn bench_prints_stage_medians_for_one_and_all_threads() {
    let out = haulm()
        .args(["bench", "--repeat", "1", "--json"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["pixels"], 544 * 1024);
    let t = v["timings"].as_array().unwrap();
    assert_eq!(t[0]["threads"], 1);
    for stage in [
        "cloud", "ground", "align", "resample", "subtract", "segment", "volume", "total",
    ] {
        assert!(t[0]["median_ms"][stage].as_f64().unwrap() >= 0.0, "{stage}");
    }
    let truth = v["truth_removed_l"].as_f64().unwrap();
    let unseg = v["volumes"]["unsegmented_sum_of_columns_l"]
        .as_f64()
        .unwrap();
    assert_close(unseg, truth, 0.1 * truth, "bench pair unsegmented volume");
}
