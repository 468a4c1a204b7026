//! Pixels that are not the field: static parts of the robot in view (not in the report).
//!
//! # Method
//!
//! A field robot's camera often sees its own wheels, frame members or booms. Across a drive
//! the field moves through the image while those parts keep their pixels, depth and colour.
//! Seen in both frames of a pair they match themselves at zero residual, which pins an
//! alignment to the identity; in a season pair they hide the plot. So, given two or more
//! frames of one drive, a pixel is **static** when, in every frame,
//!
//! - its depth is valid and within [`MaskParams::depth_tolerance`] of the others (1 % of the
//!   depth, at least 1 cm: stereo and time-of-flight noise at these ranges is well under it);
//! - its colour differs by at most [`MaskParams::colour_tolerance`] (mean absolute, 0–255);
//! - it is at least [`MaskParams::min_above_ground_m`] nearer than the ground (the median
//!   depth of the first frame: flat soil is "static" in depth alone, and soil a stationary
//!   camera sees is static in everything).
//!
//! Connected patches of at least [`MaskParams::min_part_px`] of those pixels are the seeds
//! (leaves of a closed canopy match themselves by chance, but in specks). A part that
//! reaches the ground (a wheel's tyre) is unchanged down to the soil, so the mask then grows
//! from the seeds through every adjacent unchanged pixel, whatever its height (4-connected:
//! pixels of moved soil that happen to look alike are scattered, and at the share they occur
//! they do not join up). If the grown mask covers
//! more than [`MAX_GROWN_SHARE`] of the image, the camera stood still (the report's
//! stationary pairs): its neighbouring plants and soil are unchanged too, a robot part in
//! view then sits where the field's alignment puts it anyway, and the neighbours are what the
//! alignment holds on to — nothing is masked. The mask is dilated by
//! [`MaskParams::dilate_px`] because stereo fattens depth edges. A user's rectangles
//! ([`super::cloud::CloudParams::ignore_px`]) are added at back-projection for what the
//! statistics cannot see (a moving arm, a single frame).
//!
//! A season pair (a scan and its plot's reference) comes from two drives and cannot show
//! what stays put; each drive's frames over other plots can. [`drive_stamps`] picks three
//! of a drive's frames at least [`MaskParams::drive_spread_m`] apart, and the mask found in
//! them serves every frame of that drive (`crate::season::statics`).

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::frame::Frame;

/// Static-part detection parameters (not in the report; see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MaskParams {
    /// Find static pixels in the frames of a pair: `true` always, `false` never. Default
    /// unset: when the pair's viewpoints differ observably ([`wanted`]). A robot part is
    /// told from the field only by the field moving through the image while it stays: for a
    /// camera that stood still, everything is static, and masking what matches itself there
    /// takes the neighbours' canopy the alignment holds on to (on standing sample pairs that
    /// cost up to half the removed volume). So unset, the mask is on when the frames' GNSS
    /// says the camera moved, beyond three σ of the two fixes, far enough to move the ground
    /// [`MIN_GROUND_SHIFT_PX`] through the image.
    pub detect_static: Option<bool>,
    /// Depth agreement of a static pixel, as a fraction of its depth (at least 1 cm).
    /// Default 0.01.
    pub depth_tolerance: f64,
    /// Colour agreement of a static pixel, mean absolute difference of 0–255 channels.
    /// Default 12 (sensor noise and auto-exposure drift between frames seconds apart).
    pub colour_tolerance: f64,
    /// A static pixel stands at least this much nearer than the ground, metres. Default 0.15
    /// (above any clod or ridge crest; a robot part is tens of centimetres up).
    pub min_above_ground_m: f64,
    /// Dilation of the mask, pixels. Default 6.
    pub dilate_px: usize,
    /// Fewest pixels of a connected patch of seeds (static and above the ground) that is
    /// taken for a robot part, pixels. Default 400, a 20 × 20 px patch: 6 cm across at
    /// 1.7 m (S21, f 556 px), 4 cm at 1.1 m, where a wheel, a frame member or a boom is
    /// tens of centimetres long. Leaves of a closed canopy at one depth and colour match
    /// themselves by chance in frames metres apart, but in scattered pixels and specks
    /// (hundreds to thousands of pixels over a drive's frames, none a patch of this size).
    pub min_part_px: usize,
    /// For a season's scans and references: least distance apart, metres by GNSS, of the
    /// frames of one drive the static pixels are found in ([`drive_stamps`]). Default 0.5:
    /// the ground then moves ≈ 160 px through a 1.7 m camera's image, far beyond the soil's
    /// texture and the dilation, while a robot part keeps its pixels all drive long.
    pub drive_spread_m: f64,
}

impl Default for MaskParams {
    fn default() -> Self {
        MaskParams {
            detect_static: None,
            depth_tolerance: 0.01,
            colour_tolerance: 12.0,
            min_above_ground_m: 0.15,
            dilate_px: 6,
            min_part_px: 400,
            drive_spread_m: 0.5,
        }
    }
}

/// Pixels to leave out of the cloud, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct PixelMask {
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// `true`: not the field.
    pub ignore: Vec<bool>,
}

impl PixelMask {
    /// Nothing masked.
    pub fn empty(width: usize, height: usize) -> Self {
        PixelMask {
            width,
            height,
            ignore: vec![false; width * height],
        }
    }

    /// Masked pixels.
    pub fn count(&self) -> usize {
        self.ignore.iter().filter(|&&m| m).count()
    }

    /// Mask inclusive rectangles `[u0, v0, u1, v1]`, clipped to the image.
    pub fn add_rects(&mut self, rects: &[[u32; 4]]) {
        for r in rects {
            let (u0, v0) = (r[0] as usize, r[1] as usize);
            let (u1, v1) = (
                (r[2] as usize).min(self.width.saturating_sub(1)),
                (r[3] as usize).min(self.height.saturating_sub(1)),
            );
            for v in v0..=v1.max(v0) {
                if v >= self.height || u0 > u1 {
                    break;
                }
                self.ignore[v * self.width + u0..=v * self.width + u1].fill(true);
            }
        }
    }

    /// Grow the mask by `r` pixels (a square structuring element, separable).
    fn dilate(&mut self, r: usize) {
        if r == 0 {
            return;
        }
        let (w, h) = (self.width, self.height);
        let mut rows = vec![false; w * h];
        for v in 0..h {
            let src = &self.ignore[v * w..(v + 1) * w];
            let dst = &mut rows[v * w..(v + 1) * w];
            for (u, &m) in src.iter().enumerate() {
                if m {
                    dst[u.saturating_sub(r)..(u + r + 1).min(w)].fill(true);
                }
            }
        }
        let mut out = vec![false; w * h];
        for v in 0..h {
            for u in 0..w {
                if rows[v * w + u] {
                    for vv in v.saturating_sub(r)..(v + r + 1).min(h) {
                        out[vv * w + u] = true;
                    }
                }
            }
        }
        self.ignore = out;
    }
}

/// Fewest pixels the ground must move through the image between a pair's frames for static
/// pixels to be told from the field: twice the mask's default dilation, and several soil
/// clods (1–2 cm, 5–10 px at 1.1–1.7 m), so the field's texture no longer matches itself.
pub const MIN_GROUND_SHIFT_PX: f64 = 12.0;

/// Whether to look for static pixels in a pair under `p`, and a note saying why.
/// `moved` is the camera's horizontal displacement between the frames by GNSS and the σ of
/// it (`None` without GNSS); `depth_m` the ground's depth and `fx` the focal length in
/// pixels, which turn the displacement into the ground's shift in the image.
pub fn wanted(p: &MaskParams, moved: Option<(f64, f64)>, depth_m: f64, fx: f64) -> (bool, String) {
    if let Some(on) = p.detect_static {
        let how = if on { "on" } else { "off" };
        return (on, format!("static mask {how} (parameters)"));
    }
    let Some((d, sigma)) = moved.filter(|(d, s)| d.is_finite() && s.is_finite()) else {
        return (
            false,
            "static mask off: no GNSS to say the camera moved".into(),
        );
    };
    let px = d * fx / depth_m;
    let on = d > 3.0 * sigma && px >= MIN_GROUND_SHIFT_PX;
    let verdict = if on {
        "on: the camera moved"
    } else {
        "off: the camera did not move observably"
    };
    (
        on,
        format!(
            "static mask {verdict} ({:.3} m by GNSS, 3σ {:.3} m; the ground {px:.0} px, \
             need {MIN_GROUND_SHIFT_PX:.0})",
            d,
            3.0 * sigma
        ),
    )
}

/// Frames of one drive to find its static pixels in, for a season: up to
/// [`DRIVE_FRAMES`] stamps from `frames` (stamp, GNSS position east/north in metres), each
/// at least `p.drive_spread_m` from the others; `None` when fewer than two are that far
/// apart (a drive that stood still shows the field static too) or
/// [`MaskParams::detect_static`] is `Some(false)`.
///
/// A season pair's scan and reference come from two drives, so the pair cannot show what
/// stays put: each drive's own frames over other plots do. The first frame with a fix is
/// taken, then each time the frame farthest from those taken (the earliest of equals), so
/// the choice depends on the drive alone, not on which of its frames a run estimates.
pub fn drive_stamps(frames: &[(i64, Option<[f64; 2]>)], p: &MaskParams) -> Option<Vec<i64>> {
    if p.detect_static == Some(false) {
        return None;
    }
    let fixed: Vec<(i64, [f64; 2])> = frames
        .iter()
        .filter_map(|&(s, e)| {
            e.filter(|e| e.iter().all(|x| x.is_finite()))
                .map(|e| (s, e))
        })
        .collect();
    let mut taken = vec![*fixed.first()?];
    while taken.len() < DRIVE_FRAMES {
        let gap = |e: [f64; 2]| {
            taken
                .iter()
                .map(|(_, t)| (e[0] - t[0]).hypot(e[1] - t[1]))
                .fold(f64::INFINITY, f64::min)
        };
        let best = fixed.iter().map(|&(s, e)| (gap(e), s, e)).fold(
            None::<(f64, i64, [f64; 2])>,
            |b, c| match b {
                Some(b) if b.0 >= c.0 => Some(b),
                _ => Some(c),
            },
        )?;
        if best.0 < p.drive_spread_m {
            break;
        }
        taken.push((best.1, best.2));
    }
    (taken.len() >= 2).then(|| taken.into_iter().map(|(s, _)| s).collect())
}

/// Frames of a drive [`drive_stamps`] takes: three, so field pixels that match by chance
/// (uniform soil at one depth) must do so three times.
pub const DRIVE_FRAMES: usize = 3;

/// The ground's depth in `frame`: the median valid depth.
pub fn ground_depth(frame: &Frame) -> Option<f64> {
    median_depth(&frame.depth.metres)
}

/// The static pixels of `frames` (one drive, the same camera), or `None` when there are
/// none, fewer than two frames or different image sizes (see the module docs). Runs
/// whatever [`MaskParams::detect_static`] says: [`wanted`] decides that.
pub fn static_pixels(frames: &[&Frame], p: &MaskParams) -> Option<PixelMask> {
    let first = frames.first()?;
    let (w, h) = (first.depth.width as usize, first.depth.height as usize);
    if p.detect_static == Some(false)
        || frames.len() < 2
        || frames.iter().any(|f| {
            f.depth.width as usize != w
                || f.depth.height as usize != h
                || f.depth.metres.len() != w * h
                || f.color.rgb.len() != 3 * w * h
        })
    {
        return None;
    }
    let ground = median_depth(&first.depth.metres)?;
    let near = ground - p.min_above_ground_m;
    let mut mask = PixelMask::empty(w, h);
    let mut same = vec![false; w * h];
    same.par_iter_mut()
        .enumerate()
        .with_min_len(8192)
        .for_each(|(i, m)| {
            let d0 = first.depth.metres[i];
            if !(d0.is_finite() && d0 > 0.0) {
                return;
            }
            let c0 = &first.color.rgb[3 * i..3 * i + 3];
            *m = frames[1..].iter().all(|f| {
                let d = f.depth.metres[i];
                let tol = (p.depth_tolerance * f64::from(d0)).max(0.01);
                let c = &f.color.rgb[3 * i..3 * i + 3];
                let dc = c0
                    .iter()
                    .zip(c)
                    .map(|(&a, &b)| f64::from(a.abs_diff(b)))
                    .sum::<f64>()
                    / 3.0;
                d.is_finite() && f64::from((d - d0).abs()) <= tol && dc <= p.colour_tolerance
            });
        });
    let seed: Vec<bool> = (0..w * h)
        .map(|i| same[i] && f64::from(first.depth.metres[i]) < near)
        .collect();
    let mut part = vec![false; w * h];
    let mut found = false;
    for patch in components(&seed, w, h) {
        if patch.len() >= p.min_part_px {
            for i in patch {
                part[i] = true;
            }
            found = true;
        }
    }
    if !found {
        return None;
    }
    // Grown: every region of unchanged pixels a part's seeds lie in.
    for region in components(&same, w, h) {
        if region.iter().any(|&i| part[i]) {
            for i in region {
                mask.ignore[i] = true;
            }
        }
    }
    if mask.count() as f64 > MAX_GROWN_SHARE * (w * h) as f64 {
        return None;
    }
    mask.dilate(p.dilate_px);
    Some(mask)
}

/// The 4-connected components of the `true` pixels of a `w` × `h` image, each as its
/// pixel indices (in the order a flood from its first pixel reaches them).
fn components(on: &[bool], w: usize, h: usize) -> Vec<Vec<usize>> {
    let mut seen = vec![false; on.len()];
    let mut out = Vec::new();
    for start in 0..on.len() {
        if !on[start] || seen[start] {
            continue;
        }
        seen[start] = true;
        let (mut part, mut next) = (Vec::new(), vec![start]);
        while let Some(i) = next.pop() {
            part.push(i);
            let (u, v) = (i % w, i / w);
            let near = [
                (u > 0).then(|| i - 1),
                (u + 1 < w).then(|| i + 1),
                (v > 0).then(|| i - w),
                (v + 1 < h).then(|| i + w),
            ];
            for j in near.into_iter().flatten() {
                if on[j] && !seen[j] {
                    seen[j] = true;
                    next.push(j);
                }
            }
        }
        out.push(part);
    }
    out
}

/// A grown mask covering more of the image than this means the camera stood still.
pub const MAX_GROWN_SHARE: f64 = 0.5;

/// Median of the finite, positive depths.
fn median_depth(d: &[f32]) -> Option<f64> {
    // The element of rank ⌊n/2⌋ among the finite positive depths, as sorting them would
    // give, without collecting them: positive finite floats order as their bit patterns, so
    // a histogram of the top 16 bits finds the bin holding that rank, and only that bin's
    // values are collected and selected in.
    let ok = |x: f32| x.is_finite() && x > 0.0;
    let mut hist = vec![0u32; 1 << 16];
    let mut n = 0usize;
    for &x in d {
        if ok(x) {
            hist[(x.to_bits() >> 16) as usize] += 1;
            n += 1;
        }
    }
    if n == 0 {
        return None;
    }
    let mid = n / 2;
    let (mut below, mut bin) = (0usize, 0usize);
    for (b, &c) in hist.iter().enumerate() {
        if below + c as usize > mid {
            bin = b;
            break;
        }
        below += c as usize;
    }
    let mut v: Vec<f32> = d
        .iter()
        .copied()
        .filter(|&x| ok(x) && (x.to_bits() >> 16) as usize == bin)
        .collect();
    let (_, m, _) = v.select_nth_unstable_by(mid - below, f32::total_cmp);
    Some(f64::from(*m))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_depth_is_the_middle_of_the_sorted_valid_depths() {
        let mut s = 0x2545_F491_4F6C_DD1Du64;
        let mut next = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        };
        for n in [1usize, 2, 3, 10, 1000, 20_001] {
            // Depths from 0.3 to 3 m, many repeated (16-bit millimetres), with gaps.
            let d: Vec<f32> = (0..n)
                .map(|_| match next() % 10 {
                    0 => f32::NAN,
                    1 => 0.0,
                    2 => -1.0,
                    3 => f32::INFINITY,
                    4 => (300 + next() % 2700) as f32 / 1000.0,
                    _ => 0.3 + (next() % 1_000_000) as f32 * 2.7e-6,
                })
                .collect();
            let mut v: Vec<f32> = d
                .iter()
                .copied()
                .filter(|x| x.is_finite() && *x > 0.0)
                .collect();
            v.sort_by(f32::total_cmp);
            let want = v.get(v.len() / 2).map(|&x| f64::from(x));
            assert_eq!(median_depth(&d), want, "{n} depths");
        }
        assert_eq!(median_depth(&[f32::NAN, 0.0]), None);
    }
    use crate::frame::{ColorImage, DepthEncoding, DepthImage, Intrinsics};

    /// A 64 × 48 frame of textured soil at 1.2 m shifted by `shift` pixels, with a robot bar
    /// at 0.8 m over the bottom 6 rows that does not move.
    fn frame(shift: usize, bar: bool) -> Frame {
        let (w, h) = (64usize, 48usize);
        let mut metres = vec![1.2f32; w * h];
        let mut rgb = vec![0u8; 3 * w * h];
        for v in 0..h {
            for u in 0..w {
                let t = ((u + shift) * 37 + v * 11) % 97;
                let g = 60 + (t as u8);
                rgb[3 * (v * w + u)..3 * (v * w + u) + 3].copy_from_slice(&[g + 20, g, g / 2]);
                metres[v * w + u] = 1.2 + 0.002 * (t % 5) as f32;
                if bar && v >= h - 6 {
                    metres[v * w + u] = 0.8;
                    rgb[3 * (v * w + u)..3 * (v * w + u) + 3].copy_from_slice(&[40, 40, 40]);
                }
                // A tyre at the left edge: 0.3 m up at the top, on the ground at the bottom.
                if bar && u < 4 {
                    metres[v * w + u] = 0.9 + 0.3 * v as f32 / h as f32;
                    rgb[3 * (v * w + u)..3 * (v * w + u) + 3].copy_from_slice(&[30, 30, 30]);
                }
            }
        }
        Frame {
            stamp_ns: 0,
            color: ColorImage {
                width: w as u32,
                height: h as u32,
                rgb,
            },
            depth: DepthImage {
                width: w as u32,
                height: h as u32,
                metres,
            },
            intrinsics: Intrinsics {
                fx: 60.0,
                fy: 60.0,
                cx: 32.0,
                cy: 24.0,
                width: w as u32,
                height: h as u32,
                baseline_m: None,
            },
            depth_encoding: DepthEncoding::Float32Metres,
            position: None,
            heading: None,
        }
    }

    #[test]
    fn a_robot_bar_that_stays_put_is_masked_and_nothing_else() {
        let (a, b) = (frame(0, true), frame(9, true));
        // Parts of this 64 × 48 image are a few hundred pixels, not a full frame's.
        let p = MaskParams {
            detect_static: Some(true),
            dilate_px: 0,
            min_part_px: 50,
            ..MaskParams::default()
        };
        let m = static_pixels(&[&a, &b], &p).expect("a mask");
        for v in 0..48 {
            for u in 0..64 {
                // The tyre's lower half is within 0.15 m of the ground: grown, not seeded.
                assert_eq!(m.ignore[v * 64 + u], v >= 42 || u < 4, "pixel ({u}, {v})");
            }
        }
        // Dilated by 2: two more rows above the bar, two more columns beside the tyre.
        let p2 = MaskParams {
            dilate_px: 2,
            ..p.clone()
        };
        assert_eq!(
            static_pixels(&[&a, &b], &p2).unwrap().count(),
            8 * 64 + 6 * 40
        );
        // A camera that stood still: everything is unchanged, nothing is masked (the
        // neighbours are what a stationary pair aligns on).
        assert!(static_pixels(&[&a, &a.clone()], &p).is_none());
        // Patches under the least part size are chance matches, not a part.
        let small = MaskParams {
            min_part_px: 400,
            ..p.clone()
        };
        assert!(static_pixels(&[&a, &b], &small).is_none());
    }

    #[test]
    fn specks_that_match_by_chance_are_not_a_part() {
        // Two frames of a closed canopy 0.5 m apart at full size: up to 300 specks of 3 × 3 leaf
        // pixels (0.3 m up, at one depth and colour) that happen to match, and nothing else.
        let (w, h) = (1024usize, 544usize);
        let mut a = frame(0, false);
        a.color.width = w as u32;
        a.color.height = h as u32;
        a.depth.width = w as u32;
        a.depth.height = h as u32;
        a.depth.metres = vec![1.7; w * h];
        a.color.rgb = (0..3 * w * h).map(|i| (i * 7 % 251) as u8).collect();
        let mut b = a.clone();
        b.color.rgb = (0..3 * w * h).map(|i| (i * 13 % 241) as u8).collect();
        b.depth.metres = (0..w * h).map(|i| 1.4 + 0.1 * (i % 3) as f32).collect();
        let mut rng = super::super::rng::SplitMix64::new(9);
        for _ in 0..300 {
            let (u0, v0) = (
                (rng.unit() * (w - 3) as f64) as usize,
                (rng.unit() * (h - 3) as f64) as usize,
            );
            // Clear of the part placed below, which would grow into a speck it touches.
            if (480..560).contains(&u0) && (180..260).contains(&v0) {
                continue;
            }
            for v in v0..v0 + 3 {
                for u in u0..u0 + 3 {
                    let i = v * w + u;
                    a.depth.metres[i] = 1.4;
                    b.depth.metres[i] = 1.4;
                    b.color.rgb[3 * i..3 * i + 3].copy_from_slice(&[60, 140, 50]);
                    a.color.rgb[3 * i..3 * i + 3].copy_from_slice(&[60, 140, 50]);
                }
            }
        }
        let on = MaskParams {
            detect_static: Some(true),
            ..MaskParams::default()
        };
        assert!(static_pixels(&[&a, &b], &on).is_none());
        // A 40 × 40 px part among them is found (with its dilation).
        for v in 200..240 {
            for u in 500..540 {
                let i = v * w + u;
                a.depth.metres[i] = 1.0;
                b.depth.metres[i] = 1.0;
                a.color.rgb[3 * i..3 * i + 3].copy_from_slice(&[40, 40, 40]);
                b.color.rgb[3 * i..3 * i + 3].copy_from_slice(&[40, 40, 40]);
            }
        }
        let m = static_pixels(&[&a, &b], &on).expect("the part");
        assert_eq!(m.count(), 52 * 52);
    }

    #[test]
    fn no_mask_when_no_part_is_in_view() {
        let on = MaskParams {
            detect_static: Some(true),
            ..MaskParams::default()
        };
        let (a, b) = (frame(0, false), frame(9, false));
        assert!(static_pixels(&[&a, &b], &on).is_none());
        assert!(static_pixels(&[&a], &on).is_none());
        let off = MaskParams {
            detect_static: Some(false),
            ..MaskParams::default()
        };
        let (a, b) = (frame(0, true), frame(9, true));
        assert!(static_pixels(&[&a, &b], &off).is_none());
    }

    #[test]
    fn the_mask_is_on_by_default_when_the_camera_moved_observably() {
        let d = MaskParams::default();
        // The S21 at 1.7 m (f 556 px), RTK fixes σ 14 mm each: 20 mm combined.
        let at = |m: f64| wanted(&d, Some((m, 0.02)), 1.7, 556.0);
        // A sample's robot moving on 0.12–0.3 m: the ground shifts 39–98 px.
        assert!(at(0.12).0 && at(0.3).0, "{:?}", at(0.12));
        assert!(at(0.12).1.contains("39 px"), "{}", at(0.12).1);
        // A standing pair: the fixes differ by their noise.
        assert!(!at(0.015).0 && !at(0.05).0, "{:?}", at(0.05));
        // Beyond the fixes' noise but under the shift that decorrelates the soil: a float
        // fix σ 1 mm, 3 cm moved, 10 px.
        assert!(!wanted(&d, Some((0.03, 0.001)), 1.7, 556.0).0);
        // Without GNSS nothing says the camera moved; the parameter overrides either way.
        assert!(!wanted(&d, None, 1.7, 556.0).0);
        let on = MaskParams {
            detect_static: Some(true),
            ..d.clone()
        };
        let off = MaskParams {
            detect_static: Some(false),
            ..d.clone()
        };
        assert!(wanted(&on, None, 1.7, 556.0).0 && !wanted(&off, Some((0.3, 0.02)), 1.7, 556.0).0);
    }

    #[test]
    fn a_drive_gives_three_frames_far_apart_or_none() {
        let d = MaskParams::default();
        // A drive along a bed, a frame every 0.1 m, one frame without a fix.
        let mut drive: Vec<(i64, Option<[f64; 2]>)> =
            (0..40).map(|i| (i, Some([0.1 * i as f64, 2.0]))).collect();
        drive[0].1 = None;
        // The first with a fix, the farthest from it, then the one farthest from both.
        assert_eq!(drive_stamps(&drive, &d), Some(vec![1, 39, 20]));
        // The choice is the drive's, whatever order a run lists its frames in.
        let mut shuffled = drive.clone();
        shuffled.swap(10, 30);
        assert_eq!(drive_stamps(&shuffled, &d), Some(vec![1, 39, 20]));
        // Two frames 0.6 m apart are enough; a drive within 0.4 m, or without fixes, is not.
        assert_eq!(
            drive_stamps(&drive[1..8], &d),
            Some(vec![1, 7]),
            "the third is within 0.5 m of both"
        );
        assert_eq!(drive_stamps(&drive[1..5], &d), None);
        let blind: Vec<(i64, Option<[f64; 2]>)> = (0..9).map(|i| (i, None)).collect();
        assert_eq!(drive_stamps(&blind, &d), None);
        let off = MaskParams {
            detect_static: Some(false),
            ..d
        };
        assert_eq!(drive_stamps(&drive, &off), None);
    }

    #[test]
    fn rectangles_are_clipped_to_the_image() {
        let mut m = PixelMask::empty(10, 5);
        m.add_rects(&[[8, 3, 20, 20], [0, 0, 0, 0]]);
        assert_eq!(m.count(), 2 * 2 + 1);
        assert!(m.ignore[3 * 10 + 9] && m.ignore[0] && !m.ignore[1]);
    }
}
