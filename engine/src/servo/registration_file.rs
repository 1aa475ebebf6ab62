//! The registration file: a camera-to-robot registration ([`RobotFromWorld`]) on disk, as
//! `ocellus servo cartesian --save-registration FILE` writes it and a rig's `[servo]`
//! section reads it (`docs/SERVO.md`, "The registration file").
//!
//! ```toml
//! # p_robot = rotation · p_world + translation_m
//! format = "ocellus-registration"
//! version = 1
//! rotation = [[0.8, 0.6, 0.0], [-0.6, 0.8, 0.0], [0.0, 0.0, 1.0]]   # world → robot, rows
//! translation_m = [0.31, -0.12, -0.75]
//! rms_mm = 0.31          # optional: the fit's residual
//! points = 8             # optional: pairs it was fitted from
//! ```
//!
//! Loading checks every number: finite, the rotation orthonormal to 1e-6 and right-handed
//! (a mirrored or scaled matrix is a wrong file, not something to "fix"), the translation
//! under 1 km. Errors name the file and the field.

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

use crate::servo::registration::RobotFromWorld;

/// The `format` key's value.
pub const FORMAT: &str = "ocellus-registration";
/// The version this code reads and writes.
pub const VERSION: u32 = 1;
/// Largest `|RᵀR − I|` entry accepted.
pub const ORTHONORMAL_TOLERANCE: f64 = 1e-6;

/// What the file holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegistrationFile {
    /// Always [`FORMAT`].
    pub format: String,
    /// Always [`VERSION`].
    pub version: u32,
    /// World → robot rotation, row by row.
    pub rotation: [[f64; 3]; 3],
    /// The world origin in the robot frame, m.
    pub translation_m: [f64; 3],
    /// The fit's RMS residual, mm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rms_mm: Option<f64>,
    /// Pairs the fit used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub points: Option<u32>,
}

/// Why a registration file was refused.
#[derive(Debug, thiserror::Error)]
pub enum RegistrationFileError {
    /// Reading or writing failed.
    #[error("{path}: cannot {operation}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What was attempted (`read`, `write`, `rename into place`).
        operation: &'static str,
        /// The system's error.
        #[source]
        source: std::io::Error,
    },
    /// Not TOML of this layout.
    #[error("{path}: not a registration file")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's error (names the key and line).
        #[source]
        source: Box<toml::de::Error>,
    },
    /// The registration could not be serialised (a bug, not a user error).
    #[error("{path}: cannot serialise the registration")]
    Serialise {
        /// The file.
        path: PathBuf,
        /// The serialiser's error.
        #[source]
        source: toml::ser::Error,
    },
    /// A field's value is refused.
    #[error("{path}: {field} = {value}: {reason}")]
    Field {
        /// The file.
        path: PathBuf,
        /// The field, e.g. `rotation[1][2]`.
        field: String,
        /// Its value.
        value: String,
        /// Why.
        reason: String,
    },
}

impl RegistrationFile {
    /// The file's contents for `t` (with the fit's figures when known).
    pub fn of(t: &RobotFromWorld, rms_mm: Option<f64>, points: Option<u32>) -> Self {
        let m = t.r_robot_world.matrix();
        RegistrationFile {
            format: FORMAT.into(),
            version: VERSION,
            rotation: [
                [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
                [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
                [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
            ],
            translation_m: t.t_robot_world.into(),
            rms_mm,
            points,
        }
    }

    /// Writes it (with a comment saying what it is), atomically: into `<path>.tmp`, then
    /// renamed over `path`, so a reader never sees half a file and a failed write leaves
    /// the previous registration in place.
    pub fn save(&self, path: &Path) -> Result<(), RegistrationFileError> {
        let io = |operation, source| RegistrationFileError::Io {
            path: path.to_owned(),
            operation,
            source,
        };
        let body = toml::to_string(self).map_err(|source| RegistrationFileError::Serialise {
            path: path.to_owned(),
            source,
        })?;
        let text = format!(
            "# Ocellus camera-to-robot registration (docs/SERVO.md):\n\
             # p_robot = rotation · p_world + translation_m (metres; rotation row by row)\n{body}"
        );
        let mut tmp = path.as_os_str().to_owned();
        tmp.push(".tmp");
        let tmp = PathBuf::from(tmp);
        std::fs::write(&tmp, text).map_err(|e| io("write", e))?;
        std::fs::rename(&tmp, path).map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            io("rename into place", e)
        })
    }

    /// Reads and checks `path` (see the module docs).
    pub fn load(path: &Path) -> Result<RobotFromWorld, RegistrationFileError> {
        let text = ocellus_files::read_bounded(path, ocellus_files::MAX_CONFIG_BYTES).map_err(
            |source| RegistrationFileError::Io {
                path: path.to_owned(),
                operation: "read",
                source,
            },
        )?;
        Self::parse(path, &text)
    }

    /// Checks `text` (the contents of `path`, which only names it in errors).
    pub fn parse(path: &Path, text: &str) -> Result<RobotFromWorld, RegistrationFileError> {
        let f: RegistrationFile =
            toml::from_str(text).map_err(|e| RegistrationFileError::Parse {
                path: path.to_owned(),
                source: Box::new(e),
            })?;
        f.transform(path)
    }

    /// The transform, checked (errors name `path`).
    pub fn transform(&self, path: &Path) -> Result<RobotFromWorld, RegistrationFileError> {
        let bad = |field: String, value: String, reason: &str| RegistrationFileError::Field {
            path: path.to_owned(),
            field,
            value,
            reason: reason.into(),
        };
        if self.format != FORMAT {
            return Err(bad(
                "format".into(),
                format!("{:?}", self.format),
                "must be \"ocellus-registration\"",
            ));
        }
        if self.version != VERSION {
            return Err(bad(
                "version".into(),
                self.version.to_string(),
                "this Ocellus reads version 1",
            ));
        }
        for (i, row) in self.rotation.iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                if !v.is_finite() {
                    return Err(bad(
                        format!("rotation[{i}][{j}]"),
                        v.to_string(),
                        "not finite",
                    ));
                }
            }
        }
        for (i, v) in self.translation_m.iter().enumerate() {
            if !(v.is_finite() && v.abs() < 1000.0) {
                return Err(bad(
                    format!("translation_m[{i}]"),
                    v.to_string(),
                    "must be finite and under 1000 m",
                ));
            }
        }
        if let Some(r) = self.rms_mm
            && !(r.is_finite() && r >= 0.0)
        {
            return Err(bad("rms_mm".into(), r.to_string(), "must be ≥ 0"));
        }
        let r = &self.rotation;
        let m = Matrix3::new(
            r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2],
        );
        let off = (m.transpose() * m - Matrix3::identity()).abs().max();
        if off > ORTHONORMAL_TOLERANCE {
            return Err(bad(
                "rotation".into(),
                format!("{r:?}"),
                &format!(
                    "not a rotation: |RᵀR − I| reaches {off:.2e} (> {ORTHONORMAL_TOLERANCE:.0e}); \
                     write the matrix with full precision"
                ),
            ));
        }
        if m.determinant() < 0.0 {
            return Err(bad(
                "rotation".into(),
                format!("{r:?}"),
                "a reflection (determinant −1), not a rotation: is one axis flipped?",
            ));
        }
        Ok(RobotFromWorld::new(
            Rotation3::from_matrix_unchecked(m),
            Vector3::from(self.translation_m),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Unit;

    fn sample() -> RobotFromWorld {
        RobotFromWorld::new(
            Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::new(0.2, -0.3, 1.0)), 0.4),
            Vector3::new(0.31, -0.12, -0.75),
        )
    }

    #[test]
    fn save_and_load_give_the_same_transform() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("reg.toml");
        let t = sample();
        RegistrationFile::of(&t, Some(0.3), Some(8))
            .save(&path)
            .unwrap();
        let back = RegistrationFile::load(&path).unwrap();
        let p = Vector3::new(0.5, -1.0, 1.2);
        assert!((back.point(&p) - t.point(&p)).norm() < 1e-12);
        assert!(back.rotation_error_rad(&t) < 1e-12);
    }

    #[test]
    fn bad_files_are_refused_naming_the_field() {
        let path = Path::new("reg.toml");
        let good = toml::to_string(&RegistrationFile::of(&sample(), None, None)).unwrap();
        let cases = [
            (good.replace("version = 1", "version = 2"), "version = 2"),
            (
                good.replace("ocellus-registration", "anipose"),
                "format = \"anipose\"",
            ),
            (
                "format = \"ocellus-registration\"\nversion = 1\nrotation = [[2.0, 0.0, 0.0], \
                 [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]\ntranslation_m = [0.0, 0.0, 0.0]\n"
                    .into(),
                "not a rotation",
            ),
            (
                "format = \"ocellus-registration\"\nversion = 1\nrotation = [[-1.0, 0.0, 0.0], \
                 [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]\ntranslation_m = [0.0, 0.0, 0.0]\n"
                    .into(),
                "reflection",
            ),
            (
                "format = \"ocellus-registration\"\nversion = 1\nrotation = [[1.0, 0.0, 0.0], \
                 [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]\ntranslation_m = [0.0, nan, 0.0]\n"
                    .into(),
                "translation_m[1] = NaN",
            ),
            (
                "format = \"ocellus-registration\"\nversion = 1\nrotation = [[1.0, 0.0, 0.0], \
                 [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]\n"
                    .into(),
                "translation_m",
            ),
            (format!("{good}colour = 3\n"), "colour"),
        ];
        for (text, needle) in cases {
            let e =
                ocellus_testkit::error_chain(&RegistrationFile::parse(path, &text).unwrap_err());
            assert!(e.starts_with("reg.toml: "), "{e}");
            assert!(e.contains(needle), "{needle:?} not in {e}");
        }
        assert!(RegistrationFile::parse(path, &good).is_ok());
        let e = RegistrationFile::load(Path::new("/nonexistent/reg.toml")).unwrap_err();
        assert!(e.to_string().starts_with("/nonexistent/reg.toml: "), "{e}");
    }
}
