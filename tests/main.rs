//! The one integration-test binary (see Cargo.toml): each module is one area.

mod common;

mod archive;
mod bag;
mod bonirob;
mod calibration;
mod cli;
mod formats;
mod layers;
mod pipeline;
mod refit;
mod report;
mod season;
mod sim;
