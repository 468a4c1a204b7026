//! Whole-pipeline checks on analytic scenes rendered at full resolution (544 × 1024).

use nalgebra::{Isometry3, Translation3, UnitQuaternion};

use super::synthetic::*;
use super::*;

fn flat_pair(solid: Solid, noise: &Noise) -> (Frame, Frame) {
    let before = Scene {
        terrain: Terrain::FLAT,
        solids: vec![solid],
    };
    let after = Scene {
        terrain: Terrain::FLAT,
        solids: vec![],
    };
    let cam = Camera::s21();
    (
        render(&before, &cam, noise),
        render(
            &after,
            &cam,
            &Noise {
                seed: noise.seed + 1,
                ..*noise
            },
        ),
    )
}

fn rel(got: f64, want: f64) -> f64 {
    (got - want) / want
}

#[test]
fn removed_box_and_hemisphere_sum_of_columns_within_two_percent() {
    let b = Solid::Box {
        min: [-0.2, -0.15, 0.0],
        max: [0.2, 0.15, 0.15],
        rgb: GREEN,
    };
    let (before, after) = flat_pair(b, &Noise::NONE);
    let r = run_pair(&before, &after, &PipelineParams::default()).unwrap();
    let truth = b.volume_m3() * 1e3;
    let e = rel(r.volumes.sum_of_columns_l, truth);
    assert!(
        e.abs() < 0.02,
        "box: {} L vs {truth} L ({:+.2} %)",
        r.volumes.sum_of_columns_l,
        100.0 * e
    );

    let h = Solid::Dome {
        centre: [0.05, -0.03],
        z0: 0.0,
        r: 0.2,
        h: 0.2,
        rgb: GREEN,
    };
    let noise = Noise {
        depth_sigma_m: 0.001,
        missing: 0.0,
        seed: 3,
    };
    let (before, after) = flat_pair(h, &noise);
    let r = run_pair(&before, &after, &PipelineParams::default()).unwrap();
    let truth = h.volume_m3() * 1e3;
    let e = rel(r.volumes.sum_of_columns_l, truth);
    assert!(
        e.abs() < 0.02,
        "hemisphere: {} L vs {truth} L ({:+.2} %)",
        r.volumes.sum_of_columns_l,
        100.0 * e
    );
    // The convex hull of a convex solid is close too (its facets cut the curved surface).
    let e = rel(r.volumes.convex_hull_l, truth);
    assert!(
        e.abs() < 0.03,
        "hemisphere hull: {} L vs {truth} L",
        r.volumes.convex_hull_l
    );
}

#[test]
fn the_reports_literal_choices_lose_or_double_volume() {
    // The decisions documented in resample/subtract, measured: strict linking and no gap
    // filling lose volume on a tall dome; every point per column roughly doubles it.
    let d = Solid::Dome {
        centre: [0.05, -0.03],
        z0: 0.0,
        r: 0.25,
        h: 0.35,
        rgb: GREEN,
    };
    let (before, after) = flat_pair(d, &Noise::NONE);
    let truth = d.volume_m3() * 1e3;
    let ours = run_pair(&before, &after, &PipelineParams::default())
        .unwrap()
        .volumes;
    let mut lit = PipelineParams::default();
    lit.resample.fill_gap_cells = 0;
    lit.subtract.empty_column_fallback_m = 0.0;
    let literal = run_pair(&before, &after, &lit).unwrap().volumes;
    lit.resample.columns = ColumnRule::Every;
    let every = run_pair(&before, &after, &lit).unwrap().volumes;
    let (eo, el, ee) = (
        rel(ours.unsegmented_sum_of_columns_l, truth),
        rel(literal.unsegmented_sum_of_columns_l, truth),
        rel(every.unsegmented_sum_of_columns_l, truth),
    );
    eprintln!("dome {truth:.2} L: haulm {eo:+.3}, strict {el:+.3}, every point {ee:+.3}");
    assert!(eo.abs() < 0.03, "haulm default {eo:+.3}");
    assert!(el < -0.07, "strict rules lose the empty columns: {el:+.3}");
    // Every point per column over-counts the near canopy (net of the strict rules' losses).
    assert!(ee - el > 0.15, "every point per column: {ee:+.3}");
}

/// Camera → world of a rendered camera.
fn camera_pose(c: &Camera) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(c.x, c.y, c.height),
        UnitQuaternion::from_rotation_matrix(&c.rotation()),
    )
}

#[test]
fn icp_recovers_a_known_rigid_transform() {
    // Ridged soil seen twice with noise; the second camera 3 cm off and turned 1.5°.
    let scene = Scene {
        terrain: Terrain::RIDGED,
        solids: vec![],
    };
    let noise = Noise {
        depth_sigma_m: 0.003,
        missing: 0.02,
        seed: 11,
    };
    let cb = Camera::s21();
    let ca = Camera {
        x: 0.024,
        y: -0.018,
        yaw: 1.5f64.to_radians(),
        ..Camera::s21()
    };
    let fb = render(&scene, &cb, &noise);
    let fa = render(&scene, &ca, &Noise { seed: 12, ..noise });
    let p = PipelineParams::default();
    let (b, a) = (prepare(&fb, &p).unwrap(), prepare(&fa, &p).unwrap());
    // Truth: ground_b → camera_b → world → camera_a → ground_a.
    let truth = a.ground.isometry()
        * camera_pose(&ca).inverse()
        * camera_pose(&cb)
        * b.ground.isometry().inverse();
    let icp = align::align(
        &b.cloud,
        &a.cloud,
        &Isometry3::identity(),
        &crate::pipeline::PosePrior::none(),
        AlignMask::All,
        &p.align,
    )
    .unwrap();
    let err = icp.isometry().inverse() * truth;
    let angle = err.rotation.angle().to_degrees();
    // Displacement error over the footprint, not just at the origin.
    let worst = [
        [1.5, 0.8, 0.0],
        [-1.5, 0.8, 0.0],
        [1.5, -0.8, 0.0],
        [-1.5, -0.8, 0.0],
        [0.0, 0.0, 0.0],
    ]
    .iter()
    .map(|q| {
        let q = nalgebra::Point3::from(*q);
        (icp.isometry() * q - truth * q).norm()
    })
    .fold(0.0, f64::max);
    assert!(icp.converged, "{icp:?}");
    assert!(angle < 0.1, "rotation off by {angle}°");
    assert!(
        worst < 0.003,
        "translation off by up to {worst} m over the footprint"
    );
    assert!(icp.improved_over_init);
}

#[test]
fn icp_never_makes_a_perfect_start_worse() {
    let scene = Scene {
        terrain: Terrain::RIDGED,
        solids: vec![],
    };
    let f = render(
        &scene,
        &Camera::s21(),
        &Noise {
            depth_sigma_m: 0.003,
            missing: 0.0,
            seed: 2,
        },
    );
    let p = PipelineParams::default();
    let b = prepare(&f, &p).unwrap();
    let icp = align::align(
        &b.cloud,
        &b.cloud,
        &Isometry3::identity(),
        &crate::pipeline::PosePrior::none(),
        AlignMask::All,
        &p.align,
    )
    .unwrap();
    assert!(!icp.improved_over_init);
    assert_eq!(icp.transform, align::to_rows(&Isometry3::identity()));
    assert_eq!(icp.inlier_rmse_m, 0.0);
}

#[test]
fn moving_robot_is_bridged_by_the_coarse_search_and_results_are_thread_independent() {
    let noise = Noise {
        depth_sigma_m: 0.003,
        missing: 0.03,
        seed: 5,
    };
    let ca = Camera {
        y: 0.3,
        yaw: 1f64.to_radians(),
        ..Camera::s21()
    };
    let (b, a, truth) = plant_pair(&noise, &ca);
    let p = PipelineParams::default();
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let r1 = one.install(|| run_pair(&b, &a, &p)).unwrap();
    let two = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let r2 = two.install(|| run_pair(&b, &a, &p)).unwrap();
    assert_eq!(r1.change, r2.change, "bit-identical change cloud");
    assert_eq!(r1.volumes, r2.volumes);
    assert_eq!(r1.icp, r2.icp);
    // The after camera is 0.3 m further along +y: before points move by −0.3 m (no GNSS in
    // these frames: texture or the coarse search finds it, then ICP).
    let t = r1.icp.isometry().translation.vector;
    assert!(
        (t.y + 0.3).abs() < 0.01 && t.x.abs() < 0.01,
        "moved {t:?}; {:?}",
        r1.texture
    );
    let e = rel(r1.volumes.unsegmented_sum_of_columns_l, truth);
    assert!(
        e.abs() < 0.1,
        "moving pair unsegmented {} vs {truth} L",
        r1.volumes.unsegmented_sum_of_columns_l
    );
    let seg = rel(r1.volumes.sum_of_columns_l, truth);
    assert!(seg.abs() < 0.15, "moving pair segmented {seg:+.3}");
    // Without texture the height-raster coarse search bridges it too.
    let mut coarse = p.clone();
    coarse.texture.pairs = false;
    let r = run_pair(&b, &a, &coarse).unwrap();
    assert!(
        (r.icp.coarse_shift_m[1] + 0.3).abs() < 0.03,
        "coarse {:?}",
        r.icp.coarse_shift_m
    );
    assert!(rel(r.volumes.unsegmented_sum_of_columns_l, truth).abs() < 0.1);
    // Without either, ICP from the identity cannot bridge 30 cm: the change cloud is a
    // misregistered mess (segmented volume +50 %, hull ×5 on this scene).
    let mut lit = coarse.clone();
    lit.align.coarse = false;
    let r = run_pair(&b, &a, &lit).unwrap();
    assert!(
        rel(r.volumes.sum_of_columns_l, truth) > 0.3,
        "{:?}",
        r.volumes
    );
}

#[test]
fn levelling_does_not_change_the_volume_of_a_tilted_view() {
    let d = Solid::Dome {
        centre: [0.05, -0.03],
        z0: 0.0,
        r: 0.2,
        h: 0.15,
        rgb: GREEN,
    };
    let before = Scene {
        terrain: Terrain::FLAT,
        solids: vec![d],
    };
    let after = Scene {
        terrain: Terrain::FLAT,
        solids: vec![],
    };
    let cam = Camera {
        roll: 3f64.to_radians(),
        pitch: -2f64.to_radians(),
        ..Camera::s21()
    };
    let (fb, fa) = (
        render(&before, &cam, &Noise::NONE),
        render(&after, &cam, &Noise::NONE),
    );
    let lev = run_pair(&fb, &fa, &PipelineParams::default()).unwrap();
    let mut p = PipelineParams::default();
    p.ground.level = false;
    let flip = run_pair(&fb, &fa, &p).unwrap();
    let truth = d.volume_m3() * 1e3;
    assert!(
        (lev.ground_before.tilt_deg - 13f64.sqrt()).abs() < 0.05,
        "{}",
        lev.ground_before.tilt_deg
    );
    let (a, b) = (lev.volumes.sum_of_columns_l, flip.volumes.sum_of_columns_l);
    assert!(
        rel(a, truth).abs() < 0.02 && rel(b, truth).abs() < 0.03,
        "{a} {b} vs {truth}"
    );
}

#[test]
fn a_fixed_frame_indexed_once_gives_change_between_bit_for_bit() {
    // A season plot: bare ridged soil as the reference, two scans of a growing canopy from
    // shifted, GNSS-guessed viewpoints; soil-only ICP as the season runs it.
    let noise = Noise {
        depth_sigma_m: 0.003,
        missing: 0.03,
        seed: 21,
    };
    let reference = render(
        &Scene {
            terrain: Terrain::RIDGED,
            solids: vec![],
        },
        &Camera::s21(),
        &noise,
    );
    let p = PipelineParams::default();
    let rp = prepare(&reference, &p).unwrap();
    let fixed = FixedFrame::new(&rp, AlignMask::SoilOnly, &p);
    assert_eq!(fixed.mask(), AlignMask::SoilOnly);
    for (k, (x, y)) in [(0.03, -0.04), (-0.05, 0.06)].into_iter().enumerate() {
        let cam = Camera {
            x,
            y,
            yaw: 0.01,
            ..Camera::s21()
        };
        let scene = Scene {
            terrain: Terrain::RIDGED,
            solids: (0..3)
                .map(|i| Solid::Dome {
                    centre: [-0.4 + 0.4 * i as f64, 0.05],
                    z0: -0.02,
                    r: 0.12 + 0.05 * k as f64,
                    h: 0.25,
                    rgb: GREEN,
                })
                .collect(),
        };
        let scan = render(
            &scene,
            &cam,
            &Noise {
                seed: 30 + k as u64,
                ..noise
            },
        );
        let sp = prepare(&scan, &p).unwrap();
        let init = Isometry3::from_parts(
            Translation3::new(x + 0.01, y - 0.01, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.012),
        );
        let (c1, i1, d1) = change_between(&sp, &rp, &init, AlignMask::SoilOnly, &p).unwrap();
        let (c2, i2, d2) = change_against(&sp, &rp, &fixed, &init, &p).unwrap();
        assert!(c1.len() > 100_000, "{}", c1.len());
        assert_eq!(i1, i2);
        assert_eq!(d1.resampled, d2.resampled);
        assert_eq!(c1, c2);
        // With the texture first: the reference rastered once (the second scan reuses the
        // first one's raster) gives the same report and change cloud.
        let g = Guess {
            texture: true,
            ..Guess::at(init)
        };
        let (c3, i3, d3) = change_between_guided(&sp, &rp, &g, AlignMask::SoilOnly, &p).unwrap();
        let (c4, i4, d4) = change_against_guided(&sp, &rp, &fixed, &g, &p).unwrap();
        let tr = d3.texture.as_ref().expect("the texture ran");
        assert!(tr.overlap_cells > 1000, "{tr:?}");
        // Debug text: a refused peak's NaN fields compare unequal to themselves.
        assert_eq!(format!("{d3:?}"), format!("{d4:?}"));
        assert_eq!((i3, c3), (i4, c4));
    }
    // Built for another mask, the index is refused rather than misused.
    let centre = FixedFrame::new(&rp, AlignMask::All, &p);
    assert!(change_against(&rp, &rp, &centre, &Isometry3::identity(), &p).is_ok());
    let mut other = p.clone();
    other.align.voxel_m = 0.03;
    assert!(change_against(&rp, &rp, &centre, &Isometry3::identity(), &other).is_err());
}

#[test]
fn a_frame_levelled_on_another_frames_ground_lands_where_that_ground_puts_it() {
    // Two frames of the same ridged soil from the same mount: the second levelled on the
    // first's ground lies on its own ground to within the two fits' difference (a few mm on
    // a ridged field), and keeps every point it back-projected.
    let scene = Scene {
        terrain: Terrain::RIDGED,
        solids: vec![],
    };
    let noise = |seed| Noise {
        depth_sigma_m: 0.003,
        missing: 0.0,
        seed,
    };
    let (a, b) = (
        render(&scene, &Camera::s21(), &noise(5)),
        render(&scene, &Camera::s21(), &noise(6)),
    );
    let p = PipelineParams::default();
    let (pa, pb) = (prepare(&a, &p).unwrap(), prepare(&b, &p).unwrap());
    // A frame whose own fit succeeds keeps it.
    let (own, failed) = prepare_levelled_or_as(&b, None, &pa.ground, &p).unwrap();
    assert!(failed.is_none());
    assert_eq!(own, pb);
    // One whose fit fails (here: more band points demanded than it has) takes the fallback.
    let mut strict = p.clone();
    strict.ground.min_points = usize::MAX / 2;
    let (borrowed, failed) = prepare_levelled_or_as(&b, None, &pa.ground, &strict).unwrap();
    assert!(failed.is_some_and(|e| e.to_string().contains("ground:")));
    assert_eq!(borrowed.ground, pa.ground);
    assert_eq!(borrowed.cloud.xyz.len(), pb.cloud.xyz.len());
    let dz: Vec<f64> = borrowed
        .cloud
        .xyz
        .iter()
        .zip(&pb.cloud.xyz)
        .map(|(u, v)| (u[2] - v[2]).abs())
        .collect();
    let worst = dz.iter().copied().fold(0.0, f64::max);
    assert!(worst < 0.01, "heights differ by up to {worst} m");
}

#[test]
fn a_cut_box_half_hidden_by_a_neighbour_from_the_second_viewpoint() {
    // A 0.3 × 0.3 × 0.2 m box (18 L) is cut; a 0.5 m tall neighbour stands beside it in
    // both frames. The robot moved 0.45 m on, past the neighbour: from there the neighbour
    // hides the ground from y ≈ 0.096 m to its foot at 0.2 m, so the "after" view never
    // sees the box's ground between y = 0.096 and 0.15 m (18 % of its footprint).
    let cut = Solid::Box {
        min: [-0.15, -0.15, 0.0],
        max: [0.15, 0.15, 0.2],
        rgb: GREEN,
    };
    let neighbour = Solid::Box {
        min: [-0.2, 0.2, 0.0],
        max: [0.2, 0.35, 0.5],
        rgb: GREEN,
    };
    let noise = Noise {
        depth_sigma_m: 0.001,
        missing: 0.0,
        seed: 9,
    };
    let before = Scene {
        terrain: Terrain::FLAT,
        solids: vec![cut, neighbour],
    };
    let after = Scene {
        terrain: Terrain::FLAT,
        solids: vec![neighbour],
    };
    let ca = Camera {
        y: 0.45,
        ..Camera::s21()
    };
    let b = render(&before, &Camera::s21(), &noise);
    let a = render(&after, &ca, &Noise { seed: 10, ..noise });
    let truth = cut.volume_m3() * 1e3;
    let p = PipelineParams::default();
    let seen = run_pair(&b, &a, &p).unwrap();
    let t = seen.icp.isometry().translation.vector;
    assert!((t.y + 0.45).abs() < 0.01 && t.x.abs() < 0.01, "moved {t:?}");
    let e = rel(seen.volumes.unsegmented_sum_of_columns_l, truth);
    assert!(
        e.abs() < 0.05,
        "with what each view saw: {} vs {truth} L ({:+.1} %)",
        seen.volumes.unsegmented_sum_of_columns_l,
        100.0 * e
    );
    // Column against column, the hidden ground is simply missing: the same registration,
    // a tenth or more of the box lost.
    let mut blind = p.clone();
    blind.subtract.visibility = false;
    let r = run_pair(&b, &a, &blind).unwrap();
    assert_eq!(r.icp, seen.icp);
    let e0 = rel(r.volumes.unsegmented_sum_of_columns_l, truth);
    assert!(
        e0 < -0.08,
        "without the visibility tests {:+.1} %",
        100.0 * e0
    );
}
