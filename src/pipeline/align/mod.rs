//! Aligning "before" (moving) onto "after" (fixed) (report section 3.2.1).
//!
//! # Method
//!
//! 1. Mask ([`AlignMask`]): a sample pair ignores what changed between its clouds at the
//!    initial pose ([`changed`]; the report ignores the centre 1.5 m of each cloud, section
//!    3.2.1, so that the removed plant does not pull the fit: [`SampleMask::Centre`]); a
//!    season pair, where the plants grow everywhere, uses soil points only (ExGR < 0).
//! 2. Both clouds are averaged on a 27 mm voxel grid (3.2.1): the centroid of each occupied
//!    voxel, so ICP runs on ~10⁴ points instead of ~5·10⁵.
//! 3. Coarse alignment (*decision*: not in the report). The report's ICP starts at the
//!    identity, which only works when the robot stood still (11 August). A moving robot
//!    (16 August) sees the plant from viewpoints tens of centimetres apart, outside ICP's
//!    basin. So, from the caller's initial transform (identity for sample pairs, GNSS for the
//!    season), an exhaustive search over xy shifts (±`coarse_search_m`, one voxel steps)
//!    matches the two clouds' height rasters under a truncated quadratic cost, and the best
//!    shift is used only if it beats the initial transform clearly.
//! 4. ICP (Besl & McKay, 1992), point-to-point: nearest neighbours in the fixed cloud through
//!    a kiddo k-d tree, pairs farther than `max_correspondence_m` rejected, the rigid update by
//!    Kabsch/SVD. It stops when an update moves less than `stop_translation_m` and
//!    `stop_rotation_rad`, when it comes back to a transform it left a few updates before
//!    with the same correspondences (a cycle: nearest neighbours that flip between two sets,
//!    common on a few hundred soil voxels, would repeat the same updates to the end), or
//!    after `max_iterations`.
//!    *Decision*: the default metric is point-to-plane (Chen & Medioni, 1992). Both clouds are
//!    27 mm voxel centroids of different pixel samplings, so point pairs are offset along
//!    the surface by up to half a voxel; point-to-point ICP then slides slowly and stops in
//!    the wrong place on smooth soil (measured: 1.5° yaw and 3 cm left at 1.47° and ~2 cm),
//!    while point-to-plane ignores the tangential offset and recovers it to < 0.1° and
//!    < 3 mm. [`IcpMethod::PointToPoint`] is the report's Besl & McKay.
//! 5. Keep the best: every transform visited (initial, coarse, each iterate) is scored with
//!    the same truncated cost over the moving voxels that fall on the fixed cloud's footprint
//!    (so a transform is not rewarded for sliding points off the overlap); the best one is
//!    returned, so ICP never makes a good initial alignment worse.
//!
//! # Frames and units
//!
//! Both clouds in their own ground frames (metres). The transform maps "before" ground
//! coordinates to "after" ground coordinates.
//!
//! # Determinism
//!
//! Neighbour queries run in parallel but are collected in point order; every sum runs
//! sequentially in that order.
//!
//! # Reuse
//!
//! The fixed cloud's side — voxels, k-d tree, normals, footprint, height raster — does not
//! depend on the moving cloud: [`FixedVoxels`] builds it once and [`align_onto`] reuses it
//! (a season reference against all its scans), with the same result as [`align`].

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::cloud::{Cloud, apply};
use super::keys::{KeyMap, cell, key_map};
use super::observe::{self, Limits, Observability, PosePrior};
use crate::{Error, Result};

pub mod changed;
pub use changed::SampleMask;
mod coarse;
mod cycle;
mod voxels;

use coarse::{FixedRaster, coarse_shift};
use cycle::CycleWatch;
pub use voxels::voxel_average;

/// Highest a soil point of a season pair may stand above its ground plane, metres: potato
/// ridges stand 10–20 cm crest to furrow, so crests reach ~10 cm over the mean plane, and a
/// plane fitted to furrows under a closed canopy sinks by up to half the ridge height more.
pub const SOIL_MAX_HEIGHT_M: f64 = 0.2;

/// Which points take part in the alignment.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AlignMask {
    /// Ignore points within `radius_m` of the camera's nadir in xy (sample pairs: the centre
    /// 1.5 m of section 3.2.1 is `radius_m = 0.75`).
    ExcludeCentre {
        /// Radius of the ignored disc, metres.
        radius_m: f64,
    },
    /// Ignore the columns that changed between the two clouds at the initial pose
    /// ([`changed`]): sample pairs, the cut plant left out at any camera height.
    ExcludeChanged,
    /// Soil points only (ExGR < 0): season pairs, where the plants are what changes.
    SoilOnly,
    /// Every point.
    All,
}

impl AlignMask {
    fn keeps(&self, p: [f64; 3], exgr: f32) -> bool {
        match *self {
            AlignMask::ExcludeCentre { radius_m } => {
                p[0] * p[0] + p[1] * p[1] >= radius_m * radius_m
            }
            // Soil-coloured points above any ridge crest are leaves in shade or browned by
            // blight: they move between scans, and would pull the fit along the rows.
            AlignMask::SoilOnly => exgr < 0.0 && p[2] <= SOIL_MAX_HEIGHT_M,
            // Decided on both clouds' voxels together, in [`align`].
            AlignMask::ExcludeChanged | AlignMask::All => true,
        }
    }
}

/// The ICP error metric.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IcpMethod {
    /// Besl & McKay's point-to-point distance (the report's reference).
    PointToPoint,
    /// Chen & Medioni's point-to-plane distance, normals from the fixed cloud's 8 nearest
    /// voxels. The default: see the module docs.
    PointToPlane,
}

/// Alignment parameters (section 3.2.1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AlignParams {
    /// Averaging-grid cell (3.2.1), metres. Default 0.027.
    pub voxel_m: f64,
    /// What a sample pair's alignment leaves out. Default [`SampleMask::Changed`].
    pub sample_mask: SampleMask,
    /// Radius ignored around the nadir for sample pairs under [`SampleMask::Centre`] (3.2.1,
    /// "the centre 1.5 m"), metres. Default 0.75.
    pub sample_centre_radius_m: f64,
    /// ICP iterations at most (3.2.1 "maximum number of iterations"; none given). Default 50.
    pub max_iterations: usize,
    /// Error metric. Default [`IcpMethod::PointToPlane`].
    pub method: IcpMethod,
    /// Correspondences farther apart are rejected, metres (not in the report). Default 0.05.
    pub max_correspondence_m: f64,
    /// Stop when an update translates less than this (3.2.1 "sufficiently small"), metres.
    /// Default 1e-5.
    pub stop_translation_m: f64,
    /// Stop when an update rotates less than this, radians. Default 1e-5.
    pub stop_rotation_rad: f64,
    /// Run the coarse xy search before ICP (see the module docs). Default true.
    pub coarse: bool,
    /// Half-width of the coarse search, metres. Default 0.5.
    pub coarse_search_m: f64,
    /// The coarse shift replaces the initial transform only if its cost is below this
    /// fraction of the initial cost. Default 0.8.
    pub coarse_accept_ratio: f64,
    /// Correlation length of the residuals, metres: soil that changed between the scans
    /// (crust, clods, wheel marks, a leaf taken for soil) and stereo matching errors move
    /// whole patches, not single voxels, so the voxels within this distance count as one
    /// independent residual when geometry is weighed against a prior. Default 0.1.
    pub residual_correlation_m: f64,
    /// Floor of the residual scale when weighing geometry, metres. Default 0.002 (a 27 mm
    /// voxel's mean depth noise at 1.7 m is about 1 mm; it is never that clean in a field).
    pub min_residual_m: f64,
    /// An axis whose fused σ exceeds this is unconstrained, metres. Default 0.05 (a sixth of
    /// the 0.33 m plant spacing: beyond it plants move in or out of a plot window).
    pub observable_sigma_m: f64,
    /// A yaw whose fused σ exceeds this is unconstrained, degrees. Default 2 (5 cm at the
    /// 1.5 m edge of the view).
    pub observable_sigma_deg: f64,
    /// A roll or pitch whose fused σ exceeds this is unconstrained, degrees. Default 5 (the
    /// ground planes alone hold them to about 3°).
    pub observable_tilt_deg: f64,
}

impl Default for AlignParams {
    fn default() -> Self {
        AlignParams {
            voxel_m: 0.027,
            sample_mask: SampleMask::Changed,
            sample_centre_radius_m: 0.75,
            max_iterations: 50,
            method: IcpMethod::PointToPlane,
            max_correspondence_m: 0.05,
            stop_translation_m: 1e-5,
            stop_rotation_rad: 1e-5,
            coarse: true,
            coarse_search_m: 0.5,
            coarse_accept_ratio: 0.8,
            residual_correlation_m: 0.1,
            min_residual_m: 0.002,
            observable_sigma_m: 0.05,
            observable_sigma_deg: 2.0,
            observable_tilt_deg: 5.0,
        }
    }
}

/// The alignment's result and QA.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IcpReport {
    /// Before-ground → after-ground, row-major homogeneous.
    pub transform: [[f64; 4]; 4],
    /// ICP iterations run.
    pub iterations: usize,
    /// Fraction of moving voxels with a fixed voxel within `max_correspondence_m`.
    pub fitness: f64,
    /// RMS distance of those pairs, metres (point-to-plane distance with that method).
    pub inlier_rmse_m: f64,
    /// Whether ICP stopped on a small update (not on the iteration limit).
    pub converged: bool,
    /// Moving voxels used.
    pub points_used: usize,
    /// Whether the returned transform scores better than the initial one.
    pub improved_over_init: bool,
    /// The coarse search's xy shift on top of the initial transform (zero if not used).
    pub coarse_shift_m: [f64; 2],
    /// Fitness of the initial transform.
    pub initial_fitness: f64,
    /// Inlier RMSE of the initial transform, metres.
    pub initial_rmse_m: f64,
    /// Which axes geometry and the prior fixed, with σ per axis ([`observe`]).
    #[serde(default)]
    pub observability: Option<Observability>,
}

impl IcpReport {
    /// The transform as an isometry.
    pub fn isometry(&self) -> Isometry3<f64> {
        to_isometry(&self.transform)
    }
}

pub(crate) fn to_isometry(t: &[[f64; 4]; 4]) -> Isometry3<f64> {
    let r = Matrix3::new(
        t[0][0], t[0][1], t[0][2], t[1][0], t[1][1], t[1][2], t[2][0], t[2][1], t[2][2],
    );
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Isometry3::from_parts(Translation3::new(t[0][3], t[1][3], t[2][3]), rot)
}

pub(crate) fn to_rows(iso: &Isometry3<f64>) -> [[f64; 4]; 4] {
    let m = iso.to_homogeneous();
    let mut t = [[0.0; 4]; 4];
    for (i, row) in t.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = m[(i, j)];
        }
    }
    t
}

/// Correspondence statistics of `moving` under `m` against the tree.
#[derive(Clone)]
struct Matches {
    pairs: Vec<(usize, usize)>,
    /// Σ min(d², c²) / n: the score that decides "best".
    cost: f64,
    /// Moving voxels on the fixed footprint (the n of `cost`).
    overlap: usize,
    fitness: f64,
    rmse: f64,
}

/// The fixed cloud's xy footprint on the voxel grid, dilated by one cell: a dense bitmap
/// over its key bounds (a few thousand cells for a frame), a hash set for absurd extents.
struct Footprint {
    cells: FootCells,
    voxel: f64,
}

enum FootCells {
    Dense {
        x0: i64,
        y0: i64,
        nx: usize,
        ny: usize,
        on: Vec<bool>,
    },
    Sparse(KeyMap<[i64; 2], ()>),
}

impl Footprint {
    fn new(fx: &[[f64; 3]], voxel: f64) -> Self {
        let keys: Vec<[i64; 2]> = fx
            .iter()
            .map(|p| [cell(p[0], 0.0, voxel), cell(p[1], 0.0, voxel)])
            .collect();
        let mut b = [i64::MAX, i64::MAX, i64::MIN, i64::MIN];
        for k in &keys {
            b = [
                b[0].min(k[0]),
                b[1].min(k[1]),
                b[2].max(k[0]),
                b[3].max(k[1]),
            ];
        }
        // Dilated bounds; i128 so no extent overflows.
        let nx = (b[2] as i128 - b[0] as i128 + 3).max(0) as u128;
        let ny = (b[3] as i128 - b[1] as i128 + 3).max(0) as u128;
        let cells = if !keys.is_empty() && nx.saturating_mul(ny) <= (1 << 22) {
            let (x0, y0, nx, ny) = (b[0] - 1, b[1] - 1, nx as usize, ny as usize);
            let mut on = vec![false; nx * ny];
            for k in &keys {
                let (i, j) = ((k[0] - x0) as usize, (k[1] - y0) as usize);
                for jj in j - 1..=j + 1 {
                    on[jj * nx + i - 1..=jj * nx + i + 1].fill(true);
                }
            }
            FootCells::Dense { x0, y0, nx, ny, on }
        } else {
            let mut m = key_map(keys.len() * 2);
            for k in &keys {
                for dj in -1..=1 {
                    for di in -1..=1 {
                        m.insert([k[0] + di, k[1] + dj], ());
                    }
                }
            }
            FootCells::Sparse(m)
        };
        Footprint { cells, voxel }
    }
    fn contains(&self, q: [f64; 3]) -> bool {
        let (x, y) = (cell(q[0], 0.0, self.voxel), cell(q[1], 0.0, self.voxel));
        match &self.cells {
            FootCells::Dense { x0, y0, nx, ny, on } => {
                let (i, j) = (x.wrapping_sub(*x0), y.wrapping_sub(*y0));
                i >= 0
                    && j >= 0
                    && (i as u64) < *nx as u64
                    && (j as u64) < *ny as u64
                    && on[j as usize * nx + i as usize]
            }
            FootCells::Sparse(m) => m.contains_key(&[x, y]),
        }
    }
}

/// Nearest fixed voxel of every moving voxel under `m`. Pairs are gated by the point
/// distance; the score uses the point-to-plane distance when `normals` are given (voxel
/// sampling offsets along the surface would otherwise dominate it).
fn correspond(
    tree: &ImmutableKdTree<f64, 3>,
    foot: &Footprint,
    normals: &[Vector3<f64>],
    fx: &[[f64; 3]],
    moving: &[[f64; 3]],
    m: &nalgebra::Matrix4<f64>,
    max_d: f64,
) -> Matches {
    let c2 = max_d * max_d;
    let nn: Vec<(u64, f64, f64, bool)> = moving
        .par_iter()
        .with_min_len(1024)
        .map(|&p| {
            let q = apply(m, p);
            let r = tree
                .query(&q)
                .nearest_one::<SquaredEuclidean<f64>>()
                .execute();
            let e2 = match normals.get(r.item as usize) {
                Some(n) => {
                    let f = fx[r.item as usize];
                    let e = (q[0] - f[0]) * n.x + (q[1] - f[1]) * n.y + (q[2] - f[2]) * n.z;
                    if r.distance <= c2 { e * e } else { c2 }
                }
                None => r.distance,
            };
            (u64::from(r.item), r.distance, e2, foot.contains(q))
        })
        .collect();
    let mut pairs = Vec::with_capacity(nn.len());
    let (mut cost, mut sq, mut overlap) = (0.0, 0.0, 0usize);
    for (i, &(j, d2, e2, inside)) in nn.iter().enumerate() {
        if inside {
            cost += e2.min(c2);
            overlap += 1;
        }
        if d2 <= c2 {
            pairs.push((i, j as usize));
            sq += e2;
        }
    }
    let n = moving.len().max(1) as f64;
    Matches {
        fitness: pairs.len() as f64 / n,
        rmse: if pairs.is_empty() {
            f64::NAN
        } else {
            (sq / pairs.len() as f64).sqrt()
        },
        overlap,
        // Less than a third of the moving cloud on the fixed footprint: not a candidate.
        cost: if 3 * overlap < moving.len() {
            f64::INFINITY
        } else {
            cost / overlap as f64
        },
        pairs,
    }
}

/// Unit normals of `fx` from the PCA of each point's 8 nearest neighbours.
fn normals(tree: &ImmutableKdTree<f64, 3>, fx: &[[f64; 3]]) -> Vec<Vector3<f64>> {
    let k = std::num::NonZero::new(8usize).unwrap_or(std::num::NonZero::<usize>::MIN);
    fx.par_iter()
        .with_min_len(512)
        .map(|p| {
            let nn = tree
                .query(p)
                .nearest_n::<SquaredEuclidean<f64>>(k)
                .execute();
            let pts: Vec<[f64; 3]> = nn.iter().map(|r| fx[r.item as usize]).collect();
            super::ground::fit_least_squares(&pts)
                .map(|pl| Vector3::from(pl.normal))
                .unwrap_or_else(Vector3::z)
        })
        .collect()
}

/// One Gauss–Newton step of point-to-plane ICP (small-angle linearisation).
fn point_to_plane_step(
    a: &[[f64; 3]],
    b: &[[f64; 3]],
    n: &[Vector3<f64>],
) -> Option<Isometry3<f64>> {
    if a.len() < 6 {
        return None;
    }
    let mut jtj = nalgebra::Matrix6::<f64>::zeros();
    let mut jtr = nalgebra::Vector6::<f64>::zeros();
    for ((p, q), nn) in a.iter().zip(b).zip(n) {
        let (p, q) = (Vector3::from(*p), Vector3::from(*q));
        let c = p.cross(nn);
        let j = nalgebra::Vector6::new(c.x, c.y, c.z, nn.x, nn.y, nn.z);
        let r = (p - q).dot(nn);
        jtj += j * j.transpose();
        jtr += j * r;
    }
    let x = jtj.cholesky()?.solve(&(-jtr));
    let rot = UnitQuaternion::from_scaled_axis(Vector3::new(x[0], x[1], x[2]));
    Some(Isometry3::from_parts(
        Translation3::new(x[3], x[4], x[5]),
        rot,
    ))
}

/// Kabsch: the rigid transform minimising Σ‖R a + t − b‖² over the pairs.
fn kabsch(a: &[[f64; 3]], b: &[[f64; 3]]) -> Option<Isometry3<f64>> {
    let n = a.len();
    if n < 3 {
        return None;
    }
    let (mut ca, mut cb) = (Vector3::zeros(), Vector3::zeros());
    for (p, q) in a.iter().zip(b) {
        ca += Vector3::from(*p);
        cb += Vector3::from(*q);
    }
    ca /= n as f64;
    cb /= n as f64;
    let mut h = Matrix3::zeros();
    for (p, q) in a.iter().zip(b) {
        h += (Vector3::from(*p) - ca) * (Vector3::from(*q) - cb).transpose();
    }
    let svd = h.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let v = vt.transpose();
    let d = (v * u.transpose()).determinant().signum();
    let r = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let t = cb - rot * ca;
    Some(Isometry3::from_parts(Translation3::from(t), rot))
}

/// The fixed ("after") cloud's side of the alignment, built once and reused for every
/// moving cloud aligned onto it (a season plot's reference serves all its weekly scans):
/// voxel centroids, their k-d tree, normals and footprint, and the coarse search's height
/// raster. Aligning with it gives the same result as [`align`], bit for bit.
pub struct FixedVoxels {
    voxels: Vec<[f64; 3]>,
    /// The mask and parameters it was built with (checked on use).
    mask: Option<AlignMask>,
    voxel_m: f64,
    method: IcpMethod,
    /// Built when there are at least three voxels; the k-d tree's error otherwise kept.
    index: Option<std::result::Result<FixedIndex, String>>,
}

struct FixedIndex {
    tree: ImmutableKdTree<f64, 3>,
    foot: Footprint,
    normals: Vec<Vector3<f64>>,
    raster: Option<FixedRaster>,
}

impl FixedVoxels {
    /// Voxel-average `fixed` under `mask` and index the centroids.
    pub fn new(fixed: &Cloud, mask: AlignMask, p: &AlignParams) -> Self {
        let mut f = Self::from_voxels(voxel_average(fixed, mask, p.voxel_m), p);
        f.mask = Some(mask);
        f
    }

    /// Index given voxel centroids (for [`icp`]).
    fn from_voxels(fx: Vec<[f64; 3]>, p: &AlignParams) -> Self {
        let index = (fx.len() >= 3).then(|| {
            let tree: ImmutableKdTree<f64, 3> = ImmutableKdTree::new_from_slice(&fx)
                .map_err(|e| format!("align: k-d tree of {} points: {e}", fx.len()))?;
            let normals = match p.method {
                IcpMethod::PointToPlane => normals(&tree, &fx),
                IcpMethod::PointToPoint => Vec::new(),
            };
            Ok(FixedIndex {
                foot: Footprint::new(&fx, p.voxel_m),
                raster: FixedRaster::new(&fx, p.voxel_m),
                tree,
                normals,
            })
        });
        FixedVoxels {
            voxels: fx,
            mask: None,
            voxel_m: p.voxel_m,
            method: p.method,
            index,
        }
    }

    /// Voxel centroids.
    pub fn len(&self) -> usize {
        self.voxels.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.voxels.is_empty()
    }
}

/// Align `moving` ("before") onto `fixed` ("after"), starting at `init`.
pub fn align(
    moving: &Cloud,
    fixed: &Cloud,
    init: &Isometry3<f64>,
    prior: &PosePrior,
    mask: AlignMask,
    p: &AlignParams,
) -> Result<IcpReport> {
    if mask == AlignMask::ExcludeChanged {
        let (mv, fx) = rayon::join(
            || voxel_average(moving, mask, p.voxel_m),
            || voxel_average(fixed, mask, p.voxel_m),
        );
        let (mv, fx) = changed::unchanged(mv, fx, init, p);
        return icp_onto(&mv, &FixedVoxels::from_voxels(fx, p), init, prior, p);
    }
    let (mv, fx) = rayon::join(
        || voxel_average(moving, mask, p.voxel_m),
        || FixedVoxels::new(fixed, mask, p),
    );
    icp_onto(&mv, &fx, init, prior, p)
}

/// [`align`] onto a fixed cloud indexed once ([`FixedVoxels::new`] with the same mask and
/// parameters).
pub fn align_onto(
    moving: &Cloud,
    fixed: &FixedVoxels,
    init: &Isometry3<f64>,
    prior: &PosePrior,
    mask: AlignMask,
    p: &AlignParams,
) -> Result<IcpReport> {
    let indexed = fixed.mask == Some(mask) && mask != AlignMask::ExcludeChanged;
    if !indexed || fixed.voxel_m != p.voxel_m || fixed.method != p.method {
        return Err(Error::Pipeline(
            "align: the fixed cloud was indexed with another mask or parameters".into(),
        ));
    }
    icp_onto(
        &voxel_average(moving, mask, p.voxel_m),
        fixed,
        init,
        prior,
        p,
    )
}

/// ICP of voxel centroids `mv` onto `fx` from `init` (coarse search first if enabled).
pub fn icp(
    mv: &[[f64; 3]],
    fx: &[[f64; 3]],
    init: &Isometry3<f64>,
    p: &AlignParams,
) -> Result<IcpReport> {
    icp_onto(
        mv,
        &FixedVoxels::from_voxels(fx.to_vec(), p),
        init,
        &PosePrior::none(),
        p,
    )
}

/// The σ beyond which an axis counts as unconstrained.
fn limits(p: &AlignParams) -> Limits {
    Limits {
        translation_m: p.observable_sigma_m,
        rotation_rad: p.observable_sigma_deg.to_radians(),
        tilt_rad: p.observable_tilt_deg.to_radians(),
    }
}

/// Too little soil for geometry (a canopy closed over the soil band): the prior alone, at
/// `init`. Its observability carries no geometry, so each axis is what its prior source
/// fixed, and an axis without one is unconstrained: a caller refuses the pair with that
/// reason instead of the ICP's "too few points". Never reported as converged.
fn prior_alone(
    points: usize,
    init: &Isometry3<f64>,
    prior: &PosePrior,
    p: &AlignParams,
) -> IcpReport {
    let pivot = (init * nalgebra::Point3::from(prior.pivot_m)).coords;
    let lever = init.translation.vector - pivot;
    let o = observe::observe(
        &nalgebra::Matrix6::zeros(),
        prior,
        &nalgebra::Vector6::zeros(),
        &lever,
        f64::NAN,
        0.0,
        limits(p),
    );
    IcpReport {
        transform: to_rows(init),
        iterations: 0,
        fitness: f64::NAN,
        inlier_rmse_m: f64::NAN,
        converged: false,
        points_used: points,
        improved_over_init: false,
        coarse_shift_m: [0.0, 0.0],
        initial_fitness: f64::NAN,
        initial_rmse_m: f64::NAN,
        observability: Some(o),
    }
}

/// ICP from `init`. With a `prior` on some axes (GNSS, texture, the ground planes), each
/// Gauss–Newton step minimises the MAP cost `Σ rᵢ²/σ² + dᵀΣ₀⁻¹d` (`d` the deviation from
/// `init`), so geometry moves only what it observes better than the prior ([`observe`]);
/// the coarse search stays within 3 σ of `init`. Without one it is the report's ICP.
fn icp_onto(
    mv: &[[f64; 3]],
    fixed: &FixedVoxels,
    init: &Isometry3<f64>,
    prior: &PosePrior,
    p: &AlignParams,
) -> Result<IcpReport> {
    icp_solve(mv, fixed, init, prior, p, [false; 6])
}

/// [`icp_onto`], with the axes `held` already held to the prior. Axes the geometry moved
/// beyond [`observe::MAX_DISAGREEMENT_SIGMAS`] are held in one more solve, and so on; an
/// axis is held once only (its held σ is 10⁻⁴ of the prior's, so round-off alone would
/// count as "moved" there), so at most five solves follow.
fn icp_solve(
    mv: &[[f64; 3]],
    fixed: &FixedVoxels,
    init: &Isometry3<f64>,
    prior: &PosePrior,
    p: &AlignParams,
    held_axes: [bool; 6],
) -> Result<IcpReport> {
    let fx = &fixed.voxels[..];
    let with_prior = !prior.is_none() && p.method == IcpMethod::PointToPlane;
    if (mv.len() < 3 || fx.len() < 3) && with_prior {
        return Ok(prior_alone(mv.len(), init, prior, p));
    }
    if mv.len() < 3 || fx.len() < 3 {
        return Err(Error::Pipeline(format!(
            "align: too few points after masking ({} before, {} after voxels)",
            mv.len(),
            fx.len()
        )));
    }
    let FixedIndex {
        tree,
        foot,
        normals: nrm,
        raster,
    } = match &fixed.index {
        Some(Ok(ix)) => ix,
        Some(Err(e)) => return Err(Error::Pipeline(e.clone())),
        None => return Err(Error::Pipeline("align: fixed cloud not indexed".into())),
    };
    let max_d = p.max_correspondence_m;
    let init_m = init.to_homogeneous();
    let first = correspond(tree, foot, nrm, fx, mv, &init_m, max_d);
    let (initial_fitness, initial_rmse_m) = (first.fitness, first.rmse);

    let mut start = *init;
    let mut coarse_shift_m = [0.0, 0.0];
    // With a horizontal prior the search spans its 3 σ window: a periodic field (plants every
    // 0.33 m) has other optima a plant spacing away, which the prior rules out.
    let xy_sigma = prior.axes[0].sigma.max(prior.axes[1].sigma);
    let window = (3.0 * xy_sigma).min(p.coarse_search_m);
    let coarse_p = AlignParams {
        coarse_search_m: window,
        ..p.clone()
    };
    let info = prior.information();
    // The prior's pivot in the fixed frame, where its deviations are measured.
    let pivot = (init * nalgebra::Point3::from(prior.pivot_m)).coords;
    if p.coarse
        && window >= p.voxel_m
        && let Some((s, c, zero)) = coarse_shift(mv, raster.as_ref(), &init_m, &coarse_p)
        && c < p.coarse_accept_ratio * zero
    {
        start = Translation3::new(s[0], s[1], 0.0) * *init;
        coarse_shift_m = s;
    }
    // Every transform visited, for the MAP choice at the end.
    let mut visited: Vec<(f64, usize, Isometry3<f64>, f64, f64)> = Vec::new();
    let inflation = (p.residual_correlation_m / p.voxel_m).powi(2).max(1.0);
    visited.push((first.cost, first.overlap, *init, first.fitness, first.rmse));

    let mut best = (first.cost, *init, first.fitness, first.rmse);
    let mut cur = start;
    let mut converged = false;
    let mut iterations = 0;
    // (no coarse shift: the start is the initial transform, already matched)
    let mut m = if cur == *init {
        first.clone()
    } else {
        correspond(tree, foot, nrm, fx, mv, &cur.to_homogeneous(), max_d)
    };
    let mut cycle = CycleWatch::new(p);
    for _ in 0..p.max_iterations {
        if m.cost < best.0 {
            best = (m.cost, cur, m.fitness, m.rmse);
        }
        let cm = cur.to_homogeneous();
        let a: Vec<[f64; 3]> = m.pairs.iter().map(|&(i, _)| apply(&cm, mv[i])).collect();
        let b: Vec<[f64; 3]> = m.pairs.iter().map(|&(_, j)| fx[j]).collect();
        let step = match p.method {
            IcpMethod::PointToPoint => kabsch(&a, &b),
            IcpMethod::PointToPlane if with_prior => {
                let n: Vec<Vector3<f64>> = m.pairs.iter().map(|&(_, j)| nrm[j]).collect();
                let s2 = m.rmse.max(p.min_residual_m).powi(2) * inflation;
                observe::map_step(&a, &b, &n, s2, &info, &(cur * init.inverse()), &pivot)
            }
            IcpMethod::PointToPlane => {
                let n: Vec<Vector3<f64>> = m.pairs.iter().map(|&(_, j)| nrm[j]).collect();
                point_to_plane_step(&a, &b, &n)
            }
        };
        let Some(step) = step else { break };
        cur = step * cur;
        iterations += 1;
        m = correspond(tree, foot, nrm, fx, mv, &cur.to_homogeneous(), max_d);
        visited.push((m.cost, m.overlap, cur, m.fitness, m.rmse));
        if step.translation.vector.norm() < p.stop_translation_m
            && step.rotation.angle() < p.stop_rotation_rad
        {
            converged = true;
            break;
        }
        if cycle.returned(&m.pairs, &cur) {
            converged = true;
            break;
        }
    }
    if m.cost < best.0 {
        best = (m.cost, cur, m.fitness, m.rmse);
    }
    if with_prior {
        // The MAP choice: data cost (Σ over the overlap, in units of the final residual
        // scale) plus the prior's, so a transform that slid along a ridge does not win on a
        // slightly lower data cost.
        let s2 = m.rmse.max(p.min_residual_m).powi(2) * inflation;
        let objective = |c: f64, n: usize, t: &Isometry3<f64>| {
            let d = observe::named_deviation(&(t * init.inverse()), &pivot);
            c * n as f64 / s2 + (0..6).map(|k| info[k] * d[k] * d[k]).sum::<f64>()
        };
        let mut best_obj = f64::INFINITY;
        for (c, n, t, f, r) in &visited {
            let o = objective(*c, *n, t);
            if o < best_obj {
                best_obj = o;
                best = (*c, *t, *f, *r);
            }
        }
    }
    let improved_over_init = best.0 < first.cost;
    // Observability at the result: the geometry's information from its correspondences.
    let observability = (p.method == IcpMethod::PointToPlane).then(|| {
        let bm = best.1.to_homogeneous();
        // The last iterate's matches when it is the result (the usual case).
        let at_best;
        let at = if best.1 == cur {
            &m
        } else {
            at_best = correspond(tree, foot, nrm, fx, mv, &bm, max_d);
            &at_best
        };
        let a: Vec<[f64; 3]> = at.pairs.iter().map(|&(i, _)| apply(&bm, mv[i])).collect();
        let n: Vec<Vector3<f64>> = at.pairs.iter().map(|&(_, j)| nrm[j]).collect();
        let residual = at.rmse.max(p.min_residual_m);
        let s2 = residual * residual * inflation;
        let h = observe::geometry_information(&a, &n, &pivot) / s2;
        // The moving cloud's ground origin at the result, from the pivot `h` is taken about.
        let lever = best.1.translation.vector - pivot;
        observe::observe(
            &h,
            prior,
            &observe::named_deviation(&(best.1 * init.inverse()), &pivot),
            &lever,
            if at.rmse.is_finite() {
                residual
            } else {
                f64::NAN
            },
            at.pairs.len() as f64 / inflation,
            limits(p),
        )
    });
    // Geometry that moved an axis far beyond what the prior allows fitted something that
    // changed or too little soil, not the soil's shape: solve again with those axes held to
    // the prior, and say so. (z is left out: a soil level that moved is what the soil-offset
    // check is for.)
    if with_prior && let Some(o) = &observability {
        let far: Vec<usize> = [0usize, 1, 3, 4, 5]
            .into_iter()
            .filter(|&k| {
                !held_axes[k]
                    && prior.axes[k].sigma.is_finite()
                    && o.axes[k].moved_sigmas > observe::MAX_DISAGREEMENT_SIGMAS
            })
            .collect();
        if !far.is_empty() {
            let mut held = *prior;
            for &k in &far {
                held.axes[k].sigma = prior.axes[k].sigma * 1e-4;
            }
            let mut now_held = held_axes;
            for &k in &far {
                now_held[k] = true;
            }
            let mut r = icp_solve(mv, fixed, init, &held, p, now_held)?;
            if let Some(ro) = r.observability.as_mut() {
                for &k in &far {
                    ro.axes[k] = observe::AxisObservation {
                        sigma_prior: prior.axes[k].sigma,
                        sigma: prior.axes[k].sigma,
                        source: prior.axes[k].source,
                        moved_sigmas: o.axes[k].moved_sigmas,
                        ..ro.axes[k]
                    };
                    ro.overruled.push(observe::AXES[k].to_string());
                }
                ro.unconstrained.retain(|a| !ro.overruled.contains(a));
                // The held run pinned these axes: at the ground they carry the prior's σ
                // again (a tilt through the camera's height), correlations left out.
                if let Some(g) = ro.ground_sigma_m.as_mut() {
                    let h = prior.pivot_m[2].abs();
                    for &k in &far {
                        let s = prior.axes[k].sigma;
                        match k {
                            0 => g[0] = g[0].hypot(s),
                            1 => g[1] = g[1].hypot(s),
                            3 => g[1] = g[1].hypot(h * s),
                            4 => g[0] = g[0].hypot(h * s),
                            _ => {}
                        }
                    }
                }
            }
            r.coarse_shift_m = coarse_shift_m;
            return Ok(r);
        }
    }
    // An identity (or any result) found by a degenerate problem is not a converged
    // registration, whatever the update sizes said.
    let converged = converged && observability.as_ref().is_none_or(|o| o.is_constrained());
    Ok(IcpReport {
        transform: to_rows(&best.1),
        iterations,
        fitness: best.2,
        inlier_rmse_m: best.3,
        converged,
        points_used: mv.len(),
        improved_over_init,
        coarse_shift_m,
        initial_fitness,
        initial_rmse_m,
        observability,
    })
}

#[cfg(test)]
mod tests;
