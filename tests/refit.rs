//! Refits as samples arrive, through the binary: `run-weekly` takes the lab's sheets among
//! its paths, refits when the training set changed, recomputes the season with the new
//! version, and keeps the old version's numbers readable.

use std::path::Path;
use std::process::Output;

use crate::common::{haulm, tempdir};

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn ok(arch: &Path, args: &[String]) -> Output {
    let o = haulm()
        .arg("--archive")
        .arg(arch)
        .args(args)
        .env_remove("HAULM_ARCHIVE")
        .output()
        .expect("spawn haulm");
    // 3: done, some frames rejected; the figures below say whether that mattered.
    assert!(
        matches!(o.status.code(), Some(0) | Some(3)),
        "haulm {args:?}: {}",
        text(&o.stderr)
    );
    o
}

fn json(o: &Output) -> serde_json::Value {
    serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("{e}: {}", text(&o.stdout)))
}

/// (plot, date) → g/m² of a `season --json` table.
fn table(v: &serde_json::Value) -> Vec<(String, String, f64)> {
    v.as_array()
        .expect("season rows")
        .iter()
        .filter_map(|r| {
            Some((
                r["plot_id"].as_str()?.to_string(),
                r["date"].as_str()?.to_string(),
                r["dm_g_m2"].as_f64()?,
            ))
        })
        .collect()
}

/// Two sampling dates' sheets reach `run-weekly` a fortnight apart: the first makes v1 and
/// the season's first weeks; the second makes v2, which estimates every week again, and v1's
/// table is still there, unchanged. A third run with the same inputs changes nothing.
#[test]
fn run_weekly_refits_when_a_new_sheet_arrives_and_keeps_the_old_version() {
    let d = tempdir();
    let sim = d.path().join("sim");
    let arch = d.path().join("archive");
    let o = haulm()
        .args(["simulate", "--preset", "sampling-plots", "--out"])
        .arg(&sim)
        .args(["--plots", "4", "--weeks", "6", "--samples-per-date", "3"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o.stderr));
    let truth = haulm::sim::truth::Truth::load(&sim.join("truth.json")).unwrap();
    assert!(
        truth.sample_sheets.len() >= 2,
        "the preset writes a sheet per sampling date: {:?}",
        truth.sample_sheets
    );
    let p = |rel: &str| sim.join(rel).display().to_string();
    ok(
        &arch,
        &["plots".into(), "import".into(), p("plots.geojson")],
    );
    ok(
        &arch,
        &[
            "ingest".into(),
            "--reference".into(),
            p(&truth.reference.bag),
        ],
    );

    // Weeks up to the second sheet's date, with the first two sheets.
    let date = |sheet: &str| {
        Path::new(sheet)
            .file_stem()
            .and_then(|s| s.to_str())
            .and_then(|s| s.strip_prefix("samples-"))
            .expect("per-date sheet name")
            .to_string()
    };
    let cut = date(&truth.sample_sheets[1]);
    let (early, late): (Vec<_>, Vec<_>) = truth.weeks.iter().partition(|w| w.date < cut);
    assert!(
        !early.is_empty() && !late.is_empty(),
        "weeks on both sides of {cut}"
    );
    let mut first = vec!["run-weekly".to_string(), "--json".into()];
    first.extend(early.iter().map(|w| p(&w.bag)));
    first.extend(truth.sample_sheets[..2].iter().map(|s| p(s)));
    let r1 = json(&ok(&arch, &first));
    assert_eq!(r1["calibration_refit"]["current"], "v1", "{r1}");
    assert!(r1["calibration_refit"]["previous"].is_null());
    let added: u64 = r1["samples"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["added"].as_u64().unwrap())
        .sum();
    assert_eq!(added, 6, "two sheets of three samples: {r1}");
    let v1_before = table(&json(&ok(&arch, &["season".into(), "--json".into()])));
    assert!(!v1_before.is_empty());

    // The later weeks with the remaining sheets: a refit, the season recomputed.
    let mut second = vec!["run-weekly".to_string(), "--json".into()];
    second.extend(late.iter().map(|w| p(&w.bag)));
    second.extend(truth.sample_sheets[2..].iter().map(|s| p(s)));
    let r2 = json(&ok(&arch, &second));
    let refit = &r2["calibration_refit"];
    assert_eq!(refit["previous"], "v1", "{r2}");
    assert_eq!(refit["current"], "v2");
    assert!(
        refit["previous_model"]
            .as_str()
            .unwrap()
            .starts_with("v1: ")
    );
    assert!(refit["current_model"].as_str().unwrap().starts_with("v2: "));
    let (plot, day, old, new) = (
        refit["largest_change"][0].as_str().unwrap(),
        refit["largest_change"][1].as_str().unwrap(),
        refit["largest_change"][2].as_f64().unwrap(),
        refit["largest_change"][3].as_f64().unwrap(),
    );
    // The old value is v1's own number for that plot-week.
    assert!(
        v1_before
            .iter()
            .any(|(p, d, v)| p == plot && d == day && (v - old).abs() < 1e-9),
        "{plot} {day} {old} not in v1's table"
    );
    assert!(new.is_finite());

    let cals = json(&ok(&arch, &["calibrations".into(), "--json".into()]));
    let cals = cals.as_array().unwrap();
    assert_eq!(cals.len(), 2);
    assert_eq!(cals[1]["current"], true);
    assert_eq!(cals[0]["current"], false);

    // v2 covers every week, early ones included; v1's table is what it was.
    let v2 = table(&json(&ok(&arch, &["season".into(), "--json".into()])));
    for w in &truth.weeks {
        assert!(
            v2.iter().any(|(_, d, _)| d == &w.date),
            "v2 has no value on {}",
            w.date
        );
    }
    let v1_after = table(&json(&ok(
        &arch,
        &[
            "season".into(),
            "--json".into(),
            "--calibration".into(),
            "v1".into(),
        ],
    )));
    assert_eq!(v1_after, v1_before, "v1's numbers changed");

    // The same inputs again: nothing new, no refit.
    let r3 = json(&ok(&arch, &second));
    assert!(r3["calibration_refit"].is_null(), "{r3}");
    assert_eq!(r3["estimate"]["estimated"], 0, "{r3}");
}
