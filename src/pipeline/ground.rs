//! Ground plane and the camera → ground transform (report section 3.1.1).
//!
//! # Method
//!
//! 1. Candidates: soil points (ExGR < 0, Eq. 6) whose distance from the camera lies in a
//!    band. The report's band is 1.6–1.8 m for its 1.7 m mount. *Decision*: by default the
//!    band is found in the data, so a camera mounted at 1.1–2.0 m (another robot, tyre
//!    sinkage, a Kinect at 1.13 m) needs no parameters: the soil-coloured points' distances
//!    are histogrammed in 5 mm bins between [`GroundParams::band_search_m`], the histogram is
//!    smoothed over ±2 cm and its mode taken; the band is the median soil distance within
//!    ±[`GroundParams::band_half_width_m`] of that mode, ± the same half-width. The half-width
//!    is the report's (±0.1 m around 1.7 m): it spans the soil's relief (ridges, clods), which
//!    does not scale with the camera height. At 1.7 m over flat soil this is the report's
//!    1.6–1.8 m. A fixed band (`band_min_m`, `band_max_m`) is the report's literal reading.
//!    *Decision*: "distance" is the depth D (Eq. 3), not the range ‖p‖, because
//!    the report itself calls the depth image's value "the distance from the camera" (3.1).
//!    At 1.7 m the depth band takes soil across the whole image, the range band only a disc
//!    of ≈ 0.6 m radius under the camera. [`BandMeasure::Range`] is the alternative.
//! 2. MSAC (Torr & Zisserman, 2000): planes through three random candidates, scored by the
//!    truncated quadratic cost `Σ min(e², t²)` — not by counting inliers as RANSAC does, so
//!    among planes with similar support the tighter one wins. Hypotheses are scored on a
//!    fixed, evenly spread subset of the candidates (cost is O(subset), not O(cloud)); the
//!    generator is seeded, so the fit is deterministic. Blocks of hypotheses are scored in
//!    parallel, four at a time in one pass over the points, each score stopping once it
//!    reaches the best so far — the winner is the one sequential exhaustive scoring picks.
//! 3. Least-squares refinement (total least squares: centroid + smallest principal axis) on
//!    the inliers `|e| < t` of all candidates, twice.
//! 4. The rigid transform: the report's fixed 180° rotations about y and z (together, 180°
//!    about x: camera (x, y, z) → (x, −y, −z)), then a translation putting the plane at z = 0.
//!    *Decision*: by default the residual tilt is levelled too (the smallest rotation taking
//!    the plane normal to +z), so z is height above the ground everywhere. Column volumes do
//!    not depend on it (Cavalieri: columns along any common axis integrate the same volume),
//!    but the season's GNSS-initialised alignment needs a z-up frame. `level = false` is the
//!    report's literal reading: the plane's depth at the optical axis is the origin.
//!
//! # Frames and units
//!
//! Input: camera optical frame, metres. Output (ground frame): x right along image columns,
//! y up the image (toward the direction of travel), z up, origin on the plane under the
//! camera's optical centre.
//!
//! # Failure modes
//!
//! Too few soil points in the band, or no plane with enough support, is an error naming the
//! counts — the frame cannot be levelled.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use super::cloud::Cloud;
use super::colour;
use super::rng::SplitMix64;
use crate::{Error, Result};
use rayon::prelude::*;

/// How the soil band's "distance from the camera" is measured (section 3.1.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BandMeasure {
    /// Depth along the optical axis, D = p_z (Eq. 3). The default.
    Depth,
    /// Euclidean range ‖p‖ from the optical centre.
    Range,
}

/// Ground-plane parameters (section 3.1.1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GroundParams {
    /// Near edge of a fixed soil band, metres from the camera (3.1.1: 1.6). Default `None`:
    /// the band is found in the data (see the module docs). Set both edges or neither.
    pub band_min_m: Option<f64>,
    /// Far edge of a fixed soil band, metres from the camera (3.1.1: 1.8). Default `None`.
    pub band_max_m: Option<f64>,
    /// Half-width of the band found in the data, metres. Default 0.1 (the report's band,
    /// 1.6–1.8 m around its 1.7 m mount).
    pub band_half_width_m: f64,
    /// Distances searched for the soil's mode, metres from the camera. Default [0.5, 3.0]:
    /// every plausible mount of a field robot, short of the far outliers stereo gives.
    pub band_search_m: [f64; 2],
    /// How distance is measured for the band. Default [`BandMeasure::Depth`].
    pub band_measure: BandMeasure,
    /// Soil ⇔ ExGR below this (Eq. 6, 3.1.1). Default 0.
    pub soil_exgr_below: f32,
    /// MSAC inlier distance / cost truncation t, metres. The report gives none; 10 mm covers
    /// the S21's depth noise at 1.7 m (σ ≈ 3–10 mm). Default 0.01.
    pub inlier_m: f64,
    /// MSAC hypotheses (MATLAB `pcfitplane`'s MaxNumTrials, the report's likely tool). Default 1000.
    pub iterations: u32,
    /// Candidates each hypothesis is scored on (an evenly spread subset). Default 4096.
    pub score_points: usize,
    /// Fewest band soil points for a fit. Default 200.
    pub min_points: usize,
    /// Inlier fraction of the band that accepts a plane on its own. Default 0.2. A plane
    /// with less is still the ground when it is the band's lowest surface (see
    /// [`GroundParams::max_below_ratio`]).
    pub min_inlier_ratio: f64,
    /// Largest fraction of the band's points more than three inlier distances *beyond* the
    /// plane (farther from the camera) for a plane under [`GroundParams::min_inlier_ratio`]
    /// to count as the ground. Default 0.05. Soil is the lowest surface a camera looking down
    /// sees: what else passes the colour test in the band — browned and senescent leaves,
    /// ridge flanks, clods — lies above it. So on a field browned by blight or senescence, or
    /// on ridges that take most of the band off a 1 cm plane, the plane under everything is
    /// still the ground, while a plane through a canopy layer has the soil beyond it. Not in
    /// the report.
    pub max_below_ratio: f64,
    /// Level the residual tilt (see the module docs). Default true.
    pub level: bool,
    /// Steepest plane accepted, degrees between its normal and the optical axis. Default 15:
    /// the camera is mounted looking down (the S21 within a few degrees of nadir), so a
    /// steeper plane through the band's points is a canopy's flank or a ridge's side seen
    /// through gaps in a closed canopy, not the ground. Not in the report.
    pub max_tilt_deg: f64,
    /// Largest angle between the ground planes of two frames from one mount (a sample's
    /// before and after, a scan and its plot's reference), degrees. Default 5. The camera is
    /// bolted to the robot, so in the camera frame the ground moves only with the robot's
    /// roll and pitch on the bed: a wheel 10 cm higher across a 1.5 m track is 3.8°. A
    /// larger disagreement means one frame's soil does not fix its plane (under a closed
    /// canopy, a ridge flank seen through a gap at the image edge is a 25–30° plane that
    /// holds every soil point in the band); the frame whose soil covers less of the view
    /// is then levelled as the other ([`reconcile`], [`fit_ground_like`]). Not in the
    /// report.
    pub max_mount_change_deg: f64,
    /// Least share of the other frame's [`GroundReport::coverage`] a frame of the same mount
    /// needs to keep its own tilt. Default 0.5. A plane's tilt is measured across the extent
    /// of its soil, so its error grows as that extent shrinks: soil seen in one furrow of a
    /// full canopy (a sixth of the view) gives planes 4–5° off, where a bare-soil frame's is
    /// within 1°, and that is h·sin(4.5°) ≈ 9 cm of horizontal error at a 1.1 m mount. A frame
    /// whose soil covers less than half of what the other's does takes the other's levelling
    /// whatever the angle (the mount's attitude changes by about a degree between drives,
    /// which the registration refines). Not in the report.
    pub min_coverage_ratio: f64,
    /// Largest amount a frame's plane may stand nearer the camera than the plane of another
    /// frame of the same mount, metres. Default 0.1. The camera is bolted to the robot, so
    /// its height above the soil changes between drives only by tyre sinkage, settling soil
    /// and the robot's attitude: a few centimetres (within ±7 cm on 829 of the 830 frames of
    /// six simulated trial seasons; the other was a leaf layer 22 cm up). A plane more than the soil's relief (the band's half-width)
    /// nearer is a layer above the soil: a senescent or browned canopy's leaves read as soil
    /// and, under a closed canopy, outnumber the soil seen in its gaps, so the band found in
    /// the data can be theirs. That frame is levelled as the other. Farther is not checked:
    /// under a canopy only the furrows of ridged soil may be seen. Not in the report.
    pub max_mount_height_change_m: f64,
    /// Seed of the hypothesis sampling. Default 0.
    pub seed: u64,
}

impl Default for GroundParams {
    fn default() -> Self {
        GroundParams {
            band_min_m: None,
            band_max_m: None,
            band_half_width_m: 0.1,
            band_search_m: [0.5, 3.0],
            band_measure: BandMeasure::Depth,
            soil_exgr_below: 0.0,
            inlier_m: 0.01,
            iterations: 1000,
            score_points: 4096,
            min_points: 200,
            min_inlier_ratio: 0.2,
            max_below_ratio: 0.05,
            level: true,
            max_tilt_deg: 15.0,
            max_mount_change_deg: 5.0,
            min_coverage_ratio: 0.5,
            max_mount_height_change_m: 0.1,
            seed: 0,
        }
    }
}

/// Refits below a weakly supported plane before the lowest one is taken (each goes one
/// layer down: a canopy's top, its lower leaves, the soil).
const MAX_DESCENTS: usize = 3;

/// A plane `n·p + d = 0` with unit `n`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Plane {
    /// Unit normal.
    pub normal: [f64; 3],
    /// Offset d.
    pub offset: f64,
}

impl Plane {
    /// Signed distance of `p` from the plane.
    #[inline]
    pub fn distance(&self, p: [f64; 3]) -> f64 {
        self.normal[0] * p[0] + self.normal[1] * p[1] + self.normal[2] * p[2] + self.offset
    }
}

/// The ground fit and the transform it gives (QA for every frame).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroundReport {
    /// The plane in the camera frame; the normal points toward the camera (offset > 0).
    pub plane: Plane,
    /// Soil points in the band (MSAC candidates).
    pub band_points: usize,
    /// The band used, metres from the camera (found in the data unless fixed).
    pub band_m: [f64; 2],
    /// Fraction of the band's points within `inlier_m` of the refined plane.
    pub inlier_ratio: f64,
    /// RMS distance of the inliers from the refined plane, metres.
    pub residual_rms_m: f64,
    /// Height of the optical centre above the plane, metres.
    pub camera_height_m: f64,
    /// Angle between the optical axis and the plane normal, degrees.
    pub tilt_deg: f64,
    /// Whether the tilt was levelled.
    pub levelled: bool,
    /// Camera → ground rigid transform, row-major homogeneous.
    pub transform: [[f64; 4]; 4],
    /// Share of the view whose soil lies on the plane: of an 8 × 8 grid over the image, the
    /// cells holding at least [`COVERED_CELL_POINTS`] inliers. Bare soil covers most of it;
    /// soil seen only through a gap in the canopy, a few cells. What decides which of two
    /// disagreeing frames levels the pair ([`reconcile`]).
    #[serde(default)]
    pub coverage: f64,
    /// Set when this frame was levelled as another frame of the same mount, saying why (its
    /// own plane failed or disagreed with the other's by more than the mount allows).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub levelled_as_other: Option<String>,
}

impl GroundReport {
    /// The camera → ground transform as an isometry.
    pub fn isometry(&self) -> Isometry3<f64> {
        let t = &self.transform;
        let r = Matrix3::new(
            t[0][0], t[0][1], t[0][2], t[1][0], t[1][1], t[1][2], t[2][0], t[2][1], t[2][2],
        );
        let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
        Isometry3::from_parts(Translation3::new(t[0][3], t[1][3], t[2][3]), rot)
    }
}

/// Plane through three points, `None` if they are (nearly) collinear.
fn plane_through(a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> Option<Plane> {
    let u = Vector3::new(b[0] - a[0], b[1] - a[1], b[2] - a[2]);
    let v = Vector3::new(c[0] - a[0], c[1] - a[1], c[2] - a[2]);
    let n = u.cross(&v);
    let len = n.norm();
    if len <= 1e-12 * u.norm() * v.norm() || !len.is_finite() || len == 0.0 {
        return None;
    }
    let n = n / len;
    Some(Plane {
        normal: [n.x, n.y, n.z],
        offset: -(n.x * a[0] + n.y * a[1] + n.z * a[2]),
    })
}

/// Total-least-squares plane of `pts` (centroid and smallest principal axis), summed in
/// order so the result is deterministic.
pub fn fit_least_squares(pts: &[[f64; 3]]) -> Option<Plane> {
    fit_least_squares_of(pts.iter().copied())
}

/// [`fit_least_squares`] of the points an iterator gives (walked twice, in order: the same
/// sums, without collecting the points).
fn fit_least_squares_of(pts: impl Iterator<Item = [f64; 3]> + Clone) -> Option<Plane> {
    let mut c = [0.0; 3];
    let mut count = 0usize;
    for p in pts.clone() {
        for k in 0..3 {
            c[k] += p[k];
        }
        count += 1;
    }
    if count < 3 {
        return None;
    }
    let n = count as f64;
    let c = c.map(|s| s / n);
    let mut m = Matrix3::zeros();
    for p in pts {
        let d = Vector3::new(p[0] - c[0], p[1] - c[1], p[2] - c[2]);
        m += d * d.transpose();
    }
    let eig = m.symmetric_eigen();
    let (imin, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    let v = eig.eigenvectors.column(imin).into_owned();
    let v = v / v.norm();
    if !v.iter().all(|x| x.is_finite()) {
        return None;
    }
    Some(Plane {
        normal: [v.x, v.y, v.z],
        offset: -(v.x * c[0] + v.y * c[1] + v.z * c[2]),
    })
}

/// MSAC on `pts` with truncation `t`, then least-squares refinement on the inliers.
/// Returns the plane and its inlier mask.
pub fn msac(pts: &[[f64; 3]], p: &GroundParams) -> Option<(Plane, Vec<bool>)> {
    if pts.len() < 3 {
        return None;
    }
    let t2 = p.inlier_m * p.inlier_m;
    let min_nz = p.max_tilt_deg.to_radians().cos();
    let step = (pts.len() / p.score_points.max(1)).max(1);
    let score: Vec<[f64; 3]> = pts.iter().step_by(step).copied().collect();
    // The hypotheses first (the generator's sequence is the same as drawing them one by
    // one), then scored in blocks in parallel.
    let mut rng = SplitMix64::new(p.seed);
    let hypotheses: Vec<Plane> = (0..p.iterations)
        .filter_map(|_| {
            let (i, j, k) = (
                rng.below(pts.len()),
                rng.below(pts.len()),
                rng.below(pts.len()),
            );
            if i == j || j == k || i == k {
                return None;
            }
            plane_through(pts[i], pts[j], pts[k]).filter(|h| h.normal[2].abs() >= min_nz)
        })
        .collect();
    // Torr & Zisserman's MSAC cost: inliers pay e², outliers a constant t². A partial sum
    // of non-negative terms never decreases, so a score stops once it reaches the best
    // cost of the blocks before: it cannot win. The best is the first hypothesis of least
    // cost, exactly as scoring them all one by one (a hypothesis stopped against that
    // threshold costs at least it, which the running best never exceeds). On soil the stop
    // rarely comes early (random triples of soil points give planes within a few times the
    // best cost), so the time is the sum's chain of dependent additions: four hypotheses
    // are scored in one pass over the points, each summed in the same order as alone.
    const LANES: usize = 4;
    let costs_of = |g: &[Plane], stop: f64| -> [Option<f64>; LANES] {
        let h: [Plane; LANES] = std::array::from_fn(|l| g[l.min(g.len() - 1)]);
        let mut sum = [0.0f64; LANES];
        let mut stopped = [false; LANES];
        for part in score.chunks(256) {
            for &q in part {
                for l in 0..LANES {
                    let e = h[l].distance(q);
                    sum[l] += (e * e).min(t2);
                }
            }
            for l in 0..LANES {
                stopped[l] |= sum[l] >= stop;
            }
            if stopped.iter().all(|&x| x) {
                break;
            }
        }
        std::array::from_fn(|l| (!stopped[l]).then_some(sum[l]))
    };
    const BLOCK: usize = 32;
    let mut best: Option<(f64, Plane)> = None;
    for block in hypotheses.chunks(BLOCK) {
        let stop = best.map_or(f64::INFINITY, |b| b.0);
        let costs: Vec<[Option<f64>; LANES]> =
            block.par_chunks(LANES).map(|g| costs_of(g, stop)).collect();
        for (h, c) in block.iter().zip(costs.iter().flatten()) {
            if let Some(c) = *c
                && best.as_ref().is_none_or(|(b, _)| c < *b)
            {
                best = Some((c, *h));
            }
        }
    }
    let (_, mut plane) = best?;
    // The refinement stays in the hypotheses' cone: the inliers of a plane at the cone's edge
    // can pull a least-squares plane out of it (soil on a ridge flank: a 12° hypothesis
    // refines to the flank's 27°), and a plane steeper than the mount can see is not the
    // ground whichever step found it.
    for _ in 0..2 {
        let pl = plane;
        let sel = pts
            .iter()
            .copied()
            .filter(move |&q| pl.distance(q).abs() < p.inlier_m);
        match fit_least_squares_of(sel) {
            Some(r) if r.normal[2].abs() >= min_nz => plane = r,
            _ => break,
        }
    }
    let mask = pts
        .iter()
        .map(|&q| plane.distance(q).abs() < p.inlier_m)
        .collect();
    Some((plane, mask))
}

/// Bin of the soil-distance histogram, metres.
const BAND_BIN_M: f64 = 0.005;
/// Half-width of the histogram's smoothing window, bins (±2 cm: wider than the depth noise
/// at any mount height, narrower than a ridge).
const BAND_SMOOTH_BINS: usize = 4;

/// The soil band found in the data (module docs, step 1): the mode of the soil-coloured
/// points' distances, refined to their median within ± the half-width, ± the half-width.
fn soil_band(
    cloud: &Cloud,
    p: &GroundParams,
    dist_of: impl Fn(&[f64; 3]) -> f64,
) -> Result<[f64; 2]> {
    let [lo, hi] = p.band_search_m;
    let bins = ((hi - lo) / BAND_BIN_M).ceil().max(1.0) as usize;
    let mut hist = vec![0u32; bins];
    // The soil distances in the search range, walked twice (histogram, then the ones near
    // the mode) rather than collected: a frame's worth of them is megabytes of fresh memory.
    let soil_dists = || {
        cloud
            .xyz
            .iter()
            .zip(&cloud.exgr)
            .filter(|&(_, &e)| colour::is_soil(e, p.soil_exgr_below))
            .map(|(q, _)| dist_of(q))
            .filter(|&d| d >= lo && d < hi)
    };
    let mut searched = 0usize;
    for d in soil_dists() {
        hist[(((d - lo) / BAND_BIN_M) as usize).min(bins - 1)] += 1;
        searched += 1;
    }
    let k = BAND_SMOOTH_BINS;
    let smooth = |i: usize| -> u64 {
        hist[i.saturating_sub(k)..(i + k + 1).min(bins)]
            .iter()
            .map(|&c| u64::from(c))
            .sum()
    };
    // The soil is the farthest large surface: under a closed canopy, leaves in shade or
    // browned read as soil by colour and can outnumber it, but they stand nearer. So the mode
    // is the farthest local peak of the smoothed histogram holding at least a quarter of the
    // highest one's count (outliers far beyond the soil are a few points, not a peak).
    let counts: Vec<u64> = (0..bins).map(smooth).collect();
    let top = counts.iter().copied().max().unwrap_or(0);
    let peak = |i: usize| {
        counts[i] * 4 >= top
            && counts[i] > 0
            && (i == 0 || counts[i] >= counts[i - 1])
            && (i + 1 == bins || counts[i] >= counts[i + 1])
    };
    let mode_bin = (0..bins)
        .rev()
        .find(|&i| peak(i))
        .map_or((0, 0), |i| (i, counts[i]));
    if mode_bin.1 < p.min_points.max(3) as u64 {
        return Err(Error::Pipeline(format!(
            "ground: only {} soil-coloured points {lo}–{hi} m from the camera, too few to find \
             the soil's distance (need {})",
            searched, p.min_points
        )));
    }
    let mode = lo + (mode_bin.0 as f64 + 0.5) * BAND_BIN_M;
    let h = p.band_half_width_m;
    let mut near: Vec<f64> = soil_dists().filter(|d| (d - mode).abs() <= h).collect();
    let mid = near.len() / 2;
    let (_, centre, _) = near.select_nth_unstable_by(mid, f64::total_cmp);
    Ok([*centre - h, *centre + h])
}

/// Fit the ground of `cloud` (camera frame) and return the camera → ground transform.
pub fn fit_ground(cloud: &Cloud, p: &GroundParams) -> Result<GroundReport> {
    let dist_of = |q: &[f64; 3]| match p.band_measure {
        BandMeasure::Depth => q[2],
        BandMeasure::Range => (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt(),
    };
    let [band_min_m, band_max_m] = match (p.band_min_m, p.band_max_m) {
        (Some(a), Some(b)) => [a, b],
        _ => soil_band(cloud, p, dist_of)?,
    };
    let band: Vec<[f64; 3]> = cloud
        .xyz
        .iter()
        .zip(&cloud.exgr)
        .filter(|&(q, &e)| {
            let dist = dist_of(q);
            colour::is_soil(e, p.soil_exgr_below) && dist >= band_min_m && dist <= band_max_m
        })
        .map(|(q, _)| *q)
        .collect();
    if band.len() < p.min_points.max(3) {
        return Err(Error::Pipeline(format!(
            "ground: only {} soil points {:.2}–{:.2} m from the camera (need {})",
            band.len(),
            band_min_m,
            band_max_m,
            p.min_points
        )));
    }
    let (mut plane, mut mask) = msac(&band, p).ok_or_else(|| {
        Error::Pipeline(format!(
            "ground: no plane through the {} band soil points",
            band.len()
        ))
    })?;
    // A weakly supported plane with much of the band beyond it is a layer above the soil: a
    // senescent or browned canopy's leaves, flat and soil-coloured, can outnumber the soil
    // between them. Fit again on what lies beyond, down to the lowest supported plane.
    let support = |pl: &Plane| {
        band.iter()
            .filter(|q| pl.distance(**q).abs() < p.inlier_m)
            .count()
    };
    if (support(&plane) as f64) < p.min_inlier_ratio * band.len() as f64 {
        for _ in 0..MAX_DESCENTS {
            let toward = plane.offset.signum();
            let beyond: Vec<[f64; 3]> = band
                .iter()
                .filter(|q| toward * plane.distance(**q) < -3.0 * p.inlier_m)
                .copied()
                .collect();
            if (beyond.len() as f64) <= p.max_below_ratio * band.len() as f64
                || beyond.len() < p.min_points
            {
                break;
            }
            // The lower plane must be a surface, not a scatter: it holds a good share of
            // what lies beyond (soil under leaves does; stereo noise behind it does not).
            let need = p.min_points.max(beyond.len() / 4);
            match msac(&beyond, p) {
                Some((lower, _)) if support(&lower) >= need => plane = lower,
                _ => break,
            }
        }
        mask = band
            .iter()
            .map(|q| plane.distance(*q).abs() < p.inlier_m)
            .collect();
    }
    let inl: Vec<f64> = band
        .iter()
        .zip(&mask)
        .filter(|(_, m)| **m)
        .map(|(q, _)| plane.distance(*q))
        .collect();
    let inlier_ratio = inl.len() as f64 / band.len() as f64;
    // Orient the normal toward the camera (the origin), so the offset is its height and a
    // negative distance lies beyond the plane.
    if plane.offset < 0.0 {
        plane.normal = plane.normal.map(|x| -x);
        plane.offset = -plane.offset;
    }
    let beyond = band
        .iter()
        .filter(|q| plane.distance(**q) < -3.0 * p.inlier_m)
        .count() as f64
        / band.len() as f64;
    let lowest = inl.len() >= p.min_points && beyond <= p.max_below_ratio;
    if inlier_ratio < p.min_inlier_ratio && !lowest {
        return Err(Error::Pipeline(format!(
            "ground: plane fits only {:.0} % of {} band soil points (need {:.0} %, or a plane \
             with {:.0} % of them beyond it, not {:.0} %)",
            100.0 * inlier_ratio,
            band.len(),
            100.0 * p.min_inlier_ratio,
            100.0 * p.max_below_ratio,
            100.0 * beyond
        )));
    }
    let residual_rms_m = (inl.iter().map(|e| e * e).sum::<f64>() / inl.len() as f64).sqrt();
    let n = Vector3::from(plane.normal);
    let tilt_deg = n
        .dot(&Vector3::new(0.0, 0.0, -1.0))
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees();
    // Section 3.1.1's fixed 180° rotations about y then z: (x, y, z) → (x, −y, −z).
    let flip = Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0);
    let (r, t) = if p.level {
        // Smallest rotation taking the flipped normal to +z; then z = n·p + d.
        let nf = flip * n;
        let lev =
            Rotation3::rotation_between(&nf, &Vector3::z()).unwrap_or_else(Rotation3::identity);
        (lev.matrix() * flip, Vector3::new(0.0, 0.0, plane.offset))
    } else {
        // The plane's depth on the optical axis: n_z·z + d = 0.
        if n.z.abs() < 1e-6 {
            return Err(Error::Pipeline(
                "ground: plane parallel to the optical axis".into(),
            ));
        }
        let d0 = -plane.offset / n.z;
        (flip, Vector3::new(0.0, 0.0, d0))
    };
    let mut transform = [[0.0; 4]; 4];
    for i in 0..3 {
        for j in 0..3 {
            transform[i][j] = r[(i, j)];
        }
        transform[i][3] = t[i];
    }
    transform[3][3] = 1.0;
    Ok(GroundReport {
        plane,
        band_points: band.len(),
        band_m: [band_min_m, band_max_m],
        inlier_ratio,
        residual_rms_m,
        camera_height_m: plane.offset,
        tilt_deg,
        levelled: p.level,
        transform,
        coverage: coverage(cloud, &band, &plane, p.inlier_m),
        levelled_as_other: None,
    })
}

/// Cells per side of the grid [`GroundReport::coverage`] counts.
const COVERAGE_CELLS: usize = 8;
/// Fewest inliers that cover a cell: a patch of about 7 × 7 pixels, against thousands of
/// pixels per cell at any mount height.
pub const COVERED_CELL_POINTS: usize = 50;

/// [`GroundReport::coverage`]: the cells of an 8 × 8 grid over the view (the cloud's extent
/// in normalised image coordinates x/z, y/z) holding at least [`COVERED_CELL_POINTS`] of the
/// band points within `inlier_m` of `plane`.
fn coverage(cloud: &Cloud, band: &[[f64; 3]], plane: &Plane, inlier_m: f64) -> f64 {
    let image = |q: &[f64; 3]| (q[2] > 0.0).then(|| [q[0] / q[2], q[1] / q[2]]);
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for uv in cloud.xyz.iter().filter_map(image) {
        for k in 0..2 {
            lo[k] = lo[k].min(uv[k]);
            hi[k] = hi[k].max(uv[k]);
        }
    }
    if !(hi[0] > lo[0] && hi[1] > lo[1]) {
        return 0.0;
    }
    let n = COVERAGE_CELLS;
    let cell = |k: usize, x: f64| (((x - lo[k]) / (hi[k] - lo[k]) * n as f64) as usize).min(n - 1);
    let mut counts = vec![0usize; n * n];
    for q in band.iter().filter(|q| plane.distance(**q).abs() < inlier_m) {
        if let Some(uv) = image(q) {
            counts[cell(1, uv[1]) * n + cell(0, uv[0])] += 1;
        }
    }
    counts.iter().filter(|&&c| c >= COVERED_CELL_POINTS).count() as f64 / (n * n) as f64
}

/// Angle between two planes' normals, degrees (either orientation).
pub fn angle_between_deg(a: &Plane, b: &Plane) -> f64 {
    let (u, v) = (Vector3::from(a.normal), Vector3::from(b.normal));
    u.dot(&v).abs().clamp(0.0, 1.0).acos().to_degrees()
}

/// `other`'s levelling, for a frame of the same mount whose own could not be used: `why`.
fn levelled_as(other: &GroundReport, why: String) -> GroundReport {
    GroundReport {
        levelled_as_other: Some(why),
        ..other.clone()
    }
}

/// The ground of a frame from the same mount as `like` (a season scan and its plot's
/// bare-soil reference): its own fit unless its soil covers less than
/// [`GroundParams::min_coverage_ratio`] of what `like`'s does, or its plane disagrees with
/// `like`'s by more than [`GroundParams::max_mount_change_deg`] while covering less of the
/// view, or it stands more than [`GroundParams::max_mount_height_change_m`] nearer the
/// camera than `like`'s (a layer of leaves above the soil); then `like`'s levelling,
/// [`GroundReport::levelled_as_other`] saying why. That is
/// the better levelling for a closed canopy, not a failure: the frame is not weaker for it.
///
/// # Errors
/// The frame's own fit failed (the caller decides whether to level it as `like`).
pub fn fit_ground_like(
    cloud: &Cloud,
    like: &GroundReport,
    p: &GroundParams,
) -> Result<GroundReport> {
    let own = fit_ground(cloud, p)?;
    Ok(match weaker(&own, like, p) {
        Some(why) => levelled_as(like, why),
        None => own,
    })
}

/// Why `own` is to be levelled as `other` (a frame of the same mount), if it is: its plane
/// stands nearer the camera than the mount's height can change, or its soil covers too
/// little of what the other's does to fix a tilt, or its plane disagrees with the other's by
/// more than the mount allows while its soil covers less of the view.
fn weaker(own: &GroundReport, other: &GroundReport, p: &GroundParams) -> Option<String> {
    let angle = angle_between_deg(&own.plane, &other.plane);
    let (a, b) = (100.0 * own.coverage, 100.0 * other.coverage);
    let nearer = other.camera_height_m - own.camera_height_m;
    if own.coverage < p.min_coverage_ratio * other.coverage {
        Some(format!(
            "ground: soil covering {a:.0} % of the view against the other frame's {b:.0} % \
             cannot fix the tilt (its plane is {angle:.1}° off the other's)"
        ))
    } else if angle > p.max_mount_change_deg && own.coverage < other.coverage {
        Some(format!(
            "ground: plane {angle:.1}° off the other frame's (one rigid mount changes at most \
             {:.0}°), its soil covering {a:.0} % of the view against {b:.0} %",
            p.max_mount_change_deg
        ))
    } else if nearer > p.max_mount_height_change_m {
        Some(format!(
            "ground: plane {:.0} cm nearer the camera than the other frame's (one rigid mount's \
             height changes by at most {:.0} cm): a layer above the soil, e.g. leaves that read \
             as soil",
            100.0 * nearer,
            100.0 * p.max_mount_height_change_m
        ))
    } else {
        None
    }
}

/// The grounds of a pair of frames from one mount (a sample's before and after), each
/// fitted on its own: where one fit failed, or one frame's soil covers too little of what
/// the other's does to fix its tilt ([`GroundParams::min_coverage_ratio`]), or the planes
/// disagree by more than [`GroundParams::max_mount_change_deg`], the frame whose soil
/// covers less of the view is levelled as the other, its [`GroundReport::levelled_as_other`] saying why; the
/// registration refines the few centimetres and degrees the two drives' attitude differ by.
///
/// # Errors
/// When neither frame's fit succeeded (the first frame's error).
pub fn reconcile(
    a: Result<GroundReport>,
    b: Result<GroundReport>,
    p: &GroundParams,
) -> Result<(GroundReport, GroundReport)> {
    match (a, b) {
        (Ok(a), Ok(b)) => match (weaker(&a, &b, p), weaker(&b, &a, p)) {
            (Some(why), _) => Ok((levelled_as(&b, why), b)),
            (None, Some(why)) => Ok((a.clone(), levelled_as(&a, why))),
            (None, None) => Ok((a, b)),
        },
        (Ok(a), Err(e)) => Ok((a.clone(), levelled_as(&a, e.to_string()))),
        (Err(e), Ok(b)) => Ok((levelled_as(&b, e.to_string()), b)),
        (Err(e), Err(_)) => Err(e),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A tilted plane with Gaussian noise plus a fraction of uniform outliers.
    fn noisy_plane(n: usize, outliers: f64, seed: u64) -> (Vec<[f64; 3]>, Plane) {
        let normal = Vector3::new(0.03, -0.05, -1.0).normalize();
        let offset = 1.7;
        let mut rng = SplitMix64::new(seed);
        let mut pts = Vec::with_capacity(n);
        for _ in 0..n {
            let x = rng.unit() * 3.0 - 1.5;
            let y = rng.unit() * 1.6 - 0.8;
            // Solve n·p + d = 0 for z.
            let z = -(offset + normal.x * x + normal.y * y) / normal.z;
            if rng.unit() < outliers {
                pts.push([x, y, z - 0.4 + rng.unit() * 0.5]);
            } else {
                pts.push([x, y, z + 0.003 * rng.normal()]);
            }
        }
        let p = Plane {
            normal: [-normal.x, -normal.y, -normal.z],
            offset: -offset,
        };
        (pts, p)
    }

    #[test]
    fn msac_survives_forty_percent_outliers() {
        let (pts, truth) = noisy_plane(20_000, 0.4, 7);
        let (mut fit, _) = msac(&pts, &GroundParams::default()).unwrap();
        if fit.offset * truth.offset < 0.0 {
            fit.normal = fit.normal.map(|x| -x);
            fit.offset = -fit.offset;
        }
        let a = Vector3::from(fit.normal);
        let b = Vector3::from(truth.normal);
        let angle = a.dot(&b).clamp(-1.0, 1.0).acos().to_degrees();
        assert!(angle < 0.2, "normal off by {angle}°");
        assert!(
            (fit.offset - truth.offset).abs() < 0.002,
            "offset {} vs {}",
            fit.offset,
            truth.offset
        );
    }

    #[test]
    fn msac_is_deterministic_for_a_seed() {
        let (pts, _) = noisy_plane(5_000, 0.3, 1);
        let p = GroundParams::default();
        assert_eq!(msac(&pts, &p).unwrap().0, msac(&pts, &p).unwrap().0);
    }

    fn soil_cloud(pts: Vec<[f64; 3]>) -> Cloud {
        let n = pts.len();
        Cloud {
            xyz: pts,
            rgb: vec![[120, 90, 60]; n],
            exgr: vec![-0.3; n],
        }
    }

    #[test]
    fn levelled_transform_puts_the_plane_at_z_zero() {
        let (pts, _) = noisy_plane(20_000, 0.0, 3);
        let cloud = soil_cloud(pts.clone());
        let g = fit_ground(&cloud, &GroundParams::default()).unwrap();
        assert!((g.camera_height_m - 1.7).abs() < 0.002);
        let tilt: f64 = Vector3::new(0.03f64, -0.05, -1.0)
            .normalize()
            .dot(&-Vector3::z())
            .acos()
            .to_degrees();
        assert!((g.tilt_deg - tilt).abs() < 0.05, "{} vs {tilt}", g.tilt_deg);
        let iso = g.isometry();
        let mut worst: f64 = 0.0;
        for q in &pts {
            let r = iso * nalgebra::Point3::from(*q);
            worst = worst.max(r.z.abs());
        }
        assert!(
            worst < 0.015,
            "levelled ground within noise of z = 0, worst {worst}"
        );
        // The camera sits right above the origin at its height.
        let cam = iso * nalgebra::Point3::origin();
        assert!(cam.x.abs() < 1e-12 && cam.y.abs() < 1e-12);
        assert!((cam.z - g.camera_height_m).abs() < 1e-12);
    }

    #[test]
    fn unlevelled_transform_is_the_reports_flip_and_shift() {
        let (pts, _) = noisy_plane(20_000, 0.0, 3);
        let p = GroundParams {
            level: false,
            ..GroundParams::default()
        };
        let g = fit_ground(&soil_cloud(pts), &p).unwrap();
        let m = g.transform;
        assert_eq!([m[0][0], m[1][1], m[2][2]], [1.0, -1.0, -1.0]);
        // Plane depth on the axis: z = 1.7 / 1.0 along the normal's z component.
        let n = Vector3::new(0.03, -0.05, -1.0).normalize();
        assert!((m[2][3] - 1.7 / -n.z).abs() < 0.003, "{}", m[2][3]);
    }

    #[test]
    fn too_few_band_points_is_an_error_naming_the_count() {
        let cloud = soil_cloud(vec![[0.0, 0.0, 1.7]; 10]);
        let e = fit_ground(&cloud, &GroundParams::default()).unwrap_err();
        assert!(
            e.to_string().contains("only 10 soil-coloured points"),
            "{e}"
        );
        let fixed = GroundParams {
            band_min_m: Some(1.6),
            band_max_m: Some(1.8),
            ..GroundParams::default()
        };
        let e = fit_ground(&cloud, &fixed).unwrap_err();
        assert!(
            e.to_string().contains("only 10 soil points 1.60–1.80 m"),
            "{e}"
        );
    }

    /// Flat soil `h` m below a nadir camera, with a robot part 0.35 m above it in a strip.
    fn soil_at(h: f64) -> Cloud {
        let mut pts = Vec::new();
        for i in 0..200 {
            for j in 0..100 {
                let (x, y) = (i as f64 * 0.01 - 1.0, j as f64 * 0.01 - 0.5);
                let z = if j < 10 {
                    h - 0.35
                } else {
                    h + 0.004 * ((i * 7 + j * 3) % 5) as f64
                };
                pts.push([x, y, z]);
            }
        }
        soil_cloud(pts)
    }

    #[test]
    fn the_band_follows_the_camera_height() {
        for h in [1.1, 1.13, 1.4, 1.7, 2.0] {
            let g = fit_ground(&soil_at(h), &GroundParams::default()).unwrap();
            // The soil's relief is 0–16 mm below the nominal height, 8 mm on average.
            assert!(
                (g.camera_height_m - h - 0.008).abs() < 0.003,
                "h {h}: {g:?}"
            );
            assert!(
                (g.band_m[0] - (h - 0.1)).abs() < 0.02 && (g.band_m[1] - (h + 0.1)).abs() < 0.02,
                "h {h}: band {:?}",
                g.band_m
            );
        }
        // The report's mount: its 1.6–1.8 m band.
        let g = fit_ground(&soil_at(1.692), &GroundParams::default()).unwrap();
        assert!(
            (g.band_m[0] - 1.6).abs() < 0.006 && (g.band_m[1] - 1.8).abs() < 0.006,
            "{:?}",
            g.band_m
        );
    }

    #[test]
    fn the_band_is_the_soil_under_a_canopy_that_reads_as_soil() {
        // Half the view is shaded leaves 0.4 m above the soil, with a soil colour: more of
        // them than of soil, but the soil lies farther.
        let mut c = soil_at(1.7);
        let n = c.xyz.len();
        for k in 0..(6 * n / 10) {
            c.xyz[k][2] = 1.3 + 0.001 * (k % 7) as f64;
        }
        let g = fit_ground(&c, &GroundParams::default()).unwrap();
        assert!((g.camera_height_m - 1.708).abs() < 0.005, "{g:?}");
    }

    #[test]
    fn a_steep_plane_with_more_points_is_not_the_ground() {
        // 50 000 band points on a 30° slope (a canopy's flank), 10 000 on level ground at
        // 1.75 m: the level plane is the ground.
        let mut pts = Vec::new();
        for i in 0..250 {
            for j in 0..200 {
                let x = i as f64 * 0.002 - 0.25;
                pts.push([
                    x,
                    j as f64 * 0.005 - 0.5,
                    1.7 + x * 30f64.to_radians().tan(),
                ]);
            }
        }
        for i in 0..100 {
            for j in 0..100 {
                pts.push([i as f64 * 0.02 - 1.0, j as f64 * 0.01 - 0.5, 1.75]);
            }
        }
        let p = GroundParams {
            band_min_m: Some(1.55),
            band_max_m: Some(1.85),
            min_inlier_ratio: 0.1,
            ..GroundParams::default()
        };
        let g = fit_ground(&soil_cloud(pts), &p).unwrap();
        assert!(
            g.tilt_deg < 1.0 && (g.camera_height_m - 1.75).abs() < 0.002,
            "{g:?}"
        );
    }

    /// Soil at 1.7 m under a browned canopy: `soil` of the band's points on the plane, the
    /// rest soil-coloured leaves 2–18 cm above it (and, for `below`, that share scattered
    /// 8–20 cm beyond it instead: no surface, so nothing to descend to).
    fn browned(soil: f64, below: f64) -> Vec<[f64; 3]> {
        let mut rng = SplitMix64::new(3);
        (0..20_000)
            .map(|_| {
                let (x, y) = (rng.unit() * 3.0 - 1.5, rng.unit() * 1.6 - 0.8);
                let u = rng.unit();
                let z = if u < soil {
                    1.7 + 0.002 * rng.normal()
                } else if u < soil + below {
                    1.78 + 0.12 * rng.unit()
                } else {
                    1.68 - 0.16 * rng.unit()
                };
                [x, y, z]
            })
            .collect()
    }

    #[test]
    fn soil_under_browned_leaves_is_the_ground_though_it_holds_few_of_the_band() {
        let p = GroundParams {
            band_min_m: Some(1.5),
            band_max_m: Some(1.9),
            ..GroundParams::default()
        };
        let g = fit_ground(&soil_cloud(browned(0.12, 0.0)), &p).unwrap();
        assert!(g.inlier_ratio < p.min_inlier_ratio, "{}", g.inlier_ratio);
        assert!((g.camera_height_m - 1.7).abs() < 0.003, "{g:?}");
        // With a tenth of the band beyond it, the same plane is a layer, not the ground.
        let e = fit_ground(&soil_cloud(browned(0.12, 0.1)), &p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("beyond it"), "{e}");
    }

    #[test]
    fn a_flat_senescent_leaf_layer_above_the_soil_is_not_taken_for_it() {
        // 45 % of the band a flat layer of yellowed leaves 8 cm above the soil, 15 % soil
        // beneath, the rest leaves in between: MSAC alone finds the layer.
        let mut rng = SplitMix64::new(5);
        let pts: Vec<[f64; 3]> = (0..20_000)
            .map(|_| {
                let (x, y) = (rng.unit() * 3.0 - 1.5, rng.unit() * 1.6 - 0.8);
                let u = rng.unit();
                let z = if u < 0.45 {
                    1.62 + 0.002 * rng.normal()
                } else if u < 0.6 {
                    1.7 + 0.002 * rng.normal()
                } else {
                    1.63 + 0.06 * rng.unit()
                };
                [x, y, z]
            })
            .collect();
        let p = GroundParams {
            band_min_m: Some(1.5),
            band_max_m: Some(1.9),
            min_inlier_ratio: 0.5,
            ..GroundParams::default()
        };
        let g = fit_ground(&soil_cloud(pts), &p).unwrap();
        assert!((g.camera_height_m - 1.7).abs() < 0.003, "{g:?}");
    }

    /// Ridged soil 1.1 m below a nadir camera (ridges 12 cm crest to furrow, 0.75 m apart,
    /// along y), seen whole (`canopy = false`) or under a closed green canopy 0.55 m from the
    /// camera that leaves only a 15 cm strip at the image's left edge open — one ridge
    /// flank, a 27° slope, as a camera-low frame of a full canopy sees it.
    fn ridged(canopy: bool) -> Cloud {
        let mut c = Cloud {
            xyz: Vec::new(),
            rgb: Vec::new(),
            exgr: Vec::new(),
        };
        let tau = std::f64::consts::TAU;
        let mut rng = SplitMix64::new(11);
        for i in 0..300 {
            for j in 0..180 {
                let (x, y) = (i as f64 * 0.005 - 0.75, j as f64 * 0.005 - 0.45);
                let open = !canopy || x < -0.6;
                // The simulator's ridge: a cosine flattened as a ridger leaves it, 3 mm
                // clods and stereo noise on top.
                let phase = tau * (x + 0.675) / 0.75 + 0.25 * tau;
                let ridge = phase.cos() + 0.12 * (2.0 * phase).cos() - 0.12;
                let z = if open {
                    1.1 + 0.06 * ridge + 0.003 * rng.normal()
                } else {
                    0.55
                };
                c.xyz.push([x, y, z]);
                c.rgb.push(if open { [120, 90, 60] } else { [60, 140, 50] });
                c.exgr.push(if open { -0.3 } else { 0.3 });
            }
        }
        c
    }

    /// [`reconcile`] of `first` and `second` given in either order, each time as (what became
    /// of `first`, what became of `second`).
    fn reconciled_both_ways(
        first: &GroundReport,
        second: &GroundReport,
        p: &GroundParams,
    ) -> [(GroundReport, GroundReport); 2] {
        let (a, b) = reconcile(Ok(first.clone()), Ok(second.clone()), p).unwrap();
        let (d, c) = reconcile(Ok(second.clone()), Ok(first.clone()), p).unwrap();
        [(a, b), (c, d)]
    }

    #[test]
    fn a_ridge_flank_under_a_closed_canopy_is_levelled_as_the_bare_frame() {
        let p = GroundParams::default();
        let bare = fit_ground(&ridged(false), &p).unwrap();
        // The bare frame's plane lies along the furrows or crests: level.
        assert!(bare.tilt_deg < 1.0, "{bare:?}");
        // Alone, the flank's soil gives a plane tilted well beyond what the mount can change
        // by (the refinement kept inside the 15° cone, or it takes the flank's 27°).
        let flank = fit_ground(&ridged(true), &p).unwrap();
        assert!(
            flank.tilt_deg > 2.0 * p.max_mount_change_deg && flank.tilt_deg <= p.max_tilt_deg,
            "{flank:?}"
        );
        assert!(
            flank.coverage < 0.1 && bare.coverage > 0.5,
            "{flank:?} {bare:?}"
        );
        // Together, the flank frame is levelled as the bare one, whichever comes first.
        for (f, g) in reconciled_both_ways(&flank, &bare, &p) {
            assert_eq!(f.plane, bare.plane);
            assert!(
                f.levelled_as_other
                    .as_deref()
                    .unwrap()
                    .contains("off the other")
            );
            assert_eq!(g, bare);
        }
        // The season's scan against its bare-soil reference: levelled as it, saying why.
        let g = fit_ground_like(&ridged(true), &bare, &p).unwrap();
        assert_eq!(g.plane, bare.plane);
        let why = g.levelled_as_other.as_deref().unwrap();
        assert!(why.contains("cannot fix the tilt"), "{why}");
        // A frame that fails outright borrows the other's plane; both failing is an error.
        let fail = || Err(Error::Pipeline("ground: none".into()));
        let (a, _) = reconcile(fail(), Ok(bare.clone()), &p).unwrap();
        assert_eq!(a.plane, bare.plane);
        assert!(reconcile(fail(), fail(), &p).is_err());
    }

    #[test]
    fn two_frames_a_few_degrees_apart_keep_their_own_planes() {
        // Two views of open soil, the robot 3° rolled between them: within the mount's change.
        let p = GroundParams::default();
        let (pa, _) = noisy_plane(20_000, 0.0, 3);
        let roll = Rotation3::from_axis_angle(&Vector3::y_axis(), 3f64.to_radians());
        let pb: Vec<[f64; 3]> = pa
            .iter()
            .map(|q| (roll * Vector3::from(*q)).into())
            .collect();
        let (ga, gb) = (
            fit_ground(&soil_cloud(pa), &p).unwrap(),
            fit_ground(&soil_cloud(pb.clone()), &p).unwrap(),
        );
        let angle = angle_between_deg(&ga.plane, &gb.plane);
        assert!((angle - 3.0).abs() < 0.1, "{angle}");
        let (ra, rb) = reconcile(Ok(ga.clone()), Ok(gb.clone()), &p).unwrap();
        assert_eq!((ra, rb), (ga.clone(), gb.clone()));
        assert_eq!(fit_ground_like(&soil_cloud(pb), &ga, &p).unwrap(), gb);
    }

    /// Soil at 1.7 m seen in a strip at the image's left edge (a tenth of the view), the
    /// rest a flat layer of soil-coloured senescent leaves 22 cm above it, or (`bare`) soil
    /// everywhere.
    fn leaf_layer(bare: bool) -> Cloud {
        let mut rng = SplitMix64::new(17);
        let pts: Vec<[f64; 3]> = (0..30_000)
            .map(|_| {
                let (x, y) = (rng.unit() * 3.0 - 1.5, rng.unit() * 1.6 - 0.8);
                let z = if bare || x < -1.2 { 1.7 } else { 1.48 };
                [x, y, z + 0.003 * rng.normal()]
            })
            .collect();
        soil_cloud(pts)
    }

    #[test]
    fn a_leaf_layer_far_above_the_other_frames_soil_is_levelled_as_that_frame() {
        let p = GroundParams::default();
        let bare = fit_ground(&leaf_layer(true), &p).unwrap();
        assert!((bare.camera_height_m - 1.7).abs() < 0.003, "{bare:?}");
        // Alone, the leaves outnumber the soil four to one in the band's histogram and are
        // taken for the ground, covering most of the view.
        let leaves = fit_ground(&leaf_layer(false), &p).unwrap();
        assert!((leaves.camera_height_m - 1.48).abs() < 0.003, "{leaves:?}");
        assert!(leaves.coverage > p.min_coverage_ratio * bare.coverage);
        // Against a frame of the same mount, a plane 22 cm nearer is not the soil.
        let g = fit_ground_like(&leaf_layer(false), &bare, &p).unwrap();
        assert_eq!(g.plane, bare.plane);
        let why = g.levelled_as_other.as_deref().unwrap();
        assert!(why.contains("22 cm nearer the camera"), "{why}");
        for (l, b) in reconciled_both_ways(&leaves, &bare, &p) {
            assert_eq!((l.plane, b.plane), (bare.plane, bare.plane));
        }
        // Within the mount's change, each frame keeps its own plane: soil 8 cm nearer (tyres
        // sunk in, another bed's height) is still the soil.
        let lifted: Vec<[f64; 3]> = leaf_layer(true)
            .xyz
            .iter()
            .map(|q| [q[0], q[1], q[2] - 0.08])
            .collect();
        let own = fit_ground(&soil_cloud(lifted.clone()), &p).unwrap();
        assert_eq!(
            fit_ground_like(&soil_cloud(lifted), &bare, &p).unwrap(),
            own
        );
    }

    #[test]
    fn range_band_keeps_only_the_disc_under_the_camera() {
        let pts = vec![[0.0, 0.0, 1.7], [1.0, 0.0, 1.7]];
        let cloud = soil_cloud(pts);
        let p = GroundParams {
            band_measure: BandMeasure::Range,
            band_min_m: Some(1.6),
            band_max_m: Some(1.8),
            min_points: 2,
            ..GroundParams::default()
        };
        let e = fit_ground(&cloud, &p).unwrap_err().to_string();
        assert!(e.contains("only 1 soil points"), "{e}");
    }
}
