//! Integration tests: sim — the simulator's scenes checked against their own truth.

use haulm::frame::Frame;
use haulm::sim::render::CameraPose;
use haulm::sim::{SamplePairOptions, sample_pair};
use nalgebra::{Isometry3, Point3};

/// The pipeline's resampling grid δ (report section 3.2.2), metres.
const DELTA_M: f64 = 0.003;
/// Above any canopy the simulator grows (plants are at most 0.6 m tall), metres.
const CANOPY_TOP_M: f64 = 0.8;

/// Top height per δ-column of a frame's depth pixels put into a common ground frame
/// (`common_from_ground`), over `bounds` (x0, x1, y0, y1); NaN where no pixel fell.
fn top_grid(
    frame: &Frame,
    pose: &CameraPose,
    common_from_ground: &Isometry3<f64>,
    bounds: [f64; 4],
) -> (usize, usize, Vec<f64>) {
    let nx = ((bounds[1] - bounds[0]) / DELTA_M).ceil() as usize;
    let ny = ((bounds[3] - bounds[2]) / DELTA_M).ceil() as usize;
    let mut top = vec![f64::NAN; nx * ny];
    let k = &frame.intrinsics;
    let t = common_from_ground * pose.ground_from_camera();
    let w = frame.depth.width as usize;
    for (i, &z) in frame.depth.metres.iter().enumerate() {
        if !z.is_finite() {
            continue;
        }
        let z = z as f64;
        let (c, r) = ((i % w) as f64, (i / w) as f64);
        let p = t * Point3::new((c - k.cx) * z / k.fx, (r - k.cy) * z / k.fy, z);
        let gx = ((p.x - bounds[0]) / DELTA_M).floor();
        let gy = ((p.y - bounds[2]) / DELTA_M).floor();
        if gx < 0.0 || gy < 0.0 || gx >= nx as f64 || gy >= ny as f64 {
            continue;
        }
        let cell = &mut top[gy as usize * nx + gx as usize];
        if !(cell.is_finite() && *cell >= p.z) {
            *cell = p.z;
        }
    }
    // Columns no pixel fell in: hidden behind nearer surfaces (steep canopy flanks facing
    // away from the camera, gaps between leaves) or missed by the ~1-pixel sampling. Space
    // carving bounds them: every pixel's ray is free space from the camera to its hit, so a
    // column's top is at most the lowest height at which any ray passes over it.
    let cam = (t * Point3::origin()).coords;
    let mut bound = vec![f64::INFINITY; nx * ny];
    for (i, &z) in frame.depth.metres.iter().enumerate() {
        if !z.is_finite() {
            continue;
        }
        let z = z as f64;
        let (c, r) = ((i % w) as f64, (i / w) as f64);
        let p = (t * Point3::new((c - k.cx) * z / k.fx, (r - k.cy) * z / k.fy, z)).coords;
        let d = cam - p;
        let horiz = (d.x * d.x + d.y * d.y).sqrt();
        // Only rays that can pass over the grid matter.
        let reach = 0.3;
        if p.z >= CANOPY_TOP_M
            || p.x < bounds[0] - reach
            || p.x > bounds[1] + reach
            || p.y < bounds[2] - reach
            || p.y > bounds[3] + reach
        {
            continue;
        }
        let s_max = (CANOPY_TOP_M - p.z) / d.z;
        let steps = (s_max * horiz / DELTA_M).ceil() as usize;
        for st in 1..=steps {
            let q = p + d * (s_max * st as f64 / steps as f64);
            let gx = ((q.x - bounds[0]) / DELTA_M).floor();
            let gy = ((q.y - bounds[2]) / DELTA_M).floor();
            if gx < 0.0 || gy < 0.0 || gx >= nx as f64 || gy >= ny as f64 {
                continue;
            }
            let b = &mut bound[gy as usize * nx + gx as usize];
            *b = b.min(q.z);
        }
    }
    for (v, b) in top.iter_mut().zip(&bound) {
        if !v.is_finite() && b.is_finite() {
            *v = *b;
        }
    }
    (nx, ny, top)
}

/// Σ δ²·(before − after) over the removed footprint, in after's ground frame, litres.
fn grid_removed_volume_l(pair: &haulm::sim::SamplePair) -> (f64, f64) {
    let fp = pair.removed_footprint;
    let after_from_before = pair.before_from_after.inverse();
    let (_, _, a) = top_grid(&pair.after, &pair.after_pose, &Isometry3::identity(), fp);
    let (_, _, b) = top_grid(&pair.before, &pair.before_pose, &after_from_before, fp);
    let (mut sum, mut both) = (0.0, 0usize);
    for (x, y) in b.iter().zip(&a) {
        if x.is_finite() && y.is_finite() {
            sum += x - y;
            both += 1;
        }
    }
    (
        sum * DELTA_M * DELTA_M * 1000.0,
        both as f64 / a.len() as f64,
    )
}

#[test]
fn sample_pair_grid_volume_matches_truth_within_2_percent() {
    for (seed, moving, plants) in [(1, false, 1), (4, true, 2)] {
        let pair = sample_pair(&SamplePairOptions {
            seed,
            moving,
            noise: false,
            plants_removed: plants,
            dm_per_plant_g: 90.0,
        });
        let (got, covered) = grid_removed_volume_l(&pair);
        eprintln!(
            "seed {seed} moving {moving} plants {plants}: grid {got:.3} l, truth {:.3} l, covered {covered:.3}",
            pair.removed_volume_l
        );
        let rel = (got - pair.removed_volume_l).abs() / pair.removed_volume_l;
        assert!(
            rel < 0.02,
            "seed {seed}: grid {got} l vs truth {} l ({:.2} %)",
            pair.removed_volume_l,
            100.0 * rel
        );
    }
}

#[test]
fn same_seed_gives_identical_frames_and_another_seed_does_not() {
    let opts = SamplePairOptions {
        seed: 11,
        moving: true,
        noise: true,
        plants_removed: 1,
        dm_per_plant_g: 60.0,
    };
    let a = sample_pair(&opts);
    let b = sample_pair(&opts);
    assert_eq!(a.before.color.rgb, b.before.color.rgb);
    let bits = |f: &Frame| {
        f.depth
            .metres
            .iter()
            .map(|d| d.to_bits())
            .collect::<Vec<_>>()
    };
    assert_eq!(bits(&a.after), bits(&b.after));
    assert_eq!(a.removed_volume_l.to_bits(), b.removed_volume_l.to_bits());
    let c = sample_pair(&SamplePairOptions { seed: 12, ..opts });
    assert_ne!(a.before.color.rgb, c.before.color.rgb);
}

#[test]
fn noisy_sample_frames_look_like_the_s21() {
    let pair = sample_pair(&SamplePairOptions {
        seed: 5,
        moving: false,
        noise: true,
        plants_removed: 1,
        dm_per_plant_g: 80.0,
    });
    let f = &pair.before;
    assert_eq!((f.color.width, f.color.height), (1024, 544));
    // Missing depth: the band on the left with no stereo match (disparity ≈ f·B/z ≈ 69 px
    // at 1.7 m) is empty; elsewhere most pixels have depth.
    let w = 1024usize;
    let band_valid = (0..544)
        .flat_map(|r| (0..50).map(move |c| r * w + c))
        .filter(|&i| f.depth.metres[i].is_finite())
        .count();
    assert_eq!(band_valid, 0, "the left no-match band has depth");
    let v = f.depth.valid_fraction();
    assert!((0.75..0.97).contains(&v), "valid depth fraction {v}");
    // Depth noise at 1.7 m: compare with the ideal frame of the same scene on the soil.
    let ideal = sample_pair(&SamplePairOptions {
        noise: false,
        seed: 5,
        moving: false,
        plants_removed: 1,
        dm_per_plant_g: 80.0,
    });
    let mut d2 = Vec::new();
    for (i, (&a, &b)) in f
        .depth
        .metres
        .iter()
        .zip(&ideal.before.depth.metres)
        .enumerate()
    {
        // Soil far from the plant: z ≈ 1.7 m; same pose as `ideal` up to wind, which only
        // moves leaves.
        if a.is_finite() && b.is_finite() && b > 1.62 && (i % w) > 100 {
            d2.push((a - b) as f64);
        }
    }
    d2.sort_by(f64::total_cmp);
    // Robust sigma from the interquartile range (leaf/soil edges give outliers).
    let iqr = d2[3 * d2.len() / 4] - d2[d2.len() / 4];
    let sigma = iqr / 1.349;
    eprintln!(
        "valid depth {v:.3}, sigma_z at ~1.7 m {:.2} mm",
        1000.0 * sigma
    );
    assert!(
        (0.003..0.010).contains(&sigma),
        "sigma_z at 1.7 m = {sigma} m"
    );
}

/// A small season through the real binary: every file is there, the bags read back with
/// haulm's own reader, frame for frame, at the true positions.
#[test]
fn simulate_writes_a_season_that_reads_back() {
    use haulm::bag::read::{ReadOptions, inspect};
    use haulm::frame::HeadingQuality;
    use haulm::geo::LocalFrame;
    use haulm::sim::Truth;

    let dir = crate::common::tempdir();
    let out = dir.path().join("season");
    let o = crate::common::run(&[
        "simulate",
        "--out",
        out.to_str().expect("utf-8 temp path"),
        "--seed",
        "3",
        "--plots",
        "2",
        "--weeks",
        "1",
        "--samples-per-date",
        "1",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let truth = Truth::load(&out.join("truth.json")).expect("truth.json");
    assert_eq!(truth.plots.len(), 2);
    assert_eq!(truth.weeks.len(), 1);
    assert_eq!(truth.samples.len(), 2);
    assert_eq!(truth.blight.len(), 1);

    // plots.geojson: polygons in lon/lat whose ENU area is the plot's 0.99 m × 1.5 m, rows
    // not along north.
    let gj: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("plots.geojson")).expect("geojson"))
            .expect("valid JSON");
    let feats = gj["features"].as_array().expect("features");
    assert_eq!(feats.len(), 2);
    let lf = LocalFrame::new(
        truth.origin.lat0_deg,
        truth.origin.lon0_deg,
        truth.origin.alt0_m,
    );
    for f in feats {
        assert!(
            f["properties"]["plot_id"]
                .as_str()
                .is_some_and(|s| s.starts_with('P'))
        );
        let ring = f["geometry"]["coordinates"][0].as_array().expect("ring");
        assert_eq!(ring.len(), 5);
        let en: Vec<[f64; 2]> = ring
            .iter()
            .map(|p| lf.to_en(p[1].as_f64().expect("lat"), p[0].as_f64().expect("lon")))
            .collect();
        let area: f64 = 0.5
            * en.windows(2)
                .map(|w| w[0][0] * w[1][1] - w[1][0] * w[0][1])
                .sum::<f64>();
        crate::common::assert_close(area, 0.99 * 1.5, 1e-3, "plot area m²");
        let (de, dn) = (en[1][0] - en[0][0], en[1][1] - en[0][1]);
        let az = dn.atan2(de).to_degrees();
        assert!(
            (az - 90.0).abs() > 10.0 && az.abs() > 10.0,
            "rows at {az}° from east"
        );
    }

    // Weekly bags: frames as in the truth, each placed by GNSS within 5 cm of the camera,
    // heading within 3° of the truth.
    for week in &truth.weeks {
        let info = inspect(&out.join(&week.bag), &ReadOptions::default()).expect("bag reads");
        assert_eq!(info.frames.len(), week.frames.len(), "{}", week.bag);
        for (f, t) in info.frames.iter().zip(&week.frames) {
            assert_eq!(f.stamp_ns, t.stamp_ns);
            assert_eq!((f.width, f.height), (1024, 544));
            let p = f.position.expect("position");
            let en = lf.to_en(p.lat_deg, p.lon_deg);
            let d = ((en[0] - t.east_m).powi(2) + (en[1] - t.north_m).powi(2)).sqrt();
            assert!(d < 0.05, "frame at {} off by {d} m", t.stamp_ns);
            let h = f.heading.expect("heading");
            assert_ne!(h.quality, HeadingQuality::Unknown);
            let dy = (h.yaw_rad - t.yaw_rad + std::f64::consts::PI)
                .rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            assert!(
                dy.abs() < 3f64.to_radians(),
                "heading off by {}°",
                dy.to_degrees()
            );
            assert!((0.6..0.98).contains(&f.valid_depth_fraction));
        }
        for p in &week.plots {
            assert!(p.dm_g > 0.0 && p.canopy_volume_l > 0.0, "{p:?}");
        }
    }
    // The reference is bare soil.
    let r = inspect(&out.join(&truth.reference.bag), &ReadOptions::default()).expect("reference");
    assert_eq!(r.frames.len(), truth.reference.frames.len());

    // samples.csv: header, one line per sample, scan paths relative to the CSV that exist.
    let csv = std::fs::read_to_string(out.join("samples/samples.csv")).expect("csv");
    let mut lines = csv.lines();
    assert_eq!(
        lines.next(),
        Some(
            "sample_id,plot_id,date,fresh_weight_g,dry_weight_g,before_scan,after_scan,split,plants"
        )
    );
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 2);
    assert_eq!((rows[0][7], rows[1][7]), ("train", "test"));
    for (row, t) in rows.iter().zip(&truth.samples) {
        assert_eq!(
            row[8],
            t.plants_removed.to_string(),
            "plants cut, {}",
            t.sample_id
        );
    }
    for (row, s) in rows.iter().zip(&truth.samples) {
        let dw: f64 = row[4].parse().expect("dry weight");
        let fw: f64 = row[3].parse().expect("fresh weight");
        crate::common::assert_close(dw, s.removed_dm_g, 0.05, "dry weight");
        assert!((6.0..12.0).contains(&(fw / dw)), "fresh/dry {}", fw / dw);
        assert!(s.removed_volume_l > 0.0);
        for scan in [row[5], row[6]] {
            let info = inspect(&out.join("samples").join(scan), &ReadOptions::default())
                .expect("sample bag reads");
            assert_eq!(info.frames.len(), 1, "{scan}");
        }
    }
}

/// The same seed gives the same bytes in every file, bags included (they are rendered and
/// written in parallel).
#[test]
fn simulate_is_deterministic_for_a_seed() {
    let dir = crate::common::tempdir();
    let run = |name: &str, seed: &str| {
        let out = dir.path().join(name);
        let o = crate::common::run(&[
            "simulate",
            "--out",
            out.to_str().expect("utf-8 temp path"),
            "--seed",
            seed,
            "--plots",
            "1",
            "--weeks",
            "1",
            "--samples-per-date",
            "0",
            "-q",
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        out
    };
    let (a, b, c) = (run("a", "9"), run("b", "9"), run("c", "10"));
    let files = ["plots.geojson", "truth.json", "samples/samples.csv"];
    let bags = |d: &std::path::Path| {
        let mut v: Vec<_> = std::fs::read_dir(d.join("bags"))
            .expect("bags dir")
            .map(|e| e.expect("entry").path())
            .collect();
        v.sort();
        v
    };
    let (ba, bb) = (bags(&a), bags(&b));
    assert_eq!(ba.len(), 2, "reference + one week");
    for (x, y) in ba.iter().zip(&bb) {
        assert_eq!(x.file_name(), y.file_name());
        assert!(
            std::fs::read(x).expect("bag") == std::fs::read(y).expect("bag"),
            "{x:?} differs"
        );
    }
    for f in files {
        assert_eq!(
            std::fs::read(a.join(f)).expect(f),
            std::fs::read(b.join(f)).expect(f),
            "{f}"
        );
    }
    assert_ne!(
        std::fs::read(a.join("truth.json")).expect("truth"),
        std::fs::read(c.join("truth.json")).expect("truth")
    );
}

/// Simulate a small season of `preset` into `dir/name` through the real binary.
fn simulate_preset(dir: &std::path::Path, name: &str, extra: &[&str]) -> std::path::PathBuf {
    let out = dir.join(name);
    let mut args = vec![
        "simulate",
        "--out",
        out.to_str().expect("utf-8 temp path"),
        "--preset",
        name,
        "-q",
    ];
    args.extend_from_slice(extra);
    let o = crate::common::run(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    out
}

/// The centre (east, north) of a plot polygon.
fn centre(p: &haulm::sim::truth::PlotTruth) -> [f64; 2] {
    let n = p.polygon_en.len() as f64;
    [
        p.polygon_en.iter().map(|c| c[0]).sum::<f64>() / n,
        p.polygon_en.iter().map(|c| c[1]).sum::<f64>() / n,
    ]
}

/// `ridged-rtk` in small: sampling plots apart from the monitored ones (in the GeoJSON,
/// never in a drive), sheets per date without the `plants` column, stop-and-go frames off
/// the plot centres placed by a Gauss–Markov RTK track, blight kinds, moving samples.
#[test]
fn ridged_rtk_preset_writes_its_conditions() {
    use haulm::bag::read::{ReadOptions, inspect};
    use haulm::geo::LocalFrame;
    use haulm::sim::Truth;
    use haulm::sim::plant::BlightKind;

    let dir = crate::common::tempdir();
    let out = simulate_preset(
        dir.path(),
        "ridged-rtk",
        &[
            "--plots",
            "3",
            "--weeks",
            "2",
            "--samples-per-date",
            "1",
            "--seed",
            "5",
        ],
    );
    let truth = Truth::load(&out.join("truth.json")).expect("truth.json");
    let lf = LocalFrame::new(
        truth.origin.lat0_deg,
        truth.origin.lon0_deg,
        truth.origin.alt0_m,
    );
    crate::common::assert_close(truth.row_azimuth_rad.to_degrees(), 31.5, 1e-9, "azimuth");

    // Plots: P01–P03 monitored, X01–X04 sampling, both in the GeoJSON; only the sampling
    // ones carry a role.
    let roles: Vec<(&str, &str)> = truth
        .plots
        .iter()
        .map(|p| (p.plot_id.as_str(), p.role.as_str()))
        .collect();
    assert_eq!(
        roles,
        [
            ("P01", "plot"),
            ("P02", "plot"),
            ("P03", "plot"),
            ("X01", "sampling"),
            ("X02", "sampling"),
            ("X03", "sampling"),
            ("X04", "sampling"),
        ]
    );
    let gj: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("plots.geojson")).expect("geojson"))
            .expect("valid JSON");
    for f in gj["features"].as_array().expect("features") {
        let id = f["properties"]["plot_id"].as_str().expect("id");
        let role = f["properties"]["role"].as_str();
        assert_eq!(role, id.starts_with('X').then_some("sampling"), "{id}");
    }
    // haulm's own reader sees the roles.
    let gj_path = out.join("plots.geojson");
    let parsed = haulm::geo::geojson::parse_plots(
        &gj_path,
        &std::fs::read_to_string(&gj_path).expect("geojson"),
        "plot_id",
    )
    .expect("plots parse");
    for p in &parsed {
        let want = if p.id.starts_with('X') {
            "sampling"
        } else {
            "plot"
        };
        assert_eq!(p.role, want, "{}", p.id);
    }

    // Blight: two of three plots (one stays healthy), browning then wilting, onsets apart.
    let kinds: Vec<BlightKind> = truth.blight.iter().map(|b| b.kind).collect();
    assert_eq!(kinds, [BlightKind::Browning, BlightKind::Wilting]);
    for b in &truth.blight {
        let p = truth
            .plots
            .iter()
            .find(|p| p.plot_id == b.plot_id)
            .expect("plot");
        assert_eq!(p.blight_kind, Some(b.kind));
        assert_eq!(p.blight_onset.as_deref(), Some(b.onset_date.as_str()));
    }

    // Drives stop only at monitored plots, each frame within ±0.35 m along the row of the
    // plot centre, on the bed centre line; the bag places it by GNSS within 5σ of the
    // Gauss–Markov σ (1.5 cm per axis).
    let along = [truth.row_azimuth_rad.cos(), truth.row_azimuth_rad.sin()];
    let mut n_frames = 0;
    let drives = std::iter::once((&truth.reference.bag, &truth.reference.frames))
        .chain(truth.weeks.iter().map(|w| (&w.bag, &w.frames)));
    for (bag, frames) in drives {
        let info = inspect(&out.join(bag), &ReadOptions::default()).expect("bag reads");
        // No heading (or IMU, odometry) topic: the heading must come from the GNSS track.
        let mut topics: Vec<&str> = info.topics.iter().map(|t| t.schema.as_str()).collect();
        topics.sort_unstable();
        topics.dedup();
        assert_eq!(
            topics,
            [
                "sensor_msgs/msg/CameraInfo",
                "sensor_msgs/msg/Image",
                "sensor_msgs/msg/NavSatFix"
            ],
            "{bag}"
        );
        assert_eq!(info.frames.len(), frames.len());
        for (f, t) in info.frames.iter().zip(frames) {
            let id = t.plot_id.as_deref().expect("plot");
            assert!(id.starts_with('P'), "{bag}: frame at {id}");
            let p = truth.plots.iter().find(|p| p.plot_id == id).expect("plot");
            let c = centre(p);
            let d = [t.east_m - c[0], t.north_m - c[1]];
            let a = d[0] * along[0] + d[1] * along[1];
            let x = -d[0] * along[1] + d[1] * along[0];
            assert!(
                a.abs() <= 0.35 + 1e-6,
                "{bag}: {a} m along from {id}'s centre"
            );
            assert!(x.abs() < 0.05, "{bag}: {x} m across from {id}'s centre");
            let pos = f.position.expect("position");
            let en = lf.to_en(pos.lat_deg, pos.lon_deg);
            let err = (en[0] - t.east_m).hypot(en[1] - t.north_m);
            assert!(err < 0.075, "{bag}: GNSS {err} m off");
            crate::common::assert_close(pos.horizontal_sigma_m, 0.015, 1e-6, "fix σ");
            n_frames += 1;
        }
    }
    assert!(n_frames >= 3 * 3);

    // Samples: on the sampling plots, four dates, a sheet per date (the report's columns
    // only) that haulm's reader accepts, bags included.
    assert_eq!(truth.sampling_dates.len(), 4);
    assert_eq!(truth.samples.len(), 4);
    assert_eq!(truth.sample_sheets.len(), 4);
    let header = "sample_id,plot_id,date,fresh_weight_g,dry_weight_g,before_scan,after_scan,split";
    let all = std::fs::read_to_string(out.join("samples/samples.csv")).expect("csv");
    assert_eq!(all.lines().next(), Some(header));
    for (sheet, s) in truth.sample_sheets.iter().zip(&truth.samples) {
        assert_eq!(sheet, &format!("samples/samples-{}.csv", s.date));
        let rows = haulm::calibration::samples::read(&out.join(sheet)).expect("sheet reads");
        assert_eq!(rows.len(), 1);
        assert_eq!(rows[0].sample_id, s.sample_id);
        assert!(
            s.plot_id.starts_with('X'),
            "{} on {}",
            s.sample_id,
            s.plot_id
        );
        assert!((1..=2).contains(&s.plants_removed));
        assert!(s.removed_dm_g > 0.0 && s.removed_volume_l > 0.0);
        // Moving samples (the second and fourth date) move up to ±0.5 m, at least 0.15 m.
        let step = (s.after.east_m - s.before.east_m).hypot(s.after.north_m - s.before.north_m);
        if s.moving {
            assert!(
                (0.12..0.56).contains(&step),
                "{}: moved {step} m",
                s.sample_id
            );
        } else {
            assert!(step < 0.01, "{}: moved {step} m", s.sample_id);
        }
    }
    let moving: Vec<bool> = truth.samples.iter().map(|s| s.moving).collect();
    assert_eq!(moving, [false, true, false, true]);
}

/// `rows-97`: rows nearly north–south, `rgb8` colour and 16-bit millimetre depth read back
/// the right way round, the camera 1.4 m over the soil.
#[test]
fn rows_97_preset_writes_rgb8_and_millimetre_depth_from_1_4_m() {
    use haulm::bag::read::{ReadOptions, for_each_frame};
    use haulm::frame::DepthEncoding;
    use haulm::sim::Truth;

    let dir = crate::common::tempdir();
    let out = simulate_preset(
        dir.path(),
        "rows-97",
        &["--plots", "1", "--weeks", "1", "--samples-per-date", "0"],
    );
    let truth = Truth::load(&out.join("truth.json")).expect("truth.json");
    crate::common::assert_close(truth.camera_height_m, 1.4, 1e-12, "camera height");
    let p = &truth.plots[0].polygon_en;
    let az = (p[1][1] - p[0][1]).atan2(p[1][0] - p[0][0]).to_degrees();
    crate::common::assert_close(az, 97.0, 1e-6, "row azimuth from the polygon");
    let mut n = 0;
    let info = for_each_frame(
        &out.join(&truth.reference.bag),
        &ReadOptions::default(),
        |f| {
            assert_eq!(f.depth_encoding, DepthEncoding::U16Millimetres);
            // Bare soil is brown: red above blue, unless the channels were swapped.
            let (mut r, mut b) = (0u64, 0u64);
            for px in f.color.rgb.chunks(3) {
                r += px[0] as u64;
                b += px[2] as u64;
            }
            assert!(r as f64 > 1.4 * b as f64, "R {r} B {b}");
            let mut d: Vec<f32> = f
                .depth
                .metres
                .iter()
                .copied()
                .filter(|z| z.is_finite())
                .collect();
            let k = d.len() / 2;
            let (_, med, _) = d.select_nth_unstable_by(k, f32::total_cmp);
            crate::common::assert_close(*med as f64, 1.4, 0.03, "soil depth median");
            n += 1;
            Ok(())
        },
    )
    .expect("reference reads");
    assert_eq!(n, info.frames.len());
    assert!(n >= 1);
}

/// `robot-in-view`: the robot part is the same pixels, colour and depth in every frame of
/// every bag, ~0.55 m nearer than the soil; the rest of the image changes.
#[test]
fn robot_part_is_identical_in_every_frame() {
    use haulm::bag::read::{ReadOptions, for_each_frame};
    use haulm::sim::Truth;

    let dir = crate::common::tempdir();
    let out = simulate_preset(
        dir.path(),
        "robot-in-view",
        &["--plots", "2", "--weeks", "1", "--samples-per-date", "0"],
    );
    let truth = Truth::load(&out.join("truth.json")).expect("truth.json");
    let part = truth.robot_part.clone().expect("robot part in the truth");
    crate::common::assert_close(truth.camera_height_m, 2.0, 1e-12, "camera height");
    let mut frames = Vec::new();
    for bag in [&truth.reference.bag, &truth.weeks[0].bag] {
        for_each_frame(&out.join(bag), &ReadOptions::default(), |f| {
            frames.push(f);
            Ok(())
        })
        .expect("bag reads");
    }
    assert!(frames.len() >= 3);
    let w = frames[0].color.width;
    let (mut on, mut near) = (Vec::new(), 0usize);
    for i in 0..(w * frames[0].color.height) {
        let (c, r) = (i % w, i / w);
        if let Some(z) = part.depth_at(c, r) {
            on.push(i as usize);
            let d = frames[0].depth.metres[i as usize];
            if d.is_finite() {
                crate::common::assert_close(d as f64, z, 1e-3, "part depth");
                near += 1;
            }
        }
    }
    assert!(
        on.len() > 30_000 && near > 20_000,
        "{} part pixels, {near} with depth",
        on.len()
    );
    for f in &frames[1..] {
        for &i in &on {
            assert_eq!(
                f.color.rgb[3 * i..3 * i + 3],
                frames[0].color.rgb[3 * i..3 * i + 3]
            );
            assert_eq!(
                f.depth.metres[i].to_bits(),
                frames[0].depth.metres[i].to_bits()
            );
        }
        assert_ne!(f.color.rgb, frames[0].color.rgb);
    }
    // Above the part the soil is at the camera height.
    let mut soil: Vec<f32> = (0..(w * 200) as usize)
        .map(|i| frames[0].depth.metres[i])
        .filter(|z| z.is_finite())
        .collect();
    let k = soil.len() / 2;
    let (_, med, _) = soil.select_nth_unstable_by(k, f32::total_cmp);
    crate::common::assert_close(*med as f64, 2.0, 0.04, "soil median depth");
    let part_z = part.boxes[0].depth_m;
    assert!((0.4..0.8).contains(&(2.0 - part_z)), "part {part_z} m");
}
