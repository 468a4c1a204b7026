//! Integration tests: season.
