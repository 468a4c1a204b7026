//! bag (being built).
