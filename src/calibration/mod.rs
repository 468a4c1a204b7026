//! Destructive-sample calibration: volume → dry matter, versioned (report section 4).
#![deny(clippy::print_stdout, clippy::print_stderr)]

pub mod loocv;
pub mod ols;
pub mod search;
pub mod stats;
