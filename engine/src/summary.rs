//! Summary files (`--summary FILE.json`): every command's typed summary, written the same
//! way.

use std::path::{Path, PathBuf};

use serde::Serialize;

/// A summary file could not be written.
#[derive(Debug, thiserror::Error)]
pub enum SummaryError {
    /// Rendering the JSON failed.
    #[error("{path}: {source}")]
    Render {
        /// The file.
        path: PathBuf,
        /// Why.
        source: serde_json::Error,
    },
    /// Writing the file failed.
    #[error("{path}: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
}

/// Writes `value` as pretty JSON with a final newline to `path`.
pub fn write_json(path: &Path, value: &impl Serialize) -> Result<(), SummaryError> {
    let json = serde_json::to_string_pretty(value).map_err(|source| SummaryError::Render {
        path: path.to_owned(),
        source,
    })?;
    std::fs::write(path, json + "\n").map_err(|source| SummaryError::Write {
        path: path.to_owned(),
        source,
    })
}
