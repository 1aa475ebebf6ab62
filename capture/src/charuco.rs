//! ChArUco board detection: the inner chessboard corners of a ChArUco board, each with
//! its OpenCV corner ID, wherever the board is partly seen.
//!
//! A ChArUco board is a chessboard whose white squares carry ArUco markers; the markers
//! name the squares, so a board covered in part, cut by the image edge or seen from a
//! steep angle still yields corners with known board positions. Layout and numbering
//! are OpenCV's (`cv::aruco::CharucoBoard`, its default since 4.6, which is also what
//! aniposelib draws): `squares_x × squares_y` squares of side `square`, the top-left
//! square black, markers of side `marker` on the white squares numbered row by row from
//! the top-left; inner corner `id = r · (squares_x − 1) + c` at board point
//! `((c + 1) · square, (r + 1) · square)` from the board's top-left corner. (OpenCV's
//! legacy pattern, `setLegacyPattern(true)`, differs only for an even number of rows and
//! is not supported.)
//!
//! Detection is the `calib-targets-charuco` crate's (ChESS corners, grid, marker decoding
//! against the dictionary, alignment of the markers to the board); every corner is then
//! refined on the raw image with [`ocellus_triangulate::calibrate::subpix::corner_subpix`]
//! like the chessboard's corners ([`crate::chessboard`]).

use calib_targets_charuco::{
    CharucoBoardSpec, CharucoDetection, CharucoDetector, CharucoParams, GrayImageView,
    resolve_dictionary,
};
use chess_corners::UpscaleConfig;
use nalgebra::Point2;
use ocellus_triangulate::calibrate::subpix::{GrayImage, SubPixOptions, corner_subpix};

use crate::image::{ImageView, PixelFormat};

/// Fewest corners for a view to count: 6 (a homography needs 4 in general position;
/// fewer than 6 on a partly seen board are often on one line).
pub const MIN_CHARUCO_CORNERS: usize = 6;

/// The detector's ChESS-strength floor for grid corners (`CharucoParams::for_board`'s).
const STRENGTH: f32 = 33.0;
/// The floor on the upscaled pass: the interpolated image's marker-bit saddles respond
/// more strongly, and a higher floor keeps them out of the grid (all 24 corners of
/// OpenCV's tutorial photo at 45, 23 at 33).
const UPSCALED_STRENGTH: f32 = 45.0;

/// A ChArUco board, as printed.
#[derive(Debug, Clone, PartialEq)]
pub struct CharucoBoard {
    /// Squares across (OpenCV's `squaresX`).
    pub squares_x: usize,
    /// Squares down (OpenCV's `squaresY`).
    pub squares_y: usize,
    /// Square side, in the calibration's unit.
    pub square: f64,
    /// Marker side, same unit (less than `square`).
    pub marker: f64,
    /// The ArUco dictionary, by OpenCV's name, e.g. `DICT_6X6_250`.
    pub dictionary: String,
}

impl CharucoBoard {
    /// Inner corners across and down.
    pub fn inner(&self) -> (usize, usize) {
        (self.squares_x - 1, self.squares_y - 1)
    }

    /// The board point of inner corner `id`, `None` outside the board.
    pub fn corner_point(&self, id: u32) -> Option<Point2<f64>> {
        let (cols, rows) = self.inner();
        let id = id as usize;
        (id < cols * rows).then(|| {
            Point2::new(
                ((id % cols) + 1) as f64 * self.square,
                ((id / cols) + 1) as f64 * self.square,
            )
        })
    }

    /// Checks the board and builds the detector's description of it.
    pub fn detector_spec(&self) -> Result<CharucoBoardSpec, CharucoError> {
        if self.squares_x < 3 || self.squares_y < 3 || self.squares_x > 200 || self.squares_y > 200
        {
            return Err(CharucoError::Board {
                field: "squares",
                reason: format!(
                    "{}x{} squares: a ChArUco board needs 3 to 200 squares each way",
                    self.squares_x, self.squares_y
                ),
            });
        }
        if !(self.square > 0.0 && self.square.is_finite()) {
            return Err(CharucoError::Board {
                field: "square",
                reason: format!("{}: must be a positive length", self.square),
            });
        }
        if !(self.marker > 0.0 && self.marker < self.square) {
            return Err(CharucoError::Board {
                field: "marker",
                reason: format!(
                    "{}: the marker side must be positive and smaller than the square ({})",
                    self.marker, self.square
                ),
            });
        }
        let dictionary =
            resolve_dictionary(&self.dictionary).ok_or_else(|| CharucoError::Board {
                field: "dictionary",
                reason: format!(
                    "`{}` is not a known ArUco dictionary (OpenCV names such as DICT_4X4_50, \
                 DICT_5X5_100, DICT_6X6_250, DICT_ARUCO_ORIGINAL)",
                    self.dictionary
                ),
            })?;
        let markers = (self.squares_x * self.squares_y) / 2;
        if dictionary.codes().len() < markers {
            return Err(CharucoError::Board {
                field: "dictionary",
                reason: format!(
                    "{} has {} markers; a {}x{} board needs {markers}",
                    self.dictionary,
                    dictionary.codes().len(),
                    self.squares_x,
                    self.squares_y
                ),
            });
        }
        Ok(CharucoBoardSpec::new(
            self.squares_y as u32,
            self.squares_x as u32,
            self.square as f32,
            (self.marker / self.square) as f32,
            dictionary,
        ))
    }
}

/// Why the detector could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CharucoError {
    /// The image is not GRAY8.
    #[error("ChArUco detection needs GRAY8 images, got {format:?}")]
    WrongPixelFormat {
        /// The format.
        format: PixelFormat,
    },
    /// The board description is invalid.
    #[error("ChArUco board {field}: {reason}")]
    Board {
        /// The field.
        field: &'static str,
        /// Why.
        reason: String,
    },
}

/// A detected corner.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CharucoCorner {
    /// OpenCV's corner ID.
    pub id: u32,
    /// Its board point (see the module docs).
    pub board: Point2<f64>,
    /// Its pixel (pixel (0, 0)'s centre at (0.0, 0.0)).
    pub pixel: Point2<f64>,
}

/// What [`find_charuco`] found in one image.
#[derive(Debug, Clone, PartialEq)]
pub enum CharucoSearch {
    /// At least [`MIN_CHARUCO_CORNERS`] corners, sorted by ID.
    Found(Vec<CharucoCorner>),
    /// Not found, and why.
    Missed(String),
}

/// Half window of the corner refinement at most, OpenCV's CharucoDetector's (10).
pub const MAX_CHARUCO_HALF_WINDOW: usize = 10;

/// Finds the corners of `board` in `image` (see the module docs). `subpix.half_window`
/// bounds the per-corner refinement window ([`MAX_CHARUCO_HALF_WINDOW`] as OpenCV).
pub fn find_charuco(
    image: &ImageView<'_>,
    board: &CharucoBoard,
    subpix: &SubPixOptions,
) -> Result<CharucoSearch, CharucoError> {
    if image.format() != PixelFormat::Gray8 {
        return Err(CharucoError::WrongPixelFormat {
            format: image.format(),
        });
    }
    let spec = board.detector_spec()?;
    let (w, h) = (image.width() as usize, image.height() as usize);
    let packed = image.packed();
    let view = GrayImageView {
        width: w,
        height: h,
        data: &packed,
    };
    let full = board.inner().0 * board.inner().1;
    let mut best: Option<CharucoDetection> = None;
    let mut last_miss = String::from("no ChArUco board");
    // The detector's defaults first; where they miss corners, the corner pass on the
    // image upscaled twofold (a board of small squares: its ChESS ring is too coarse
    // for them, the failure on OpenCV's 640x480 tutorial photo) with two strength
    // floors; the most corners win. Sharing each front end's corner cloud.
    'sweep: for (upscale, strengths) in [
        (1u32, &[STRENGTH][..]),
        (2, &[UPSCALED_STRENGTH, STRENGTH][..]),
    ] {
        let mut params = CharucoParams::for_board(spec);
        if upscale > 1 {
            params.chess.upscale = UpscaleConfig::Fixed(upscale);
        }
        let corner_pass = params.chess;
        let mut cloud = None;
        for &strength in strengths {
            let mut p = CharucoParams::for_board(spec);
            p.chess = corner_pass;
            p.chessboard.min_corner_strength = strength;
            let detector = CharucoDetector::new(p).map_err(|e| CharucoError::Board {
                field: "squares",
                reason: e.to_string(),
            })?;
            let cloud = cloud.get_or_insert_with(|| detector.detect_corners(&view));
            match detector.detect_with_corners(&view, cloud) {
                Ok(d) => {
                    if best
                        .as_ref()
                        .is_none_or(|b| d.corners.len() > b.corners.len())
                    {
                        best = Some(d);
                    }
                }
                Err(e) => last_miss = format!("no ChArUco board: {e}"),
            }
            if best.as_ref().is_some_and(|b| b.corners.len() >= full) {
                break 'sweep;
            }
        }
    }
    let Some(det) = best else {
        return Ok(CharucoSearch::Missed(last_miss));
    };
    let mut corners: Vec<CharucoCorner> = det
        .corners
        .iter()
        .filter_map(|c| {
            Some(CharucoCorner {
                id: c.id,
                board: board.corner_point(c.id)?,
                pixel: Point2::new(f64::from(c.position.x), f64::from(c.position.y)),
            })
        })
        .collect();
    corners.sort_by_key(|c| c.id);
    corners.dedup_by_key(|c| c.id);
    if corners.len() < MIN_CHARUCO_CORNERS {
        return Ok(CharucoSearch::Missed(format!(
            "only {} ChArUco corner(s) identified; at least {MIN_CHARUCO_CORNERS} are needed",
            corners.len()
        )));
    }
    let Ok(gray) = GrayImage::new(image.data(), w, h, image.stride()) else {
        return Ok(CharucoSearch::Missed("image buffer too small".into()));
    };
    // Refinement: OpenCV's CharucoDetector rule for the window, per corner: the pixel
    // distance to the nearest marker corner less 2, within 1 to `subpix.half_window`
    // (OpenCV: 10) — the window must not reach a marker's border. The marker corners
    // sit `(square - marker) / 2` along both board axes from the chessboard corner;
    // their pixel offsets come from the local board axes, measured to the neighbouring
    // corners. Also bounded by the image edge.
    let inset = 0.5 * (board.square - board.marker) / board.square;
    let (cols, _) = board.inner();
    let pixel_of = |id: u32| {
        corners
            .binary_search_by_key(&id, |c| c.id)
            .ok()
            .map(|k| corners[k].pixel)
    };
    let axis = |id: u32, step: i64, ok: &dyn Fn(i64) -> bool| -> Option<nalgebra::Vector2<f64>> {
        let (fwd, back) = (id as i64 + step, id as i64 - step);
        let f = ok(fwd).then(|| pixel_of(fwd as u32)).flatten();
        let b = ok(back).then(|| pixel_of(back as u32)).flatten();
        let p = pixel_of(id)?;
        match (f, b) {
            (Some(f), Some(b)) => Some(0.5 * (f - b)),
            (Some(f), None) => Some(f - p),
            (None, Some(b)) => Some(p - b),
            (None, None) => None,
        }
    };
    let windows: Vec<Option<usize>> = corners
        .iter()
        .map(|c| {
            let total = (cols * board.inner().1) as i64;
            let eu = axis(c.id, 1, &|k| {
                k >= 0 && k < total && k / cols as i64 == i64::from(c.id) / cols as i64
            })?;
            let ev = axis(c.id, cols as i64, &|k| k >= 0 && k < total)?;
            let nearest = [eu + ev, eu - ev]
                .iter()
                .map(|d| inset * d.norm())
                .fold(f64::INFINITY, f64::min);
            let p = c.pixel;
            let edge =
                p.x.min(p.y)
                    .min(w as f64 - 1.0 - p.x)
                    .min(h as f64 - 1.0 - p.y)
                    - 2.0;
            let limit = (nearest - 2.0).min(edge).floor();
            (limit >= 1.0).then(|| (limit as usize).min(subpix.half_window))
        })
        .collect();
    for (c, window) in corners.iter_mut().zip(windows) {
        let Some(half_window) = window else { continue };
        let p = c.pixel;
        let sp = SubPixOptions {
            half_window,
            ..*subpix
        };
        if let Ok(Some(q)) = corner_subpix(&gray, p, &sp)
            && (q - p).norm() < half_window as f64
        {
            c.pixel = q;
        }
    }
    Ok(CharucoSearch::Found(corners))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn board() -> CharucoBoard {
        CharucoBoard {
            squares_x: 5,
            squares_y: 7,
            square: 0.04,
            marker: 0.02,
            dictionary: "DICT_6X6_250".into(),
        }
    }

    #[test]
    fn corner_ids_follow_opencv_numbering() {
        let b = board();
        assert_eq!(b.inner(), (4, 6));
        assert_eq!(b.corner_point(0), Some(Point2::new(0.04, 0.04)));
        assert_eq!(b.corner_point(3), Some(Point2::new(0.16, 0.04)));
        assert_eq!(b.corner_point(4), Some(Point2::new(0.04, 0.08)));
        assert_eq!(b.corner_point(23), Some(Point2::new(0.16, 0.24)));
        assert_eq!(b.corner_point(24), None);
    }

    #[test]
    fn bad_boards_name_the_field() {
        let field = |b: CharucoBoard| match b.detector_spec() {
            Err(CharucoError::Board { field, .. }) => field,
            other => panic!("{other:?}"),
        };
        assert_eq!(
            field(CharucoBoard {
                squares_x: 2,
                ..board()
            }),
            "squares"
        );
        assert_eq!(
            field(CharucoBoard {
                square: f64::NAN,
                ..board()
            }),
            "square"
        );
        assert_eq!(
            field(CharucoBoard {
                marker: 0.05,
                ..board()
            }),
            "marker"
        );
        assert_eq!(
            field(CharucoBoard {
                dictionary: "DICT_9X9".into(),
                ..board()
            }),
            "dictionary"
        );
        // 20x20 squares need 200 markers; DICT_4X4_50 has 50.
        assert_eq!(
            field(CharucoBoard {
                squares_x: 20,
                squares_y: 20,
                dictionary: "DICT_4X4_50".into(),
                ..board()
            }),
            "dictionary"
        );
        assert!(board().detector_spec().is_ok());
    }

    #[test]
    fn a_blank_image_is_missed_with_a_reason_and_colour_is_refused() {
        let img = crate::image::ImageBuf::from_vec(vec![128; 64 * 48], 64, 48, PixelFormat::Gray8)
            .unwrap();
        match find_charuco(&img.view(), &board(), &SubPixOptions::default()).unwrap() {
            CharucoSearch::Missed(why) => assert!(why.contains("ChArUco"), "{why}"),
            CharucoSearch::Found(c) => panic!("{c:?}"),
        }
        let rgb =
            crate::image::ImageBuf::from_vec(vec![128; 64 * 48 * 3], 64, 48, PixelFormat::Rgb24)
                .unwrap();
        assert!(matches!(
            find_charuco(&rgb.view(), &board(), &SubPixOptions::default()),
            Err(CharucoError::WrongPixelFormat { .. })
        ));
    }
}
