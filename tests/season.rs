//! Integration tests: the season through the real binary — `haulm season` on an archive
//! whose estimates tell a known story (one plot blighted mid-season), `haulm estimate` and
//! `haulm run-weekly` failure paths and exit codes.

use std::path::{Path, PathBuf};
use std::process::Output;

use haulm::archive::ingest::FrameMeta;
use haulm::archive::{Archive, BagKind};
use haulm::frame::{GeoPosition, Heading, HeadingQuality};
use haulm::geo::LocalFrame;
use haulm::season::estimate::{
    AlignMethod, AlignmentQa, FrameEstimate, FrameOutcome, HeadingSource, IcpQa, Rejection,
};
use haulm::season::store::{EstimateRecord, Provenance, insert};

use crate::common::{copy_archive, haulm, on, tempdir};

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// The field's anchor (the plots are placed in this frame and converted to WGS84).
fn anchor() -> LocalFrame {
    LocalFrame::new(55.3264, 11.3916, 0.0)
}

const PLOTS: [&str; 6] = ["H1", "H2", "H3", "H4", "H5", "BL"];
/// Plot size, m: 3 m × 8 m = 24 m².
const W: f64 = 3.0;
const H: f64 = 8.0;

fn plot_centre(k: usize) -> [f64; 2] {
    [k as f64 * 5.0 + W / 2.0, H / 2.0]
}

fn plots_geojson(dir: &Path) -> PathBuf {
    let f = anchor();
    let features: Vec<serde_json::Value> = PLOTS
        .iter()
        .enumerate()
        .map(|(k, id)| {
            let (e, n) = (k as f64 * 5.0, 0.0);
            let ring: Vec<[f64; 2]> = [[e, n], [e + W, n], [e + W, n + H], [e, n + H], [e, n]]
                .iter()
                .map(|c| {
                    let (lat, lon, _) = f.to_wgs84(c[0], c[1], 0.0);
                    [lon, lat]
                })
                .collect();
            serde_json::json!({
                "type": "Feature",
                "properties": { "plot_id": id, "name": id },
                "geometry": { "type": "Polygon", "coordinates": [ring] }
            })
        })
        .collect();
    let path = dir.join("plots.geojson");
    let fc = serde_json::json!({ "type": "FeatureCollection", "features": features });
    std::fs::write(&path, fc.to_string()).unwrap();
    path
}

/// 2026-05-04 10:00 UTC, a Monday; one drive a week.
const DAY0_NS: i64 = 1_777_888_800_000_000_000;
const DAY_NS: i64 = 86_400_000_000_000;

/// Weekly crop growth rates, g/m²/day (emergence → canopy → senescence from index 7).
const RATES: [f64; 9] = [1.0, 4.0, 9.0, 15.0, 19.0, 20.0, 18.0, 12.0, 6.0];
/// The blighted plot stops growing from this interval on (between scans 4 and 5).
const BLIGHT_FROM: usize = 4;
const SENESCENCE_SCAN: usize = 8;

/// True dry matter of plot `k` at scan `w`, g/m².
fn truth(k: usize, w: usize) -> f64 {
    let vigour = [0.85, 0.95, 1.0, 1.05, 1.15, 1.0][k];
    let mut d = 4.0;
    for (i, r) in RATES.iter().enumerate().take(w) {
        let blighted = PLOTS[k] == "BL" && i >= BLIGHT_FROM;
        d += 7.0 * if blighted { 0.0 } else { r * vigour };
    }
    d
}

/// A seeded deterministic noise in [-1, 1].
fn wobble(seed: u64) -> f64 {
    let mut z = seed.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    2.0 * (((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64) - 1.0
}

/// Ingest frame metadata as one "bag" (a unique file; the archive only hashes it here).
fn ingest_metas(
    archive: &mut Archive,
    dir: &Path,
    name: &str,
    kind: BagKind,
    metas: Vec<FrameMeta>,
) {
    let path = dir.join(format!("{name}.mcap"));
    std::fs::write(&path, name.as_bytes()).unwrap();
    archive
        .ingest_with(&path, kind, "{}", move |sink| {
            for m in metas {
                sink(m)?;
            }
            Ok(())
        })
        .unwrap();
}

fn meta(k: usize, stamp_ns: i64, dy: f64) -> FrameMeta {
    let [e, n] = plot_centre(k);
    let (lat, lon, _) = anchor().to_wgs84(e, n + dy, 0.0);
    FrameMeta {
        stamp_ns,
        position: Some(GeoPosition {
            lat_deg: lat,
            lon_deg: lon,
            alt_m: 0.0,
            horizontal_sigma_m: 0.02,
        }),
        heading: Some(Heading {
            yaw_rad: std::f64::consts::FRAC_PI_2,
            sigma_rad: 0.005,
            quality: HeadingQuality::Good,
        }),
        valid_depth_fraction: 0.95,
    }
}

/// An archive with 6 plots, references, 9 weekly drives of 2 frames per plot, and stored
/// estimates that follow [`truth`] with ±5 % frame noise; one frame in week 3 of H2 is
/// rejected. Returns the archive directory.
fn season_archive(dir: &Path) -> PathBuf {
    let arch = dir.join("archive");
    let mut archive = Archive::open(&arch).unwrap();
    archive
        .import_plots(&plots_geojson(dir), &Default::default())
        .unwrap();
    let refs: Vec<FrameMeta> = (0..PLOTS.len())
        .map(|k| meta(k, DAY0_NS - 20 * DAY_NS + k as i64, 0.0))
        .collect();
    ingest_metas(&mut archive, dir, "reference", BagKind::Reference, refs);
    for w in 0..=RATES.len() {
        let metas: Vec<FrameMeta> = (0..PLOTS.len())
            .flat_map(|k| {
                let t = DAY0_NS + 7 * w as i64 * DAY_NS + 600_000_000_000 * k as i64;
                [meta(k, t, -1.0), meta(k, t + 30_000_000_000, 1.0)]
            })
            .collect();
        ingest_metas(
            &mut archive,
            dir,
            &format!("week{w}"),
            BagKind::Weekly,
            metas,
        );
    }
    let prov = Provenance::new(&"integration-test", "v1").unwrap();
    let frames = archive
        .frames(&haulm::archive::FrameFilter {
            plot_id: None,
            kind: Some(BagKind::Weekly),
        })
        .unwrap();
    let area = W * H;
    let records: Vec<EstimateRecord> = frames
        .iter()
        .map(|f| {
            let plot = f.plot_id.clone().unwrap();
            let k = PLOTS.iter().position(|p| *p == plot).unwrap();
            let w = ((f.stamp_ns - DAY0_NS) / (7 * DAY_NS)) as usize;
            let reference = archive.current_reference(&plot).unwrap().map(|r| r.id);
            let outcome = if plot == "H2" && w == 3 && f.id % 2 == 0 {
                FrameOutcome::Rejected(Rejection::PlotNotInView {
                    coverage: 0.05,
                    min: 0.15,
                })
            } else {
                let dm = truth(k, w) * (1.0 + 0.05 * wobble(f.id as u64)) * area;
                FrameOutcome::Accepted(FrameEstimate {
                    volume_l: dm / 40.0,
                    linked_area_m2: 3.0,
                    plot_volume_l: dm / 40.0,
                    observed_area_m2: 4.5,
                    canopy_cover: None,
                    net_area_m2: area,
                    dm_g: dm,
                    dm_low_g: 0.8 * dm,
                    dm_high_g: 1.2 * dm,
                    extrapolated: false,
                    weak: None,
                    alignment: AlignmentQa {
                        method: AlignMethod::Icp,
                        note: String::new(),
                        icp: Some(IcpQa {
                            fitness: 0.9,
                            inlier_rmse_m: 0.005,
                            points_used: 2000,
                            converged: true,
                        }),
                        correction_m: 0.03,
                        soil_offset_m: 0.001,
                        soil_columns: 40_000,
                        observability: None,
                        transform: None,
                        heading_from: HeadingSource::Unset,
                        grounds: None,
                        gnss_residual: None,
                        reference_fix: None,
                        texture: None,
                    },
                    change_map: None,
                })
            };
            EstimateRecord {
                frame_id: f.id,
                reference_frame_id: reference,
                plot_id: plot,
                stamp_ns: f.stamp_ns,
                outcome,
                georef: String::new(),
            }
        })
        .collect();
    assert_eq!(insert(&archive, &prov, &records).unwrap(), records.len());
    arch
}

#[test]
fn season_json_tells_the_blight_story_with_honest_fields() {
    let d = tempdir();
    let arch = season_archive(d.path());
    if let Ok(keep) = std::env::var("HAULM_KEEP_SEASON_ARCHIVE") {
        let _ = std::process::Command::new("cp")
            .arg("-r")
            .arg(&arch)
            .arg(keep)
            .status();
    }
    let o = on(&arch, &["season", "--json"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let rows: Vec<serde_json::Value> = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(rows.len(), PLOTS.len() * (RATES.len() + 1));
    for key in [
        "plot_id",
        "date",
        "dm_g",
        "dm_g_m2",
        "dm_low_g_m2",
        "dm_high_g_m2",
        "growth_rate_g_m2_day",
        "growth_delta_g_m2_day",
        "flag",
        "reason",
        "frames_used",
        "frames_rejected",
    ] {
        assert!(rows[0].get(key).is_some(), "missing {key}: {}", rows[0]);
    }
    let of = |plot: &str| -> Vec<&serde_json::Value> {
        rows.iter().filter(|r| r["plot_id"] == plot).collect()
    };
    // Weekly values track the truth (two frames of ±5 % noise → well under 5 % each week).
    for (k, plot) in PLOTS.iter().enumerate() {
        for (w, r) in of(plot).iter().enumerate() {
            let got = r["dm_g_m2"]
                .as_f64()
                .unwrap_or_else(|| panic!("{plot} week {w}: {r}"));
            let want = truth(k, w);
            assert!(
                (got / want - 1.0).abs() < 0.05,
                "{plot} week {w}: {got} vs {want}"
            );
            assert!(r["dm_low_g_m2"].as_f64().unwrap() < got);
            assert!(r["dm_high_g_m2"].as_f64().unwrap() > got);
            let dm_g = r["dm_g"].as_f64().unwrap();
            assert!((dm_g - got * W * H).abs() < 1e-6 * dm_g.abs().max(1.0));
        }
        assert!(of(plot)[0]["growth_rate_g_m2_day"].is_null());
        assert!(of(plot)[1]["growth_delta_g_m2_day"].is_null());
    }
    // The rejected frame counts, and its week still has a value from the other frame.
    let h2w3 = of("H2")[3];
    assert_eq!(
        (
            h2w3["frames_used"].as_u64(),
            h2w3["frames_rejected"].as_u64()
        ),
        (Some(1), Some(1))
    );
    // Growth rates recover the truth's (±5 % values over 7 days: a few g/m²/day).
    let bl = of("BL");
    let rate5 = bl[BLIGHT_FROM + 1]["growth_rate_g_m2_day"]
        .as_f64()
        .unwrap();
    assert!(rate5.abs() < 4.0, "blighted plot still grows {rate5}");
    // Flagged at most two scans after onset (onset in the interval ending at scan 5).
    let onset_scan = BLIGHT_FROM + 1;
    let flagged = (onset_scan..=onset_scan + 1).any(|w| bl[w]["flag"] != "none");
    assert!(flagged, "{:#?}", &bl[onset_scan..]);
    assert_eq!(
        bl[onset_scan + 1]["flag"],
        "alert",
        "{:#}",
        bl[onset_scan + 1]
    );
    assert!(
        bl[onset_scan + 1]["reason"]
            .as_str()
            .unwrap()
            .contains("blight")
    );
    // No healthy plot raises alert before senescence.
    for plot in &PLOTS[..5] {
        for (w, r) in of(plot).iter().enumerate().take(SENESCENCE_SCAN) {
            assert_ne!(r["flag"], "alert", "{plot} week {w}: {}", r["reason"]);
        }
    }

    // One plot: same numbers and flags (computed on the whole field, then filtered).
    let o = on(&arch, &["season", "--plot", "BL", "--json"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let only: Vec<serde_json::Value> = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(only.len(), RATES.len() + 1);
    for (a, b) in only.iter().zip(&bl) {
        assert_eq!(a, *b);
    }

    // The table: header, one line per plot-week, flags and reasons in words.
    let o = on(&arch, &["season"]);
    assert!(o.status.success());
    let t = text(&o.stdout);
    assert!(t.lines().next().unwrap().contains("dm g/m² [95 %]"), "{t}");
    assert_eq!(t.lines().count(), 1 + rows.len());
    assert!(
        t.lines()
            .any(|l| l.starts_with("BL") && l.contains("alert")),
        "{t}"
    );
}

#[test]
fn season_of_an_unknown_plot_is_an_error_naming_it() {
    let d = tempdir();
    let arch = d.path().join("a");
    assert!(on(&arch, &["init"]).status.success());
    let o = on(&arch, &["season", "--plot", "nope"]);
    assert_eq!(o.status.code(), Some(1));
    let e = text(&o.stderr);
    assert!(e.contains("no plot \"nope\""), "{e}");
    // An empty archive has no estimates: exit 0 with a hint.
    let o = on(&arch, &["season"]);
    assert!(o.status.success());
    assert!(text(&o.stderr).contains("no estimates yet"));
    let o = on(&arch, &["season", "--json"]);
    assert_eq!(text(&o.stdout).trim(), "[]");
}

#[test]
fn estimate_without_a_calibration_says_what_to_do() {
    let d = tempdir();
    let arch = d.path().join("a");
    assert!(on(&arch, &["init"]).status.success());
    let o = on(&arch, &["estimate"]);
    assert_eq!(o.status.code(), Some(1));
    let e = text(&o.stderr);
    assert!(
        e.contains("no calibration yet") && e.contains("haulm calibrate"),
        "{e}"
    );
}

#[test]
fn run_weekly_names_failed_bags_on_stderr_and_exits_3() {
    let d = tempdir();
    let arch = d.path().join("a");
    let missing = d.path().join("missing.mcap");
    let o = on(&arch, &["-q", "run-weekly", missing.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(3));
    let err = text(&o.stderr);
    assert!(
        err.contains("ingest failed") && err.contains("missing.mcap"),
        "{err}"
    );
    // -q: no routine summary, and no plot is flagged in an empty archive
    assert_eq!(text(&o.stdout), "");
    let o = on(&arch, &["run-weekly", missing.to_str().unwrap()]);
    assert!(text(&o.stdout).contains("1 failed"), "{}", text(&o.stdout));
}

fn json(o: &Output) -> serde_json::Value {
    serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("{e}: {}", text(&o.stdout)))
}

/// The season end to end on a simulated season, all through the real binary: simulate 5 plots ×
/// 8 weekly drives with one blighted plot and 3 destructive samples on each of two dates;
/// plots import, ingest the reference and the weeks, import the samples, calibrate (the first
/// date trains, the second tests), estimate, season. The weekly dry matter per plot is
/// compared with the simulator's truth (the median absolute percentage error per week is
/// printed; from the third week on its median week must stay within 12 %, the accuracy a weekly series needs to show growth, and no week beyond 20 %), the blighted plot
/// must be flagged within two scans of its onset, no healthy plot may reach alert before
/// senescence, a second estimate does nothing, and one thread gives the same numbers as two.
#[test]
fn simulated_season_tracks_truth_and_flags_the_blight() {
    let d = tempdir();
    let sim = d.path().join("sim");
    let arch = d.path().join("archive");
    let o = haulm()
        .args(["simulate", "--out"])
        .arg(&sim)
        .args(["--plots", "5", "--weeks", "8", "--samples-per-date", "3"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o.stderr));
    let truth = haulm::sim::truth::Truth::load(&sim.join("truth.json")).unwrap();
    let run_ok = |arch: &Path, args: Vec<String>| -> Output {
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        let o = on(arch, &a);
        assert!(o.status.success(), "{a:?}: {}", text(&o.stderr));
        o
    };
    let path = |p: &Path| p.display().to_string();
    run_ok(
        &arch,
        vec![
            "plots".into(),
            "import".into(),
            path(&sim.join("plots.geojson")),
        ],
    );
    run_ok(
        &arch,
        vec![
            "ingest".into(),
            "--reference".into(),
            path(&sim.join(&truth.reference.bag)),
        ],
    );
    let weekly: Vec<String> = truth
        .weeks
        .iter()
        .map(|w| path(&sim.join(&w.bag)))
        .collect();
    run_ok(&arch, [vec!["ingest".to_string()], weekly].concat());
    run_ok(
        &arch,
        vec![
            "samples".into(),
            "import".into(),
            path(&sim.join("samples/samples.csv")),
        ],
    );
    let cal = json(&run_ok(&arch, vec!["calibrate".into(), "--json".into()]));
    let stand = &cal["stand"];
    eprintln!("stand model: {}", stand["fit"]);
    let ratio = stand["fit"]["ratio_g_per_l"]
        .as_f64()
        .expect("a stand ratio was fitted");
    // Simulated potato canopies hold 1.2–1.5 g of dry matter per litre (truth.json).
    assert!((1.0..2.0).contains(&ratio), "{ratio} g/L");

    // A copy of the archive before estimating, for the one-thread run.
    let copy = d.path().join("copy");
    copy_archive(&arch, &copy);

    // Exit 3 when any frame was rejected (each with its reason); a few may be.
    let estimate = |arch: &Path| -> serde_json::Value {
        let o = on(arch, &["estimate", "--json"]);
        assert!(
            matches!(o.status.code(), Some(0 | 3)),
            "{}",
            text(&o.stderr)
        );
        json(&o)
    };
    let e1 = estimate(&arch);
    eprintln!("estimate: {e1}");
    let (accepted, rejected) = (
        e1["accepted"].as_u64().unwrap(),
        e1["rejected"].as_u64().unwrap(),
    );
    assert!(accepted > 0 && rejected * 10 <= accepted + rejected, "{e1}");
    // Incremental: nothing is left to do.
    let e2 = estimate(&arch);
    assert_eq!(e2["estimated"], 0, "{e2}");
    let rows = json(&run_ok(&arch, vec!["season".into(), "--json".into()]));
    let rows = rows.as_array().unwrap();

    // One thread, on one plot: the same numbers as two threads.
    let mut one = on(&copy, &["--threads", "1", "estimate", "--plot", "P01"]);
    assert!(
        matches!(one.status.code(), Some(0 | 3)),
        "{}",
        text(&one.stderr)
    );
    one = run_ok(
        &copy,
        vec![
            "season".into(),
            "--json".into(),
            "--plot".into(),
            "P01".into(),
        ],
    );
    // (Intervals are not compared: a week with fewer than 3 frames borrows the spread pooled
    // over the field's plots, and the copy estimated only this one.)
    let fields = [
        "date",
        "dm_g",
        "dm_g_m2",
        "growth_rate_g_m2_day",
        "frames_used",
    ];
    let pick = |r: &serde_json::Value| -> Vec<String> {
        fields.iter().map(|f| r[*f].to_string()).collect()
    };
    let p01: Vec<Vec<String>> = rows
        .iter()
        .filter(|r| r["plot_id"] == "P01")
        .map(pick)
        .collect();
    let p01_one: Vec<Vec<String>> = json(&one).as_array().unwrap().iter().map(pick).collect();
    assert_eq!(p01, p01_one);

    let row = |plot: &str, date: &str| {
        rows.iter()
            .find(|r| r["plot_id"] == plot && r["date"] == date)
    };
    // Against the truth, week by week.
    let mut report = Vec::new();
    let mut from_week_3: Vec<f64> = Vec::new();
    let mut cover_gap: Vec<f64> = Vec::new();
    for (wi, w) in truth.weeks.iter().enumerate() {
        // The canopy's cover against the simulator's (the share of the plot more than 2 cm
        // above the soil), every plot-week with a value. The truth's counts the sampled
        // footprints' bare soil, which haulm leaves out: those plot-weeks are only counted.
        for p in &w.plots {
            if let Some(c) = row(&p.plot_id, &w.date).and_then(|r| r["canopy_cover"].as_f64()) {
                assert!(
                    (0.0..=1.0).contains(&c),
                    "{} {}: cover {c}",
                    p.plot_id,
                    w.date
                );
                let whole = truth
                    .plots
                    .iter()
                    .any(|q| q.plot_id == p.plot_id && (q.area_m2 - p.net_area_m2).abs() < 1e-6);
                cover_gap.push(if whole { c - p.canopy_cover } else { f64::NAN });
            }
        }
        let mut ape: Vec<f64> = w
            .plots
            .iter()
            .filter_map(|p| {
                let est = row(&p.plot_id, &w.date)?["dm_g_m2"].as_f64()?;
                Some(100.0 * (est - p.dm_g_m2).abs() / p.dm_g_m2)
            })
            .collect();
        ape.sort_by(f64::total_cmp);
        assert!(
            ape.len() >= 4,
            "week {wi}: only {} plots estimated",
            ape.len()
        );
        let mdape = ape[ape.len() / 2];
        if wi >= 2 {
            from_week_3.push(mdape);
        }
        report.push(format!(
            "week {wi} ({}): MdAPE {mdape:.1} % over {}",
            w.date,
            ape.len()
        ));
    }
    eprintln!("{}", report.join("\n"));
    // From the third week on: the median week within the 12 % a weekly series needs to show
    // growth, and no week beyond 20 %. One stand ratio serves the whole season while the
    // simulator's dry matter per litre of canopy rises by a sixth from June to August, so the
    // first weeks after a late training date read high by about that much.
    from_week_3.sort_by(f64::total_cmp);
    let median = from_week_3[from_week_3.len() / 2];
    let worst = from_week_3[from_week_3.len() - 1];
    assert!(median <= 12.0 && worst < 20.0, "{}", report.join("\n"));
    // Every plot-week with a value has a cover, near the truth's: the 3 mm columns see a
    // little more canopy than the ortho truth (leaves seen edge-on fill the columns below
    // them; the gap filling bridges up to 18 mm).
    let with_value = rows.iter().filter(|r| r["dm_g_m2"].is_number()).count();
    assert_eq!(cover_gap.len(), with_value);
    cover_gap.retain(|g| g.is_finite());
    cover_gap.sort_by(f64::total_cmp);
    let (lo, mid, hi) = (
        cover_gap[0],
        cover_gap[cover_gap.len() / 2],
        cover_gap[cover_gap.len() - 1],
    );
    eprintln!("canopy cover − truth: min {lo:+.3}, median {mid:+.3}, max {hi:+.3}");
    assert!(
        lo > -0.05 && mid.abs() < 0.08 && hi < 0.12,
        "{lo} {mid} {hi}"
    );

    // Blight: flagged (watch or alert) at most two scans after onset.
    for b in &truth.blight {
        let after: Vec<_> = rows
            .iter()
            .filter(|r| r["plot_id"] == b.plot_id.as_str())
            .filter(|r| r["date"].as_str().unwrap() > b.onset_date.as_str())
            .take(2)
            .collect();
        assert!(
            after.iter().any(|r| r["flag"] != "none"),
            "blight in {} from {} not flagged: {after:#?}",
            b.plot_id,
            b.onset_date
        );
    }
    // No healthy plot on alert before senescence.
    for w in &truth.weeks {
        for p in w
            .plots
            .iter()
            .filter(|p| p.senescence == 0.0 && p.blight == 0.0)
        {
            if let Some(r) = row(&p.plot_id, &w.date) {
                assert_ne!(r["flag"], "alert", "{r:#?}");
            }
        }
    }
    // The weekly job as cron runs it: `-q` prints nothing routine, but every plot on watch
    // or alert in the latest week (exit 0 on a clean week), and a bad bag on stderr (exit 3).
    let mut latest: std::collections::BTreeMap<&str, &serde_json::Value> = Default::default();
    for r in rows {
        latest.insert(r["plot_id"].as_str().unwrap(), r);
    }
    let flagged: Vec<&str> = latest
        .iter()
        .filter(|(_, r)| r["flag"] != "none")
        .map(|(id, _)| *id)
        .collect();
    assert!(
        !flagged.is_empty(),
        "the blighted plot is still flagged at the end"
    );
    let incoming = d.path().join("incoming");
    std::fs::create_dir_all(&incoming).unwrap();
    let o = on(&arch, &["-q", "run-weekly", incoming.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
    let out = text(&o.stdout);
    let printed: Vec<&str> = out
        .lines()
        .skip_while(|l| *l != "flags:")
        .skip(1)
        .filter_map(|l| l.split_whitespace().next())
        .collect();
    let mut printed_sorted = printed.clone();
    printed_sorted.sort();
    assert_eq!(printed_sorted, flagged, "{out}");
    assert!(
        !out.contains("ingest:") && !out.contains("reports:"),
        "{out}"
    );
    std::fs::write(incoming.join("truncated.mcap"), b"\x89MCAP0\r\n").unwrap();
    let o = on(&arch, &["-q", "run-weekly", incoming.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(3), "{}", text(&o.stderr));
    assert!(
        text(&o.stderr).contains("truncated.mcap"),
        "{}",
        text(&o.stderr)
    );
    assert!(text(&o.stdout).contains(flagged[0]), "{}", text(&o.stdout));
}

/// A 3 plots × 3 weeks season of `preset` through the binary (simulate, plots, reference,
/// weekly bags, samples, calibrate, estimate); each weekly row's outcome and its
/// registration error (m, horizontal, against the simulator's true poses through each
/// frame's own ground fit), with the truth.
fn registered_season(
    preset: &str,
    seed: &str,
) -> (haulm::sim::truth::Truth, Vec<(serde_json::Value, f64)>) {
    let d = tempdir();
    let sim = d.path().join("sim");
    let arch = d.path().join("archive");
    let o = haulm()
        .args(["simulate", "--preset", preset, "--seed", seed, "--out"])
        .arg(&sim)
        .args(["--plots", "3", "--weeks", "3", "-q"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o.stderr));
    let truth = haulm::sim::truth::Truth::load(&sim.join("truth.json")).unwrap();
    let path = |p: PathBuf| p.display().to_string();
    let ok = |args: Vec<String>| {
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        let o = on(&arch, &a);
        assert!(o.status.success(), "{a:?}: {}", text(&o.stderr));
    };
    ok(vec![
        "plots".into(),
        "import".into(),
        path(sim.join("plots.geojson")),
    ]);
    ok(vec![
        "ingest".into(),
        "--reference".into(),
        path(sim.join(&truth.reference.bag)),
    ]);
    let mut weekly = vec!["ingest".to_string()];
    weekly.extend(truth.weeks.iter().map(|w| path(sim.join(&w.bag))));
    ok(weekly);
    ok(vec![
        "samples".into(),
        "import".into(),
        path(sim.join("samples/samples.csv")),
    ]);
    ok(vec!["calibrate".into()]);
    let o = on(&arch, &["estimate", "--json"]);
    assert!(
        matches!(o.status.code(), Some(0 | 1 | 3)),
        "{}",
        text(&o.stderr)
    );

    let db = rusqlite::Connection::open(arch.join("haulm.sqlite")).unwrap();
    let mut st = db
        .prepare(
            "SELECT f.stamp_ns, r.stamp_ns, e.outcome_json FROM season_estimate e \
             JOIN frame f ON f.id = e.frame_id JOIN frame r ON r.id = e.reference_frame_id",
        )
        .unwrap();
    let rows: Vec<(i64, i64, String)> = st
        .query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))
        .unwrap()
        .map(|r| r.unwrap())
        .collect();
    assert!(rows.len() >= 12, "{} weekly frames", rows.len());
    let mut out = Vec::new();
    for (scan, reference, json) in &rows {
        let o: serde_json::Value = serde_json::from_str(json).unwrap();
        assert_eq!(o["status"], "accepted", "frame at {scan}: {o}");
        let (ts, tr) = (
            truth.frame(*scan).unwrap(),
            truth.frame(*reference).unwrap(),
        );
        let g: [[[f64; 4]; 4]; 2] =
            serde_json::from_value(o["alignment"]["grounds"].clone()).expect("ground fits");
        let want = haulm::sim::truth::true_reference_from_scan(ts, tr, &g);
        let t = &o["alignment"]["transform"];
        let (x, y) = (t[0][3].as_f64().unwrap(), t[1][3].as_f64().unwrap());
        let error = (x - want[(0, 3)]).hypot(y - want[(1, 3)]);
        out.push((o, error));
    }
    (truth, out)
}

/// The registration errors are centimetres: median under 2 cm, largest under 5 cm.
fn assert_centimetres(rows: &[(serde_json::Value, f64)], what: &str) {
    let mut errors: Vec<f64> = rows.iter().map(|r| r.1).collect();
    errors.sort_by(f64::total_cmp);
    let (median, max) = (errors[errors.len() / 2], errors[errors.len() - 1]);
    eprintln!(
        "{what}: registration error median {median:.4} m, max {max:.4} m over {}",
        errors.len()
    );
    assert!(
        median < 0.02 && max < 0.05,
        "{what}: median {median} m, max {max} m"
    );
}

/// Blight of each kind on its own plot (browning, wilting, defoliation; `blight-kinds`, the
/// preset's own seed), through the binary: each blighted plot is flagged within two scans of
/// its onset, no healthy plot reaches alert or is on watch more than once, and the
/// defoliating plot's canopy cover falls while the healthy plots' closed canopies hold.
#[test]
fn each_blight_kind_is_flagged_within_two_scans_and_a_defoliating_canopy_opens() {
    let d = tempdir();
    let (sim, arch) = (d.path().join("sim"), d.path().join("archive"));
    let o = haulm()
        .args(["simulate", "--preset", "blight-kinds", "-q", "--out"])
        .arg(&sim)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o.stderr));
    let truth = haulm::sim::truth::Truth::load(&sim.join("truth.json")).unwrap();
    let run = |args: &[String]| -> Output {
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        let o = on(&arch, &a);
        assert!(
            matches!(o.status.code(), Some(0 | 3)),
            "{a:?}: {}",
            text(&o.stderr)
        );
        o
    };
    let p = |f: &str| sim.join(f).display().to_string();
    run(&["plots".into(), "import".into(), p("plots.geojson")]);
    run(&[
        "ingest".into(),
        "--reference".into(),
        p(&truth.reference.bag),
    ]);
    let weeks: Vec<String> = truth.weeks.iter().map(|w| p(&w.bag)).collect();
    run(&[vec!["ingest".to_string()], weeks].concat());
    // The preset's own seed writes one sheet of all its samples.
    run(&["samples".into(), "import".into(), p("samples/samples.csv")]);
    run(&["calibrate".into(), "-q".into()]);
    run(&["estimate".into(), "-q".into()]);
    let rows = json(&run(&["season".into(), "--json".into()]));
    let rows = rows.as_array().unwrap();
    let row = |plot: &str, date: &str| {
        rows.iter()
            .find(|r| r["plot_id"] == plot && r["date"] == date)
            .unwrap_or_else(|| panic!("no row {plot} {date}"))
    };
    let mut defoliated = None;
    for b in &truth.blight {
        let after: Vec<&str> = truth
            .weeks
            .iter()
            .map(|w| w.date.as_str())
            .filter(|d| *d >= b.onset_date.as_str())
            .collect();
        let flags: Vec<&str> = after
            .iter()
            .map(|d| row(&b.plot_id, d)["flag"].as_str().unwrap())
            .collect();
        assert!(
            flags.iter().take(2).any(|f| *f != "none"),
            "{:?} on {} from {}: {flags:?}",
            b.kind,
            b.plot_id,
            b.onset_date
        );
        if b.kind == haulm::sim::plant::BlightKind::Defoliation {
            defoliated = Some((b.plot_id.clone(), after[1].to_string()));
        }
    }
    let blighted: Vec<&str> = truth.blight.iter().map(|b| b.plot_id.as_str()).collect();
    for q in truth.plots.iter().filter(|q| q.role != "sampling") {
        if blighted.contains(&q.plot_id.as_str()) {
            continue;
        }
        let mine: Vec<_> = rows
            .iter()
            .filter(|r| r["plot_id"] == q.plot_id.as_str())
            .collect();
        assert!(mine.iter().all(|r| r["flag"] != "alert"), "{}", q.plot_id);
        let watches = mine.iter().filter(|r| r["flag"] == "watch").count();
        assert!(watches <= 1, "{}: {watches} watch weeks", q.plot_id);
    }
    // The defoliated canopy by its second scan after onset, against the scan before onset;
    // the healthy plots not sampled in between over the same span.
    let (plot, second) = defoliated.expect("the preset has a defoliating plot");
    let onset = truth
        .blight
        .iter()
        .find(|b| b.plot_id == plot)
        .map(|b| b.onset_date.as_str())
        .unwrap();
    let before = truth
        .weeks
        .iter()
        .map(|w| w.date.as_str())
        .rfind(|d| *d < onset)
        .unwrap();
    let cover = |plot: &str, date: &str| row(plot, date)["canopy_cover"].as_f64().unwrap();
    let area = |plot: &str, date: &str| row(plot, date)["net_area_m2"].as_f64().unwrap();
    let fell = cover(&plot, before) - cover(&plot, &second);
    assert!(
        fell >= 0.05,
        "{plot}: cover {before} → {second} fell {fell}"
    );
    for q in truth.plots.iter().filter(|q| q.role != "sampling") {
        let id = q.plot_id.as_str();
        if blighted.contains(&id) || (area(id, before) - area(id, &second)).abs() > 1e-6 {
            continue;
        }
        let change = cover(id, &second) - cover(id, before);
        assert!(change.abs() < 0.02, "{id}: healthy cover changed {change}");
    }
}

/// The fused registration on a field it was not tuned on: 16 cm ridges along the rows (where
/// soil-only ICP slides), Gauss–Markov RTK, stop-and-go frames off the plot centres, short
/// headlands. Every weekly frame over a plot is accepted, and each registration lies within
/// centimetres of what the simulator's true poses give (through each frame's own ground fit).
#[test]
fn ridged_rtk_season_registers_every_frame_to_centimetres() {
    let (_, rows) = registered_season("ridged-rtk", "11");
    // Every registration says what its texture found, and why a refused peak was refused.
    for (o, _) in &rows {
        let a = &o["alignment"];
        if a["method"] == "icp" {
            let t = &a["texture"];
            assert!(t.is_object(), "no texture result: {a}");
            if t["accepted"] == false {
                assert!(!t["note"].as_str().unwrap().is_empty(), "{a}");
            }
        }
    }
    assert_centimetres(&rows, "ridged-rtk");
}

/// A robot beam and wheel at the bottom of every image (the camera at 2.0 m): each drive's
/// frames metres apart show them static, so every scan and every reference leaves out about
/// the part's pixels, says so, and registers to centimetres, although the part would match
/// itself wherever the two cameras stood.
#[test]
fn a_robot_part_in_view_is_left_out_of_every_season_pair() {
    let (truth, rows) = registered_season("robot-in-view", "12");
    let part = truth.robot_part.as_ref().expect("the preset's robot part");
    let (w, h) = (truth.camera.width as usize, truth.camera.height as usize);
    let mut painted = vec![false; w * h];
    for b in &part.boxes {
        for v in b.rows[0] as usize..b.rows[1] as usize {
            for u in b.cols[0] as usize..b.cols[1] as usize {
                painted[v * w + u] = true;
            }
        }
    }
    let area = painted.iter().filter(|&&p| p).count() as f64;
    for (o, _) in &rows {
        let note = o["alignment"]["note"].as_str().unwrap();
        let counts: Vec<f64> = note
            .split("static robot parts left out: ")
            .nth(1)
            .unwrap_or_else(|| panic!("no mask in {note}"))
            .split(|c: char| !c.is_ascii_digit())
            .filter(|t| !t.is_empty())
            .take(2)
            .map(|t| t.parse().unwrap())
            .collect();
        // The part's edges are not static (stereo fattens and drops depth there); the
        // mask's dilation (6 px) gives them back, and at most a rim of 6 × the part's free
        // perimeter (1024 + the wheel's 144 + 2 × 82) ≈ 0.15 of its area more.
        for c in counts {
            assert!(
                c >= 0.95 * area && c <= 1.2 * area,
                "{c} px against the part's {area}: {note}"
            );
        }
    }
    assert_centimetres(&rows, "robot-in-view");
}

/// The reference fix from the weeks (`canopy::estimate::reference_fix`) keeps a season
/// incremental. On a ridged-rtk season of 2 plots × 6 weeks, estimating the first three
/// weeks and then the other three gives the same newest row for every frame (its
/// correction, dry matter and transform) as estimating all six at once; some weeks GNSS
/// placed along the row were registered again from a corrected reference fix, and a further
/// run does nothing.
#[test]
fn a_corrected_reference_fix_keeps_an_incremental_season_equal_to_a_full_one() {
    let d = tempdir();
    let sim = d.path().join("sim");
    let o = haulm()
        .args(["simulate", "--preset", "ridged-rtk", "--seed", "5", "--out"])
        .arg(&sim)
        .args(["--plots", "2", "--weeks", "6"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o.stderr));
    let truth = haulm::sim::truth::Truth::load(&sim.join("truth.json")).unwrap();
    let p = |q: &Path| q.display().to_string();
    let ok = |arch: &Path, args: &[String]| {
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        let o = on(arch, &a);
        assert!(
            matches!(o.status.code(), Some(0 | 3)),
            "{a:?}: {}",
            text(&o.stderr)
        );
        o
    };
    let weeks: Vec<String> = truth.weeks.iter().map(|w| p(&sim.join(&w.bag))).collect();
    let setup = |arch: &Path| {
        ok(
            arch,
            &[
                "plots".into(),
                "import".into(),
                p(&sim.join("plots.geojson")),
            ],
        );
        ok(
            arch,
            &[
                "ingest".into(),
                "--reference".into(),
                p(&sim.join(&truth.reference.bag)),
            ],
        );
        ok(
            arch,
            &[
                "samples".into(),
                "import".into(),
                p(&sim.join("samples/samples.csv")),
            ],
        );
        ok(arch, &["calibrate".into(), "-q".into()]);
    };
    let estimate = |arch: &Path| json(&ok(arch, &["estimate".into(), "--json".into()]));
    let ingest = |arch: &Path, bags: &[String]| {
        ok(
            arch,
            &[vec!["ingest".into(), "-q".into()], bags.to_vec()].concat(),
        );
    };
    let (inc, full) = (d.path().join("incremental"), d.path().join("full"));
    setup(&inc);
    ingest(&inc, &weeks[..3]);
    estimate(&inc);
    ingest(&inc, &weeks[3..]);
    let second = estimate(&inc);
    setup(&full);
    ingest(&full, &weeks);
    let all = estimate(&full);
    assert!(all["refixed"].as_u64().unwrap() > 0, "{all}");
    assert!(second["refixed"].as_u64().unwrap() > 0, "{second}");
    let newest = |arch: &Path| -> Vec<(i64, String, Option<f64>, Option<String>)> {
        let db = rusqlite::Connection::open(arch.join("haulm.sqlite")).unwrap();
        let mut st = db
            .prepare(
                "SELECT f.stamp_ns, e.georef, e.dm_g, \
                 json_extract(e.outcome_json, '$.alignment.transform') \
                 FROM season_estimate e JOIN frame f ON f.id = e.frame_id \
                 WHERE e.id = (SELECT max(id) FROM season_estimate t \
                               WHERE t.frame_id = e.frame_id) ORDER BY f.stamp_ns",
            )
            .unwrap();
        st.query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)))
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap()
    };
    let (a, b) = (newest(&inc), newest(&full));
    assert_eq!(a.len(), 24);
    assert_eq!(a, b);
    assert!(
        a.iter().any(|r| !r.1.is_empty()),
        "no week was re-registered"
    );
    assert_eq!(estimate(&inc)["estimated"], 0);
}

/// The README's main command, `haulm demo`, end to end on its defaults (6 plots × 10 weeks,
/// seed 1): it exits 0, writes the report index, and flags the simulated blight. It is the
/// command a new user runs first; a crash anywhere in the season (a stack overflow in the
/// registration once slipped past every other test) fails here.
#[test]
fn the_demo_runs_the_season_end_to_end() {
    let d = tempdir();
    let out = d.path().join("demo");
    let o = haulm().arg("demo").arg("--out").arg(&out).output().unwrap();
    // Its summary lines go to either stream (routine lines to stderr).
    let stdout = format!("{}{}", text(&o.stdout), text(&o.stderr));
    assert!(o.status.success(), "{stdout}");
    assert!(out.join("reports/index.html").is_file(), "{stdout}");
    let blighted = stdout
        .lines()
        .find_map(|l| l.strip_prefix("simulated blight in: "))
        .expect("the demo names its blighted plots");
    for plot in blighted.split(", ") {
        assert!(
            stdout
                .lines()
                .any(|l| l.starts_with("flagged:") && l.contains(plot)),
            "{plot} not flagged: {stdout}"
        );
    }
}
