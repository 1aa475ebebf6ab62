//! 2-D marker detection: full frame (640×480 GRAY8, 10 markers), ROI mode on the same
//! frame, colour mode on 1280×720 RGB24 — each next to a naive two-pass baseline
//! (threshold into a mask, then flood-fill labelling) measured in the same run.
//!
//! `OCELLUS_DUMP_FRAMES=DIR cargo bench --bench detect` also writes the frames as PGM/PPM
//! (plus the marker centres as CSV) so `benches/python/opencv_detect_baseline.py` can time
//! OpenCV on identical pixels.

#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use std::hint::black_box;
use std::io::Write;
use std::path::Path;

use criterion::{Criterion, criterion_group, criterion_main};
use ocellus_capture::detect::{ColourTarget, Detections, Detector, DetectorConfig, Mode};
use ocellus_capture::image::{ImageBuf, PixelFormat};
// xorshift64*: the same frames on every run.
use ocellus_testkit::Rng;

/// Bright threshold used by every gray benchmark (and by the OpenCV script).
const THRESHOLD: u8 = 100;
/// ROI half-size: ±12 px around each prediction (a 25×25 window).
const ROI_HALF: u32 = 12;

// ------------------------------------------------------------------ frame generator

/// Coverage of pixel (x, y) by a disc, 4×4 supersampled (enough for a benchmark frame).
fn coverage(x: u32, y: u32, cx: f64, cy: f64, r: f64) -> f64 {
    let mut n = 0;
    for j in 0..4 {
        for i in 0..4 {
            let sx = f64::from(x) - 0.5 + (f64::from(i) + 0.5) / 4.0;
            let sy = f64::from(y) - 0.5 + (f64::from(j) + 0.5) / 4.0;
            if (sx - cx).powi(2) + (sy - cy).powi(2) <= r * r {
                n += 1;
            }
        }
    }
    f64::from(n) / 16.0
}

/// `n` marker centres spread over a `w × h` frame, away from the border.
fn centres(rng: &mut Rng, n: usize, w: u32, h: u32) -> Vec<[f64; 2]> {
    (0..n)
        .map(|i| {
            // A jittered grid keeps markers apart.
            let (gx, gy) = ((i % 5) as f64, (i / 5) as f64);
            let rows = n.div_ceil(5) as f64;
            [
                (gx + 0.3 + 0.4 * rng.uniform()) * f64::from(w) / 5.0,
                (gy + 0.3 + 0.4 * rng.uniform()) * f64::from(h) / rows,
            ]
        })
        .collect()
}

/// Per-channel images over a noisy, gently textured dark background with anti-aliased
/// discs of the given colours.
fn render(
    w: u32,
    h: u32,
    channels: usize,
    discs: &[([f64; 2], f64, [f64; 3])],
    seed: u64,
) -> Vec<u8> {
    let mut rng = Rng::xorshift64_star(seed);
    let mut img = vec![0f64; (w * h) as usize * channels];
    for y in 0..h {
        for x in 0..w {
            let texture = 8.0 * ((f64::from(x) * 0.05).sin() * (f64::from(y) * 0.037).cos());
            for c in 0..channels {
                img[(y * w + x) as usize * channels + c] = 25.0 + texture;
            }
        }
    }
    for &([cx, cy], r, col) in discs {
        let (x0, x1) = ((cx - r - 1.0) as u32, (cx + r + 2.0) as u32);
        let (y0, y1) = ((cy - r - 1.0) as u32, (cy + r + 2.0) as u32);
        for y in y0..y1.min(h) {
            for x in x0..x1.min(w) {
                let a = coverage(x, y, cx, cy, r);
                for c in 0..channels {
                    let p = &mut img[(y * w + x) as usize * channels + c];
                    *p += (col[c] - *p) * a;
                }
            }
        }
    }
    img.iter()
        .map(|&v| (v + 2.0 * rng.gauss()).round().clamp(0.0, 255.0) as u8)
        .collect()
}

struct Frames {
    gray: ImageBuf,
    gray_centres: Vec<[f64; 2]>,
    rgb: ImageBuf,
    rgb_red: Vec<[f64; 2]>,
}

fn frames() -> Frames {
    let mut rng = Rng::xorshift64_star(0x00ce_1105);
    let gray_centres = centres(&mut rng, 10, 640, 480);
    let discs: Vec<_> = gray_centres.iter().map(|&c| (c, 4.0, [235.0; 3])).collect();
    let gray =
        ImageBuf::from_vec(render(640, 480, 1, &discs, 1), 640, 480, PixelFormat::Gray8).unwrap();

    let all = centres(&mut rng, 10, 1280, 720);
    let (red, white) = all.split_at(5);
    let mut discs: Vec<_> = red.iter().map(|&c| (c, 6.0, [220.0, 30.0, 35.0])).collect();
    discs.extend(white.iter().map(|&c| (c, 6.0, [245.0, 245.0, 240.0])));
    let rgb = ImageBuf::from_vec(
        render(1280, 720, 3, &discs, 2),
        1280,
        720,
        PixelFormat::Rgb24,
    )
    .unwrap();
    Frames {
        gray,
        gray_centres,
        rgb,
        rgb_red: red.to_vec(),
    }
}

/// Writes the frames as binary PGM/PPM and the centres as CSV into `dir`.
fn dump(frames: &Frames, dir: &Path) {
    std::fs::create_dir_all(dir).unwrap();
    let pnm = |name: &str, magic: &str, img: &ImageBuf| {
        let mut f = std::fs::File::create(dir.join(name)).unwrap();
        write!(f, "{magic}\n{} {}\n255\n", img.width(), img.height()).unwrap();
        f.write_all(img.data()).unwrap();
    };
    pnm("gray_640x480.pgm", "P5", &frames.gray);
    pnm("rgb_1280x720.ppm", "P6", &frames.rgb);
    let mut f = std::fs::File::create(dir.join("gray_640x480_centres.csv")).unwrap();
    writeln!(f, "x,y").unwrap();
    for [x, y] in &frames.gray_centres {
        writeln!(f, "{x},{y}").unwrap();
    }
    let mut f = std::fs::File::create(dir.join("params.txt")).unwrap();
    writeln!(f, "threshold={THRESHOLD}\nroi_half={ROI_HALF}").unwrap();
    eprintln!("detect bench: frames written to {}", dir.display());
}

// ------------------------------------------------------------------ naive baseline

/// Naive two-pass labelling: pass 1 thresholds into a mask, pass 2 flood-fills every
/// unlabelled marker pixel (explicit stack, 8 neighbours) and accumulates the same
/// intensity-weighted moments. Buffers are preallocated so only the algorithm is timed.
struct Naive {
    mask: Vec<bool>,
    seen: Vec<bool>,
    stack: Vec<u32>,
}

impl Naive {
    fn new(len: usize) -> Self {
        Naive {
            mask: vec![false; len],
            seen: vec![false; len],
            stack: Vec::with_capacity(len),
        }
    }

    fn detect(&mut self, img: &ImageBuf, t: u8, out: &mut Vec<[f64; 3]>) {
        out.clear();
        let (w, h) = (img.width() as i64, img.height() as i64);
        let d = img.data();
        for (m, &p) in self.mask.iter_mut().zip(d) {
            *m = p > t;
        }
        self.seen.fill(false);
        for start in 0..d.len() {
            if !self.mask[start] || self.seen[start] {
                continue;
            }
            self.seen[start] = true;
            self.stack.push(start as u32);
            let (mut sw, mut sx, mut sy, mut n) = (0u64, 0u64, 0u64, 0u32);
            while let Some(i) = self.stack.pop() {
                let (x, y) = (i as i64 % w, i as i64 / w);
                let wt = u64::from(d[i as usize] - t);
                sw += wt;
                sx += wt * x as u64;
                sy += wt * y as u64;
                n += 1;
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        let (nx, ny) = (x + dx, y + dy);
                        if nx >= 0 && ny >= 0 && nx < w && ny < h {
                            let j = (ny * w + nx) as usize;
                            if self.mask[j] && !self.seen[j] {
                                self.seen[j] = true;
                                self.stack.push(j as u32);
                            }
                        }
                    }
                }
            }
            if (4..=20_000).contains(&n) {
                out.push([sx as f64 / sw as f64, sy as f64 / sw as f64, f64::from(n)]);
            }
        }
    }
}

// ------------------------------------------------------------------ benches

fn bench_detect(c: &mut Criterion) {
    let f = frames();
    if let Some(dir) = std::env::var_os("OCELLUS_DUMP_FRAMES") {
        dump(&f, Path::new(&dir));
    }
    let gray_cfg = DetectorConfig {
        mode: Mode::Bright {
            threshold: THRESHOLD,
        },
        ..DetectorConfig::default()
    };
    let mut det = Detector::new(gray_cfg, 1280).unwrap();
    let mut out = Detections::new();

    // Sanity: every marker found, so the timings are of real work.
    det.detect(&f.gray.view(), &mut out).unwrap();
    assert_eq!(out.len(), 10, "{:?}", out.as_slice());
    let preds: Vec<[f64; 2]> = f
        .gray_centres
        .iter()
        .map(|&[x, y]| [x + 1.5, y - 1.0])
        .collect();
    let mut roi = Detections::new();
    det.detect_roi(&f.gray.view(), &preds, ROI_HALF, &mut roi)
        .unwrap();
    assert_eq!(
        roi.as_slice(),
        out.as_slice(),
        "ROI must reproduce the full scan"
    );
    let mut naive = Naive::new(640 * 480);
    let mut naive_out = Vec::new();
    naive.detect(&f.gray, THRESHOLD, &mut naive_out);
    assert_eq!(naive_out.len(), 10);

    let mut g = c.benchmark_group("detect_640x480_gray8_10_markers");
    g.bench_function("ocellus_full_frame", |b| {
        b.iter(|| det.detect(black_box(&f.gray.view()), &mut out).unwrap())
    });
    g.bench_function("ocellus_roi_10x25x25", |b| {
        b.iter(|| {
            det.detect_roi(
                black_box(&f.gray.view()),
                black_box(&preds),
                ROI_HALF,
                &mut roi,
            )
            .unwrap()
        })
    });
    g.bench_function("naive_two_pass_flood_fill", |b| {
        b.iter(|| naive.detect(black_box(&f.gray), THRESHOLD, &mut naive_out))
    });
    // Sixteen static-reflection masks (`ocellus mask`), none over a marker: the cost of
    // skipping them on every row they cover.
    let mut masked = Detector::new(DetectorConfig::default(), 640).unwrap();
    let mask: Vec<ocellus_capture::detect::Rect> = (0..16u32)
        .map(|i| ocellus_capture::detect::Rect {
            x0: 20 + 37 * i,
            y0: 8 + 28 * i,
            x1: 32 + 37 * i,
            y1: 20 + 28 * i,
        })
        .filter(|r| {
            f.gray_centres.iter().all(|&[x, y]| {
                x + 12.0 < f64::from(r.x0)
                    || x - 12.0 > f64::from(r.x1)
                    || y + 12.0 < f64::from(r.y0)
                    || y - 12.0 > f64::from(r.y1)
            })
        })
        .collect();
    masked.set_mask(&mask).unwrap();
    let mut masked_out = Detections::new();
    masked.detect(&f.gray.view(), &mut masked_out).unwrap();
    assert_eq!(
        masked_out.as_slice(),
        out.as_slice(),
        "the masks cover no marker"
    );
    eprintln!("{} mask rectangles clear of the markers", mask.len());
    g.bench_function("ocellus_full_frame_masked", |b| {
        b.iter(|| {
            masked
                .detect(black_box(&f.gray.view()), &mut masked_out)
                .unwrap()
        })
    });
    g.finish();

    let red_cfg = DetectorConfig {
        mode: Mode::Colour(ColourTarget::red()),
        ..DetectorConfig::default()
    };
    let white_cfg = DetectorConfig {
        mode: Mode::Colour(ColourTarget::white()),
        ..DetectorConfig::default()
    };
    let mut red = Detector::new(red_cfg, 1280).unwrap();
    let mut white = Detector::new(white_cfg, 1280).unwrap();
    red.detect(&f.rgb.view(), &mut out).unwrap();
    assert_eq!(out.len(), f.rgb_red.len(), "{:?}", out.as_slice());
    white.detect(&f.rgb.view(), &mut out).unwrap();
    assert_eq!(out.len(), 5, "{:?}", out.as_slice());

    let mut g = c.benchmark_group("detect_1280x720_rgb24_colour");
    g.bench_function("ocellus_red_preset", |b| {
        b.iter(|| red.detect(black_box(&f.rgb.view()), &mut out).unwrap())
    });
    g.bench_function("ocellus_white_preset", |b| {
        b.iter(|| white.detect(black_box(&f.rgb.view()), &mut out).unwrap())
    });
    g.finish();
}

criterion_group!(benches, bench_detect);
criterion_main!(benches);
