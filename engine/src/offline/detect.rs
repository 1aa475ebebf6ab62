//! `ocellus detect --image FILE [--mode bright|red|white] [--threshold T] --out OUT.csv`:
//! 2-D marker detection on one image file, for offline use and for checking the detector
//! against other tools.
//!
//! The image (PNG, JPEG or PGM/PPM, decoded with the `image` crate) is converted to GRAY8
//! for bright mode and to RGB24 for the colour modes, then run through
//! [`ocellus_capture::detect::Detector`]. The output CSV has the header `x,y,area`: sub-pixel
//! intensity-weighted centroids in raw pixels (OpenCV convention, pixel (0,0)'s centre is
//! 0.0) and blob areas in pixels, one row per detection, sorted by `y` then `x`.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use ocellus_capture::detect::{
    ColourTarget, DetectError, Detections, Detector, DetectorConfig, Mode,
};
use ocellus_capture::image::{ImageBuf, ImageError, PixelFormat};

/// Detection mode of the tool.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DetectMode {
    /// Bright blobs on the grey image.
    #[default]
    Bright,
    /// Red targets on the RGB image.
    Red,
    /// White targets on the RGB image.
    White,
}

/// One run of the tool.
#[derive(Debug, Clone, PartialEq)]
pub struct DetectJob {
    /// The image file.
    pub image: PathBuf,
    /// The mode.
    pub mode: DetectMode,
    /// Bright-mode threshold (marker pixels are strictly above it).
    pub threshold: u8,
    /// Smallest blob, pixels.
    pub min_area: u32,
    /// Smallest roundness, 0..=1.
    pub min_roundness: f64,
    /// The output CSV.
    pub out: PathBuf,
}

/// What a run found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DetectReport {
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Detections written.
    pub detections: usize,
    /// Blobs rejected by the area and shape filters.
    pub rejected: u32,
    /// Accepted blobs beyond the detection capacity.
    pub overflow: u32,
}

/// Errors of the tool; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum DetectToolError {
    /// The image file was refused (missing, truncated, too large, undecodable).
    #[error(transparent)]
    ImageFile(#[from] crate::image_file::ImageFileError),
    /// The output could not be written (names the file).
    #[error(transparent)]
    Output(#[from] ocellus_files::OutputError),
    /// The image could not be read or decoded.
    #[error("{path}: cannot read the image: {reason}")]
    Image {
        /// The image file.
        path: PathBuf,
        /// The decoder's message.
        reason: String,
    },
    /// The image does not fit an image buffer.
    #[error("{path}: {source}")]
    Buffer {
        /// The image file.
        path: PathBuf,
        /// Why.
        source: ImageError,
    },
    /// The detector refused the settings or the image.
    #[error("{path}: detection: {source}")]
    Detect {
        /// The image file.
        path: PathBuf,
        /// Why.
        source: DetectError,
    },
    /// The CSV could not be written.
    #[error("{path}: cannot write: {source}")]
    Write {
        /// The CSV file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// Loads an image file as GRAY8 (`format = Gray8`) or RGB24 (`Rgb24`).
pub fn load_image(path: &Path, format: PixelFormat) -> Result<ImageBuf, DetectToolError> {
    let img = crate::image_file::read(path)?;
    let (w, h) = (img.width(), img.height());
    let data = match format {
        PixelFormat::Rgb24 => img.into_rgb8().into_raw(),
        _ => img.into_luma8().into_raw(),
    };
    let format = if format == PixelFormat::Rgb24 {
        PixelFormat::Rgb24
    } else {
        PixelFormat::Gray8
    };
    ImageBuf::from_vec(data, w, h, format).map_err(|source| DetectToolError::Buffer {
        path: path.to_owned(),
        source,
    })
}

/// Runs the tool.
pub fn run(job: &DetectJob) -> Result<DetectReport, DetectToolError> {
    let (mode, format) = match job.mode {
        DetectMode::Bright => (
            Mode::Bright {
                threshold: job.threshold,
            },
            PixelFormat::Gray8,
        ),
        DetectMode::Red => (Mode::Colour(ColourTarget::red()), PixelFormat::Rgb24),
        DetectMode::White => (Mode::Colour(ColourTarget::white()), PixelFormat::Rgb24),
    };
    let image = load_image(&job.image, format)?;
    let config = DetectorConfig {
        mode,
        min_area: job.min_area,
        min_roundness: job.min_roundness,
        ..DetectorConfig::default()
    };
    let detect_err = |source| DetectToolError::Detect {
        path: job.image.clone(),
        source,
    };
    let mut detector = Detector::new(config, image.width()).map_err(detect_err)?;
    let mut found = Detections::new();
    detector
        .detect(&image.view(), &mut found)
        .map_err(detect_err)?;
    let write_err = |source| DetectToolError::Write {
        path: job.out.clone(),
        source,
    };
    let mut out = ocellus_files::Output::create(&job.out, ocellus_files::Replace::Yes)?;
    writeln!(out, "x,y,area").map_err(write_err)?;
    for d in found.iter() {
        // 17 significant digits: the f64 round-trips exactly.
        writeln!(out, "{:.17e},{:.17e},{}", d.x, d.y, d.area).map_err(write_err)?;
    }
    out.commit()?;
    Ok(DetectReport {
        width: image.width(),
        height: image.height(),
        detections: found.len(),
        rejected: found.rejected(),
        overflow: found.overflow(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_a_square_blob_and_names_missing_files() {
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("blob.png");
        let mut img = image::GrayImage::new(32, 24);
        for (x, y) in [(10, 5), (11, 5), (10, 6), (11, 6)] {
            img.put_pixel(x, y, image::Luma([200]));
        }
        img.save(&png).unwrap();
        let job = DetectJob {
            image: png,
            mode: DetectMode::Bright,
            threshold: 100,
            min_area: 4,
            min_roundness: 0.2,
            out: dir.path().join("out.csv"),
        };
        let r = run(&job).unwrap();
        assert_eq!((r.width, r.height, r.detections), (32, 24, 1));
        let csv = std::fs::read_to_string(&job.out).unwrap();
        let mut lines = csv.lines();
        assert_eq!(lines.next(), Some("x,y,area"));
        let row: Vec<f64> = lines
            .next()
            .unwrap()
            .split(',')
            .map(|v| v.parse().unwrap())
            .collect();
        assert_eq!(row, vec![10.5, 5.5, 4.0]);
        let missing = DetectJob {
            image: dir.path().join("nope.png"),
            ..job
        };
        let e = run(&missing).unwrap_err().to_string();
        assert!(e.contains("nope.png"), "{e}");
    }
}
