//! Generated rigs: the demo and the servo experiments describe their rig as a typed
//! [`RigFile`] and a [`Calibration`], like a user's rig on disk, and run it through the
//! same [`Rig::load`] and the same launcher. The files go into a directory the user named
//! (`--rig-dir`, kept) or into a fresh private temporary directory (mode 0700, an
//! unpredictable name), removed when the run ends.

use std::path::{Path, PathBuf};

use ocellus_triangulate::calibration_file::{Calibration, CalibrationError};

use crate::rig::{Rig, RigError, RigFile};

/// Errors of writing a generated rig.
#[derive(Debug, thiserror::Error)]
pub enum GeneratedRigError {
    /// The directory could not be created.
    #[error("{dir}: cannot create the rig directory: {source}")]
    Dir {
        /// The directory.
        dir: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The calibration file could not be written.
    #[error(transparent)]
    Calibration(#[from] Box<CalibrationError>),
    /// The rig file could not be rendered.
    #[error("rig file: {0}")]
    Render(#[from] toml::ser::Error),
    /// The rig file could not be written.
    #[error("{file}: cannot write the generated rig")]
    Write {
        /// The rig file.
        file: PathBuf,
        /// Why.
        #[source]
        source: ocellus_files::OutputError,
    },
    /// The written rig does not load (a bug in the generator).
    #[error(transparent)]
    Rig(#[from] Box<RigError>),
}

/// A generated rig on disk, loaded; `temp_dir` is `Some` when the directory is the run's
/// own temporary one (hand it to [`crate::launch::Launch::start_in`]).
#[derive(Debug)]
pub struct GeneratedRig {
    /// The loaded rig.
    pub rig: Rig,
    /// The private temporary directory holding it, if no directory was named.
    pub temp_dir: Option<tempfile::TempDir>,
}

/// Writes `calibration.toml` and `rig.toml` (with `header`, a `#` comment, on top) into
/// `dir`, or into a new private temporary directory `ocellus-<label>-XXXXXX` when `dir` is
/// `None`, and loads the rig. `rig.calibration` must be `calibration.toml`.
pub fn write(
    dir: Option<&Path>,
    label: &str,
    header: &str,
    calibration: &Calibration,
    rig: &RigFile,
) -> Result<GeneratedRig, GeneratedRigError> {
    let (dir, temp_dir) = match dir {
        Some(d) => {
            std::fs::create_dir_all(d).map_err(|source| GeneratedRigError::Dir {
                dir: d.to_owned(),
                source,
            })?;
            (d.to_owned(), None)
        }
        None => {
            use std::os::unix::fs::PermissionsExt;
            let t = tempfile::Builder::new()
                .prefix(&format!("ocellus-{label}-"))
                .permissions(std::fs::Permissions::from_mode(0o700))
                .tempdir()
                .map_err(|source| GeneratedRigError::Dir {
                    dir: std::env::temp_dir(),
                    source,
                })?;
            (t.path().to_owned(), Some(t))
        }
    };
    calibration
        .save(dir.join(&rig.calibration))
        .map_err(Box::new)?;
    let file = dir.join("rig.toml");
    let text = format!("{header}\n{}", toml::to_string_pretty(rig)?);
    // Never through a symlink planted in a shared `--rig-dir`: the link is replaced.
    ocellus_files::write(&file, text.as_bytes(), ocellus_files::Replace::Yes).map_err(
        |source| GeneratedRigError::Write {
            file: file.clone(),
            source,
        },
    )?;
    Ok(GeneratedRig {
        rig: Rig::load(&file).map_err(Box::new)?,
        temp_dir,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_camera_rig() -> (RigFile, Calibration) {
        let rig: RigFile = toml::from_str(
            "name = \"gen\"\ncalibration = \"calibration.toml\"\n\
             [[cameras]]\nname = \"cam0\"\nsource = { kind = \"synthetic\" }\n\
             [[cameras]]\nname = \"cam1\"\nsource = { kind = \"synthetic\" }\n",
        )
        .unwrap();
        let calibration = Calibration {
            cameras: crate::sim::cameras::demo_cameras(2).unwrap(),
            metadata: Default::default(),
        };
        (rig, calibration)
    }

    #[test]
    fn a_generated_rig_loads_and_its_private_directory_goes_with_it() {
        let (rig, calibration) = two_camera_rig();
        let g = write(None, "test", "# generated", &calibration, &rig).unwrap();
        let dir = g.rig.path().parent().unwrap().to_owned();
        assert!(
            std::fs::read_to_string(g.rig.path())
                .unwrap()
                .starts_with("# generated\n")
        );
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(&dir).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o700, "{}", dir.display());
        assert_eq!(g.rig.file(), &rig);
        drop(g);
        assert!(!dir.exists());
    }

    #[test]
    fn a_symlink_planted_in_the_rig_dir_is_replaced_not_followed() {
        // `demo --rig-dir` into a shared directory holding `rig.toml -> victim` used to
        // overwrite the victim (a root-owned 0600 file became the generated rig).
        let (rig, calibration) = two_camera_rig();
        let dir = tempfile::tempdir().unwrap();
        let victim = dir.path().join("victim");
        std::fs::write(&victim, "precious\n").unwrap();
        for name in ["rig.toml", "calibration.toml"] {
            std::os::unix::fs::symlink(&victim, dir.path().join(name)).unwrap();
        }
        let g = write(Some(dir.path()), "test", "# generated", &calibration, &rig).unwrap();
        assert_eq!(std::fs::read_to_string(&victim).unwrap(), "precious\n");
        assert!(
            !std::fs::symlink_metadata(g.rig.path())
                .unwrap()
                .file_type()
                .is_symlink()
        );
    }
}
