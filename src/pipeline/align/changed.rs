//! What a sample pair's alignment leaves out: what changed between its frames.
//!
//! The report ignores the centre 1.5 m of each cloud (3.2.1) so that the cut plant does not
//! pull the fit. That disc was drawn for a camera 1.7 m up, whose view is 3.1 × 1.7 m on
//! the ground: at 1.1 m the view is 2.0 × 1.1 m and the disc leaves a few slivers at its
//! ends (measured: 84 voxels on a simulated 1.1 m moving pair, so its pose was the GNSS
//! alone, 30–40 mm off), while the neighbours standing in both frames — the geometry a
//! moving pair is registered by — are left out with the plant. Here the part left out is
//! the part that changed: both clouds' voxel centroids are rastered on the voxel grid, the
//! moving one at the initial pose, and a column whose highest centroid is more than
//! `max_correspondence_m` from every top of the other cloud within `DILATE_CELLS` (what
//! the initial pose may be off) is the plant that went, or what came; those columns are
//! left out with the same margin. Everything else — soil, the neighbours, the stakes — is
//! what the fit holds on to, whatever the camera's height.

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use super::super::cloud::apply;
use super::super::keys::{KeyMap, cell};
use super::AlignParams;
use super::coarse::raster;

/// What a sample pair's alignment leaves out (the cut plant must not pull the fit).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SampleMask {
    /// The columns that changed between the frames at the initial pose ([the module docs](self)): the
    /// default, which keeps the neighbours at any camera height.
    Changed,
    /// The centre 1.5 m, `sample_centre_radius_m` around each frame's nadir (the report's
    /// 3.2.1, drawn for a camera 1.7 m up).
    Centre,
}

/// How far the other cloud's tops are looked for, and the margin left out around a changed
/// column, voxels: 2 (54 mm), the initial pose's uncertainty (GNSS at 3σ, or the texture's
/// shift) and the stereo edge of a leaf.
pub(super) const DILATE_CELLS: i64 = 2;

/// The voxel centroids of the moving and fixed clouds (each in its own frame) outside the
/// columns that changed between them at `init` (moving → fixed); see the module docs.
pub(super) fn unchanged(
    mv: Vec<[f64; 3]>,
    fx: Vec<[f64; 3]>,
    init: &Isometry3<f64>,
    p: &AlignParams,
) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let v = p.voxel_m;
    let m = init.to_homogeneous();
    let col = |q: [f64; 3]| [cell(q[0], 0.0, v), cell(q[1], 0.0, v)];
    // The highest centroid of each column, both clouds in the fixed frame (the coarse
    // search's rasters).
    let (tm, tf) = (
        raster(&mv, &m, v),
        raster(&fx, &nalgebra::Matrix4::identity(), v),
    );
    // A column changed when the other cloud has columns near it, within what the initial
    // pose may be off, and none of them tops out within the tolerance of its top.
    let r = DILATE_CELLS;
    let changed_in = |c: [i64; 2], z: f64, other: &KeyMap<[i64; 2], f64>| {
        let mut near = false;
        for dj in -r..=r {
            for di in -r..=r {
                if let Some(&zo) = other.get(&[c[0] + di, c[1] + dj]) {
                    if (z - zo).abs() <= p.max_correspondence_m {
                        return false;
                    }
                    near = true;
                }
            }
        }
        near
    };
    let mut changed: KeyMap<[i64; 2], ()> = KeyMap::default();
    let seeds: Vec<[i64; 2]> = tm
        .iter()
        .filter(|&(&c, &z)| changed_in(c, z, &tf))
        .chain(tf.iter().filter(|&(&c, &z)| changed_in(c, z, &tm)))
        .map(|(&c, _)| c)
        .collect();
    for c in seeds {
        for dj in -r..=r {
            for di in -r..=r {
                changed.insert([c[0] + di, c[1] + dj], ());
            }
        }
    }
    let keep_mv = mv
        .into_iter()
        .filter(|&q| !changed.contains_key(&col(apply(&m, q))))
        .collect();
    let keep_fx = fx
        .into_iter()
        .filter(|q| !changed.contains_key(&col(*q)))
        .collect();
    (keep_mv, keep_fx)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Soil on a 1 cm grid with a plant (a 0.3 m box) "before" only, and a neighbour (a
    /// 0.25 m box) in both: the plant's columns and their margin go, the neighbour and the
    /// soil stay, in both clouds.
    #[test]
    fn the_cut_plant_is_left_out_and_the_neighbour_kept() {
        let p = AlignParams::default();
        let field = |plant: bool| -> Vec<[f64; 3]> {
            let mut v = Vec::new();
            for j in 0..100 {
                for i in 0..100 {
                    let (x, y) = (i as f64 * 0.01, j as f64 * 0.01);
                    let z = if plant && (0.2..0.4).contains(&x) && (0.2..0.4).contains(&y) {
                        0.3
                    } else if (0.6..0.8).contains(&x) && (0.6..0.8).contains(&y) {
                        0.25
                    } else {
                        0.0
                    };
                    v.push([x, y, z]);
                }
            }
            v
        };
        let (before, after) = (field(true), field(false));
        let (n_b, n_a) = (before.len(), after.len());
        // "Before" 1 cm off in x: its init undoes that.
        let shifted: Vec<[f64; 3]> = before.iter().map(|q| [q[0] - 0.01, q[1], q[2]]).collect();
        let init = Isometry3::translation(0.01, 0.0, 0.0);
        let (mv, fx) = unchanged(shifted, after, &init, &p);
        let inside_plant = |q: &[f64; 3], dx: f64| {
            let x = q[0] + dx;
            (0.15..0.45).contains(&x) && (0.15..0.45).contains(&q[1])
        };
        assert!(mv.iter().all(|q| !(q[2] > 0.1 && inside_plant(q, 0.01))));
        assert!(
            fx.iter()
                .all(|q| !((0.2..0.4).contains(&q[0]) && (0.2..0.4).contains(&q[1])))
        );
        // The neighbour stays whole in both.
        let neighbour = |q: &[f64; 3]| q[2] > 0.2 && !inside_plant(q, 0.0);
        assert_eq!(fx.iter().filter(|q| neighbour(q)).count(), 400);
        assert_eq!(mv.iter().filter(|q| q[2] > 0.2 && q[0] > 0.5).count(), 400);
        // The plant's 20 × 20 columns and a margin of at most 2 voxels (5.4 cm) a side go.
        let gone_a = n_a - fx.len();
        assert!((400..=(20 + 12) * (20 + 12)).contains(&gone_a), "{gone_a}");
        assert!(n_b - mv.len() >= 400);
    }
}
