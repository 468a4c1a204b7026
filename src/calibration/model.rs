//! From a volume table and the weighed samples to one calibration (report §4.1–4.2).
//!
//! # Method
//!
//! 1. Score every candidate of the grid by LOOCV RMSE on the training samples
//!    ([`super::search`]); pick the best rising line. When the training samples span two
//!    dates or more, pick instead the rising line with the lowest leave-one-date-out RMSE
//!    ([`lodo_rmse`]): a model whose error is stable from date to date, which is what a
//!    held-out test date asks of it.
//! 2. Fit `DM = a + b·V` on all training samples with that candidate's volumes.
//! 3. Predict the test samples (held-out dates) with 95 % prediction intervals.
//! 4. Do the same fit on the unsegmented sum-of-columns volume (figure 11), for comparison.
//!
//! # Failure modes
//!
//! Fewer than 3 training samples, all volumes equal under every candidate, or no candidate
//! with a rising line → [`Error::Calibration`] saying which; nothing is stored then.

use chrono::NaiveDate;
use serde::{Deserialize, Serialize};

use super::ols::{Interval, LinearFit, Metrics};
use super::search::{self, Candidate, CandidateScore, SearchParams, VolumeTable};
use crate::{Error, Result};

/// Whether a sample trains the model or tests it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Used for the search and the fit.
    Train,
    /// Held out; only predicted.
    Test,
}

impl Role {
    /// `"train"` / `"test"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Train => "train",
            Role::Test => "test",
        }
    }
}

/// One weighed sample as the fit sees it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    /// The technician's sample id.
    pub sample_id: String,
    /// Sampling date.
    pub date: NaiveDate,
    /// Oven-dry weight, g.
    pub dry_g: f64,
    /// Train or test.
    pub role: Role,
}

/// A sample's volume, weight and prediction under the chosen model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SampleFit {
    /// The sample id.
    pub sample_id: String,
    /// Sampling date.
    pub date: NaiveDate,
    /// Train or test.
    pub role: Role,
    /// Removed volume under the chosen candidate, L.
    pub volume_l: f64,
    /// Weighed dry matter, g.
    pub dry_g: f64,
    /// Predicted dry matter, g.
    pub predicted_g: f64,
    /// 95 % prediction interval, low, g.
    pub low_g: f64,
    /// 95 % prediction interval, high, g.
    pub high_g: f64,
    /// Unsegmented sum-of-columns volume (figure 11), L.
    pub unsegmented_volume_l: f64,
}

/// The same fit on the unsegmented change cloud (report figure 11).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Unsegmented {
    /// The line on the unsegmented training volumes (`None`: could not be fitted).
    pub fit: Option<LinearFit>,
    /// Why not, when `fit` is `None`.
    pub reason: Option<String>,
    /// R², RMSE on the training samples.
    pub train: Metrics,
    /// R², RMSE on the test samples.
    pub test: Metrics,
}

/// Everything one calibration run decides and measures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// The chosen hyper-parameters.
    pub params: Candidate,
    /// The line, its standard errors and its volume range.
    #[serde(flatten)]
    pub fit: LinearFit,
    /// The chosen candidate's LOOCV RMSE, g.
    pub loocv_rmse_g: f64,
    /// R², RMSE on the training samples.
    pub train: Metrics,
    /// R², RMSE on the test samples.
    pub test: Metrics,
    /// The figure-11 comparison.
    pub unsegmented: Unsegmented,
    /// Every sample used, in input order.
    pub samples: Vec<SampleFit>,
    /// Every candidate's score, in grid order.
    pub candidates: Vec<CandidateScore>,
    /// Where the chosen candidate lies on the grid's edge, in words (empty: inside). The
    /// LOOCV minimum may then lie beyond the grid; `calibrate` widens ΔExGR_th first.
    #[serde(default)]
    pub grid_edge: Vec<String>,
    /// How the ΔExGR_th grid was widened to bring the choice inside (empty: not widened).
    #[serde(default)]
    pub widened: Vec<String>,
    /// The chosen candidate's leave-one-date-out RMSE, g, when the training samples span two
    /// dates or more: the choice is then the lowest of it, not of LOOCV.
    #[serde(default)]
    pub lodo_rmse_g: Option<f64>,
}

/// Search, fit and test. `table` holds the volumes of `obs` (same order) under the grid
/// `params`; `unsegmented_l` their unsegmented sum-of-columns volumes.
///
/// # Errors
/// [`Error::Calibration`] with the reason: too few training samples, no candidate could be
/// cross-validated (volumes equal), or every candidate's line falls.
pub fn calibrate(
    obs: &[Observation],
    table: &VolumeTable,
    unsegmented_l: &[f64],
    params: &SearchParams,
) -> Result<Calibration> {
    if table.n_samples != obs.len() || unsegmented_l.len() != obs.len() {
        return Err(Error::Calibration(format!(
            "{} samples but {} measured volumes",
            obs.len(),
            table.n_samples
        )));
    }
    let train: Vec<usize> = (0..obs.len())
        .filter(|&i| obs[i].role == Role::Train)
        .collect();
    let test: Vec<usize> = (0..obs.len())
        .filter(|&i| obs[i].role == Role::Test)
        .collect();
    if train.len() < 3 {
        return Err(Error::Calibration(format!(
            "{} training samples; the search and the fit need at least 3",
            train.len()
        )));
    }
    let pick = |idx: &[usize], v: &[f64]| -> Vec<f64> { idx.iter().map(|&i| v[i]).collect() };
    let dry: Vec<f64> = obs.iter().map(|o| o.dry_g).collect();
    let dry_train = pick(&train, &dry);
    let dry_test = pick(&test, &dry);

    let candidates = search::score_candidates(params, table, &train, &dry_train);
    // With training samples from two dates or more, the choice is the candidate whose line
    // carries best from dates to another date (leave-one-date-out); LOOCV mixes samples of
    // the same date and drive into train and held-out, and rewards a segmentation tuned to
    // one drive's light and alignment.
    let n_dates = train
        .iter()
        .map(|&i| obs[i].date)
        .collect::<std::collections::BTreeSet<_>>()
        .len();
    let by_date = (n_dates >= 2)
        .then(|| {
            candidates
                .iter()
                .filter(|c| c.eligible)
                .filter_map(|c| {
                    let v = table.column(&c.candidate)?;
                    lodo_rmse(&v, &train, obs).map(|r| (c, r))
                })
                .min_by(|a, b| a.1.total_cmp(&b.1))
        })
        .flatten();
    let best = by_date
        .map(|(c, _)| c)
        .or_else(|| search::best(&candidates));
    let lodo_rmse_g = by_date.map(|(_, r)| r);
    let Some(best) = best else {
        let any_cv = candidates.iter().any(|c| c.loocv_rmse_g.is_some());
        return Err(Error::Calibration(if any_cv {
            "every candidate that may be chosen has a falling line (more volume, less dry \
             matter): the segmentation does not find the removed plants; check the sample bags"
                .into()
        } else {
            "no candidate can be cross-validated: the training volumes are equal (or all but \
             one are) under every segmentation"
                .into()
        }));
    };
    let chosen = best.candidate;
    let loocv_rmse_g = best.loocv_rmse_g.unwrap_or(f64::NAN);
    let volumes = table.column(&chosen).ok_or_else(|| {
        Error::Calibration("the chosen candidate is not on the volume table".into())
    })?;
    let fit = LinearFit::fit_removal(&pick(&train, &volumes), &dry_train)?;
    if fit.slope.is_nan() || fit.slope <= 0.0 {
        // Eligible candidates have rising lines; this guards the invariant.
        return Err(Error::Calibration(format!(
            "the fitted slope is {} g/L; a calibration must rise",
            fit.slope
        )));
    }
    let train_m = fit.evaluate(&pick(&train, &volumes), &dry_train);
    let test_m = fit.evaluate(&pick(&test, &volumes), &dry_test);

    let unseg_fit = LinearFit::fit_removal(&pick(&train, unsegmented_l), &dry_train);
    let unsegmented = match unseg_fit {
        Ok(f) => Unsegmented {
            train: f.evaluate(&pick(&train, unsegmented_l), &dry_train),
            test: f.evaluate(&pick(&test, unsegmented_l), &dry_test),
            fit: Some(f),
            reason: None,
        },
        Err(e) => Unsegmented {
            fit: None,
            reason: Some(e.to_string()),
            train: super::ols::metrics(&[], &[]),
            test: super::ols::metrics(&[], &[]),
        },
    };

    let samples = obs
        .iter()
        .enumerate()
        .map(|(i, o)| {
            let Interval { mean, low, high } = fit.prediction_interval(volumes[i]);
            SampleFit {
                sample_id: o.sample_id.clone(),
                date: o.date,
                role: o.role,
                volume_l: volumes[i],
                dry_g: o.dry_g,
                predicted_g: mean,
                low_g: low,
                high_g: high,
                unsegmented_volume_l: unsegmented_l[i],
            }
        })
        .collect();
    Ok(Calibration {
        params: chosen,
        fit,
        loocv_rmse_g,
        train: train_m,
        test: test_m,
        unsegmented,
        samples,
        candidates,
        grid_edge: params.edges(&chosen),
        widened: Vec::new(),
        lodo_rmse_g,
    })
}

/// Leave-one-date-out RMSE of the line on `volumes` over the training samples: each date's
/// samples predicted by the line fitted on the other dates' (at least 3, with a rising line).
/// `None` with fewer than two dates or when a fit cannot be made.
pub fn lodo_rmse(volumes: &[f64], train: &[usize], obs: &[Observation]) -> Option<f64> {
    let dates: std::collections::BTreeSet<NaiveDate> = train.iter().map(|&i| obs[i].date).collect();
    if dates.len() < 2 {
        return None;
    }
    let (mut sse, mut n) = (0.0, 0usize);
    for d in dates {
        let (fit_x, fit_y): (Vec<f64>, Vec<f64>) = train
            .iter()
            .filter(|&&i| obs[i].date != d)
            .map(|&i| (volumes[i], obs[i].dry_g))
            .unzip();
        if fit_x.len() < 3 {
            return None;
        }
        let f = LinearFit::fit_removal(&fit_x, &fit_y).ok()?;
        if f.slope.is_nan() || f.slope <= 0.0 {
            return None;
        }
        for &i in train.iter().filter(|&&i| obs[i].date == d) {
            sse += (f.predict(volumes[i]) - obs[i].dry_g).powi(2);
            n += 1;
        }
    }
    (n > 0).then(|| (sse / n as f64).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibration::search::{SampleVolumes, Selection, VolumeMethod, measure};

    fn obs(n: usize, test_from: usize, dry: impl Fn(usize) -> f64) -> Vec<Observation> {
        (0..n)
            .map(|i| Observation {
                sample_id: format!("S{i:02}"),
                date: NaiveDate::from_ymd_opt(2021, 8, if i < test_from { 11 } else { 16 })
                    .unwrap(),
                dry_g: dry(i),
                role: if i < test_from {
                    Role::Train
                } else {
                    Role::Test
                },
            })
            .collect()
    }

    fn small_grid() -> SearchParams {
        SearchParams {
            exgr_th: vec![0.0, 0.1],
            c_th: vec![1.0, 100.0],
            ..SearchParams::default()
        }
    }

    #[test]
    fn fits_the_chosen_candidate_and_tests_on_held_out_samples() {
        let truth: Vec<f64> = (0..12).map(|i| 0.3 + 0.15 * i as f64).collect();
        let o = obs(12, 8, |i| 4.0 + 50.0 * truth[i]);
        let p = small_grid();
        let t = truth.clone();
        let table = measure(&p, 12, move |i, e, sels: &[Selection]| {
            sels.iter()
                .map(|s| {
                    let noise = if e == 0.1 && s.c_th == 100.0 {
                        0.0
                    } else {
                        0.02 * (i % 3) as f64
                    };
                    SampleVolumes {
                        sum_of_columns_l: t[i] + noise,
                        convex_hull_l: 2.0 * t[i] + 0.1 * (i % 2) as f64,
                    }
                })
                .collect()
        })
        .unwrap();
        let unseg: Vec<f64> = truth.iter().map(|v| 1.2 * v + 0.01).collect();
        let c = calibrate(&o, &table, &unseg, &p).unwrap();
        assert_eq!(c.params.exgr_th, 0.1);
        assert_eq!(c.params.c_th, 100.0);
        assert_eq!(c.params.volume_method, VolumeMethod::SumOfColumns);
        assert!((c.fit.slope - 50.0).abs() < 1e-9 && (c.fit.intercept - 4.0).abs() < 1e-9);
        assert_eq!((c.train.n, c.test.n), (8, 4));
        assert!(c.test.rmse_g.unwrap() < 1e-9);
        // The fitted volume range is the training range only.
        assert!((c.fit.x_max - truth[7]).abs() < 1e-12);
        let u = c.unsegmented.fit.as_ref().unwrap();
        assert!((u.slope - 50.0 / 1.2).abs() < 1e-9);
        assert_eq!(c.samples.len(), 12);
        assert_eq!(c.samples[9].role, Role::Test);
        assert!(c.samples[9].low_g <= c.samples[9].predicted_g);
    }

    #[test]
    fn with_two_training_dates_the_choice_carries_across_dates() {
        // Two training dates of 6 samples, DM = 4 + 50·V. Candidate A (ΔExGR 0) reads each
        // date with its own scale (1.4× on the second): exact within a date, off across
        // dates. Candidate B (ΔExGR 0.1) has a little scatter but no date effect.
        let truth: Vec<f64> = (0..12).map(|i| 0.3 + 0.15 * (i % 6) as f64).collect();
        let mut o = obs(12, 12, |i| 4.0 + 50.0 * truth[i]);
        for x in &mut o[6..] {
            x.date = NaiveDate::from_ymd_opt(2021, 8, 16).unwrap();
        }
        let p = SearchParams {
            exgr_th: vec![0.0, 0.1],
            c_th: vec![1.0],
            small_clusters: vec![false],
            ..SearchParams::default()
        };
        let t = truth.clone();
        let table = measure(&p, 12, move |i, e, sels: &[Selection]| {
            sels.iter()
                .map(|_| {
                    let v = if e == 0.0 {
                        t[i] * if i < 6 { 1.0 } else { 1.4 }
                    } else {
                        t[i] + 0.03 * [1.0, -1.0, 0.5][i % 3]
                    };
                    SampleVolumes {
                        sum_of_columns_l: v,
                        convex_hull_l: v,
                    }
                })
                .collect()
        })
        .unwrap();
        let unseg = truth.clone();
        let c = calibrate(&o, &table, &unseg, &p).unwrap();
        let train: Vec<usize> = (0..12).collect();
        let lodo = |e: f64| {
            let k = c
                .candidates
                .iter()
                .find(|k| k.candidate.exgr_th == e && k.eligible)
                .unwrap();
            lodo_rmse(&table.column(&k.candidate).unwrap(), &train, &o).unwrap()
        };
        // A's date offset costs it across dates; B's scatter (50 g/L × ~0.025 L) is small.
        assert!(lodo(0.0) > 3.0 * lodo(0.1), "{} {}", lodo(0.0), lodo(0.1));
        assert_eq!(c.params.exgr_th, 0.1, "{:?}", c.lodo_rmse_g);
        assert_eq!(c.lodo_rmse_g, Some(lodo(0.1)));
        // One training date: no date-to-date score, LOOCV decides.
        let single = obs(12, 12, |i| 4.0 + 50.0 * truth[i]);
        assert!(
            calibrate(&single, &table, &unseg, &p)
                .unwrap()
                .lodo_rmse_g
                .is_none()
        );
    }

    #[test]
    fn refuses_too_few_equal_or_falling() {
        let p = small_grid();
        let flat = |_: usize, _: f64, sels: &[Selection]| {
            vec![
                SampleVolumes {
                    sum_of_columns_l: 1.0,
                    convex_hull_l: 1.0
                };
                sels.len()
            ]
        };
        let o = obs(5, 2, |i| 10.0 + i as f64);
        let table = measure(&p, 5, flat).unwrap();
        let e = calibrate(&o, &table, &[1.0; 5], &p).unwrap_err();
        assert!(e.to_string().contains("at least 3"), "{e}");

        let o = obs(5, 5, |i| 10.0 + i as f64);
        let e = calibrate(&o, &table, &[1.0; 5], &p).unwrap_err();
        assert!(e.to_string().contains("equal"), "{e}");

        let falling = |i: usize, _: f64, sels: &[Selection]| {
            vec![
                SampleVolumes {
                    sum_of_columns_l: i as f64,
                    convex_hull_l: i as f64
                };
                sels.len()
            ]
        };
        let table = measure(&p, 5, falling).unwrap();
        let o = obs(5, 5, |i| 50.0 - 3.0 * i as f64);
        let e = calibrate(&o, &table, &[1.0; 5], &p).unwrap_err();
        assert!(e.to_string().contains("falling line"), "{e}");
    }
}
