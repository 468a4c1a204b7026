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

#[test]
fn a_sample_sheet_names_sqlite3_bags_as_a_folder_and_as_a_db3() {
    let d = tempdir();
    let before = d.path().join("before_bag");
    let after = d.path().join("after_bag");
    if python(
        "write_rosbag2.py",
        &[before.to_str().unwrap(), "d16", "one"],
    )
    .is_none()
    {
        return;
    }
    python("write_rosbag2.py", &[after.to_str().unwrap(), "d32", "one"]);
    let arch = d.path().join("arch");
    ok(on(
        &arch,
        &[
            "plots",
            "import",
            plot_around_the_drive(d.path()).to_str().unwrap(),
        ],
    ));
    let sheet = d.path().join("samples.csv");
    std::fs::write(
        &sheet,
        "sample_id,plot_id,date,fresh_weight_g,dry_weight_g,before_scan,after_scan\n\
         S01,P1,2021-08-11,612.5,88.1,before_bag,after_bag/bag_0.db3\n",
    )
    .unwrap();
    let o = ok(on(&arch, &["samples", "import", sheet.to_str().unwrap()]));
    assert!(
        out(&o).contains("1 samples added, 0 unchanged, 2 bags ingested"),
        "{}",
        out(&o)
    );
    let s = samples_json(&arch);
    assert_eq!(s.len(), 1);
    // Both are stored as MCAP conversions under their own hashes, as ingest stores them.
    for key in ["before_bag_sha256", "after_bag_sha256"] {
        let sha = s[0][key].as_str().unwrap();
        let stored = arch.join("bags").join(format!("{sha}.mcap"));
        let bytes = std::fs::read(&stored).unwrap_or_else(|e| panic!("{key}: {e}"));
        assert!(bytes.starts_with(b"\x89MCAP0\r\n"), "{key} is not MCAP");
        assert_eq!(frames(&stored).len(), 3, "{key}: write.py's three frames");
    }
    assert_ne!(s[0]["before_bag_sha256"], s[0]["after_bag_sha256"]);
    // The same sheet again finds its (converted) bags archived: nothing changes.
    let o = ok(on(&arch, &["samples", "import", sheet.to_str().unwrap()]));
    assert!(
        out(&o).contains("0 samples added, 1 unchanged, 0 bags ingested"),
        "{}",
        out(&o)
    );
    // A folder that is no bag is named as missing, with its row and column.
    std::fs::create_dir_all(d.path().join("empty_dir")).unwrap();
    std::fs::write(
        &sheet,
        "sample_id,plot_id,date,fresh_weight_g,dry_weight_g,before_scan,after_scan\n\
         S02,P1,2021-08-11,612.5,88.1,empty_dir,after_bag\n",
    )
    .unwrap();
    let o = on(&arch, &["samples", "import", sheet.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(
        err(&o).contains("line 2") && err(&o).contains("empty_dir not found"),
        "{}",
        err(&o)
    );
}

/// `ogrinfo -so -al`: each layer's name with its summary block.
fn ogr_layers(text: &str) -> std::collections::BTreeMap<String, String> {
    text.split("Layer name: ")
        .skip(1)
        .filter_map(|b| {
            let (name, rest) = b.split_once('\n')?;
            Some((name.trim().to_string(), rest.to_string()))
        })
        .collect()
}

fn feature_count(block: &str) -> Option<usize> {
    block
        .lines()
        .find_map(|l| l.strip_prefix("Feature Count: "))
        .and_then(|n| n.trim().parse().ok())
}

/// A small simulated season through the binary, exported as a GeoPackage: GDAL's
/// `ogrinfo` lists every layer with the feature count the archive's own commands give.
#[test]
fn a_geopackage_export_reads_in_ogr_with_every_layer_and_its_count() {
    let d = tempdir();
    let sim = d.path().join("sim");
    let arch = d.path().join("arch");
    ok(haulm()
        .args(["simulate", "--out"])
        .arg(&sim)
        .args(["--plots", "3", "--weeks", "4", "-q"])
        .output()
        .unwrap());
    let truth = haulm::sim::truth::Truth::load(&sim.join("truth.json")).unwrap();
    let p = |x: PathBuf| x.to_str().unwrap().to_string();
    let run = |args: &[String]| {
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        on(&arch, &a)
    };
    ok(run(&[
        "plots".into(),
        "import".into(),
        p(sim.join("plots.geojson")),
    ]));
    ok(run(&[
        "ingest".into(),
        "--reference".into(),
        p(sim.join(&truth.reference.bag)),
    ]));
    let mut weekly = vec!["ingest".to_string()];
    weekly.extend(truth.weeks.iter().map(|w| p(sim.join(&w.bag))));
    ok(run(&weekly));
    ok(run(&[
        "samples".into(),
        "import".into(),
        p(sim.join("samples/samples.csv")),
    ]));
    ok(run(&["calibrate".into()]));
    let o = on(&arch, &["estimate", "--json"]);
    assert!(matches!(o.status.code(), Some(0 | 3)), "{}", err(&o));
    let est: serde_json::Value = serde_json::from_str(&out(&o)).unwrap();

    let json = |args: &[&str]| -> serde_json::Value {
        serde_json::from_str(&out(&ok(on(&arch, args)))).unwrap()
    };
    let status = json(&["status", "--json"]);
    let rows = json(&["season", "--json"]);
    let rows = rows.as_array().unwrap();
    let mut latest: std::collections::BTreeMap<&str, &str> = Default::default();
    for r in rows {
        latest.insert(r["plot_id"].as_str().unwrap(), r["flag"].as_str().unwrap());
    }
    let want = [
        ("plots", status["plots"].as_array().unwrap().len()),
        ("plot_weeks", rows.len()),
        ("samples", samples_json(&arch).len()),
        ("frames", status["frames"].as_u64().unwrap() as usize),
        (
            "scouting_points",
            latest.values().filter(|f| **f != "none").count(),
        ),
    ];
    assert!(
        want.iter().all(|(l, n)| *l == "scouting_points" || *n > 0),
        "{want:?}"
    );

    let gpkg = d.path().join("out/season.gpkg");
    std::fs::create_dir_all(gpkg.parent().unwrap()).unwrap();
    std::fs::write(&gpkg, b"last week's export, replaced").unwrap();
    let o = ok(on(
        &arch,
        &[
            "export",
            "--format",
            "gpkg",
            "--out",
            gpkg.to_str().unwrap(),
        ],
    ));
    for (layer, n) in want {
        assert!(
            err(&o).contains(&format!("{layer} {n}")),
            "{layer}: {}",
            err(&o)
        );
    }
    let left: Vec<_> = std::fs::read_dir(gpkg.parent().unwrap())
        .unwrap()
        .flatten()
        .map(|e| e.file_name())
        .collect();
    assert_eq!(left.len(), 1, "only the GeoPackage: {left:?}");

    let db =
        rusqlite::Connection::open_with_flags(&gpkg, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
            .unwrap();
    let one = |sql: &str| -> i64 { db.query_row(sql, [], |r| r.get(0)).unwrap() };
    assert_eq!(one("PRAGMA application_id").to_be_bytes()[4..], *b"GPKG");
    assert_eq!(one("PRAGMA user_version"), 10300);
    // the frames' verdicts are the estimate's
    assert_eq!(
        one("SELECT count(*) FROM frames WHERE status = 'accepted'"),
        est["accepted"].as_i64().unwrap()
    );
    assert_eq!(
        one("SELECT count(*) FROM frames WHERE status = 'rejected'"),
        est["rejected"].as_i64().unwrap()
    );
    drop(db);

    let ogr = std::process::Command::new("ogrinfo")
        .arg("--version")
        .output();
    if !ogr.as_ref().is_ok_and(|o| o.status.success()) {
        assert!(!common::under_ci(), "ogrinfo missing under CI");
        eprintln!("skipping the ogrinfo part: ogrinfo (gdal-bin) is not installed");
        return;
    }
    let o = std::process::Command::new("ogrinfo")
        .args(["-ro", "-so", "-al"])
        .arg(&gpkg)
        .output()
        .unwrap();
    assert!(o.status.success(), "ogrinfo: {}", err(&o));
    assert!(!err(&o).contains("ERROR"), "{}", err(&o));
    let layers = ogr_layers(&out(&o));
    assert_eq!(layers.len(), 5, "{}", out(&o));
    for (layer, n) in want {
        let block = layers
            .get(layer)
            .unwrap_or_else(|| panic!("no layer {layer}: {}", out(&o)));
        assert_eq!(feature_count(block), Some(n), "{layer}: {block}");
        assert!(block.contains("WGS 84"), "{layer}: {block}");
    }
    assert!(
        layers["plots"].contains("Geometry: Polygon"),
        "{}",
        layers["plots"]
    );
    assert!(
        layers["frames"].contains("Geometry: Point"),
        "{}",
        layers["frames"]
    );
    let weeks = &layers["plot_weeks"];
    assert!(
        weeks.contains("date: Date") && weeks.contains("date_end: Date"),
        "{weeks}"
    );
    assert!(
        weeks.contains("dm_g_m2: Real") && weeks.contains("flag: String"),
        "{weeks}"
    );
    assert!(
        layers["frames"].contains("time: DateTime"),
        "{}",
        layers["frames"]
    );
    // Every geometry decodes: GDAL prints the features as WKT.
    let o = std::process::Command::new("ogrinfo")
        .args(["-ro", "-al", "-q"])
        .arg(&gpkg)
        .args(["plots", "frames"])
        .output()
        .unwrap();
    assert!(
        o.status.success() && !err(&o).contains("ERROR"),
        "{}",
        err(&o)
    );
    assert_eq!(
        out(&o).matches("POLYGON ((").count(),
        want[0].1,
        "{}",
        out(&o)
    );
    assert!(out(&o).contains("POINT ("), "{}", out(&o));
}

#[test]
fn a_geopackage_needs_a_file_and_names_one_it_cannot_write() {
    let d = tempdir();
    let arch = d.path().join("arch");
    ok(on(
        &arch,
        &[
            "plots",
            "import",
            plot_around_the_drive(d.path()).to_str().unwrap(),
        ],
    ));
    let o = on(&arch, &["export", "--format", "gpkg"]);
    assert_eq!(o.status.code(), Some(2), "usage: {}", err(&o));
    assert!(err(&o).contains("--out"), "{}", err(&o));
    let dir = d.path().join("a_dir.gpkg");
    std::fs::create_dir_all(&dir).unwrap();
    let o = on(
        &arch,
        &["export", "--format", "gpkg", "--out", dir.to_str().unwrap()],
    );
    assert_eq!(o.status.code(), Some(1), "{}", err(&o));
    assert!(
        err(&o).contains("a_dir.gpkg") && err(&o).contains("is a directory"),
        "{}",
        err(&o)
    );
    // Plots only, no season yet: every layer is still there.
    let gpkg = d.path().join("plots.gpkg");
    ok(on(
        &arch,
        &[
            "export",
            "--format",
            "gpkg",
            "--out",
            gpkg.to_str().unwrap(),
        ],
    ));
    let db = rusqlite::Connection::open(&gpkg).unwrap();
    let names: Vec<String> = db
        .prepare("SELECT table_name FROM gpkg_contents ORDER BY table_name")
        .unwrap()
        .query_map([], |r| r.get(0))
        .unwrap()
        .map(|r| r.unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "frames",
            "plot_weeks",
            "plots",
            "samples",
            "scouting_points"
        ]
    );
    let n: i64 = db
        .query_row("SELECT count(*) FROM plots", [], |r| r.get(0))
        .unwrap();
    assert_eq!(n, 1);
}
