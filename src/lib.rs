//! # haulm
//!
//! Season-long potato growth monitoring from MultiSense S21 stereo scans.
//!
//! A field robot records ROS 2 bags (MCAP) of potato plots every week. haulm keeps a
//! georeferenced archive of them plus a bare-soil reference scan per plot, and runs the
//! difference/volume pipeline of the Blightmanager report (Mortensen, Gyldengren & Gislum)
//! between each weekly scan and its plot's reference. Out come weekly dry-matter estimates,
//! growth rates and deceleration flags; destructive samples refit the volume → dry-matter
//! calibration as they arrive.
//!
//! ```text
//!  S21 bag (.mcap) ──bag──► Frame ──pipeline (pure)──► change cloud, volumes, QA
//!        │                                                  │
//!        └──archive (SQLite + bags/<sha256>.mcap) ◄─────────┤
//!                 │                                         │
//!          calibration (samples → versioned model)   season (weekly estimates, flags)
//!                 └──────────────► report (HTML + charts), export (CSV, GeoJSON)
//! ```
//!
//! | module | owns | may do I/O |
//! |---|---|---|
//! | [`frame`] | the `Frame` every stage consumes | no |
//! | [`geo`] | WGS84 ↔ local metres, plot polygons, camera ground pose | no |
//! | [`bag`] | ROS 2 CDR messages, MCAP reading/writing, frame assembly | yes (bags) |
//! | [`sim`] | the synthetic field, plants, stereo rendering, simulated seasons | writes bags |
//! | [`pipeline`] | report sections 3.1–3.4, one module per stage | **no** |
//! | [`archive`] | the SQLite archive, migrations, plots, ingest | yes |
//! | [`canopy`] | a cut's share of the standing canopy from its own scans; plants a cut took | no |
//! | [`calibration`] | samples, LOOCV hyper-parameter search, versioned fits | via archive |
//! | [`season`] | weekly estimates, growth rates, deceleration flags | via archive |
//! | [`report`] | HTML reports, charts, CSV/GeoJSON exports | writes files |
//! | [`commands`] | one file per CLI verb | yes |
//!
//! Exit codes: 0 all went well; 1 an error, or some input failed (each named on stderr);
//! 2 usage error.

pub mod archive;
pub mod bag;
pub mod calibration;
pub mod canopy;
pub mod cli;
pub mod commands;
pub mod error;
pub mod frame;
pub mod geo;
pub mod pipeline;
pub mod report;
pub mod season;
pub mod sim;

pub use error::{Error, Result};

/// The version recorded with every run, calibration and estimate.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
