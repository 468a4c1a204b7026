//! The hyper-parameter search of report section 4.1 (figure 9).
//!
//! # Method
//!
//! A candidate is (ΔExGR_th, C_th, volume method, small clusters in or out). The grid is the
//! report's: five ΔExGR_th from −0.2 to 0.2, C_th = 10^(k/5) for k = 0…16 (1 … 1585), both
//! volume methods, with and without small clusters — 340 candidates.
//!
//! The search runs in two steps so that nothing expensive is repeated:
//!
//! 1. [`measure`] asks a volume source for the removed volume of every sample under every
//!    segmentation. The source is called once per (sample, ΔExGR_th) with every (C_th, small
//!    clusters) selection at once, because thresholding and clustering depend on ΔExGR_th
//!    alone; only the cluster selection changes with C_th. The source works on change clouds
//!    the caller computed once per sample (clouds, ground, ICP, resample, subtract). Calls run
//!    in parallel with rayon; results are collected in input order, so the table — and every
//!    score computed from it — is identical from run to run.
//! 2. [`score_candidates`] fits the line on the training samples of each candidate and scores
//!    it by its closed-form leave-one-out RMSE ([`super::loocv`]).
//!
//! [`best`] picks the lowest LOOCV RMSE among candidates whose line rises (slope > 0: more
//! removed volume must mean more dry matter; a falling line is an artefact of a segmentation
//! that lost the plant) and whose volume method may be chosen (sum of columns by default,
//! as the report's §4.2 model; see [`SearchParams::choose_from`]). Ties keep the earlier
//! candidate in grid order.
//!
//! # Units
//!
//! Volumes in litres, dry matter in grams, RMSE in grams.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::loocv::{self, Loocv};
use super::ols::LinearFit;

/// How a segmented change cloud is turned into a volume (report §3.4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VolumeMethod {
    /// Σ δ²·Δz over the segmented points.
    SumOfColumns,
    /// Convex hull of the segmented points and their zero-height copies.
    ConvexHull,
}

impl VolumeMethod {
    /// The name used in JSON, SQL and on the terminal.
    pub fn as_str(self) -> &'static str {
        match self {
            VolumeMethod::SumOfColumns => "sum_of_columns",
            VolumeMethod::ConvexHull => "convex_hull",
        }
    }

    /// Parse [`Self::as_str`].
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "sum_of_columns" => Some(VolumeMethod::SumOfColumns),
            "convex_hull" => Some(VolumeMethod::ConvexHull),
            _ => None,
        }
    }
}

/// Which clusters of a thresholded change cloud form the plant (report §3.3).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Selection {
    /// C_th: clusters with more points than this are "large", points.
    pub c_th: f64,
    /// Whether small clusters whose centroid lies inside the hull of the large ones are added.
    pub small_clusters: bool,
}

/// One point of the search grid.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    /// ΔExGR_th (§3.3): change points with a smaller ΔExGR are dropped.
    pub exgr_th: f64,
    /// C_th (§3.3), points.
    pub c_th: f64,
    /// Volume method (§3.4).
    pub volume_method: VolumeMethod,
    /// Small clusters inside the large clusters' hull included (§3.3).
    pub small_clusters: bool,
}

/// The volumes of one sample under one segmentation, litres.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct SampleVolumes {
    /// Sum-of-columns volume, L.
    pub sum_of_columns_l: f64,
    /// Convex-hull volume, L.
    pub convex_hull_l: f64,
}

impl SampleVolumes {
    /// The volume by `method`.
    pub fn get(&self, method: VolumeMethod) -> f64 {
        match method {
            VolumeMethod::SumOfColumns => self.sum_of_columns_l,
            VolumeMethod::ConvexHull => self.convex_hull_l,
        }
    }
}

/// The farthest ΔExGR_th a widened grid reaches. ExGR = 3g − 2.4r − b on chromaticities
/// (Eq. 4–6) lies in [−2.4, 3], but a plant over soil changes it by well under 1; beyond
/// ±0.6 a threshold drops most of any canopy (green leaves have ExGR ≈ 0.1–0.5), so a
/// search that still runs to the edge there is refused, not widened.
pub const EXGR_TH_LIMIT: f64 = 0.6;

/// The largest C_th a widened grid reaches. A large cluster must be the cut plant; at δ = 3
/// mm, 10⁴ columns are 0.09 m² of canopy surface, about a single plant's footprint at the
/// sampling dates, so a threshold beyond it would drop whole plants.
pub const C_TH_LIMIT: f64 = 10_000.0;

/// `values` with one more value beyond the end `at` lies on, from `step(lo, hi, at)` (the
/// two outermost values at that end, in ascending order), or `None` when `at` is not an end,
/// the axis has a single value, or `step` refuses.
fn widen_axis(
    values: &[f64],
    at: f64,
    step: impl Fn(f64, f64, f64) -> Option<f64>,
) -> Option<Vec<f64>> {
    if values.len() < 2 {
        return None;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let next = if at == v[n - 1] {
        step(v[n - 2], v[n - 1], at)?
    } else if at == v[0] {
        step(v[0], v[1], at)?
    } else {
        return None;
    };
    if next.is_nan() || v.contains(&next) {
        return None;
    }
    v.push(next);
    v.sort_by(f64::total_cmp);
    Some(v)
}

/// The search grid (report §4.1, figure 9).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SearchParams {
    /// ΔExGR_th values (§4.1: "five different values"; figure 9 spans −0.2 … 0.2, the text
    /// names −0.1, 0.1 and 0.2). Default: −0.2, −0.1, 0, 0.1, 0.2.
    pub exgr_th: Vec<f64>,
    /// C_th values (§4.1: "logarithmic spaced values … ranging from 1 to 1585").
    /// Default: 10^(k/5), k = 0…16: 17 log-spaced values over the report's range (its
    /// optimum 282 lies between 10^(12/5) ≈ 251 and 10^(13/5) ≈ 398).
    pub c_th: Vec<f64>,
    /// Volume methods compared (§3.4, figure 9a/9b). Default: both.
    pub volume_methods: Vec<VolumeMethod>,
    /// Small clusters left out / included (§3.4). Default: both.
    pub small_clusters: Vec<bool>,
    /// Volume methods the chosen model may use. Default: sum of columns only — the report
    /// scores both (figure 9) but fits its model on sum of columns (§4.2) because the convex
    /// hull is "very sensitive to outliers" and overestimates concave plants (§4.1). Its
    /// LOOCV score on one date does not reveal that fragility (on the simulator it wins LOOCV on the training date and fails the test date), so the
    /// hull candidates are scored and reported, and chosen only if listed here.
    pub choose_from: Vec<VolumeMethod>,
}

impl Default for SearchParams {
    fn default() -> Self {
        SearchParams {
            exgr_th: vec![-0.2, -0.1, 0.0, 0.1, 0.2],
            c_th: (0..=16).map(|k| 10f64.powf(k as f64 / 5.0)).collect(),
            volume_methods: vec![VolumeMethod::SumOfColumns, VolumeMethod::ConvexHull],
            small_clusters: vec![false, true],
            choose_from: vec![VolumeMethod::SumOfColumns],
        }
    }
}

impl SearchParams {
    /// The (C_th, small clusters) selections tried for every ΔExGR_th, in grid order.
    pub fn selections(&self) -> Vec<Selection> {
        let mut out = Vec::with_capacity(self.c_th.len() * self.small_clusters.len());
        for &c_th in &self.c_th {
            for &small_clusters in &self.small_clusters {
                out.push(Selection {
                    c_th,
                    small_clusters,
                });
            }
        }
        out
    }

    /// Every candidate, in grid order: ΔExGR_th, then C_th, then small clusters, then method.
    pub fn candidates(&self) -> Vec<Candidate> {
        let mut out = Vec::new();
        for &exgr_th in &self.exgr_th {
            for sel in self.selections() {
                for &volume_method in &self.volume_methods {
                    out.push(Candidate {
                        exgr_th,
                        c_th: sel.c_th,
                        volume_method,
                        small_clusters: sel.small_clusters,
                    });
                }
            }
        }
        out
    }

    /// Where `c` lies on the grid's edge, in words (empty when inside on every axis that has
    /// more than one value). C_th at its smallest value is not an edge when that value is ≤ 1:
    /// clusters of one point are the smallest there are.
    pub fn edges(&self, c: &Candidate) -> Vec<String> {
        let mut out = Vec::new();
        let span = |v: &[f64]| {
            v.iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &x| {
                    (lo.min(x), hi.max(x))
                })
        };
        let (lo, hi) = span(&self.exgr_th);
        if self.exgr_th.len() > 1 && (c.exgr_th == lo || c.exgr_th == hi) {
            out.push(format!(
                "ΔExGR_th = {} is the grid's {} value ({lo} … {hi})",
                c.exgr_th,
                if c.exgr_th == lo {
                    "smallest"
                } else {
                    "largest"
                }
            ));
        }
        let (lo, hi) = span(&self.c_th);
        if self.c_th.len() > 1 && (c.c_th == hi || (c.c_th == lo && lo > 1.0)) {
            out.push(format!(
                "C_th = {:.0} is the grid's {} value ({lo:.0} … {hi:.0})",
                c.c_th,
                if c.c_th == lo { "smallest" } else { "largest" }
            ));
        }
        out
    }

    /// The grid widened by one step beyond each edge `c` lies on, or `None` when `c` is
    /// inside on every axis or no edge can be widened within its limit. ΔExGR_th steps by
    /// the spacing of its two outermost values there, up to [`EXGR_TH_LIMIT`]; C_th by their
    /// ratio (the grid is log-spaced), up to [`C_TH_LIMIT`] and down to 1.
    pub fn widened(&self, c: &Candidate) -> Option<SearchParams> {
        let exgr = widen_axis(&self.exgr_th, c.exgr_th, |lo, hi, out| {
            let next = out + (out - if out == hi { lo } else { hi });
            // Rounded to the grid's own precision (0.1 + 0.1 + 0.1 is not 0.3).
            let next = (next * 1e9).round() / 1e9;
            (next.abs() <= EXGR_TH_LIMIT).then_some(next)
        });
        let c_th = widen_axis(&self.c_th, c.c_th, |lo, hi, out| {
            let inner = if out == hi { lo } else { hi };
            let next = out * (out / inner);
            if out == hi {
                (next <= C_TH_LIMIT).then_some(next)
            } else {
                // Below 1 a threshold keeps every cluster, as 1 does.
                (out > 1.0).then_some(next.max(1.0))
            }
        });
        if exgr.is_none() && c_th.is_none() {
            return None;
        }
        Some(SearchParams {
            exgr_th: exgr.unwrap_or_else(|| self.exgr_th.clone()),
            c_th: c_th.unwrap_or_else(|| self.c_th.clone()),
            ..self.clone()
        })
    }

    /// Rejects an empty or non-finite grid.
    ///
    /// # Errors
    /// [`crate::Error::Calibration`] naming the field.
    pub fn validate(&self) -> crate::Result<()> {
        let bad = |what: &str| Err(crate::Error::Calibration(format!("search grid: {what}")));
        if self.exgr_th.is_empty() || self.exgr_th.iter().any(|v| !v.is_finite()) {
            return bad("exgr_th must hold finite values");
        }
        if self.c_th.is_empty() || self.c_th.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
            return bad("c_th must hold finite values ≥ 0");
        }
        if self.volume_methods.is_empty() || self.small_clusters.is_empty() {
            return bad("volume_methods and small_clusters must not be empty");
        }
        if !self
            .choose_from
            .iter()
            .any(|m| self.volume_methods.contains(m))
        {
            return bad("choose_from must name a method of volume_methods");
        }
        Ok(())
    }
}

/// Volumes of every sample under every segmentation of a grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VolumeTable {
    /// The ΔExGR_th values, in grid order.
    pub exgr_th: Vec<f64>,
    /// The selections, in grid order.
    pub selections: Vec<Selection>,
    /// Number of samples.
    pub n_samples: usize,
    /// `[exgr index][selection index][sample]`, flattened.
    pub volumes: Vec<SampleVolumes>,
}

impl VolumeTable {
    /// This table and `other` (same selections and samples, other ΔExGR_th values) as one,
    /// its ΔExGR_th in the order of `order` (every value must be in one of the two).
    ///
    /// # Errors
    /// [`crate::Error::Calibration`] when the tables do not fit together.
    pub fn joined(&self, other: &VolumeTable, order: &[f64]) -> crate::Result<VolumeTable> {
        if self.selections != other.selections || self.n_samples != other.n_samples {
            return Err(crate::Error::Calibration(
                "volume tables of different selections or samples cannot be joined".into(),
            ));
        }
        let (ns, n) = (self.selections.len(), self.n_samples);
        let mut volumes = Vec::with_capacity(order.len() * ns * n);
        for e in order {
            let (t, k) = match self.exgr_th.iter().position(|v| v == e) {
                Some(k) => (self, k),
                None => match other.exgr_th.iter().position(|v| v == e) {
                    Some(k) => (other, k),
                    None => {
                        return Err(crate::Error::Calibration(format!(
                            "ΔExGR_th {e} is in neither volume table"
                        )));
                    }
                },
            };
            volumes.extend_from_slice(&t.volumes[k * ns * n..(k + 1) * ns * n]);
        }
        Ok(VolumeTable {
            exgr_th: order.to_vec(),
            selections: self.selections.clone(),
            n_samples: n,
            volumes,
        })
    }

    /// The volumes of `sample` under ΔExGR_th index `e` and selection index `s`.
    pub fn get(&self, e: usize, s: usize, sample: usize) -> SampleVolumes {
        self.volumes[(e * self.selections.len() + s) * self.n_samples + sample]
    }

    /// The volume of every sample under `candidate`, or `None` if it is not on this grid.
    pub fn column(&self, candidate: &Candidate) -> Option<Vec<f64>> {
        let e = self.exgr_th.iter().position(|v| *v == candidate.exgr_th)?;
        let s = self.selections.iter().position(|s| {
            s.c_th == candidate.c_th && s.small_clusters == candidate.small_clusters
        })?;
        Some(
            (0..self.n_samples)
                .map(|i| self.get(e, s, i).get(candidate.volume_method))
                .collect(),
        )
    }
}

/// Fill the volume table by calling `source(sample, exgr_th, selections)` once per sample
/// and ΔExGR_th, in parallel. `source` must return one [`SampleVolumes`] per selection, in
/// order.
///
/// # Errors
/// [`crate::Error::Calibration`] if the source returns the wrong number of volumes.
pub fn measure<F>(params: &SearchParams, n_samples: usize, source: F) -> crate::Result<VolumeTable>
where
    F: Fn(usize, f64, &[Selection]) -> Vec<SampleVolumes> + Sync,
{
    let selections = params.selections();
    let ns = selections.len();
    // One task per (ΔExGR_th, sample); each returns its row of selections.
    let rows: Vec<Vec<SampleVolumes>> = (0..params.exgr_th.len() * n_samples)
        .into_par_iter()
        .map(|k| source(k % n_samples, params.exgr_th[k / n_samples], &selections))
        .collect();
    if let Some(bad) = rows.iter().find(|r| r.len() != ns) {
        return Err(crate::Error::Calibration(format!(
            "volume source returned {} volumes for {ns} selections",
            bad.len()
        )));
    }
    let mut volumes = vec![SampleVolumes::default(); params.exgr_th.len() * ns * n_samples];
    for (k, row) in rows.into_iter().enumerate() {
        let (e, sample) = (k / n_samples, k % n_samples);
        for (s, v) in row.into_iter().enumerate() {
            volumes[(e * ns + s) * n_samples + sample] = v;
        }
    }
    Ok(VolumeTable {
        exgr_th: params.exgr_th.clone(),
        selections,
        n_samples,
        volumes,
    })
}

/// One candidate's outcome on the training samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CandidateScore {
    /// The hyper-parameters.
    #[serde(flatten)]
    pub candidate: Candidate,
    /// Leave-one-out RMSE, g (`None`: the candidate could not be cross-validated).
    pub loocv_rmse_g: Option<f64>,
    /// Leave-one-out mean absolute error, g.
    pub loocv_mean_abs_g: Option<f64>,
    /// Slope of the line on all training samples, g/L.
    pub slope: Option<f64>,
    /// Whether [`best`] may choose it (cross-validated, slope > 0, method in
    /// [`SearchParams::choose_from`]).
    pub eligible: bool,
}

/// Score every candidate of `params` on the training samples `train` (indices into the
/// table's samples) with dry weights `dry_g` (one per training sample). Parallel over
/// candidates; output in grid order.
pub fn score_candidates(
    params: &SearchParams,
    table: &VolumeTable,
    train: &[usize],
    dry_g: &[f64],
) -> Vec<CandidateScore> {
    params
        .candidates()
        .into_par_iter()
        .map(|candidate| {
            let x: Option<Vec<f64>> = table
                .column(&candidate)
                .map(|col| train.iter().map(|&i| col[i]).collect());
            let (cv, slope) = match &x {
                Some(x) => (
                    loocv::score(x, dry_g),
                    LinearFit::fit_removal(x, dry_g).ok().map(|f| f.slope),
                ),
                None => (None, None),
            };
            let eligible = cv.is_some_and(|c: Loocv| c.rmse_g.is_finite())
                && slope.is_some_and(|b| b > 0.0)
                && params.choose_from.contains(&candidate.volume_method);
            CandidateScore {
                candidate,
                loocv_rmse_g: cv.map(|c| c.rmse_g),
                loocv_mean_abs_g: cv.map(|c| c.mean_abs_g),
                slope,
                eligible,
            }
        })
        .collect()
}

/// The eligible candidate with the lowest LOOCV RMSE; the first in grid order on ties.
pub fn best(scores: &[CandidateScore]) -> Option<&CandidateScore> {
    let mut best: Option<(&CandidateScore, f64)> = None;
    for s in scores.iter().filter(|s| s.eligible) {
        let Some(r) = s.loocv_rmse_g else { continue };
        if best.is_none_or(|(_, b)| r < b) {
            best = Some((s, r));
        }
    }
    best.map(|(s, _)| s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_grid_is_the_reports() {
        let p = SearchParams::default();
        assert_eq!(p.exgr_th, vec![-0.2, -0.1, 0.0, 0.1, 0.2]);
        assert_eq!(p.c_th.len(), 17);
        assert!((p.c_th[0] - 1.0).abs() < 1e-12);
        // 10^(12/5) ≈ 251 and 10^(13/5) ≈ 398 bracket the report's optimum C_th = 282.
        assert!((p.c_th[12] - 251.188_643_150_958).abs() < 1e-9);
        assert!(
            (p.c_th[16] - 1_584.893_192_461_113_5).abs() < 1e-9,
            "1585 = 10^3.2"
        );
        assert_eq!(p.candidates().len(), 5 * 17 * 2 * 2);
        p.validate().unwrap();
        let empty = SearchParams {
            c_th: vec![],
            ..SearchParams::default()
        };
        assert!(empty.validate().is_err());
        let unchoosable = SearchParams {
            volume_methods: vec![VolumeMethod::ConvexHull],
            ..SearchParams::default()
        };
        assert!(unchoosable.validate().is_err());
    }

    /// A fake segmentation in which the volume is the true one only at ΔExGR_th = 0.1 and
    /// C_th ≥ 100 with small clusters; elsewhere it is perturbed per sample.
    fn fake_source(
        truth_l: &[f64],
    ) -> impl Fn(usize, f64, &[Selection]) -> Vec<SampleVolumes> + Sync {
        let truth = truth_l.to_vec();
        move |i, exgr, sels| {
            sels.iter()
                .map(|s| {
                    let exact = (exgr - 0.1).abs() < 1e-12 && s.c_th >= 100.0 && s.small_clusters;
                    let wobble = if exact {
                        0.0
                    } else {
                        0.05 * ((i * 7 % 5) as f64 - 2.0)
                    };
                    SampleVolumes {
                        sum_of_columns_l: truth[i] + wobble,
                        convex_hull_l: 1.5 * truth[i] + 0.3 * wobble.abs() + 0.1 * i as f64,
                    }
                })
                .collect()
        }
    }

    #[test]
    fn search_finds_the_segmentation_that_explains_the_weights() {
        let truth = [0.4, 0.9, 1.3, 0.7, 2.0, 1.6, 0.5, 1.1];
        let dry: Vec<f64> = truth.iter().map(|v| 5.0 + 60.0 * v).collect();
        let p = SearchParams::default();
        let table = measure(&p, truth.len(), fake_source(&truth)).unwrap();
        let train: Vec<usize> = (0..truth.len()).collect();
        let scores = score_candidates(&p, &table, &train, &dry);
        assert_eq!(scores.len(), p.candidates().len());
        let b = best(&scores).unwrap();
        assert_eq!(b.candidate.exgr_th, 0.1);
        assert_eq!(b.candidate.volume_method, VolumeMethod::SumOfColumns);
        assert!(b.candidate.small_clusters);
        // C_th = 10^(10/5) = 100 is the first exact one in grid order.
        assert!((b.candidate.c_th - 100.0).abs() < 1e-9, "{:?}", b.candidate);
        assert!(b.loocv_rmse_g.unwrap() < 1e-9);
        // Perturbed candidates score worse.
        let worst = scores
            .iter()
            .filter_map(|s| s.loocv_rmse_g)
            .fold(0.0, f64::max);
        assert!(worst > 1.0, "{worst}");
    }

    #[test]
    fn the_hull_is_scored_but_chosen_only_when_allowed() {
        let truth = [0.4, 0.9, 1.3, 0.7, 2.0, 1.6];
        let dry: Vec<f64> = truth.iter().map(|v| 5.0 + 60.0 * v).collect();
        let t = truth;
        // The hull volume is exact; the sum of columns wobbles.
        let src = move |i: usize, _: f64, sels: &[Selection]| {
            let w = 0.05 * ((i * 7 % 5) as f64 - 2.0);
            vec![
                SampleVolumes {
                    sum_of_columns_l: t[i] + w,
                    convex_hull_l: 2.0 * t[i],
                };
                sels.len()
            ]
        };
        let train: Vec<usize> = (0..truth.len()).collect();
        let p = SearchParams::default();
        let scores = score_candidates(&p, &measure(&p, 6, src).unwrap(), &train, &dry);
        let hull_best = scores
            .iter()
            .filter(|s| s.candidate.volume_method == VolumeMethod::ConvexHull)
            .all(|s| s.loocv_rmse_g.unwrap() < 1e-9 && !s.eligible);
        assert!(hull_best, "hull candidates are scored, not eligible");
        assert_eq!(
            best(&scores).unwrap().candidate.volume_method,
            VolumeMethod::SumOfColumns
        );
        let both = SearchParams {
            choose_from: vec![VolumeMethod::SumOfColumns, VolumeMethod::ConvexHull],
            ..SearchParams::default()
        };
        let scores = score_candidates(&both, &measure(&both, 6, src).unwrap(), &train, &dry);
        assert_eq!(
            best(&scores).unwrap().candidate.volume_method,
            VolumeMethod::ConvexHull
        );
    }

    #[test]
    fn measure_is_deterministic_and_indexes_correctly() {
        let p = SearchParams {
            exgr_th: vec![0.0, 0.5],
            c_th: vec![1.0, 10.0, 100.0],
            ..SearchParams::default()
        };
        let src = |i: usize, e: f64, sels: &[Selection]| {
            sels.iter()
                .map(|s| SampleVolumes {
                    sum_of_columns_l: i as f64 + 10.0 * e + 1000.0 * s.c_th,
                    convex_hull_l: if s.small_clusters { 1.0 } else { 0.0 },
                })
                .collect()
        };
        let a = measure(&p, 3, src).unwrap();
        assert_eq!(a, measure(&p, 3, src).unwrap());
        // Selection order: (1,false), (1,true), (10,false), …
        let v = a.get(1, 3, 2);
        assert_eq!(v.sum_of_columns_l, 2.0 + 5.0 + 10_000.0);
        assert_eq!(v.convex_hull_l, 1.0);
        let c = Candidate {
            exgr_th: 0.5,
            c_th: 100.0,
            volume_method: VolumeMethod::SumOfColumns,
            small_clusters: false,
        };
        assert_eq!(a.column(&c).unwrap(), vec![100_005.0, 100_006.0, 100_007.0]);
        let short = |_: usize, _: f64, _: &[Selection]| vec![SampleVolumes::default()];
        assert!(measure(&p, 3, short).is_err());
    }

    #[test]
    fn a_widened_table_joins_the_new_threshold_to_the_measured_ones() {
        let p = SearchParams::default();
        let src = |i: usize, e: f64, sels: &[Selection]| -> Vec<SampleVolumes> {
            sels.iter()
                .map(|s| SampleVolumes {
                    sum_of_columns_l: i as f64 + 10.0 * e + s.c_th,
                    convex_hull_l: 0.0,
                })
                .collect()
        };
        let a = measure(&p, 3, src).unwrap();
        let w = p
            .widened(&Candidate {
                exgr_th: 0.2,
                c_th: 1.0,
                volume_method: VolumeMethod::SumOfColumns,
                small_clusters: false,
            })
            .unwrap();
        let only_new = SearchParams {
            exgr_th: vec![0.3],
            ..p.clone()
        };
        let b = measure(&only_new, 3, src).unwrap();
        let joined = a.joined(&b, &w.exgr_th).unwrap();
        assert_eq!(joined, measure(&w, 3, src).unwrap());
        assert!(a.joined(&b, &[0.7]).is_err());
    }

    #[test]
    fn edges_are_named_and_widened_one_step_within_the_limit() {
        let p = SearchParams::default();
        let at = |exgr_th: f64, c_th: f64| Candidate {
            exgr_th,
            c_th,
            volume_method: VolumeMethod::SumOfColumns,
            small_clusters: false,
        };
        assert!(p.edges(&at(0.1, 251.188_643_150_958)).is_empty());
        // C_th = 1 is the smallest cluster size there is: not an edge.
        assert!(p.edges(&at(0.0, 1.0)).is_empty());
        let e = p.edges(&at(0.2, p.c_th[16]));
        assert_eq!(e.len(), 2, "{e:?}");
        assert!(
            e[0].contains("ΔExGR_th = 0.2 is the grid's largest"),
            "{e:?}"
        );
        assert!(e[1].contains("C_th = 1585 is the grid's largest"), "{e:?}");
        let w = p.widened(&at(0.2, 10.0)).unwrap();
        assert_eq!(w.exgr_th, vec![-0.2, -0.1, 0.0, 0.1, 0.2, 0.3]);
        let w = p.widened(&at(-0.2, 10.0)).unwrap();
        assert_eq!(w.exgr_th[0], -0.3);
        assert!(p.widened(&at(0.1, 10.0)).is_none());
        // Never beyond the limit.
        let far = SearchParams {
            exgr_th: vec![0.5, 0.6],
            ..SearchParams::default()
        };
        assert!(far.widened(&at(0.6, 10.0)).is_none());
        // C_th widens by the grid's log step: 1585 → 2512, both axes at once at a corner.
        let w = p.widened(&at(0.1, p.c_th[16])).unwrap();
        assert_eq!(w.exgr_th, p.exgr_th);
        assert_eq!(w.c_th.len(), 18);
        assert!(
            (w.c_th[17] - 10f64.powf(17.0 / 5.0)).abs() < 1e-6,
            "{:?}",
            w.c_th
        );
        let w = p.widened(&at(0.2, p.c_th[16])).unwrap();
        assert_eq!((w.exgr_th.len(), w.c_th.len()), (6, 18));
        // Down to 1 at the small end, never beyond the large limit.
        let coarse = SearchParams {
            c_th: vec![10.0, 100.0],
            ..SearchParams::default()
        };
        assert_eq!(
            coarse.widened(&at(0.1, 10.0)).unwrap().c_th,
            vec![1.0, 10.0, 100.0]
        );
        assert!(p.widened(&at(0.1, 1.0)).is_none());
        let big = SearchParams {
            c_th: vec![4000.0, 8000.0],
            ..SearchParams::default()
        };
        assert!(big.widened(&at(0.1, 8000.0)).is_none());
    }

    #[test]
    fn falling_lines_are_never_chosen() {
        let p = SearchParams {
            exgr_th: vec![0.0],
            c_th: vec![1.0],
            small_clusters: vec![false],
            volume_methods: vec![VolumeMethod::SumOfColumns],
            choose_from: vec![VolumeMethod::SumOfColumns],
        };
        let x = [1.0, 2.0, 3.0, 4.0];
        let table = measure(&p, 4, |i, _, _| {
            vec![SampleVolumes {
                sum_of_columns_l: x[i],
                convex_hull_l: x[i],
            }]
        })
        .unwrap();
        let scores = score_candidates(&p, &table, &[0, 1, 2, 3], &[40.0, 31.0, 19.0, 10.0]);
        assert!(scores[0].slope.unwrap() < 0.0 && !scores[0].eligible);
        assert!(best(&scores).is_none());
    }
}
