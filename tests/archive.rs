//! Integration tests: the archive through the real binary (plots, status, schema versions,
//! ingest reliability).

use std::path::{Path, PathBuf};
use std::process::Output;

use crate::common::{haulm, on, tempdir};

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
fn the_plant_spacing_is_stored_with_the_field_and_a_bad_one_changes_nothing() {
    let d = tempdir();
    let arch = d.path().join("arch");
    let plots = two_plots(d.path());
    let p = plots.to_str().unwrap();
    let spacing = |arch: &Path| -> (f64, f64) {
        let c = rusqlite::Connection::open(arch.join("haulm.sqlite")).unwrap();
        c.query_row("SELECT plant_in_row_m, row_spacing_m FROM field", [], |r| {
            Ok((r.get(0)?, r.get(1)?))
        })
        .unwrap()
    };
    // A new field takes the report's spacing.
    ok(on(&arch, &["plots", "import", p]));
    assert_eq!(spacing(&arch), (0.33, 0.75));
    let list = stdout(&ok(on(&arch, &["plots", "list"])));
    assert!(
        list.contains("0.330 m in the row × 0.750 m between rows (4.04 plants/m²)"),
        "{list}"
    );
    // One value given: the other is kept; the user is told to refit.
    let o = ok(on(
        &arch,
        &["plots", "import", p, "--in-row-spacing", "0.3"],
    ));
    assert!(
        stderr(&o).contains("refit the calibration"),
        "{}",
        stderr(&o)
    );
    assert_eq!(spacing(&arch), (0.3, 0.75));
    // Not a length: an error naming it, and the field keeps its spacing.
    let o = on(&arch, &["plots", "import", p, "--row-spacing=-0.9"]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("between_rows_m = -0.9"),
        "{}",
        stderr(&o)
    );
    assert_eq!(spacing(&arch), (0.3, 0.75));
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
fn only_commands_that_add_create_the_archive_the_others_name_the_missing_path() {
    let d = tempdir();
    let arch = d.path().join("deep/new/arch");
    for args in [
        &["status"][..],
        &["season"],
        &["report"],
        &["export", "--format", "csv", "--out", "x.csv"],
        &["calibrations"],
    ] {
        let o = on(&arch, args);
        assert_eq!(o.status.code(), Some(1), "{args:?}");
        let e = stderr(&o);
        assert!(
            e.contains("deep/new/arch") && e.contains("no such archive"),
            "{args:?}: {e}"
        );
        assert!(!arch.exists(), "{args:?} created the archive");
    }
    ok(on(&arch, &["init"]));
    let o = ok(on(&arch, &["status", "--json"]));
    let js: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(
        js["schema_version"],
        haulm::archive::migrate::current_version()
    );
    assert!(arch.join("haulm.sqlite").is_file() && arch.join("bags").is_dir());
    let help = stdout(&ok(haulm().args(["ingest", "--help"]).output().unwrap()));
    assert!(help.contains("created on first use by init"), "{help}");
    let help = stdout(&ok(haulm().arg("--help").output().unwrap()));
    assert!(help.contains("3  done, but some inputs failed"), "{help}");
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

// ---------------------------------------------------------------------------------------
// Ingest: bags written with the crate's own BagWriter.

use haulm::bag::topics::Topics;
use haulm::bag::write::{BagWriter, ColorEncoding, Fix};
use haulm::frame::{ColorImage, DepthEncoding, DepthImage, Frame, Intrinsics};

/// Base of the test drives' stamps: 2026-05-04 08:00:00 UTC.
const T0_NS: i64 = 1_777_881_600_000_000_000;

/// A drive along north = `north_m`, east from `e0` to `e1` m at 0.5 m/s, `frames` frames
/// evenly spaced, 10 Hz RTK fixes. `size` = (width, height); `noise` fills the images with
/// incompressible bytes (for the large bag), else a smooth pattern. `valid` is the fraction of
/// depth pixels with data. `t0_ns` sets the day.
struct Drive {
    e0: f64,
    e1: f64,
    north_m: f64,
    frames: usize,
    size: (u32, u32),
    noise: bool,
    valid: f64,
    t0_ns: i64,
    topics: Topics,
}

impl Default for Drive {
    fn default() -> Self {
        Drive {
            e0: -2.0,
            e1: 24.0,
            north_m: 1.5,
            frames: 8,
            size: (64, 48),
            noise: false,
            valid: 0.95,
            t0_ns: T0_NS,
            topics: Topics::default(),
        }
    }
}

fn write_drive(path: &Path, d: &Drive) {
    let field = haulm::geo::LocalFrame::new(55.3264, 11.3916, 40.0);
    let speed = 0.5;
    let dur_s = (d.e1 - d.e0) / speed;
    let mut w = BagWriter::create(path, &d.topics).unwrap();
    let fix_at = |t_s: f64| {
        let (lat, lon, alt) = field.to_wgs84(d.e0 + speed * t_s, d.north_m, 0.0);
        Fix {
            lat_deg: lat,
            lon_deg: lon,
            alt_m: alt,
            status: 2,
            covariance: [4e-4, 0.0, 0.0, 0.0, 4e-4, 0.0, 0.0, 0.0, 1e-3],
            covariance_type: 2,
        }
    };
    let (wd, ht) = d.size;
    let n = (wd * ht) as usize;
    let mut seed = 0x9E37_79B9_7F4A_7C15u64 ^ d.t0_ns as u64;
    let mut next = || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        seed
    };
    let frame_dt = dur_s / d.frames as f64;
    let mut fix_i = 0usize;
    for k in 0..d.frames {
        let t_s = (k as f64 + 0.5) * frame_dt;
        // Fixes up to this frame's stamp, in time order with the images.
        while fix_i as f64 * 0.1 <= t_s {
            let ts = fix_i as f64 * 0.1;
            w.write_fix(d.t0_ns + (ts * 1e9) as i64, &fix_at(ts))
                .unwrap();
            fix_i += 1;
        }
        let rgb: Vec<u8> = if d.noise {
            (0..n * 3).map(|_| next() as u8).collect()
        } else {
            (0..n * 3).map(|i| (i % 7 * 30 + k) as u8).collect()
        };
        let metres: Vec<f32> = (0..n)
            .map(|i| {
                let (r, jitter) = if d.noise {
                    let x = next();
                    ((x % 10_000) as f64 / 10_000.0, (x >> 32) as f32 * 1e-12)
                } else {
                    ((i % 100) as f64 / 100.0, 0.001 * (i % 13) as f32)
                };
                if r < d.valid { 1.7 + jitter } else { f32::NAN }
            })
            .collect();
        let frame = Frame {
            stamp_ns: d.t0_ns + (t_s * 1e9) as i64,
            color: ColorImage {
                width: wd,
                height: ht,
                rgb,
            },
            depth: DepthImage {
                width: wd,
                height: ht,
                metres,
            },
            intrinsics: Intrinsics {
                fx: 556.0 * wd as f64 / 1024.0,
                fy: 556.0 * wd as f64 / 1024.0,
                cx: wd as f64 / 2.0,
                cy: ht as f64 / 2.0,
                width: wd,
                height: ht,
                baseline_m: Some(0.21),
            },
            depth_encoding: DepthEncoding::Float32Metres,
            position: None,
            heading: None,
        };
        w.write_frame(&frame, ColorEncoding::Bgr8).unwrap();
    }
    while fix_i as f64 * 0.1 <= dur_s {
        let ts = fix_i as f64 * 0.1;
        w.write_fix(d.t0_ns + (ts * 1e9) as i64, &fix_at(ts))
            .unwrap();
        fix_i += 1;
    }
    w.finish().unwrap();
}

/// An archive with the two plots (A: east 0–10 m, B: 12–22 m, north 0–3 m).
fn archive_with_plots(dir: &Path) -> PathBuf {
    let arch = dir.join("arch");
    let plots = write_fc(
        &dir.join("plots.geojson"),
        vec![
            feature("A", "A", &rect_coords(0.0, 0.0, 10.0, 3.0)),
            feature("B", "B", &rect_coords(12.0, 0.0, 10.0, 3.0)),
        ],
    );
    ok(on(&arch, &["plots", "import", plots.to_str().unwrap()]));
    arch
}

fn db(arch: &Path) -> rusqlite::Connection {
    rusqlite::Connection::open(arch.join("haulm.sqlite")).unwrap()
}

fn count(c: &rusqlite::Connection, sql: &str) -> i64 {
    c.query_row(sql, [], |r| r.get(0)).unwrap()
}

/// The stored copies (final names) and temporary files of the store.
fn store_files(arch: &Path) -> (Vec<String>, usize) {
    let names = |d: PathBuf| -> Vec<String> {
        std::fs::read_dir(d)
            .map(|it| {
                it.filter_map(|e| {
                    let p = e.ok()?.path();
                    p.is_file()
                        .then(|| p.file_name().unwrap().to_string_lossy().into_owned())
                })
                .collect()
            })
            .unwrap_or_default()
    };
    let mut stored = names(arch.join("bags"));
    stored.sort();
    (stored, names(arch.join("bags/tmp")).len())
}

#[track_caller]
fn assert_sound(arch: &Path) {
    let c = db(arch);
    let ic: String = c
        .query_row("PRAGMA integrity_check", [], |r| r.get(0))
        .unwrap();
    assert_eq!(ic, "ok");
    assert_eq!(
        count(&c, "SELECT count(*) FROM pragma_foreign_key_check"),
        0
    );
    // Every bag has all its frames and its stored copy; no copy without a bag.
    assert_eq!(
        count(
            &c,
            "SELECT count(*) FROM bag b WHERE frame_count != \
             (SELECT count(*) FROM frame f WHERE f.bag_sha256 = b.sha256)"
        ),
        0
    );
    let mut st = c.prepare("SELECT sha256 FROM bag ORDER BY sha256").unwrap();
    let mut shas: Vec<String> = st
        .query_map([], |r| r.get::<_, String>(0))
        .unwrap()
        .map(|r| format!("{}.mcap", r.unwrap()))
        .collect();
    shas.sort();
    assert_eq!(store_files(arch).0, shas, "stored copies ≠ bag rows");
}

#[test]
fn ingest_assigns_frames_and_the_same_bag_twice_or_renamed_adds_nothing() {
    let d = tempdir();
    let arch = archive_with_plots(d.path());
    let bag = d.path().join("week1.mcap");
    // 13 frames 2 m apart along north = 1.5 m: east -1, 1, ..., 23.
    write_drive(
        &bag,
        &Drive {
            frames: 13,
            ..Drive::default()
        },
    );
    let o = ok(on(&arch, &["ingest", bag.to_str().unwrap()]));
    let e = stderr(&o);
    assert!(
        e.contains("1 new, 0 already archived, 0 failed; 13 frames"),
        "{e}"
    );
    let c = db(&arch);
    // The field origin is the middle of the plots' extent: (11, 1.5) m in the drive's frame,
    // so the drive runs along north_m = 0. Frames at east 1,3,5,7,9 are in A; 13,15,17,19,21 in B; -1, 11, 23 over no plot.
    assert_eq!(
        count(&c, "SELECT count(*) FROM frame WHERE plot_id = 'A'"),
        5
    );
    assert_eq!(
        count(&c, "SELECT count(*) FROM frame WHERE plot_id = 'B'"),
        5
    );
    assert_eq!(
        count(&c, "SELECT count(*) FROM frame WHERE plot_id IS NULL"),
        3
    );
    let max_err: f64 = c
        .query_row(
            "SELECT max(abs(north_m)) FROM frame WHERE north_m IS NOT NULL",
            [],
            |r| r.get(0),
        )
        .unwrap();
    assert!(max_err < 0.01, "north error {max_err} m");
    drop(c);
    assert_sound(&arch);

    // Asked again as a reference drive: still nothing changes, and the user is told why.
    let o = ok(on(&arch, &["ingest", "--reference", bag.to_str().unwrap()]));
    assert!(
        stderr(&o).contains("already archived (as weekly; not re-marked as reference)"),
        "{}",
        stderr(&o)
    );
    let renamed = d.path().join("copy-of-week1.mcap");
    std::fs::copy(&bag, &renamed).unwrap();
    let o = ok(on(
        &arch,
        &["ingest", bag.to_str().unwrap(), renamed.to_str().unwrap()],
    ));
    let e = stderr(&o);
    assert!(e.contains("0 new, 2 already archived"), "{e}");
    let c = db(&arch);
    assert_eq!(count(&c, "SELECT count(*) FROM bag"), 1);
    assert_eq!(count(&c, "SELECT count(*) FROM frame"), 13);
    assert_sound(&arch);
}

#[test]
fn bad_bags_are_named_the_rest_is_ingested_and_nothing_of_them_remains() {
    let d = tempdir();
    let arch = archive_with_plots(d.path());
    let dir = d.path().join("drive");
    std::fs::create_dir_all(dir.join("sub")).unwrap();
    write_drive(&dir.join("good1.mcap"), &Drive::default());
    write_drive(
        &dir.join("sub/good2.mcap"),
        &Drive {
            t0_ns: T0_NS + 7 * 86_400_000_000_000,
            ..Drive::default()
        },
    );
    std::fs::write(dir.join("notabag.mcap"), "this is not an MCAP file\n").unwrap();
    let full = std::fs::read(dir.join("good1.mcap")).unwrap();
    std::fs::write(dir.join("truncated.mcap"), &full[..full.len() / 2]).unwrap();
    write_drive(
        &dir.join("outside.mcap"),
        &Drive {
            north_m: 300.0,
            t0_ns: T0_NS + 1,
            ..Drive::default()
        },
    );
    // A bag with images but no GNSS topic.
    {
        let mut w = BagWriter::create(&dir.join("nofix.mcap"), &Topics::default()).unwrap();
        let n = 64 * 48;
        let frame = Frame {
            stamp_ns: T0_NS,
            color: ColorImage {
                width: 64,
                height: 48,
                rgb: vec![90; n * 3],
            },
            depth: DepthImage {
                width: 64,
                height: 48,
                metres: vec![1.7; n],
            },
            intrinsics: Intrinsics {
                fx: 35.0,
                fy: 35.0,
                cx: 32.0,
                cy: 24.0,
                width: 64,
                height: 48,
                baseline_m: Some(0.21),
            },
            depth_encoding: DepthEncoding::Float32Metres,
            position: None,
            heading: None,
        };
        w.write_frame(&frame, ColorEncoding::Bgr8).unwrap();
        w.finish().unwrap();
    }
    let o = on(&arch, &["ingest", dir.to_str().unwrap()]);
    assert_eq!(
        o.status.code(),
        Some(3),
        "done, but some bags failed: {}",
        stderr(&o)
    );
    let e = stderr(&o);
    for bad in [
        "notabag.mcap",
        "truncated.mcap",
        "outside.mcap",
        "nofix.mcap",
    ] {
        let line = e
            .lines()
            .find(|l| l.starts_with("error: ") && l.contains(bad))
            .unwrap_or_else(|| panic!("no error line for {bad}:\n{e}"));
        assert!(
            line.len() > "error: ".len() + bad.len() + 10,
            "no reason: {line}"
        );
    }
    assert!(e.contains("outside every plot"), "{e}");
    assert!(e.contains("2 new, 0 already archived, 4 failed"), "{e}");
    let c = db(&arch);
    assert_eq!(count(&c, "SELECT count(*) FROM bag"), 2);
    let names: String = c
        .query_row("SELECT group_concat(original_name, ',') FROM (SELECT original_name FROM bag ORDER BY 1)", [], |r| r.get(0))
        .unwrap();
    assert_eq!(names, "good1.mcap,good2.mcap");
    assert_eq!(store_files(&arch).1, 0, "temporary files left");
    drop(c);
    assert_sound(&arch);
    let js: serde_json::Value =
        serde_json::from_str(&stdout(&ok(on(&arch, &["status", "--json"])))).unwrap();
    assert_eq!(js["days"].as_array().unwrap().len(), 2, "{js}");
    let text = stdout(&ok(on(&arch, &["status"])));
    for want in [
        "2026-05-04  1 weekly",
        "2026-05-11  1 weekly",
        "2 bags",
        "4 of 6 failed",
    ] {
        assert!(text.contains(want), "{want:?} not in:\n{text}");
    }
    assert_eq!(js["runs"][0]["outcome"], "4 of 6 failed");
}

#[test]
fn a_reference_drive_sets_each_plots_reference_and_status_shows_it() {
    let d = tempdir();
    let arch = archive_with_plots(d.path());
    let r1 = d.path().join("ref1.mcap");
    write_drive(
        &r1,
        &Drive {
            frames: 13,
            ..Drive::default()
        },
    );
    ok(on(&arch, &["ingest", "--reference", r1.to_str().unwrap()]));
    let c = db(&arch);
    // Frames every 2 m at east 1..21; A's centre is east 5, B's 17: exactly on a frame.
    let east_of = |plot: &str| -> f64 {
        c.query_row(
            "SELECT f.east_m FROM reference r JOIN frame f ON f.id = r.frame_id \
             WHERE r.plot_id = ?1 AND r.superseded_at_utc IS NULL",
            [plot],
            |r| r.get(0),
        )
        .unwrap()
    };
    // The field origin is the middle of the plots' extent (east 11 m in the test frame).
    assert!(
        (east_of("A") - (5.0 - 11.0)).abs() < 0.05,
        "{}",
        east_of("A")
    );
    assert!(
        (east_of("B") - (17.0 - 11.0)).abs() < 0.05,
        "{}",
        east_of("B")
    );
    let js: serde_json::Value =
        serde_json::from_str(&stdout(&ok(on(&arch, &["status", "--json"])))).unwrap();
    assert!(
        js["plots_without_reference"].as_array().unwrap().is_empty(),
        "{js}"
    );
    let dist = js["plots"][0]["reference"]["distance_m"].as_f64().unwrap();
    assert!(dist < 0.05, "{dist}");
    // A second reference drive (another day) supersedes, keeping the history.
    let r2 = d.path().join("ref2.mcap");
    write_drive(
        &r2,
        &Drive {
            frames: 13,
            t0_ns: T0_NS + 86_400_000_000_000,
            ..Drive::default()
        },
    );
    ok(on(&arch, &["ingest", "--reference", r2.to_str().unwrap()]));
    assert_eq!(count(&c, "SELECT count(*) FROM reference"), 4);
    assert_eq!(
        count(
            &c,
            "SELECT count(*) FROM reference WHERE superseded_at_utc IS NULL"
        ),
        2
    );
    let kind: String = c
        .query_row(
            "SELECT kind FROM bag WHERE original_name = 'ref2.mcap'",
            [],
            |r| r.get(0),
        )
        .unwrap();
    assert_eq!(kind, "reference");
}

#[test]
fn two_ingests_at_once_finish_without_duplicates_or_lock_errors() {
    let d = tempdir();
    let arch = archive_with_plots(d.path());
    let mk = |name: &str, day: i64| {
        let p = d.path().join(name);
        write_drive(
            &p,
            &Drive {
                frames: 20,
                size: (256, 136),
                t0_ns: T0_NS + day * 86_400_000_000_000,
                ..Drive::default()
            },
        );
        p
    };
    let a: Vec<PathBuf> = (0..3).map(|i| mk(&format!("a{i}.mcap"), i)).collect();
    let b: Vec<PathBuf> = (0..3).map(|i| mk(&format!("b{i}.mcap"), 10 + i)).collect();
    let shared = mk("shared.mcap", 30);
    let spawn = |bags: &[PathBuf]| {
        let mut cmd = haulm();
        cmd.arg("--archive")
            .arg(&arch)
            .arg("ingest")
            .args(bags)
            .arg(&shared);
        cmd.stderr(std::process::Stdio::piped()).spawn().unwrap()
    };
    let (p1, p2) = (spawn(&a), spawn(&b));
    let (o1, o2) = (
        p1.wait_with_output().unwrap(),
        p2.wait_with_output().unwrap(),
    );
    for o in [&o1, &o2] {
        let e = stderr(o);
        assert!(o.status.success(), "{e}");
        assert!(!e.to_lowercase().contains("locked"), "{e}");
    }
    // The shared bag is new for exactly one of them.
    let news = [&o1, &o2].map(|o| stderr(o).contains("4 new, 0 already"));
    let olds = [&o1, &o2].map(|o| stderr(o).contains("3 new, 1 already archived"));
    assert!(
        news.iter().filter(|x| **x).count() == 1 && olds.iter().filter(|x| **x).count() == 1,
        "{}\n{}",
        stderr(&o1),
        stderr(&o2)
    );
    let c = db(&arch);
    assert_eq!(count(&c, "SELECT count(*) FROM bag"), 7);
    assert_eq!(count(&c, "SELECT count(*) FROM frame"), 7 * 20);
    drop(c);
    assert_sound(&arch);
    assert_eq!(store_files(&arch).1, 0);
}

#[test]
fn sigkill_mid_ingest_leaves_all_or_nothing_and_a_rerun_completes() {
    let d = tempdir();
    let arch = archive_with_plots(d.path());
    let big = d.path().join("big.mcap");
    // 30 full-size frames of nearly incompressible pixels: ~100 MB.
    write_drive(
        &big,
        &Drive {
            frames: 30,
            size: (1024, 544),
            noise: true,
            ..Drive::default()
        },
    );
    let size = std::fs::metadata(&big).unwrap().len();
    assert!(size > 80_000_000, "bag only {size} bytes");
    let tmp = arch.join("bags/tmp");
    // Kill early (decoding), then once half the copy is written.
    for phase in ["reading", "copying"] {
        let mut child = haulm()
            .arg("--archive")
            .arg(&arch)
            .args(["ingest", big.to_str().unwrap()])
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        let start = std::time::Instant::now();
        loop {
            // The copy into the store runs beside the decoding: half copied is mid-ingest.
            let copied: u64 = std::fs::read_dir(&tmp)
                .map(|it| {
                    it.filter_map(|e| e.ok()?.metadata().ok())
                        .map(|m| m.len())
                        .sum()
                })
                .unwrap_or(0);
            let ready = match phase {
                "reading" => start.elapsed() > std::time::Duration::from_millis(150),
                _ => copied > size / 2,
            };
            if ready || child.try_wait().unwrap().is_some() {
                break;
            }
            assert!(
                start.elapsed().as_secs() < 60,
                "ingest never reached {phase}"
            );
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        let finished_first = child.try_wait().unwrap().is_some();
        eprintln!(
            "{phase}: killed after {:?} (finished first: {finished_first})",
            start.elapsed()
        );
        let _ = child.kill(); // SIGKILL on Unix
        child.wait().unwrap();
        // Reopen (status opens the archive, cleaning stale temporary copies), then check.
        ok(on(&arch, &["status"]));
        assert_sound(&arch);
        let c = db(&arch);
        let bags = count(&c, "SELECT count(*) FROM bag");
        let frames = count(&c, "SELECT count(*) FROM frame");
        assert!(
            (bags, frames) == (0, 0) || (bags, frames) == (1, 30),
            "{phase}: {bags} bags, {frames} frames"
        );
        if !finished_first {
            assert_eq!((bags, frames), (0, 0), "{phase}: killed before the commit");
        }
        assert_eq!(
            store_files(&arch).1,
            0,
            "{phase}: temporary copies left after reopen"
        );
        let killed_run: Option<String> = c
            .query_row(
                "SELECT outcome FROM run WHERE command = 'ingest' ORDER BY id DESC",
                [],
                |r| r.get(0),
            )
            .unwrap();
        if !finished_first {
            assert_eq!(killed_run, None, "a killed run has no outcome");
        }
    }
    ok(on(&arch, &["ingest", big.to_str().unwrap()]));
    let c = db(&arch);
    assert_eq!(count(&c, "SELECT count(*) FROM bag"), 1);
    assert_eq!(count(&c, "SELECT count(*) FROM frame"), 30);
    drop(c);
    assert_sound(&arch);
}

/// Not a check: writes bags to time ingest on (large frames, many of them). Run by hand:
/// `HAULM_FIGURES_DIR=/tmp/haulm-fig HAULM_FIGURES_BIG_FRAMES=450 cargo test --release
/// --test integration -- --ignored archive::write_figure_bags`, then time `haulm ingest` on
/// them.
#[test]
#[ignore = "writes ~2 GB of bags for the figures; run by hand"]
fn write_figure_bags() {
    let Ok(dir) = std::env::var("HAULM_FIGURES_DIR") else {
        eprintln!("set HAULM_FIGURES_DIR");
        return;
    };
    let dir = PathBuf::from(dir);
    std::fs::create_dir_all(dir.join("season")).unwrap();
    std::fs::write(
        dir.join("plots.geojson"),
        serde_json::json!({ "type": "FeatureCollection", "features": [
            feature("A", "A", &rect_coords(0.0, 0.0, 10.0, 3.0)),
            feature("B", "B", &rect_coords(12.0, 0.0, 10.0, 3.0)),
        ]})
        .to_string(),
    )
    .unwrap();
    // A season: 6 weekly full-resolution drives of 26 frames of incompressible pixels (the
    // worst case for the reader and the store; real soil and leaves compress partly).
    for week in 0..6 {
        write_drive(
            &dir.join(format!("season/week{week:02}.mcap")),
            &Drive {
                frames: 26,
                size: (1024, 544),
                noise: true,
                t0_ns: T0_NS + week * 7 * 86_400_000_000_000,
                ..Drive::default()
            },
        );
    }
    let big: usize = std::env::var("HAULM_FIGURES_BIG_FRAMES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(450);
    write_drive(
        &dir.join("big.mcap"),
        &Drive {
            frames: big,
            size: (1024, 544),
            noise: true,
            ..Drive::default()
        },
    );
}

#[test]
fn topic_flags_reach_the_reader_and_are_recorded() {
    let d = tempdir();
    let arch = archive_with_plots(d.path());
    let bag = d.path().join("gps.mcap");
    let topics = Topics {
        gnss: "/gps/fix".into(),
        ..Topics::default()
    };
    write_drive(
        &bag,
        &Drive {
            topics,
            ..Drive::default()
        },
    );
    let o = on(&arch, &["ingest", bag.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    let e = stderr(&o);
    assert!(e.contains("gps.mcap") && e.contains("/fix"), "{e}");
    ok(on(
        &arch,
        &["ingest", "--gnss-topic", "/gps/fix", bag.to_str().unwrap()],
    ));
    let c = db(&arch);
    let topics: String = c
        .query_row("SELECT topics_json FROM bag", [], |r| r.get(0))
        .unwrap();
    let t: serde_json::Value = serde_json::from_str(&topics).unwrap();
    assert_eq!(t["gnss"], "/gps/fix");
    assert_eq!(t["color"], Topics::default().color);
    let params: String = c
        .query_row(
            "SELECT params_json FROM run WHERE command = 'ingest' ORDER BY id DESC",
            [],
            |r| r.get(0),
        )
        .unwrap();
    assert!(params.contains("/gps/fix"), "{params}");
}
