//! The general resampling path: grid clouds from keys, for [`ColumnRule::Every`] and for
//! extents too large for the dense column arrays.

use super::*;

/// [`resample`] from precomputed [`grid_keys`].
pub fn resample_keys(
    cloud: &Cloud,
    keys: &[[i64; 3]],
    limits: Option<[i64; 4]>,
    p: &ResampleParams,
) -> GridCloud {
    let d = p.delta_m;
    let inside = |k: &[i64; 3]| {
        limits.is_none_or(|b| k[0] >= b[0] && k[1] >= b[1] && k[0] <= b[2] && k[1] <= b[3])
    };
    let mut out = GridCloud {
        delta_m: d,
        ..GridCloud::default()
    };
    match p.columns {
        ColumnRule::Every => {
            for (i, k) in keys.iter().enumerate() {
                if inside(k) {
                    out.keys.push(*k);
                    out.rgb.push(cloud.rgb[i]);
                    out.exgr.push(cloud.exgr[i]);
                }
            }
        }
        ColumnRule::Highest => {
            let mut b: Option<[i64; 4]> = None;
            for k in keys.iter().filter(|k| inside(k)) {
                b = Some(match b {
                    None => [k[0], k[1], k[0], k[1]],
                    Some(b) => [
                        b[0].min(k[0]),
                        b[1].min(k[1]),
                        b[2].max(k[0]),
                        b[3].max(k[1]),
                    ],
                });
            }
            let Some(b) = b else { return out };
            let mut idx = ColumnIndex::new(b, keys.len());
            if let ColumnIndex::Dense {
                x0,
                y0,
                nx,
                ny,
                cells,
            } = &mut idx
            {
                let grid = DenseGrid {
                    x0: *x0,
                    y0: *y0,
                    nx: *nx,
                    ny: *ny,
                };
                highest_dense(
                    cloud,
                    keys,
                    inside,
                    &grid,
                    cells,
                    p.fill_gap_cells,
                    &mut out,
                );
                return out;
            }
            for (i, k) in keys.iter().enumerate() {
                if !inside(k) {
                    continue;
                }
                // The highest wins; on a tie the first (in pixel order) stays.
                match idx.get(k[0], k[1]) {
                    Some(j) if keys[j as usize][2] >= k[2] => {}
                    _ => idx.set(k[0], k[1], i as u32),
                }
            }
            let sel = idx.values();
            out.keys.reserve_exact(sel.len());
            out.rgb.reserve_exact(sel.len());
            out.exgr.reserve_exact(sel.len());
            for &i in &sel {
                let i = i as usize;
                out.keys.push(keys[i]);
                out.rgb.push(cloud.rgb[i]);
                out.exgr.push(cloud.exgr[i]);
            }
        }
    }
    out
}

/// The extent of a dense column array: row-major over `[x0, y0] .. [x0 + nx, y0 + ny]`.
pub(super) struct DenseGrid {
    pub(super) x0: i64,
    pub(super) y0: i64,
    pub(super) nx: usize,
    pub(super) ny: usize,
}

/// Interpolated points' colour and ExGR, payloads numbered after the `n` original points.
pub(super) struct Filled {
    pub(super) n: usize,
    pub(super) rgb: Vec<[u8; 3]>,
    pub(super) exgr: Vec<f32>,
}

impl Filled {
    #[inline]
    pub(super) fn colour(&self, cloud: &Cloud, v: u32) -> ([u8; 3], f32) {
        let i = v as usize;
        if i < self.n {
            (cloud.rgb[i], cloud.exgr[i])
        } else {
            (self.rgb[i - self.n], self.exgr[i - self.n])
        }
    }
}

/// The column rule [`ColumnRule::Highest`] on a dense array, gap filling, and the output in
/// row-major column order.
///
/// Each column's top z is kept beside its payload, so neither the comparison, the
/// interpolation nor the output reads the (pixel-ordered, 24-byte) keys again in grid
/// order — those scattered reads were most of this stage's time.
pub(super) fn highest_dense(
    cloud: &Cloud,
    keys: &[[i64; 3]],
    inside: impl Fn(&[i64; 3]) -> bool,
    g: &DenseGrid,
    cells: &mut [u32],
    fill_gap_cells: u32,
    out: &mut GridCloud,
) {
    let mut top = vec![i64::MIN; cells.len()];
    let mut occupied = 0usize;
    for (i, k) in keys.iter().enumerate() {
        if !inside(k) {
            continue;
        }
        // Within the bounds by construction of `g`.
        let s = (k[1] - g.y0) as usize * g.nx + (k[0] - g.x0) as usize;
        // The highest wins; on a tie the first (in pixel order) stays.
        if cells[s] == u32::MAX {
            occupied += 1;
        } else if top[s] >= k[2] {
            continue;
        }
        cells[s] = i as u32;
        top[s] = k[2];
    }
    let mut fill = Filled {
        n: keys.len(),
        rgb: Vec::new(),
        exgr: Vec::new(),
    };
    if fill_gap_cells > 0 {
        fill_gaps(
            cloud,
            g,
            cells,
            &mut top,
            &mut fill,
            fill_gap_cells as usize,
        );
    }
    out.filled = fill.rgb.len();
    let n = occupied + out.filled;
    out.keys.reserve_exact(n);
    out.rgb.reserve_exact(n);
    out.exgr.reserve_exact(n);
    for row in 0..g.ny {
        let base = row * g.nx;
        for col in 0..g.nx {
            let v = cells[base + col];
            if v == u32::MAX {
                continue;
            }
            let (c, e) = fill.colour(cloud, v);
            out.keys
                .push([g.x0 + col as i64, g.y0 + row as i64, top[base + col]]);
            out.rgb.push(c);
            out.exgr.push(e);
        }
    }
}

/// Fill runs of ≤ `g` empty columns between occupied ones, along rows then along columns.
/// Both passes walk the dense array in memory order (the column pass keeps one "last
/// occupied row" per column), so the cost is two sequential sweeps.
pub(super) fn fill_gaps(
    cloud: &Cloud,
    grid: &DenseGrid,
    cells: &mut [u32],
    top: &mut [i64],
    fill: &mut Filled,
    g: usize,
) {
    let nx = grid.nx;
    // Interpolate between the columns at slots `a` and `b`, fraction `t` from `a`.
    let push = |fill: &mut Filled, top: &[i64], cells: &[u32], a: usize, b: usize, t: f64| {
        let (ca, ea) = fill.colour(cloud, cells[a]);
        let (cb, eb) = fill.colour(cloud, cells[b]);
        let (za, zb) = (top[a], top[b]);
        let z = (za as f64 + t * (zb - za) as f64).round() as i64;
        let id = (fill.n + fill.rgb.len()) as u32;
        fill.rgb.push(if t < 0.5 { ca } else { cb });
        fill.exgr.push(ea + t as f32 * (eb - ea));
        (id, z)
    };
    // Along rows (x).
    for row in 0..grid.ny {
        let base = row * nx;
        let mut last: Option<usize> = None;
        for col in 0..nx {
            if cells[base + col] == u32::MAX {
                continue;
            }
            if let Some(lc) = last
                && col - lc > 1
                && col - lc - 1 <= g
            {
                for q in lc + 1..col {
                    let t = (q - lc) as f64 / (col - lc) as f64;
                    let (id, z) = push(fill, top, cells, base + lc, base + col, t);
                    cells[base + q] = id;
                    top[base + q] = z;
                }
            }
            last = Some(col);
        }
    }
    // Along columns (y), on the row-filled grid.
    let mut last_row = vec![usize::MAX; nx];
    for row in 0..grid.ny {
        for col in 0..nx {
            let s = row * nx + col;
            if cells[s] == u32::MAX {
                continue;
            }
            let lr = last_row[col];
            if lr != usize::MAX && row - lr > 1 && row - lr - 1 <= g {
                for q in lr + 1..row {
                    let t = (q - lr) as f64 / (row - lr) as f64;
                    let (id, z) = push(fill, top, cells, lr * nx + col, s, t);
                    cells[q * nx + col] = id;
                    top[q * nx + col] = z;
                }
            }
            last_row[col] = row;
        }
    }
}
