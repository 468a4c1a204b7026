//! The test oracle of [`column_grid`]: the rule [`ColumnRule::Highest`] and gap filling
//! written plainly on a dense `u32` index over the kept points' exact bounds, from 64-bit
//! keys.

use super::general::{bounds_inside, inside_limits};
use super::*;

/// [`resample_keys`] under [`ColumnRule::Highest`] on a dense index, gap filling included:
/// what [`column_grid`] must give, as a grid cloud. Panics when the kept points' bounds are
/// too large for a dense index (the oracle is for the inputs [`column_grid`] takes).
pub(super) fn resample_keys_dense(
    cloud: &Cloud,
    keys: &[[i64; 3]],
    limits: Option<[i64; 4]>,
    p: &ResampleParams,
    eye: Option<Eye>,
) -> GridCloud {
    assert_eq!(p.columns, ColumnRule::Highest);
    let inside = |k: &[i64; 3]| inside_limits(k, limits);
    let mut out = GridCloud {
        delta_m: p.delta_m,
        ..GridCloud::default()
    };
    let Some(b) = bounds_inside(keys, limits) else {
        return out;
    };
    let ColumnIndex::Dense {
        x0,
        y0,
        nx,
        ny,
        mut cells,
    } = ColumnIndex::new(b, keys.len())
    else {
        panic!("the oracle takes extents a dense index holds");
    };
    let grid = DenseGrid { x0, y0, nx, ny };
    highest_dense(
        cloud,
        keys,
        inside,
        &grid,
        &mut cells,
        &Bridge::new(p, eye),
        &mut out,
    );
    out
}

/// The column rule [`ColumnRule::Highest`] on a dense array, gap filling, and the output in
/// row-major column order.
///
/// Each column's top z is kept beside its payload, so neither the comparison, the
/// interpolation nor the output reads the (pixel-ordered, 24-byte) keys again in grid
/// order — those scattered reads were most of this stage's time.
fn highest_dense(
    cloud: &Cloud,
    keys: &[[i64; 3]],
    inside: impl Fn(&[i64; 3]) -> bool,
    g: &DenseGrid,
    cells: &mut [u32],
    bridge: &Bridge,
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
    let mut fill = Filled::new(keys.len());
    if bridge.any() {
        fill_gaps(cloud, g, cells, &mut top, &mut fill, bridge);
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
fn fill_gaps(
    cloud: &Cloud,
    grid: &DenseGrid,
    cells: &mut [u32],
    top: &mut [i64],
    fill: &mut Filled,
    bridge: &Bridge,
) {
    let nx = grid.nx;
    let key = |top: &[i64], col: usize, row: usize| {
        [
            grid.x0 + col as i64,
            grid.y0 + row as i64,
            top[row * nx + col],
        ]
    };
    // Interpolate between the columns at slots `a` and `b`, fraction `t` from `a`.
    let push = |fill: &mut Filled, top: &[i64], cells: &[u32], a: usize, b: usize, t: f64| {
        let (ca, ea) = fill.colour(cloud, cells[a]);
        let (cb, eb) = fill.colour(cloud, cells[b]);
        let (za, zb) = (top[a], top[b]);
        let z = (za as f64 + t * (zb - za) as f64).round() as i64;
        let id = fill.push(
            if t < 0.5 { ca } else { cb },
            ea + t as f32 * (eb - ea),
            NO_OCCLUDER,
        );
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
                && bridge.bridges(col - lc - 1, key(top, lc, row), key(top, col, row))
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
            if lr != usize::MAX
                && row - lr > 1
                && bridge.bridges(row - lr - 1, key(top, col, lr), key(top, col, row))
            {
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
