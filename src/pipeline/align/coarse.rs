//! The coarse xy search before ICP: height rasters of both clouds on the voxel grid,
//! compared at every whole-cell shift within the search radius.

use rayon::prelude::*;

use super::AlignParams;
use crate::pipeline::cloud::apply;
use crate::pipeline::keys::{KeyMap, cell, key_map};

/// Max-z height raster of points on `cell` cells; key → height.
pub(super) fn raster(
    pts: &[[f64; 3]],
    m: &nalgebra::Matrix4<f64>,
    cell_m: f64,
) -> KeyMap<[i64; 2], f64> {
    let mut r: KeyMap<[i64; 2], f64> = key_map(pts.len());
    for &p in pts {
        let q = apply(m, p);
        let k = [cell(q[0], 0.0, cell_m), cell(q[1], 0.0, cell_m)];
        let h = r.entry(k).or_insert(f64::NEG_INFINITY);
        *h = h.max(q[2]);
    }
    r
}

/// The fixed cloud's max-z height raster on voxel cells as a dense x-major array (a few
/// thousand cells for a frame), NaN where empty (a height is never NaN); `None` for an empty cloud or an absurd extent (no
/// coarse search then).
pub(super) struct FixedRaster {
    x0: i64,
    y0: i64,
    w: usize,
    h: usize,
    dense: Vec<f64>,
}

impl FixedRaster {
    pub(super) fn new(fixed: &[[f64; 3]], cell_m: f64) -> Option<Self> {
        let fx = raster(fixed, &nalgebra::Matrix4::identity(), cell_m);
        if fx.is_empty() {
            return None;
        }
        let (mut x0, mut y0, mut x1, mut y1) = (i64::MAX, i64::MAX, i64::MIN, i64::MIN);
        for k in fx.keys() {
            (x0, y0, x1, y1) = (x0.min(k[0]), y0.min(k[1]), x1.max(k[0]), y1.max(k[1]));
        }
        let (w, h) = ((x1 - x0 + 1) as usize, (y1 - y0 + 1) as usize);
        if w.saturating_mul(h) > 1 << 24 {
            return None;
        }
        let mut dense = vec![f64::NAN; w * h];
        for (k, z) in &fx {
            dense[(k[0] - x0) as usize * h + (k[1] - y0) as usize] = *z;
        }
        Some(FixedRaster {
            x0,
            y0,
            w,
            h,
            dense,
        })
    }
}

/// The coarse xy search: the shift (in whole cells) minimising the mean truncated squared
/// height difference over overlapping raster cells, with at least a third of the moving
/// raster overlapping. Returns (shift, cost) and the best cost within one cell of zero.
///
/// Each shift's cost is a walk over the moving and fixed rasters as dense arrays. The
/// moving array covers only the cells that some shift within the radius can lay on the
/// fixed raster (a far stereo outlier does not widen it), so it is never larger than the
/// fixed raster grown by the radius; the test oracle ([`lookup_costs`]) looks every moving cell up instead.
pub(super) fn coarse_shift(
    moving: &[[f64; 3]],
    fixed: Option<&FixedRaster>,
    init: &nalgebra::Matrix4<f64>,
    p: &AlignParams,
) -> Option<([f64; 2], f64, f64)> {
    let s = Search::new(moving, fixed, init, p)?;
    let costs = dense_costs(&s);
    s.best(&costs)
}

/// One coarse search: the moving raster in key order against the fixed raster, the search
/// radius in cells and the cost's constants.
pub(super) struct Search<'a> {
    fixed: &'a FixedRaster,
    mv: Vec<([i64; 2], f64)>,
    r: i64,
    trunc2: f64,
    min_overlap: usize,
    cell_m: f64,
}

impl<'a> Search<'a> {
    /// `None` without a fixed raster or with an empty moving one (no coarse search then).
    pub(super) fn new(
        moving: &[[f64; 3]],
        fixed: Option<&'a FixedRaster>,
        init: &nalgebra::Matrix4<f64>,
        p: &AlignParams,
    ) -> Option<Self> {
        let cell_m = p.voxel_m;
        let mv = raster(moving, init, cell_m);
        let fixed = fixed?;
        if mv.is_empty() {
            return None;
        }
        let mut mv: Vec<([i64; 2], f64)> = mv.into_iter().collect();
        mv.sort_unstable_by_key(|c| c.0);
        let r = (p.coarse_search_m / cell_m).ceil() as i64;
        let trunc2 = (4.0 * p.max_correspondence_m).powi(2);
        let min_overlap = mv.len() / 3;
        Some(Search {
            fixed,
            mv,
            r,
            trunc2,
            min_overlap,
            cell_m,
        })
    }

    /// The shifts searched, x-major: `(dx, dy)` for `dx, dy` in `−r..=r`.
    fn shifts(&self) -> Vec<(i64, i64)> {
        let r = self.r;
        (-r..=r)
            .flat_map(|dx| (-r..=r).map(move |dy| (dx, dy)))
            .collect()
    }

    /// A shift's cost from its sum and count of overlapping cells: `None` below the overlap
    /// the search asks for.
    fn cost(&self, sum: f64, n: usize) -> Option<f64> {
        (n > self.min_overlap.max(8)).then(|| sum / n as f64)
    }

    /// The best shift given every shift's cost (in [`Search::shifts`] order): the best
    /// within one cell of the initial transform is the reference to beat.
    pub(super) fn best(&self, costs: &[Option<f64>]) -> Option<([f64; 2], f64, f64)> {
        let cell_m = self.cell_m;
        let shifts = self.shifts();
        // The reference: the best shift within one cell of the initial transform.
        let zero = shifts
            .iter()
            .zip(costs)
            .filter(|(s, _)| s.0.abs() <= 1 && s.1.abs() <= 1)
            .filter_map(|(_, c)| *c)
            .fold(f64::INFINITY, f64::min);
        if !zero.is_finite() {
            return None;
        }
        let (mut best, mut best_cost) = ((0, 0), zero);
        for (s, c) in shifts.iter().zip(costs) {
            // Strictly better, and ties resolved by scan order: deterministic.
            if let Some(c) = c
                && *c < best_cost
            {
                best = *s;
                best_cost = *c;
            }
        }
        Some((
            [best.0 as f64 * cell_m, best.1 as f64 * cell_m],
            best_cost,
            zero,
        ))
    }
}

/// Every shift's cost (in [`Search::shifts`] order), the moving raster as a dense x-major
/// array over the cells a shift can lay on the fixed raster: each shift's cost is then a
/// walk over two overlapping rectangles — the same terms in the same (key) order as looking
/// every moving cell up, so the same sums.
fn dense_costs(s: &Search) -> Vec<Option<f64>> {
    let fixed = s.fixed;
    let (x0, y0, w, h, dense) = (fixed.x0, fixed.y0, fixed.w, fixed.h, &fixed.dense);
    let (mv, r, trunc2) = (&s.mv, s.r, s.trunc2);
    let (mx0, my0) = mv.iter().fold((i64::MAX, i64::MAX), |(a, b), c| {
        (a.min(c.0[0]), b.min(c.0[1]))
    });
    let (mx1, my1) = mv.iter().fold((i64::MIN, i64::MIN), |(a, b), c| {
        (a.max(c.0[0]), b.max(c.0[1]))
    });
    // Cells beyond the fixed raster grown by the radius meet it at no shift: they add to
    // no sum, so the array leaves them out (the walk below never reaches them).
    let (mx0, my0) = (mx0.max(x0 - r), my0.max(y0 - r));
    let (mx1, my1) = (
        mx1.min(x0 + w as i64 - 1 + r),
        my1.min(y0 + h as i64 - 1 + r),
    );
    let (mw, mh) = (
        (mx1 - mx0 + 1).max(0) as usize,
        (my1 - my0 + 1).max(0) as usize,
    );
    let mut mz = vec![f64::NAN; mw * mh];
    for (k, v) in mv {
        if k[0] >= mx0 && k[0] <= mx1 && k[1] >= my0 && k[1] <= my1 {
            mz[(k[0] - mx0) as usize * mh + (k[1] - my0) as usize] = *v;
        }
    }
    // Four shifts (dy … dy + 3 at one dx) per pass over the moving raster: four independent
    // sums, each over the same terms in the same (key) order as alone, so the sum's chain
    // of dependent additions is no longer the bottleneck.
    const LANES: usize = 4;
    let dys: Vec<i64> = (-r..=r).collect();
    let groups: Vec<(i64, &[i64])> = (-r..=r)
        .flat_map(|dx| dys.chunks(LANES).map(move |c| (dx, c)))
        .collect();
    let group_costs = |dx: i64, dys: &[i64]| -> Vec<Option<f64>> {
        let (mut sum, mut n) = ([0.0f64; LANES], [0usize; LANES]);
        // Moving cells (x, y) whose shifted cell lies in the fixed array, per lane.
        let (xa, xb) = (mx0.max(x0 - dx), mx1.min(x0 + w as i64 - 1 - dx));
        let mut yr = [(1i64, 0i64); LANES]; // empty
        for (l, &dy) in dys.iter().enumerate() {
            yr[l] = (my0.max(y0 - dy), my1.min(y0 + h as i64 - 1 - dy));
        }
        let live = yr.iter().filter(|r| r.0 <= r.1);
        let ya = live.clone().map(|r| r.0).min();
        let yb = live.map(|r| r.1).max();
        if let (Some(ya), Some(yb)) = (ya, yb)
            && xa <= xb
        {
            for x in xa..=xb {
                let mcol = (x - mx0) as usize * mh;
                let fcol = (x + dx - x0) as usize * h;
                for y in ya..=yb {
                    let hm = mz[mcol + (y - my0) as usize];
                    if hm.is_nan() {
                        continue;
                    }
                    for l in 0..LANES {
                        if y >= yr[l].0 && y <= yr[l].1 {
                            let g = dense[(fcol as i64 + y + dys[l] - y0) as usize];
                            if !g.is_nan() {
                                sum[l] += ((hm - g) * (hm - g)).min(trunc2);
                                n[l] += 1;
                            }
                        }
                    }
                }
            }
        }
        (0..dys.len()).map(|l| s.cost(sum[l], n[l])).collect()
    };
    groups
        .par_iter()
        .map(|&(dx, dys)| group_costs(dx, dys))
        .collect::<Vec<_>>()
        .into_iter()
        .flatten()
        .collect()
}

/// The test oracle of [`dense_costs`]: every shift's cost by looking each moving cell up in
/// the fixed raster, one shift at a time.
#[cfg(test)]
pub(super) fn lookup_costs(s: &Search) -> Vec<Option<f64>> {
    let f = s.fixed;
    let lookup = |x: i64, y: i64| -> Option<f64> {
        let (i, j) = (x - f.x0, y - f.y0);
        if i < 0 || j < 0 || i as usize >= f.w || j as usize >= f.h {
            return None;
        }
        let z = f.dense[i as usize * f.h + j as usize];
        (!z.is_nan()).then_some(z)
    };
    s.shifts()
        .iter()
        .map(|&(dx, dy)| {
            let (mut sum, mut n) = (0.0, 0usize);
            for (k, hm) in &s.mv {
                if let Some(g) = lookup(k[0] + dx, k[1] + dy) {
                    sum += ((hm - g) * (hm - g)).min(s.trunc2);
                    n += 1;
                }
            }
            s.cost(sum, n)
        })
        .collect()
}
