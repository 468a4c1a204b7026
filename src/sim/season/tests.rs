use std::path::Path;

use chrono::Duration;

use super::config::{DriveParams, GnssModel, GnssNoise, SamplingParams, SimConfig};
use super::drive::{Capture, SPEED_MPS, Track, plan_drive};
use super::files::samples_sheet;
use super::gnss::fixes;
use super::plots::plot_truth;
use super::samples::{plan_samples, sampling_dates};
use super::world::build_world;
use crate::bag::write::Fix;
use crate::sim::field::{FieldLayout, PlotGeom};
use crate::sim::plant::BlightKind;
use crate::sim::rng::Rng;
use crate::sim::truth::SampleTruth;
use crate::stats::finite_median;

/// Errors (east, north, up) of each fix against the track, and each fix's reported σ.
fn fix_errors(track: &Track, fx: &[(i64, Fix)], cfg: &SimConfig) -> Vec<([f64; 3], f64)> {
    let t0 = fx[0].0;
    fx.iter()
        .map(|(t, f)| {
            let (x, y) = track.at((t - t0) as f64 * 1e-9);
            let en = cfg.layout.field_to_en(x, y);
            let got = cfg.origin.to_enu(f.lat_deg, f.lon_deg, f.alt_m);
            (
                [got[0] - en[0], got[1] - en[1], got[2] - cfg.camera_height_m],
                f.covariance[0].sqrt(),
            )
        })
        .collect()
}

fn autocorrelation(x: &[f64], lag: usize) -> f64 {
    let n = x.len() - lag;
    let m = x.iter().sum::<f64>() / x.len() as f64;
    let var = x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / x.len() as f64;
    (0..n).map(|i| (x[i] - m) * (x[i + lag] - m)).sum::<f64>() / n as f64 / var
}

/// A long back-and-forth drive along a 20 m bed.
fn long_track() -> Track {
    let mut t = Track::default();
    t.pts.push((0.0, 0.0, 0.75));
    for k in 0..300 {
        let x = if k % 2 == 0 { 20.0 } else { 0.0 };
        t.go_to(x, 0.75, SPEED_MPS);
        t.wait(5.0);
    }
    t
}

#[test]
fn gauss_markov_fixes_have_the_configured_sigma_and_correlation_time() {
    let cfg = SimConfig {
        gnss: GnssNoise {
            model: GnssModel::GaussMarkov,
            sigma_m: 0.015,
            tau_s: 30.0,
        },
        ..SimConfig::default()
    };
    let track = long_track();
    // ~11,500 s of drive: ~190 correlation times per axis, so σ is known to ~5 %.
    assert!(track.end_time() > 10_000.0, "{}", track.end_time());
    let mut rng = Rng::new(42);
    let fx = fixes(
        &track,
        &cfg.layout,
        &cfg.origin,
        0,
        &cfg.gnss,
        1.7,
        &mut rng,
    );
    let err = fix_errors(&track, &fx, &cfg);
    for axis in 0..2 {
        let e: Vec<f64> = err.iter().map(|(e, _)| e[axis]).collect();
        let sd = (e.iter().map(|v| v * v).sum::<f64>() / e.len() as f64).sqrt();
        assert!((sd - 0.015).abs() < 0.0015, "axis {axis}: σ {sd}");
        // exp(−lag/τ): 0.1 s → 0.9967, 30 s → 0.368, 150 s → 0.0067.
        let r1 = autocorrelation(&e, 1);
        let r30 = autocorrelation(&e, 300);
        let r150 = autocorrelation(&e, 1500);
        assert!(r1 > 0.99, "axis {axis}: lag 0.1 s {r1}");
        assert!(
            (r30 - (-1f64).exp()).abs() < 0.1,
            "axis {axis}: lag 30 s {r30}"
        );
        assert!(r150.abs() < 0.12, "axis {axis}: lag 150 s {r150}");
    }
    let up: Vec<f64> = err.iter().map(|(e, _)| e[2]).collect();
    let sd_up = (up.iter().map(|v| v * v).sum::<f64>() / up.len() as f64).sqrt();
    assert!((sd_up - 0.03).abs() < 0.004, "vertical σ {sd_up}");
    // The covariance tells the truth: every fix reports σ = 1.5 cm, status RTK.
    assert!(err.iter().all(|(_, s)| (s - 0.015).abs() < 1e-12));
    assert!(fx.iter().all(|(_, f)| f.status == 2));

    // The demo's white noise: no correlation from one fix to the next.
    let white = SimConfig::default();
    let fx = fixes(
        &track,
        &white.layout,
        &white.origin,
        0,
        &white.gnss,
        1.7,
        &mut rng,
    );
    let e: Vec<f64> = fix_errors(&track, &fx, &white)
        .iter()
        .map(|(e, _)| e[0])
        .collect();
    assert!(autocorrelation(&e, 1).abs() < 0.05);
}

/// A drive over six plots with `drive`.
fn stop_and_go_drive(drive: DriveParams) -> (FieldLayout, Vec<PlotGeom>, Track, Vec<Capture>) {
    let layout = FieldLayout::default();
    let plots = layout.plots(6);
    let mut rng = Rng::new(7);
    let (track, caps) = plan_drive(
        &layout,
        &drive,
        1.7,
        &plots,
        &mut rng,
        &|r| 1 + r.below(3),
        1.0,
    );
    (layout, plots, track, caps)
}

#[test]
fn stop_and_go_frames_stand_still_within_the_offset_of_plot_centres() {
    let drive = DriveParams {
        accel_mps2: 0.3,
        settle_s: 2.0,
        linger_s: 0.5,
        frame_offset_max_m: 0.35,
        turn_run_out_m: 0.25,
    };
    let (layout, plots, track, caps) = stop_and_go_drive(drive);
    assert!(caps.len() >= 6);
    let mut off_max: f64 = 0.0;
    for c in &caps {
        let p = &plots[c.plot.expect("plot")];
        let pos = c.pose.position();
        let along = pos.x - p.centre_uv[0];
        off_max = off_max.max(along.abs());
        assert!(
            along.abs() <= 0.35 + 1e-9,
            "frame {along} m from the plot centre"
        );
        assert!((pos.y - layout.bed_centre_v(p.bed as i32)).abs() < 0.05);
        // Standing: the track does not move from 2 s before the capture to after it.
        let (a, b) = (track.at(c.t_s - 1.9), track.at(c.t_s + 0.3));
        let (x, y) = track.at(c.t_s);
        for q in [a, b] {
            assert!((q.0 - x).hypot(q.1 - y) < 1e-9, "moving at a capture");
        }
        assert!((x - pos.x).hypot(y - pos.y) < 1e-9);
    }
    assert!(off_max > 0.2, "offsets reach only {off_max} m");
    // Speed and acceleration stay within the robot's: ≤ 0.6 m/s, and along the rows
    // (the U-turns are driven at a constant 0.4 m/s) speed changes at 0.3 m/s², never
    // in a jump (an instant stop would read 0.6/0.05 = 12 m/s²).
    let dt = 0.05;
    let in_rows =
        |p: (f64, f64)| p.0 > layout.headland_m && p.0 < layout.headland_m + layout.row_length_m();
    let mut v_prev: Option<f64> = None;
    let mut t = 0.0;
    let mut accel_max: f64 = 0.0;
    while t + dt < track.end_time() {
        let (a, b) = (track.at(t), track.at(t + dt));
        let v = (b.0 - a.0).hypot(b.1 - a.1) / dt;
        assert!(v <= SPEED_MPS + 1e-6, "speed {v} at {t}");
        if in_rows(a) && in_rows(b) {
            if let Some(vp) = v_prev {
                accel_max = accel_max.max((v - vp).abs() / dt);
            }
            v_prev = Some(v);
        } else {
            v_prev = None;
        }
        t += dt;
    }
    assert!(
        (0.15..0.66).contains(&accel_max),
        "largest speed change {accel_max} m/s²"
    );
}

/// Path length of the track from `t` back to where it was `back_m` metres of path
/// earlier; returns that point.
fn point_back(track: &Track, t: f64, back_m: f64) -> (f64, f64) {
    let (mut s, mut tt) = (0.0, t);
    let mut q = track.at(t);
    while s < back_m && tt > 0.0 {
        tt -= 0.02;
        let p = track.at(tt);
        s += (p.0 - q.0).hypot(p.1 - q.1);
        q = p;
    }
    q
}

#[test]
fn short_headlands_put_the_turn_inside_the_heading_baseline_of_the_first_plot() {
    // The bag reader takes the arrival direction from up to 2 m of track before a stop.
    for (run_out, curved) in [(1.5, false), (0.25, true)] {
        let drive = DriveParams {
            turn_run_out_m: run_out,
            ..DriveParams::default()
        };
        let (layout, plots, track, caps) = stop_and_go_drive(drive);
        // The first capture in bed 1 (the return bed) comes right after the U-turn.
        let c = caps
            .iter()
            .find(|c| plots[c.plot.expect("plot")].bed == 1)
            .expect("bed 1");
        let q = point_back(&track, c.t_s, 2.0);
        let off = (q.1 - layout.bed_centre_v(1)).abs();
        if curved {
            assert!(
                off > 0.1,
                "run-out {run_out}: 2 m back only {off} m off the line"
            );
        } else {
            assert!(
                off < 0.05,
                "run-out {run_out}: 2 m back {off} m off the line"
            );
        }
    }
}

#[test]
fn blight_kinds_act_as_their_names_say() {
    let cfg = SimConfig {
        plots: 4,
        weeks: 12,
        blight_kinds: vec![
            BlightKind::Browning,
            BlightKind::Wilting,
            BlightKind::Defoliation,
        ],
        ..SimConfig::default()
    };
    let mut rng = Rng::fork(cfg.seed, &[0x5EA5]);
    let (world, plan) = build_world(&cfg, &mut rng);
    assert_eq!(plan.len(), 3);
    let weeks: Vec<usize> = plan.iter().map(|b| b.1).collect();
    assert!(weeks.windows(2).all(|w| w[0] < w[1]), "onsets {weeks:?}");
    let healthy = (0..4)
        .find(|p| plan.iter().all(|b| b.0 != *p))
        .expect("healthy");
    let week_date = |w: usize| cfg.first_week + Duration::days(7 * w as i64);
    let none = vec![false; world.sites.len()];
    let at = |w: usize| plot_truth(&world, &world.states(week_date(w), &none));
    for &(p, w, kind) in &plan {
        let (before, after) = (at(w - 1), at((w + 2).min(cfg.weeks - 1)));
        let (b, a) = (&before[p], &after[p]);
        let (hb, ha) = (&before[healthy], &after[healthy]);
        eprintln!(
            "{kind:?} week {w}: height {:.3} → {:.3} m (healthy {:.3} → {:.3}), cover {:.3} → \
             {:.3} (healthy {:.3} → {:.3}), dm {:.0} → {:.0} g (healthy {:.0} → {:.0})",
            b.canopy_height_m,
            a.canopy_height_m,
            hb.canopy_height_m,
            ha.canopy_height_m,
            b.canopy_cover,
            a.canopy_cover,
            hb.canopy_cover,
            ha.canopy_cover,
            b.dm_g,
            a.dm_g,
            hb.dm_g,
            ha.dm_g
        );
        // A healthy plot keeps its canopy height and cover over the same weeks.
        assert!(ha.canopy_height_m > 0.95 * hb.canopy_height_m);
        assert!(ha.canopy_cover > 0.97 * hb.canopy_cover);
        // Blight of every kind costs dry matter against the healthy plot.
        assert!(a.dm_g / b.dm_g < 0.9 * ha.dm_g / hb.dm_g, "{kind:?}: DM");
        match kind {
            BlightKind::Wilting => {
                assert!(
                    a.canopy_height_m < 0.8 * b.canopy_height_m,
                    "wilting height"
                );
            }
            BlightKind::Defoliation => {
                assert!(a.canopy_cover < b.canopy_cover - 0.2, "defoliation cover");
                assert!(
                    a.canopy_height_m > 0.9 * b.canopy_height_m,
                    "defoliation height"
                );
            }
            BlightKind::Browning => {
                assert!(
                    a.canopy_height_m > 0.9 * b.canopy_height_m,
                    "browning height"
                );
                assert!(a.blight > 0.5);
            }
        }
    }
}

#[test]
fn the_camera_height_sets_the_soil_depth_and_the_gnss_altitude() {
    for h in [1.1, 2.0] {
        let cfg = SimConfig {
            plots: 1,
            camera_height_m: h,
            ..SimConfig::default()
        };
        let mut rng = Rng::fork(cfg.seed, &[0x5EA5]);
        let (world, _) = build_world(&cfg, &mut rng);
        let (track, caps) = plan_drive(
            &cfg.layout,
            &cfg.drive,
            h,
            &world.plots,
            &mut rng,
            &|_| 1,
            1.0,
        );
        let none = vec![false; world.sites.len()];
        let bare = world.states(cfg.reference_date, &none);
        let f = world.render_capture(&bare, &caps[0], 0);
        let valid = f.depth.metres.iter().filter(|z| z.is_finite()).count();
        assert!(valid > 300_000, "{valid} valid");
        let med = finite_median(f.depth.metres.iter().map(|&z| f64::from(z))).expect("depth");
        // Ridges stand ±8 cm around the mean soil the height is measured from.
        assert!((med - h).abs() < 0.03, "camera {h} m: soil median {med} m");
        let t = world.frame_truth(&caps[0], 0);
        assert!((t.up_m - h).abs() < 0.06, "truth up {}", t.up_m);
        let fx = fixes(&track, &cfg.layout, &cfg.origin, 0, &cfg.gnss, h, &mut rng);
        let mean_up = fx
            .iter()
            .map(|(_, f)| cfg.origin.to_enu(f.lat_deg, f.lon_deg, f.alt_m)[2])
            .sum::<f64>()
            / fx.len() as f64;
        assert!((mean_up - h).abs() < 0.01, "GNSS up {mean_up}");
    }
}

#[test]
fn samples_on_sampling_plots_cut_one_or_two_adjacent_plants_there_only() {
    let cfg = SimConfig {
        plots: 3,
        weeks: 12,
        samples_per_date: 3,
        sampling: SamplingParams {
            sampling_plots: 4,
            dates: 4,
            ..SamplingParams::default()
        },
        ..SimConfig::default()
    };
    let mut rng = Rng::fork(cfg.seed, &[0x5EA5]);
    let (world, blight) = build_world(&cfg, &mut rng);
    assert_eq!(world.plots.len(), 7);
    let blighted: Vec<usize> = blight.iter().map(|b| b.0).collect();
    assert!(blighted.iter().all(|&p| p < 3));
    let week_date = |w: usize| cfg.first_week + Duration::days(7 * w as i64);
    let dates = sampling_dates(&cfg, &week_date);
    assert_eq!(dates.len(), 4);
    assert!(
        dates.windows(2).all(|d| (d[1] - d[0]).num_days() >= 14),
        "{dates:?}"
    );
    let plan = plan_samples(&world, &blighted, &dates, &mut rng);
    assert_eq!(plan.len(), 12);
    let mut twos = 0;
    for s in &plan {
        assert!(s.plot >= 3, "{} cut in a monitored plot", s.id);
        assert!(world.plot_name(s.plot).starts_with('X'));
        assert!((1..=2).contains(&s.plants.len()));
        for &i in &s.plants {
            assert_eq!(world.sites[i].plot, Some(s.plot));
        }
        if let [a, b] = s.plants[..] {
            twos += 1;
            let (a, b) = (world.sites[a], world.sites[b]);
            assert_eq!(a.v, b.v, "same row");
            assert!(((a.u - b.u).abs() - cfg.layout.plant_spacing_m).abs() < 1e-9);
        }
    }
    assert!(twos > 0 && twos < plan.len(), "{twos} two-plant samples");
    // No drive stops at a sampling plot.
    let monitored = world.plots[..3].to_vec();
    let (_, caps) = plan_drive(
        &cfg.layout,
        &cfg.drive,
        1.7,
        &monitored,
        &mut rng,
        &|r| 1 + r.below(2),
        1.0,
    );
    assert!(caps.iter().all(|c| c.plot.is_some_and(|p| p < 3)));
    // The sheet without the plants column is what the sample reader accepts.
    let truths: Vec<SampleTruth> = plan
        .iter()
        .map(|s| SampleTruth {
            sample_id: s.id.clone(),
            plot_id: world.plot_name(s.plot),
            date: s.date.to_string(),
            split: s.split.to_string(),
            moving: s.moving,
            plants_removed: s.plants.len(),
            removed_dm_g: 60.0,
            removed_fresh_g: 500.0,
            removed_volume_l: 1.0,
            removed_volume_in_view_l: Some(1.0),
            before_scan: format!("samples/bags/{}_before.mcap", s.id),
            after_scan: format!("samples/bags/{}_after.mcap", s.id),
            before: world.frame_truth(&caps[0], 0),
            after: world.frame_truth(&caps[0], 0),
        })
        .collect();
    let sheet = samples_sheet(&truths, false);
    assert!(sheet.starts_with(
        "sample_id,plot_id,date,fresh_weight_g,dry_weight_g,before_scan,after_scan,split\n"
    ));
    let rows = crate::calibration::samples::parse(&sheet, Path::new("/s"))
        .unwrap_or_else(|e| panic!("{e:?}"));
    assert_eq!(rows.len(), 12);
    assert!(
        rows.iter()
            .all(|r| r.plants == 1 && r.plot_id.starts_with('X'))
    );
    let with = crate::calibration::samples::parse(&samples_sheet(&truths, true), Path::new("/s"))
        .unwrap_or_else(|e| panic!("{e:?}"));
    assert_eq!(
        with.iter().map(|r| r.plants as usize).collect::<Vec<_>>(),
        plan.iter().map(|s| s.plants.len()).collect::<Vec<_>>()
    );
}
