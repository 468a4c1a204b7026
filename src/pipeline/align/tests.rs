use super::coarse::{FixedRaster, Search, coarse_shift, lookup_costs};
use super::*;

#[test]
fn kabsch_recovers_an_exact_transform() {
    let a: Vec<[f64; 3]> = (0..50)
        .map(|i| {
            let t = i as f64;
            [t.sin(), (1.3 * t).cos(), 0.1 * t]
        })
        .collect();
    let truth = Isometry3::new(
        Vector3::new(0.03, -0.02, 0.01),
        Vector3::new(0.01, -0.02, 0.026),
    );
    let b: Vec<[f64; 3]> = a
        .iter()
        .map(|p| {
            let q = truth * nalgebra::Point3::from(*p);
            [q.x, q.y, q.z]
        })
        .collect();
    let got = kabsch(&a, &b).unwrap();
    assert!((got.translation.vector - truth.translation.vector).norm() < 1e-12);
    assert!(got.rotation.angle_to(&truth.rotation) < 1e-12);
}

#[test]
fn voxel_average_takes_centroids_per_cell() {
    let c = Cloud {
        xyz: vec![
            [0.001, 0.001, 0.001],
            [0.003, 0.005, 0.001],
            [0.1, 0.1, 0.1],
        ],
        rgb: vec![[0; 3]; 3],
        exgr: vec![0.5, -0.5, -0.5],
    };
    let v = voxel_average(&c, AlignMask::All, 0.027);
    assert_eq!(v.len(), 2);
    assert!((v[0][0] - 0.002).abs() < 1e-15 && (v[0][1] - 0.003).abs() < 1e-15);
    // Soil: the point beside the plant point is left out (within 3 cm of it).
    assert_eq!(
        voxel_average(&c, AlignMask::SoilOnly, 0.027),
        vec![[0.1, 0.1, 0.1]]
    );
    let centre = AlignMask::ExcludeCentre { radius_m: 0.05 };
    assert_eq!(voxel_average(&c, centre, 0.027), vec![[0.1, 0.1, 0.1]]);
}

#[test]
fn coarse_search_on_dense_rasters_equals_cell_lookups() {
    let mut rng = crate::pipeline::rng::SplitMix64::new(3);
    let bumpy = |rng: &mut crate::pipeline::rng::SplitMix64, n: usize, off: f64| {
        (0..n)
            .map(|_| {
                let (x, y) = (1.2 * rng.unit() - 0.6, 0.8 * rng.unit() - 0.4);
                let z = 0.05 * (8.0 * (x + off)).sin() * (5.0 * y).cos() + 0.01 * rng.unit();
                [x, y, z]
            })
            .collect::<Vec<_>>()
    };
    let p = AlignParams {
        coarse_search_m: 0.3,
        ..Default::default()
    };
    let coarse_shift_by_lookup =
        |mv: &[[f64; 3]], fixed: Option<&FixedRaster>, m: &nalgebra::Matrix4<f64>| {
            Search::new(mv, fixed, m, &p).and_then(|s| s.best(&lookup_costs(&s)))
        };
    for case in 0..5 {
        let fx = bumpy(&mut rng, 3000, 0.0);
        let mut mv = bumpy(&mut rng, 2000 + 500 * case, 0.05 * case as f64);
        if case == 4 {
            // Far stereo outliers: a moving raster spanning 83 m × 62 m (~7 million cells),
            // of which the search can only ever use the cells near the fixed one.
            mv.extend([[80.0, 0.0, -15.0], [0.0, -60.0, -12.0], [-3.0, 2.5, -1.0]]);
        }
        let raster = FixedRaster::new(&fx, p.voxel_m);
        let m = Isometry3::translation(0.01 * case as f64, -0.02, 0.0).to_homogeneous();
        let dense = coarse_shift(&mv, raster.as_ref(), &m, &p);
        let cells = coarse_shift_by_lookup(&mv, raster.as_ref(), &m);
        assert!(dense.is_some());
        assert_eq!(dense, cells, "case {case}");
    }
    // Moving cells all out of the fixed raster's reach: no search, on either path.
    let fx = bumpy(&mut rng, 3000, 0.0);
    let raster = FixedRaster::new(&fx, p.voxel_m);
    let away = Isometry3::translation(5.0, 0.0, 0.0).to_homogeneous();
    let mv = bumpy(&mut rng, 2000, 0.0);
    assert_eq!(coarse_shift(&mv, raster.as_ref(), &away, &p), None);
    assert_eq!(coarse_shift_by_lookup(&mv, raster.as_ref(), &away), None);
}

/// Ridged soil (ridges along y, 0.75 m apart, 14 cm high) on a 1 cm grid, with clods.
fn ridged_soil() -> Cloud {
    let mut rng = crate::pipeline::rng::SplitMix64::new(11);
    let mut xyz = Vec::new();
    for i in 0..200 {
        for j in 0..140 {
            let (x, y) = (-1.0 + 0.01 * i as f64, -0.7 + 0.01 * j as f64);
            let z = 0.07 * (std::f64::consts::TAU * x / 0.75).cos() + 0.004 * rng.unit();
            xyz.push([x, y, z]);
        }
    }
    let n = xyz.len();
    Cloud {
        xyz,
        rgb: vec![[120, 90, 60]; n],
        exgr: vec![-0.3; n],
    }
}

/// The ridged soil as a scan whose levelling is `deg` off in roll about a camera 1.7 m over
/// the origin, and the true transform back onto the soil.
fn rolled_about_camera(fixed: &Cloud, deg: f64) -> (Cloud, Isometry3<f64>) {
    let cam = Vector3::new(0.0, 0.0, 1.7);
    let r = nalgebra::UnitQuaternion::from_euler_angles(deg.to_radians(), 0.0, 0.0);
    let truth = Isometry3::from_parts(nalgebra::Translation3::from(cam - r * cam), r);
    let mut moving = fixed.clone();
    moving.transform(&truth.inverse());
    (moving, truth)
}

/// [`align`] from the identity, every point taking part.
fn align_all(moving: &Cloud, fixed: &Cloud, prior: &crate::pipeline::PosePrior) -> IcpReport {
    let p = AlignParams::default();
    align(
        moving,
        fixed,
        &Isometry3::identity(),
        prior,
        AlignMask::All,
        &p,
    )
    .unwrap()
}

#[test]
fn a_gnss_prior_holds_the_camera_so_a_wrong_tilt_moves_the_ground_under_it() {
    use crate::pipeline::observe::{PosePrior, Source};
    let fixed = ridged_soil();
    // The scan's ground plane was 2° off in roll: the truth turns it about the camera, 1.7 m
    // over the origin, which the GNSS placed right (init = identity). Along the ridges (y)
    // only the GNSS sees the shift; the ground's foot moves 1.7 m × sin 2° = 59 mm there.
    let (moving, truth) = rolled_about_camera(&fixed, 2.0);
    let gnss = PosePrior::levelled().with_xy(0.02, Source::Gnss);
    let run = |pivot: [f64; 3]| {
        let prior = PosePrior {
            pivot_m: pivot,
            ..gnss
        };
        let got = align_all(&moving, &fixed, &prior).isometry();
        let foot = (got.translation.vector - truth.translation.vector).norm();
        let tilt = got.rotation.angle_to(&truth.rotation).to_degrees();
        (foot, tilt)
    };
    let (foot, tilt) = run([0.0, 0.0, 1.7]);
    assert!(
        foot < 0.005 && tilt < 0.1,
        "camera pivot: {foot} m, {tilt}°"
    );
    // Pinning the ground instead keeps the foot where the wrong plane put it.
    let (foot, tilt) = run([0.0; 3]);
    assert!(foot > 0.04 && tilt < 0.1, "ground pivot: {foot} m, {tilt}°");
}

#[test]
fn a_tilt_far_beyond_the_mounts_repeatability_is_overruled_and_a_near_one_fitted() {
    use crate::pipeline::observe::{PosePrior, Source};
    let fixed = ridged_soil();
    let prior = PosePrior {
        pivot_m: [0.0, 0.0, 1.7],
        ..PosePrior::levelled().with_xy(0.02, Source::Gnss)
    }
    .with_mount_tilt();
    // The soil says the levelling is `deg` off in roll (about the camera).
    let run = |deg: f64| align_all(&rolled_about_camera(&fixed, deg).0, &fixed, &prior);
    // 2° is two of the mount's σ: the geometry's, fitted.
    let near = run(2.0);
    let roll = near.isometry().rotation.euler_angles().0.to_degrees();
    assert!((roll - 2.0).abs() < 0.1, "{roll}");
    assert!(near.observability.unwrap().overruled.is_empty());
    // 5° is five: the levelling is kept and the roll named as overruled.
    let far = run(5.0);
    let roll = far.isometry().rotation.euler_angles().0.to_degrees();
    assert!(roll.abs() < 0.1, "{roll}");
    assert_eq!(
        far.observability.unwrap().overruled,
        vec!["roll".to_string()]
    );
}

#[test]
fn with_no_soil_in_view_the_prior_alone_places_the_pair_and_says_which_axes_it_fixed() {
    let soil = ridged_soil();
    // Two points of soil left in the moving frame: no geometry to fit.
    let few = Cloud {
        xyz: vec![[0.0, 0.0, 0.0], [0.5, 0.5, 0.0]],
        rgb: vec![[120, 90, 60]; 2],
        exgr: vec![-0.3; 2],
    };
    let p = AlignParams::default();
    let init = Isometry3::translation(0.03, -0.02, 0.0);
    let gnss = PosePrior::levelled()
        .with_xy(0.02, observe::Source::Gnss)
        .with_yaw(0.01, observe::Source::Gnss);
    let r = align(&few, &soil, &init, &gnss, AlignMask::All, &p).unwrap();
    assert_eq!(r.isometry(), init, "the prior's centre, as it is");
    assert!(!r.converged && r.fitness.is_nan());
    let o = r.observability.expect("observability");
    assert!(o.is_constrained(), "{}", o.summary());
    assert_eq!(o.axes[0].source, observe::Source::Gnss);
    assert!(o.axes.iter().all(|a| a.sigma_geometry.is_infinite()));
    assert!((o.axes[1].sigma - 0.02).abs() < 1e-12);
    // Without a horizontal prior nothing fixes x and y: unconstrained, named.
    let r = align(
        &few,
        &soil,
        &init,
        &PosePrior::levelled(),
        AlignMask::All,
        &p,
    )
    .unwrap();
    let o = r.observability.unwrap();
    assert!(
        o.unconstrained.contains(&"x".to_string()),
        "{:?}",
        o.unconstrained
    );
    // The report's ICP without a prior refuses, as before.
    assert!(align(&few, &soil, &init, &PosePrior::none(), AlignMask::All, &p).is_err());
}

#[test]
fn geometry_far_from_a_tight_prior_is_overruled_once_per_axis_and_the_solve_ends() {
    // Ridged soil seen 6 cm off across the ridges, against a prior that claims 1 mm and
    // 0.05°: geometry pulls x well beyond 3 σ, so x is held; the held solves end.
    let soil = ridged_soil();
    let mut moving = soil.clone();
    moving.transform(&Isometry3::translation(0.06, 0.0, 0.0));
    let tight = PosePrior::levelled()
        .with_xy(0.001, observe::Source::Gnss)
        .with_yaw(0.05f64.to_radians(), observe::Source::Gnss)
        .with_mount_tilt();
    let r = align_all(&moving, &soil, &tight);
    let o = r.observability.clone().expect("observability");
    assert!(o.overruled.contains(&"x".to_string()), "{:?}", o.overruled);
    let mut names = o.overruled.clone();
    names.sort();
    names.dedup();
    assert_eq!(names.len(), o.overruled.len(), "an axis is held once");
    // Held at the prior's centre: x stays where the prior put it.
    assert!(
        r.isometry().translation.x.abs() < 0.002,
        "{:?}",
        r.isometry()
    );
}
