//! Integration tests: the archive through the real binary (plots, status, schema versions,
//! ingest reliability).

use std::path::{Path, PathBuf};
use std::process::Output;

use crate::common::{haulm, tempdir};

/// Run haulm on archive `arch` with `args`.
fn on(arch: &Path, args: &[&str]) -> Output {
    haulm()
        .arg("--archive")
        .arg(arch)
        .args(args)
        .env_remove("HAULM_ARCHIVE")
        .output()
        .expect("spawn haulm")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

#[track_caller]
fn ok(o: Output) -> Output {
    assert!(
        o.status.success(),
        "haulm failed: {}\n{}",
        stderr(&o),
        stdout(&o)
    );
    o
}

/// A `w`×`h` m rectangle `(e, n)` m east/north of (55.3264 N, 11.3916 E), as GeoJSON
/// (lon, lat) positions, built with the crate's own exact ENU inverse.
fn rect_coords(e: f64, n: f64, w: f64, h: f64) -> Vec<[f64; 2]> {
    let f = haulm::geo::LocalFrame::new(55.3264, 11.3916, 0.0);
    [[e, n], [e + w, n], [e + w, n + h], [e, n + h], [e, n]]
        .iter()
        .map(|c| {
            let (lat, lon, _) = f.to_wgs84(c[0], c[1], 0.0);
            [lon, lat]
        })
        .collect()
}

fn feature(id: &str, name: &str, coords: &[[f64; 2]]) -> serde_json::Value {
    serde_json::json!({
        "type": "Feature",
        "properties": { "plot_id": id, "name": name },
        "geometry": { "type": "Polygon", "coordinates": [coords] }
    })
}

fn write_fc(path: &Path, features: Vec<serde_json::Value>) -> PathBuf {
    let fc = serde_json::json!({ "type": "FeatureCollection", "features": features });
    std::fs::write(path, fc.to_string()).unwrap();
    path.to_path_buf()
}

const NASTY_ID: &str = "A1'); DROP TABLE plot; --";
const NASTY_NAME: &str = "\"North\" <b>O'Brien</b> & <script>alert(1)</script>";

fn two_plots(dir: &Path) -> PathBuf {
    write_fc(
        &dir.join("plots.geojson"),
        vec![
            feature(NASTY_ID, NASTY_NAME, &rect_coords(0.0, 0.0, 10.0, 3.0)),
            feature("B2", "B2", &rect_coords(12.0, 0.0, 10.0, 3.0)),
        ],
    )
}

#[test]
fn plot_names_with_quotes_html_and_sql_are_stored_and_shown_verbatim() {
    let d = tempdir();
    let arch = d.path().join("arch");
    let plots = two_plots(d.path());
    let o = ok(on(&arch, &["plots", "import", plots.to_str().unwrap()]));
    assert!(stderr(&o).contains("2 added"), "{}", stderr(&o));
    let list: serde_json::Value =
        serde_json::from_str(&stdout(&ok(on(&arch, &["plots", "list", "--json"])))).unwrap();
    let first = &list[0];
    assert_eq!(first["id"], NASTY_ID);
    assert_eq!(first["name"], NASTY_NAME);
    // 10 m × 3 m, projected from degrees back into the field frame.
    let area = first["area_m2"].as_f64().unwrap();
    assert!((area - 30.0).abs() < 0.01, "area {area}");
    let status = stdout(&ok(on(&arch, &["status"])));
    assert!(
        status.contains(NASTY_ID) && status.contains(NASTY_NAME),
        "{status}"
    );
    let js: serde_json::Value =
        serde_json::from_str(&stdout(&ok(on(&arch, &["status", "--json"])))).unwrap();
    assert_eq!(js["plots"].as_array().unwrap().len(), 2);
    assert_eq!(js["plots_without_reference"][0], NASTY_ID);
    assert_eq!(js["bags"], 0);
    // The database itself holds the bytes verbatim.
    let c = rusqlite::Connection::open(arch.join("haulm.sqlite")).unwrap();
    let name: String = c
        .query_row("SELECT name FROM plot WHERE id = ?1", [NASTY_ID], |r| {
            r.get(0)
        })
        .unwrap();
    assert_eq!(name, NASTY_NAME);
}

#[test]
fn reimport_is_a_no_op_and_a_changed_polygon_needs_replace() {
    let d = tempdir();
    let arch = d.path().join("arch");
    let plots = two_plots(d.path());
    let p = plots.to_str().unwrap();
    ok(on(&arch, &["plots", "import", p]));
    let o = ok(on(&arch, &["plots", "import", p]));
    assert!(stderr(&o).contains("0 added") && stderr(&o).contains("2 unchanged"));
    let changed = write_fc(
        &d.path().join("changed.geojson"),
        vec![feature("B2", "B2", &rect_coords(12.0, 0.0, 10.0, 6.0))],
    );
    let o = on(&arch, &["plots", "import", changed.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    let e = stderr(&o);
    assert!(
        e.contains("changed.geojson") && e.contains("--replace"),
        "{e}"
    );
    ok(on(
        &arch,
        &["plots", "import", "--replace", changed.to_str().unwrap()],
    ));
    let list: serde_json::Value =
        serde_json::from_str(&stdout(&ok(on(&arch, &["plots", "list", "--json"])))).unwrap();
    let b2 = list
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["id"] == "B2")
        .unwrap();
    assert!((b2["area_m2"].as_f64().unwrap() - 60.0).abs() < 0.01);
}

#[test]
fn bad_plot_files_are_refused_with_the_reason_and_import_nothing() {
    let d = tempdir();
    let arch = d.path().join("arch");
    // (lat, lon) order: every value is in range in Denmark, but the first plot's frame is
    // then fixed off Somalia and ... the check that catches it is the second import, so here
    // the swapped file is imported against an existing field.
    ok(on(
        &arch,
        &["plots", "import", two_plots(d.path()).to_str().unwrap()],
    ));
    let swapped: Vec<[f64; 2]> = rect_coords(30.0, 0.0, 5.0, 5.0)
        .iter()
        .map(|p| [p[1], p[0]])
        .collect();
    let cases: Vec<(&str, Vec<serde_json::Value>, &str)> = vec![
        ("swapped", vec![feature("S", "S", &swapped)], "(lat, lon)"),
        (
            "bowtie",
            vec![feature("X", "X", &{
                let mut r = rect_coords(40.0, 0.0, 5.0, 5.0);
                r.swap(1, 2);
                r
            })],
            "intersects itself",
        ),
        (
            "dupe",
            vec![
                feature("D", "D", &rect_coords(50.0, 0.0, 5.0, 5.0)),
                feature("D", "D", &rect_coords(60.0, 0.0, 5.0, 5.0)),
            ],
            "more than once",
        ),
        (
            "open",
            vec![feature("O", "O", &rect_coords(70.0, 0.0, 5.0, 5.0)[..4])],
            "not closed",
        ),
    ];
    for (name, feats, want) in cases {
        let f = write_fc(&d.path().join(format!("{name}.geojson")), feats);
        let o = on(&arch, &["plots", "import", f.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(1), "{name}");
        let e = stderr(&o);
        assert!(
            e.contains(&format!("{name}.geojson")) && e.contains(want),
            "{name}: {e}"
        );
    }
    let not_json = d.path().join("x.geojson");
    std::fs::write(&not_json, "plot_id,lat,lon\n").unwrap();
    let e = stderr(&on(&arch, &["plots", "import", not_json.to_str().unwrap()]));
    assert!(e.contains("x.geojson: not JSON"), "{e}");
    let list: serde_json::Value =
        serde_json::from_str(&stdout(&ok(on(&arch, &["plots", "list", "--json"])))).unwrap();
    assert_eq!(
        list.as_array().unwrap().len(),
        2,
        "only the first, good file's plots"
    );
}

#[test]
fn an_archive_from_a_newer_haulm_is_refused_by_every_command() {
    let d = tempdir();
    let arch = d.path().join("arch");
    ok(on(&arch, &["init"]));
    {
        let c = rusqlite::Connection::open(arch.join("haulm.sqlite")).unwrap();
        c.pragma_update(None, "user_version", 999).unwrap();
    }
    for args in [&["status"][..], &["init"], &["plots", "list"]] {
        let o = on(&arch, args);
        assert_eq!(o.status.code(), Some(1), "{args:?}");
        let e = stderr(&o);
        assert!(
            e.contains("newer haulm") && e.contains("haulm.sqlite"),
            "{args:?}: {e}"
        );
    }
    let c = rusqlite::Connection::open(arch.join("haulm.sqlite")).unwrap();
    let v: i64 = c
        .query_row("PRAGMA user_version", [], |r| r.get(0))
        .unwrap();
    assert_eq!(v, 999, "left as it was");
}

#[test]
fn every_command_creates_the_archive_on_first_use() {
    let d = tempdir();
    let arch = d.path().join("deep/new/arch");
    let o = ok(on(&arch, &["status", "--json"]));
    let js: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(
        js["schema_version"],
        haulm::archive::migrate::current_version()
    );
    assert!(arch.join("haulm.sqlite").is_file() && arch.join("bags").is_dir());
    let help = stdout(&ok(haulm().args(["ingest", "--help"]).output().unwrap()));
    assert!(help.contains("created on first use"), "{help}");
}

#[test]
fn a_file_that_is_not_an_archive_database_is_named() {
    let d = tempdir();
    let arch = d.path().join("arch");
    std::fs::create_dir_all(&arch).unwrap();
    std::fs::write(arch.join("haulm.sqlite"), vec![0x5a; 8192]).unwrap();
    let o = on(&arch, &["status"]);
    assert_eq!(o.status.code(), Some(1));
    let e = stderr(&o);
    assert!(e.contains("haulm.sqlite") && e.contains("not a"), "{e}");
}
