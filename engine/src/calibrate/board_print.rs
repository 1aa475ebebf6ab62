//! `ocellus calibrate board --print FILE`: a printable chessboard or ChArUco board (SVG or
//! PNG by the file's extension), laid out on an A4 or Letter page by the
//! `calib-targets-print` crate, in OpenCV's layout — what `calibrate intrinsics` and
//! `calibrate rig` then detect. Print it at 100 % scale and measure a square: that
//! measurement, not the nominal size, is the `--spacing` to give.

use std::path::PathBuf;

use calib_targets_print::{
    CharucoTargetSpec, ChessboardTargetSpec, PageOrientation, PageSize, PrintableTargetDocument,
    TargetSpec, render_target_bundle,
};
use serde::Serialize;

use super::error::CalibrateError;

/// The board to print.
#[derive(Debug, Clone, PartialEq)]
pub enum PrintBoard {
    /// A chessboard of `rows × cols` inner corners.
    Chessboard {
        /// Inner-corner rows.
        rows: usize,
        /// Inner-corner columns.
        cols: usize,
    },
    /// A ChArUco board of `squares_x × squares_y` squares.
    Charuco {
        /// Squares across.
        squares_x: usize,
        /// Squares down.
        squares_y: usize,
        /// Marker side, millimetres.
        marker_mm: f64,
        /// ArUco dictionary, OpenCV's name.
        dictionary: String,
    },
}

/// The page.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Page {
    /// ISO A4, 210 × 297 mm.
    A4,
    /// US Letter, 8.5 × 11 in.
    Letter,
}

/// What `ocellus calibrate board --print` does.
#[derive(Debug, Clone)]
pub struct BoardPrintJob {
    /// The board.
    pub board: PrintBoard,
    /// Square side, millimetres.
    pub square_mm: f64,
    /// The page.
    pub page: Page,
    /// Landscape rather than portrait (otherwise portrait, or landscape when only that
    /// fits).
    pub landscape: bool,
    /// PNG resolution, dots per inch.
    pub dpi: u32,
    /// The file: `.svg` or `.png`.
    pub out: PathBuf,
}

/// What was written.
#[derive(Debug, Clone, Serialize)]
pub struct BoardPrintOutcome {
    /// The file.
    pub out: PathBuf,
    /// Board width × height, millimetres (squares only).
    pub board_mm: (f64, f64),
    /// The page.
    pub page: Page,
    /// Landscape.
    pub landscape: bool,
}

fn arg(flag: &'static str, value: impl ToString, reason: impl Into<String>) -> CalibrateError {
    CalibrateError::Argument {
        flag,
        value: value.to_string(),
        reason: reason.into(),
    }
}

/// Renders the board and writes it; an error (nothing written) when it does not fit the
/// page or a value is invalid.
pub fn run(job: &BoardPrintJob) -> Result<BoardPrintOutcome, CalibrateError> {
    if !(job.square_mm > 0.0 && job.square_mm.is_finite() && job.square_mm <= 1000.0) {
        return Err(arg(
            "spacing",
            job.square_mm,
            "the square side in mm, at most 1000",
        ));
    }
    if !(30..=2400).contains(&job.dpi) {
        return Err(arg("dpi", job.dpi, "must be 30 to 2400"));
    }
    let ext = job
        .out
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let png = match ext.as_deref() {
        Some("png") => true,
        Some("svg") => false,
        _ => {
            return Err(arg(
                "print",
                job.out.display(),
                "the file must end in .svg or .png",
            ));
        }
    };
    let (target, board_mm) = match &job.board {
        PrintBoard::Chessboard { rows, cols } => {
            if *rows < 2 || *cols < 2 || *rows > 200 || *cols > 200 {
                return Err(arg(
                    "rows/--cols",
                    format!("{rows}x{cols}"),
                    "2 to 200 inner corners each way",
                ));
            }
            (
                TargetSpec::Chessboard(ChessboardTargetSpec::new(
                    *rows as u32,
                    *cols as u32,
                    job.square_mm,
                )),
                (
                    (*cols + 1) as f64 * job.square_mm,
                    (*rows + 1) as f64 * job.square_mm,
                ),
            )
        }
        PrintBoard::Charuco {
            squares_x,
            squares_y,
            marker_mm,
            dictionary,
        } => {
            // The detector's own checks (sizes, marker, dictionary and its size).
            let board = ocellus_capture::charuco::CharucoBoard {
                squares_x: *squares_x,
                squares_y: *squares_y,
                square: job.square_mm,
                marker: *marker_mm,
                dictionary: dictionary.clone(),
            };
            let spec = board
                .detector_spec()
                .map_err(|e| arg("rows/--cols/--marker-size/--dictionary", "", e.to_string()))?;
            (
                TargetSpec::Charuco(CharucoTargetSpec::new(
                    *squares_y as u32,
                    *squares_x as u32,
                    job.square_mm,
                    marker_mm / job.square_mm,
                    spec.dictionary,
                )),
                (
                    *squares_x as f64 * job.square_mm,
                    *squares_y as f64 * job.square_mm,
                ),
            )
        }
    };
    let mut doc = PrintableTargetDocument::new(target);
    doc.page.size = match job.page {
        Page::A4 => PageSize::A4,
        Page::Letter => PageSize::Letter,
    };
    doc.render.png_dpi = job.dpi;
    // Portrait unless asked otherwise, turned to landscape when only that fits.
    let orientations: &[bool] = if job.landscape {
        &[true]
    } else {
        &[false, true]
    };
    let mut failure = String::new();
    let mut rendered = None;
    for &landscape in orientations {
        doc.page.orientation = if landscape {
            PageOrientation::Landscape
        } else {
            PageOrientation::Portrait
        };
        match render_target_bundle(&doc) {
            Ok(bundle) => {
                rendered = Some((bundle, landscape));
                break;
            }
            Err(e) => failure = e.to_string(),
        }
    }
    let Some((bundle, landscape)) = rendered else {
        return Err(arg(
            "print",
            job.out.display(),
            format!(
                "{failure} (the board is {:.0}x{:.0} mm; use smaller squares, fewer of them \
                 or another --page)",
                board_mm.0, board_mm.1
            ),
        ));
    };
    let bytes: &[u8] = if png {
        &bundle.png_bytes
    } else {
        bundle.svg_text.as_bytes()
    };
    ocellus_files::write(&job.out, bytes, ocellus_files::Replace::Yes)
        .map_err(|e| arg("print", job.out.display(), e.to_string()))?;
    Ok(BoardPrintOutcome {
        out: job.out.clone(),
        board_mm,
        page: job.page,
        landscape,
    })
}
