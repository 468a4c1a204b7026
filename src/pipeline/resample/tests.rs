use super::*;

pub(crate) fn cloud(pts: &[[f64; 3]]) -> Cloud {
    Cloud {
        xyz: pts.to_vec(),
        rgb: (0..pts.len()).map(|i| [i as u8, 0, 0]).collect(),
        exgr: vec![0.0; pts.len()],
    }
}

#[test]
fn snapping_follows_eq_7_to_9_with_cell_centres() {
    let c = cloud(&[[0.0014, -0.0016, 0.0046], [0.0029, 0.0, -0.0015]]);
    let g = resample(
        &c,
        None,
        &ResampleParams {
            columns: ColumnRule::Every,
            ..Default::default()
        },
    );
    // 0.0014 → cell 0 (|p| < δ/2), −0.0016 → −1, 0.0046 → 2 (0.0045 is the boundary).
    assert_eq!(g.keys[0], [0, -1, 2]);
    // 0.0029 → 1; −0.0015 is on the boundary of cells −1 and 0: floor puts it in −1... but
    // (−0.0015 + 0.0015)/δ = 0 exactly, so cell 0.
    assert_eq!(g.keys[1], [1, 0, 0]);
    assert!((g.xyz(0)[2] - 0.006).abs() < 1e-15);
}

#[test]
fn highest_point_per_column_wins_and_every_keeps_all() {
    let pts = [
        [0.0, 0.0, 0.010],
        [0.0005, 0.0, 0.020],
        [0.0007, 0.0005, 0.015],
        [0.01, 0.0, 0.0],
    ];
    let no_fill = ResampleParams {
        fill_gap_cells: 0,
        ..Default::default()
    };
    let hi = resample(&cloud(&pts), None, &no_fill);
    assert_eq!(hi.len(), 2);
    assert_eq!(hi.rgb[0], [1, 0, 0], "the 20 mm point is the column's top");
    let every = resample(
        &cloud(&pts),
        None,
        &ResampleParams {
            columns: ColumnRule::Every,
            ..Default::default()
        },
    );
    assert_eq!(every.len(), 4);
}

#[test]
fn gaps_of_two_columns_are_interpolated_wider_ones_and_the_outline_are_not() {
    let d = 0.003;
    // Row y = 0: columns 0, 3 (gap 2 → filled), 7 (gap 3 → not).
    let pts = [
        [0.0, 0.0, 0.0],
        [3.0 * d, 0.0, 9.0 * d],
        [7.0 * d, 0.0, 0.0],
    ];
    let two = ResampleParams {
        fill_gap_cells: 2,
        ..Default::default()
    };
    let g = resample(&cloud(&pts), None, &two);
    assert_eq!(g.filled, 2);
    assert_eq!(g.len(), 5);
    assert!(
        g.keys.contains(&[1, 0, 3]) && g.keys.contains(&[2, 0, 6]),
        "{:?}",
        g.keys
    );
    assert!(!g.keys.iter().any(|k| k[0] > 3 && k[0] < 7));
    let off = ResampleParams {
        fill_gap_cells: 0,
        ..Default::default()
    };
    assert_eq!(resample(&cloud(&pts), None, &off).len(), 3);
}

/// A box top 0.3 m high ending `r` = 0.3 m from the nadir of a camera 1.1 m up with a
/// 0.21 m baseline, then `gap` empty columns, then soil: the columns filled by the
/// shadow rule, with the other view's camera `parallax_m` away.
fn filled_behind_a_box(gap: usize, parallax_m: f64) -> usize {
    let d = 0.003;
    let mut pts: Vec<[f64; 3]> = (0..=100).map(|i| [i as f64 * d, 0.0, 0.3]).collect();
    let soil = 101 + gap;
    pts.extend((soil..soil + 50).map(|i| [i as f64 * d, 0.0, 0.0]));
    let c = cloud(&pts);
    let k = key_cloud(&c, None, d).unwrap();
    let eye = Eye {
        centre: [0.0, 0.0, 1.1],
        baseline_m: 0.21,
        parallax_m,
    };
    let g = column_grid(&c, &k, None, &ResampleParams::default(), Some(eye)).unwrap();
    assert_eq!(g.len(), pts.len() + g.filled());
    g.filled()
}

#[test]
fn a_shadow_as_wide_as_the_rays_leave_is_bridged_and_no_wider() {
    // The ray over the box's edge (x = 0.3 m, 0.8 m below the camera) reaches the soil
    // 0.3·(0.3 + 0.21)/0.8 = 0.191 m further on (63.75 columns).
    assert_eq!(filled_behind_a_box(63, 0.0), 63);
    assert_eq!(filled_behind_a_box(64, 0.0), 0);
    assert_eq!(filled_behind_a_box(6, 0.0), 6, "the flat rule still holds");
    // Another view 0.2 m away sees the shadow's outline 0.3·0.2/0.8 = 75 mm further on,
    // more than the flat rule's 18 mm: the views would differ over the shadow.
    assert_eq!(filled_behind_a_box(63, 0.2), 0);
    // 45 mm away the outline moves 16.9 mm, within the flat rule's run.
    assert_eq!(filled_behind_a_box(63, 0.045), 63);
    // Without an eye, only the flat rule.
    let off = ResampleParams {
        fill_shadows: false,
        ..Default::default()
    };
    let d = 0.003;
    let pts: Vec<[f64; 3]> = [[0.0, 0.0, 0.3], [20.0 * d, 0.0, 0.0]].to_vec();
    let c = cloud(&pts);
    let k = key_cloud(&c, None, d).unwrap();
    let eye = Some(Eye {
        centre: [0.0, 0.0, 1.1],
        baseline_m: 0.21,
        parallax_m: 0.0,
    });
    assert_eq!(column_grid(&c, &k, None, &off, eye).unwrap().filled(), 0);
    let on = column_grid(&c, &k, None, &ResampleParams::default(), eye).unwrap();
    assert_eq!(on.filled(), 19);
}

#[test]
fn limits_discard_points_outside_the_other_cloud() {
    let pts = [[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0]];
    let g = resample(
        &cloud(&pts),
        Some([0, 0, 10, 100]),
        &ResampleParams::default(),
    );
    assert_eq!(g.len(), 2);
}

#[test]
fn keys_stay_exact_far_from_the_origin() {
    // ENU coordinates thousands of kilometres out: 64-bit keys, exact neighbours.
    let far = 4.0e6;
    let pts = [
        [far, -far, 0.0],
        [far + 0.003, -far, 0.0],
        [far, -far + 0.003, 0.003],
    ];
    let g = resample(&cloud(&pts), None, &ResampleParams::default());
    assert_eq!(
        g.len(),
        3,
        "three distinct columns, the sparse index handles the extent"
    );
    let k0 = (far / 0.003).round() as i64;
    assert!(g.keys.contains(&[k0, -k0, 0]));
    assert!(g.keys.contains(&[k0 + 1, -k0, 0]));
    assert!(g.keys.contains(&[k0, -k0 + 1, 1]));
    // And a cloud spanning a huge extent falls back to the sparse index.
    let wide = resample(
        &cloud(&[[0.0, 0.0, 0.0], [1.0e5, 1.0e5, 0.0]]),
        None,
        &ResampleParams::default(),
    );
    assert_eq!(wide.len(), 2);
}

/// A bumpy, holey random patch: columns with several points, ties, gaps of every width.
pub(crate) fn random_patch(seed: u64, n: usize) -> Cloud {
    let mut r = crate::pipeline::rng::SplitMix64::new(seed);
    let xyz: Vec<[f64; 3]> = (0..n)
        .map(|_| {
            let (x, y) = (0.3 * r.unit() - 0.1, 0.2 * r.unit() - 0.05);
            // Quantised heights: equal z keys within a column happen.
            let z = (0.05 * (20.0 * x).sin() + 0.01 * r.unit() * 3.0).max(0.0);
            [x, y, (z / 0.001).round() * 0.001]
        })
        .filter(|p| !(p[0] > 0.05 && p[0] < 0.07)) // a gap wider than any fill
        .collect();
    let rgb: Vec<[u8; 3]> = (0..xyz.len())
        .map(|i| [i as u8, (i >> 8) as u8, 7])
        .collect();
    let exgr = rgb
        .iter()
        .map(|&c| crate::pipeline::colour::exgr(c))
        .collect();
    Cloud { xyz, rgb, exgr }
}

#[test]
fn column_grid_equals_the_oracle_bit_for_bit() {
    let c = random_patch(5, 6000);
    let m = nalgebra::Isometry3::new(
        nalgebra::Vector3::new(0.004, -0.002, 0.001),
        nalgebra::Vector3::new(0.0, 0.0, 0.02),
    )
    .to_homogeneous();
    let eye = Eye {
        centre: [0.05, -0.02, 0.4],
        baseline_m: 0.21,
        parallax_m: 0.0,
    };
    for (fill_gap_cells, eye) in [
        (0, None),
        (2, None),
        (6, None),
        (2, Some(eye)),
        (6, Some(eye)),
    ] {
        let p = ResampleParams {
            fill_gap_cells,
            ..Default::default()
        };
        for (mm, limits) in [
            (None, None),
            (Some(&m), Some([-20, -10, 30, 12])),
            (Some(&m), Some([100, 100, 200, 200])),
        ] {
            let keys = grid_keys(&c, mm, p.delta_m);
            let want = super::oracle::resample_keys_dense(&c, &keys, limits, &p, eye);
            let k = key_cloud(&c, mm, p.delta_m).unwrap();
            assert_eq!(k.xy_bounds(), key_bounds(&keys));
            let got = column_grid(&c, &k, limits, &p, eye).unwrap();
            assert_eq!(got.len(), want.len());
            assert_eq!(got.filled(), want.filled);
            assert_eq!(
                got.to_grid_cloud(),
                want,
                "fill {fill_gap_cells}, {eye:?}, {limits:?}"
            );
        }
    }
    // The eye bridges what the flat rule leaves: the 20 mm gap, the sine's flanks.
    let p = ResampleParams::default();
    let k = key_cloud(&c, None, p.delta_m).unwrap();
    let (flat, shadows) = (
        column_grid(&c, &k, None, &p, None).unwrap().filled(),
        column_grid(&c, &k, None, &p, Some(eye)).unwrap().filled(),
    );
    assert!(shadows > flat + 100, "{shadows} against {flat}");
    // Every rule and absurd extents are not for the column arrays.
    let every = ResampleParams {
        columns: ColumnRule::Every,
        ..Default::default()
    };
    let k = key_cloud(&c, None, 0.003).unwrap();
    assert!(column_grid(&c, &k, None, &every, None).is_none());
    let far = cloud(&[[0.0, 0.0, 0.0], [1.0e7, 0.0, 0.0]]);
    assert!(
        key_cloud(&far, None, 0.003).is_none(),
        "beyond 32-bit offsets"
    );
}

#[test]
fn column_grid_sizes_on_the_points_inside_the_limits() {
    // A far outlier beyond the limits' y range: the cloud's bounds within the limits span
    // 20,034 × 78 cells (too many for a dense array of 6,000 points), the points inside
    // them only the patch's ~100 × 70.
    let mut c = random_patch(9, 6000);
    c.xyz.push([60.0, 0.3, 0.0]);
    c.rgb.push([1, 2, 3]);
    c.exgr.push(0.0);
    let limits = Some([-40, -20, 20_000, 60]);
    let p = ResampleParams::default();
    let keys = grid_keys(&c, None, p.delta_m);
    let k = key_cloud(&c, None, p.delta_m).unwrap();
    let got = column_grid(&c, &k, limits, &p, None).expect("dense on the kept points' bounds");
    let want = super::oracle::resample_keys_dense(&c, &keys, limits, &p, None);
    assert!(want.filled > 0);
    assert_eq!(got.to_grid_cloud(), want);
    // Kept far out, the outlier makes the extent too large: the hash index, one point per
    // column, no gap filling.
    assert!(column_grid(&c, &k, None, &p, None).is_none());
    let sparse = resample(&c, None, &p);
    assert_eq!(sparse.filled, 0);
    let unfilled = ResampleParams {
        fill_gap_cells: 0,
        ..p.clone()
    };
    let mut dense_unfilled = super::oracle::resample_keys_dense(&c, &keys, limits, &unfilled, None);
    dense_unfilled.keys.push(keys[keys.len() - 1]);
    let mut a = sparse.keys.clone();
    let mut b = dense_unfilled.keys;
    a.sort_unstable();
    b.sort_unstable();
    assert_eq!(a, b);
}
