//! The GNSS track of a bag: where the camera was at a stamp, and which way the robot faced.
//!
//! # Method
//!
//! Fixes with status `NO_FIX` (−1), non-finite coordinates, or exactly 0°, 0° (what some
//! receivers publish before the first fix) are dropped. The rest are put in a local ENU
//! frame ([`LocalFrame`]) anchored at the first usable fix and sorted by `header.stamp`.
//!
//! - **Position** at a stamp is linear interpolation in ENU between the fixes around it,
//!   converted back to WGS84. Stamps outside the track by at most
//!   [`TrackParams::max_extrapolation_s`] take the end fix; further out there is no position.
//! - **Heading.** The robot stops to capture, so the fixes right around a frame do not move
//!   and carry no direction. Instead the track is followed backwards to the farthest fix
//!   within [`TrackParams::max_baseline_m`] (at least [`TrackParams::min_baseline_m`] away)
//!   — the arrival point A — and forwards likewise — the departure point B. If the arrival
//!   direction (P − A) and departure direction (B − P) agree within
//!   [`TrackParams::max_turn_rad`], the heading is the direction of B − A with
//!   σ = √(σ_A² + σ_B²) / |B − A|, and it is `Good` when σ ≤ [`TrackParams::good_sigma_rad`].
//!   If they disagree (a serpentine turn between beds) the heading is the *arrival*
//!   direction — a stopped robot still faces the way it came in — and it is `Poor`, with σ
//!   at least half the disagreement. With only one side it is that side, `Poor` (no turn
//!   check is possible). With neither it is `Unknown` with `yaw_rad` and `sigma_rad` NaN.
//!
//! # Units
//!
//! Stamps in ns since the epoch; ENU in metres; yaw in radians CCW from east. σ of a fix is
//! √((var_E + var_N)/2) from its covariance (the per-axis horizontal σ); fixes without a
//! covariance (type 0) are taken at [`TrackParams::assumed_sigma_m`].
//!
//! None of these parameters is in the report (it has no GNSS); they are engineering
//! choices for RTK/DGNSS at field-robot speeds.

use serde::{Deserialize, Serialize};

use super::ros::{NavSatFix, STATUS_NO_FIX};
use crate::frame::{GeoPosition, Heading, HeadingQuality};
use crate::geo::{LocalFrame, wrap_angle as wrap};

/// How positions and headings are derived from the track (not from the report; see the
/// module docs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackParams {
    /// The nearest a track point may be to the frame to give a direction, metres.
    pub min_baseline_m: f64,
    /// How far along the track to look for the arrival/departure points, metres.
    pub max_baseline_m: f64,
    /// Arrival and departure directions differing by more than this mean a turn, radians.
    pub max_turn_rad: f64,
    /// A heading with σ at most this is `Good`, radians (1°).
    pub good_sigma_rad: f64,
    /// Per-axis horizontal σ of fixes without a covariance, metres.
    pub assumed_sigma_m: f64,
    /// How far beyond the first/last fix a frame still takes the end fix, seconds.
    pub max_extrapolation_s: f64,
}

impl Default for TrackParams {
    fn default() -> Self {
        TrackParams {
            min_baseline_m: 0.5,
            max_baseline_m: 2.0,
            max_turn_rad: 15f64.to_radians(),
            good_sigma_rad: 1f64.to_radians(),
            assumed_sigma_m: 0.05,
            max_extrapolation_s: 2.0,
        }
    }
}

/// One usable fix in the local frame.
#[derive(Debug, Clone, Copy, PartialEq)]
struct TrackPoint {
    t_ns: i64,
    en: [f64; 2],
    alt_m: f64,
    /// Per-axis horizontal σ, metres; NaN when the fix had no covariance.
    sigma_m: f64,
}

/// The usable fixes of a bag, in stamp order.
#[derive(Debug, Clone)]
pub struct Track {
    frame: LocalFrame,
    points: Vec<TrackPoint>,
    params: TrackParams,
    /// Fixes dropped (NO_FIX, non-finite, 0°/0°).
    pub dropped: usize,
}

/// Per-axis horizontal σ of a fix, NaN if its covariance is unknown.
fn fix_sigma(f: &NavSatFix) -> f64 {
    let c = &f.position_covariance;
    let var = 0.5 * (c[0] + c[4]);
    if f.position_covariance_type == 0 || !var.is_finite() || var < 0.0 {
        f64::NAN
    } else {
        var.sqrt()
    }
}

fn usable(f: &NavSatFix) -> bool {
    f.status.status > STATUS_NO_FIX
        && f.latitude.is_finite()
        && f.longitude.is_finite()
        && f.latitude.abs() <= 90.0
        && f.longitude.abs() <= 180.0
        && !(f.latitude == 0.0 && f.longitude == 0.0)
}

impl Track {
    /// The track of these fixes (any order); `None` if none is usable.
    pub fn new(fixes: &[NavSatFix], params: TrackParams) -> Option<Track> {
        let mut good: Vec<&NavSatFix> = fixes.iter().filter(|f| usable(f)).collect();
        let dropped = fixes.len() - good.len();
        good.sort_by_key(|f| f.header.stamp.to_ns());
        let first = good.first()?;
        let alt0 = if first.altitude.is_finite() {
            first.altitude
        } else {
            0.0
        };
        let frame = LocalFrame::new(first.latitude, first.longitude, alt0);
        let points = good
            .iter()
            .map(|f| {
                let alt = if f.altitude.is_finite() {
                    f.altitude
                } else {
                    alt0
                };
                let e = frame.to_enu(f.latitude, f.longitude, alt);
                TrackPoint {
                    t_ns: f.header.stamp.to_ns(),
                    en: [e[0], e[1]],
                    alt_m: alt,
                    sigma_m: fix_sigma(f),
                }
            })
            .collect();
        Some(Track {
            frame,
            points,
            params,
            dropped,
        })
    }

    /// Usable fixes.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether there are no usable fixes (never true for a constructed track).
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The local frame the track geometry is computed in (anchored at the first fix).
    pub fn local_frame(&self) -> LocalFrame {
        self.frame
    }

    /// ENU position, altitude and σ at `t_ns`, with the index of the first fix after it.
    fn locate(&self, t_ns: i64) -> Option<([f64; 2], f64, f64, usize)> {
        let pts = &self.points;
        let i = pts.partition_point(|p| p.t_ns <= t_ns);
        let max_ns = (self.params.max_extrapolation_s * 1e9) as i64;
        if i == 0 {
            let p = pts.first()?;
            return (p.t_ns - t_ns <= max_ns).then_some((p.en, p.alt_m, p.sigma_m, 0));
        }
        let a = &pts[i - 1];
        if a.t_ns == t_ns || i == pts.len() {
            return (t_ns - a.t_ns <= max_ns).then_some((a.en, a.alt_m, a.sigma_m, i));
        }
        let b = &pts[i];
        let w = (t_ns - a.t_ns) as f64 / (b.t_ns - a.t_ns) as f64;
        let lerp = |x: f64, y: f64| x + w * (y - x);
        let sigma = lerp(a.sigma_m, b.sigma_m);
        Some((
            [lerp(a.en[0], b.en[0]), lerp(a.en[1], b.en[1])],
            lerp(a.alt_m, b.alt_m),
            sigma,
            i,
        ))
    }

    /// The camera position at `t_ns`, if the track covers it.
    pub fn position_at(&self, t_ns: i64) -> Option<GeoPosition> {
        let (en, alt, sigma, _) = self.locate(t_ns)?;
        let up = alt - self.frame.alt0_m;
        let (lat, lon, alt) = self.frame.to_wgs84(en[0], en[1], up);
        Some(GeoPosition {
            lat_deg: lat,
            lon_deg: lon,
            alt_m: alt,
            horizontal_sigma_m: sigma,
        })
    }

    fn sigma_of(&self, p: &TrackPoint) -> f64 {
        if p.sigma_m.is_finite() {
            p.sigma_m
        } else {
            self.params.assumed_sigma_m
        }
    }

    /// The farthest track point within `max_baseline_m` of `en`, walking from index `start`
    /// in direction `step` (±1), provided it is at least `min_baseline_m` away. The first
    /// point beyond `max_baseline_m` is taken when nothing nearer qualifies (sparse fixes).
    fn reach(&self, en: [f64; 2], start: isize, step: isize) -> Option<(&TrackPoint, f64)> {
        let (min, max) = (self.params.min_baseline_m, self.params.max_baseline_m);
        let mut best: Option<(&TrackPoint, f64)> = None;
        let mut i = start;
        while i >= 0 && (i as usize) < self.points.len() {
            let p = &self.points[i as usize];
            let d = (p.en[0] - en[0]).hypot(p.en[1] - en[1]);
            if d > max {
                if best.is_none() {
                    best = Some((p, d));
                }
                break;
            }
            if d >= min {
                best = Some((p, d));
            }
            i += step;
        }
        best
    }

    /// The first track point at least `min_baseline_m` from `en`, walking from `start` in
    /// direction `step`, within `max_baseline_m`.
    fn first_beyond(&self, en: [f64; 2], start: isize, step: isize) -> Option<&TrackPoint> {
        let mut i = start;
        while i >= 0 && (i as usize) < self.points.len() {
            let p = &self.points[i as usize];
            let d = (p.en[0] - en[0]).hypot(p.en[1] - en[1]);
            if d > self.params.max_baseline_m {
                return None;
            }
            if d >= self.params.min_baseline_m {
                return Some(p);
            }
            i += step;
        }
        None
    }

    /// The direction of travel at `t_ns` (see the module docs); `None` if the track does
    /// not cover `t_ns` at all.
    pub fn heading_at(&self, t_ns: i64) -> Option<Heading> {
        let (en, _, sigma_here, i) = self.locate(t_ns)?;
        let sigma_here = if sigma_here.is_finite() {
            sigma_here
        } else {
            self.params.assumed_sigma_m
        };
        let before = self.reach(en, i as isize - 1, -1);
        let after = self.reach(en, i as isize, 1);
        let dir = |from: [f64; 2], to: [f64; 2]| (to[1] - from[1]).atan2(to[0] - from[0]);
        let unknown = Heading {
            yaw_rad: f64::NAN,
            sigma_rad: f64::NAN,
            quality: HeadingQuality::Unknown,
        };
        let h = match (before, after) {
            (Some((a, da)), Some((b, _))) => {
                let arrive = dir(a.en, en);
                let depart = dir(en, b.en);
                let turn = wrap(depart - arrive).abs();
                let sa = self.sigma_of(a);
                let sb = self.sigma_of(b);
                if turn <= self.params.max_turn_rad {
                    let l = (b.en[0] - a.en[0]).hypot(b.en[1] - a.en[1]);
                    let sigma = (sa * sa + sb * sb).sqrt() / l;
                    let quality = if sigma <= self.params.good_sigma_rad {
                        HeadingQuality::Good
                    } else {
                        HeadingQuality::Poor
                    };
                    Heading {
                        yaw_rad: dir(a.en, b.en),
                        sigma_rad: sigma,
                        quality,
                    }
                } else {
                    // A turn on one side of the stop: the straight side is the row the robot
                    // stands in (arriving after a turn at a bed end, the departure runs along
                    // the bed; leaving into one, the arrival does). A bent side is the turn.
                    let bend = |step: isize, far: [f64; 2]| {
                        let start = if step < 0 { i as isize - 1 } else { i as isize };
                        self.first_beyond(en, start, step)
                            .map_or(f64::INFINITY, |near| {
                                let (dn, df) = if step < 0 {
                                    (dir(near.en, en), dir(far, en))
                                } else {
                                    (dir(en, near.en), dir(en, far))
                                };
                                wrap(dn - df).abs()
                            })
                    };
                    let (bend_a, bend_b) = (bend(-1, a.en), bend(1, b.en));
                    let (yaw, s_end, d_end) = if bend_b < bend_a {
                        (depart, sb, (b.en[0] - en[0]).hypot(b.en[1] - en[1]))
                    } else {
                        (arrive, sa, da)
                    };
                    let sigma = (s_end * s_end + sigma_here * sigma_here).sqrt() / d_end;
                    Heading {
                        yaw_rad: yaw,
                        sigma_rad: sigma.max(0.5 * turn),
                        quality: HeadingQuality::Poor,
                    }
                }
            }
            (Some((a, da)), None) => {
                let sa = self.sigma_of(a);
                Heading {
                    yaw_rad: dir(a.en, en),
                    sigma_rad: (sa * sa + sigma_here * sigma_here).sqrt() / da,
                    quality: HeadingQuality::Poor,
                }
            }
            (None, Some((b, db))) => {
                let sb = self.sigma_of(b);
                Heading {
                    yaw_rad: dir(en, b.en),
                    sigma_rad: (sb * sb + sigma_here * sigma_here).sqrt() / db,
                    quality: HeadingQuality::Poor,
                }
            }
            (None, None) => unknown,
        };
        Some(h)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bag::ros::{Header, NavSatStatus};

    const S: i64 = 1_000_000_000;

    /// A fix at ENU (e, n) of a frame at 55.3°N 11.4°E, σ = 2 cm.
    fn fix(f: &LocalFrame, t_ns: i64, e: f64, n: f64, status: i8) -> NavSatFix {
        let (lat, lon, alt) = f.to_wgs84(e, n, 0.0);
        NavSatFix {
            header: Header::new(t_ns, "gps"),
            status: NavSatStatus { status, service: 1 },
            latitude: lat,
            longitude: lon,
            altitude: alt,
            position_covariance: [4e-4, 0.0, 0.0, 0.0, 4e-4, 0.0, 0.0, 0.0, 1e-3],
            position_covariance_type: 2,
        }
    }

    fn origin() -> LocalFrame {
        LocalFrame::new(55.3, 11.4, 40.0)
    }

    /// Drive 5 m at 30° from east, stop 10 s at 2.5 m, drive on; fixes at 5 Hz.
    fn stop_and_go(yaw: f64) -> (Vec<NavSatFix>, i64) {
        let o = origin();
        let (c, s) = (yaw.cos(), yaw.sin());
        let mut v = Vec::new();
        let mut t = 0;
        let mut d = 0.0;
        while d < 2.5 {
            v.push(fix(&o, t, d * c, d * s, 0));
            t += S / 5;
            d += 0.1;
        }
        let stop = t;
        for _ in 0..50 {
            v.push(fix(&o, t, 2.5 * c, 2.5 * s, 0));
            t += S / 5;
        }
        while d < 5.0 {
            d += 0.1;
            v.push(fix(&o, t, d * c, d * s, 0));
            t += S / 5;
        }
        (v, stop + 5 * S)
    }

    #[test]
    fn heading_of_a_stop_comes_from_arrival_and_departure() {
        for yaw_deg in [30.0f64, -120.0, 179.0] {
            let yaw = yaw_deg.to_radians();
            let (fixes, t) = stop_and_go(yaw);
            let tr = Track::new(&fixes, TrackParams::default()).unwrap();
            let h = tr.heading_at(t).unwrap();
            assert!(
                wrap(h.yaw_rad - yaw).abs() < 1e-6,
                "{yaw_deg}: {}",
                h.yaw_rad
            );
            assert_eq!(h.quality, HeadingQuality::Good);
            // A and B up to 2 m either side (fixes every 0.1 m): σ = √2·0.02 / |B − A|
            let lo = 2f64.sqrt() * 0.02 / 4.0;
            let hi = 2f64.sqrt() * 0.02 / 3.7;
            assert!(
                h.sigma_rad >= lo - 1e-12 && h.sigma_rad <= hi,
                "{}",
                h.sigma_rad
            );
            let p = tr.position_at(t).unwrap();
            let en = origin().to_en(p.lat_deg, p.lon_deg);
            assert!((en[0] - 2.5 * yaw.cos()).abs() < 1e-6);
            assert!((en[1] - 2.5 * yaw.sin()).abs() < 1e-6);
            assert!((p.horizontal_sigma_m - 0.02).abs() < 1e-12);
        }
    }

    #[test]
    fn a_serpentine_turn_is_poor_and_keeps_the_arrival_direction() {
        let o = origin();
        let mut v = Vec::new();
        // north up one bed to (0, 5), stop, then 1.5 m east and back south
        for k in 0..=50 {
            v.push(fix(&o, k as i64 * S / 5, 0.0, k as f64 * 0.1, 0));
        }
        let stop = 50 * S / 5;
        for k in 1..10 {
            v.push(fix(&o, stop + k * S / 5, 0.0, 5.0, 0));
        }
        for k in 1..=15 {
            v.push(fix(&o, stop + 2 * S + k * S / 5, k as f64 * 0.1, 5.0, 0));
        }
        for k in 1..=20 {
            v.push(fix(
                &o,
                stop + 6 * S + k * S / 5,
                1.5,
                5.0 - k as f64 * 0.1,
                0,
            ));
        }
        let tr = Track::new(&v, TrackParams::default()).unwrap();
        let h = tr.heading_at(stop + S).unwrap();
        assert_eq!(h.quality, HeadingQuality::Poor);
        assert!(wrap(h.yaw_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-6);
        assert!(h.sigma_rad >= 0.5 * std::f64::consts::FRAC_PI_4);
    }

    #[test]
    fn after_a_turn_the_straight_departure_gives_the_heading() {
        let o = origin();
        let mut v = Vec::new();
        // South down a bed to (0, 0), a U-turn of radius 0.75 m to (1.5, 0), then 0.8 m north
        // into the next bed, stop, and north along it.
        let mut t = 0i64;
        for k in 0..=20 {
            v.push(fix(&o, t, 0.0, 2.0 - k as f64 * 0.1, 0));
            t += S / 5;
        }
        for k in 1..=24 {
            let a = std::f64::consts::PI - k as f64 * std::f64::consts::PI / 24.0;
            v.push(fix(&o, t, 0.75 + 0.75 * a.cos(), -0.75 * a.sin(), 0));
            t += S / 5;
        }
        for k in 1..=8 {
            v.push(fix(&o, t, 1.5, k as f64 * 0.1, 0));
            t += S / 5;
        }
        let stop = t;
        for _ in 0..10 {
            v.push(fix(&o, t, 1.5, 0.8, 0));
            t += S / 5;
        }
        for k in 1..=25 {
            v.push(fix(&o, t, 1.5, 0.8 + k as f64 * 0.1, 0));
            t += S / 5;
        }
        let tr = Track::new(&v, TrackParams::default()).unwrap();
        let h = tr.heading_at(stop + S).unwrap();
        assert_eq!(h.quality, HeadingQuality::Poor);
        assert!(
            wrap(h.yaw_rad - std::f64::consts::FRAC_PI_2).abs() < 0.02,
            "{}°: the arrival through the turn would point elsewhere",
            h.yaw_rad.to_degrees()
        );
    }

    #[test]
    fn no_fix_and_zero_zero_are_dropped() {
        let o = origin();
        let mut v = vec![fix(&o, 0, 0.0, 0.0, STATUS_NO_FIX)];
        let mut z = fix(&o, S, 0.0, 0.0, 0);
        z.latitude = 0.0;
        z.longitude = 0.0;
        v.push(z);
        assert!(Track::new(&v, TrackParams::default()).is_none());
        v.push(fix(&o, 2 * S, 3.0, 4.0, 0));
        let tr = Track::new(&v, TrackParams::default()).unwrap();
        assert_eq!((tr.len(), tr.dropped), (1, 2));
        let h = tr.heading_at(2 * S).unwrap();
        assert_eq!(h.quality, HeadingQuality::Unknown);
        assert!(h.yaw_rad.is_nan());
        // 10 s after the only fix is beyond the extrapolation limit
        assert!(tr.position_at(12 * S).is_none());
        assert!(tr.position_at(3 * S).is_some());
    }

    #[test]
    fn interpolates_between_fixes() {
        let o = origin();
        let v = vec![fix(&o, 0, 0.0, 0.0, 0), fix(&o, 4 * S, 8.0, -4.0, 0)];
        let tr = Track::new(&v, TrackParams::default()).unwrap();
        let p = tr.position_at(S).unwrap();
        let en = o.to_en(p.lat_deg, p.lon_deg);
        assert!(
            (en[0] - 2.0).abs() < 1e-6 && (en[1] + 1.0).abs() < 1e-6,
            "{en:?}"
        );
        let h = tr.heading_at(S).unwrap();
        // both fixes are over 2 m away: each side takes the first beyond the limit
        assert!(wrap(h.yaw_rad - (-0.5f64).atan2(1.0)).abs() < 1e-9);
    }
}
