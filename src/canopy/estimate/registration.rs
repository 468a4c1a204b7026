//! Registration, the first step of an estimate (module docs of [`super`], step 2): the
//! frames' georeferences, the prior they give, and the fused or the ICP-gated registration
//! with its GNSS fallback.

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use super::qa::{AlignMethod, AlignmentQa, HeadingSource};
use super::reference_fix::{self, ReferenceFix, gnss_placed};
use super::{ChangeColumns, ChangeEngine, EstimateParams, Registration, Rejection, above, below};
use crate::canopy::register;
use crate::frame::{Frame, HeadingQuality};
use crate::geo::{GroundPose, LocalFrame, wrap_angle as wrap};
use crate::pipeline::observe::{Observability, PosePrior, Source};

/// A plot's row direction, from the good track headings over it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RowAxis {
    /// Direction modulo π, radians CCW from east.
    pub axis_rad: f64,
    /// Spread of single headings about it, radians (the robot's steering, not the mean's σ).
    pub sigma_rad: f64,
    /// Headings it was computed from.
    pub headings: usize,
}

impl RowAxis {
    /// The axial mean of `headings` (radians; any branch) when at least three agree to
    /// within `max_sigma_rad`.
    pub fn from_headings(headings: &[f64], max_sigma_rad: f64) -> Option<RowAxis> {
        let finite: Vec<f64> = headings.iter().copied().filter(|h| h.is_finite()).collect();
        if finite.len() < 3 {
            return None;
        }
        let (c, s) = finite.iter().fold((0.0, 0.0), |(c, s), h| {
            (c + (2.0 * h).cos(), s + (2.0 * h).sin())
        });
        let n = finite.len() as f64;
        let r = (c.hypot(s) / n).min(1.0);
        // Circular σ of the doubled angle, halved.
        let sigma = if r > 0.0 {
            (-2.0 * r.ln()).max(0.0).sqrt() / 2.0
        } else {
            f64::INFINITY
        };
        (sigma <= max_sigma_rad).then(|| RowAxis {
            axis_rad: s.atan2(c) / 2.0,
            sigma_rad: sigma,
            headings: finite.len(),
        })
    }

    /// The branch of the axis (θ or θ + π) nearest `yaw_rad`.
    pub fn branch_near(&self, yaw_rad: f64) -> f64 {
        let d = wrap(yaw_rad - self.axis_rad);
        if d.abs() <= std::f64::consts::FRAC_PI_2 {
            self.axis_rad
        } else {
            wrap(self.axis_rad + std::f64::consts::PI)
        }
    }
}

/// The georeference of a frame.
#[derive(Debug, Clone, Copy)]
pub(super) struct Georeference {
    pub(super) pose: GroundPose,
    /// Good enough to align on alone.
    pub(super) gnss_good: bool,
    /// Horizontal σ of the fix, metres (NaN: unknown).
    pub(super) sigma_m: f64,
    /// σ of the yaw used, radians.
    pub(super) yaw_sigma_rad: f64,
    /// The heading came from the rows, not the track.
    pub(super) from_rows: bool,
}

/// Ground pose, σ and source of a frame's georeference. A heading that is only `poor`
/// (a turn before the stop, one side of the track) is replaced by the plot's row
/// direction on the branch it points to, when the plot has one.
fn georeference(
    frame: &Frame,
    field: &LocalFrame,
    rows: Option<&RowAxis>,
    params: &EstimateParams,
) -> Result<Georeference, Rejection> {
    let pos = frame.position.ok_or(Rejection::NoGeoreference {
        what: "GNSS position".into(),
    })?;
    let heading = frame
        .heading
        .filter(|h| h.quality != HeadingQuality::Unknown)
        .ok_or(Rejection::NoGeoreference {
            what: "heading (the GNSS track did not move)".into(),
        })?;
    let snap =
        heading.quality == HeadingQuality::Poor && params.registration == Registration::Fused;
    let (yaw, yaw_sigma, from_rows) = match rows.filter(|_| snap) {
        // The robot drives along the rows; its steering spread about them is the σ.
        Some(r) => (
            r.branch_near(heading.yaw_rad),
            r.sigma_rad.max(MIN_ROW_SIGMA_RAD),
            true,
        ),
        None => (heading.yaw_rad, heading.sigma_rad, false),
    };
    let pose = register::ground_pose(field, pos.lat_deg, pos.lon_deg, yaw, params.mount_yaw_rad)
        .ok_or(Rejection::NoGeoreference {
            what: "finite GNSS position and heading".into(),
        })?;
    let heading_ok = heading.quality == HeadingQuality::Good
        || from_rows
        || (params.fallback_accepts_poor_heading && heading.quality == HeadingQuality::Poor);
    let gnss_good = heading_ok
        && pos.horizontal_sigma_m.is_finite()
        && pos.horizontal_sigma_m <= params.max_gnss_sigma_m;
    Ok(Georeference {
        pose,
        gnss_good,
        sigma_m: pos.horizontal_sigma_m,
        yaw_sigma_rad: yaw_sigma,
        from_rows,
    })
}

/// Floor of a row-direction heading's σ, radians (0.5°: digitised rows and the robot's
/// own steering are never better).
const MIN_ROW_SIGMA_RAD: f64 = 0.5 * std::f64::consts::PI / 180.0;

/// The prior of a season pair: the two fixes' σ combined in x and y, the two headings' in
/// yaw, the ground planes in z, roll and pitch.
fn season_prior(scan: &Georeference, reference: &Georeference) -> PosePrior {
    let mut prior = PosePrior::levelled();
    let xy = scan.sigma_m.hypot(reference.sigma_m);
    if xy.is_finite() && xy > 0.0 {
        prior = prior.with_xy(xy, Source::Gnss);
    }
    let yaw = scan.yaw_sigma_rad.hypot(reference.yaw_sigma_rad);
    if yaw.is_finite() && yaw > 0.0 {
        let src = if scan.from_rows || reference.from_rows {
            Source::Rows
        } else {
            Source::Gnss
        };
        prior = prior.with_yaw(yaw, src);
    }
    prior
}

/// How far the ICP may move the GNSS guess, given the combined GNSS σ (`NaN`: unknown, then
/// the fixed cap).
fn correction_gate(gnss_sigma_m: f64, params: &EstimateParams) -> f64 {
    if gnss_sigma_m.is_finite() {
        (params.icp_correction_sigmas * gnss_sigma_m)
            .max(params.min_icp_correction_gate_m)
            .min(params.max_icp_correction_m)
    } else {
        params.max_icp_correction_m
    }
}

/// Why the ICP result is not trusted (`None`: it is).
fn icp_distrust(
    c: &ChangeColumns,
    init: &Isometry3<f64>,
    gnss_sigma_m: f64,
    params: &EstimateParams,
) -> Option<String> {
    let Some(q) = c.icp else {
        return Some("the ICP did not run".into());
    };
    let correction = (c.reference_from_scan.translation.vector - init.translation.vector).norm();
    // `converged` is not a gate: ICP that stops on its iteration limit with a good fitness
    // and RMSE is aligned (its last updates are sub-millimetre); it is kept in the QA.
    let mut why = Vec::new();
    if q.points_used < params.min_icp_soil_points {
        why.push(format!(
            "{} soil points (needs {})",
            q.points_used, params.min_icp_soil_points
        ));
    }
    if below(q.fitness, params.min_icp_fitness) {
        why.push(format!(
            "fitness {:.2} (needs {:.2})",
            q.fitness, params.min_icp_fitness
        ));
    }
    if above(q.inlier_rmse_m, params.max_icp_rmse_m) {
        why.push(format!(
            "RMSE {:.1} mm (max {:.1})",
            1e3 * q.inlier_rmse_m,
            1e3 * params.max_icp_rmse_m
        ));
    }
    let delta = init.inverse() * c.reference_from_scan;
    let z = delta.rotation * nalgebra::Vector3::z();
    let tilt_deg = z.z.clamp(-1.0, 1.0).acos().to_degrees();
    let yaw_deg = delta.rotation.euler_angles().2.to_degrees();
    if above(tilt_deg, params.max_icp_tilt_deg) {
        why.push(format!(
            "tilted the levelled scan {tilt_deg:.1}° (max {:.1})",
            params.max_icp_tilt_deg
        ));
    }
    if above(yaw_deg.abs(), params.max_icp_yaw_deg) {
        why.push(format!(
            "turned the GNSS heading {yaw_deg:+.1}° (max {:.1})",
            params.max_icp_yaw_deg
        ));
    }
    let gate = correction_gate(gnss_sigma_m, params);
    if above(correction, gate) {
        why.push(format!(
            "moved the GNSS guess {:.2} m (max {:.2} for GNSS σ {:.0} mm)",
            correction,
            gate,
            1e3 * gnss_sigma_m
        ));
    }
    (!why.is_empty()).then(|| format!("ICP on soil {}", why.join(", ")))
}

/// The fused registration (module docs, step 2). With `defer`, a registration GNSS
/// placed along or across the row returns `None` before its change cloud is made: the
/// season registers such weeks again once it knows the reference's corrected fix.
#[allow(clippy::too_many_arguments)]
fn register_fused<E: ChangeEngine>(
    engine: &E,
    scan: &E::Prepared,
    reference: &E::Prepared,
    init: &Isometry3<f64>,
    prior: &PosePrior,
    scan_geo: &Georeference,
    ref_geo: &Georeference,
    params: &EstimateParams,
    defer: bool,
) -> Result<Option<(ChangeColumns, AlignmentQa)>, Rejection> {
    // No geometry at all (a closed canopy hides the soil): GNSS and heading alone.
    let alone = |why: String| {
        let needs = format!(
            "σ ≤ {:.0} mm and a good heading or the plot's row direction, for scan and \
             reference",
            1e3 * params.max_gnss_sigma_m
        );
        let note = format!("{why}; GNSS position and heading alone");
        let gnss_good = scan_geo.gnss_good && ref_geo.gnss_good;
        if defer && gnss_good {
            return Ok(None);
        }
        on_gnss_alone(
            engine,
            (scan, reference),
            init,
            gnss_good,
            &why,
            &needs,
            note,
            None,
        )
        .map(Some)
    };
    match engine.locate(scan, reference, init, prior) {
        Ok(l)
            if l.found
                .observability
                .as_ref()
                .is_some_and(|o| o.axes.iter().all(|a| !a.sigma_geometry.is_finite())) =>
        {
            let n = l.found.icp.map_or(0, |q| q.points_used);
            alone(format!("ICP on soil had no soil to use ({n} voxels)"))
        }
        Ok(l) => {
            if let Some(o) = &l.found.observability
                && !o.is_constrained()
            {
                return Err(Rejection::AlignmentFailed {
                    detail: format!(
                        "no source fixed {} ({}); a GNSS fix with a covariance, a good \
                         heading or the plot's row direction, or more soil in view would",
                        o.unconstrained.join(", "),
                        o.summary()
                    ),
                });
            }
            if defer && l.found.observability.as_ref().is_some_and(gnss_placed) {
                return Ok(None);
            }
            let c = match engine.change_at(scan, reference, l) {
                Ok(c) => c,
                Err(e) => return alone(format!("ICP on soil could not run ({e})")),
            };
            let mut note = c
                .observability
                .as_ref()
                .map_or_else(String::new, Observability::summary);
            if let Some(o) = &c.observability {
                if !o.overruled.is_empty() {
                    note.push_str(&format!(
                        "; geometry disagreed with the prior in {} ({}): the prior was kept",
                        o.overruled.join(", "),
                        observe_far(o).join(", ")
                    ));
                } else {
                    let far: Vec<String> = observe_far(o);
                    if !far.is_empty() {
                        note.push_str(&format!("; geometry moved the prior by {}", far.join(", ")));
                    }
                }
            }
            let qa = AlignmentQa::registered(&c, init, note);
            Ok(Some((c, qa)))
        }
        Err(e) => alone(format!("ICP on soil could not run ({e})")),
    }
}

/// The change on GNSS position and heading alone when the GNSS is good enough for it, else
/// the rejection: `why` geometry could not be used and what the GNSS `needs`.
#[allow(clippy::too_many_arguments)]
fn on_gnss_alone<E: ChangeEngine>(
    engine: &E,
    (scan, reference): (&E::Prepared, &E::Prepared),
    init: &Isometry3<f64>,
    gnss_good: bool,
    why: &str,
    needs: &str,
    note: String,
    icp: Option<super::qa::IcpQa>,
) -> Result<(ChangeColumns, AlignmentQa), Rejection> {
    if !gnss_good {
        return Err(Rejection::AlignmentFailed {
            detail: format!(
                "{why}, and the GNSS is not good enough to align on alone (needs {needs})"
            ),
        });
    }
    let c = engine
        .change(scan, reference, init, false)
        .map_err(|e| Rejection::Pipeline {
            message: e.to_string(),
        })?;
    let qa = AlignmentQa::gnss_only(init, note, icp);
    Ok((c, qa))
}

/// Axes where the result lies more than 4 prior σ from the prior's centre, in words.
fn observe_far(o: &Observability) -> Vec<String> {
    crate::pipeline::observe::AXES
        .iter()
        .zip(&o.axes)
        .filter(|(_, a)| a.moved_sigmas > crate::pipeline::observe::MAX_DISAGREEMENT_SIGMAS)
        .map(|(n, a)| format!("{:.1} σ in {n}", a.moved_sigmas))
        .collect()
}

/// The earlier registration (for comparison): ICP alone, gated, with a GNSS fallback.
fn register_gated<E: ChangeEngine>(
    engine: &E,
    scan: &E::Prepared,
    reference: &E::Prepared,
    init: &Isometry3<f64>,
    gnss_sigma_m: f64,
    gnss_good: bool,
    params: &EstimateParams,
) -> Result<(ChangeColumns, AlignmentQa), Rejection> {
    let trusted = match engine.change(scan, reference, init, true) {
        Ok(c) => match icp_distrust(&c, init, gnss_sigma_m, params) {
            None => Ok(c),
            Some(why) => Err((why, c.icp)),
        },
        Err(e) => Err((format!("ICP on soil failed ({e})"), None)),
    };
    match trusted {
        Ok(c) => {
            let qa = AlignmentQa::registered(&c, init, String::new());
            Ok((c, qa))
        }
        Err((why, icp)) => {
            let needs = format!(
                "a good heading and σ ≤ {:.0} mm for scan and reference",
                1e3 * params.max_gnss_sigma_m
            );
            let note = format!("{why}; aligned on GNSS position and heading");
            on_gnss_alone(
                engine,
                (scan, reference),
                init,
                gnss_good,
                &why,
                &needs,
                note,
                icp,
            )
        }
    }
}

/// A frame pair the registration works on: the frames (for their GNSS) and their prepared
/// forms.
pub(super) struct FramePair<'a, P> {
    /// The weekly scan.
    pub scan_frame: &'a Frame,
    /// It, prepared.
    pub scan: &'a P,
    /// The plot's reference.
    pub reference_frame: &'a Frame,
    /// It, prepared.
    pub reference: &'a P,
}

/// What registration gives the later steps.
pub(super) struct Registered {
    /// The change cloud at the transform used.
    pub columns: ChangeColumns,
    /// How it was found (soil level still to fill in).
    pub alignment: AlignmentQa,
    /// The reference's ground pose in the field: where the change cloud lives.
    pub reference_pose: GroundPose,
}

/// Step 1: georeference both frames, then register by `params.registration`. With the
/// fused registration and a `reference_fix`, the reference's fix is first moved by it and
/// takes its σ ([`super::reference_fix`]); the plot window stays at the raw fix. With
/// `defer` (fused only), a pair GNSS placed in x or y gives `None` before its change
/// cloud is made.
pub(super) fn register<E: ChangeEngine>(
    engine: &E,
    params: &EstimateParams,
    field: &LocalFrame,
    rows: Option<&RowAxis>,
    reference_fix: Option<&ReferenceFix>,
    pair: &FramePair<'_, E::Prepared>,
    defer: bool,
) -> Result<Option<Registered>, Rejection> {
    let scan_geo = georeference(pair.scan_frame, field, rows, params)?;
    let mut ref_geo = georeference(pair.reference_frame, field, rows, params)?;
    let window_pose = ref_geo.pose;
    let fix = reference_fix.filter(|_| params.registration == Registration::Fused);
    if let Some(f) = fix {
        // A scan placed from the reference's fix moves by `offset` (its ground frame) when
        // that fix moves by −offset.
        let p = ref_geo.pose;
        let [e, n] = p.to_en(f.offset_m[0], f.offset_m[1]);
        ref_geo.pose.east_m -= e - p.east_m;
        ref_geo.pose.north_m -= n - p.north_m;
        ref_geo.sigma_m = f.sigma_m;
    }
    let (scan_pose, ref_pose) = (scan_geo.pose, ref_geo.pose);
    let gnss_sigma_m = scan_geo.sigma_m.hypot(ref_geo.sigma_m);
    let init = register::reference_from_scan(&scan_pose, &ref_pose);
    let heading_from = if scan_geo.from_rows || ref_geo.from_rows {
        HeadingSource::Rows
    } else {
        HeadingSource::Track
    };
    let (scan, reference) = (pair.scan, pair.reference);
    let (columns, mut alignment) = match params.registration {
        Registration::Fused => {
            let prior = season_prior(&scan_geo, &ref_geo);
            match register_fused(
                engine, scan, reference, &init, &prior, &scan_geo, &ref_geo, params, defer,
            )? {
                Some(r) => r,
                None => return Ok(None),
            }
        }
        Registration::IcpGated => register_gated(
            engine,
            scan,
            reference,
            &init,
            gnss_sigma_m,
            scan_geo.gnss_good && ref_geo.gnss_good,
            params,
        )?,
    };
    alignment.heading_from = heading_from;
    alignment.grounds = columns.grounds;
    if let Some(f) = fix {
        alignment.reference_fix = Some(*f);
        alignment.note.push_str(&format!(
            "; the reference's fix moved by ({:+.0}, {:+.0}) mm, as {} drives whose texture or \
             geometry fixed x and y measured it (σ {:.0} mm)",
            1e3 * f.offset_m[0],
            1e3 * f.offset_m[1],
            f.drives,
            1e3 * f.sigma_m
        ));
    } else if params.registration == Registration::Fused
        && alignment.method == AlignMethod::Icp
        && let Some(o) = &columns.observability
    {
        // The scan's camera in its ground frame (an engine without ground fits: its origin).
        let camera = columns.grounds.map_or_else(nalgebra::Point3::origin, |g| {
            nalgebra::Point3::new(g[0][0][3], g[0][1][3], g[0][2][3])
        });
        alignment.gnss_residual = reference_fix::residual(
            o,
            &camera,
            (&init, &columns.reference_from_scan),
            gnss_sigma_m,
            scan_geo.sigma_m,
        );
    }
    Ok(Some(Registered {
        columns,
        alignment,
        reference_pose: window_pose,
    }))
}
