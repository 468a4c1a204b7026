//! Seeing an ICP iteration come back to where it was (a cycle of its updates).

use nalgebra::Isometry3;

use super::AlignParams;

/// Iterates remembered to see a cycle (cycles of up to this many updates are seen).
const CYCLE_MEMORY: usize = 4;

/// The last few ICP iterates, to see the iteration come back to one. An update depends on
/// the transform and its correspondences alone, so back at an earlier pair of both (within
/// the stop tolerances), the updates that followed it would follow again, and every
/// transform they reach is already among those visited.
pub(super) struct CycleWatch {
    recent: std::collections::VecDeque<(u64, Isometry3<f64>)>,
    tol_m: f64,
    tol_rad: f64,
}

impl CycleWatch {
    pub(super) fn new(p: &AlignParams) -> Self {
        CycleWatch {
            recent: Default::default(),
            tol_m: p.stop_translation_m,
            tol_rad: p.stop_rotation_rad,
        }
    }

    /// Whether `pairs` at `t` repeat one of the last [`CYCLE_MEMORY`] iterates; remembered.
    pub(super) fn returned(&mut self, pairs: &[(usize, usize)], t: &Isometry3<f64>) -> bool {
        use std::hash::{Hash, Hasher};
        // DefaultHasher::new() has fixed keys: the same sets hash alike in every run
        let mut h = std::collections::hash_map::DefaultHasher::new();
        pairs.hash(&mut h);
        let key = h.finish();
        let back = self.recent.iter().any(|(k, u)| {
            *k == key
                && (u.translation.vector - t.translation.vector).norm() < self.tol_m
                && u.rotation.angle_to(&t.rotation) < self.tol_rad
        });
        if self.recent.len() == CYCLE_MEMORY {
            self.recent.pop_front();
        }
        self.recent.push_back((key, *t));
        back
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    /// A 2-cycle (correspondences flipping between two sets, as on a few hundred soil voxels) is
    /// seen when the iteration is back at a transform and set it had; the same set at another
    /// transform, or another set at the same transform, is not a return.
    #[test]
    fn the_cycle_watch_sees_an_iteration_come_back() {
        let p = AlignParams::default();
        let mut w = CycleWatch::new(&p);
        let a = Isometry3::new(Vector3::new(0.01, 0.0, 0.0), Vector3::zeros());
        let b = Isometry3::new(
            Vector3::new(0.01, 0.0029, 0.0),
            Vector3::new(0.0, 0.0, 1e-3),
        );
        let (sa, sb) = (vec![(0, 1), (1, 2)], vec![(0, 1), (1, 3)]);
        assert!(!w.returned(&sa, &a));
        assert!(!w.returned(&sb, &b));
        // the same set at a transform 0.1 mm on: not back
        let a2 = Isometry3::new(Vector3::new(0.0101, 0.0, 0.0), Vector3::zeros());
        assert!(!w.returned(&sa, &a2));
        // another set where a was: not back
        assert!(!w.returned(&sb, &a));
        // a again, up to round-off, with its set: back
        let a3 = Isometry3::new(Vector3::new(0.01 + 1e-12, 0.0, 0.0), Vector3::zeros());
        assert!(w.returned(&sa, &a3));
    }
}
