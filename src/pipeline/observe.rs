//! What each source of a registration can observe, and what it fixed (not in the report).
//!
//! # Method
//!
//! A rigid correction has six named axes in the fixed ("after") ground frame: `x` (image
//! right: across the rows for a robot driving them), `y` (image up: along the rows), `z` (up),
//! `roll` (about x), `pitch` (about y), `yaw` (about z). Each source constrains some of them:
//!
//! - **geometry** (point-to-plane ICP on soil) fixes z, roll and pitch on any soil; on ridges
//!   also x and yaw, never y along a ridge; on flat soil nothing horizontal;
//! - **GNSS** (RTK, a few centimetres) fixes x and y absolutely; the track's heading, yaw;
//! - **texture** (correlation of ground-projected images) fixes x and y where the soil has
//!   clods, stones or residue;
//! - **ground**: both clouds are levelled on their own ground plane (section 3.1.1), so z,
//!   roll and pitch start within a few centimetres and degrees.
//!
//! A [`PosePrior`] holds one σ per axis for what the non-geometric sources say (∞: nothing).
//! The ICP's Gauss–Newton information `H = Σ JᵢJᵢᵀ / σ²` (σ the residual scale, inflated for
//! correlated residuals) is fused with the prior's `diag(1/σ₀²)` (Tikhonov / MAP, Zhang et
//! al. 2016; Tuna et al. 2022). Per axis the report gives the geometry-only σ (from `H⁻¹`,
//! other axes marginalised), the prior's σ, the fused σ (`(H + Σ₀⁻¹)⁻¹`), and the source
//! that fixed it — geometry when its σ is at most the prior's, else the prior's source, else
//! none. An axis whose fused σ exceeds the observability limits is **unconstrained**: no
//! source fixed it, and a result there is not a registration.

use nalgebra::{Isometry3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};
use serde::{Deserialize, Serialize};

/// Axis names in [`PosePrior::sigma`] order.
pub const AXES: [&str; 6] = ["x", "y", "z", "roll", "pitch", "yaw"];

/// What constrained an axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Source {
    /// The clouds' geometry (ICP).
    Geometry,
    /// GNSS positions (and the track's heading for yaw).
    Gnss,
    /// The ground-projected images' texture.
    Texture,
    /// The row direction.
    Rows,
    /// Each cloud's own ground-plane fit (z, roll, pitch).
    Ground,
    /// Nothing.
    None,
}

/// One axis of a prior: its σ (metres or radians; `INFINITY` when nothing is known) and
/// where it comes from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AxisPrior {
    /// One-sigma, metres (x, y, z) or radians (roll, pitch, yaw).
    pub sigma: f64,
    /// Its source.
    pub source: Source,
}

impl AxisPrior {
    /// Nothing known.
    pub const NONE: AxisPrior = AxisPrior {
        sigma: f64::INFINITY,
        source: Source::None,
    };
}

/// What is known of the correction before geometry, per axis, centred on the initial
/// transform given with it.
///
/// The translation axes are the displacement of one point of the moving cloud, the
/// **pivot**, and the rotation axes turn about it. A source states where it looks: GNSS
/// fixes the antenna, taken to sit on the camera, so a tilt the ground planes got wrong by
/// δ moves the ground under the camera by `h·δ` while the GNSS holds the camera; texture
/// sees the ground's shift. With the pivot at the origin (the ground under the camera) a
/// GNSS prior would pin the wrong point and fight the tilt's correction: 9 cm for 3° at
/// 1.7 m on ridged soil.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PosePrior {
    /// x, y, z, roll, pitch, yaw.
    pub axes: [AxisPrior; 6],
    /// The pivot in the moving cloud's frame, metres: the origin (its ground under the
    /// camera) unless a source observes another point.
    #[serde(default)]
    pub pivot_m: [f64; 3],
}

/// σ of a robot's attitude between two drives over the same bed, degrees: the same wheels
/// in the same furrows, a week apart. 1° (the simulator's scans differ from their references
/// by 0.8° σ in roll and pitch, at most 2.6°; no field measurement here). The tilt prior of a
/// frame levelled as the other ([`super::ground`]): its own soil could not fix its tilt, and
/// a tilt the ICP fits to the same too little soil (up to 4° seen under a closed canopy)
/// moves the ground under the camera by `h·δ`. Beyond [`MAX_DISAGREEMENT_SIGMAS`] of it the
/// levelling is kept.
pub const MOUNT_TILT_SIGMA_DEG: f64 = 1.0;

/// Default σ of the ground planes' agreement in height, metres: a plane through ridged soil
/// is its mean surface, which moves by a few centimetres with what part of the ridges is seen.
pub const GROUND_SIGMA_Z_M: f64 = 0.05;
/// Default σ of the ground planes' agreement in tilt, degrees (3.5° seen between two views
/// of synthetic ridges).
pub const GROUND_SIGMA_TILT_DEG: f64 = 3.0;

impl PosePrior {
    /// Nothing known on any axis: geometry alone (the report's ICP).
    pub fn none() -> Self {
        PosePrior {
            axes: [AxisPrior::NONE; 6],
            pivot_m: [0.0; 3],
        }
    }

    /// Both clouds levelled on their own ground plane: z, roll and pitch known to
    /// [`GROUND_SIGMA_Z_M`] and [`GROUND_SIGMA_TILT_DEG`]; nothing horizontal.
    pub fn levelled() -> Self {
        let z = AxisPrior {
            sigma: GROUND_SIGMA_Z_M,
            source: Source::Ground,
        };
        let t = AxisPrior {
            sigma: GROUND_SIGMA_TILT_DEG.to_radians(),
            source: Source::Ground,
        };
        PosePrior {
            axes: [AxisPrior::NONE, AxisPrior::NONE, z, t, t, AxisPrior::NONE],
            pivot_m: [0.0; 3],
        }
    }

    /// With x and y known to `sigma_m` from `source`.
    pub fn with_xy(mut self, sigma_m: f64, source: Source) -> Self {
        for a in &mut self.axes[..2] {
            *a = AxisPrior {
                sigma: sigma_m,
                source,
            };
        }
        self
    }

    /// With roll and pitch known to the mount's repeatability ([`MOUNT_TILT_SIGMA_DEG`]):
    /// a frame levelled as the other.
    pub fn with_mount_tilt(mut self) -> Self {
        for a in &mut self.axes[3..5] {
            *a = AxisPrior {
                sigma: MOUNT_TILT_SIGMA_DEG.to_radians(),
                source: Source::Ground,
            };
        }
        self
    }

    /// With yaw known to `sigma_rad` from `source`.
    pub fn with_yaw(mut self, sigma_rad: f64, source: Source) -> Self {
        self.axes[5] = AxisPrior {
            sigma: sigma_rad,
            source,
        };
        self
    }

    /// Whether any axis is known.
    pub fn is_none(&self) -> bool {
        self.axes.iter().all(|a| !a.sigma.is_finite())
    }

    /// The information `1/σ²` per axis (0 where nothing is known).
    pub fn information(&self) -> [f64; 6] {
        self.axes.map(|a| {
            if a.sigma.is_finite() && a.sigma > 0.0 {
                1.0 / (a.sigma * a.sigma)
            } else {
                0.0
            }
        })
    }
}

/// One axis of a registration's result.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AxisObservation {
    /// The prior's σ (∞: none), metres or radians.
    pub sigma_prior: f64,
    /// Geometry's σ alone (∞: geometry does not see this axis).
    pub sigma_geometry: f64,
    /// The fused σ.
    pub sigma: f64,
    /// What fixed it.
    pub source: Source,
    /// How far the result moved from the prior's centre, in prior σ (0 without a prior).
    pub moved_sigmas: f64,
}

/// A registration's observability: per axis, and the axes nothing fixed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Observability {
    /// x, y, z, roll, pitch, yaw.
    pub axes: [AxisObservation; 6],
    /// Residual scale of the geometry, metres (point-to-plane RMS, floored).
    pub residual_m: f64,
    /// Independent residuals assumed (correspondences ÷ the correlation inflation).
    pub effective_points: f64,
    /// Names of the axes no source fixed.
    pub unconstrained: Vec<String>,
    /// σ of x and y at the moving cloud's ground origin (the ground under its camera),
    /// metres: what a plot window sees. With the pivot at the camera a tilt's σ adds `h·σ`
    /// here (1° is 3 cm at 1.75 m). `None` in records from before it was reported.
    #[serde(default)]
    pub ground_sigma_m: Option<[f64; 2]>,
    /// Axes where geometry moved the result more than [`MAX_DISAGREEMENT_SIGMAS`] prior σ
    /// and the prior was kept: the geometry there fitted something that changed between the
    /// scans (leaves taken for soil, a crust), not the soil's shape.
    #[serde(default)]
    pub overruled: Vec<String>,
}

/// Geometry moving an axis more than this many prior σ disagrees with the prior; the prior
/// is kept (a χ² test with one degree of freedom at about 0.3 %).
pub const MAX_DISAGREEMENT_SIGMAS: f64 = 3.0;

impl Observability {
    /// Whether every axis was fixed by some source.
    pub fn is_constrained(&self) -> bool {
        self.unconstrained.is_empty()
    }

    /// "x: gnss 14 mm, y: texture 4 mm, …" for QA notes.
    pub fn summary(&self) -> String {
        let axes = AXES
            .iter()
            .zip(&self.axes)
            .map(|(n, a)| {
                let src = format!("{:?}", a.source).to_lowercase();
                if !a.sigma.is_finite() {
                    format!("{n}: {src}")
                } else if n.len() <= 1 {
                    format!("{n}: {src} {:.0} mm", 1e3 * a.sigma)
                } else {
                    format!("{n}: {src} {:.2}°", a.sigma.to_degrees())
                }
            })
            .collect::<Vec<_>>()
            .join(", ");
        // Where the pivot is not the ground, what the plot window sees.
        match self.ground_sigma_m {
            Some([gx, gy])
                if gx.is_finite()
                    && gy.is_finite()
                    && ((gx - self.axes[0].sigma).abs() > 1e-3
                        || (gy - self.axes[1].sigma).abs() > 1e-3) =>
            {
                format!(
                    "{axes}; at the ground x {:.0} mm, y {:.0} mm",
                    1e3 * gx,
                    1e3 * gy
                )
            }
            _ => axes,
        }
    }
}

/// Limits above which an axis counts as unconstrained.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Translation σ, metres.
    pub translation_m: f64,
    /// Yaw σ, radians.
    pub rotation_rad: f64,
    /// Roll and pitch σ, radians: a tilt about the view's centre raises one side as much as
    /// it lowers the other, so a volume depends on it far less than on yaw's plot window.
    pub tilt_rad: f64,
}

/// Fuse geometry information `h` (named-axis order about the pivot, already divided by σ²)
/// with `prior`; `deviation` is the result's offset from the prior's centre (named order),
/// `lever` the moving cloud's ground origin less the pivot (fixed frame), for
/// [`Observability::ground_sigma_m`].
pub fn observe(
    h: &Matrix6<f64>,
    prior: &PosePrior,
    deviation: &Vector6<f64>,
    lever: &Vector3<f64>,
    residual_m: f64,
    effective_points: f64,
    limits: Limits,
) -> Observability {
    let info = prior.information();
    let geo = marginal_sigmas(h);
    let mut fused_h = *h;
    for (k, i) in info.iter().enumerate() {
        fused_h[(k, k)] += i;
    }
    let fused = marginal_sigmas(&fused_h);
    let ground = ground_sigmas(&fused_h, lever);
    let mut unconstrained = Vec::new();
    let axes: [AxisObservation; 6] = std::array::from_fn(|k| {
        let p = prior.axes[k];
        let source = if geo[k] <= p.sigma && geo[k].is_finite() {
            Source::Geometry
        } else if p.sigma.is_finite() {
            p.source
        } else {
            Source::None
        };
        let limit = match k {
            0..3 => limits.translation_m,
            5 => limits.rotation_rad,
            _ => limits.tilt_rad,
        };
        if fused[k].is_nan() || fused[k] > limit {
            unconstrained.push(AXES[k].to_string());
        }
        AxisObservation {
            sigma_prior: p.sigma,
            sigma_geometry: geo[k],
            sigma: fused[k],
            source: if fused[k] <= limit {
                source
            } else {
                Source::None
            },
            moved_sigmas: if p.sigma.is_finite() {
                deviation[k].abs() / p.sigma
            } else {
                0.0
            },
        }
    });
    Observability {
        axes,
        residual_m,
        effective_points,
        unconstrained,
        ground_sigma_m: Some(ground),
        overruled: Vec::new(),
    }
}

/// σ of the horizontal displacement of the point `lever` from the pivot, under information
/// `h` (named order about the pivot): `d = t + w × lever`, its covariance `A H⁻¹ Aᵀ` with
/// `A = [I | −[lever]×]` ([`sigmas_along`]).
fn ground_sigmas(h: &Matrix6<f64>, lever: &Vector3<f64>) -> [f64; 2] {
    sigmas_along(h, |v| {
        let d = Vector3::new(v[0], v[1], v[2]) + Vector3::new(v[3], v[4], v[5]).cross(lever);
        [d.x, d.y]
    })
}

/// A correction `d` (fixed frame → fixed frame) as a named-axis vector about `pivot` (fixed
/// frame): how far it moves the pivot (x, y, z), then its rotation vector.
pub fn named_deviation(d: &Isometry3<f64>, pivot: &Vector3<f64>) -> Vector6<f64> {
    let t = d.rotation * pivot + d.translation.vector - pivot;
    let w = d.rotation.scaled_axis();
    Vector6::new(t.x, t.y, t.z, w.x, w.y, w.z)
}

/// `Σ JᵢJᵢᵀ` of point-to-plane residuals at points `a` (moving, already transformed) with
/// fixed normals `n`, in named-axis order about `pivot`: `Jᵢ = [nᵢ; (aᵢ − pivot) × nᵢ]`.
pub fn geometry_information(
    a: &[[f64; 3]],
    n: &[Vector3<f64>],
    pivot: &Vector3<f64>,
) -> Matrix6<f64> {
    let mut h = Matrix6::zeros();
    for (p, nn) in a.iter().zip(n) {
        let c = (Vector3::from(*p) - pivot).cross(nn);
        let j = Vector6::new(nn.x, nn.y, nn.z, c.x, c.y, c.z);
        h += j * j.transpose();
    }
    h
}

/// One Gauss–Newton step of point-to-plane ICP under a prior: minimises
/// `Σ ((aᵢ − bᵢ)·nᵢ + Jᵢx)²/s2 + (d + x)ᵀ diag(info) (d + x)` over the update `x` (named
/// axes about `pivot`, fixed frame), where `d` (`deviation`) is how far the current
/// transform already is from the prior's centre. The step is returned as a transform of
/// the fixed frame.
pub fn map_step(
    a: &[[f64; 3]],
    b: &[[f64; 3]],
    n: &[Vector3<f64>],
    s2: f64,
    info: &[f64; 6],
    deviation: &Isometry3<f64>,
    pivot: &Vector3<f64>,
) -> Option<Isometry3<f64>> {
    let mut h = Matrix6::<f64>::zeros();
    let mut g = Vector6::<f64>::zeros();
    for ((p, q), nn) in a.iter().zip(b).zip(n) {
        let (p, q) = (Vector3::from(*p), Vector3::from(*q));
        let c = (p - pivot).cross(nn);
        let j = Vector6::new(nn.x, nn.y, nn.z, c.x, c.y, c.z);
        let r = (p - q).dot(nn);
        h += j * j.transpose();
        g += j * r;
    }
    h /= s2;
    g /= s2;
    let d = named_deviation(deviation, pivot);
    for k in 0..6 {
        h[(k, k)] += info[k];
        g[k] += info[k] * d[k];
    }
    let x = h.cholesky()?.solve(&(-g));
    if !x.iter().all(|v| v.is_finite()) {
        return None;
    }
    // The update turns about the pivot: p ↦ R(p − c) + c + t.
    let r = UnitQuaternion::from_scaled_axis(Vector3::new(x[3], x[4], x[5]));
    let t = Vector3::new(x[0], x[1], x[2]) + pivot - r * pivot;
    Some(Isometry3::from_parts(Translation3::from(t), r))
}

/// √diag(H⁻¹) through the eigen-decomposition: directions with (numerically) no information
/// give ∞ on every axis they touch.
fn marginal_sigmas(h: &Matrix6<f64>) -> [f64; 6] {
    sigmas_along(h, |v| std::array::from_fn(|k| v[k]))
}

/// σ of the linear combinations `project` takes of the named axes, under information `h`:
/// `√Σⱼ (a·vⱼ)²/λⱼ` over its eigenpairs, ∞ where a direction without information (below
/// round-off of the largest) reaches a combination.
fn sigmas_along<const N: usize>(
    h: &Matrix6<f64>,
    project: impl Fn(&Vector6<f64>) -> [f64; N],
) -> [f64; N] {
    let eig = h.symmetric_eigen();
    let top = eig.eigenvalues.iter().fold(0.0f64, |a, &b| a.max(b));
    let floor = top * 1e-12;
    let mut out = [0.0f64; N];
    for (j, &l) in eig.eigenvalues.iter().enumerate() {
        let v: Vector6<f64> = eig.eigenvectors.column(j).into_owned();
        for (o, a) in out.iter_mut().zip(project(&v)) {
            let c = a * a;
            if c < 1e-12 {
                continue;
            }
            *o += if l > floor && l > 0.0 {
                c / l
            } else {
                f64::INFINITY
            };
        }
    }
    out.map(f64::sqrt)
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIM: Limits = Limits {
        translation_m: 0.05,
        rotation_rad: 0.035,
        tilt_rad: 0.035,
    };

    #[test]
    fn a_direction_geometry_cannot_see_is_fixed_by_the_prior_or_by_nothing() {
        // Ridges along y: geometry sees everything but y.
        let mut h = Matrix6::<f64>::identity() * 1e6;
        h[(1, 1)] = 0.0;
        let zero = Vector6::zeros();
        let o = observe(
            &h,
            &PosePrior::none(),
            &zero,
            &Vector3::zeros(),
            0.003,
            1e3,
            LIM,
        );
        assert_eq!(o.unconstrained, vec!["y".to_string()]);
        assert_eq!(o.axes[1].source, Source::None);
        assert_eq!(o.axes[0].source, Source::Geometry);
        assert!((o.axes[0].sigma - 1e-3).abs() < 1e-9);
        let gnss = PosePrior::levelled().with_xy(0.02, Source::Gnss);
        let o = observe(&h, &gnss, &zero, &Vector3::zeros(), 0.003, 1e3, LIM);
        assert!(o.is_constrained());
        assert_eq!(o.axes[1].source, Source::Gnss);
        assert!((o.axes[1].sigma - 0.02).abs() < 1e-9);
        // x: geometry (1 mm) beats GNSS (20 mm) and the fused σ is a little below 1 mm.
        assert_eq!(o.axes[0].source, Source::Geometry);
        assert!(o.axes[0].sigma < 1e-3 && o.axes[0].sigma > 0.99e-3);
    }

    #[test]
    fn coupled_degeneracy_shows_on_both_axes() {
        // Information only on x + yaw·1 m, not on each apart.
        let v = Vector6::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
        let mut h = v * v.transpose() * 1e6;
        for k in 1..5 {
            h[(k, k)] = 1e6;
        }
        let o = observe(
            &h,
            &PosePrior::none(),
            &Vector6::zeros(),
            &Vector3::zeros(),
            0.003,
            1e3,
            LIM,
        );
        assert_eq!(o.unconstrained, vec!["x".to_string(), "yaw".to_string()]);
    }
    #[test]
    fn a_tilt_sigma_reaches_the_ground_under_a_camera_pivot() {
        // Camera pivot 1.75 m above the ground; x, y known to 20 mm, roll and pitch to 1°,
        // the rest exactly: at the ground x and y carry √(20² + (1750·sin 1°)²) ≈ 36.6 mm.
        let (s_xy, s_t) = (0.02f64, 1f64.to_radians());
        let mut h = Matrix6::<f64>::identity() * 1e12;
        for k in [0, 1] {
            h[(k, k)] = 1.0 / (s_xy * s_xy);
        }
        for k in [3, 4] {
            h[(k, k)] = 1.0 / (s_t * s_t);
        }
        let lever = Vector3::new(0.0, 0.0, -1.75);
        let g = ground_sigmas(&h, &lever);
        let want = s_xy.hypot(1.75 * s_t);
        assert!(
            (g[0] - want).abs() < 1e-6 && (g[1] - want).abs() < 1e-6,
            "{g:?}"
        );
        // At the pivot itself, the axes' own σ.
        let g0 = ground_sigmas(&h, &Vector3::zeros());
        assert!((g0[0] - s_xy).abs() < 1e-9);
        // Nothing known of roll: y at the ground is unknown, x is not.
        h[(3, 3)] = 0.0;
        let g = ground_sigmas(&h, &lever);
        assert!(g[1].is_infinite() && (g[0] - want).abs() < 1e-6, "{g:?}");
    }
}
