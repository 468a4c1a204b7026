//! Subtracting "after" from "before": the change cloud (report section 3.2.3).
//!
//! # Method
//!
//! Each resampled "before" point is linked to the "after" points whose xy lies less than
//! `link_radius_m` (3 mm) from its own; the candidate with the highest z wins, and a "before"
//! point without candidates is dropped. On the 3 mm grid, "less than 3 mm" is exactly "the
//! same column" (the next column is 3 mm away), and the test is done on integer keys —
//! `(Δi² + Δj²)·δ² < r²` — so no float tie decides a link. Then `Δz = z_before − z_after`
//! and `ΔExGR = ExGR_before − ExGR_after`; the change cloud takes the "before" point's xy.
//!
//! *Decision* — empty columns. A pixel covers ≈ 3.06 mm of ground at 1.7 m, a little more
//! than δ, so ≈ 3.5 % of the "after" soil columns hold no point (more with missing depth).
//! The strict rule drops every "before" point above such a column, and with it that share of
//! the removed volume (measured: −4.7 % on an 18 L box). By default haulm links such a point
//! to the *nearest* non-empty column within `empty_column_fallback_m` (the 8-neighbourhood,
//! √2·δ ≈ 4.24 mm; the highest point among equally near columns), which keeps the strict rule
//! wherever it finds a candidate. `empty_column_fallback_m = 0` is the report's literal rule.
//!
//! *Decision* — shadows. A column the resampling filled as the shadow of an occluder
//! ([`super::resample::ColumnGrid::occluder`]) was seen by neither frame's camera: its top
//! is a bound, not a measurement. Behind a neighbour plant, a robot part or a clod that
//! both frames hold, the two frames' bounds differ only by noise and by where each run
//! happened to end (measured: a standing pair 2.0 m up with a robot part 0.55–0.75 m high
//! in view had ramps up to 0.47 m high in one frame over soil in the other, and read +9.9 %
//! of its removed volume against +2.2 % without shadow fills; +5.2 % with this rule). So
//! a shadow's column changes only with its occluder: a "before" shadow counts where its
//! occluder stands higher than anything "after" holds within `OCCLUDER_REACH` columns
//! (the plant that was cut, and what it hid), and an "after" shadow is taken as unseen
//! unless its occluder rose. The test's tolerance is `visibility_tolerance_m`.
//!
//! [`subtract_columns`] is the same rule on the dense column arrays of
//! [`super::resample::column_grid`] (the pipeline's path for real frames): "after"'s array
//! is its column index, and "before" is walked in parallel bands of grid rows. A grid
//! cloud carries no occluders: [`subtract`] counts every filled column as measured.
//!
//! # Frames and units
//!
//! The fixed ("after") ground frame, metres. Δz is a whole number of δ cells, kept as an
//! integer key too, so the clustering of section 3.3 is exact.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::keys::{cell, round_f64};
use super::resample::{ColumnGrid, ColumnIndex, GridCloud};
use super::visibility::{Seen, Visibility};

/// Subtraction parameters (section 3.2.3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SubtractParams {
    /// Link distance in xy (3.2.3, strictly less than), metres. Default 0.003.
    pub link_radius_m: f64,
    /// Without a candidate within `link_radius_m`, link to the nearest column within this
    /// distance (see the module docs; 0 = off, the report's rule), metres. Default 0.0043.
    pub empty_column_fallback_m: f64,
    /// For a pair from two viewpoints (a sample pair whose robot moved), count a change
    /// only where a view's ray shows it ([`super::visibility`]; not in the report, whose
    /// pairs share one viewpoint; `false` is its reading). Default true.
    pub visibility: bool,
    /// Depth tolerance of those tests and of whether a shadow's occluder changed (module
    /// docs), metres: depth noise and the 3 mm columns, about three times their sum at
    /// 1–2 m ([`super::visibility`]). Default 0.02.
    pub visibility_tolerance_m: f64,
}

impl Default for SubtractParams {
    fn default() -> Self {
        SubtractParams {
            link_radius_m: 0.003,
            empty_column_fallback_m: 0.0043,
            visibility: true,
            visibility_tolerance_m: 0.02,
        }
    }
}

/// The change cloud of section 3.2.3.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ChangeCloud {
    /// Grid step δ, metres.
    pub delta_m: f64,
    /// xy of the linked "before" points, fixed ("after") ground frame, metres.
    pub xy: Vec<[f64; 2]>,
    /// Δz = z_before − z_after, metres.
    pub dz: Vec<f64>,
    /// ΔExGR = ExGR_before − ExGR_after.
    pub dexgr: Vec<f64>,
    /// Integer keys `(x, y, Δz) / δ`, for exact clustering.
    pub cell: Vec<[i64; 3]>,
}

impl ChangeCloud {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.dz.len()
    }
    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.dz.is_empty()
    }
    /// The sub-cloud of the points at `indices`, in that order.
    pub fn select(&self, indices: &[usize]) -> ChangeCloud {
        ChangeCloud {
            delta_m: self.delta_m,
            xy: indices.iter().map(|&i| self.xy[i]).collect(),
            dz: indices.iter().map(|&i| self.dz[i]).collect(),
            dexgr: indices.iter().map(|&i| self.dexgr[i]).collect(),
            cell: indices.iter().map(|&i| self.cell[i]).collect(),
        }
    }
    /// Keep the points whose xy passes `keep` (e.g. inside a plot polygon).
    pub fn retain_xy(&mut self, keep: impl Fn([f64; 2]) -> bool) {
        let idx: Vec<usize> = (0..self.len()).filter(|&i| keep(self.xy[i])).collect();
        *self = self.select(&idx);
    }
}

/// Column offsets strictly within the link radius, and the fallback rings: farther columns
/// within `empty_column_fallback_m`, grouped by distance, nearest first.
type Rings = Vec<(i64, Vec<(i64, i64)>)>;
fn link_offsets(p: &SubtractParams, d: f64) -> (Vec<(i64, i64)>, Rings) {
    let r_cells = (p.link_radius_m / d).ceil() as i64;
    let r2 = p.link_radius_m * p.link_radius_m;
    let mut offsets = Vec::new();
    for dj in -r_cells..=r_cells {
        for di in -r_cells..=r_cells {
            if ((di * di + dj * dj) as f64) * d * d < r2 * (1.0 - 1e-9) {
                offsets.push((di, dj));
            }
        }
    }
    let f_cells = (p.empty_column_fallback_m / d).ceil() as i64;
    let f2 = p.empty_column_fallback_m * p.empty_column_fallback_m;
    let mut rings: Rings = Vec::new();
    for dj in -f_cells..=f_cells {
        for di in -f_cells..=f_cells {
            let q = di * di + dj * dj;
            let dist2 = q as f64 * d * d;
            if dist2 >= r2 * (1.0 - 1e-9) && dist2 <= f2 {
                match rings.iter_mut().find(|r| r.0 == q) {
                    Some(r) => r.1.push((di, dj)),
                    None => rings.push((q, vec![(di, dj)])),
                }
            }
        }
    }
    rings.sort_by_key(|r| r.0);
    (offsets, rings)
}

/// How far, in columns, the other frame's surface is looked for around a shadow's occluder
/// to tell whether the occluder stayed ([`subtract_columns_seen`]): 3 columns, 9 mm, a few
/// pixels of a canopy edge at 1–2 m and a standing pair's pose difference.
const OCCLUDER_REACH: i64 = 3;

/// [`subtract`] on the column arrays of both resampled clouds ([`ColumnGrid`], rule
/// [`super::ColumnRule::Highest`]): the same change cloud, bit for bit, without listing
/// either grid cloud or indexing "after" again — its array is the column index. "Before"
/// is walked in bands of grid rows in parallel; each band is counted, then written into
/// its place, so the order is the row-major order of [`subtract`]'s input.
pub fn subtract_columns(
    before: &ColumnGrid<'_>,
    after: &ColumnGrid<'_>,
    p: &SubtractParams,
) -> ChangeCloud {
    subtract_columns_seen(before, after, p, None)
}

/// [`subtract_columns`], each change tested against what the two views could see
/// ([`super::visibility`]) when `vis` is given: a pair from two viewpoints. Without it, the
/// same change cloud as [`subtract_columns`].
pub fn subtract_columns_seen(
    before: &ColumnGrid<'_>,
    after: &ColumnGrid<'_>,
    p: &SubtractParams,
    vis: Option<&Visibility<'_>>,
) -> ChangeCloud {
    let d = before.delta_m;
    let (offsets, rings) = link_offsets(p, d);
    // The highest "after" column among `offs` around (x, y); the first on a tie.
    let highest_of = |x: i64, y: i64, offs: &[(i64, i64)]| {
        let mut best: Option<(i64, i64, i64)> = None;
        for &(di, dj) in offs {
            if let Some(z) = after.z(x + di, y + dj)
                && best.is_none_or(|b| z > b.2)
            {
                best = Some((x + di, y + dj, z));
            }
        }
        best
    };
    let link = |x: i64, y: i64| {
        highest_of(x, y, &offsets).or_else(|| rings.iter().find_map(|r| highest_of(x, y, &r.1)))
    };
    // Whether the occluder at `o` of a shadow filled in `this` grid is itself a change
    // against `other`: higher than anything `other` holds within `OCCLUDER_REACH` columns
    // (gone from "before", risen in "after"). An edge's 3 mm column moves with a pixel or a
    // millimetre of the pose; a surface that stayed has its top near it in both frames.
    let tol = p.visibility_tolerance_m;
    let changed = |this: &ColumnGrid<'_>, other: &ColumnGrid<'_>, o: [i64; 2]| {
        let Some(zt) = this.z(o[0], o[1]) else {
            return true;
        };
        // The occluder's own column first: where it stayed, most often it is there.
        if other
            .z(o[0], o[1])
            .is_some_and(|zo| (zt - zo) as f64 * d <= tol)
        {
            return false;
        }
        let r = OCCLUDER_REACH;
        let near = (-r..=r)
            .flat_map(|dj| (-r..=r).map(move |di| (di, dj)))
            .filter_map(|(di, dj)| other.z(o[0] + di, o[1] + dj))
            .max();
        near.is_none_or(|zo| (zt - zo) as f64 * d > tol)
    };
    // Each grid's distinct occluders, tested once (a shadow's run shares one), in (y, x)
    // order for a binary search.
    let tested = |this: &ColumnGrid<'_>, other: &ColumnGrid<'_>| -> Vec<([i64; 2], bool)> {
        this.occluders()
            .into_par_iter()
            .map(|o| (o, changed(this, other, o)))
            .collect()
    };
    let (moved_b, moved_a) = rayon::join(|| tested(before, after), || tested(after, before));
    let moves = |t: &[([i64; 2], bool)], o: [i64; 2]| {
        t.binary_search_by(|(k, _)| [k[1], k[0]].cmp(&[o[1], o[0]]))
            .map_or(true, |i| t[i].1)
    };
    // One "before" column's change point (payload `pb`): its Δz key and the "after" ExGR,
    // or none. A shadow changes only with its occluder: behind a neighbour, a robot part or
    // anything else both frames hold, neither saw, and the two fills are guesses.
    let point = |kb: [i64; 3], pb: u32| -> Option<(i64, f32)> {
        if let Some(o) = before.occluder_of(pb)
            && !moves(&moved_b, o)
        {
            return None;
        }
        let linked = link(kb[0], kb[1])
            .filter(|&(xa, ya, _)| after.occluder(xa, ya).is_none_or(|o| moves(&moved_a, o)));
        let Some(vis) = vis else {
            let (xa, ya, _) = linked?;
            let (za, _, ea) = after.get(xa, ya)?; // linked columns are occupied
            return Some((kb[2] - za, ea));
        };
        visible_change(before, after, vis, kb, linked)
    };
    // Each band's points collected once, in row-major order (the link search and any
    // visibility tests run once per column), then written into their places in the output
    // in band order, in parallel.
    let parts: Vec<Vec<([i64; 3], f64)>> = before
        .row_bands()
        .par_iter()
        .map(|&rows| {
            let mut v = Vec::new();
            before.for_each_in(rows, |kb, payload| {
                if let Some((dk, ea)) = point(kb, payload) {
                    let eb = before.colour(payload).1;
                    v.push(([kb[0], kb[1], dk], f64::from(eb) - f64::from(ea)));
                }
            });
            v
        })
        .collect();
    let lens: Vec<usize> = parts.iter().map(Vec::len).collect();
    let mut out = ChangeCloud::zeroed(d, lens.iter().sum());
    let slices = out.bands_mut(&lens);
    parts
        .par_iter()
        .zip(slices)
        .for_each(|(part, (xy, dz, dexgr, cell))| {
            for (o, &(k, de)) in part.iter().enumerate() {
                xy[o] = [k[0] as f64 * d, k[1] as f64 * d];
                dz[o] = k[2] as f64 * d;
                dexgr[o] = de;
                cell[o] = k;
            }
        });
    out
}

/// The rules of [`super::visibility`] for one "before" column `kb`, linked to the "after"
/// column `linked` (x, y, z keys) or to none: its Δz key and the "after" ExGR, or none.
fn visible_change(
    before: &ColumnGrid<'_>,
    after: &ColumnGrid<'_>,
    vis: &Visibility<'_>,
    kb: [i64; 3],
    linked: Option<(i64, i64, i64)>,
) -> Option<(i64, f32)> {
    let d = after.delta_m;
    let tol = vis.tolerance_m;
    let at = |k: [i64; 3]| [k[0] as f64 * d, k[1] as f64 * d, k[2] as f64 * d];
    let pb = at(kb);
    match linked.and_then(|(xa, ya, _)| after.get(xa, ya).map(|(za, _, ea)| (xa, ya, za, ea))) {
        Some((xa, ya, za, ea)) => {
            let dk = kb[2] - za;
            let dz = dk as f64 * d;
            let shown = if dz > tol {
                // "After" saw a surface where the "before" top is: it did not go. Where the
                // top lies outside "after"'s image, the surface it belongs to tells.
                match vis.after.look(pb, tol) {
                    Seen::Present => false,
                    Seen::OutOfView => seen_gone_inward(before, after, vis, kb),
                    _ => true,
                }
            } else if dz < -tol {
                // Something rose only if "before" saw through where it now is.
                matches!(vis.before.look(at([xa, ya, za]), tol), Seen::Free { .. })
            } else {
                true
            };
            Some((if shown { dk } else { 0 }, ea))
        }
        // "After" did not see this column. Where its ray passed through the "before" top,
        // the surface it met behind is this column's "after" top.
        None => match vis.after.look(pb, tol) {
            Seen::Free { z_m, exgr } => Some((kb[2] - cell(z_m, -0.5 * d, d), exgr)),
            _ => None,
        },
    }
}

/// Whether the "before" surface whose top `kb` lies outside "after"'s image went, as far
/// as "after" saw it: walking from `kb` towards "after"'s nadir over "before" columns that
/// stand above "after"'s (the same raised surface), the first top inside "after"'s image
/// decides — gone where "after" saw through it or has no depth there, stayed where it saw
/// it or something nearer. A surface that ends before coming into view stays unknown, and
/// its columns unchanged. Near "after"'s image border a column's low parts are in view and
/// its top is not (the band is `W·Δz/f` wide: 0.3 m at 2.0 m for a 0.35 m plant): there
/// the lower "after" column is what "after" could see, not the top's absence — a
/// neighbour's, unless the surface it belongs to is seen gone inside the view.
fn seen_gone_inward(
    before: &ColumnGrid<'_>,
    after: &ColumnGrid<'_>,
    vis: &Visibility<'_>,
    kb: [i64; 3],
) -> bool {
    let d = after.delta_m;
    let tol = vis.tolerance_m;
    let c = vis.after.centre();
    let (dx, dy) = (c[0] / d - kb[0] as f64, c[1] / d - kb[1] as f64);
    let len = dx.hypot(dy);
    if len < 1.0 {
        return false;
    }
    let (ux, uy) = (dx / len, dy / len);
    let steps = (INWARD_REACH_M / d).ceil().min(len) as i64;
    for s in 1..=steps {
        let x = kb[0] + round_f64(ux * s as f64) as i64;
        let y = kb[1] + round_f64(uy * s as f64) as i64;
        let (Some(zb), Some(za)) = (before.z(x, y), after.z(x, y)) else {
            continue;
        };
        if (zb - za) as f64 * d <= tol {
            return false;
        }
        match vis
            .after
            .look([x as f64 * d, y as f64 * d, zb as f64 * d], tol)
        {
            Seen::OutOfView => continue,
            Seen::Free { .. } | Seen::NoDepth => return true,
            Seen::Present | Seen::Hidden => return false,
        }
    }
    false
}

/// How far [`seen_gone_inward`] walks for a surface's first top in view, metres: wider
/// than the band of columns whose low parts a camera sees and tops it does not
/// (`W·Δz/f` ≤ 0.55 m for a 0.6 m plant at the S21's widest half-angle).
const INWARD_REACH_M: f64 = 0.6;

/// One band's share of a [`ChangeCloud`]'s arrays: xy, Δz, ΔExGR and cell keys.
type BandSlices<'a> = (
    &'a mut [[f64; 2]],
    &'a mut [f64],
    &'a mut [f64],
    &'a mut [[i64; 3]],
);

impl ChangeCloud {
    /// `n` zeroed points at step `delta_m`, to be written in place.
    fn zeroed(delta_m: f64, n: usize) -> Self {
        ChangeCloud {
            delta_m,
            xy: vec![[0.0; 2]; n],
            dz: vec![0.0; n],
            dexgr: vec![0.0; n],
            cell: vec![[0; 3]; n],
        }
    }

    /// The arrays split into consecutive bands of `lens` points, for parallel writers.
    fn bands_mut(&mut self, lens: &[usize]) -> Vec<BandSlices<'_>> {
        let mut out = Vec::with_capacity(lens.len());
        let (mut xy, mut dz, mut de, mut ce) = (
            &mut self.xy[..],
            &mut self.dz[..],
            &mut self.dexgr[..],
            &mut self.cell[..],
        );
        for &len in lens {
            let (a1, a2) = xy.split_at_mut(len);
            let (b1, b2) = dz.split_at_mut(len);
            let (c1, c2) = de.split_at_mut(len);
            let (d1, d2) = ce.split_at_mut(len);
            out.push((a1, b1, c1, d1));
            (xy, dz, de, ce) = (a2, b2, c2, d2);
        }
        out
    }
}

/// Section 3.2.3: link, difference, and build the change cloud.
pub fn subtract(before: &GridCloud, after: &GridCloud, p: &SubtractParams) -> ChangeCloud {
    let d = before.delta_m;
    let mut out = ChangeCloud {
        delta_m: d,
        ..ChangeCloud::default()
    };
    let Some(b) = after.xy_bounds() else {
        return out;
    };
    // Highest "after" point per column: the only candidate a column can offer.
    let mut top = ColumnIndex::new(b, after.len());
    for (i, k) in after.keys.iter().enumerate() {
        match top.get(k[0], k[1]) {
            Some(j) if after.keys[j as usize][2] >= k[2] => {}
            _ => top.set(k[0], k[1], i as u32),
        }
    }
    let (offsets, rings) = link_offsets(p, d);
    let highest_of = |k: &[i64; 3], offs: &[(i64, i64)]| {
        let mut best: Option<u32> = None;
        for &(di, dj) in offs {
            if let Some(j) = top.get(k[0] + di, k[1] + dj)
                && best.is_none_or(|bj| after.keys[j as usize][2] > after.keys[bj as usize][2])
            {
                best = Some(j);
            }
        }
        best
    };
    let links: Vec<Option<u32>> = before
        .keys
        .par_iter()
        .with_min_len(4096)
        .map(|k| highest_of(k, &offsets).or_else(|| rings.iter().find_map(|r| highest_of(k, &r.1))))
        .collect();
    let n = links.iter().flatten().count();
    out.xy.reserve(n);
    out.dz.reserve(n);
    out.dexgr.reserve(n);
    out.cell.reserve(n);
    for (i, l) in links.iter().enumerate() {
        let Some(j) = *l else { continue };
        let (kb, ka) = (before.keys[i], after.keys[j as usize]);
        let dk = kb[2] - ka[2];
        out.xy.push([kb[0] as f64 * d, kb[1] as f64 * d]);
        out.dz.push(dk as f64 * d);
        out.dexgr
            .push(f64::from(before.exgr[i]) - f64::from(after.exgr[j as usize]));
        out.cell.push([kb[0], kb[1], dk]);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(keys: &[[i64; 3]], exgr: f32) -> GridCloud {
        GridCloud {
            delta_m: 0.003,
            keys: keys.to_vec(),
            rgb: vec![[0; 3]; keys.len()],
            exgr: vec![exgr; keys.len()],
            filled: 0,
        }
    }

    #[test]
    fn links_same_column_only_and_takes_the_highest_candidate() {
        let before = grid(&[[0, 0, 50], [1, 0, 10], [5, 5, 0]], 0.4);
        let after = grid(&[[0, 0, 2], [0, 0, 7], [2, 0, 9], [5, 5, 1]], -0.2);
        let strict = SubtractParams {
            empty_column_fallback_m: 0.0,
            ..SubtractParams::default()
        };
        let c = subtract(&before, &after, &strict);
        // (1,0) has no after point in its own column (neighbours are 3 mm away: not < 3 mm).
        assert_eq!(c.len(), 2);
        assert_eq!(c.cell[0], [0, 0, 43], "highest after point (z = 7) wins");
        assert!((c.dz[0] - 0.129).abs() < 1e-12);
        assert!((c.dexgr[0] - 0.6).abs() < 1e-6);
        assert_eq!(c.cell[1], [5, 5, -1]);
    }

    #[test]
    fn a_wider_radius_reaches_neighbour_columns() {
        let before = grid(&[[1, 0, 10]], 0.0);
        let after = grid(&[[0, 0, 2], [2, 0, 4], [1, 2, 9]], 0.0);
        let p = SubtractParams {
            link_radius_m: 0.0035,
            empty_column_fallback_m: 0.0,
            ..SubtractParams::default()
        };
        let c = subtract(&before, &after, &p);
        assert_eq!(c.cell, vec![[1, 0, 6]]);
    }

    #[test]
    fn empty_columns_fall_back_to_the_nearest_neighbour_only() {
        // (1,0) is empty after: its 4-neighbours (0,0) z=2 and (2,0) z=4 are nearest (the
        // diagonal (2,1) z=9 is farther and loses despite being higher); (9,9) has none.
        let before = grid(&[[1, 0, 10], [9, 9, 5], [5, 5, 3]], 0.0);
        let after = grid(
            &[[0, 0, 2], [2, 0, 4], [2, 1, 9], [5, 5, 1], [6, 6, 8]],
            0.0,
        );
        let c = subtract(&before, &after, &SubtractParams::default());
        assert_eq!(
            c.cell,
            vec![[1, 0, 6], [5, 5, 2]],
            "own column first, then the nearest ring"
        );
        let diag = grid(&[[1, 1, 10]], 0.0);
        let c = subtract(&diag, &grid(&[[2, 2, 4]], 0.0), &SubtractParams::default());
        assert_eq!(c.cell, vec![[1, 1, 6]], "diagonal within 4.3 mm");
    }

    #[test]
    fn subtract_columns_equals_subtract_bit_for_bit() {
        use crate::pipeline::resample::{column_grid, key_cloud};
        let d = 0.003;
        let before = crate::pipeline::resample::tests::random_patch(11, 5000);
        let after = crate::pipeline::resample::tests::random_patch(12, 3000);
        let rp = crate::pipeline::ResampleParams {
            fill_gap_cells: 1,
            ..Default::default()
        };
        let (kb, ka) = (
            key_cloud(&before, None, d).unwrap(),
            key_cloud(&after, None, d).unwrap(),
        );
        let cb = column_grid(&before, &kb, ka.xy_bounds(), &rp, None).unwrap();
        let ca = column_grid(&after, &ka, kb.xy_bounds(), &rp, None).unwrap();
        for p in [
            SubtractParams::default(),
            SubtractParams {
                empty_column_fallback_m: 0.0,
                ..Default::default()
            },
            SubtractParams {
                link_radius_m: 0.0065,
                empty_column_fallback_m: 0.01,
                ..Default::default()
            },
        ] {
            let want = subtract(&cb.to_grid_cloud(), &ca.to_grid_cloud(), &p);
            assert!(want.len() > 1000);
            assert_eq!(subtract_columns(&cb, &ca, &p), want, "{p:?}");
        }
    }

    /// Rows of a field seen from a camera 1.1 m up at x = 0 (0.21 m baseline): soil, a
    /// neighbour 0.3 m high at x = 0.30–0.45 m that both frames hold, and a plant 0.2 m high
    /// at x = 0.60–0.70 m that "after" lost. Each leaves a shadow behind it in "before"; in
    /// "after" a speck of soil seen through the neighbour's splits its shadow, so the two
    /// frames fill that shadow differently.
    #[test]
    fn a_shadow_changes_with_its_occluder_only() {
        use crate::pipeline::resample::{Eye, column_grid, key_cloud, tests::cloud};
        let d = 0.003;
        let field = |before: bool| {
            let mut pts = Vec::new();
            for j in 0..10 {
                for i in 0..=333i64 {
                    let z = match i {
                        100..=150 => Some(0.3),
                        151..=190 if before || i != 171 => None,
                        200..=233 if before => Some(0.2),
                        234..=263 if before => None,
                        _ => Some(0.0),
                    };
                    if let Some(z) = z {
                        pts.push([i as f64 * d, j as f64 * d, z]);
                    }
                }
            }
            cloud(&pts)
        };
        let (before, after) = (field(true), field(false));
        let (kb, ka) = (
            key_cloud(&before, None, d).unwrap(),
            key_cloud(&after, None, d).unwrap(),
        );
        let eye = Some(Eye {
            centre: [0.0, 0.0, 1.1],
            baseline_m: 0.21,
            parallax_m: 0.0,
        });
        let rp = crate::pipeline::ResampleParams::default();
        let cb = column_grid(&before, &kb, ka.xy_bounds(), &rp, eye).unwrap();
        let ca = column_grid(&after, &ka, kb.xy_bounds(), &rp, eye).unwrap();
        // Both shadows bridged in "before", the neighbour's near half only in "after".
        assert_eq!(cb.filled(), 10 * (40 + 30));
        assert_eq!(ca.filled(), 10 * 20);
        assert_eq!(cb.occluder(160, 4), Some([150, 4]));
        assert_eq!(cb.occluder(240, 4), Some([233, 4]));
        let c = subtract_columns(&cb, &ca, &SubtractParams::default());
        let row: f64 = (0..c.len())
            .filter(|&k| c.cell[k][1] == 4)
            .map(|k| c.dz[k])
            .sum();
        // The plant (34 columns at its 0.201 m key) and its shadow, the grazing ray from
        // its 67-key top down to the soil over 31 steps (Σ round(67·(1 − q/31)) = 1005
        // keys): 9.849 m of Δz a row. Behind the neighbour nothing changed, though the two
        // frames' fills there differ by up to 0.15 m.
        let want = 34.0 * 0.201 + 1005.0 * d;
        assert!((row - want).abs() < 1e-9, "{row} m, want {want}");
        assert!(
            (0..c.len()).all(|k| !(151..=190).contains(&c.cell[k][0]) || c.dz[k] == 0.0),
            "no change behind the neighbour"
        );
    }

    /// A box 0.3 m high at x = 0.40–0.60 m "before", under a camera 1.0 m up at x = 0 (the
    /// visibility tests' 64 × 48 px view, f = 50 px): its top leaves the image at
    /// x ≈ 0.44 m, while the columns' lower parts stay in it. If the box stayed, "after"
    /// saw its top up to there and only its lower parts (0.1 m) beyond; if it was cut,
    /// "after" saw the soil through where it stood.
    #[test]
    fn a_top_outside_the_second_image_changes_as_its_surface_in_view_does() {
        use crate::pipeline::resample::{column_grid, key_cloud, tests::cloud};
        use crate::pipeline::visibility::{View, tests::view_frame};
        let d = 0.003;
        let in_view = |i: i64| round_f64(32.0 + 50.0 * (i as f64 * d) / 0.7) < 64.0;
        let field = |z: &dyn Fn(i64) -> f64| {
            let pts: Vec<[f64; 3]> = (0..10)
                .flat_map(|j| (0..=230i64).map(move |i| (i, j)))
                .map(|(i, j)| [i as f64 * d, j as f64 * d, z(i)])
                .collect();
            cloud(&pts)
        };
        let boxed = |i: i64| (134..=200).contains(&i);
        let before = field(&|i| if boxed(i) { 0.3 } else { 0.0 });
        let stayed = field(&|i| match i {
            _ if !boxed(i) => 0.0,
            _ if in_view(i) => 0.3,
            _ => 0.1,
        });
        let cut = field(&|_| 0.0);
        let rp = crate::pipeline::ResampleParams::default();
        let kb = key_cloud(&before, None, d).unwrap();
        let cb = column_grid(&before, &kb, None, &rp, None).unwrap();
        let row_sum = |after: &crate::pipeline::cloud::Cloud, block: std::ops::Range<u32>| {
            let ka = key_cloud(after, None, d).unwrap();
            let ca = column_grid(after, &ka, None, &rp, None).unwrap();
            let (fb, pose) = view_frame(0..0);
            let (fa, _) = view_frame(block);
            let vis = Visibility {
                before: View::new(&fb, &pose),
                after: View::new(&fa, &pose),
                tolerance_m: 0.02,
            };
            let c = subtract_columns_seen(&cb, &ca, &SubtractParams::default(), Some(&vis));
            (0..c.len())
                .filter(|&k| c.cell[k][1] == 4)
                .map(|k| c.dz[k])
                .sum::<f64>()
        };
        // Stayed: the top in view is there (depth 0.7 m at its pixels, 60–63), so the
        // band beyond, 0.2 m above what "after" saw of it, is not a change.
        assert!(in_view(146) && !in_view(147));
        assert_eq!(row_sum(&stayed, 60..64), 0.0);
        // Cut: "after" saw through the top in view, so the whole box went, the part
        // outside its image too (67 columns at 0.3 m).
        let got = row_sum(&cut, 0..0);
        assert!((got - 67.0 * 0.3).abs() < 1e-9, "{got}");
    }
}
