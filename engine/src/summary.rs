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
    #[error("{path}: cannot write the summary")]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: ocellus_files::OutputError,
    },
}

/// Writes `value` as pretty JSON with a final newline to `path`.
pub fn write_json(path: &Path, value: &impl Serialize) -> Result<(), SummaryError> {
    let json = serde_json::to_string_pretty(value).map_err(|source| SummaryError::Render {
        path: path.to_owned(),
        source,
    })?;
    let json = json + "\n";
    ocellus_files::write(path, json.as_bytes(), ocellus_files::Replace::Yes).map_err(|source| {
        SummaryError::Write {
            path: path.to_owned(),
            source,
        }
    })
}
