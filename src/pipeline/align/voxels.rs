//! The alignment's voxels: centroids of the masked points per voxel, and the season
//! mask's soil away from plants.

use rayon::prelude::*;

use super::AlignMask;
use crate::pipeline::cloud::Cloud;
use crate::pipeline::keys::{KeyMap, cell, key_map};

/// Cell of the plant-buffer grid, metres.
const BUFFER_CELL_M: f64 = 0.01;
/// Soil points within this many buffer cells (xy) of a plant point are left out.
const BUFFER_CELLS: i64 = 3;

/// The soil points of a season pair ([`AlignMask::SoilOnly`]) that are not within 3 cm (in
/// xy) of a plant point: stereo matching fattens leaf edges onto the soil beside them, and
/// leaves in shade or browned by blight next to green ones read as soil by colour. Both move
/// between scans and would pull the fit along the rows.
fn soil_away_from_plants(cloud: &Cloud) -> Cloud {
    let cell = |v: f64| (v / BUFFER_CELL_M).floor() as i64;
    let green: Vec<(i64, i64)> = cloud
        .xyz
        .iter()
        .zip(&cloud.exgr)
        .filter(|(_, e)| **e >= 0.0)
        .map(|(p, _)| (cell(p[0]), cell(p[1])))
        .collect();
    let soil = |p: &[f64; 3], e: f32| AlignMask::SoilOnly.keeps(*p, e);
    let (mut x0, mut y0, mut x1, mut y1) = (i64::MAX, i64::MAX, i64::MIN, i64::MIN);
    for &(x, y) in &green {
        (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
    }
    let r = BUFFER_CELLS;
    // In i128: with no green point the bounds are still i64::MAX/MIN, and outliers' cells
    // can be far apart; neither may overflow (the size test below turns both away).
    let span = |lo: i64, hi: i64| {
        (i128::from(hi) - i128::from(lo) + 1 + 2 * i128::from(r)).clamp(0, i128::from(u64::MAX))
            as u64
    };
    let (w, h) = (span(x0, x1), span(y0, y1));
    // A buffer grid only where plants are, and of a sane size (outliers far away: no buffer).
    let buffer = (!green.is_empty() && w.saturating_mul(h) <= 1 << 24).then(|| {
        let (w, h) = (w as usize, h as usize);
        let mut on = vec![false; w * h];
        for &(x, y) in &green {
            on[(y - y0 + r) as usize * w + (x - x0 + r) as usize] = true;
        }
        // Separable square dilation by r cells.
        let mut rows = vec![false; w * h];
        for j in 0..h {
            for i in 0..w {
                if on[j * w + i] {
                    let (a, b) = (i.saturating_sub(r as usize), (i + r as usize + 1).min(w));
                    rows[j * w + a..j * w + b].fill(true);
                }
            }
        }
        let mut out = vec![false; w * h];
        for j in 0..h {
            for i in 0..w {
                if rows[j * w + i] {
                    for jj in j.saturating_sub(r as usize)..(j + r as usize + 1).min(h) {
                        out[jj * w + i] = true;
                    }
                }
            }
        }
        (out, w, h)
    });
    let near_plant = |p: &[f64; 3]| {
        buffer.as_ref().is_some_and(|(b, w, h)| {
            let (i, j) = (cell(p[0]) - x0 + r, cell(p[1]) - y0 + r);
            i >= 0
                && j >= 0
                && (i as usize) < *w
                && (j as usize) < *h
                && b[j as usize * w + i as usize]
        })
    };
    let mut out = Cloud::default();
    for ((p, c), &e) in cloud.xyz.iter().zip(&cloud.rgb).zip(&cloud.exgr) {
        if soil(p, e) && !near_plant(p) {
            out.xyz.push(*p);
            out.rgb.push(*c);
            out.exgr.push(e);
        }
    }
    out
}

/// Centroids of the occupied `voxel`-sized cells of the masked points, in key order
/// (x, then y, then z).
///
/// A full frame's cloud spans ~10⁵ voxels, so the cells are indexed densely over the
/// masked points' key bounds (a counting sort: count, number the occupied cells in key
/// order, accumulate) instead of hashing each of the ~5·10⁵ points; extents too large for
/// that (outliers far away) fall back to hash maps. Each voxel's sum runs over its points
/// in cloud order, whatever the thread count.
pub fn voxel_average(cloud: &Cloud, mask: AlignMask, voxel: f64) -> Vec<[f64; 3]> {
    if mask == AlignMask::SoilOnly {
        return voxel_average(&soil_away_from_plants(cloud), AlignMask::All, voxel);
    }
    const NONE: u32 = u32::MAX;
    // Key bounds from the coordinate bounds (floor is monotone); min/max are exact in any
    // reduction order.
    // A plain loop per block: `if v < lo` is one instruction where `f64::min` (which
    // passes NaN over) is several; the cloud's coordinates are finite.
    let none = || ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    let (lo, hi) = cloud
        .xyz
        .par_chunks(8192)
        .zip(cloud.exgr.par_chunks(8192))
        .map(|(ps, es)| {
            let (mut lo, mut hi) = none();
            for (p, &e) in ps.iter().zip(es) {
                if !mask.keeps(*p, e) {
                    continue;
                }
                for a in 0..3 {
                    lo[a] = if p[a] < lo[a] { p[a] } else { lo[a] };
                    hi[a] = if p[a] > hi[a] { p[a] } else { hi[a] };
                }
            }
            (lo, hi)
        })
        .reduce(none, |a, b| {
            (
                std::array::from_fn(|i| a.0[i].min(b.0[i])),
                std::array::from_fn(|i| a.1[i].max(b.1[i])),
            )
        });
    if !(lo[0] <= hi[0] && lo[1] <= hi[1] && lo[2] <= hi[2]) {
        return Vec::new(); // no masked point
    }
    let k0 = lo.map(|v| cell(v, 0.0, voxel));
    let k1 = hi.map(|v| cell(v, 0.0, voxel));
    let ext: Vec<u128> = (0..3)
        .map(|a| (k1[a] as i128 - k0[a] as i128 + 1) as u128)
        .collect();
    let cells = ext[0].saturating_mul(ext[1]).saturating_mul(ext[2]);
    if cells > (2 * cloud.len() as u128).max(1 << 20) {
        return voxel_average_sparse(cloud, mask, voxel);
    }
    let (ny, nz) = (ext[1] as usize, ext[2] as usize);
    // Row-major in (x, y, z): the linear index sorts like the key.
    let lin: Vec<u32> = cloud
        .xyz
        .par_iter()
        .zip(cloud.exgr.par_iter())
        .with_min_len(8192)
        .map(|(p, &e)| {
            if !mask.keeps(*p, e) {
                return NONE;
            }
            let i = (cell(p[0], 0.0, voxel) - k0[0]) as usize;
            let j = (cell(p[1], 0.0, voxel) - k0[1]) as usize;
            let k = (cell(p[2], 0.0, voxel) - k0[2]) as usize;
            ((i * ny + j) * nz + k) as u32
        })
        .collect();
    let mut id = vec![0u32; cells as usize];
    for &l in &lin {
        if l != NONE {
            id[l as usize] = 1;
        }
    }
    let mut occupied = 0u32;
    for v in id.iter_mut() {
        if *v != 0 {
            *v = occupied;
            occupied += 1;
        } else {
            *v = NONE;
        }
    }
    let mut acc = vec![([0.0f64; 3], 0u32); occupied as usize];
    for (&l, p) in lin.iter().zip(&cloud.xyz) {
        if l == NONE {
            continue;
        }
        let a = &mut acc[id[l as usize] as usize];
        a.0[0] += p[0];
        a.0[1] += p[1];
        a.0[2] += p[2];
        a.1 += 1;
    }
    acc.into_iter()
        .map(|(s, n)| s.map(|v| v / f64::from(n)))
        .collect()
}

/// [`voxel_average`] through hash maps, for extents too large for the dense index.
///
/// Fixed chunks are accumulated in parallel and merged in chunk order, so the sums (and
/// the centroids) are the same for any thread count.
fn voxel_average_sparse(cloud: &Cloud, mask: AlignMask, voxel: f64) -> Vec<[f64; 3]> {
    const CHUNK: usize = 1 << 16;
    type Acc = KeyMap<[i64; 3], ([f64; 3], u32)>;
    let parts: Vec<Acc> = cloud
        .xyz
        .par_chunks(CHUNK)
        .zip(cloud.exgr.par_chunks(CHUNK))
        .map(|(xs, es)| {
            let mut acc: Acc = key_map(xs.len() / 8 + 16);
            for (p, &e) in xs.iter().zip(es) {
                if !mask.keeps(*p, e) {
                    continue;
                }
                let k = [
                    cell(p[0], 0.0, voxel),
                    cell(p[1], 0.0, voxel),
                    cell(p[2], 0.0, voxel),
                ];
                let a = acc.entry(k).or_insert(([0.0; 3], 0));
                a.0[0] += p[0];
                a.0[1] += p[1];
                a.0[2] += p[2];
                a.1 += 1;
            }
            acc
        })
        .collect();
    let mut cells: Vec<([i64; 3], [f64; 3], u32)> = Vec::new();
    {
        let mut acc: Acc = key_map(cloud.len() / 16 + 16);
        for part in parts {
            // Merge each part's entries in key order: deterministic whatever the map layout.
            let mut entries: Vec<_> = part.into_iter().collect();
            entries.sort_unstable_by_key(|e| e.0);
            for (k, (s, n)) in entries {
                let a = acc.entry(k).or_insert(([0.0; 3], 0));
                a.0[0] += s[0];
                a.0[1] += s[1];
                a.0[2] += s[2];
                a.1 += n;
            }
        }
        cells.extend(acc.into_iter().map(|(k, (s, n))| (k, s, n)));
    }
    cells.sort_unstable_by_key(|c| c.0);
    cells
        .into_iter()
        .map(|(_, s, n)| s.map(|v| v / f64::from(n)))
        .collect()
}
