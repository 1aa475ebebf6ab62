//! Read and write the anipose/aniposelib `calibration.toml` layout, so that rigs move
//! between Ocellus, anipose, FreeMoCap and OpenCV tools unchanged.
//!
//! # Layout
//!
//! ```toml
//! [cam_0]
//! name = "A"                                   # string (an integer is read as its digits)
//! size = [1280, 720]                           # [width, height], pixels
//! matrix = [[1000.0, 0.0, 640.5], [0.0, 1001.7, 360.25], [0.0, 0.0, 1.0]]   # K
//! distortions = [-0.21, 0.053, 0.0, -0.0007, 1e-7]   # OpenCV k1, k2, p1, p2, k3
//! rotation = [0.0003690, 0.0896236, -0.0822413]      # Rodrigues, world→camera
//! translation = [-0.8905918, -0.4546707, -0.9916465] # x_cam = R · x_world + t
//!
//! [metadata]                                   # free-form; kept as is
//! adjusted = false
//! error = 0.41234
//! ```
//!
//! Cameras are the `[cam_N]` sections in numeric order of `N` (`cam_10` after `cam_9`;
//! gaps are allowed and closed on writing). Floats are written in their shortest form that
//! parses back to the same bits, and a pose keeps the Rodrigues vector it was read with,
//! so read → write → read is bit-exact and a file written by aniposelib is rewritten with
//! the same numbers.
//!
//! # What aniposelib 0.8 writes and reads, and what this reader does about it
//!
//! - `CameraGroup.dump` writes `cam_0 … cam_{n−1}` then `[metadata]` (always, possibly
//!   empty), with the Python `toml` package (`[ 1.0, 2.0,]` arrays, floats as `repr`).
//! - `name` goes through `str()`, so it is always a string there; other tools write
//!   integers, which are read as their decimal digits.
//! - `size` is whatever the caller stored: Python ints normally, floats after
//!   `resize_camera`, and numpy integers, which the `toml` package writes as *strings*
//!   (`"np.int64(640)"` with numpy 2, `"640"` before). All of these are read when they
//!   hold a whole positive number; a fractional size is an error. We write integers.
//! - `distortions` has 5 entries for `Camera`. A 4-entry list is read as OpenCV does
//!   (`k1, k2, p1, p2`, with `k3 = 0`); 8-, 12- and 14-entry OpenCV lists are read only if
//!   the extra rational/thin-prism/tilt terms are all zero, since the model here has
//!   none. We always write 5.
//! - `fisheye = true` marks a `FisheyeCamera` (4 Kannala–Brandt coefficients): rejected,
//!   this model is not supported. `fisheye = false` is accepted and not written back.
//! - `CameraGroup.load` takes every top-level key but `metadata` as a camera, in
//!   *lexicographic* order (`cam_10` before `cam_2`), so with more than ten cameras
//!   aniposelib's camera order differs from the order written; match cameras by name.
//!   Here any other top-level key or any unknown camera field is an error rather than
//!   silently dropped.
//! - The skew entry `K[0][1]` is used by this camera model; OpenCV's `projectPoints`, and
//!   so aniposelib, ignores it. Files from OpenCV calibrations have zero skew.
//! - The Python `toml` package reads `-0.0` as `0.0`.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::Path;

use nalgebra::{Matrix3, Vector3};
use toml::{Table, Value};

use crate::camera::{CameraError, CameraModel, Intrinsics, Pose};
use crate::distortion::Distortion;

/// Name of the free-form metadata section.
pub const METADATA_SECTION: &str = "metadata";

/// Prefix of the camera sections: `cam_0`, `cam_1`, …
pub const CAMERA_SECTION_PREFIX: &str = "cam_";

/// The fields of a camera section, in the order they are written.
pub const CAMERA_FIELDS: [&str; 6] = [
    "name",
    "size",
    "matrix",
    "distortions",
    "rotation",
    "translation",
];

/// The optional aniposelib field marking a fisheye camera.
pub const FISHEYE_FIELD: &str = "fisheye";

/// The file name used in errors from [`Calibration::to_toml_string`], which has no file.
pub const UNSAVED_FILE: &str = "<unsaved calibration>";

/// Longest rendering of a bad value quoted in an error message.
const MAX_QUOTED_VALUE_CHARS: usize = 80;

/// Errors from reading or writing a calibration file. Each names the file, and where it
/// applies the `[section]`, the field and the offending value.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    /// The file could not be read.
    #[error("{file}: cannot read the calibration file: {source}")]
    Read {
        /// The file.
        file: String,
        /// Why.
        source: std::io::Error,
    },
    /// The file could not be written.
    #[error("{file}: cannot write the calibration file")]
    Write {
        /// The file.
        file: String,
        /// Why (names the file or its temporary file, and keeps the system's error).
        #[source]
        source: ocellus_files::OutputError,
    },
    /// The text is not valid TOML.
    #[error("{file}:{line}:{column}: TOML syntax error: {message}")]
    Syntax {
        /// The file.
        file: String,
        /// 1-based line of the error.
        line: usize,
        /// 1-based column (in characters) of the error.
        column: usize,
        /// The parser's message.
        message: String,
    },
    /// A top-level entry is neither `[cam_N]` nor `[metadata]`.
    #[error(
        "{file}: unexpected top-level entry '{key}': a calibration file holds only \
         [cam_0], [cam_1], … sections and [metadata]"
    )]
    UnexpectedSection {
        /// The file.
        file: String,
        /// The entry's key.
        key: String,
    },
    /// A section is not a table.
    #[error("{file}: [{section}] must be a table, found {found}")]
    NotATable {
        /// The file.
        file: String,
        /// The section.
        section: String,
        /// The value found, with its TOML type.
        found: String,
    },
    /// A camera section has a field this reader does not know.
    #[error(
        "{file}: [{section}] unknown field '{field}' = {value} (a camera has name, size, \
         matrix, distortions, rotation, translation and optionally fisheye)"
    )]
    UnknownField {
        /// The file.
        file: String,
        /// The section.
        section: String,
        /// The field.
        field: String,
        /// Its value.
        value: String,
    },
    /// A required field is missing.
    #[error("{file}: [{section}] field '{field}' is missing")]
    MissingField {
        /// The file.
        file: String,
        /// The section.
        section: String,
        /// The field.
        field: &'static str,
    },
    /// A field or one of its entries has the wrong TOML type.
    #[error("{file}: [{section}] field '{field}': expected {expected}, found {found}")]
    WrongType {
        /// The file.
        file: String,
        /// The section.
        section: String,
        /// The field.
        field: &'static str,
        /// What was expected (names the entry for nested values).
        expected: String,
        /// The value found, with its TOML type.
        found: String,
    },
    /// An array has the wrong number of entries.
    #[error("{file}: [{section}] field '{field}': expected {expected}, found {found}: {value}")]
    WrongLength {
        /// The file.
        file: String,
        /// The section.
        section: String,
        /// The field.
        field: &'static str,
        /// The expected shape.
        expected: String,
        /// How many entries there are.
        found: usize,
        /// The array.
        value: String,
    },
    /// A value is out of range: not finite, a non-positive focal length, a malformed
    /// camera matrix, an unsupported lens model, …
    #[error("{file}: [{section}] field '{field}': {value} is invalid: {reason}")]
    InvalidValue {
        /// The file.
        file: String,
        /// The section.
        section: String,
        /// The field.
        field: &'static str,
        /// The bad value, labelled (`fx = -800`, `rotation[1] = NaN`).
        value: String,
        /// What is wrong with it.
        reason: String,
    },
    /// Two cameras have the same name.
    #[error(
        "{file}: [{section}] field 'name': \"{name}\" is already the name of [{first_section}]"
    )]
    DuplicateName {
        /// The file.
        file: String,
        /// The section with the second use of the name.
        section: String,
        /// The section with the first use.
        first_section: String,
        /// The name.
        name: String,
    },
    /// The file has no camera sections.
    #[error("{file}: no cameras: expected at least one [cam_0] section")]
    NoCameras {
        /// The file.
        file: String,
    },
    /// The camera model refused a value not covered by a more specific error.
    #[error("{file}: [{section}]: {source}")]
    Camera {
        /// The file.
        file: String,
        /// The section.
        section: String,
        /// The camera model's error.
        source: CameraError,
    },
    /// The metadata could not be written as TOML.
    #[error("{file}: [metadata] cannot be written as TOML: {message}")]
    Metadata {
        /// The file.
        file: String,
        /// The serialiser's message.
        message: String,
    },
}

/// A rig's calibration as stored in an anipose `calibration.toml`: the cameras in file
/// order and the free-form `[metadata]` table, kept as read.
///
/// ```
/// use ocellus_triangulate::calibration_file::Calibration;
///
/// let text = r#"
/// [cam_0]
/// name = "A"
/// size = [640, 480]
/// matrix = [[800.0, 0.0, 319.5], [0.0, 800.0, 239.5], [0.0, 0.0, 1.0]]
/// distortions = [-0.2, 0.05, 0.0, 0.0, 0.0]
/// rotation = [0.0, 0.0, 0.0]
/// translation = [0.0, 0.0, 0.0]
///
/// [metadata]
/// error = 0.3
/// "#;
/// let calibration = Calibration::from_toml_str(text, "calibration.toml")?;
/// let (index, camera) = calibration.camera("A").ok_or("no camera A")?;
/// assert_eq!((index, camera.size()), (0, (640, 480)));
/// let again = Calibration::from_toml_str(&calibration.to_toml_string()?, "again")?;
/// assert_eq!(again, calibration);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// The cameras, `cam_0` first. Names must be unique and non-empty to be written.
    pub cameras: Vec<CameraModel>,
    /// The `[metadata]` table (empty if the file had none).
    pub metadata: Table,
}

impl Calibration {
    /// Reads a calibration file; errors name `path`.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, CalibrationError> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let text = ocellus_files::read_bounded(path, ocellus_files::MAX_CONFIG_BYTES).map_err(
            |source| CalibrationError::Read {
                file: file.clone(),
                source,
            },
        )?;
        Self::from_toml_str(&text, &file)
    }

    /// Parses the text of a calibration file; `source` names it in errors.
    pub fn from_toml_str(text: &str, source: &str) -> Result<Self, CalibrationError> {
        let doc = text.parse::<Table>().map_err(|e| {
            let (line, column) = e
                .span()
                .map_or((1, 1), |span| line_column(text, span.start));
            CalibrationError::Syntax {
                file: source.to_owned(),
                line,
                column,
                message: e.message().trim_end().to_owned(),
            }
        })?;

        let mut metadata = Table::new();
        let mut sections: Vec<(usize, &str, &Table)> = Vec::new();
        for (key, value) in &doc {
            let is_metadata = key == METADATA_SECTION;
            if !is_metadata && camera_index(key).is_none() {
                return Err(CalibrationError::UnexpectedSection {
                    file: source.to_owned(),
                    key: key.clone(),
                });
            }
            let Value::Table(table) = value else {
                return Err(CalibrationError::NotATable {
                    file: source.to_owned(),
                    section: key.clone(),
                    found: describe(value),
                });
            };
            match camera_index(key) {
                Some(index) => sections.push((index, key, table)),
                None => metadata = table.clone(),
            }
        }
        if sections.is_empty() {
            return Err(CalibrationError::NoCameras {
                file: source.to_owned(),
            });
        }
        sections.sort_by_key(|&(index, _, _)| index);

        let mut cameras = Vec::with_capacity(sections.len());
        for &(_, section, table) in &sections {
            let ctx = Ctx {
                file: source,
                section,
            };
            cameras.push(ctx.camera(table)?);
        }
        check_names(&cameras, source, |i| {
            sections
                .get(i)
                .map_or_else(String::new, |&(_, section, _)| section.to_owned())
        })?;
        Ok(Calibration { cameras, metadata })
    }

    /// The calibration as the text of a `calibration.toml`: `[cam_0]`, `[cam_1]`, … then
    /// `[metadata]`. Fails if there are no cameras or the names are empty or not unique.
    pub fn to_toml_string(&self) -> Result<String, CalibrationError> {
        self.render(UNSAVED_FILE)
    }

    /// Writes the calibration to `path`: to a temporary file in the same directory first,
    /// then renamed over `path`, so that a failed write never leaves a partial file.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), CalibrationError> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let text = self.render(&file)?;
        ocellus_files::write(path, text.as_bytes(), ocellus_files::Replace::Yes)
            .map_err(|source| CalibrationError::Write { file, source })
    }

    /// The camera with this name and its index in [`Calibration::cameras`].
    pub fn camera(&self, name: &str) -> Option<(usize, &CameraModel)> {
        self.cameras
            .iter()
            .enumerate()
            .find(|(_, camera)| camera.name() == name)
    }

    fn render(&self, file: &str) -> Result<String, CalibrationError> {
        if self.cameras.is_empty() {
            return Err(CalibrationError::NoCameras {
                file: file.to_owned(),
            });
        }
        check_names(&self.cameras, file, |i| {
            format!("{CAMERA_SECTION_PREFIX}{i}")
        })?;

        let mut out = String::new();
        for (i, camera) in self.cameras.iter().enumerate() {
            render_camera(&mut out, i, camera);
        }
        let metadata = if self.metadata.is_empty() {
            format!("[{METADATA_SECTION}]\n")
        } else {
            let mut wrapper = Table::new();
            wrapper.insert(
                METADATA_SECTION.to_owned(),
                Value::Table(self.metadata.clone()),
            );
            toml::to_string(&wrapper).map_err(|e| CalibrationError::Metadata {
                file: file.to_owned(),
                message: e.to_string(),
            })?
        };
        out.push_str(&metadata);
        Ok(out)
    }
}

/// Camera names must be non-empty and unique; `section` gives the section of camera `i`.
fn check_names(
    cameras: &[CameraModel],
    file: &str,
    section: impl Fn(usize) -> String,
) -> Result<(), CalibrationError> {
    let mut seen: HashMap<&str, usize> = HashMap::with_capacity(cameras.len());
    for (i, camera) in cameras.iter().enumerate() {
        if camera.name().is_empty() {
            return Err(CalibrationError::InvalidValue {
                file: file.to_owned(),
                section: section(i),
                field: "name",
                value: "\"\"".to_owned(),
                reason: "a camera name must not be empty".to_owned(),
            });
        }
        if let Some(&first) = seen.get(camera.name()) {
            return Err(CalibrationError::DuplicateName {
                file: file.to_owned(),
                section: section(i),
                first_section: section(first),
                name: camera.name().to_owned(),
            });
        }
        seen.insert(camera.name(), i);
    }
    Ok(())
}

/// `cam_N` → `N`, for canonical decimal `N` only (`cam_01` is not a camera section).
fn camera_index(key: &str) -> Option<usize> {
    let digits = key.strip_prefix(CAMERA_SECTION_PREFIX)?;
    let canonical = !digits.is_empty()
        && digits.bytes().all(|b| b.is_ascii_digit())
        && (digits == "0" || !digits.starts_with('0'));
    if canonical { digits.parse().ok() } else { None }
}

/// 1-based line and character column of a byte offset.
fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = text.get(..offset).unwrap_or(text);
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let column = before.get(line_start..).map_or(0, |s| s.chars().count()) + 1;
    (line, column)
}

/// A value with its TOML type, for error messages: `string "abc"`, `float 1.5`.
fn describe(value: &Value) -> String {
    format!("{} {}", value.type_str(), quote(value))
}

/// A value in TOML syntax, shortened for error messages.
fn quote(value: &Value) -> String {
    let text = match value {
        Value::Table(t) => format!("{{ {} }}", t.keys().cloned().collect::<Vec<_>>().join(", ")),
        other => other.to_string(),
    };
    if text.chars().count() > MAX_QUOTED_VALUE_CHARS {
        let mut short: String = text.chars().take(MAX_QUOTED_VALUE_CHARS).collect();
        short.push('…');
        short
    } else {
        text
    }
}

/// Where in the file a value is being read, for errors.
struct Ctx<'a> {
    file: &'a str,
    section: &'a str,
}

impl Ctx<'_> {
    fn camera(&self, table: &Table) -> Result<CameraModel, CalibrationError> {
        if let Some((field, value)) = table
            .iter()
            .find(|(k, _)| !CAMERA_FIELDS.contains(&k.as_str()) && k.as_str() != FISHEYE_FIELD)
        {
            return Err(CalibrationError::UnknownField {
                file: self.file.to_owned(),
                section: self.section.to_owned(),
                field: field.clone(),
                value: quote(value),
            });
        }
        if let Some(value) = table.get(FISHEYE_FIELD) {
            match value {
                Value::Boolean(false) => {}
                Value::Boolean(true) => {
                    return Err(self.invalid(
                        FISHEYE_FIELD,
                        "true".to_owned(),
                        "fisheye (Kannala–Brandt) cameras are not supported; Ocellus reads \
                         the OpenCV pinhole model with k1, k2, p1, p2, k3",
                    ));
                }
                other => return Err(self.wrong_type(FISHEYE_FIELD, "a boolean", other)),
            }
        }
        let name = self.name(self.field(table, "name")?)?;
        let size = self.size(self.field(table, "size")?)?;
        let k = self.matrix(self.field(table, "matrix")?)?;
        let distortion = self.distortions(self.field(table, "distortions")?)?;
        let rvec = self.vector3("rotation", self.field(table, "rotation")?)?;
        let t = self.vector3("translation", self.field(table, "translation")?)?;

        let intrinsics =
            Intrinsics::from_matrix(&k).map_err(|e| self.camera_error(e, &rvec, &t))?;
        let pose = Pose::from_rodrigues(rvec, t).map_err(|e| self.camera_error(e, &rvec, &t))?;
        CameraModel::new(name, size, intrinsics, distortion, pose)
            .map_err(|e| self.camera_error(e, &rvec, &t))
    }

    fn field<'t>(
        &self,
        table: &'t Table,
        field: &'static str,
    ) -> Result<&'t Value, CalibrationError> {
        table
            .get(field)
            .ok_or_else(|| CalibrationError::MissingField {
                file: self.file.to_owned(),
                section: self.section.to_owned(),
                field,
            })
    }

    fn name(&self, value: &Value) -> Result<String, CalibrationError> {
        let name = match value {
            Value::String(s) => s.clone(),
            // Not silently the string "0": a rig naming camera 0 would then match a
            // calibration whose writer meant something else by the number.
            Value::Integer(i) => {
                return Err(self.invalid(
                    "name",
                    i.to_string(),
                    format!("a camera name is a string: write name = \"{i}\""),
                ));
            }
            other => return Err(self.wrong_type("name", "a string", other)),
        };
        if name.is_empty() {
            return Err(self.invalid("name", "\"\"".to_owned(), "a camera name must not be empty"));
        }
        Ok(name)
    }

    fn size(&self, value: &Value) -> Result<(u32, u32), CalibrationError> {
        let entries = self.array("size", value, 2, "2 entries [width, height]")?;
        let mut wh = [0u32; 2];
        for (i, (entry, out)) in entries.iter().zip(wh.iter_mut()).enumerate() {
            let label = format!("size[{i}]");
            let whole = match entry {
                Value::Integer(n) => Some(*n),
                Value::Float(f) if f.fract() == 0.0 && f.abs() < 2f64.powi(53) => Some(*f as i64),
                Value::Float(_) => None,
                // numpy integers, which Python's `toml` writes as strings.
                Value::String(s) => match numpy_integer(s) {
                    Some(n) => Some(n),
                    None => {
                        return Err(self.wrong_type_entry("size", "an integer", &label, entry));
                    }
                },
                other => return Err(self.wrong_type_entry("size", "an integer", &label, other)),
            };
            *out = whole
                .filter(|&n| n > 0)
                .and_then(|n| u32::try_from(n).ok())
                .ok_or_else(|| {
                    self.invalid(
                        "size",
                        format!("{label} = {}", quote(entry)),
                        "an image size must be a whole, positive number of pixels \
                         (at most 4294967295)",
                    )
                })?;
        }
        Ok((wh[0], wh[1]))
    }

    fn matrix(&self, value: &Value) -> Result<Matrix3<f64>, CalibrationError> {
        let rows = self.array("matrix", value, 3, "3 rows (a 3×3 matrix)")?;
        let mut k = Matrix3::zeros();
        for (r, row) in rows.iter().enumerate() {
            let Value::Array(entries) = row else {
                return Err(self.wrong_type_entry(
                    "matrix",
                    "an array of 3 numbers",
                    &format!("matrix[{r}]"),
                    row,
                ));
            };
            if entries.len() != 3 {
                return Err(self.wrong_length(
                    "matrix",
                    format!("3 entries in matrix[{r}]"),
                    entries.len(),
                    row,
                ));
            }
            for (c, entry) in entries.iter().enumerate() {
                k[(r, c)] = self.finite("matrix", &format!("matrix[{r}][{c}]"), entry)?;
            }
        }
        Ok(k)
    }

    fn distortions(&self, value: &Value) -> Result<Distortion, CalibrationError> {
        let Value::Array(entries) = value else {
            return Err(self.wrong_type("distortions", "an array of 5 numbers", value));
        };
        if !matches!(entries.len(), 4 | 5 | 8 | 12 | 14) {
            return Err(self.wrong_length(
                "distortions",
                "5 entries (OpenCV k1, k2, p1, p2, k3; 4, 8, 12 or 14 are also read)".to_owned(),
                entries.len(),
                value,
            ));
        }
        let mut c = Vec::with_capacity(entries.len());
        for (i, entry) in entries.iter().enumerate() {
            c.push(self.finite("distortions", &format!("distortions[{i}]"), entry)?);
        }
        if let Some((i, v)) = c.iter().enumerate().skip(5).find(|&(_, &v)| v != 0.0) {
            return Err(self.invalid(
                "distortions",
                format!("distortions[{i}] = {v}"),
                "only the OpenCV 5-coefficient model (k1, k2, p1, p2, k3) is supported; \
                 the rational, thin-prism and tilt terms must be zero",
            ));
        }
        let k3 = c.get(4).copied().unwrap_or(0.0);
        Ok(Distortion::from_opencv([c[0], c[1], c[2], c[3], k3]))
    }

    fn vector3(
        &self,
        field: &'static str,
        value: &Value,
    ) -> Result<Vector3<f64>, CalibrationError> {
        let entries = self.array(field, value, 3, "3 entries")?;
        let mut v = Vector3::zeros();
        for (i, entry) in entries.iter().enumerate() {
            v[i] = self.finite(field, &format!("{field}[{i}]"), entry)?;
        }
        Ok(v)
    }

    /// An array of exactly `len` entries.
    fn array<'v>(
        &self,
        field: &'static str,
        value: &'v Value,
        len: usize,
        expected: &str,
    ) -> Result<&'v [Value], CalibrationError> {
        let Value::Array(entries) = value else {
            return Err(self.wrong_type(field, &format!("an array of {expected}"), value));
        };
        if entries.len() != len {
            return Err(self.wrong_length(field, expected.to_owned(), entries.len(), value));
        }
        Ok(entries)
    }

    /// A finite number (TOML float or integer).
    fn finite(
        &self,
        field: &'static str,
        label: &str,
        value: &Value,
    ) -> Result<f64, CalibrationError> {
        let x = match value {
            Value::Float(f) => *f,
            Value::Integer(i) => *i as f64,
            other => return Err(self.wrong_type_entry(field, "a number", label, other)),
        };
        if x.is_finite() {
            Ok(x)
        } else {
            Err(self.invalid(field, format!("{label} = {x}"), "must be finite"))
        }
    }

    /// Maps a camera model error to the field it concerns.
    fn camera_error(
        &self,
        e: CameraError,
        rvec: &Vector3<f64>,
        t: &Vector3<f64>,
    ) -> CalibrationError {
        match e {
            CameraError::InvalidIntrinsics {
                field,
                value,
                reason,
            } => {
                // Structural errors name the entry in their reason ("K[2][2] must be 1").
                let label = match reason.split_whitespace().next() {
                    Some(entry) if field == "matrix" && entry.starts_with("K[") => entry,
                    _ => field,
                };
                self.invalid("matrix", format!("{label} = {value}"), reason)
            }
            CameraError::InvalidDistortion { field, value } => self.invalid(
                "distortions",
                format!("{field} = {value}"),
                "must be finite",
            ),
            CameraError::InvalidRotation { reason } => self.invalid(
                "rotation",
                format!("[{}, {}, {}]", rvec.x, rvec.y, rvec.z),
                reason,
            ),
            CameraError::InvalidTranslation { .. } => self.invalid(
                "translation",
                format!("[{}, {}, {}]", t.x, t.y, t.z),
                "must be finite",
            ),
            CameraError::InvalidSize { width, height } => self.invalid(
                "size",
                format!("[{width}, {height}]"),
                "width and height must be positive",
            ),
            other => CalibrationError::Camera {
                file: self.file.to_owned(),
                section: self.section.to_owned(),
                source: other,
            },
        }
    }

    fn invalid(
        &self,
        field: &'static str,
        value: String,
        reason: impl Into<String>,
    ) -> CalibrationError {
        CalibrationError::InvalidValue {
            file: self.file.to_owned(),
            section: self.section.to_owned(),
            field,
            value: ocellus_files::excerpt(&value, ocellus_files::EXCERPT_CHARS),
            reason: reason.into(),
        }
    }

    fn wrong_type(&self, field: &'static str, expected: &str, found: &Value) -> CalibrationError {
        CalibrationError::WrongType {
            file: self.file.to_owned(),
            section: self.section.to_owned(),
            field,
            expected: expected.to_owned(),
            found: describe(found),
        }
    }

    fn wrong_type_entry(
        &self,
        field: &'static str,
        expected: &str,
        label: &str,
        found: &Value,
    ) -> CalibrationError {
        self.wrong_type(field, &format!("{expected} in {label}"), found)
    }

    fn wrong_length(
        &self,
        field: &'static str,
        expected: String,
        found: usize,
        value: &Value,
    ) -> CalibrationError {
        CalibrationError::WrongLength {
            file: self.file.to_owned(),
            section: self.section.to_owned(),
            field,
            expected,
            found,
            value: quote(value),
        }
    }
}

/// A numpy integer as Python's `toml` package writes it: `"640"`, or `"np.int64(640)"`
/// with numpy 2 (any `np.int*`/`np.uint*` type).
fn numpy_integer(s: &str) -> Option<i64> {
    let digits = match s.strip_prefix("np.") {
        Some(rest) => {
            let (ty, arg) = rest.strip_suffix(')')?.split_once('(')?;
            let bits = ty.strip_prefix("uint").or_else(|| ty.strip_prefix("int"))?;
            if !matches!(bits, "8" | "16" | "32" | "64") {
                return None;
            }
            arg
        }
        None => s,
    };
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

/// Appends one `[cam_i]` section.
fn render_camera(out: &mut String, i: usize, camera: &CameraModel) {
    let (width, height) = camera.size();
    let k = camera.intrinsics().matrix();
    let rows: Vec<String> = (0..3)
        .map(|r| float_array(&[k[(r, 0)], k[(r, 1)], k[(r, 2)]]))
        .collect();
    let rvec = camera.pose().rodrigues();
    let t = camera.pose().translation();
    // Writing to a String cannot fail.
    let _ = write!(
        out,
        "[{CAMERA_SECTION_PREFIX}{i}]\n\
         name = {name}\n\
         size = [{width}, {height}]\n\
         matrix = [{rows}]\n\
         distortions = {dist}\n\
         rotation = {rot}\n\
         translation = {trans}\n\n",
        name = Value::String(camera.name().to_owned()),
        rows = rows.join(", "),
        dist = float_array(&camera.distortion().to_opencv()),
        rot = float_array(&[rvec.x, rvec.y, rvec.z]),
        trans = float_array(&[t.x, t.y, t.z]),
    );
}

/// `[a, b, c]` with each float in its shortest round-trip form.
fn float_array(values: &[f64]) -> String {
    let items: Vec<String> = values.iter().map(|&v| toml_float(v)).collect();
    format!("[{}]", items.join(", "))
}

/// A float as TOML: Rust's `Debug` form is the shortest text that parses back to the same
/// bits and always has a `.` or an exponent (`1.0`, `1e-7`, `-0.0`, `1e16`).
fn toml_float(v: f64) -> String {
    if v.is_nan() {
        "nan".to_owned()
    } else if v.is_infinite() {
        if v > 0.0 { "inf" } else { "-inf" }.to_owned()
    } else {
        format!("{v:?}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Written by `aniposelib.cameras.CameraGroup.dump` (0.8.0); see
    /// `tests/fixtures/make_aniposelib_calibration.py`.
    const ANIPOSELIB_FILE: &str = include_str!("../tests/fixtures/aniposelib_calibration.toml");

    /// A valid two-camera file; tests break one thing in `[cam_1]`.
    const GOOD: &str = r#"
[cam_0]
name = "left"
size = [640, 480]
matrix = [[800.0, 0.0, 319.5], [0.0, 801.0, 239.5], [0.0, 0.0, 1.0]]
distortions = [-0.2, 0.05, 0.001, -0.0005, 0.0]
rotation = [0.0, 0.0, 0.0]
translation = [0.0, 0.0, 0.0]

[cam_1]
name = "right"
size = [640, 480]
matrix = [[800.0, 0.0, 319.5], [0.0, 801.0, 239.5], [0.0, 0.0, 1.0]]
distortions = [-0.2, 0.05, 0.001, -0.0005, 0.0]
rotation = [0.0, -0.3, 0.0]
translation = [-0.5, 0.0, 0.1]

[metadata]
"#;

    /// `GOOD` with the line of `[cam_1]` that starts with `field =` replaced by `line`
    /// (or removed if `line` is empty).
    fn with_cam1_line(field: &str, line: &str) -> String {
        let cam1 = GOOD.find("[cam_1]").unwrap();
        let (head, tail) = GOOD.split_at(cam1);
        let prefix = format!("\n{field} =");
        let start = tail.find(&prefix).unwrap() + 1;
        let end = start + tail[start..].find('\n').unwrap();
        format!("{head}{}{line}{}", &tail[..start], &tail[end..])
    }

    fn parse_err(text: &str) -> String {
        Calibration::from_toml_str(text, "calibration.toml")
            .unwrap_err()
            .to_string()
    }

    /// The error names the file, `[cam_1]`, the field and every `also` fragment.
    fn assert_error(text: &str, field: &str, also: &[&str]) {
        let msg = parse_err(text);
        assert!(msg.starts_with("calibration.toml: [cam_1]"), "{msg}");
        assert!(msg.contains(&format!("'{field}'")), "{msg}");
        for a in also {
            assert!(msg.contains(a), "expected {a:?} in: {msg}");
        }
    }

    fn sample() -> Calibration {
        Calibration::from_toml_str(GOOD, "good.toml").unwrap()
    }

    #[test]
    fn reads_a_file_exactly_as_aniposelib_writes_it() {
        let c = Calibration::from_toml_str(ANIPOSELIB_FILE, "anipose.toml").unwrap();
        let names: Vec<&str> = c.cameras.iter().map(|c| c.name()).collect();
        assert_eq!(names, ["A", "B", "C"]);
        let b = &c.cameras[1];
        assert_eq!(b.size(), (1280, 720));
        let k = b.intrinsics();
        assert_eq!(
            [k.fx(), k.fy(), k.cx(), k.cy(), k.skew()],
            [
                1037.123456789,
                1001.8428571428572,
                640.8333333333334,
                360.1388888888889,
                0.0
            ]
        );
        assert_eq!(
            b.distortion().to_opencv(),
            [-0.209, 0.0265, 0.00011, -0.0007, 2e-7]
        );
        assert_eq!(
            b.pose().rodrigues(),
            Vector3::new(
                0.018043080779231543,
                0.40206457366636006,
                -0.14766195556539888
            )
        );
        assert_eq!(
            *b.pose().translation(),
            Vector3::new(-0.6204748998199404, 0.4898420501851982, 0.35688700816006075)
        );
        assert_eq!(c.metadata.get("adjusted"), Some(&Value::Boolean(false)));
        assert_eq!(c.metadata.get("error"), Some(&Value::Float(0.41234)));
    }

    #[test]
    fn rewriting_an_aniposelib_file_keeps_every_value() {
        let c = Calibration::from_toml_str(ANIPOSELIB_FILE, "anipose.toml").unwrap();
        let ours: Table = c.to_toml_string().unwrap().parse().unwrap();
        let theirs: Table = ANIPOSELIB_FILE.parse().unwrap();
        assert_eq!(ours, theirs);
    }

    #[test]
    fn round_trip_is_bit_exact() {
        let mut c = sample();
        let awkward = [
            0.1 + 0.2,
            std::f64::consts::PI,
            1e-300,
            5e-324,
            -2.5e-310,
            1e16,
            -123_456_789.123_456_79,
            -0.0,
        ];
        let cam = c.cameras[1].clone();
        let pose = Pose::from_rodrigues(
            Vector3::new(awkward[0], -awkward[1], 4.0), // angle > π: kept as given
            Vector3::new(awkward[4], awkward[5], awkward[7]),
        )
        .unwrap();
        let k = Intrinsics::new(1234.5678901234567, 1e-3, awkward[2], -awkward[6], 0.3).unwrap();
        let d = Distortion::from_opencv([awkward[0], awkward[2], awkward[3], awkward[7], 1e-7]);
        c.cameras[1] = CameraModel::new("ü \"q\" \\", (4_000_000_000, 1), k, d, pose).unwrap();
        c.cameras.push(
            CameraModel::new(
                "third",
                (7, 9),
                *cam.intrinsics(),
                *cam.distortion(),
                Pose::identity(),
            )
            .unwrap(),
        );
        c.metadata.insert("error".into(), Value::Float(0.1 + 0.2));
        let mut sub = Table::new();
        sub.insert("rows".into(), Value::Integer(5));
        sub.insert(
            "list".into(),
            Value::Array(vec![Value::Float(1.5), Value::String("x".into())]),
        );
        c.metadata.insert("board".into(), Value::Table(sub));

        let text = c.to_toml_string().unwrap();
        let back = Calibration::from_toml_str(&text, "rt.toml").unwrap();
        assert_eq!(back, c);
        let t = back.cameras[1].pose().translation();
        assert!(t.z.is_sign_negative(), "-0.0 keeps its sign");
        assert_eq!(back.to_toml_string().unwrap(), text);
    }

    #[test]
    fn cameras_are_in_numeric_section_order() {
        let section = |i: usize| {
            let cam = with_cam1_line("name", &format!("name = \"c{i}\""));
            let start = cam.find("[cam_1]").unwrap();
            let end = cam.find("[metadata]").unwrap();
            cam[start..end].replace("[cam_1]", &format!("[cam_{i}]"))
        };
        // Written out of order, with a gap (no cam_3).
        let order = [10, 2, 0, 9, 1, 11, 4, 5, 6, 7, 8];
        let text: String = order.iter().map(|&i| section(i)).collect();
        let c = Calibration::from_toml_str(&text, "many.toml").unwrap();
        let names: Vec<&str> = c.cameras.iter().map(|c| c.name()).collect();
        assert_eq!(
            names,
            [
                "c0", "c1", "c2", "c4", "c5", "c6", "c7", "c8", "c9", "c10", "c11"
            ]
        );
        let out = c.to_toml_string().unwrap();
        let positions: Vec<usize> = (0..11)
            .map(|i| out.find(&format!("[cam_{i}]\n")).unwrap())
            .collect();
        assert!(positions.windows(2).all(|w| w[0] < w[1]), "{out}");
        assert!(out.contains("[cam_10]\nname = \"c11\""));
        assert_eq!(c.camera("c9").map(|(i, _)| i), Some(8));
        assert!(c.camera("c3").is_none());
    }

    #[test]
    fn reads_the_variants_other_writers_produce() {
        // Float size, numpy-int sizes as strings, 4- and 8-entry distortions, integer
        // matrix entries, fisheye = false, no [metadata]. (An integer name, as aniposelib
        // writes for cameras named by numbers, is refused with the fix: see
        // `bad_sizes_and_names_are_rejected`.)
        let text = r#"
[cam_0]
name = "3"
size = ["np.int64(640)", "480"]
matrix = [[800, 0, 320], [0, 800, 240], [0, 0, 1]]
distortions = [-0.2, 0.05, 0.001, -0.0005]
rotation = [0.0, 0.0, 0.0]
translation = [0, 0, 1]
fisheye = false

[cam_1]
name = "b"
size = [640.0, 480.0]
matrix = [[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]]
distortions = [-0.2, 0.05, 0.001, -0.0005, 0.01, 0.0, 0.0, 0.0]
rotation = [0.0, 0.0, 0.0]
translation = [0.0, 0.0, 0.0]
"#;
        let c = Calibration::from_toml_str(text, "other.toml").unwrap();
        assert_eq!(c.cameras[0].name(), "3");
        assert_eq!(c.cameras[0].size(), (640, 480));
        assert_eq!(c.cameras[1].size(), (640, 480));
        assert_eq!(
            c.cameras[0].distortion().to_opencv(),
            [-0.2, 0.05, 0.001, -0.0005, 0.0]
        );
        assert_eq!(c.cameras[1].distortion().k3, 0.01);
        assert_eq!(c.cameras[0].intrinsics().cx(), 320.0);
        assert!(c.metadata.is_empty());
        let out = c.to_toml_string().unwrap();
        assert!(out.contains("size = [640, 480]") && out.ends_with("[metadata]\n"));
        assert!(!out.contains("fisheye"));
    }

    #[test]
    fn focal_length_error_reads_as_documented() {
        let text = with_cam1_line(
            "matrix",
            "matrix = [[-800.0, 0.0, 319.5], [0.0, 801.0, 239.5], [0.0, 0.0, 1.0]]",
        );
        assert_eq!(
            parse_err(&text),
            "calibration.toml: [cam_1] field 'matrix': fx = -800 is invalid: focal length \
             must be finite and positive"
        );
        let text = with_cam1_line(
            "matrix",
            "matrix = [[800.0, 0.0, 319.5], [0.0, 0.0, 239.5], [0.0, 0.0, 1.0]]",
        );
        assert_error(&text, "matrix", &["fy = 0 is invalid"]);
    }

    #[test]
    fn every_missing_field_is_named() {
        for field in CAMERA_FIELDS {
            let err = Calibration::from_toml_str(&with_cam1_line(field, ""), "c.toml").unwrap_err();
            assert!(
                matches!(&err, CalibrationError::MissingField { section, field: f, .. }
                    if section == "cam_1" && *f == field),
                "{err}"
            );
            assert_eq!(
                err.to_string(),
                format!("c.toml: [cam_1] field '{field}' is missing")
            );
        }
    }

    #[test]
    fn wrong_types_name_the_value() {
        let cases = [
            ("name", "name = 1.5", "float 1.5"),
            ("name", "name = [\"a\"]", "array"),
            ("size", "size = \"640x480\"", "string \"640x480\""),
            (
                "size",
                "size = [640, true]",
                "an integer in size[1], found boolean true",
            ),
            ("size", "size = [\"np.float64(640.0)\", 480]", "size[0]"),
            ("matrix", "matrix = \"eye\"", "string \"eye\""),
            (
                "matrix",
                "matrix = [1.0, 2.0, 3.0]",
                "matrix[0], found float 1.0",
            ),
            (
                "matrix",
                "matrix = [[800.0, 0.0, 319.5], [0.0, \"801\", 239.5], [0.0, 0.0, 1.0]]",
                "a number in matrix[1][1], found string \"801\"",
            ),
            ("distortions", "distortions = 0.1", "float 0.1"),
            ("rotation", "rotation = [0.0, \"x\", 0.0]", "rotation[1]"),
            ("translation", "translation = { x = 1 }", "table"),
        ];
        for (field, line, fragment) in cases {
            assert_error(&with_cam1_line(field, line), field, &[fragment]);
        }
        let text = with_cam1_line("name", "name = \"right\"\nfisheye = 1");
        assert_error(&text, "fisheye", &["expected a boolean, found integer 1"]);
    }

    #[test]
    fn wrong_lengths_name_the_count() {
        let cases = [
            ("size", "size = [640]", "found 1"),
            (
                "matrix",
                "matrix = [[800.0, 0.0, 319.5], [0.0, 801.0, 239.5]]",
                "found 2",
            ),
            (
                "matrix",
                "matrix = [[800.0, 0.0, 319.5, 1.0], [0.0, 801.0, 239.5], [0.0, 0.0, 1.0]]",
                "3 entries in matrix[0], found 4",
            ),
            (
                "distortions",
                "distortions = [0.1, 0.2, 0.3]",
                "found 3: [0.1, 0.2, 0.3]",
            ),
            (
                "distortions",
                "distortions = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]",
                "found 6",
            ),
            ("rotation", "rotation = [0.1, 0.2]", "found 2: [0.1, 0.2]"),
            ("translation", "translation = []", "found 0"),
        ];
        for (field, line, fragment) in cases {
            assert_error(&with_cam1_line(field, line), field, &[fragment]);
        }
    }

    #[test]
    fn non_finite_values_are_rejected_with_their_position() {
        let cases = [
            (
                "translation",
                "translation = [0.0, nan, 0.0]",
                "translation[1] = NaN",
            ),
            (
                "rotation",
                "rotation = [inf, 0.0, 0.0]",
                "rotation[0] = inf",
            ),
            (
                "matrix",
                "matrix = [[800.0, 0.0, -inf], [0.0, 801.0, 239.5], [0.0, 0.0, 1.0]]",
                "matrix[0][2] = -inf",
            ),
            (
                "distortions",
                "distortions = [0.0, 0.0, 0.0, 0.0, nan]",
                "distortions[4] = NaN",
            ),
        ];
        for (field, line, fragment) in cases {
            assert_error(
                &with_cam1_line(field, line),
                field,
                &[fragment, "must be finite"],
            );
        }
    }

    #[test]
    fn malformed_camera_matrix_names_the_entry() {
        let cases = [
            (
                "[[800.0, 0.0, 319.5], [0.0, 801.0, 239.5], [0.0, 0.0, 2.0]]",
                "K[2][2] = 2",
            ),
            (
                "[[800.0, 0.0, 319.5], [0.5, 801.0, 239.5], [0.0, 0.0, 1.0]]",
                "K[1][0] = 0.5",
            ),
            (
                "[[800.0, 0.0, 319.5], [0.0, 801.0, 239.5], [0.0, 1.0, 1.0]]",
                "K[2][1] = 1",
            ),
        ];
        for (matrix, fragment) in cases {
            let text = with_cam1_line("matrix", &format!("matrix = {matrix}"));
            assert_error(&text, "matrix", &[fragment, "is invalid"]);
        }
    }

    #[test]
    fn bad_sizes_and_names_are_rejected() {
        let cases = [
            ("size", "size = [0, 480]", "size[0] = 0 is invalid"),
            ("size", "size = [640, -480]", "size[1] = -480 is invalid"),
            ("size", "size = [640.5, 480]", "size[0] = 640.5 is invalid"),
            ("size", "size = [640, 4294967296]", "size[1] = 4294967296"),
            ("name", "name = \"\"", "\"\" is invalid"),
            ("name", "name = 0", "write name = \"0\""),
        ];
        for (field, line, fragment) in cases {
            assert_error(&with_cam1_line(field, line), field, &[fragment]);
        }
    }

    #[test]
    fn unsupported_lens_models_are_rejected() {
        let text = with_cam1_line("name", "name = \"right\"\nfisheye = true");
        assert_error(&text, "fisheye", &["not supported"]);
        let text = with_cam1_line(
            "distortions",
            "distortions = [0.1, 0.0, 0.0, 0.0, 0.0, 0.02, 0.0, 0.0]",
        );
        assert_error(
            &text,
            "distortions",
            &["distortions[5] = 0.02", "5-coefficient"],
        );
    }

    #[test]
    fn duplicate_names_are_rejected() {
        let text = with_cam1_line("name", "name = \"left\"");
        assert_eq!(
            parse_err(&text),
            "calibration.toml: [cam_1] field 'name': \"left\" is already the name of [cam_0]"
        );
        // Also on writing.
        let mut c = sample();
        c.cameras[1] = c.cameras[0].clone();
        assert!(matches!(
            c.to_toml_string(),
            Err(CalibrationError::DuplicateName { section, first_section, .. })
                if section == "cam_1" && first_section == "cam_0"
        ));
    }

    #[test]
    fn files_without_cameras_are_rejected() {
        for text in ["", "[metadata]\nerror = 0.3\n"] {
            assert_eq!(
                parse_err(text),
                "calibration.toml: no cameras: expected at least one [cam_0] section"
            );
        }
        let empty = Calibration {
            cameras: vec![],
            metadata: Table::new(),
        };
        assert!(matches!(
            empty.to_toml_string(),
            Err(CalibrationError::NoCameras { .. })
        ));
    }

    #[test]
    fn unexpected_structure_is_rejected() {
        let text = with_cam1_line("name", "name = \"right\"\nmodel = \"pinhole\"");
        assert_eq!(
            parse_err(&text),
            "calibration.toml: [cam_1] unknown field 'model' = \"pinhole\" (a camera has name, \
             size, matrix, distortions, rotation, translation and optionally fisheye)"
        );
        for key in ["camera_0", "cam_01", "cam_x", "cam_"] {
            let text = GOOD.replace("[cam_1]", &format!("[{key}]"));
            let msg = parse_err(&text);
            assert!(msg.contains(&format!("entry '{key}'")), "{msg}");
        }
        let msg = parse_err(&format!("metadata = 3\n{GOOD}").replace("[metadata]", ""));
        assert_eq!(
            msg,
            "calibration.toml: [metadata] must be a table, found integer 3"
        );
        let msg = parse_err(&format!("cam_2 = \"x\"\n{GOOD}"));
        assert!(msg.contains("[cam_2] must be a table"), "{msg}");
    }

    #[test]
    fn syntax_errors_give_line_and_column() {
        let text = GOOD.replace("rotation = [0.0, -0.3, 0.0]", "rotation = [0.0, -0.3 0.0]");
        let err = Calibration::from_toml_str(&text, "calibration.toml").unwrap_err();
        let line = 1 + text[..text.find("-0.3 0.0").unwrap()].matches('\n').count();
        match &err {
            CalibrationError::Syntax {
                file,
                line: l,
                column,
                ..
            } => {
                assert_eq!((file.as_str(), *l), ("calibration.toml", line));
                assert!(*column > 10, "{err}");
            }
            other => panic!("expected a syntax error, got {other}"),
        }
        assert!(
            err.to_string()
                .starts_with(&format!("calibration.toml:{line}:")),
            "{err}"
        );
        // A duplicate key is a syntax error too.
        let text = with_cam1_line("name", "name = \"right\"\nname = \"again\"");
        assert!(matches!(
            Calibration::from_toml_str(&text, "c.toml"),
            Err(CalibrationError::Syntax { .. })
        ));
    }

    #[test]
    fn load_and_save_through_the_file_system() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("calibration.toml");
        let err = Calibration::load(&path).unwrap_err();
        assert!(matches!(err, CalibrationError::Read { .. }));
        assert!(
            err.to_string().starts_with(&path.display().to_string()),
            "{err}"
        );

        let c = sample();
        c.save(&path).unwrap();
        assert_eq!(Calibration::load(&path).unwrap(), c);
        // Overwrite with a different calibration.
        let mut other = c.clone();
        other.cameras.truncate(1);
        other.save(&path).unwrap();
        assert_eq!(Calibration::load(&path).unwrap(), other);

        // A calibration that cannot be written leaves the file as it was.
        let before = std::fs::read(&path).unwrap();
        let mut bad = c.clone();
        bad.cameras[1] = bad.cameras[0].clone();
        assert!(matches!(
            bad.save(&path),
            Err(CalibrationError::DuplicateName { file, .. }) if file == path.display().to_string()
        ));
        assert_eq!(std::fs::read(&path).unwrap(), before);

        // A failed rename (the target is a directory) leaves no temporary file behind.
        let blocked = dir.path().join("blocked.toml");
        std::fs::create_dir(&blocked).unwrap();
        std::fs::write(blocked.join("keep"), b"x").unwrap();
        assert!(matches!(
            c.save(&blocked),
            Err(CalibrationError::Write { .. })
        ));
        let mut names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        names.sort();
        assert_eq!(names, ["blocked.toml", "calibration.toml"]);
        // Not valid UTF-8: a read error, not a panic.
        std::fs::write(&path, [0xff, 0xfe, 0x00]).unwrap();
        assert!(matches!(
            Calibration::load(&path),
            Err(CalibrationError::Read { .. })
        ));
    }

    #[test]
    fn camera_lookup_by_name() {
        let c = sample();
        let (i, cam) = c.camera("right").unwrap();
        assert_eq!((i, cam.name()), (1, "right"));
        assert!(c.camera("centre").is_none());
    }

    #[test]
    fn numpy_integer_strings() {
        assert_eq!(numpy_integer("640"), Some(640));
        assert_eq!(numpy_integer("np.int64(640)"), Some(640));
        assert_eq!(numpy_integer("np.uint16(7)"), Some(7));
        for s in [
            "",
            "np.int64()",
            "np.int7(3)",
            "np.float64(640.0)",
            "-3",
            "64 0",
        ] {
            assert_eq!(numpy_integer(s), None, "{s}");
        }
    }

    fn finite() -> impl Strategy<Value = f64> {
        prop::num::f64::NORMAL | prop::num::f64::SUBNORMAL | prop::num::f64::ZERO
    }

    proptest! {
        #[test]
        fn any_finite_parameters_round_trip_bit_exact(
            t in prop::array::uniform3(finite()),
            d in prop::array::uniform5(finite()),
            r in prop::array::uniform3(-10.0f64..10.0),
            f in prop::array::uniform2(1e-3f64..1e6),
            c in prop::array::uniform3(finite()),
        ) {
            let mut cal = sample();
            let pose = Pose::from_rodrigues(Vector3::from(r), Vector3::from(t)).unwrap();
            let k = Intrinsics::new(f[0], f[1], c[0], c[1], c[2]).unwrap();
            cal.cameras[0] = CameraModel::new(
                "p", (3, 4), k, Distortion::from_opencv(d), pose).unwrap();
            let text = cal.to_toml_string().unwrap();
            let back = Calibration::from_toml_str(&text, "p.toml").unwrap();
            let bits = |c: &CameraModel| {
                let k = c.intrinsics();
                let mut v: Vec<u64> = [k.fx(), k.fy(), k.cx(), k.cy(), k.skew()]
                    .iter()
                    .chain(c.distortion().to_opencv().iter())
                    .chain(c.pose().rodrigues().iter())
                    .chain(c.pose().translation().iter())
                    .map(|x| x.to_bits())
                    .collect();
                v.extend([c.size().0 as u64, c.size().1 as u64]);
                v
            };
            prop_assert_eq!(bits(&back.cameras[0]), bits(&cal.cameras[0]));
            prop_assert_eq!(back, cal);
        }
    }
}
