//! The horizontal shift between two frames from the soil's texture (not in the report).
//!
//! # Method
//!
//! Soil geometry leaves the along-row shift free on ridges and every horizontal direction on
//! flat soil, but clods, stones, cracks and residue are visible in the colour image. So:
//!
//! 1. **Ground-projected images.** Each cloud's soil points (ExGR below the soil threshold,
//!    within [`TextureParams::max_height_m`] of its ground plane: no leaves, no robot parts)
//!    are averaged to a luminance raster on the fixed frame's ground plane, the moving one
//!    through the initial transform (which carries the heading), at
//!    [`TextureParams::cell_m`] and four times coarser.
//! 2. **High-pass.** Each raster less its local mean over ±[`TextureParams::highpass_m`],
//!    divided by its local spread: shading, vignetting and a week's change of light become
//!    flat, texture stays.
//! 3. **Masked normalised cross-correlation** (Lewis 1995; masked as Padfield 2012: only
//!    cells valid in both count, so holes from plants and missing depth make no false edges)
//!    for every integer shift within the search window — on the coarse raster first when the
//!    window is wider than ±[`FINE_RADIUS`] fine cells, then on the fine one within
//!    ±[`FINE_RADIUS`] cells of the coarse peak; a parabola through the peak and its
//!    neighbours gives the sub-cell shift.
//! 4. **Is the peak real?** The peak-to-sidelobe ratio `PSR = (p₁ − μ)/σ` of the fine
//!    surface outside ±2 cells of the peak (Bolme et al. 2010: below 7 a correlation tracker
//!    has lost its target) must reach [`TextureParams::min_psr`], and the shifted images must
//!    overlap on [`TextureParams::min_overlap`] of the smaller one. Where the window holds the
//!    peak ± one plant spacing along the rows and the correlation there is nearly as high
//!    (a periodic field), the along-row shift is **ambiguous**: texture then says nothing of y.
//!
//! The shift's σ is taken as half a fine cell, scaled by `√(min_psr / PSR)` — a sharper peak
//! is better placed; a heuristic, not a derived bound. A peak only just above the threshold
//! is as often a wrong one (canopy shade, a few furrows of soil) as a right one, so there the
//! σ grows as `margin / (PSR − min_psr)` ([`TextureParams::clear_psr_margin`]) and the texture
//! fades into the other sources instead of switching on at a cliff. Measured through
//! `haulm volume` on two seasons' season pairs (ridged-rtk seed 5, rows-97 seed 4; true error
//! at the scan's ground origin): PSR 7–9, median 7–13 mm and up to 91 mm, where the old σ
//! claimed 6 mm; PSR 9–12, 4–5 mm, up to 18; PSR ≥ 12, 2–4 mm, up to 15.
//!
//! # Frames and units
//!
//! Ground frames, metres: the shift is added to the initial transform's translation in the
//! fixed frame (x right, y forward).

use nalgebra::{Isometry3, Matrix4};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::cloud::{Cloud, apply};
use super::keys::floor_i64;

/// Texture registration parameters (not in the report; see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TextureParams {
    /// Use texture for sample pairs (`run_pair`). Default true.
    pub pairs: bool,
    /// Use texture for season pairs (scan against its bare-soil reference, weeks apart).
    /// Default true: along the ridges soil geometry is blind and two RTK fixes leave about
    /// 2 cm (σ) there, a plot window's worth at the 5 cm tail; the soil's clods and stones fix
    /// it where they survived the weeks. Rain, crusting and shade change them: the PSR test
    /// then refuses the peak and the GNSS holds, and the search never leaves the GNSS's 3σ.
    pub season: bool,
    /// Fine raster cell, metres. Default 0.012 (four pixels at 1.7 m: clods and stones are
    /// centimetres across).
    pub cell_m: f64,
    /// Half-width of the high-pass window, metres. Default 0.05.
    pub highpass_m: f64,
    /// Soil points above the ground plane by more than this are left out, metres.
    /// Default 0.1 (ridge crests stand up to this over the mean plane; leaves and robot parts
    /// are higher).
    pub max_height_m: f64,
    /// Smallest peak-to-sidelobe ratio of an accepted shift. Default 7.
    pub min_psr: f64,
    /// PSR above [`TextureParams::min_psr`] at which a peak counts as clear: closer to the
    /// threshold its σ grows as `clear_psr_margin / (PSR − min_psr)` half-cells. Default 3.5
    /// (the σ is then the sharp-peak one from PSR ≈ 11 up; see the module docs).
    pub clear_psr_margin: f64,
    /// Smallest overlap of the shifted rasters, as a share of the smaller one's valid cells.
    /// Default 0.3.
    pub min_overlap: f64,
    /// Plant spacing along the rows, metres: the period a planted field repeats with.
    /// Default 0.33 (report section 2).
    pub period_m: f64,
    /// A correlation at ± one period at least this share of the peak's makes the along-row
    /// shift ambiguous. Default 0.9.
    pub max_alias_ratio: f64,
}

impl Default for TextureParams {
    fn default() -> Self {
        TextureParams {
            pairs: true,
            season: true,
            cell_m: 0.012,
            highpass_m: 0.05,
            max_height_m: 0.1,
            min_psr: 7.0,
            clear_psr_margin: 3.5,
            min_overlap: 0.3,
            period_m: 0.33,
            max_alias_ratio: 0.9,
        }
    }
}

/// What the texture said.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TextureReport {
    /// Shift to add to the initial transform's translation, metres (zero when rejected).
    pub shift_m: [f64; 2],
    /// σ of x and of y, metres (∞ for an axis the texture does not fix).
    pub sigma_m: [f64; 2],
    /// Peak normalised correlation.
    pub peak: f64,
    /// Peak-to-sidelobe ratio.
    pub psr: f64,
    /// Cells that overlapped at the peak.
    pub overlap_cells: usize,
    /// Where the overlap's texture lies: the centroid of its cells at the peak, weighted by
    /// their high-passed energy, in the fixed frame (the moving cloud at the initial
    /// transform), metres; NaN when rejected. The shift is that point's: a rotation left to
    /// the ICP turns about it.
    #[serde(default = "nan2")]
    pub centroid_m: [f64; 2],
    /// Whether the correlation one plant spacing along the rows is nearly the peak's.
    pub ambiguous_along_rows: bool,
    /// Whether the shift is used.
    pub accepted: bool,
    /// Why not, when it is not.
    pub note: String,
}

fn nan2() -> [f64; 2] {
    [f64::NAN; 2]
}

impl TextureReport {
    fn rejected(note: String) -> Self {
        TextureReport {
            shift_m: [0.0; 2],
            sigma_m: [f64::INFINITY; 2],
            peak: f64::NAN,
            psr: f64::NAN,
            overlap_cells: 0,
            centroid_m: nan2(),
            ambiguous_along_rows: false,
            accepted: false,
            note,
        }
    }
}

/// Fine-level search radius around the coarse peak, cells.
pub const FINE_RADIUS: i64 = 10;

/// A raster of high-passed luminance on the fixed ground frame.
#[derive(Debug, Clone)]
pub struct Raster {
    x0: i64,
    y0: i64,
    w: usize,
    h: usize,
    /// High-passed value, NaN where empty.
    v: Vec<f32>,
    valid: usize,
}

impl Raster {
    /// A raster of `v` (row-major, `w × h`, NaN where empty) at cell `(x0, y0)`.
    fn new(x0: i64, y0: i64, w: usize, h: usize, v: Vec<f32>) -> Raster {
        let valid = v.iter().filter(|x| !x.is_nan()).count();
        Raster {
            x0,
            y0,
            w,
            h,
            v,
            valid,
        }
    }
}

/// The fixed frame's raster for [`register_onto`]: it does not depend on the moving frame,
/// so a season plot's reference is rastered once for all its scans. `None`: no soil
/// texture in view.
pub fn fixed_raster(fixed: &Cloud, p: &TextureParams) -> Option<Raster> {
    raster(fixed, &Matrix4::identity(), p.cell_m, p)
}

/// Mean luminance per cell of the soil points of `cloud` under `m`, high-passed.
fn raster(cloud: &Cloud, m: &Matrix4<f64>, cell: f64, p: &TextureParams) -> Option<Raster> {
    let pts: Vec<(i64, i64, f32)> = cloud
        .xyz
        .par_iter()
        .zip(cloud.rgb.par_iter())
        .zip(cloud.exgr.par_iter())
        .with_min_len(8192)
        .filter(|((q, _), e)| **e < 0.0 && q[2].abs() <= p.max_height_m)
        .map(|((q, c), _)| {
            let r = apply(m, *q);
            let l = 0.299 * f32::from(c[0]) + 0.587 * f32::from(c[1]) + 0.114 * f32::from(c[2]);
            (floor_i64(r[0] / cell), floor_i64(r[1] / cell), l)
        })
        .collect();
    let (mut x0, mut y0, mut x1, mut y1) = (i64::MAX, i64::MAX, i64::MIN, i64::MIN);
    for &(x, y, _) in &pts {
        (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
    }
    if pts.is_empty() {
        return None;
    }
    let (w, h) = ((x1 - x0 + 1) as usize, (y1 - y0 + 1) as usize);
    // A frame's footprint is a few metres: anything larger is outliers, not soil.
    if w.saturating_mul(h) > 1 << 22 {
        return None;
    }
    let mut sum = vec![0f32; w * h];
    let mut n = vec![0u32; w * h];
    for &(x, y, l) in &pts {
        let k = (y - y0) as usize * w + (x - x0) as usize;
        sum[k] += l;
        n[k] += 1;
    }
    let mean: Vec<f32> = sum
        .iter()
        .zip(&n)
        .map(|(&s, &c)| if c > 0 { s / c as f32 } else { f32::NAN })
        .collect();
    let r = (p.highpass_m / cell).round().max(1.0) as usize;
    let v = highpass(&mean, w, h, r);
    Some(Raster::new(x0, y0, w, h, v))
}

/// `(a − local mean) / local spread` over a (2r+1)² box of valid cells (integral images).
fn highpass(a: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    let (w1, h1) = (w + 1, h + 1);
    let mut s = vec![0f64; w1 * h1];
    let mut s2 = vec![0f64; w1 * h1];
    let mut c = vec![0f64; w1 * h1];
    for y in 0..h {
        for x in 0..w {
            let v = a[y * w + x];
            let (vv, cc) = if v.is_nan() {
                (0.0, 0.0)
            } else {
                (f64::from(v), 1.0)
            };
            let k = (y + 1) * w1 + x + 1;
            s[k] = vv + s[k - 1] + s[k - w1] - s[k - w1 - 1];
            s2[k] = vv * vv + s2[k - 1] + s2[k - w1] - s2[k - w1 - 1];
            c[k] = cc + c[k - 1] + c[k - w1] - c[k - w1 - 1];
        }
    }
    let boxed = |t: &[f64], xa: usize, ya: usize, xb: usize, yb: usize| {
        t[yb * w1 + xb] - t[ya * w1 + xb] - t[yb * w1 + xa] + t[ya * w1 + xa]
    };
    (0..h * w)
        .into_par_iter()
        .with_min_len(4096)
        .map(|k| {
            let (x, y) = (k % w, k / w);
            let v = a[k];
            if v.is_nan() {
                return f32::NAN;
            }
            let (xa, ya) = (x.saturating_sub(r), y.saturating_sub(r));
            let (xb, yb) = ((x + r + 1).min(w), (y + r + 1).min(h));
            let n = boxed(&c, xa, ya, xb, yb);
            if n < 4.0 {
                return f32::NAN;
            }
            let m = boxed(&s, xa, ya, xb, yb) / n;
            let var = boxed(&s2, xa, ya, xb, yb) / n - m * m;
            // A flat patch (no texture) carries no shift; a floor keeps it from blowing up.
            let sd = var.max(0.0).sqrt().max(1.0);
            ((f64::from(v) - m) / sd) as f32
        })
        .collect()
}

/// Halve the resolution `f` times (mean of valid children).
fn coarsen(r: &Raster, f: i64) -> Raster {
    let x0 = r.x0.div_euclid(f);
    let y0 = r.y0.div_euclid(f);
    let x1 = (r.x0 + r.w as i64 - 1).div_euclid(f);
    let y1 = (r.y0 + r.h as i64 - 1).div_euclid(f);
    let (w, h) = ((x1 - x0 + 1) as usize, (y1 - y0 + 1) as usize);
    let mut s = vec![0f32; w * h];
    let mut n = vec![0u32; w * h];
    for j in 0..r.h {
        for i in 0..r.w {
            let v = r.v[j * r.w + i];
            if v.is_nan() {
                continue;
            }
            let cx = (r.x0 + i as i64).div_euclid(f) - x0;
            let cy = (r.y0 + j as i64).div_euclid(f) - y0;
            let k = cy as usize * w + cx as usize;
            s[k] += v;
            n[k] += 1;
        }
    }
    // At least a quarter of the children: a coarse cell of one fine cell is noise.
    let need = ((f * f) / 4).max(1) as u32;
    let v: Vec<f32> = s
        .iter()
        .zip(&n)
        .map(|(&a, &c)| if c >= need { a / c as f32 } else { f32::NAN })
        .collect();
    Raster::new(x0, y0, w, h, v)
}

/// Masked NCC of `mv` shifted by (dx, dy) cells against `fx`; (ncc, overlap).
fn ncc(mv: &Raster, fx: &Raster, dx: i64, dy: i64) -> (f64, usize) {
    let (mut n, mut sa, mut sb, mut saa, mut sbb, mut sab) = (0usize, 0.0, 0.0, 0.0, 0.0, 0.0);
    if !overlap(mv, fx, dx, dy, |_, _, a, b| {
        let (a, b) = (f64::from(a), f64::from(b));
        n += 1;
        sa += a;
        sb += b;
        saa += a * a;
        sbb += b * b;
        sab += a * b;
    }) {
        return (f64::NAN, 0);
    }
    ncc_of(&[n as f64, sa, sb, saa, sbb, sab])
}

/// Visit the cells where `mv`, shifted by `(dx, dy)`, and `fx` both hold a value, in `mv`'s
/// row-major order: `f(i, j, a, b)` with `(i, j)` the cell in `mv` and `a`, `b` the two
/// values. `false` when the rasters' extents do not overlap at all.
fn overlap(
    mv: &Raster,
    fx: &Raster,
    dx: i64,
    dy: i64,
    mut f: impl FnMut(i64, i64, f32, f32),
) -> bool {
    // Rows of the moving raster whose shifted row lies in the fixed one.
    let ja = (fx.y0 - dy - mv.y0).max(0);
    let jb = (fx.y0 + fx.h as i64 - dy - mv.y0).min(mv.h as i64);
    let ia = (fx.x0 - dx - mv.x0).max(0);
    let ib = (fx.x0 + fx.w as i64 - dx - mv.x0).min(mv.w as i64);
    if ja >= jb || ia >= ib {
        return false;
    }
    let off = mv.x0 + dx - fx.x0;
    for j in ja..jb {
        let fj = (mv.y0 + j + dy - fx.y0) as usize;
        let mrow = &mv.v[j as usize * mv.w..(j as usize + 1) * mv.w];
        let frow = &fx.v[fj * fx.w..(fj + 1) * fx.w];
        for i in ia..ib {
            let (a, b) = (mrow[i as usize], frow[(i + off) as usize]);
            if !a.is_nan() && !b.is_nan() {
                f(i, j, a, b);
            }
        }
    }
    true
}

/// The centroid of the cells of `mv` that overlap `fx` at shift `(dx, dy)`, weighted by
/// their high-passed energy in both rasters, in metres at `mv`'s own placement.
fn overlap_centroid(mv: &Raster, fx: &Raster, dx: i64, dy: i64, cell: f64) -> [f64; 2] {
    let (mut w, mut sx, mut sy) = (0.0, 0.0, 0.0);
    overlap(mv, fx, dx, dy, |i, j, a, b| {
        let e = f64::from(a * a + b * b);
        w += e;
        sx += e * (mv.x0 + i) as f64;
        sy += e * (mv.y0 + j) as f64;
    });
    if w > 0.0 {
        [(sx / w + 0.5) * cell, (sy / w + 0.5) * cell]
    } else {
        nan2()
    }
}

/// NCC over a square of shifts around `centre` (radius `r` cells); row-major in (dy, dx).
///
/// [`ncc`] of every shift, bit for bit, computed [`LANES`] shifts along x at once: the
/// fixed raster is padded with empty cells to cover every shift, its values, squares and
/// validity stored as `f64` with 0 where empty, and each valid moving cell adds its
/// products to the lanes' sums. An empty cell adds an exact zero (a sum that starts at +0
/// never becomes −0), and every lane meets the cells in [`ncc`]'s row-major order, so the
/// sums are those of [`ncc`]'s branches.
fn surface(mv: &Raster, fx: &Raster, centre: (i64, i64), r: i64) -> Vec<(i64, i64, f64, usize)> {
    let groups = ((2 * r + 1) as usize).div_ceil(LANES);
    let (dx0, dy0) = (centre.0 - r, centre.1 - r);
    // The padded fixed raster: column c is fixed x `mv.x0 + dx0 + c`, row q is fixed y
    // `mv.y0 + dy0 + q`, wide enough for every lane of every group.
    let pw = mv.w + groups * LANES;
    let ph = mv.h + 2 * r as usize + 1;
    let mut fb = vec![[0f64; 3]; pw * ph];
    for q in 0..ph {
        let y = mv.y0 + dy0 + q as i64 - fx.y0;
        if y < 0 || y >= fx.h as i64 {
            continue;
        }
        for c in 0..pw {
            let x = mv.x0 + dx0 + c as i64 - fx.x0;
            if x < 0 || x >= fx.w as i64 {
                continue;
            }
            let b = fx.v[y as usize * fx.w + x as usize];
            if !b.is_nan() {
                let b = f64::from(b);
                fb[q * pw + c] = [b, b * b, 1.0];
            }
        }
    }
    // The valid moving cells in row-major order: (row, column, a, a²).
    let cells: Vec<(usize, usize, f64, f64)> = (0..mv.h)
        .flat_map(|j| (0..mv.w).map(move |i| (j, i)))
        .filter_map(|(j, i)| {
            let a = mv.v[j * mv.w + i];
            (!a.is_nan()).then(|| {
                let a = f64::from(a);
                (j, i, a, a * a)
            })
        })
        .collect();
    let rows: Vec<Vec<(i64, i64, f64, usize)>> = (0..=2 * r)
        .into_par_iter()
        .map(|oy| {
            let mut row = Vec::with_capacity(groups * LANES);
            for g in 0..groups {
                let ox = g * LANES;
                let mut acc = [[0f64; 6]; LANES];
                for &(j, i, a, aa) in &cells {
                    let at = (j + oy as usize) * pw + i + ox;
                    let b: &[[f64; 3]; LANES] = fb[at..at + LANES].try_into().expect("lanes");
                    for k in 0..LANES {
                        let [bv, bb, ok] = b[k];
                        let s = &mut acc[k];
                        s[0] += ok;
                        s[1] += a * ok;
                        s[2] += bv;
                        s[3] += aa * ok;
                        s[4] += bb;
                        s[5] += a * bv;
                    }
                }
                for (k, s) in acc.iter().enumerate() {
                    let dx = (ox + k) as i64;
                    if dx <= 2 * r {
                        let (c, n) = ncc_of(s);
                        row.push((dx0 + dx, dy0 + oy, c, n));
                    }
                }
            }
            row
        })
        .collect();
    rows.into_iter().flatten().collect()
}

/// Shifts along x one pass of [`surface`] correlates at once.
const LANES: usize = 4;

/// [`ncc`]'s result from its sums `[n, Σa, Σb, Σa², Σb², Σab]`.
fn ncc_of(s: &[f64; 6]) -> (f64, usize) {
    let n = s[0] as usize;
    let (sa, sb, saa, sbb, sab) = (s[1], s[2], s[3], s[4], s[5]);
    if n < 16 {
        return (f64::NAN, n);
    }
    let nf = n as f64;
    let cov = sab - sa * sb / nf;
    let va = saa - sa * sa / nf;
    let vb = sbb - sb * sb / nf;
    if va <= 0.0 || vb <= 0.0 {
        return (f64::NAN, n);
    }
    (cov / (va * vb).sqrt(), n)
}

/// The best finite entry of a surface whose overlap is at least `min_n`.
fn peak(s: &[(i64, i64, f64, usize)], min_n: usize) -> Option<(i64, i64, f64, usize)> {
    s.iter().filter(|e| e.2.is_finite() && e.3 >= min_n).fold(
        None,
        |b: Option<(i64, i64, f64, usize)>, e| match b {
            Some(b) if b.2 >= e.2 => Some(b),
            _ => Some(*e),
        },
    )
}

/// Peak-to-sidelobe ratio of a surface whose peak `p1` is at (dx, dy): sidelobes outside
/// ±2 cells of it.
fn psr_of(s: &[(i64, i64, f64, usize)], dx: i64, dy: i64, p1: f64) -> f64 {
    let side: Vec<f64> = s
        .iter()
        .filter(|e| e.2.is_finite() && ((e.0 - dx).abs() > 2 || (e.1 - dy).abs() > 2))
        .map(|e| e.2)
        .collect();
    if side.len() < 8 {
        return f64::NAN;
    }
    let mu = side.iter().sum::<f64>() / side.len() as f64;
    let var = side.iter().map(|v| (v - mu) * (v - mu)).sum::<f64>() / side.len() as f64;
    (p1 - mu) / var.sqrt().max(1e-9)
}

/// Sub-cell offset of a parabola through (−1, a), (0, b), (1, c), within ±0.5.
fn parabola(a: f64, b: f64, c: f64) -> f64 {
    let d = a - 2.0 * b + c;
    if d.is_nan() || d >= 0.0 || !a.is_finite() || !c.is_finite() {
        return 0.0;
    }
    (0.5 * (a - c) / d).clamp(-0.5, 0.5)
}

/// σ of an accepted peak's shift, metres (module docs): half a fine cell, scaled by the
/// peak's sharpness, and growing near the PSR threshold where wrong peaks are common.
pub fn shift_sigma(psr: f64, p: &TextureParams) -> f64 {
    let sharp = (p.min_psr / psr).sqrt();
    let marginal = p.clear_psr_margin / (psr - p.min_psr);
    0.5 * p.cell_m * sharp.max(marginal)
}

/// The texture's shift of `moving` (under `init`) onto `fixed` within ±`window_m`.
pub fn register(
    moving: &Cloud,
    fixed: &Cloud,
    init: &Isometry3<f64>,
    window_m: f64,
    p: &TextureParams,
) -> TextureReport {
    let (rm, rf) = rayon::join(
        || raster(moving, &init.to_homogeneous(), p.cell_m, p),
        || fixed_raster(fixed, p),
    );
    match (rm, rf) {
        (Some(rm), Some(rf)) => register_rasters(&rm, &rf, window_m, p),
        _ => TextureReport::rejected("no soil texture in view".into()),
    }
}

/// [`register`] onto a fixed frame rastered once ([`fixed_raster`] with the same `p`): the
/// same report, bit for bit.
pub fn register_onto(
    moving: &Cloud,
    fixed: Option<&Raster>,
    init: &Isometry3<f64>,
    window_m: f64,
    p: &TextureParams,
) -> TextureReport {
    match (fixed, raster(moving, &init.to_homogeneous(), p.cell_m, p)) {
        (Some(rf), Some(rm)) => register_rasters(&rm, rf, window_m, p),
        _ => TextureReport::rejected("no soil texture in view".into()),
    }
}

/// The search of [`register`] on the two rasters.
fn register_rasters(rm: &Raster, rf: &Raster, window_m: f64, p: &TextureParams) -> TextureReport {
    let cell = p.cell_m;
    let min_n = ((p.min_overlap * rm.valid.min(rf.valid) as f64) as usize).max(64);
    // A window wider than the fine search is searched on the coarse raster first, then
    // refined on the fine one.
    let window_cells = (window_m / cell).ceil() as i64;
    let coarse = window_cells > FINE_RADIUS - 2;
    let centre = if coarse {
        const F: i64 = 4;
        let (cm, cf) = (coarsen(rm, F), coarsen(rf, F));
        let r = (window_m / (cell * F as f64)).ceil() as i64;
        let min_c = ((p.min_overlap * cm.valid.min(cf.valid) as f64) as usize).max(16);
        let s = surface(&cm, &cf, (0, 0), r);
        match peak(&s, min_c) {
            Some((dx, dy, _, _)) => (dx * F, dy * F),
            None => {
                return TextureReport::rejected(
                    "the soil images do not overlap enough at any shift".into(),
                );
            }
        }
    } else {
        (0, 0)
    };
    // The fine surface around the peak gives the PSR: the coarse raster averages the
    // centimetre texture away, so its peak is too blunt to judge.
    let fine_r = FINE_RADIUS;
    let s = surface(rm, rf, centre, fine_r);
    let Some((dx, dy, p1, n1)) = peak(&s, min_n) else {
        return TextureReport::rejected(format!(
            "the soil images overlap on fewer than {min_n} cells"
        ));
    };
    let psr = psr_of(&s, dx, dy, p1);
    let at = |x: i64, y: i64| {
        s.iter()
            .find(|e| e.0 == x && e.1 == y)
            .map_or(f64::NAN, |e| e.2)
    };
    let fx = parabola(at(dx - 1, dy), p1, at(dx + 1, dy));
    let fy = parabola(at(dx, dy - 1), p1, at(dx, dy + 1));
    let shift = [(dx as f64 + fx) * cell, (dy as f64 + fy) * cell];
    let mut report = TextureReport {
        shift_m: shift,
        sigma_m: [f64::INFINITY; 2],
        peak: p1,
        psr,
        overlap_cells: n1,
        centroid_m: overlap_centroid(rm, rf, dx, dy, cell),
        ambiguous_along_rows: false,
        accepted: false,
        note: String::new(),
    };
    if psr.is_nan()
        || psr < p.min_psr
        || (dx - centre.0).abs() >= fine_r
        || (dy - centre.1).abs() >= fine_r
    {
        report.shift_m = [0.0; 2];
        report.note = format!(
            "no clear texture peak (PSR {psr:.1}, needs {:.1})",
            p.min_psr
        );
        return report;
    }
    if shift[0].abs() > window_m + cell || shift[1].abs() > window_m + cell {
        report.shift_m = [0.0; 2];
        report.note = "the texture peak lies outside the search window".into();
        return report;
    }
    let sigma = shift_sigma(psr, p);
    report.sigma_m = [sigma, sigma];
    // A periodic field: the same correlation one plant spacing along the rows, inside the
    // window, leaves y to the other sources.
    let per = (p.period_m / cell).round() as i64;
    if p.period_m > 0.0 && (p.period_m <= window_m + cell) {
        // The period is rarely a whole number of cells: the best cell around it, its height
        // between cells from a parabola in each axis (the main peak sits on its own cell).
        let at = |x: i64, y: i64| ncc(rm, rf, x, y).0;
        let alias = [dy - per, dy + per]
            .iter()
            .filter_map(|&y| {
                let cells = (-2..=2).flat_map(move |e| (-1..=1).map(move |f| (dx + f, y + e)));
                cells
                    .map(|(x, y)| (x, y, at(x, y)))
                    .filter(|c| c.2.is_finite())
                    .max_by(|a, b| a.2.total_cmp(&b.2))
            })
            .map(|(x, y, b)| {
                let lift = |a: f64, c: f64| {
                    let d = a - 2.0 * b + c;
                    if d < 0.0 && a.is_finite() && c.is_finite() {
                        -(a - c) * (a - c) / (8.0 * d)
                    } else {
                        0.0
                    }
                };
                b + lift(at(x, y - 1), at(x, y + 1)) + lift(at(x - 1, y), at(x + 1, y))
            })
            .fold(f64::NEG_INFINITY, f64::max);
        if alias >= p.max_alias_ratio * p1 {
            report.ambiguous_along_rows = true;
            report.sigma_m[1] = f64::INFINITY;
            report.shift_m[1] = 0.0;
            report.note = format!(
                "the texture repeats one plant spacing along the rows (NCC {alias:.2} against \
                 {p1:.2}): along-row shift left to the other sources"
            );
        }
    }
    report.accepted = true;
    report
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::rng::SplitMix64;

    /// A raster of random values with about a third of the cells empty.
    fn random_raster(rng: &mut SplitMix64, x0: i64, y0: i64, w: usize, h: usize) -> Raster {
        let v: Vec<f32> = (0..w * h)
            .map(|_| {
                let u = rng.unit();
                if u < 0.33 {
                    f32::NAN
                } else {
                    (4.0 * rng.unit() - 2.0) as f32
                }
            })
            .collect();
        Raster::new(x0, y0, w, h, v)
    }

    #[test]
    fn the_texture_is_placed_where_its_energy_overlaps() {
        // The moving raster has texture only in cells x 30..40, y 5..9 of its own cells
        // (origin 10, −5): at any shift that keeps that block inside the fixed raster the
        // centroid is the block's centre, (10 + 35, −5 + 7) cells.
        let (w, h) = (60usize, 20usize);
        let v: Vec<f32> = (0..w * h)
            .map(|k| {
                let (i, j) = (k % w, k / w);
                if (30..40).contains(&i) && (5..9).contains(&j) {
                    if (i + j) % 2 == 0 { 1.0 } else { -1.0 }
                } else {
                    0.0
                }
            })
            .collect();
        let mv = Raster::new(10, -5, w, h, v);
        let fx = Raster::new(0, -20, 100, 50, vec![0.0; 5000]);
        for (dx, dy) in [(0, 0), (3, -2)] {
            let c = overlap_centroid(&mv, &fx, dx, dy, 0.012);
            assert!((c[0] - 45.0 * 0.012).abs() < 1e-9, "{c:?}");
            assert!((c[1] - 2.0 * 0.012).abs() < 1e-9, "{c:?}");
        }
        // No overlap: no centroid.
        assert!(overlap_centroid(&mv, &fx, 500, 0, 0.012)[0].is_nan());
    }

    #[test]
    fn surface_is_ncc_of_every_shift_bit_for_bit() {
        let mut rng = SplitMix64::new(5);
        // Rasters of other sizes and origins; shifts reaching past every edge, some with
        // no overlap at all (more than the moving raster's width away).
        let mv = random_raster(&mut rng, 3, -2, 37, 23);
        let fx = random_raster(&mut rng, -4, 1, 41, 19);
        for (centre, r) in [
            ((0, 0), 10),
            ((30, -5), 7),
            ((-44, 20), 3),
            ((-90, 0), 3),
            ((2, 1), 0),
        ] {
            let s = surface(&mv, &fx, centre, r);
            assert_eq!(s.len(), ((2 * r + 1) * (2 * r + 1)) as usize);
            let mut finite = 0;
            for (k, &(dx, dy, c, n)) in s.iter().enumerate() {
                let w = (2 * r + 1) as usize;
                assert_eq!(
                    (dx, dy),
                    (centre.0 - r + (k % w) as i64, centre.1 - r + (k / w) as i64)
                );
                let (c0, n0) = ncc(&mv, &fx, dx, dy);
                assert_eq!(n, n0, "overlap at ({dx}, {dy})");
                assert_eq!(c.to_bits(), c0.to_bits(), "ncc at ({dx}, {dy})");
                finite += usize::from(c.is_finite());
            }
            if r == 10 {
                assert!(finite > 100, "most shifts overlap: {finite}");
            }
        }
    }

    /// Flat soil with random clods: luminance a smooth random field of ~2 cm blobs, seen as a
    /// cloud on a 3 mm grid over [x0, x0 + 2.4] × [y0, y0 + 1.2] in the soil's own frame.
    fn soil(seed: u64, x0: f64, y0: f64) -> Cloud {
        soil_periodic(seed, x0, y0, None)
    }

    /// [`soil`] whose texture repeats every `period` metres along y, if given.
    fn soil_periodic(seed: u64, x0: f64, y0: f64, period: Option<f64>) -> Cloud {
        let mut rng = SplitMix64::new(seed);
        let g = 0.02;
        let (nx, ny) = (300usize, 200usize);
        let blobs: Vec<f64> = (0..nx * ny).map(|_| rng.unit()).collect();
        let lum = |x: f64, y: f64| {
            // Bilinear value noise on a 2 cm lattice anchored at the soil's origin.
            let (u, v) = (x / g + 100.0, y / g + 100.0);
            let (i, j) = (u.floor() as usize, v.floor() as usize);
            let (fu, fv) = (u - u.floor(), v - v.floor());
            let b = |i: usize, j: usize| blobs[(j % ny) * nx + (i % nx)];
            let top = b(i, j) * (1.0 - fu) + b(i + 1, j) * fu;
            let bot = b(i, j + 1) * (1.0 - fu) + b(i + 1, j + 1) * fu;
            top * (1.0 - fv) + bot * fv
        };
        let mut c = Cloud::default();
        let mut yy = y0;
        while yy < y0 + 1.2 {
            let mut xx = x0;
            while xx < x0 + 2.4 {
                let ly = period.map_or(yy, |p| yy.rem_euclid(p));
                let l = (80.0 + 90.0 * lum(xx, ly)) as u8;
                c.xyz.push([xx, yy, 0.0]);
                c.rgb.push([l.saturating_add(20), l, l / 2]);
                c.exgr.push(-0.3);
                xx += 0.003;
            }
            yy += 0.003;
        }
        c
    }

    /// The same soil seen from a camera moved by (sx, sy): points in the new frame.
    fn moved(c: &Cloud, sx: f64, sy: f64) -> Cloud {
        let mut m = c.clone();
        for q in &mut m.xyz {
            q[0] -= sx;
            q[1] -= sy;
        }
        m
    }

    #[test]
    fn a_known_shift_is_found_to_millimetres_on_flat_textured_soil() {
        let fixed = soil(3, -1.2, -0.6);
        for &(sx, sy) in &[(0.0, 0.25), (0.031, -0.187), (-0.12, 0.41)] {
            // "moving" is the soil seen from a camera at (sx, sy) of the fixed one's frame:
            // its points map to fixed by + (sx, sy).
            let mv = moved(&fixed, sx, sy);
            let r = register(
                &mv,
                &fixed,
                &Isometry3::identity(),
                0.5,
                &TextureParams::default(),
            );
            assert!(r.accepted, "{r:?}");
            assert!(
                (r.shift_m[0] - sx).abs() < 0.004 && (r.shift_m[1] - sy).abs() < 0.004,
                "shift {:?} for ({sx}, {sy}); {r:?}",
                r.shift_m
            );
            assert!(r.psr > 7.0);
        }
    }

    #[test]
    fn texture_free_soil_gives_no_shift() {
        let mut fixed = soil(3, -1.2, -0.6);
        for c in &mut fixed.rgb {
            *c = [120, 100, 50];
        }
        let mv = moved(&fixed, 0.0, 0.2);
        let r = register(
            &mv,
            &fixed,
            &Isometry3::identity(),
            0.5,
            &TextureParams::default(),
        );
        assert!(!r.accepted);
        assert_eq!(r.shift_m, [0.0, 0.0]);
    }

    #[test]
    fn a_texture_that_repeats_at_the_plant_spacing_leaves_y_open() {
        // The field repeats every 0.33 m along the rows (a planted field seen at one phase):
        // y aliases one period away, x does not.
        let fixed = soil_periodic(5, -1.2, -0.6, Some(0.33));
        let mv = moved(&fixed, 0.05, 0.1);
        let r = register(
            &mv,
            &fixed,
            &Isometry3::identity(),
            0.5,
            &TextureParams::default(),
        );
        assert!(r.accepted, "{r:?}");
        assert!(r.ambiguous_along_rows, "{r:?}");
        assert!(r.sigma_m[1].is_infinite() && r.sigma_m[0].is_finite());
        assert!((r.shift_m[0] - 0.05).abs() < 0.004, "{r:?}");
        // Within a window narrower than the period (a GNSS prior) nothing aliases.
        let r = register(
            &mv,
            &fixed,
            &Isometry3::identity(),
            0.15,
            &TextureParams::default(),
        );
        assert!(r.accepted && !r.ambiguous_along_rows, "{r:?}");
        assert!((r.shift_m[1] - 0.1).abs() < 0.004, "{r:?}");
    }

    #[test]
    fn a_peak_just_over_the_threshold_says_little_and_a_clear_one_keeps_its_sigma() {
        let p = TextureParams::default();
        let sharp = |psr: f64| 0.5 * p.cell_m * (p.min_psr / psr).sqrt();
        // Half a PSR unit over 7: seven times the sharp-peak σ (about 4 cm, the two fixes').
        assert!((shift_sigma(7.5, &p) / sharp(7.5) - 7.0 * (7.5f64 / 7.0).sqrt()).abs() < 1e-9);
        assert!(shift_sigma(7.5, &p) > 0.035);
        // From PSR 11.5 up the peak is clear: the σ is the sharp one.
        for psr in [11.5, 15.0, 30.0] {
            assert_eq!(shift_sigma(psr, &p), sharp(psr));
        }
        // Never growing with the PSR.
        let s: Vec<f64> = (71..300).map(|k| shift_sigma(0.1 * k as f64, &p)).collect();
        assert!(s.windows(2).all(|w| w[1] <= w[0]));
    }
}
