//! `truth.json`: the simulator's ground truth for a season directory.
//!
//! Tests of the other stages read it with [`Truth::load`]. Layout (all lengths in metres,
//! angles in radians, dates ISO `YYYY-MM-DD`, stamps in ns since the Unix epoch, paths
//! relative to the season directory):
//!
//! ```text
//! { "version": 1, "seed": 1,
//!   "origin": { "lat0_deg", "lon0_deg", "alt0_m" },       // ENU origin of the field
//!   "row_azimuth_rad": 0.55,                             // rows' direction, CCW from east
//!   "planting_date": "2021-05-03",
//!   "camera": { "fx", "fy", "cx", "cy", "width", "height", "baseline_m" },
//!   "plots":  [ { "plot_id": "P01", "bed": 0, "area_m2", "plants",
//!                 "polygon_en": [[e, n] ×4], "polygon_lonlat": [[lon, lat] ×4],
//!                 "blight_onset": "2021-07-16" | null,
//!                 "role": "plot" | "sampling", "blight_kind": "browning" | … | null } ],
//!   "blight": [ { "plot_id", "onset_date", "onset_week",
//!                 "kind": "browning" | "wilting" | "defoliation" } ],
//!   "reference": { "date", "bag", "frames": [Frame] },   // bare soil
//!   "weeks": [ { "index", "date", "day_after_planting", "bag", "exposure",
//!                "plots": [ { "plot_id", "dm_g", "dm_g_m2", "net_area_m2", "canopy_volume_l", "plants",
//!                             "senescence", "blight", "canopy_height_m", "canopy_cover" } ],
//!                "frames": [Frame] } ],
//!   "samples": [ { "sample_id", "plot_id", "date", "split", "moving", "plants_removed",
//!                  "removed_dm_g", "removed_fresh_g", "removed_volume_l",
//!                  "removed_volume_in_view_l", "before_scan", "after_scan", "before": Frame, "after": Frame } ],
//!   "camera_height_m": 1.7,                              // nominal, above mean soil
//!   "sampling_dates": ["2021-08-11", …],
//!   "sample_sheets": ["samples/samples-2021-08-11.csv", …] | [],   // per-date sheets
//!   "gnss": { "model": "white" | "gauss-markov", "sigma_m", "tau_s" },
//!   "robot_part": null | { "boxes": [ { "cols": [c0, c1], "rows": [r0, r1], "depth_m" } ],
//!                          "color": [r, g, b] } }
//!
//! Frame = { "stamp_ns", "plot_id" | null, "east_m", "north_m", "up_m", "lat_deg",
//!           "lon_deg", "alt_m", "yaw_rad", "roll_rad", "pitch_rad",
//!           "enu_from_camera": [[r00, r01, r02], [r10, …], [r20, …]] }
//! ```
//!
//! - Fields after the first layout (`camera_height_m`, `sampling_dates`, `sample_sheets`,
//!   `gnss`, `robot_part`, a plot's `role` and `blight_kind`, a blight's `kind`, a plot-week's
//!   `canopy_height_m` and `canopy_cover`) have defaults, so older truth files still load
//!   (as the demo season: 1.7 m camera, white GNSS noise, browning blight, no robot part).
//! - Sampling plots (`role: "sampling"`, ids `X01`, …) are in `plots` but in no drive and in
//!   no week's `plots`: they are only ever scanned by their samples.
//! - `canopy_height_m` is the 95th percentile of the top surface's height above the soil
//!   over the plot cells the canopy covers; `canopy_cover` the share of plot cells whose top
//!   is more than 2 cm above the soil (defoliation opens gaps: cover falls).
//! - `dm_g` is the plot's plants' haulm dry matter that day (sampled plants are gone from
//!   the plot after their sampling date); `dm_g_m2` divides by `net_area_m2`, the polygon's
//!   area less the sampled plants' shares (each planted plant owns `1/N` of the polygon).
//! - `canopy_volume_l` and `removed_volume_l` are 2.5-D columns volumes (report section 3.4)
//!   of the pit-free top surface above the soil on a fine orthographic grid, over the plot
//!   polygon and over the removed plants' footprint respectively (see
//!   [`super::render::OrthoTop`]).
//! - A frame's pose: camera position in ENU (`up_m` above the origin's height) and WGS84
//!   (the GNSS antenna is taken to sit on the camera); `yaw_rad` is the direction the
//!   image top points to (the direction of travel), CCW from east, as in
//!   [`crate::frame::Heading`]; `enu_from_camera` rotates optical-frame vectors (x right,
//!   y down, z forward) into ENU.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::RobotPart;
use super::plant::BlightKind;
use super::season::GnssNoise;
use crate::frame::Intrinsics;
use crate::geo::LocalFrame;
use crate::{Error, Result};

/// The whole truth of a simulated season.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Truth {
    /// Layout version of this file.
    pub version: u32,
    /// The seed that made the season.
    pub seed: u64,
    /// The ENU origin of the field.
    pub origin: LocalFrame,
    /// Direction of the rows, radians CCW from east.
    pub row_azimuth_rad: f64,
    /// Planting date.
    pub planting_date: String,
    /// The camera intrinsics written to every `camera_info`.
    pub camera: Intrinsics,
    /// Every plot.
    pub plots: Vec<PlotTruth>,
    /// The blighted plots.
    pub blight: Vec<BlightTruth>,
    /// The bare-soil reference drive.
    pub reference: DriveTruth,
    /// The weekly drives, in date order.
    pub weeks: Vec<WeekTruth>,
    /// The destructive samples.
    pub samples: Vec<SampleTruth>,
    /// Nominal camera height above the mean soil level, m.
    #[serde(default = "default_camera_height")]
    pub camera_height_m: f64,
    /// The sampling dates planned (a date may have no sample if the plots ran out).
    #[serde(default)]
    pub sampling_dates: Vec<String>,
    /// Per-date sample sheets written besides `samples/samples.csv`, relative to the season
    /// directory.
    #[serde(default)]
    pub sample_sheets: Vec<String>,
    /// The GNSS noise the fixes carry.
    #[serde(default)]
    pub gnss: GnssNoise,
    /// The static robot part painted into every frame, if any.
    #[serde(default)]
    pub robot_part: Option<RobotPart>,
}

fn default_camera_height() -> f64 {
    super::CAMERA_HEIGHT_M
}

fn default_role() -> String {
    "plot".to_string()
}

/// One plot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlotTruth {
    /// Plot id, as in `plots.geojson`.
    pub plot_id: String,
    /// Bed (drive pass) index.
    pub bed: usize,
    /// Polygon area, m².
    pub area_m2: f64,
    /// Plants planted in it.
    pub plants: usize,
    /// Corners in ENU (east, north), counter-clockwise.
    pub polygon_en: Vec<[f64; 2]>,
    /// Corners in WGS84 (lon, lat).
    pub polygon_lonlat: Vec<[f64; 2]>,
    /// First day of blight, if the plot gets it.
    pub blight_onset: Option<String>,
    /// `plot` (monitored) or `sampling` (destructive samples only; never in a drive).
    #[serde(default = "default_role")]
    pub role: String,
    /// How its blight shows, if it gets it.
    #[serde(default)]
    pub blight_kind: Option<BlightKind>,
}

/// A blighted plot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BlightTruth {
    /// Plot id.
    pub plot_id: String,
    /// First day of infection.
    pub onset_date: String,
    /// Index into `weeks` of the first weekly drive after onset.
    pub onset_week: usize,
    /// How it shows.
    #[serde(default)]
    pub kind: BlightKind,
}

/// A drive (one bag) and its frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DriveTruth {
    /// Date of the drive.
    pub date: String,
    /// The bag, relative to the season directory.
    pub bag: String,
    /// Each frame's true pose.
    pub frames: Vec<FrameTruth>,
}

/// One weekly drive with the plots' truth that day.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WeekTruth {
    /// 0-based week index.
    pub index: usize,
    /// Date of the drive.
    pub date: String,
    /// Days after planting.
    pub day_after_planting: i64,
    /// The bag, relative to the season directory.
    pub bag: String,
    /// The auto-exposure gain that week (1 = nominal).
    pub exposure: f64,
    /// Each plot that day.
    pub plots: Vec<PlotWeekTruth>,
    /// Each frame's true pose.
    pub frames: Vec<FrameTruth>,
}

/// A plot on a weekly date.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlotWeekTruth {
    /// Plot id.
    pub plot_id: String,
    /// Haulm dry matter of the plot's standing plants, g.
    pub dm_g: f64,
    /// `dm_g` per m² of the plot's unsampled area: each planted plant owns `1/N` of the
    /// polygon, and a sampled plant's share leaves the area with it (so a harvest does not
    /// read as a collapse). Before any sampling this is `dm_g` over the polygon's area.
    pub dm_g_m2: f64,
    /// The unsampled area `dm_g_m2` divides by, m².
    #[serde(default)]
    pub net_area_m2: f64,
    /// Columns volume of the canopy above the soil over the plot polygon, litres.
    pub canopy_volume_l: f64,
    /// Plants standing (planted minus sampled).
    pub plants: usize,
    /// Mean senescence of its plants, 0..1.
    pub senescence: f64,
    /// Mean blight infection of its plants, 0..1.
    pub blight: f64,
    /// 95th percentile of the canopy's height above the soil over the covered cells, m.
    #[serde(default)]
    pub canopy_height_m: f64,
    /// Share of the polygon's cells with canopy more than 2 cm above the soil, 0..1.
    #[serde(default)]
    pub canopy_cover: f64,
}

/// A destructive sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SampleTruth {
    /// Sample id, as in `samples.csv`.
    pub sample_id: String,
    /// The plot the plants were cut from.
    pub plot_id: String,
    /// Sampling date.
    pub date: String,
    /// `train` (first sampling date) or `test` (second).
    pub split: String,
    /// Whether the robot moved between the before and after frames.
    pub moving: bool,
    /// Plants cut.
    pub plants_removed: usize,
    /// Their dry matter, g.
    pub removed_dm_g: f64,
    /// Their fresh weight, g.
    pub removed_fresh_g: f64,
    /// Columns volume of (before − after) over the removed plants' footprint, litres.
    pub removed_volume_l: f64,
    /// The same over the cells both frames see ([`super::render::OrthoTop::difference_in_view_l`]):
    /// what the pipeline can measure. Equal to `removed_volume_l` where the view holds the
    /// whole plant (the 1.7 m mount); less for a low camera. `None` in older truth files.
    #[serde(default)]
    pub removed_volume_in_view_l: Option<f64>,
    /// Before bag, relative to the season directory.
    pub before_scan: String,
    /// After bag, relative to the season directory.
    pub after_scan: String,
    /// Pose of the before frame.
    pub before: FrameTruth,
    /// Pose of the after frame.
    pub after: FrameTruth,
}

/// The true pose of one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameTruth {
    /// `header.stamp`, ns.
    pub stamp_ns: i64,
    /// The plot the capture was meant for (`None` for none).
    pub plot_id: Option<String>,
    /// Camera east of the origin, m.
    pub east_m: f64,
    /// Camera north of the origin, m.
    pub north_m: f64,
    /// Camera above the origin's height, m.
    pub up_m: f64,
    /// Camera latitude.
    pub lat_deg: f64,
    /// Camera longitude.
    pub lon_deg: f64,
    /// Camera ellipsoidal height, m.
    pub alt_m: f64,
    /// Direction of the image top (= travel), CCW from east.
    pub yaw_rad: f64,
    /// Roll about the travel direction (right side down positive).
    pub roll_rad: f64,
    /// Pitch about the right axis (nose up positive).
    pub pitch_rad: f64,
    /// Rotation ENU ← camera optical frame, row-major.
    pub enu_from_camera: [[f64; 3]; 3],
}

impl Truth {
    /// Read `truth.json`.
    ///
    /// # Errors
    /// The file cannot be read or is not a truth file of this layout.
    pub fn load(path: &Path) -> Result<Truth> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        serde_json::from_str(&text)
            .map_err(|e| Error::input(path, format!("not a truth file: {e}")))
    }

    /// Write `truth.json` (pretty-printed).
    ///
    /// # Errors
    /// The file cannot be written.
    pub fn save(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| Error::Other(format!("serialising truth: {e}")))?;
        std::fs::write(path, text).map_err(|e| Error::io(path, e))
    }

    /// The true pose of the frame stamped `stamp_ns` (weekly, reference or sample frames).
    pub fn frame(&self, stamp_ns: i64) -> Option<&FrameTruth> {
        self.weeks
            .iter()
            .flat_map(|w| &w.frames)
            .chain(&self.reference.frames)
            .chain(self.samples.iter().flat_map(|s| [&s.before, &s.after]))
            .find(|f| f.stamp_ns == stamp_ns)
    }
}

impl FrameTruth {
    /// Camera → ENU (the truth's origin), homogeneous.
    pub fn camera_to_enu(&self) -> nalgebra::Matrix4<f64> {
        let mut m = nalgebra::Matrix4::identity();
        for i in 0..3 {
            for j in 0..3 {
                m[(i, j)] = self.enu_from_camera[i][j];
            }
        }
        m[(0, 3)] = self.east_m;
        m[(1, 3)] = self.north_m;
        m[(2, 3)] = self.up_m;
        m
    }
}

/// The true transform from `scan`'s ground frame to `reference`'s, given each frame's
/// camera → ground transform as the pipeline fitted it (row-major homogeneous): what a
/// perfect registration returns, whatever the ground planes' own errors.
pub fn true_reference_from_scan(
    scan: &FrameTruth,
    reference: &FrameTruth,
    grounds: &[[[f64; 4]; 4]; 2],
) -> nalgebra::Matrix4<f64> {
    let m = |g: &[[f64; 4]; 4]| nalgebra::Matrix4::from_fn(|i, j| g[i][j]);
    let inv = |a: nalgebra::Matrix4<f64>| a.try_inverse().unwrap_or(a);
    m(&grounds[1]) * inv(reference.camera_to_enu()) * scan.camera_to_enu() * inv(m(&grounds[0]))
}
