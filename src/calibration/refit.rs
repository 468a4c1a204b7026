//! Refits as samples arrive: whether the training set changed since the current version, the
//! options to refit with, and what a refit changed, in words.
//!
//! A refit repeats the user's last `calibrate` (its test rule, exclusions, grid, pipeline and
//! stand parameters, read back from the run log) on the samples the archive now holds, so a
//! new sampling date changes the data and nothing else. The old versions stay in the archive:
//! `haulm calibrations` lists them and `haulm season --calibration vN` reads their numbers.

use std::collections::BTreeSet;

use super::CalibrationVersion;
use super::run::CalibrateOptions;
use super::store::StoredSample;
use crate::archive::runs::RunRecord;

/// The sample ids a version was made from: fitted, tested or excluded.
fn version_samples(v: &CalibrationVersion) -> BTreeSet<&str> {
    v.calibration
        .samples
        .iter()
        .map(|s| s.sample_id.as_str())
        .chain(v.excluded.iter().map(|e| e.sample_id.as_str()))
        .collect()
}

/// Whether the archive's samples differ from those `current` was made from (any sample at
/// all when there is no version yet). A sheet re-imported unchanged changes nothing.
pub fn training_changed(current: Option<&CalibrationVersion>, samples: &[StoredSample]) -> bool {
    let stored: BTreeSet<&str> = samples.iter().map(|s| s.sample_id.as_str()).collect();
    match current {
        None => !stored.is_empty(),
        Some(v) => version_samples(v) != stored,
    }
}

/// The options of the latest successful `calibrate` in `runs` (newest first), without the
/// exclusions of samples no longer in the archive; the report's defaults when there is none
/// (or its parameters are from a haulm that recorded them otherwise).
pub fn options_from_runs(runs: &[RunRecord], samples: &[StoredSample]) -> CalibrateOptions {
    let mut opts = runs
        .iter()
        .filter(|r| r.command == "calibrate" && r.outcome.as_deref() == Some("success"))
        .find_map(|r| serde_json::from_str::<CalibrateOptions>(&r.params_json).ok())
        .unwrap_or_default();
    opts.exclude
        .retain(|e| samples.iter().any(|s| s.sample_id == e.sample_id));
    opts
}

/// A version's plot model in one line: the stand ratio when it has one, else the removal line.
pub fn model_line(v: &CalibrationVersion) -> String {
    match v.stand.as_ref().and_then(|s| s.fit.as_ref()) {
        Some(f) => format!(
            "v{}: stand ratio {:.3} ± {:.3} g/L ({} samples)",
            v.version, f.ratio_g_per_l, f.se_ratio_g_per_l, f.n
        ),
        None => format!(
            "v{}: removal line DM = {:.2} g + {:.2} g/L · V ({} samples)",
            v.version, v.calibration.fit.intercept, v.calibration.fit.slope, v.calibration.fit.n
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibration::Excluded;

    fn sample(id: &str) -> StoredSample {
        StoredSample {
            sample_id: id.into(),
            plot_id: "X01".into(),
            date: chrono::NaiveDate::from_ymd_opt(2026, 7, 1).unwrap(),
            fresh_weight_g: 100.0,
            dry_weight_g: 12.0,
            before_bag_sha256: "a".into(),
            after_bag_sha256: "b".into(),
            split: None,
            note: None,
            plants: 1,
            plants_in_sheet: false,
        }
    }

    fn run(command: &str, outcome: &str, params: &str) -> RunRecord {
        RunRecord {
            id: 1,
            command: command.into(),
            haulm_version: crate::VERSION.into(),
            params_json: params.into(),
            started_at_utc: String::new(),
            finished_at_utc: None,
            outcome: Some(outcome.into()),
        }
    }

    #[test]
    fn samples_without_a_version_are_a_change_and_none_is_not() {
        assert!(training_changed(None, &[sample("S1")]));
        assert!(!training_changed(None, &[]));
    }

    #[test]
    fn the_last_successful_calibrate_gives_the_options_and_gone_samples_drop_out() {
        let opts = CalibrateOptions {
            exclude: vec![
                Excluded {
                    sample_id: "S1".into(),
                    reason: "trampled".into(),
                },
                Excluded {
                    sample_id: "S9".into(),
                    reason: "gone".into(),
                },
            ],
            ..CalibrateOptions::default()
        };
        let json = serde_json::to_string(&opts).unwrap();
        let runs = [
            run(
                "calibrate",
                "error",
                "{\"test\":\"sheet\",\"exclude\":[{\"sample_id\":\"S2\",\"reason\":\"x\"}]}",
            ),
            run("ingest", "success", "{}"),
            run("calibrate", "success", &json),
        ];
        let got = options_from_runs(&runs, &[sample("S1"), sample("S2")]);
        assert_eq!(got.exclude.len(), 1);
        assert_eq!(got.exclude[0].sample_id, "S1");
        // A run whose parameters are not options (the demo's) gives the defaults.
        let runs = [run("calibrate", "success", "{\"by\":\"demo\"}")];
        assert_eq!(options_from_runs(&runs, &[]), CalibrateOptions::default());
    }
}
