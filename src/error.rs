//! The crate-wide error type.
//!
//! Every error a person sees names the file (or the thing) and the reason in one line, so
//! `haulm` can print `error: <display>` and go on with the next input.

use std::path::PathBuf;

/// Shorthand for results carrying [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What can go wrong in haulm.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A bag could not be read or is not an S21 bag haulm understands.
    #[error("{}: {reason}", path.display())]
    Bag {
        /// The bag.
        path: PathBuf,
        /// Why, in words.
        reason: String,
    },
    /// A user file (GeoJSON, CSV, TOML parameters) is malformed.
    #[error("{}: {reason}", path.display())]
    Input {
        /// The file.
        path: PathBuf,
        /// Why, with line/column or feature where known.
        reason: String,
    },
    /// A message payload could not be decoded (no file known at this level).
    #[error("{0}")]
    Decode(String),
    /// The pipeline could not produce a result for these frames.
    #[error("pipeline: {0}")]
    Pipeline(String),
    /// The archive is missing, too new, or inconsistent.
    #[error("archive {}: {reason}", path.display())]
    Archive {
        /// The archive directory or database.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// An I/O error on a named file.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A calibration could not be fitted or applied (too few samples, equal volumes, …).
    #[error("calibration: {0}")]
    Calibration(String),
    /// SQLite said no.
    #[error("database: {0}")]
    Sqlite(#[from] rusqlite::Error),
    /// Anything else, already phrased for a person.
    #[error("{0}")]
    Other(String),
}

impl Error {
    /// An error about a bag.
    pub fn bag(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        Error::Bag {
            path: path.into(),
            reason: reason.into(),
        }
    }
    /// An error about a user input file.
    pub fn input(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        Error::Input {
            path: path.into(),
            reason: reason.into(),
        }
    }
    /// An I/O error on a named file.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}
