//! GNSS fixes along a track: white RTK-like noise or a Gauss–Markov process.

use super::config::{GnssModel, GnssNoise};
use super::drive::Track;
use crate::bag::write::Fix;
use crate::geo::LocalFrame;
use crate::sim::field::FieldLayout;
use crate::sim::rng::Rng;

/// GNSS fix interval, s (10 Hz).
const FIX_DT_S: f64 = 0.1;

/// A first-order Gauss–Markov series of `n` values `dt` apart: stationary σ `sigma`,
/// correlation time `tau` (autocorrelation `exp(−lag/τ)`), started in its stationary
/// distribution.
pub fn gauss_markov(rng: &mut Rng, n: usize, dt: f64, sigma: f64, tau: f64) -> Vec<f64> {
    let phi = (-dt / tau.max(1e-9)).exp();
    let q = (1.0 - phi * phi).sqrt() * sigma;
    let mut x = rng.gauss(0.0, sigma);
    (0..n)
        .map(|_| {
            let out = x;
            x = phi * x + q * rng.normal();
            out
        })
        .collect()
}

/// GNSS fixes along a track, 10 Hz, with the noise of `gnss`, the antenna on a camera
/// `camera_h` above the mean soil.
pub(super) fn fixes(
    track: &Track,
    layout: &FieldLayout,
    origin: &LocalFrame,
    t0_ns: i64,
    gnss: &GnssNoise,
    camera_h: f64,
    rng: &mut Rng,
) -> Vec<(i64, Fix)> {
    let n = (track.end_time() / FIX_DT_S).floor() as usize + 1;
    let stamp = |i: usize| t0_ns + ((i as f64 * FIX_DT_S) * 1e9).round() as i64;
    let fix = |t: f64, de: f64, dn: f64, du: f64, status: i8, sigma: f64| {
        let (x, y) = track.at(t);
        let en = layout.field_to_en(x, y);
        let (lat, lon, alt) = origin.to_wgs84(en[0] + de, en[1] + dn, camera_h + du);
        let s2 = sigma * sigma;
        Fix {
            lat_deg: lat,
            lon_deg: lon,
            alt_m: alt,
            status,
            covariance: [s2, 0.0, 0.0, 0.0, s2, 0.0, 0.0, 0.0, 4.0 * s2],
            covariance_type: 2,
        }
    };
    if gnss.model == GnssModel::GaussMarkov {
        let (sg, tau) = (gnss.sigma_m, gnss.tau_s);
        let e = gauss_markov(rng, n, FIX_DT_S, sg, tau);
        let nn = gauss_markov(rng, n, FIX_DT_S, sg, tau);
        let u = gauss_markov(rng, n, FIX_DT_S, 2.0 * sg, tau);
        return (0..n)
            .map(|i| {
                let t = i as f64 * FIX_DT_S;
                (stamp(i), fix(t, e[i], nn[i], u[i], 2, sg))
            })
            .collect();
    }
    let mut status = 2i8;
    (0..n)
        .map(|i| {
            let t = i as f64 * FIX_DT_S;
            // Status changes at most once a second: RTK fixed (2), sometimes plain (0).
            if i % 10 == 0 {
                status = if rng.unit() < 0.9 { 2 } else { 0 };
            }
            let sigma = if status == 2 { 0.012 } else { 0.025 };
            let de = rng.gauss(0.0, sigma);
            let dn = rng.gauss(0.0, sigma);
            let du = rng.gauss(0.0, 2.0 * sigma);
            (stamp(i), fix(t, de, dn, du, status, sigma))
        })
        .collect()
}
