//! Destructive samples: the sampling dates, which plants are cut when, and each sample's
//! before and after bags with its truth.

use std::path::Path;

use chrono::{Duration, NaiveDate};

use super::config::SimConfig;
use super::drive::{Capture, SPEED_MPS, Track, drive_start_ns, stop_pose};
use super::files::write_bag;
use super::gnss::fixes;
use super::world::World;
use crate::Result;
use crate::sim::TRUTH_CLOSING_M;
use crate::sim::render::{CameraPose, Scene, ortho_top};
use crate::sim::rng::Rng;
use crate::sim::truth::SampleTruth;

/// The sampling dates (see [`SamplingParams::dates`]).
pub(super) fn sampling_dates(
    cfg: &SimConfig,
    week_date: &dyn Fn(usize) -> NaiveDate,
) -> Vec<NaiveDate> {
    let last = cfg.weeks.saturating_sub(1);
    let k = cfg.sampling.dates;
    if k == 2 {
        let w = ((0.7 * cfg.weeks as f64).round() as usize).min(last);
        return vec![
            week_date(w) + Duration::days(1),
            week_date(w) + Duration::days(6),
        ];
    }
    let mut out: Vec<NaiveDate> = Vec::with_capacity(k);
    for i in 0..k {
        let f = if k > 1 {
            0.3 + 0.6 * i as f64 / (k - 1) as f64
        } else {
            0.7
        };
        let mut d =
            week_date(((f * cfg.weeks as f64).round() as usize).min(last)) + Duration::days(1);
        // A short season has fewer weeks than dates: two days apart at least.
        if let Some(&prev) = out.last()
            && d < prev + Duration::days(2)
        {
            d = prev + Duration::days(2);
        }
        out.push(d);
    }
    out
}

/// A planned destructive sample.
#[derive(Debug, Clone)]
pub(super) struct SamplePlan {
    pub(super) id: String,
    pub(super) plot: usize,
    pub(super) date: NaiveDate,
    pub(super) moving: bool,
    pub(super) split: &'static str,
    /// Indices into `World::sites`, adjacent in one row.
    pub(super) plants: Vec<usize>,
    pub(super) rng_seed: u64,
}

pub(super) fn plan_samples(
    world: &World,
    blighted: &[usize],
    dates: &[NaiveDate],
    rng: &mut Rng,
) -> Vec<SamplePlan> {
    let cfg = world.cfg;
    // Dedicated sampling plots if there are any; otherwise healthy monitored plots first (a
    // blighted plot is kept intact for its series). Round robin.
    let mut pool: Vec<usize> = if world.plots.len() > world.monitored {
        (world.monitored..world.plots.len()).collect()
    } else {
        (0..cfg.plots).filter(|p| !blighted.contains(p)).collect()
    };
    if pool.is_empty() {
        pool = (0..cfg.plots).collect();
    }
    let mut taken = vec![false; world.sites.len()];
    let mut out = Vec::new();
    let mut next = rng.below(pool.len());
    for (di, &date) in dates.iter().enumerate() {
        for _ in 0..cfg.samples_per_date {
            // Find a plot with a free plant, starting at the round-robin position.
            let mut chosen = None;
            for k in 0..pool.len() {
                let p = pool[(next + k) % pool.len()];
                let free: Vec<usize> = world
                    .sites
                    .iter()
                    .enumerate()
                    .filter(|(i, s)| s.plot == Some(p) && !taken[*i])
                    .map(|(i, _)| i)
                    .collect();
                if !free.is_empty() {
                    next = (next + k + 1) % pool.len();
                    chosen = Some((p, free));
                    break;
                }
            }
            let Some((p, free)) = chosen else { break };
            let first = free[rng.below(free.len())];
            let mut plants = vec![first];
            if rng.unit() < 0.5 {
                // A second plant next to it in the same row, if still standing.
                let s = world.sites[first];
                if let Some(j) = free.iter().copied().find(|&j| {
                    let o = world.sites[j];
                    o.v == s.v && ((o.u - s.u).abs() - cfg.layout.plant_spacing_m).abs() < 1e-6
                }) {
                    plants.push(j);
                }
            }
            for &i in &plants {
                taken[i] = true;
            }
            out.push(SamplePlan {
                id: format!("S{:02}", out.len() + 1),
                plot: p,
                date,
                moving: di % 2 == 1,
                split: if di % 2 == 0 { "train" } else { "test" },
                plants,
                rng_seed: rng.next_u64(),
            });
        }
    }
    out
}

/// Render and write a sample's before/after bags; return its truth and bytes written.
pub(super) fn render_sample(
    world: &World,
    s: &SamplePlan,
    gone: &[bool],
    dir: &Path,
) -> Result<(SampleTruth, u64)> {
    let cfg = world.cfg;
    let layout = &cfg.layout;
    let mut rng = Rng::new(s.rng_seed);
    let states = world.states(s.date, gone);
    let mut after_gone = gone.to_vec();
    for &i in &s.plants {
        after_gone[i] = true;
    }
    let after_states = world.states(s.date, &after_gone);
    let n = s.plants.len() as f64;
    let u_c = s.plants.iter().map(|&i| world.sites[i].u).sum::<f64>() / n;
    let v_c = world.sites[s.plants[0]].v;
    let bed = world.plots[s.plot].bed;
    let heading = if bed.is_multiple_of(2) {
        0.0
    } else {
        std::f64::consts::PI
    };
    let fwd = heading.cos();
    // Before bag: approach 2.5 m along the bed, stop over the plants, capture.
    let mut tb = Track::default();
    let (x0, y0) = (u_c + rng.gauss(0.0, 0.03), v_c + rng.gauss(0.0, 0.02));
    let accel = cfg.drive.accel_mps2;
    let cam_h = cfg.camera_height_m;
    tb.pts.push((0.0, x0 - 2.5 * fwd, y0));
    tb.drive_to(x0, y0, SPEED_MPS, accel);
    tb.wait(1.0);
    let (pose_b, roll_b, pitch_b) = stop_pose(&mut rng, x0, y0, heading, cam_h);
    let cap_b = Capture {
        t_s: tb.end_time(),
        plot: Some(s.plot),
        pose: pose_b,
        roll: roll_b,
        pitch: pitch_b,
        exposure: rng.uniform(0.85, 1.15) as f32,
        seed: rng.next_u64(),
    };
    tb.wait(1.5);
    // After bag: the robot stood while the plants were cut (moving date: it then moves on
    // tens of cm and stops again), captures, and drives off 2.5 m.
    let mut ta = Track::default();
    ta.pts.push((0.0, x0, y0));
    ta.wait(1.5);
    let (x1, y1, pose_a, roll_a, pitch_a) = if s.moving {
        let reach = match cfg.sampling.move_max_m {
            Some(m) => (0.3 * m, m),
            None if s.plants.len() > 1 => (0.12, 0.22),
            None => (0.15, 0.3),
        };
        let step = rng.uniform(reach.0, reach.1) * if rng.unit() < 0.5 { 1.0 } else { -1.0 };
        let (x1, y1) = (x0 + step, y0 + rng.gauss(0.0, 0.02));
        ta.drive_to(x1, y1, 0.3, accel);
        ta.wait(1.0);
        let (p, r, pi) = stop_pose(&mut rng, x1, y1, heading, cam_h);
        (x1, y1, p, r, pi)
    } else {
        let pc = pose_b.position();
        let p = CameraPose::looking_down(
            pc.x + rng.gauss(0.0, 0.001),
            pc.y + rng.gauss(0.0, 0.001),
            pc.z + rng.gauss(0.0, 0.0005),
            pose_b.heading() + rng.gauss(0.0, 0.0005),
            roll_b,
            pitch_b,
        );
        (x0, y0, p, roll_b, pitch_b)
    };
    let cap_a = Capture {
        t_s: ta.end_time(),
        plot: Some(s.plot),
        pose: pose_a,
        roll: roll_a,
        pitch: pitch_a,
        exposure: cap_b.exposure * (1.0 + rng.gauss(0.0, 0.03)) as f32,
        seed: rng.next_u64(),
    };
    ta.wait(1.0);
    ta.drive_to(x1 + 2.5 * fwd, y1, SPEED_MPS, accel);
    let t0b = drive_start_ns(s.date, &mut rng);
    let t0a = t0b + ((tb.end_time() + 90.0) * 1e9) as i64;
    let fb = world.render_capture(&states, &cap_b, t0b);
    let fa = world.render_capture(&after_states, &cap_a, t0a);
    let fixes_b = fixes(&tb, layout, &cfg.origin, t0b, &cfg.gnss, cam_h, &mut rng);
    let fixes_a = fixes(&ta, layout, &cfg.origin, t0a, &cfg.gnss, cam_h, &mut rng);
    let color = cfg.color_encoding.encoding();
    let name_b = format!("bags/{}_before.mcap", s.id);
    let name_a = format!("bags/{}_after.mcap", s.id);
    let bytes = write_bag(
        &dir.join(&name_b),
        std::slice::from_ref(&fb),
        &fixes_b,
        color,
    )? + write_bag(
        &dir.join(&name_a),
        std::slice::from_ref(&fa),
        &fixes_a,
        color,
    )?;
    // Truth: still scene, before minus after over the cut plants' footprint.
    let nominal_b = world.leaves_near(&states, u_c, v_c, 1.2, None);
    let nominal_a = world.leaves_near(&after_states, u_c, v_c, 1.2, None);
    let cut: Vec<u32> = s.plants.iter().map(|&i| world.sites[i].id).collect();
    let mut fp = [
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    ];
    for l in nominal_b.iter().filter(|l| cut.contains(&l.plant)) {
        fp = [
            fp[0].min(l.centre.x - l.a),
            fp[1].max(l.centre.x + l.a),
            fp[2].min(l.centre.y - l.a),
            fp[3].max(l.centre.y + l.a),
        ];
    }
    let (removed_volume_l, removed_volume_in_view_l) = if fp[0].is_finite() {
        let b = [fp[0] - 0.02, fp[1] + 0.02, fp[2] - 0.02, fp[3] + 0.02];
        let top = |leaves| {
            ortho_top(
                &Scene {
                    soil: &world.soil,
                    leaves,
                },
                b,
                crate::sim::TRUTH_CELL_M,
            )
            .closed(TRUTH_CLOSING_M)
        };
        let (tb, ta) = (top(nominal_b), top(nominal_a));
        let seen = [(&cap_b.pose, &world.k), (&cap_a.pose, &world.k)];
        (
            tb.difference_l(&ta),
            tb.difference_in_view_l(&ta, seen, crate::sim::render::Sensor::default().baseline_m),
        )
    } else {
        (0.0, 0.0)
    };
    let removed_dm_g: f64 = s.plants.iter().map(|&i| states[i].dm_g).sum();
    let removed_fresh_g: f64 = s
        .plants
        .iter()
        .map(|&i| states[i].dm_g / crate::sim::dry_matter_content(&mut rng))
        .sum();
    let truth = SampleTruth {
        sample_id: s.id.clone(),
        plot_id: world.plot_name(s.plot),
        date: s.date.to_string(),
        split: s.split.to_string(),
        moving: s.moving,
        plants_removed: s.plants.len(),
        removed_dm_g,
        removed_fresh_g,
        removed_volume_l,
        removed_volume_in_view_l: Some(removed_volume_in_view_l),
        before_scan: format!("samples/{name_b}"),
        after_scan: format!("samples/{name_a}"),
        before: world.frame_truth(&cap_b, t0b),
        after: world.frame_truth(&cap_a, t0a),
    };
    Ok((truth, bytes))
}
