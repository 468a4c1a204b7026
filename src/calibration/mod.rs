//! calibration (being built).
