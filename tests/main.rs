//! The one integration-test binary (see Cargo.toml): each module is one area.

mod cli;
mod common;
