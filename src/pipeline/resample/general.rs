//! Grid clouds from 64-bit keys, for what the dense column arrays ([`column_grid`]) do not
//! take: the rule [`ColumnRule::Every`], and [`ColumnRule::Highest`] on clouds whose
//! columns within the limits span too many cells for a dense array (stereo outliers many
//! metres out) — a column index, the highest point per column, no gap filling.

use super::*;

/// [`resample`] from precomputed [`grid_keys`], for the inputs of the module docs (the
/// pipeline calls [`column_grid`] first); other inputs give the same points as there,
/// without gap filling.
pub fn resample_keys(
    cloud: &Cloud,
    keys: &[[i64; 3]],
    limits: Option<[i64; 4]>,
    p: &ResampleParams,
) -> GridCloud {
    let d = p.delta_m;
    let inside = |k: &[i64; 3]| inside_limits(k, limits);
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
            let Some(b) = bounds_inside(keys, limits) else {
                return out;
            };
            let mut idx = ColumnIndex::new(b, keys.len());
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

/// Whether key `k` lies inside `limits` (xy key bounds, inclusive; `None`: everywhere).
#[inline]
pub(super) fn inside_limits(k: &[i64; 3], limits: Option<[i64; 4]>) -> bool {
    limits.is_none_or(|b| k[0] >= b[0] && k[1] >= b[1] && k[0] <= b[2] && k[1] <= b[3])
}

/// The xy bounds `[min_x, min_y, max_x, max_y]` of the keys inside `limits`, if any.
pub(super) fn bounds_inside(keys: &[[i64; 3]], limits: Option<[i64; 4]>) -> Option<[i64; 4]> {
    keys.iter()
        .filter(|k| inside_limits(k, limits))
        .map(|k| [k[0], k[1], k[0], k[1]])
        .reduce(|a, b| {
            [
                a[0].min(b[0]),
                a[1].min(b[1]),
                a[2].max(b[2]),
                a[3].max(b[3]),
            ]
        })
}
