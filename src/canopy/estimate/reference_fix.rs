//! The reference's georeference from the weeks (not in the report).
//!
//! # Why
//!
//! A season pair is placed along the row by GNSS wherever the soil's texture and geometry
//! cannot fix it (a closed canopy), and that placement carries the error of two fixes: the
//! week's and the reference's. The week's is new every drive; the reference's is the same
//! in every week of the plot. RTK drives are correlated over tens of seconds, so a
//! reference fix 3σ off (measured: 44–50 mm against a stated 15 mm on two simulated
//! drives) puts every GNSS-placed week of that plot the same 5 cm off.
//!
//! # Method
//!
//! Each week whose texture or geometry fixed x and y measures the two fixes' difference:
//! where the registration put the scan's camera against where the GNSS put it, `d =
//! (e_ref − e_scan)` in the reference's ground frame (the antenna sits on the camera). The
//! frames of one drive share that drive's fix error, so they are averaged first; over the
//! drives, `e_scan` averages out and `d̄ → e_ref` with σ ≈ σ_fix/√n. A drive more than
//! [`OUTLIER_SIGMAS`] σ from the median is left out (a texture peak one plant spacing off).
//! With at least [`MIN_DRIVES`] drives, the GNSS-placed weeks are registered again from the
//! reference's fix moved by `d̄`, with the fix's σ replaced by `d̄`'s: their error is then
//! the week's own fix against the drives' mean, `σ·√(1 + 1/n)` instead of `σ·√2`, and the
//! reference's bias is gone.
//!
//! Only the registration's prior moves. The plot window stays where the reference's own
//! fix puts it, as for the weeks that texture or geometry placed, so every week of a plot
//! is cut from the same window.
//!
//! # Determinism
//!
//! The correction depends only on the weeks' first registrations (always from the raw
//! fixes), summed in frame order; a new week changes it, and the GNSS-placed weeks whose
//! correction changed are registered again ([`crate::season::job`]), so an incremental
//! season equals a full recompute.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::qa::{AlignMethod, AlignmentQa};
use crate::pipeline::observe::{Observability, Source};
use crate::stats::median;

/// Fewest drives whose texture or geometry fixed x and y before the reference's fix is
/// corrected: one drive's difference carries that drive's fix error whole, and a
/// correction from it would be no better than the fix.
pub const MIN_DRIVES: usize = 2;

/// A drive this many σ from the drives' median difference is left out.
pub const OUTLIER_SIGMAS: f64 = 3.0;

/// A fused x or y whose σ is more than this share of the GNSS prior's is taken as placed by
/// GNSS: the registration there mostly kept the prior.
const MAX_SIGMA_SHARE: f64 = 0.5;

/// One week's measurement of the two fixes' difference.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GnssResidual {
    /// Registered minus GNSS position of the scan's camera, the reference's ground frame
    /// (x right, y forward), metres: `e_ref − e_scan`.
    pub offset_m: [f64; 2],
    /// σ of the registration in x and y alone (the GNSS prior's pull removed), metres.
    pub sigma_m: [f64; 2],
    /// σ of the scan's own fix, metres.
    pub fix_sigma_m: f64,
}

/// The reference fix's correction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ReferenceFix {
    /// Added to the GNSS placement of a scan's camera, the reference's ground frame, metres.
    pub offset_m: [f64; 2],
    /// Its σ (what replaces the reference fix's), metres.
    pub sigma_m: f64,
    /// Drives it was measured on.
    pub drives: usize,
}

impl ReferenceFix {
    /// The tag of a week GNSS placed and rejected with no correction to register it with:
    /// its row says so (its outcome cannot), so that a correction found later registers it
    /// again.
    pub const UNCORRECTED_GNSS_PLACED: &'static str = "raw fixes, GNSS-placed";

    /// The tag that keys a week registered with this correction in the store (`""`: the
    /// raw fixes). Exact: two runs agree on it only when their corrections are the same.
    pub fn tag(fix: Option<&ReferenceFix>) -> String {
        fix.map_or_else(String::new, |f| {
            format!(
                "ref {:?},{:?},{:?},{}",
                f.offset_m[0], f.offset_m[1], f.sigma_m, f.drives
            )
        })
    }
}

/// The residual of a fused registration whose texture or geometry fixed x and y:
/// `camera` is the scan camera's position in its ground frame, `init` and `registered`
/// the GNSS and the final reference_from_scan, `gnss_sigma_m` the GNSS prior's σ in x and
/// y (both fixes), `fix_sigma_m` the scan fix's. `None` when GNSS placed x or y.
pub fn residual(
    o: &Observability,
    camera: &nalgebra::Point3<f64>,
    (init, registered): (&nalgebra::Isometry3<f64>, &nalgebra::Isometry3<f64>),
    gnss_sigma_m: f64,
    fix_sigma_m: f64,
) -> Option<GnssResidual> {
    if !(gnss_sigma_m.is_finite() && gnss_sigma_m > 0.0) {
        return None;
    }
    if o.overruled.iter().any(|n| n == "x" || n == "y") {
        return None;
    }
    let mut offset = [0.0; 2];
    let mut sigma = [0.0; 2];
    let d = registered * camera - init * camera;
    for i in 0..2 {
        let a = &o.axes[i];
        if !matches!(a.source, Source::Geometry | Source::Texture) || !a.sigma.is_finite() {
            return None;
        }
        // The GNSS's share of the fused information (texture enters the prior too, so the
        // axis's prior σ is not the GNSS's).
        let share = (a.sigma / gnss_sigma_m).powi(2);
        if share > MAX_SIGMA_SHARE * MAX_SIGMA_SHARE {
            return None;
        }
        // The fused result sits `share` of the way back toward the GNSS's centre.
        offset[i] = d[i] / (1.0 - share);
        sigma[i] = a.sigma / (1.0 - share).sqrt();
    }
    (fix_sigma_m.is_finite() && fix_sigma_m > 0.0).then_some(GnssResidual {
        offset_m: offset,
        sigma_m: sigma,
        fix_sigma_m,
    })
}

/// What a week's alignment says, as far as the reference fix reads it: from an estimate just
/// made, or from a stored outcome's JSON (whose NaN figures JSON holds as `null`, so the
/// full record does not read back; this reads only the fields it needs).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct WeekAlignment {
    /// How the transform was found.
    pub method: AlignMethod,
    /// Each axis's source and the overruled axes (`None`: GNSS alone, or an old record).
    #[serde(default)]
    pub observability: Option<WeekSources>,
    /// See [`AlignmentQa::gnss_residual`]. (The correction a week was registered with is
    /// its row's `georef`, not read from here.)
    #[serde(default)]
    pub gnss_residual: Option<GnssResidual>,
}

/// The sources of a week's axes.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct WeekSources {
    /// x, y, z, roll, pitch, yaw.
    pub axes: Vec<AxisSource>,
    /// Axes where the prior was kept against the geometry.
    #[serde(default)]
    pub overruled: Vec<String>,
}

/// One axis's source.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct AxisSource {
    /// What fixed it.
    pub source: Source,
}

impl WeekAlignment {
    /// The fields of an estimate's alignment.
    pub fn of(a: &AlignmentQa) -> Self {
        WeekAlignment {
            method: a.method,
            observability: a.observability.as_ref().map(|o| WeekSources {
                axes: o
                    .axes
                    .iter()
                    .map(|x| AxisSource { source: x.source })
                    .collect(),
                overruled: o.overruled.clone(),
            }),
            gnss_residual: a.gnss_residual,
        }
    }

    /// Whether GNSS placed x or y (what a [`ReferenceFix`] improves).
    pub fn placed_by_gnss(&self) -> bool {
        match &self.observability {
            None => self.method == AlignMethod::Gnss,
            Some(o) => placed_xy(o.axes.iter().map(|a| a.source), &o.overruled),
        }
    }
}

/// Whether GNSS placed x or y of a fused registration: an axis whose source is the GNSS,
/// or one where geometry disagreed with the prior and the prior was kept. (What
/// [`WeekAlignment::placed_by_gnss`] reads back from a stored week.)
pub fn gnss_placed(o: &Observability) -> bool {
    placed_xy(o.axes.iter().map(|a| a.source), &o.overruled)
}

fn placed_xy(sources: impl Iterator<Item = Source>, overruled: &[String]) -> bool {
    sources.take(2).any(|s| s == Source::Gnss) || overruled.iter().any(|n| n == "x" || n == "y")
}

/// The drive a frame stamped `stamp_ns` belongs to, as [`estimate`] groups residuals: its
/// UTC day (a plot is scanned once a week, so a day holds one drive of it).
pub fn drive_of(stamp_ns: i64) -> i64 {
    stamp_ns.div_euclid(86_400_000_000_000)
}

/// The correction from the weeks' residuals, `(drive key, residual)` in frame order (the
/// key groups the frames of one drive, [`drive_of`]); `None` below [`MIN_DRIVES`].
pub fn estimate(residuals: &[(i64, GnssResidual)]) -> Option<ReferenceFix> {
    // Per drive: the mean offset; its variance is the drive's fix error (shared by its
    // frames) plus the registrations' own, averaged.
    let mut by_drive: BTreeMap<i64, Vec<&GnssResidual>> = BTreeMap::new();
    for (key, r) in residuals {
        by_drive.entry(*key).or_default().push(r);
    }
    let drives: Vec<([f64; 2], [f64; 2])> = by_drive
        .values()
        .map(|rs| {
            let n = rs.len() as f64;
            let mean = std::array::from_fn(|i| rs.iter().map(|r| r.offset_m[i]).sum::<f64>() / n);
            let fix = rs.iter().map(|r| r.fix_sigma_m.powi(2)).sum::<f64>() / n;
            let var = std::array::from_fn(|i| {
                fix + rs.iter().map(|r| r.sigma_m[i].powi(2)).sum::<f64>() / (n * n)
            });
            (mean, var)
        })
        .collect();
    if drives.len() < MIN_DRIVES {
        return None;
    }
    let centre: [f64; 2] =
        std::array::from_fn(|i| median(&drives.iter().map(|d| d.0[i]).collect::<Vec<_>>()));
    let kept: Vec<_> = drives
        .iter()
        .filter(|(m, v)| (0..2).all(|i| (m[i] - centre[i]).abs() <= OUTLIER_SIGMAS * v[i].sqrt()))
        .collect();
    if kept.len() < MIN_DRIVES {
        return None;
    }
    let mut offset = [0.0; 2];
    let mut var = [0.0; 2];
    for i in 0..2 {
        let w: f64 = kept.iter().map(|d| 1.0 / d.1[i]).sum();
        offset[i] = kept.iter().map(|d| d.0[i] / d.1[i]).sum::<f64>() / w;
        var[i] = 1.0 / w;
    }
    Some(ReferenceFix {
        offset_m: offset,
        sigma_m: var[0].max(var[1]).sqrt(),
        drives: kept.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn r(x: f64, y: f64) -> GnssResidual {
        GnssResidual {
            offset_m: [x, y],
            sigma_m: [0.004, 0.004],
            fix_sigma_m: 0.015,
        }
    }

    #[test]
    fn the_drives_mean_finds_a_reference_fix_five_centimetres_off() {
        // The reference fix is 50 mm off in y; six drives' own errors scatter by 15 mm, and
        // the two frames of a drive share theirs.
        let e_scan = [0.012, -0.018, 0.004, 0.021, -0.009, -0.010];
        let mut rs = Vec::new();
        for (k, e) in e_scan.iter().enumerate() {
            for jitter in [-0.002, 0.002] {
                rs.push((k as i64, r(0.0, 0.050 - e + jitter)));
            }
        }
        let fix = estimate(&rs).unwrap();
        assert_eq!(fix.drives, 6);
        let mean_e: f64 = e_scan.iter().sum::<f64>() / 6.0;
        assert!((fix.offset_m[1] - (0.050 - mean_e)).abs() < 1e-9, "{fix:?}");
        // σ: the fix's 15 mm and the registrations' over √6 drives.
        let expected = ((0.015f64.powi(2) + 0.004f64.powi(2) / 2.0) / 6.0).sqrt();
        assert!((fix.sigma_m - expected).abs() < 1e-9, "{fix:?}");
    }

    #[test]
    fn one_drive_is_not_enough_and_a_texture_peak_a_plant_off_is_left_out() {
        assert!(estimate(&[(0, r(0.0, 0.05)), (0, r(0.0, 0.05))]).is_none());
        let rs = [
            (0, r(0.0, 0.050)),
            (1, r(0.0, 0.045)),
            (2, r(0.0, 0.055)),
            (3, r(0.0, 0.050 + 0.33)),
        ];
        let fix = estimate(&rs).unwrap();
        assert_eq!(fix.drives, 3);
        assert!((fix.offset_m[1] - 0.050).abs() < 1e-9, "{fix:?}");
    }

    #[test]
    fn the_tag_is_exact_and_empty_for_the_raw_fixes() {
        let a = ReferenceFix {
            offset_m: [0.001, 0.05],
            sigma_m: 0.006,
            drives: 4,
        };
        let mut b = a;
        b.offset_m[1] += 1e-12;
        assert_ne!(ReferenceFix::tag(Some(&a)), ReferenceFix::tag(Some(&b)));
        assert_eq!(ReferenceFix::tag(None), "");
    }
}
