//! `ocellus calibrate …`: the command line of the calibration commands, turned into the
//! library's jobs ([`ocellus_engine::calibrate`]), run with a progress bar, and their
//! outcomes printed ([`crate::report::calibrate`]).

use std::path::PathBuf;

use anyhow::{Context, Result};
use ocellus_engine::calibrate::board_print::{self, BoardPrintJob, Page, PrintBoard};
use ocellus_engine::calibrate::board_rig::{self, BoardRigJob};
use ocellus_engine::calibrate::intrinsics::{self, IntrinsicsJob, Target};
use ocellus_engine::calibrate::live::{LiveOptions, LiveUi};
use ocellus_engine::calibrate::wand::{self, DEFAULT_MIN_PAIR_SAMPLES, WandInput, WandJob};
use ocellus_engine::calibrate::world::{self, WorldJob, WorldMethod};
use ocellus_engine::outputs::ui::CalibrationFeed;
use ocellus_engine::rig::outputs::UiSettings;

use crate::progress::Bar;
use crate::report;

/// `ocellus calibrate`.
#[derive(Debug, Clone, clap::Args)]
pub struct CalibrateArgs {
    /// What to calibrate.
    #[command(subcommand)]
    pub command: CalibrateCommand,
}

impl CalibrateArgs {
    /// Whether the command collects live (starts a rig) rather than reading files.
    pub fn is_live(&self) -> bool {
        matches!(&self.command, CalibrateCommand::Wand(w) if w.live.is_some())
    }
}

/// The calibration commands.
#[derive(Debug, Clone, clap::Subcommand)]
pub enum CalibrateCommand {
    /// One camera's intrinsics (K, distortion) from images of a planar target.
    Intrinsics(IntrinsicsArgs),
    /// All cameras' extrinsics from a wand recording (bundle adjustment).
    Wand(WandArgs),
    /// A printable calibration board (chessboard or ChArUco), SVG or PNG.
    Board(BoardArgs),
    /// A rig's extrinsics (and each camera's intrinsics) from images of a chessboard or
    /// ChArUco board seen by several cameras at once; an alternative to the wand.
    Rig(RigArgs),
    /// The world origin and axes from an L-frame (or floor) recording.
    World(WorldArgs),
}

/// The planar target.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TargetArg {
    /// A symmetric grid of circles (`--rows × --cols` circles).
    Circles,
    /// A chessboard (`--rows × --cols` inner corners).
    Chessboard,
    /// A ChArUco board (`--rows × --cols` squares, OpenCV's squaresY × squaresX;
    /// `--spacing` the square side, `--marker-size` the marker side, `--dictionary`).
    Charuco,
}

/// A board target (`calibrate rig`, `calibrate board`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BoardTargetArg {
    /// A chessboard (`--rows × --cols` inner corners).
    Chessboard,
    /// A ChArUco board (`--rows × --cols` squares, OpenCV's squaresY × squaresX;
    /// `--spacing` the square side, `--marker-size` the marker side, `--dictionary`).
    Charuco,
}

/// Arguments of `ocellus calibrate intrinsics`.
#[derive(Debug, Clone, clap::Args)]
pub struct IntrinsicsArgs {
    /// Directory of target images (PNG, JPEG, PGM), all of one camera at one resolution.
    #[arg(long)]
    pub images: PathBuf,
    /// The target type.
    #[arg(long, value_enum)]
    pub target: TargetArg,
    /// Rows of circles, of inner corners of a chessboard, or of squares of a ChArUco board.
    #[arg(long)]
    pub rows: usize,
    /// Columns of circles, of inner corners of a chessboard, or of squares of a ChArUco
    /// board.
    #[arg(long)]
    pub cols: usize,
    /// Centre-to-centre (corner-to-corner) spacing, in the calibration's unit.
    #[arg(long)]
    pub spacing: f64,
    /// Calibration file to write or update.
    #[arg(long)]
    pub out: PathBuf,
    /// The camera's name in the calibration file.
    #[arg(long)]
    pub camera: String,
    /// Expected image size `WxH`; images of another size are an error.
    #[arg(long, value_parser = parse_size)]
    pub size: Option<(u32, u32)>,
    /// ChArUco marker side, in the calibration's unit (with `--target charuco`).
    #[arg(long, required_if_eq("target", "charuco"))]
    pub marker_size: Option<f64>,
    /// ChArUco marker dictionary, OpenCV's name (with `--target charuco`).
    #[arg(long, default_value = "DICT_4X4_50")]
    pub dictionary: String,
    /// Also write the detected target points of every image (JSON: per image its file
    /// name, its points in board order or `null`, and why it was missed), e.g. to compare
    /// them with another tool. Written only when the calibration succeeds.
    #[arg(long)]
    pub corners_out: Option<PathBuf>,
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("`{s}`: expected WIDTHxHEIGHT, e.g. 1280x1024"))?;
    match (w.trim().parse::<u32>(), h.trim().parse::<u32>()) {
        (Ok(w), Ok(h)) if w > 0 && h > 0 => Ok((w, h)),
        _ => Err(format!("`{s}`: expected WIDTHxHEIGHT, e.g. 1280x1024")),
    }
}

/// Arguments of `ocellus calibrate board`.
#[derive(Debug, Clone, clap::Args)]
pub struct BoardArgs {
    /// Write the board to this file: `.svg` or `.png`.
    #[arg(long)]
    pub print: PathBuf,
    /// `chessboard` or `charuco`.
    #[arg(long, value_enum)]
    pub target: BoardTargetArg,
    /// Inner-corner rows (chessboard) or squares down (ChArUco).
    #[arg(long)]
    pub rows: usize,
    /// Inner-corner columns (chessboard) or squares across (ChArUco).
    #[arg(long)]
    pub cols: usize,
    /// Square side, millimetres.
    #[arg(long)]
    pub spacing: f64,
    /// ChArUco marker side, millimetres.
    #[arg(long, required_if_eq("target", "charuco"))]
    pub marker_size: Option<f64>,
    /// ChArUco marker dictionary, OpenCV's name.
    #[arg(long, default_value = "DICT_4X4_50")]
    pub dictionary: String,
    /// Page: a4 or letter.
    #[arg(long, default_value = "a4")]
    pub page: PageArg,
    /// Landscape rather than portrait.
    #[arg(long)]
    pub landscape: bool,
    /// PNG resolution, dots per inch.
    #[arg(long, default_value_t = 300)]
    pub dpi: u32,
}

/// `calibrate board --page`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PageArg {
    /// ISO A4.
    A4,
    /// US Letter.
    Letter,
}

/// Arguments of `ocellus calibrate rig`.
#[derive(Debug, Clone, clap::Args)]
pub struct RigArgs {
    /// A camera and its image directory, `NAME=DIR`; once per camera (at least two).
    /// Images of different cameras with the same frame number (the last digits of the
    /// file name: left07.jpg, right07.jpg) are one shot.
    #[arg(long = "camera", value_parser = parse_camera_dir, required = true)]
    pub cameras: Vec<(String, PathBuf)>,
    /// The board: `chessboard` or `charuco`.
    #[arg(long, value_enum, default_value = "chessboard")]
    pub target: BoardTargetArg,
    /// Inner-corner rows of the chessboard, or squares down of the ChArUco board.
    #[arg(long)]
    pub rows: usize,
    /// Inner-corner columns of the chessboard, or squares across of the ChArUco board.
    #[arg(long)]
    pub cols: usize,
    /// Square side, in the calibration's unit.
    #[arg(long)]
    pub spacing: f64,
    /// ChArUco marker side, in the calibration's unit (with `--target charuco`).
    #[arg(long, required_if_eq("target", "charuco"))]
    pub marker_size: Option<f64>,
    /// ChArUco marker dictionary, OpenCV's name (with `--target charuco`).
    #[arg(long, default_value = "DICT_4X4_50")]
    pub dictionary: String,
    /// Calibration file to write (replaced on success).
    #[arg(long)]
    pub out: PathBuf,
}

fn parse_camera_dir(s: &str) -> Result<(String, PathBuf), String> {
    match s.split_once('=') {
        Some((name, dir)) if !name.is_empty() && !dir.is_empty() => {
            Ok((name.to_owned(), PathBuf::from(dir)))
        }
        _ => Err(format!("`{s}`: expected NAME=DIR, e.g. left=shots/left")),
    }
}

/// Arguments of `ocellus calibrate wand`.
#[derive(Debug, Clone, clap::Args)]
pub struct WandArgs {
    /// Calibration file supplying the intrinsics (its extrinsics are ignored; e.g. the
    /// output of `ocellus calibrate intrinsics` for every camera).
    #[arg(long)]
    pub calibration: PathBuf,
    /// The wand recording: a `frame,camera,x,y` CSV of 2-D detections (raw pixels), or a
    /// directory of per-camera frame recordings (`ocellus capture --record`).
    #[arg(long, required_unless_present = "live", conflicts_with = "live")]
    pub recording: Option<PathBuf>,
    /// Collect live instead: start this rig's capture processes and take the wand
    /// samples from their frames for `--seconds` (Ctrl-C ends the collection early).
    #[arg(long, value_name = "RIG.toml")]
    pub live: Option<PathBuf>,
    /// Live collection time, seconds, from the first frame set.
    #[arg(long, default_value_t = 30.0, requires = "live")]
    pub seconds: f64,
    /// Live: iceoryx2 prefix override (default: the rig's).
    #[arg(long, requires = "live")]
    pub iox_prefix: Option<String>,
    /// Live: serve the web UI's calibration view at ADDR:PORT (default 127.0.0.1:8610;
    /// docs/UI.md): every camera's coverage filling in, the samples per camera and pair,
    /// the weakest pair, then the result, which stays on the page until Ctrl-C.
    #[arg(long, value_name = "ADDR:PORT", num_args = 0..=1,
          default_missing_value = "127.0.0.1:8610", requires = "live")]
    pub ui: Option<std::net::SocketAddr>,
    /// Distance between the wand's two marker centres, in the calibration's unit (e.g.
    /// metres).
    #[arg(long)]
    pub wand_length: f64,
    /// Where to write the calibration (atomically; an existing file is replaced only on
    /// success).
    #[arg(long)]
    pub out: PathBuf,
    /// Smallest number of common samples for a camera pair to be used.
    #[arg(long, default_value_t = DEFAULT_MIN_PAIR_SAMPLES)]
    pub min_pair_samples: usize,
    /// Also refine fx, fy, cx, cy, k1, k2 of every camera in the bundle adjustment.
    #[arg(long)]
    pub refine_intrinsics: bool,
}

/// How the world frame is defined.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum WorldMethodArg {
    /// Three markers of an L-frame on the floor: corner = origin, long leg = +X.
    LFrame,
    /// Floor points, an origin marker and optionally a +X marker.
    Floor,
}

/// Arguments of `ocellus calibrate world`.
#[derive(Debug, Clone, clap::Args)]
pub struct WorldArgs {
    /// The calibration to move into the world frame (e.g. the output of `calibrate wand`).
    #[arg(long)]
    pub calibration: PathBuf,
    /// The L-frame recording, or for `--method floor` the floor-points recording
    /// (`frame,camera,x,y` CSV).
    #[arg(long)]
    pub recording: PathBuf,
    /// How the world frame is defined.
    #[arg(long, value_enum, default_value_t = WorldMethodArg::LFrame)]
    pub method: WorldMethodArg,
    /// Floor method: a recording of one marker lying at the world origin.
    #[arg(long)]
    pub origin: Option<PathBuf>,
    /// Floor method: a recording of one marker on the +X axis (default: the old +X
    /// projected onto the floor).
    #[arg(long)]
    pub x_towards: Option<PathBuf>,
    /// L-frame method: the known leg lengths `LONG,SHORT` (corner to marker centres);
    /// when given, the calibration is rescaled so the measured legs match.
    #[arg(long, value_parser = parse_legs)]
    pub leg_lengths: Option<(f64, f64)>,
    /// Where to write the calibration (may be the same file as --calibration).
    #[arg(long)]
    pub out: PathBuf,
}

fn parse_legs(s: &str) -> Result<(f64, f64), String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("`{s}`: expected two numbers LONG,SHORT"))?;
    match v[..] {
        [a, b] => Ok((a, b)),
        _ => Err(format!("`{s}`: expected two numbers LONG,SHORT")),
    }
}

impl From<TargetArg> for Target {
    fn from(t: TargetArg) -> Self {
        match t {
            TargetArg::Circles => Target::Circles,
            TargetArg::Chessboard => Target::Chessboard,
            TargetArg::Charuco => Target::Charuco,
        }
    }
}

impl From<WorldMethodArg> for WorldMethod {
    fn from(m: WorldMethodArg) -> Self {
        match m {
            WorldMethodArg::LFrame => WorldMethod::LFrame,
            WorldMethodArg::Floor => WorldMethod::Floor,
        }
    }
}

impl From<IntrinsicsArgs> for IntrinsicsJob {
    fn from(a: IntrinsicsArgs) -> Self {
        IntrinsicsJob {
            images: a.images,
            target: a.target.into(),
            rows: a.rows,
            cols: a.cols,
            spacing: a.spacing,
            out: a.out,
            camera: a.camera,
            size: a.size,
            charuco: a.marker_size.map(|m| (m, a.dictionary)),
        }
    }
}

impl From<WorldArgs> for WorldJob {
    fn from(a: WorldArgs) -> Self {
        WorldJob {
            calibration: a.calibration,
            recording: a.recording,
            method: a.method.into(),
            origin: a.origin,
            x_towards: a.x_towards,
            leg_lengths: a.leg_lengths,
            out: a.out,
        }
    }
}

impl WandArgs {
    /// The job; a live collection runs this executable's capture processes.
    fn job(self) -> Result<WandJob> {
        let input = match (self.live, self.recording) {
            (Some(rig), _) => WandInput::Live(LiveOptions {
                rig,
                seconds: self.seconds,
                iox_prefix: self.iox_prefix,
                exe: std::env::current_exe().context("cannot find the ocellus executable")?,
                ui: self.ui.map(|addr| LiveUi {
                    settings: UiSettings {
                        name: None,
                        address: addr.ip(),
                        port: addr.port(),
                    },
                    feed: CalibrationFeed::new(),
                }),
            }),
            (None, Some(path)) => WandInput::Recording(path),
            // clap requires one of the two.
            (None, None) => anyhow::bail!("give --recording FILE or --live RIG.toml"),
        };
        Ok(WandJob {
            calibration: self.calibration,
            input,
            wand_length: self.wand_length,
            out: self.out,
            min_pair_samples: self.min_pair_samples,
            refine_intrinsics: self.refine_intrinsics,
        })
    }
}

/// `calibrate wand`: collect, print what was collected, solve, print the result.
fn wand_steps(job: &WandJob) -> Result<()> {
    let collected = wand::collect(job, &Bar::stderr())?;
    // Printed before the calibration runs: when it fails, these counts say why.
    report::calibrate::wand_collection(&collected.collection.summary)?;
    let outcome = wand::solve(job, collected)?;
    report::calibrate::wand(&outcome)?;
    Ok(())
}

/// With `--ui`: the result stays on the page until Ctrl-C (or SIGTERM/SIGHUP); a failure
/// is shown for as long as it takes an open page to get it (at most a second), then the
/// command ends with its error.
fn show_until_interrupted(feed: &CalibrationFeed, ok: bool) -> Result<()> {
    if !ok {
        feed.delivered_within(std::time::Duration::from_secs(1));
        feed.close();
        return Ok(());
    }
    if feed.serving() > 0 {
        // A fresh flag: the collection's Ctrl-C (which ended it early) is not this one.
        let again = ocellus_engine::signals::next_request().context("cannot watch for Ctrl-C")?;
        eprintln!("ocellus: the result is on the web UI; Ctrl-C ends");
        while !again.load(std::sync::atomic::Ordering::Relaxed) {
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
    }
    feed.close();
    Ok(())
}

/// Runs `ocellus calibrate …`, printing the reports on stdout as each step ends.
pub fn run(args: CalibrateArgs) -> Result<()> {
    match args.command {
        CalibrateCommand::Intrinsics(a) => {
            let corners_out = a.corners_out.clone();
            let job = IntrinsicsJob::from(a);
            let search = intrinsics::find_targets(&job, &Bar::stderr())?;
            report::calibrate::targets_found(&search)?;
            let corners = corners_out.map(|p| (p, intrinsics::points_json(&job, &search)));
            let outcome = intrinsics::calibrate(&job, search)?;
            if let Some((path, json)) = corners {
                ocellus_files::write(&path, json.as_bytes(), ocellus_files::Replace::Yes)
                    .with_context(|| format!("cannot write --corners-out {}", path.display()))?;
            }
            report::calibrate::intrinsics(&outcome)?;
        }
        CalibrateCommand::Wand(a) => {
            let job = a.job()?;
            let feed = match &job.input {
                WandInput::Live(LiveOptions { ui: Some(ui), .. }) => Some(ui.feed.clone()),
                _ => None,
            };
            let result = wand_steps(&job);
            if let Some(feed) = feed {
                show_until_interrupted(&feed, result.is_ok())?;
            }
            result?;
        }
        CalibrateCommand::Board(a) => {
            let board = match a.target {
                BoardTargetArg::Chessboard => PrintBoard::Chessboard {
                    rows: a.rows,
                    cols: a.cols,
                },
                BoardTargetArg::Charuco => PrintBoard::Charuco {
                    squares_x: a.cols,
                    squares_y: a.rows,
                    marker_mm: a.marker_size.unwrap_or(0.0),
                    dictionary: a.dictionary,
                },
            };
            let o = board_print::run(&BoardPrintJob {
                board,
                square_mm: a.spacing,
                page: match a.page {
                    PageArg::A4 => Page::A4,
                    PageArg::Letter => Page::Letter,
                },
                landscape: a.landscape,
                dpi: a.dpi,
                out: a.print,
            })?;
            println!(
                "wrote a {:.0} x {:.0} mm board on {:?}{} to {}: print at 100 % and measure a \
                 square for --spacing",
                o.board_mm.0,
                o.board_mm.1,
                o.page,
                if o.landscape { " (landscape)" } else { "" },
                o.out.display()
            );
        }
        CalibrateCommand::Rig(a) => {
            let charuco = match a.target {
                BoardTargetArg::Chessboard => None,
                BoardTargetArg::Charuco => a.marker_size.map(|m| (m, a.dictionary)),
            };
            let job = BoardRigJob {
                cameras: a.cameras,
                rows: a.rows,
                cols: a.cols,
                spacing: a.spacing,
                charuco,
                out: a.out,
            };
            let outcome = board_rig::run(&job, &Bar::stderr())?;
            report::calibrate::board_rig(&outcome)?;
        }
        CalibrateCommand::World(a) => {
            let outcome = world::run(&WorldJob::from(a))?;
            report::calibrate::world(&outcome)?;
        }
    }
    Ok(())
}
