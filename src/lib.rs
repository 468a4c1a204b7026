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
//! The layers, bottom to top, one folder (or file) each; a module uses only the layers
//! below it (`tests/layers.rs` checks, and that this table names every module once):
//!
//! | module | job | may do I/O |
//! |---|---|---|
//! | [`error`] | the one error type every layer returns, naming the file and the reason | no |
//! | [`geo`] | WGS84 ↔ local metres, polygons (area, containment, clipping), camera ground pose | no |
//! | [`frame`] | the `Frame` every stage consumes | no |
//! | [`stats`] | the small statistics every layer shares (median) | no |
//! | [`bag`] | ROS 2 CDR messages, MCAP and rosbag2 reading/writing, frame assembly | yes (bags) |
//! | [`sim`] | the synthetic field, plants, stereo rendering, simulated seasons | writes bags |
//! | [`pipeline`] | report sections 3.1–3.4, one module per stage | **no** |
//! | [`canopy`] | standing canopy measured: a frame against its bare-soil reference (register → level → plot → volume → predict), a cut's share from its own scans | no |
//! | [`archive`] | the SQLite archive: migrations, plots, bags, frames, runs | yes |
//! | [`calibration`] | samples, LOOCV hyper-parameter search, versioned fits, their store | via archive |
//! | [`season`] | weekly estimates, growth rates, deceleration flags, their store | via archive |
//! | [`report`] | HTML reports, charts, CSV/GeoJSON/GeoPackage exports, drawn from the stores | writes files |
//! | [`commands`], [`cli`] | one file per CLI verb: parse, call the library, print | yes |
//!
//! Exit codes: 0 all went well; 1 an error, nothing done (the message names the file or
//! archive and the reason); 2 usage; 3 done, but some inputs failed or frames were
//! rejected (each named on stderr).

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
pub mod stats;

pub use error::{Error, Result};

/// The version recorded with every run, calibration and estimate.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
