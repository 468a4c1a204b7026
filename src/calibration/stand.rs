//! The stand model: dry matter per litre of *standing* canopy, for plots (a plot is
//! standing canopy, not a cut, so the cut-based fit does not apply to it as is).
//!
//! # Why the per-removal line does not carry over to a plot
//!
//! The report's line (§4.2) maps the volume a removal frees to the plant's dry matter. In a
//! canopy that touches its neighbours, removing a plant uncovers the neighbours' leaves it
//! overlapped, so the freed volume is the plant's *marginal* volume, less than its share of
//! the canopy: summed over every plant of a plot, marginal volumes fall short of the plot's
//! volume, and the removal line over-predicts a plot (by ~30 % on our simulated fields). Its
//! intercept, applied once per plant, also dominates small early-season plants.
//!
//! # Method
//!
//! A sample's *share* is the volume of the standing canopy over the cell its plants owned on
//! the planting grid, centred on the area the removal left bare ([`cell_in_field`]): its
//! before scan against the plot's bare-soil reference, through the season's estimate (same
//! alignment, segmentation, restriction and canopy density, with the cell as the polygon),
//! or from the sample's own pair where there is no reference ([`crate::canopy::pair_share`]).
//! The cells of neighbouring plants tile the plot, so shares add up to a plot's volume the
//! way the plants' dry matter adds up to the plot's.
//!
//! The model is a ratio through the origin, `DM_i = r·V_i + ε_i` with `Var ε_i = σ²·V_i`
//! (dry matter and its spread both grow with the canopy; no canopy, no dry matter — so
//! nothing is extrapolated from an intercept to the early weeks). Its weighted least-squares
//! estimate is the classical ratio estimator (Cochran, *Sampling Techniques*, §6):
//!
//! ```text
//! r = Σ DM_i / Σ V_i,   σ² = Σ (DM_i − r·V_i)² / V_i / (n − 1),   Var r = σ² / Σ V_i
//! ```
//!
//! A plot of volume `V` is then `r·V` with `Var = σ²·V + V²·Var r` (its plants' own
//! scatter, which sums over the plot, plus the ratio's uncertainty, which does not average
//! out), and the 95 % interval is `± t(0.975, n−1)·√Var`.
//!
//! # Applicability
//!
//! The volume per plant `V / N` outside the range of the training shares (in units of a
//! sample, as in [`super::apply`]) marks a prediction as extrapolated.
//!
//! # Failure modes
//!
//! Fewer than 3 shares, a non-finite or non-positive share, or a non-finite dry weight →
//! [`Error::Calibration`] with the reason; the caller then stores the version without a stand
//! model and says so.

use serde::{Deserialize, Serialize};

use super::apply::Prediction;
use super::model::Role;
use super::ols::{Metrics, metrics};
use super::stats::student_t_quantile;
use crate::pipeline::SegmentParams;
use crate::{Error, Result};

/// Fewest training shares a ratio is fitted on.
pub const MIN_SHARES: usize = 3;

/// The fitted ratio and what its interval needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StandFit {
    /// Shares fitted.
    pub n: usize,
    /// `r`, g of dry matter per litre of standing canopy.
    pub ratio_g_per_l: f64,
    /// Standard error of `r`, g/L.
    pub se_ratio_g_per_l: f64,
    /// `σ²`, g²/L: the residual variance per litre of canopy.
    pub sigma2_g2_per_l: f64,
    /// `Σ V_i`, L.
    pub volume_sum_l: f64,
    /// Smallest training share, L.
    pub share_min_l: f64,
    /// Largest training share, L.
    pub share_max_l: f64,
}

impl StandFit {
    /// The ratio estimator on shares `v` (L) and dry weights `dm` (g).
    ///
    /// # Errors
    /// See the module docs.
    pub fn fit(v: &[f64], dm: &[f64]) -> Result<Self> {
        if v.len() != dm.len() {
            return Err(Error::Calibration(format!(
                "{} shares but {} dry weights",
                v.len(),
                dm.len()
            )));
        }
        if v.len() < MIN_SHARES {
            return Err(Error::Calibration(format!(
                "a stand ratio needs at least {MIN_SHARES} samples with a measured share, got {}",
                v.len()
            )));
        }
        if let Some(x) = v.iter().find(|x| !(x.is_finite() && **x > 0.0)) {
            return Err(Error::Calibration(format!(
                "a canopy share of {x} L cannot be fitted (it must be a positive volume)"
            )));
        }
        if let Some(y) = dm.iter().find(|y| !y.is_finite()) {
            return Err(Error::Calibration(format!(
                "dry weight {y} g is not a number"
            )));
        }
        let sv: f64 = v.iter().sum();
        let sy: f64 = dm.iter().sum();
        let r = sy / sv;
        let n = v.len();
        let sigma2 = v
            .iter()
            .zip(dm)
            .map(|(x, y)| (y - r * x).powi(2) / x)
            .sum::<f64>()
            / (n - 1) as f64;
        Ok(StandFit {
            n,
            ratio_g_per_l: r,
            se_ratio_g_per_l: (sigma2 / sv).sqrt(),
            sigma2_g2_per_l: sigma2,
            volume_sum_l: sv,
            share_min_l: v.iter().copied().fold(f64::INFINITY, f64::min),
            share_max_l: v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        })
    }

    /// `t(0.975, n − 1)`.
    pub fn t_quantile(&self) -> f64 {
        student_t_quantile(0.975, (self.n - 1) as f64)
    }

    /// Dry matter of a canopy of `volume_l` holding `plants` plants (for the extrapolation
    /// flag only), with its 95 % interval, clipped at zero.
    ///
    /// # Errors
    /// [`Error::Calibration`] for a non-finite volume or a plant count that is not positive.
    pub fn predict(&self, volume_l: f64, plants: f64) -> Result<Prediction> {
        if !volume_l.is_finite() {
            return Err(Error::Calibration(format!(
                "volume {volume_l} L is not a number"
            )));
        }
        if !(plants.is_finite() && plants > 0.0) {
            return Err(Error::Calibration(format!(
                "a plot needs a positive plant count, got {plants}"
            )));
        }
        let mean = self.ratio_g_per_l * volume_l;
        let v = volume_l.max(0.0);
        let var = self.sigma2_g2_per_l * v + v * v * self.se_ratio_g_per_l.powi(2);
        let half = self.t_quantile() * var.sqrt();
        let per_plant = volume_l / plants;
        Ok(Prediction {
            dm_g: mean.max(0.0),
            low_g: (mean - half).max(0.0),
            high_g: (mean + half).max(0.0),
            extrapolated: per_plant < self.share_min_l || per_plant > self.share_max_l,
        })
    }
}

/// The area `plants` plants own at `plants_per_m2` (at least one plant), m².
pub fn owned_area_m2(plants: u32, plants_per_m2: f64) -> f64 {
    f64::from(plants.max(1)) / plants_per_m2
}

/// The cell of a cut in the field frame: the planting-grid cell of its plants
/// ([`crate::canopy::plant_cell`], built in the sample's ground frame where y runs along the
/// row), carried to the field by the rigid map that took the footprint's ground ring to its
/// field ring, and clipped to the plot polygon (left unclipped when the plot is concave).
/// Both the stand model's reference share and the season's sampled-area mask use it, so the
/// area a harvest takes out of a plot is the area its dry matter was related to, and the
/// pair share measures the same cell in the ground frame. `None` when the rings are
/// degenerate or do not correspond, or the cell lies outside the plot.
pub fn cell_in_field(
    ring_ground: &[[f64; 2]],
    ring_field: &[[f64; 2]],
    plants: u32,
    spacing: &crate::canopy::PlantSpacing,
    plot_polygon: &[[f64; 2]],
) -> Option<Vec<[f64; 2]>> {
    use crate::geo::polygon;
    let cell = crate::canopy::plant_cell(ring_ground, plants, spacing)?;
    let to_field = rigid_map(ring_ground, ring_field)?;
    let cell: Vec<[f64; 2]> = cell.into_iter().map(to_field).collect();
    match polygon::clip_to_convex(&cell, plot_polygon) {
        Some(c) if c.is_empty() => None,
        Some(c) => Some(c),
        None => Some(cell),
    }
}

/// The rotation and translation that map the points `from` onto their counterparts `to`
/// (least squares, Kabsch in 2-D; the rings are one ring under a rigid map, so the fit is
/// exact up to rounding). `None` when the lengths differ or the points do not span a
/// direction.
fn rigid_map(from: &[[f64; 2]], to: &[[f64; 2]]) -> Option<impl Fn([f64; 2]) -> [f64; 2]> {
    if from.len() != to.len() || from.len() < 2 {
        return None;
    }
    let n = from.len() as f64;
    let mean = |r: &[[f64; 2]]| {
        let s = r.iter().fold([0.0, 0.0], |a, p| [a[0] + p[0], a[1] + p[1]]);
        [s[0] / n, s[1] / n]
    };
    let (cf, ct) = (mean(from), mean(to));
    let (mut dot, mut cross) = (0.0, 0.0);
    for (a, b) in from.iter().zip(to) {
        let (ax, ay, bx, by) = (a[0] - cf[0], a[1] - cf[1], b[0] - ct[0], b[1] - ct[1]);
        dot += ax * bx + ay * by;
        cross += ax * by - ay * bx;
    }
    let norm = dot.hypot(cross);
    if norm.is_nan() || norm <= 1e-12 {
        return None;
    }
    let (sin, cos) = cross.atan2(dot).sin_cos();
    Some(move |p: [f64; 2]| {
        let (x, y) = (p[0] - cf[0], p[1] - cf[1]);
        [ct[0] + cos * x - sin * y, ct[1] + sin * x + cos * y]
    })
}

/// One sample's share, as stored with the version.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StandSample {
    /// The sample.
    pub sample_id: String,
    /// Train or test (excluded samples are listed by the version).
    pub role: Role,
    /// Its dry weight, g.
    pub dry_g: f64,
    /// Standing canopy over its footprint, L (`None` when it could not be measured).
    pub share_l: Option<f64>,
    /// Why not (empty when measured).
    pub note: String,
    /// The ratio's prediction of its dry weight, g.
    pub predicted_g: Option<f64>,
    /// How `share_l` was measured (`None` when it was not, and in versions made before
    /// samples could be measured from their own pair).
    #[serde(default)]
    pub method: Option<ShareMethod>,
    /// The share against the plot's bare-soil reference, L, when there is one.
    #[serde(default)]
    pub reference_share_l: Option<f64>,
    /// The share from the sample's own before/after pair ([`crate::canopy`]), L.
    #[serde(default)]
    pub pair_share_l: Option<f64>,
    /// The plants count the share's cell was sized for (0 in older versions).
    #[serde(default)]
    pub plants: u32,
    /// Whether that count was inferred from the footprint (the sheet gave none).
    #[serde(default)]
    pub plants_inferred: bool,
    /// Whether the share was left out of the ratio's fit as too far off it ([`screen`]).
    #[serde(default)]
    pub screened: bool,
}

/// How far off the ratio, in robust σ, a training share must be to be left out of the fit.
/// 6 σ: with the 5–10 training shares of a season the MAD itself is uncertain by a third or
/// more, and a sound share of a simulated season reached 4.1 σ; senesced canopies holding
/// their dry matter in brown leaves lie beyond 10 σ.
pub const SCREEN_SIGMAS: f64 = 6.0;

/// Which of the shares `v` (L) with dry weights `dm` (g) lie far off the ratio: the
/// standardised residuals `(dm − r₀·v) / √v` of the model's variance (∝ V) about the median
/// ratio `r₀`, against 1.4826 × their MAD. `Some(z)` (z in robust σ) beyond
/// [`SCREEN_SIGMAS`]; never more than leaves [`MIN_SHARES`] in, nor with fewer than 5 shares
/// (too few to tell an outlier).
pub fn screen(v: &[f64], dm: &[f64]) -> Vec<Option<f64>> {
    let n = v.len();
    let mut out = vec![None; n];
    if n < 5 || dm.len() != n || v.iter().any(|x| !(x.is_finite() && *x > 0.0)) {
        return out;
    }
    let median = |x: Vec<f64>| crate::stats::median(&x);
    let r0 = median(v.iter().zip(dm).map(|(a, b)| b / a).collect());
    let e: Vec<f64> = v
        .iter()
        .zip(dm)
        .map(|(a, b)| (b - r0 * a) / a.sqrt())
        .collect();
    let me = median(e.clone());
    let s = 1.482_602_218_505_602 * median(e.iter().map(|x| (x - me).abs()).collect());
    if s.is_nan() || s <= 0.0 {
        return out;
    }
    let mut far: Vec<(usize, f64)> = e
        .iter()
        .enumerate()
        .map(|(i, x)| (i, (x - me).abs() / s))
        .filter(|(_, z)| *z > SCREEN_SIGMAS)
        .collect();
    far.sort_by(|a, b| b.1.total_cmp(&a.1));
    for (i, z) in far.into_iter().take(n.saturating_sub(MIN_SHARES)) {
        out[i] = Some(z);
    }
    out
}

/// Which measurement gives a sample its canopy share.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ShareSource {
    /// The plot's bare-soil reference where there is one, the sample's own pair otherwise.
    #[default]
    Auto,
    /// Always the sample's own pair (as on sampling plots without a reference).
    Pair,
    /// Only the reference (samples without one get no share).
    Reference,
}

/// The stand model's parameters (`[stand]` in `haulm calibrate --params`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StandParams {
    /// Which measurement gives a share. Default `auto`: the reference where there is one
    /// (the measurement plots get), the pair otherwise.
    pub share: ShareSource,
    /// The plant spacing: the cell a cut's plants owned, and their count when the sheet has
    /// none. Default (`None`) the field's, stored with it (`haulm plots import
    /// --in-row-spacing/--row-spacing`; the report's 0.33 m × 0.75 m, §2, unless set); a
    /// version records the spacing it used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spacing: Option<crate::canopy::PlantSpacing>,
}

impl StandParams {
    /// The spacing in use: the given one, else `field`'s.
    pub fn spacing_or(&self, field: crate::canopy::PlantSpacing) -> crate::canopy::PlantSpacing {
        self.spacing.unwrap_or(field)
    }

    /// The spacing in use, the report's when none is recorded (versions from before the
    /// field stored one used it).
    pub fn spacing_or_default(&self) -> crate::canopy::PlantSpacing {
        self.spacing.unwrap_or_default()
    }
}

/// How a sample's canopy share was measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ShareMethod {
    /// The before scan against the plot's bare-soil reference, over the cut plants' cell,
    /// through the season's estimate.
    Reference,
    /// The sample's own before/after pair: the canopy height over the soil the cut exposed,
    /// times the cell's canopy cover and area ([`crate::canopy::pair_share`]).
    Pair,
}

impl ShareMethod {
    /// The word used on the terminal and in reports.
    pub fn as_str(self) -> &'static str {
        match self {
            ShareMethod::Reference => "against the plot's bare-soil reference",
            ShareMethod::Pair => "from its own before/after pair",
        }
    }
}

/// How a share's and a plot's canopy density is measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Density {
    /// Σ δ²·Δz per observed area: carries the share of the 3 mm grid the frame fills, which
    /// depends on the view (how versions were made before [`Density::PerLinkedColumn`]).
    #[default]
    SumPerArea,
    /// Mean Δz per linked column in each 5 cm cell, times the cell's area (the estimate's
    /// step 4): the same for a plot seen obliquely as for a plant under the camera.
    PerLinkedColumn,
}

/// How this haulm measures canopy density.
pub const DENSITY: Density = Density::PerLinkedColumn;

/// The stand model of a calibration version, or why there is none.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StandCalibration {
    /// The ratio (`None` when fewer than [`MIN_SHARES`] training shares were measured).
    pub fit: Option<StandFit>,
    /// Why there is no fit.
    pub reason: Option<String>,
    /// The segmentation shares were measured with, and plots must be measured with.
    pub segment: SegmentParams,
    /// How the shares were measured (the defaults in versions made before there was a choice).
    #[serde(default)]
    pub params: StandParams,
    /// How canopy density was measured for the shares, and so how plots must be measured for
    /// the ratio to apply (versions made before this field: [`Density::SumPerArea`]).
    #[serde(default)]
    pub density: Density,
    /// Every sample's share, in the version's sample order.
    pub samples: Vec<StandSample>,
    /// Fit on the training shares.
    pub train: Metrics,
    /// Prediction of the test shares.
    pub test: Metrics,
}

impl StandCalibration {
    /// Fit the ratio on the training shares of `samples` and evaluate it on both roles.
    pub fn new(segment: SegmentParams, params: StandParams, mut samples: Vec<StandSample>) -> Self {
        // Training shares far off the ratio are screened out of the fit (and say so).
        let train: Vec<usize> = (0..samples.len())
            .filter(|&i| samples[i].role == Role::Train && samples[i].share_l.is_some())
            .collect();
        let tv: Vec<f64> = train.iter().filter_map(|&i| samples[i].share_l).collect();
        let tdm: Vec<f64> = train.iter().map(|&i| samples[i].dry_g).collect();
        for (k, far) in screen(&tv, &tdm).into_iter().enumerate() {
            if let Some(z) = far {
                let x = &mut samples[train[k]];
                x.screened = true;
                x.note = format!(
                    "left out of the ratio: its dry matter is {z:.1} robust σ from what its \
                     canopy holds at the other samples' ratio (the plants miscounted, the \
                     cell's canopy unlike the cut plants', or a bad pair)"
                );
            }
        }
        let (v, dm): (Vec<f64>, Vec<f64>) = samples
            .iter()
            .filter(|s| s.role == Role::Train && !s.screened)
            .filter_map(|s| s.share_l.map(|v| (v, s.dry_g)))
            .unzip();
        let fit = StandFit::fit(&v, &dm);
        let (fit, reason) = match fit {
            Ok(f) => (Some(f), None),
            Err(e) => (None, Some(e.to_string())),
        };
        let empty = Metrics {
            n: 0,
            r2: None,
            rmse_g: None,
        };
        let (mut train, mut test) = (empty, empty);
        if let Some(f) = &fit {
            for s in &mut samples {
                s.predicted_g = s.share_l.map(|v| f.ratio_g_per_l * v);
            }
            let eval = |role: Role| {
                let (p, o): (Vec<f64>, Vec<f64>) = samples
                    .iter()
                    .filter(|s| s.role == role)
                    .filter_map(|s| s.predicted_g.map(|p| (p, s.dry_g)))
                    .unzip();
                metrics(&p, &o)
            };
            train = eval(Role::Train);
            test = eval(Role::Test);
        }
        StandCalibration {
            fit,
            reason,
            segment,
            params,
            density: DENSITY,
            samples,
            train,
            test,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ratio_and_its_variance_match_a_hand_computation() {
        let v = [10.0, 20.0, 40.0];
        let dm = [16.0, 30.0, 62.0];
        let f = StandFit::fit(&v, &dm).unwrap();
        let r = 108.0 / 70.0;
        assert!((f.ratio_g_per_l - r).abs() < 1e-12);
        let s2 = ((16.0 - 10.0 * r).powi(2) / 10.0
            + (30.0 - 20.0 * r).powi(2) / 20.0
            + (62.0 - 40.0 * r).powi(2) / 40.0)
            / 2.0;
        assert!((f.sigma2_g2_per_l - s2).abs() < 1e-12);
        assert!((f.se_ratio_g_per_l - (s2 / 70.0).sqrt()).abs() < 1e-12);
        assert_eq!((f.share_min_l, f.share_max_l), (10.0, 40.0));
        // t(0.975, 2) = 4.302653.
        assert!((f.t_quantile() - 4.302_652_729_911).abs() < 1e-6);
    }

    #[test]
    fn a_plot_is_the_ratio_times_its_volume_and_zero_canopy_is_zero() {
        let f = StandFit::fit(&[10.0, 20.0, 40.0], &[16.0, 30.0, 62.0]).unwrap();
        let p = f.predict(300.0, 12.0).unwrap();
        assert!((p.dm_g - 300.0 * f.ratio_g_per_l).abs() < 1e-9);
        let var = f.sigma2_g2_per_l * 300.0 + 300.0f64.powi(2) * f.se_ratio_g_per_l.powi(2);
        assert!((p.high_g - p.dm_g - f.t_quantile() * var.sqrt()).abs() < 1e-9);
        assert!(!p.extrapolated); // 25 L per plant, within [10, 40]
        assert!(f.predict(300.0, 6.0).unwrap().extrapolated); // 50 L per plant
        let z = f.predict(0.0, 6.0).unwrap();
        assert_eq!((z.dm_g, z.low_g, z.high_g), (0.0, 0.0, 0.0));
        // A slightly negative volume (noise over a bare plot) is clipped, never negative.
        assert_eq!(f.predict(-1.0, 6.0).unwrap().dm_g, 0.0);
        assert!(f.predict(f64::NAN, 6.0).is_err());
        assert!(f.predict(10.0, 0.0).is_err());
    }

    #[test]
    fn the_interval_covers_simulated_plots_at_its_nominal_rate() {
        // Plants with DM = 1.6·V + noise of variance 4·V: the plot interval must cover the
        // plot's true DM about 95 % of the time (the ratio refitted on 8 new samples each
        // time, the plot's own plants drawn fresh).
        let mut seed = 0x9e37_79b9_7f4a_7c15_u64;
        let mut unit = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut gauss = || {
            let (u, v) = (unit().max(1e-300), unit());
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        };
        let (mut covered, trials) = (0, 2000);
        for _ in 0..trials {
            let mut vs = Vec::new();
            let mut dms = Vec::new();
            for k in 0..8 {
                let v = 20.0 + 5.0 * k as f64;
                vs.push(v);
                dms.push(1.6 * v + 2.0 * v.sqrt() * gauss());
            }
            let f = StandFit::fit(&vs, &dms).unwrap();
            let plot: Vec<f64> = (0..12).map(|k| 25.0 + 2.0 * k as f64).collect();
            let v: f64 = plot.iter().sum();
            let truth: f64 = plot
                .iter()
                .map(|x| 1.6 * x + 2.0 * x.sqrt() * gauss())
                .sum();
            let p = f.predict(v, 12.0).unwrap();
            covered += usize::from(p.low_g <= truth && truth <= p.high_g);
        }
        let rate = covered as f64 / trials as f64;
        assert!((0.93..=0.975).contains(&rate), "coverage {rate}");
    }

    #[test]
    fn a_cut_cell_is_the_planting_grid_cell_round_the_footprint_in_the_field() {
        use crate::canopy::PlantSpacing;
        use crate::geo::polygon::{area, centroid, tests::square as sq};
        let spacing = PlantSpacing::default();
        let plot = sq(-5.0, -5.0, 10.0);
        // A footprint of two plants in the ground frame (y along the row), and the same ring
        // in the field after the sample's pose: driving the rows at 30° from east from (2, 1).
        let fp = vec![
            [-0.15, -0.25],
            [0.2, -0.25],
            [0.2, 0.3],
            [-0.15, 0.3],
            [-0.15, -0.25],
        ];
        let pose = crate::geo::GroundPose {
            east_m: 2.0,
            north_m: 1.0,
            yaw_rad: 30f64.to_radians(),
        };
        let to_field = |p: [f64; 2]| pose.to_en(p[0], p[1]);
        let fp_field: Vec<[f64; 2]> = fp.iter().copied().map(to_field).collect();
        let cell = cell_in_field(&fp, &fp_field, 2, &spacing, &plot).unwrap();
        // 2 × 0.33 m along the row by 0.75 m across it, centred on the footprint.
        assert!((area(&cell) - 2.0 * 0.33 * 0.75).abs() < 1e-9);
        let (c, want) = (centroid(&cell), to_field([0.025, 0.025]));
        assert!((c[0] - want[0]).abs() < 1e-9 && (c[1] - want[1]).abs() < 1e-9);
        // Its long side runs along the row: the sample's heading in the field.
        let (a, b) = (cell[1], cell[2]);
        let along = (b[1] - a[1]).atan2(b[0] - a[0]);
        assert!((along - pose.yaw_rad).abs() < 1e-9, "{along}");
        assert!(((b[0] - a[0]).hypot(b[1] - a[1]) - 0.66).abs() < 1e-9);
        // At the plot's corner the cell is clipped.
        let at = |x: f64, y: f64| sq(x - 0.1, y - 0.1, 0.2);
        let corner = at(-5.0, -5.0);
        let c = cell_in_field(&corner, &corner, 1, &spacing, &plot).unwrap();
        assert!((area(&c) - 0.25 * 0.33 * 0.75).abs() < 1e-9);
        let far = at(20.0, 20.0);
        assert!(cell_in_field(&far, &far, 1, &spacing, &plot).is_none());
        assert!(cell_in_field(&fp[..2], &fp_field[..2], 1, &spacing, &plot).is_none());
        // Rings that are not one ring under a rigid map of the same length: refused.
        assert!(cell_in_field(&fp, &fp_field[..4], 1, &spacing, &plot).is_none());
    }

    #[test]
    fn a_share_far_off_the_ratio_is_screened_out_of_the_fit() {
        // Eight shares on DM = 1.4·V with a few per cent of scatter, and a bad pair: 9 L of
        // canopy holding 134 g.
        let v = [180.0, 97.0, 109.0, 98.0, 193.0, 102.0, 207.0, 99.0, 9.0];
        let dm = [
            238.0, 136.0, 160.0, 134.0, 261.0, 150.0, 290.0, 141.0, 134.0,
        ];
        let z = screen(&v, &dm);
        assert!(z[..8].iter().all(Option::is_none), "{z:?}");
        assert!(z[8].is_some_and(|z| z > 10.0), "{z:?}");
        // Too few to tell an outlier: nothing screened.
        assert!(screen(&v[5..], &dm[5..]).iter().all(Option::is_none));
        let samples: Vec<StandSample> = v
            .iter()
            .zip(&dm)
            .enumerate()
            .map(|(i, (&v, &dm))| StandSample {
                sample_id: format!("S{i}"),
                role: Role::Train,
                dry_g: dm,
                share_l: Some(v),
                note: String::new(),
                predicted_g: None,
                method: Some(ShareMethod::Pair),
                reference_share_l: None,
                pair_share_l: Some(v),
                plants: 1,
                plants_inferred: false,
                screened: false,
            })
            .collect();
        let c = StandCalibration::new(SegmentParams::default(), StandParams::default(), samples);
        let f = c.fit.unwrap();
        assert_eq!(f.n, 8);
        let r: f64 = dm[..8].iter().sum::<f64>() / v[..8].iter().sum::<f64>();
        assert!((f.ratio_g_per_l - r).abs() < 1e-12);
        assert!(c.samples[8].screened && c.samples[8].note.contains("left out of the ratio"));
    }

    #[test]
    fn too_few_or_bad_shares_are_refused_with_the_reason() {
        let e = StandFit::fit(&[1.0, 2.0], &[1.0, 2.0])
            .unwrap_err()
            .to_string();
        assert!(e.contains("at least 3"), "{e}");
        let e = StandFit::fit(&[1.0, 0.0, 2.0], &[1.0, 1.0, 2.0])
            .unwrap_err()
            .to_string();
        assert!(e.contains("positive volume"), "{e}");
        assert!(StandFit::fit(&[1.0, 2.0, 3.0], &[1.0, f64::NAN, 2.0]).is_err());
    }

    #[test]
    fn calibration_fits_on_train_and_tests_on_test() {
        let s = |id: &str, role, dry_g, share_l: Option<f64>| StandSample {
            method: None,
            reference_share_l: None,
            pair_share_l: None,
            plants: 1,
            plants_inferred: false,
            screened: false,
            sample_id: id.into(),
            role,
            dry_g,
            share_l,
            note: String::new(),
            predicted_g: None,
        };
        let c = StandCalibration::new(
            SegmentParams::default(),
            StandParams::default(),
            vec![
                s("a", Role::Train, 30.0, Some(20.0)),
                s("b", Role::Train, 61.0, Some(40.0)),
                s("c", Role::Train, 44.0, Some(30.0)),
                s("d", Role::Train, 50.0, None),
                s("e", Role::Test, 100.0, Some(60.0)),
            ],
        );
        let f = c.fit.as_ref().unwrap();
        assert_eq!(f.n, 3);
        assert!((f.ratio_g_per_l - 135.0 / 90.0).abs() < 1e-12);
        assert_eq!((c.train.n, c.test.n), (3, 1));
        assert!((c.test.rmse_g.unwrap() - 10.0).abs() < 1e-9); // 1.5·60 = 90 vs 100
        assert_eq!(c.samples[3].predicted_g, None);
        let none = StandCalibration::new(
            SegmentParams::default(),
            StandParams::default(),
            vec![s("a", Role::Train, 30.0, Some(20.0))],
        );
        assert!(none.fit.is_none() && none.reason.unwrap().contains("at least 3"));
    }
}
