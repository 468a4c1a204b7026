//! Integration tests: recordings, sheets and GIS files as other tools write them, through
//! the binary. Every input here is written by an independent tool (Python `rosbags`, the
//! official mcap writer, `openpyxl`), never by haulm.

use std::path::{Path, PathBuf};
use std::process::Output;

use haulm::bag::read::{ReadOptions, for_each_frame};
use haulm::frame::Frame;

use crate::common::{self, haulm, on, tempdir};

fn out(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn err(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[track_caller]
fn ok(o: Output) -> Output {
    assert!(o.status.success(), "haulm failed: {}\n{}", err(&o), out(&o));
    o
}

fn python(script: &str, args: &[&str]) -> Option<()> {
    let py = common::python()?;
    let script = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/interop")
        .join(script);
    let o = std::process::Command::new(py)
        .arg(&script)
        .args(args)
        .output()
        .expect("spawn python");
    assert!(
        o.status.success(),
        "{} failed: {}",
        script.display(),
        String::from_utf8_lossy(&o.stderr)
    );
    Some(())
}

fn frames(path: &Path) -> Vec<Frame> {
    let mut v = Vec::new();
    for_each_frame(path, &ReadOptions::default(), |f| {
        v.push(f);
        Ok(())
    })
    .unwrap();
    v
}

fn inspect_json(path: &Path) -> serde_json::Value {
    let o = ok(haulm()
        .arg("inspect")
        .arg(path)
        .arg("--json")
        .output()
        .unwrap());
    serde_json::from_str(&out(&o)).unwrap()
}

/// One plot around write.py's drive (55.3 N, 11.4 E, 0–9 m east), as GeoJSON.
fn plot_around_the_drive(dir: &Path) -> PathBuf {
    let f = haulm::geo::LocalFrame::new(55.3, 11.4, 0.0);
    let ring: Vec<[f64; 2]> = [
        [-5.0, -5.0],
        [20.0, -5.0],
        [20.0, 5.0],
        [-5.0, 5.0],
        [-5.0, -5.0],
    ]
    .iter()
    .map(|c| {
        let (lat, lon, _) = f.to_wgs84(c[0], c[1], 0.0);
        [lon, lat]
    })
    .collect();
    let fc = serde_json::json!({"type": "FeatureCollection", "features": [{
        "type": "Feature", "properties": {"plot_id": "P1"},
        "geometry": {"type": "Polygon", "coordinates": [ring]}}]});
    let p = dir.join("plots.geojson");
    std::fs::write(&p, fc.to_string()).unwrap();
    p
}

#[test]
fn a_split_sqlite3_bag_from_rosbags_is_one_recording_with_the_mcap_bags_pixels() {
    let d = tempdir();
    let folder = d.path().join("humble_bag");
    let mcap = d.path().join("same.mcap");
    if python(
        "write_rosbag2.py",
        &[folder.to_str().unwrap(), "d32", "split"],
    )
    .is_none()
    {
        return;
    }
    python("write.py", &[mcap.to_str().unwrap(), "none", "d32"]);
    assert!(folder.join("bag_0.db3").is_file() && folder.join("bag_1.db3").is_file());

    // inspect: the folder is one recording of both files; a .db3 alone is its own part
    let js = inspect_json(&folder);
    assert_eq!(js["storage"], "sqlite3");
    assert_eq!(js["frames"].as_array().unwrap().len(), 3);
    let total: u64 = js["topics"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["count"].as_u64().unwrap())
        .sum();
    assert_eq!(
        total, 179,
        "167 fixes + 3 × (colour, depth, two camera_infos)"
    );
    let part = inspect_json(&folder.join("bag_0.db3"));
    assert_eq!(part["frames"].as_array().unwrap().len(), 2);
    let table = out(&ok(haulm().arg("inspect").arg(&folder).output().unwrap()));
    assert!(table.contains("storage:  rosbag2 sqlite3"), "{table}");

    // the same frames, pixel for pixel, as the MCAP the official writer made of the same
    // messages
    let (a, b) = (frames(&folder), frames(&mcap));
    assert_eq!(a.len(), 3);
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.stamp_ns, y.stamp_ns);
        assert_eq!(x.color, y.color);
        assert_eq!(x.intrinsics, y.intrinsics);
        assert_eq!(x.position, y.position);
        let same = x
            .depth
            .metres
            .iter()
            .zip(&y.depth.metres)
            .all(|(p, q)| p == q || (p.is_nan() && q.is_nan()));
        assert!(same, "depth of frame {}", x.stamp_ns);
    }

    // ingest stores the folder as one MCAP conversion; again, it is archived already
    let arch = d.path().join("arch");
    ok(on(
        &arch,
        &[
            "plots",
            "import",
            plot_around_the_drive(d.path()).to_str().unwrap(),
        ],
    ));
    let o = ok(on(&arch, &["ingest", d.path().to_str().unwrap()]));
    let e = err(&o);
    assert!(
        e.contains("2 new, 0 already archived, 0 failed; 6 frames"),
        "{e}"
    );
    let o = ok(on(&arch, &["ingest", folder.to_str().unwrap()]));
    assert!(err(&o).contains("0 new, 1 already archived"), "{}", err(&o));
    let db = rusqlite::Connection::open(arch.join("haulm.sqlite")).unwrap();
    let (sha, name): (String, String) = db
        .query_row(
            "SELECT sha256, original_name FROM bag WHERE original_name = 'humble_bag'",
            [],
            |r| Ok((r.get(0)?, r.get(1)?)),
        )
        .unwrap();
    assert_eq!(name, "humble_bag");
    let stored = arch.join("bags").join(format!("{sha}.mcap"));
    let msgs = haulm::bag::raw::read_messages(&stored).unwrap();
    assert_eq!(msgs.len(), 179);
    let stored_frames = frames(&stored);
    assert_eq!(stored_frames.len(), 3);
    assert_eq!(stored_frames[2].color, a[2].color);
    // nothing left in the store's temp directory
    let tmp = arch.join("bags/tmp");
    let left = std::fs::read_dir(&tmp).map_or(0, |r| r.count());
    assert_eq!(left, 0, "temp files left in {}", tmp.display());
}

#[test]
fn compressed_colour_and_depth_from_the_official_mcap_writer() {
    let d = tempdir();
    let raw = d.path().join("raw.mcap");
    if python("write.py", &[raw.to_str().unwrap(), "zstd", "d16"]).is_none() {
        return;
    }
    let want = frames(&raw);
    for (colour, depth) in [("png", "d16"), ("jpeg", "cd16"), ("both", "d16")] {
        let p = d.path().join(format!("{colour}-{depth}.mcap"));
        python("write.py", &[p.to_str().unwrap(), "zstd", depth, colour]);
        let got = frames(&p);
        assert_eq!(got.len(), 3, "{colour} {depth}");
        let js = inspect_json(&p);
        let color_topic = js["color_topic"].as_str().unwrap().to_string();
        for (g, w) in got.iter().zip(&want) {
            // compressedDepth carries the same millimetres
            assert_eq!(g.depth.metres.len(), w.depth.metres.len());
            for (a, b) in g.depth.metres.iter().zip(&w.depth.metres) {
                assert!(
                    a == b || (a.is_nan() && b.is_nan()),
                    "{colour} {depth}: {a} vs {b}"
                );
            }
            match colour {
                // PNG is lossless; "both" has the raw topic, which wins over its black PNG
                "png" | "both" => assert_eq!(g.color, w.color, "{colour}"),
                _ => {
                    // JPEG at quality 95 on these gradients: close, not equal
                    let worst = g
                        .color
                        .rgb
                        .iter()
                        .zip(&w.color.rgb)
                        .map(|(a, b)| a.abs_diff(*b))
                        .max()
                        .unwrap();
                    assert!(worst <= 40, "jpeg off by {worst}");
                    assert!(g.color != w.color, "a lossy JPEG decoded exactly?");
                }
            }
        }
        let lossy = js["color_lossy"].as_bool().unwrap();
        assert_eq!(lossy, colour == "jpeg");
        if colour == "both" {
            assert_eq!(color_topic, "/multisense/left/image_rect_color");
        } else {
            assert_eq!(color_topic, "/multisense/left/image_rect_color/compressed");
        }
        if colour == "jpeg" {
            let o = ok(haulm().arg("inspect").arg(&p).output().unwrap());
            assert!(out(&o).contains("(JPEG: lossy"), "{}", out(&o));
            assert!(err(&o).contains("is JPEG: lossy"), "{}", err(&o));
        }
    }
}

/// An archive with plot P1 and two bags beside `dir`'s sheets (before.mcap, after.mcap).
fn sample_setup(d: &Path) -> Option<PathBuf> {
    python(
        "write.py",
        &[d.join("before.mcap").to_str().unwrap(), "zstd", "d16"],
    )?;
    python(
        "write.py",
        &[d.join("after.mcap").to_str().unwrap(), "zstd", "d32"],
    )?;
    let arch = d.join("arch");
    ok(on(
        &arch,
        &[
            "plots",
            "import",
            plot_around_the_drive(d).to_str().unwrap(),
        ],
    ));
    Some(arch)
}

fn samples_json(arch: &Path) -> Vec<serde_json::Value> {
    let o = ok(on(arch, &["samples", "list", "--json"]));
    serde_json::from_str::<serde_json::Value>(&out(&o))
        .unwrap()
        .as_array()
        .unwrap()
        .clone()
}

#[test]
fn an_xlsx_sheet_from_openpyxl_imports_with_its_date_cells() {
    let d = tempdir();
    let Some(arch) = sample_setup(d.path()) else {
        return;
    };
    let bad = d.path().join("bad.xlsx");
    python("write_xlsx.py", &[bad.to_str().unwrap(), "bad"]);
    let o = on(&arch, &["samples", "import", bad.to_str().unwrap()]);
    assert!(!o.status.success());
    let e = err(&o);
    assert!(e.contains("bad.xlsx"), "{e}");
    assert!(
        e.contains("row 4, column E (dry_weight_g): dry weight 900 g exceeds fresh weight 700 g"),
        "{e}"
    );
    assert!(
        samples_json(&arch).is_empty(),
        "a bad sheet imports nothing"
    );

    let good = d.path().join("good.xlsx");
    python("write_xlsx.py", &[good.to_str().unwrap(), "good"]);
    let o = ok(on(&arch, &["samples", "import", good.to_str().unwrap()]));
    assert!(out(&o).contains("2 samples added"), "{}", out(&o));
    let s = samples_json(&arch);
    assert_eq!(s.len(), 2);
    assert_eq!(s[0]["sample_id"], "S01");
    assert_eq!(s[0]["date"], "2021-08-11");
    assert_eq!(s[0]["fresh_weight_g"], 612.5);
    assert_eq!(s[0]["dry_weight_g"], 88.1);
    assert_eq!(s[1]["date"], "2021-08-18");
    assert_eq!(s[1]["dry_weight_g"], 101.25);
}

#[test]
fn a_semicolon_csv_with_decimal_commas_and_a_bom_imports() {
    let d = tempdir();
    let Some(arch) = sample_setup(d.path()) else {
        return;
    };
    let sheet = d.path().join("prøver.csv");
    std::fs::write(
        &sheet,
        "\u{feff}sample_id;plot_id;date;fresh_weight_g;dry_weight_g;before_scan;after_scan\r\n\
         S01;P1;11-08-2021;612,5;88,1;before.mcap;after.mcap\r\n",
    )
    .unwrap();
    ok(on(&arch, &["samples", "import", sheet.to_str().unwrap()]));
    let s = samples_json(&arch);
    assert_eq!(s.len(), 1);
    assert_eq!(s[0]["date"], "2021-08-11");
    assert_eq!(s[0]["fresh_weight_g"], 612.5);
    assert_eq!(s[0]["dry_weight_g"], 88.1);
}

#[test]
fn qgis_multipolygons_of_one_part_import_and_multi_part_ones_are_named() {
    let d = tempdir();
    let f = haulm::geo::LocalFrame::new(55.3, 11.4, 0.0);
    let ring = |e: f64| -> Vec<[f64; 2]> {
        [
            [e, 0.0],
            [e + 3.0, 0.0],
            [e + 3.0, 10.0],
            [e, 10.0],
            [e, 0.0],
        ]
        .iter()
        .map(|c| {
            let (lat, lon, _) = f.to_wgs84(c[0], c[1], 0.0);
            [lon, lat]
        })
        .collect()
    };
    // as QGIS 3 exports a layer to GeoJSON: a name, a crs member, MultiPolygon geometries
    let layer = |parts_of_b: usize| {
        let b: Vec<_> = (0..parts_of_b)
            .map(|k| vec![ring(10.0 + 5.0 * k as f64)])
            .collect();
        serde_json::json!({
            "type": "FeatureCollection", "name": "plots",
            "crs": {"type": "name", "properties": {"name": "urn:ogc:def:crs:OGC:1.3:CRS84"}},
            "features": [
                {"type": "Feature", "properties": {"plot_id": "A"},
                 "geometry": {"type": "MultiPolygon", "coordinates": [[ring(0.0)]]}},
                {"type": "Feature", "properties": {"plot_id": "B"},
                 "geometry": {"type": "MultiPolygon", "coordinates": b}}]})
        .to_string()
    };
    let arch = d.path().join("arch");
    let bad = d.path().join("two_parts.geojson");
    std::fs::write(&bad, layer(2)).unwrap();
    let o = on(&arch, &["plots", "import", bad.to_str().unwrap()]);
    assert!(!o.status.success());
    let e = err(&o);
    assert!(
        e.contains("two_parts.geojson") && e.contains("plot \"B\""),
        "{e}"
    );
    assert!(e.contains("MultiPolygon of 2 parts"), "{e}");
    let good = d.path().join("plots.geojson");
    std::fs::write(&good, layer(1)).unwrap();
    ok(on(&arch, &["plots", "import", good.to_str().unwrap()]));
    let o = ok(on(&arch, &["status", "--json"]));
    let js: serde_json::Value = serde_json::from_str(&out(&o)).unwrap();
    assert_eq!(js["plots"].as_array().map(|a| a.len()), Some(2), "{js}");
}
