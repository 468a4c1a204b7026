//! Named simulator configurations: the demo season and the field variants haulm must be
//! validated on, and how a TOML file and command-line flags layer over them.
//!
//! Every preset is the demo's [`SimConfig`] with some options turned on; all are seedable
//! (`--seed`) and take `--plots`/`--weeks`/`--samples-per-date`. They default to 6 plots ×
//! 12 weeks (the demo: 10 weeks) so a season runs into senescence.
//!
//! | preset | what it changes |
//! |---|---|
//! | `demo` | nothing: the demo season (`haulm demo`, the tests) |
//! | `ridged-rtk` | rows at 31.5° from east on 16 cm ridges; RTK GNSS as a Gauss–Markov process (σ 1.5 cm, τ 30 s); stop-and-go drives (0.3 m/s², 2.5 s standing per stop) with each of a plot-week's 1–3 frames at its own stop within ±0.35 m of the plot centre; short headlands (0.25 m run-out, so the first and last plot of a bed are next to the U-turn); samples on four sampling plots `X01`–`X04` on four dates with a sheet per date and no `plants` column; moving samples up to ±0.5 m; browning, wilting and defoliation blight on three plots |
//! | `rows-97` | rows at 97° from east (nearly north–south) on 14 cm ridges; `rgb8` colour and 16-bit millimetre depth (`16UC1` on the 16-bit topic); camera 1.4 m above the soil; Gauss–Markov RTK, stop-and-go frames within ±0.35 m, short headlands |
//! | `sampling-plots` | the demo field, but every sample is cut on sampling plots `X01`–`X04` (never in the reference drive), on four dates through the season, each with its own sheet `samples-<date>.csv` besides `samples.csv`, sheets without the `plants` column |
//! | `blight-kinds` | the demo field with three blighted plots, browning, wilting and defoliation, onsets at ~25 %, 45 % and 65 % of the season |
//! | `robot-in-view` | a static robot part (beam and wheel) in the bottom of every image, camera at 2.0 m |
//! | `camera-low` | camera at 1.1 m above the soil (the BoniRob's Kinect height) |
//!
//! A TOML file (`--config FILE.toml`) holds any subset of [`SimConfig`]'s fields, nested
//! tables for its sub-structs (`[layout]`, `[drive]`, `[gnss]`, `[sampling]`, `[growth]`);
//! it is applied over the preset field by field, then the flags over both. Unknown keys
//! are an error naming the file, so a typo cannot silently fall back to a default.

use std::path::Path;

use super::field::FieldLayout;
use super::plant::BlightKind;
use super::season::{BagColor, DriveParams, GnssModel, GnssNoise, SamplingParams, SimConfig};
use crate::frame::DepthEncoding;
use crate::{Error, Result};

/// Every preset's name, in the order `--help` lists them.
pub const PRESETS: [&str; 7] = [
    "demo",
    "ridged-rtk",
    "rows-97",
    "sampling-plots",
    "blight-kinds",
    "robot-in-view",
    "camera-low",
];

/// The `--help` text for `--preset` (kept next to the presets it describes).
pub const PRESET_HELP: &str = "Start from a named configuration (default: demo). \
demo: the demo season. \
ridged-rtk: rows at 31.5° on 16 cm ridges, Gauss-Markov RTK (1.5 cm, 30 s), stop-and-go \
frames within ±0.35 m of plot centres, short headlands, samples on plots X01-X04 on four \
dates (sheet per date, no plants column), moving samples up to ±0.5 m, browning/wilting/\
defoliation blight. \
rows-97: rows at 97° from east, rgb8 colour + 16-bit mm depth, camera at 1.4 m, \
Gauss-Markov RTK, stop-and-go, short headlands. \
sampling-plots: samples on X01-X04 only, four dates, sheet per date, no plants column. \
blight-kinds: browning, wilting and defoliation on three plots, onsets spread. \
robot-in-view: a static robot beam and wheel at the image bottom, camera at 2.0 m. \
camera-low: camera at 1.1 m. \
Presets other than demo run 12 weeks.";

/// RTK as a Gauss–Markov process: σ 1.5 cm per axis, τ 30 s.
fn rtk() -> GnssNoise {
    GnssNoise {
        model: GnssModel::GaussMarkov,
        sigma_m: 0.015,
        tau_s: 30.0,
    }
}

/// Stop and go: 0.3 m/s², 2 s standing before the capture and 0.5 s after it (with the
/// capture itself, 2.5–3.4 s a stop), frames at their own stops within ±0.35 m, short
/// headlands.
fn stop_and_go() -> DriveParams {
    DriveParams {
        accel_mps2: 0.3,
        settle_s: 2.0,
        linger_s: 0.5,
        frame_offset_max_m: 0.35,
        turn_run_out_m: 0.25,
    }
}

/// Samples on four sampling plots, four dates, one sheet per date, no `plants` column.
fn sampling_plots() -> SamplingParams {
    SamplingParams {
        sampling_plots: 4,
        dates: 4,
        per_date_sheets: true,
        plants_column: false,
        move_max_m: None,
    }
}

/// The configuration of preset `name`.
///
/// # Errors
/// [`Error::Other`] for an unknown name, listing the known ones.
pub fn preset(name: &str) -> Result<SimConfig> {
    let demo = SimConfig::default();
    let variant = SimConfig {
        weeks: 12,
        ..demo.clone()
    };
    let kinds = vec![
        BlightKind::Browning,
        BlightKind::Wilting,
        BlightKind::Defoliation,
    ];
    Ok(match name {
        "demo" => demo,
        "ridged-rtk" => SimConfig {
            layout: FieldLayout {
                row_azimuth_rad: 31.5f64.to_radians(),
                ridge_height_m: 0.16,
                ..FieldLayout::default()
            },
            gnss: rtk(),
            drive: stop_and_go(),
            sampling: SamplingParams {
                move_max_m: Some(0.5),
                ..sampling_plots()
            },
            blight_kinds: kinds,
            ..variant
        },
        "rows-97" => SimConfig {
            layout: FieldLayout {
                row_azimuth_rad: 97f64.to_radians(),
                ridge_height_m: 0.14,
                ..FieldLayout::default()
            },
            color_encoding: BagColor::Rgb8,
            depth_encoding: DepthEncoding::U16Millimetres,
            camera_height_m: 1.4,
            gnss: rtk(),
            drive: stop_and_go(),
            ..variant
        },
        "sampling-plots" => SimConfig {
            sampling: sampling_plots(),
            ..variant
        },
        "blight-kinds" => SimConfig {
            blight_kinds: kinds,
            ..variant
        },
        "robot-in-view" => SimConfig {
            robot_part: true,
            camera_height_m: 2.0,
            ..variant
        },
        "camera-low" => SimConfig {
            camera_height_m: 1.1,
            ..variant
        },
        other => {
            return Err(Error::Other(format!(
                "simulate: unknown preset \"{other}\" (known: {})",
                PRESETS.join(", ")
            )));
        }
    })
}

/// Apply the TOML text `text` (from `path`, for messages) over `base`, field by field.
///
/// # Errors
/// [`Error::Input`] naming `path`: not TOML, an unknown key, or a value of the wrong type.
pub fn apply_toml(base: &SimConfig, text: &str, path: &Path) -> Result<SimConfig> {
    let over: toml::Table =
        toml::from_str(text).map_err(|e| Error::input(path, format!("not a TOML file: {e}")))?;
    let mut merged = toml::Table::try_from(base)
        .map_err(|e| Error::Other(format!("simulate: serialising the preset: {e}")))?;
    merge(&mut merged, over);
    toml::Value::Table(merged)
        .try_into()
        .map_err(|e| Error::input(path, format!("not a simulator configuration: {e}")))
}

/// Read `path` (a TOML [`SimConfig`], any subset of its fields) over `base`.
///
/// # Errors
/// The file cannot be read, or as [`apply_toml`].
pub fn load_toml(base: &SimConfig, path: &Path) -> Result<SimConfig> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    apply_toml(base, &text, path)
}

/// The configuration as TOML (what `--config` reads back).
///
/// # Errors
/// Serialisation fails (it does not for any [`SimConfig`]).
pub fn to_toml(cfg: &SimConfig) -> Result<String> {
    toml::to_string(cfg).map_err(|e| Error::Other(format!("simulate: {e}")))
}

/// Tables merge key by key; any other value replaces.
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_preset_is_valid_and_demo_is_the_default() {
        assert_eq!(preset("demo").unwrap(), SimConfig::default());
        for name in PRESETS {
            let c = preset(name).unwrap();
            super::super::season::validate(&c).unwrap_or_else(|e| panic!("{name}: {e}"));
            // A preset survives its own TOML.
            let back =
                apply_toml(&SimConfig::default(), &to_toml(&c).unwrap(), Path::new("x")).unwrap();
            assert_eq!(back, c, "{name}");
            if name != "demo" {
                assert_ne!(c, SimConfig::default(), "{name}");
            }
        }
        let e = preset("ridged").unwrap_err().to_string();
        assert!(e.contains("ridged-rtk"), "{e}");
        let r = preset("rows-97").unwrap();
        assert!((r.layout.row_azimuth_rad.to_degrees() - 97.0).abs() < 1e-9);
    }

    #[test]
    fn toml_layers_over_the_preset_and_rejects_unknown_keys() {
        let base = preset("ridged-rtk").unwrap();
        let c = apply_toml(
            &base,
            "seed = 7\n[layout]\nridge_height_m = 0.2\n[drive]\nframe_offset_max_m = 0.1\n",
            Path::new("v.toml"),
        )
        .unwrap();
        assert_eq!(c.seed, 7);
        assert_eq!(c.layout.ridge_height_m, 0.2);
        // Untouched fields of a touched table keep the preset's values.
        assert_eq!(c.layout.row_azimuth_rad, base.layout.row_azimuth_rad);
        assert_eq!(c.drive.frame_offset_max_m, 0.1);
        assert_eq!(c.drive.accel_mps2, base.drive.accel_mps2);
        assert_eq!(c.gnss, base.gnss);
        for bad in [
            "[layout]\nridge_hieght_m = 0.2\n",
            "plots = \"six\"\n",
            "seed = ",
        ] {
            let e = apply_toml(&base, bad, Path::new("bad.toml"))
                .unwrap_err()
                .to_string();
            assert!(e.contains("bad.toml"), "{e}");
        }
    }
}
