//! Tests of the whole detector on hand-made and synthetic frames.

use super::*;
use crate::image::{ImageBuf, PixelFormat};
use ocellus_testkit::Rng;

// ---------------------------------------------------------------- helpers

fn gray(width: u32, height: u32, fill: u8) -> ImageBuf {
    let mut img = ImageBuf::new(width, height, PixelFormat::Gray8).unwrap();
    img.data_mut().fill(fill);
    img
}

fn set(img: &mut ImageBuf, x: u32, y: u32, v: u8) {
    let w = img.width() as usize;
    img.data_mut()[y as usize * w + x as usize] = v;
}

/// Fraction of pixel (px, py) (centre convention) inside the disc, 16×16 supersampled.
fn coverage(px: u32, py: u32, cx: f64, cy: f64, r: f64) -> f64 {
    let mut inside = 0u32;
    for j in 0..16 {
        for i in 0..16 {
            let sx = f64::from(px) - 0.5 + (f64::from(i) + 0.5) / 16.0;
            let sy = f64::from(py) - 0.5 + (f64::from(j) + 0.5) / 16.0;
            if (sx - cx).powi(2) + (sy - cy).powi(2) <= r * r {
                inside += 1;
            }
        }
    }
    f64::from(inside) / 256.0
}

/// Calls `f(x, y, coverage)` for every pixel the disc touches.
fn for_disc(w: u32, h: u32, cx: f64, cy: f64, r: f64, mut f: impl FnMut(u32, u32, f64)) {
    let x0 = (cx - r - 1.0).floor().max(0.0) as u32;
    let y0 = (cy - r - 1.0).floor().max(0.0) as u32;
    let x1 = ((cx + r + 1.0).ceil() as u32).min(w - 1);
    let y1 = ((cy + r + 1.0).ceil() as u32).min(h - 1);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let c = coverage(x, y, cx, cy, r);
            if c > 0.0 {
                f(x, y, c);
            }
        }
    }
}

/// Anti-aliased grey disc over a float canvas.
fn paint_disc(
    canvas: &mut [f64],
    w: u32,
    h: u32,
    (cx, cy, r): (f64, f64, f64),
    (bg, fg): (f64, f64),
) {
    for_disc(w, h, cx, cy, r, |x, y, c| {
        canvas[(y * w + x) as usize] = bg + (fg - bg) * c;
    });
}

fn quantise(canvas: &[f64], w: u32, h: u32, rng: &mut Rng, sigma: f64) -> ImageBuf {
    let data = canvas
        .iter()
        .map(|&v| (v + sigma * rng.gauss()).round().clamp(0.0, 255.0) as u8)
        .collect();
    ImageBuf::from_vec(data, w, h, PixelFormat::Gray8).unwrap()
}

fn config(mode: Mode) -> DetectorConfig {
    DetectorConfig {
        mode,
        ..DetectorConfig::default()
    }
}

fn permissive(threshold: u8) -> DetectorConfig {
    DetectorConfig {
        mode: Mode::Bright { threshold },
        min_area: 1,
        max_area: u32::MAX,
        min_roundness: 0.0,
        max_detections: MAX_DETECTIONS,
    }
}

fn run(cfg: DetectorConfig, img: &ImageBuf) -> Detections {
    let mut d = Detector::new(cfg, img.width()).unwrap();
    let mut out = Detections::new();
    d.detect(&img.view(), &mut out).unwrap();
    out
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

// ---------------------------------------------------------------- hand-computed

#[test]
fn hand_computed_centroid_area_peak_roundness() {
    // Threshold 10; weights = I − 10:
    //   (1,1)=20 → 10   (2,1)=40 → 30
    //   (1,2)=20 → 10   (2,2)=30 → 20        Σw = 70
    // x̄ = (1·10 + 2·30 + 1·10 + 2·20)/70 = 120/70, ȳ = (10 + 30 + 2·10 + 2·20)/70 = 100/70.
    let mut img = gray(5, 5, 3);
    set(&mut img, 1, 1, 20);
    set(&mut img, 2, 1, 40);
    set(&mut img, 1, 2, 20);
    set(&mut img, 2, 2, 30);
    let out = run(config(Mode::Bright { threshold: 10 }), &img);
    assert_eq!(out.len(), 1);
    let d = out[0];
    assert!(close(d.x, 120.0 / 70.0, 1e-12), "{d:?}");
    assert!(close(d.y, 100.0 / 70.0, 1e-12), "{d:?}");
    assert_eq!((d.area, d.peak, d.weight), (4, 40, 70));
    assert_eq!(
        d.bbox,
        Rect {
            x0: 1,
            y0: 1,
            x1: 3,
            y1: 3
        }
    );
    assert!(!d.touches_border && !d.truncated);
    // var x = 22/7 − (12/7)² = 10/49, var y = 16/7 − (10/7)² = 12/49,
    // cov = 17/7 − (12/7)(10/7) = −1/49; plus 1/12 on the diagonal for the pixel squares.
    let (a, c, b): (f64, f64, f64) = (
        10.0 / 49.0 + 1.0 / 12.0,
        12.0 / 49.0 + 1.0 / 12.0,
        -1.0 / 49.0,
    );
    let m = 0.5 * (a + c);
    let r = (0.25 * (a - c) * (a - c) + b * b).sqrt();
    assert!(close(d.roundness, (m - r) / (m + r), 1e-12), "{d:?}");
}

#[test]
fn uniform_square_has_its_geometric_centre_and_is_round() {
    // A 3×3 block of 200 at x 4..=6, y 2..=4 → centre (5, 3); square → roundness 1.
    let mut img = gray(10, 8, 0);
    for y in 2..=4 {
        for x in 4..=6 {
            set(&mut img, x, y, 200);
        }
    }
    let out = run(DetectorConfig::default(), &img);
    assert_eq!(out.len(), 1);
    assert_eq!((out[0].x, out[0].y, out[0].area), (5.0, 3.0, 9));
    assert!(close(out[0].roundness, 1.0, 1e-12));
}

#[test]
fn diagonal_neighbours_join_8_connected() {
    let mut img = gray(12, 8, 0);
    // "\" diagonal and "/" diagonal, each 4 pixels, far apart.
    for i in 0..4 {
        set(&mut img, 1 + i, 1 + i, 200);
        set(&mut img, 10 - i, 1 + i, 200);
    }
    let out = run(permissive(100), &img);
    assert_eq!(out.len(), 2, "{:?}", out.as_slice());
    assert!(out.iter().all(|d| d.area == 4));
    assert!(close(out[0].x + out[1].x, 2.5 + 8.5, 1e-12));
    // A one-pixel gap keeps blobs apart (x 1 and x 3 in the same row).
    let mut img = gray(6, 3, 0);
    set(&mut img, 1, 1, 200);
    set(&mut img, 3, 1, 200);
    assert_eq!(run(permissive(100), &img).len(), 2);
    // Vertically two rows apart: apart too.
    let mut img = gray(3, 5, 0);
    set(&mut img, 1, 0, 200);
    set(&mut img, 1, 2, 200);
    assert_eq!(run(permissive(100), &img).len(), 2);
}

#[test]
fn u_and_spiral_shapes_merge_late() {
    // Two arms that only meet at the bottom (labels merged in a later row), and a comb
    // whose teeth all meet in the last row (a chain of unions in one row).
    let rows = [
        "#.#..#.#.#.#",
        "#.#..#.#.#.#",
        "#.#..#.#.#.#",
        "###..#######",
    ];
    let mut img = gray(12, 4, 0);
    for (y, r) in rows.iter().enumerate() {
        for (x, ch) in r.chars().enumerate() {
            if ch == '#' {
                set(&mut img, x as u32, y as u32, 255);
            }
        }
    }
    let out = run(permissive(100), &img);
    assert_eq!(out.len(), 2, "{:?}", out.as_slice());
    let areas: Vec<u32> = out.iter().map(|d| d.area).collect();
    assert!(areas.contains(&9) && areas.contains(&19), "{areas:?}");
}

/// Naive 8-connected flood fill: (count, Σw, Σwx, Σwy) of every component, sorted.
fn flood_fill_reference(img: &ImageBuf, t: u8) -> Vec<(u32, u64, u64, u64)> {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let d = img.data();
    let mut seen = vec![false; d.len()];
    let mut comps = Vec::new();
    for start in 0..d.len() {
        if seen[start] || d[start] <= t {
            continue;
        }
        seen[start] = true;
        let mut stack = vec![start];
        let mut acc = (0u32, 0u64, 0u64, 0u64);
        while let Some(i) = stack.pop() {
            let (x, y) = (i as i64 % w, i as i64 / w);
            let wt = u64::from(d[i] - t);
            acc.0 += 1;
            acc.1 += wt;
            acc.2 += wt * x as u64;
            acc.3 += wt * y as u64;
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let (nx, ny) = (x + dx, y + dy);
                    if nx >= 0 && ny >= 0 && nx < w && ny < h {
                        let j = (ny * w + nx) as usize;
                        if !seen[j] && d[j] > t {
                            seen[j] = true;
                            stack.push(j);
                        }
                    }
                }
            }
        }
        comps.push(acc);
    }
    comps.sort_unstable();
    comps
}

#[test]
fn labelling_matches_flood_fill_on_random_images() {
    let mut rng = Rng::xorshift64_star(0x1234_5678_9abc_def1);
    for case in 0..300 {
        let (w, h) = (
            1 + (rng.next_u64() % 40) as u32,
            1 + (rng.next_u64() % 30) as u32,
        );
        let density = rng.uniform() * 0.7;
        let data: Vec<u8> = (0..w * h)
            .map(|_| {
                if rng.uniform() < density {
                    101 + (rng.next_u64() % 155) as u8
                } else {
                    (rng.next_u64() % 101) as u8
                }
            })
            .collect();
        let img = ImageBuf::from_vec(data, w, h, PixelFormat::Gray8).unwrap();
        let expected = flood_fill_reference(&img, 100);
        let mut det = Detector::new(permissive(100), 8).unwrap();
        let mut out = Detections::new();
        det.detect(&img.view(), &mut out).unwrap();
        assert_eq!(
            out.len() + out.overflow() as usize,
            expected.len(),
            "case {case}"
        );
        if out.is_truncated() {
            continue;
        }
        let mut got: Vec<(u32, u64, u64, u64)> = out
            .iter()
            .map(|d| {
                let (x, y) = (d.x * d.weight as f64, d.y * d.weight as f64);
                (d.area, d.weight, x.round() as u64, y.round() as u64)
            })
            .collect();
        got.sort_unstable();
        assert_eq!(got, expected, "case {case} ({w}x{h}, density {density:.2})");
    }
}

// ---------------------------------------------------------------- filters

#[test]
fn area_filters_reject_small_and_large_blobs() {
    let mut img = gray(40, 10, 0);
    let mut block = |x0: u32, bw: u32, bh: u32| {
        for y in 1..1 + bh {
            for x in x0..x0 + bw {
                set(&mut img, x, y, 200);
            }
        }
    };
    block(1, 1, 3); // area 3
    block(5, 3, 3); // area 9
    block(12, 5, 5); // area 25
    let cfg = DetectorConfig {
        min_area: 4,
        max_area: 20,
        min_roundness: 0.0,
        ..DetectorConfig::default()
    };
    let out = run(cfg, &img);
    assert_eq!(out.len(), 1);
    assert_eq!(out[0].area, 9);
    assert_eq!(out.rejected(), 2);
}

#[test]
fn roundness_filter_rejects_lines() {
    let mut img = gray(20, 6, 0);
    for x in 2..12 {
        set(&mut img, x, 2, 200); // 10×1 line: var_x = 100/12, var_y = 1/12 → 0.01
    }
    let out = run(DetectorConfig::default(), &img);
    assert_eq!((out.len(), out.rejected()), (0, 1));
    let cfg = DetectorConfig {
        min_roundness: 0.0,
        ..DetectorConfig::default()
    };
    let out = run(cfg, &img);
    assert_eq!(out.len(), 1);
    assert!(close(out[0].roundness, 0.01, 1e-12), "{:?}", out[0]);
}

// ---------------------------------------------------------------- sub-pixel accuracy

/// RMS centroid error over `n` random sub-pixel centres of a disc of radius `r`.
fn disc_rms(seed: u64, n: usize, r: f64, threshold: u8, sigma: f64) -> f64 {
    let (w, h) = (32u32, 32u32);
    let (bg, fg) = (20.0, 230.0);
    let mut rng = Rng::xorshift64_star(seed);
    let mut det = Detector::new(config(Mode::Bright { threshold }), w).unwrap();
    let mut out = Detections::new();
    let mut sum2 = 0.0;
    for _ in 0..n {
        let cx = 14.0 + 4.0 * rng.uniform();
        let cy = 14.0 + 4.0 * rng.uniform();
        let mut canvas = vec![bg; (w * h) as usize];
        paint_disc(&mut canvas, w, h, (cx, cy, r), (bg, fg));
        let img = quantise(&canvas, w, h, &mut rng, sigma);
        det.detect(&img.view(), &mut out).unwrap();
        assert_eq!(out.len(), 1, "centre ({cx}, {cy}): {:?}", out.as_slice());
        sum2 += (out[0].x - cx).powi(2) + (out[0].y - cy).powi(2);
    }
    (sum2 / n as f64).sqrt()
}

#[test]
fn anti_aliased_disc_centroid_is_sub_pixel() {
    // Radius 4 px, background 20, disc 230, default threshold 100; 16×16 supersampling.
    let rms = disc_rms(7, 400, 4.0, Mode::DEFAULT_THRESHOLD, 0.0);
    let rms_small = disc_rms(8, 400, 2.5, Mode::DEFAULT_THRESHOLD, 0.0);
    let rms_low_t = disc_rms(9, 400, 4.0, 30, 0.0);
    println!(
        "centroid RMS, no noise: r=4 {rms:.4} px, r=2.5 {rms_small:.4} px, r=4 T=30 {rms_low_t:.4} px"
    );
    assert!(rms <= 0.05, "RMS {rms} px");
    assert!(rms_small <= 0.05, "RMS {rms_small} px");
    assert!(rms_low_t <= 0.05, "RMS {rms_low_t} px");
    // Whole-pixel centroids would be ~0.4 px RMS off; make sure we are far better.
    assert!(rms < 0.1);
}

#[test]
fn anti_aliased_disc_centroid_with_noise() {
    let rms = disc_rms(11, 400, 4.0, Mode::DEFAULT_THRESHOLD, 2.0);
    let rms_small = disc_rms(12, 400, 2.5, Mode::DEFAULT_THRESHOLD, 2.0);
    println!("centroid RMS, noise σ = 2: r=4 {rms:.4} px, r=2.5 {rms_small:.4} px");
    assert!(rms <= 0.1, "RMS {rms} px");
    assert!(rms_small <= 0.1, "RMS {rms_small} px");
}

// ---------------------------------------------------------------- colour

/// Dark-grey RGB canvas with anti-aliased coloured discs.
fn rgb_scene(w: u32, h: u32, discs: &[(f64, f64, f64, [f64; 3])]) -> ImageBuf {
    let bg = [30.0, 30.0, 30.0];
    let mut canvas: Vec<[f64; 3]> = vec![bg; (w * h) as usize];
    for &(cx, cy, r, col) in discs {
        for_disc(w, h, cx, cy, r, |x, y, c| {
            let p = &mut canvas[(y * w + x) as usize];
            for k in 0..3 {
                p[k] = bg[k] + (col[k] - bg[k]) * c;
            }
        });
    }
    let data = canvas
        .iter()
        .flat_map(|p| p.map(|v| v.round().clamp(0.0, 255.0) as u8))
        .collect();
    ImageBuf::from_vec(data, w, h, PixelFormat::Rgb24).unwrap()
}

/// RGB24 → YUYV, BT.601 limited range, chroma averaged over each pixel pair.
fn rgb_to_yuyv(img: &ImageBuf) -> ImageBuf {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let d = img.data();
    let mut out = Vec::with_capacity(w * h * 2);
    let yuv = |p: &[u8]| {
        let (r, g, b) = (f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        (
            16.0 + (65.738 * r + 129.057 * g + 25.064 * b) / 256.0,
            128.0 + (-37.945 * r - 74.494 * g + 112.439 * b) / 256.0,
            128.0 + (112.439 * r - 94.154 * g - 18.285 * b) / 256.0,
        )
    };
    let q = |v: f64| v.round().clamp(0.0, 255.0) as u8;
    for y in 0..h {
        for x in (0..w).step_by(2) {
            let i = (y * w + x) * 3;
            let (y0, u0, v0) = yuv(&d[i..i + 3]);
            let (y1, u1, v1) = yuv(&d[i + 3..i + 6]);
            out.extend_from_slice(&[q(y0), q(0.5 * (u0 + u1)), q(y1), q(0.5 * (v0 + v1))]);
        }
    }
    ImageBuf::from_vec(out, w as u32, h as u32, PixelFormat::Yuyv).unwrap()
}

const RED: [f64; 3] = [220.0, 25.0, 30.0];
const WHITE: [f64; 3] = [245.0, 245.0, 240.0];

/// Disc centres.
type Points = Vec<(f64, f64)>;

fn colour_scene() -> (ImageBuf, Points, Points) {
    let red = vec![(30.3, 40.7), (150.6, 90.2)];
    let white = vec![(90.45, 30.15), (60.8, 100.55)];
    let mut discs = Vec::new();
    for &(x, y) in &red {
        discs.push((x, y, 5.0, RED));
    }
    for &(x, y) in &white {
        discs.push((x, y, 5.0, WHITE));
    }
    (rgb_scene(200, 140, &discs), red, white)
}

fn assert_found(out: &Detections, truth: &[(f64, f64)], tol: f64) {
    assert_eq!(out.len(), truth.len(), "{:?}", out.as_slice());
    for &(x, y) in truth {
        let best = out
            .iter()
            .map(|d| ((d.x - x).powi(2) + (d.y - y).powi(2)).sqrt())
            .fold(f64::INFINITY, f64::min);
        assert!(
            best <= tol,
            "({x}, {y}): nearest detection {best} px away: {:?}",
            out.as_slice()
        );
    }
}

#[test]
fn colour_presets_separate_red_and_white_on_rgb() {
    let (img, red, white) = colour_scene();
    // The white preset's value floor (180) sits at 70 % of the disc's contrast over this
    // background, which biases the centroid a little more than bright mode's default.
    let out = run(config(Mode::Colour(ColourTarget::red())), &img);
    assert_found(&out, &red, 0.1);
    let out = run(config(Mode::Colour(ColourTarget::white())), &img);
    assert_found(&out, &white, 0.1);
}

#[test]
fn colour_presets_and_luma_work_on_yuyv() {
    let (rgb, red, white) = colour_scene();
    let img = rgb_to_yuyv(&rgb);
    // Chroma is shared by pixel pairs, so the red edge is coarser horizontally.
    let out = run(config(Mode::Colour(ColourTarget::red())), &img);
    assert_found(&out, &red, 0.3);
    let out = run(config(Mode::Colour(ColourTarget::white())), &img);
    assert_found(&out, &white, 0.1);
    // Bright mode on Y: white discs have Y ≈ 225, red ≈ 79, background ≈ 42.
    let out = run(config(Mode::Bright { threshold: 150 }), &img);
    assert_found(&out, &white, 0.05);
}

#[test]
fn hue_is_computed_in_degrees() {
    use colour::hue_deg;
    assert_eq!(hue_deg(255, 0, 0), 0);
    assert_eq!(hue_deg(255, 255, 0), 60);
    assert_eq!(hue_deg(0, 255, 0), 120);
    assert_eq!(hue_deg(0, 0, 255), 240);
    assert_eq!(hue_deg(255, 0, 128), 330);
    assert_eq!(hue_deg(9, 9, 9), 0);
}

// ---------------------------------------------------------------- ROI

fn multi_disc_frame(w: u32, h: u32, centres: &[(f64, f64, f64)]) -> ImageBuf {
    let mut canvas = vec![15.0; (w * h) as usize];
    for &(x, y, r) in centres {
        paint_disc(&mut canvas, w, h, (x, y, r), (15.0, 240.0));
    }
    quantise(&canvas, w, h, &mut Rng::xorshift64_star(3), 1.0)
}

#[test]
fn roi_scan_equals_full_scan_where_windows_cover_the_blobs() {
    let centres = [
        (40.3, 30.2, 4.0),
        (42.0, 50.0, 3.0), // near the first: windows overlap and merge
        (200.7, 100.1, 6.0),
        (300.2, 200.9, 3.5),
        (5.0, 230.0, 4.0),   // touches nothing but is near the border
        (636.0, 476.0, 5.0), // cut by the image border
    ];
    let img = multi_disc_frame(640, 480, &centres);
    let mut det = Detector::new(DetectorConfig::default(), 640).unwrap();
    let mut full = Detections::new();
    det.detect(&img.view(), &mut full).unwrap();
    assert_eq!(full.len(), centres.len());
    assert!(full.iter().any(|d| d.touches_border));

    // Predictions off by up to 2 px; windows generous.
    let preds: Vec<[f64; 2]> = centres
        .iter()
        .map(|&(x, y, _)| [x + 1.6, y - 2.0])
        .collect();
    let mut roi = Detections::new();
    det.detect_roi(&img.view(), &preds, 12, &mut roi).unwrap();
    assert_eq!(roi.as_slice(), full.as_slice());
    assert!(
        det.windows().len() < preds.len(),
        "overlapping windows merge"
    );

    // Windows too small to hold the discs: they grow over the cut blobs.
    let mut roi = Detections::new();
    det.detect_roi(&img.view(), &preds, 1, &mut roi).unwrap();
    assert_eq!(roi.as_slice(), full.as_slice());
    assert!(roi.iter().all(|d| !d.truncated));
    let scanned: u64 = det.windows().iter().map(Rect::area).sum();
    assert!(scanned < 640 * 480 / 20, "scanned {scanned} px");

    // Only some predictions: only those blobs.
    det.detect_roi(&img.view(), &preds[2..3], 12, &mut roi)
        .unwrap();
    assert_eq!(roi.as_slice(), &full.as_slice()[2..3]);
    // Nothing predicted, or outside the image: nothing found.
    det.detect_roi(&img.view(), &[], 12, &mut roi).unwrap();
    assert!(roi.is_empty());
    det.detect_roi(&img.view(), &[[-100.0, 5.0]], 12, &mut roi)
        .unwrap();
    assert!(roi.is_empty());
}

#[test]
fn roi_reports_truncation_when_growth_runs_out() {
    // A long diagonal band: each growth step (bbox + 1) cannot reach its end in
    // MAX_ROI_PASSES scans from a 3×3 window, so the blob is reported truncated.
    let mut img = gray(200, 200, 0);
    for i in 0..190 {
        for k in 0..3 {
            set(&mut img, i + k, i, 200);
        }
    }
    let cfg = DetectorConfig {
        max_area: u32::MAX,
        min_roundness: 0.0,
        ..DetectorConfig::default()
    };
    let mut det = Detector::new(cfg, 200).unwrap();
    let mut out = Detections::new();
    det.detect_roi(&img.view(), &[[100.0, 100.0]], 1, &mut out)
        .unwrap();
    assert_eq!(out.len(), 1);
    assert!(out[0].truncated);
    assert!(out[0].area < 190 * 3);
}

// ---------------------------------------------------------------- edge cases

#[test]
fn blob_touching_the_border_is_flagged() {
    let mut img = gray(8, 6, 0);
    for (x, y) in [(0, 0), (1, 0), (0, 1), (1, 1), (2, 0)] {
        set(&mut img, x, y, 200);
    }
    let out = run(DetectorConfig::default(), &img);
    assert_eq!(out.len(), 1);
    assert!(out[0].touches_border);
    assert!(close(out[0].x, 4.0 / 5.0, 1e-12) && close(out[0].y, 2.0 / 5.0, 1e-12));
    // Bottom-right corner too.
    let mut img = gray(8, 6, 0);
    for (x, y) in [(7, 5), (6, 5), (7, 4), (6, 4)] {
        set(&mut img, x, y, 200);
    }
    let out = run(DetectorConfig::default(), &img);
    assert_eq!((out.len(), out[0].x, out[0].y), (1, 6.5, 4.5));
    assert!(out[0].touches_border);
}

#[test]
fn empty_and_saturated_frames() {
    let out = run(DetectorConfig::default(), &gray(64, 48, 0));
    assert!(out.is_empty() && out.rejected() == 0 && !out.is_truncated());
    // All white: one giant blob, rejected by max_area.
    let out = run(DetectorConfig::default(), &gray(640, 480, 255));
    assert!(out.is_empty());
    assert_eq!(out.rejected(), 1);
    // Accepted when allowed: centre of the frame, exactly.
    let cfg = DetectorConfig {
        max_area: u32::MAX,
        ..DetectorConfig::default()
    };
    let out = run(cfg, &gray(640, 480, 255));
    assert_eq!(
        (out.len(), out[0].x, out[0].y, out[0].area),
        (1, 319.5, 239.5, 640 * 480)
    );
    // One-pixel images.
    assert!(run(permissive(100), &gray(1, 1, 0)).is_empty());
    assert_eq!(run(permissive(100), &gray(1, 1, 200)).len(), 1);
}

/// `n` 2×2 blobs on a grid, row-major.
fn grid_of_blobs(n: u32) -> ImageBuf {
    let per_row = 16;
    let rows = n.div_ceil(per_row);
    let mut img = gray(per_row * 4, rows * 4, 0);
    for i in 0..n {
        let (gx, gy) = (i % per_row, i / per_row);
        for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
            set(&mut img, gx * 4 + 1 + dx, gy * 4 + 1 + dy, 200);
        }
    }
    img
}

#[test]
fn capacity_overflow_truncates_deterministically() {
    let img = grid_of_blobs(150);
    let out = run(DetectorConfig::default(), &img);
    assert_eq!(out.len(), MAX_DETECTIONS);
    assert_eq!(out.overflow(), 150 - MAX_DETECTIONS as u32);
    assert!(out.is_truncated());
    // Kept: the first 128 to finish, i.e. the top 8 grid rows (blobs 0..128).
    assert!(out.iter().all(|d| d.y < 8.0 * 4.0), "{:?}", out.last());
    let again = run(DetectorConfig::default(), &img);
    assert_eq!(out.as_slice(), again.as_slice());

    let cfg = DetectorConfig {
        max_detections: 5,
        ..DetectorConfig::default()
    };
    let out = run(cfg, &img);
    assert_eq!((out.len(), out.overflow()), (5, 145));
    let xs: Vec<f64> = out.iter().map(|d| d.x).collect();
    assert_eq!(xs, [1.5, 5.5, 9.5, 13.5, 17.5]);
}

// ---------------------------------------------------------------- errors

#[test]
fn invalid_configs_and_frames_are_errors() {
    let bad = |cfg: DetectorConfig| Detector::new(cfg, 64).unwrap_err();
    assert!(matches!(
        bad(config(Mode::Bright { threshold: 0 })),
        DetectError::ThresholdOutOfRange { threshold: 0 }
    ));
    assert!(matches!(
        bad(config(Mode::Bright { threshold: 255 })),
        DetectError::ThresholdOutOfRange { threshold: 255 }
    ));
    let areas = DetectorConfig {
        min_area: 10,
        max_area: 5,
        ..DetectorConfig::default()
    };
    assert!(matches!(
        bad(areas),
        DetectError::InvalidAreaRange {
            min_area: 10,
            max_area: 5
        }
    ));
    let round = DetectorConfig {
        min_roundness: f64::NAN,
        ..DetectorConfig::default()
    };
    assert!(matches!(
        bad(round),
        DetectError::RoundnessOutOfRange { .. }
    ));
    let cap = DetectorConfig {
        max_detections: MAX_DETECTIONS + 1,
        ..DetectorConfig::default()
    };
    assert!(matches!(
        bad(cap),
        DetectError::MaxDetectionsOutOfRange { .. }
    ));
    let mut target = ColourTarget::red();
    target.hsv.hue_min_deg = 400;
    let e = bad(config(Mode::Colour(target)));
    assert!(matches!(
        e,
        DetectError::InvalidColourRange {
            field: "hsv.hue_min_deg",
            value: 400,
            ..
        }
    ));
    assert!(e.to_string().contains("hsv.hue_min_deg"), "{e}");
    let mut target = ColourTarget::white();
    target.yuv.u_min = 200;
    assert!(matches!(
        bad(config(Mode::Colour(target))),
        DetectError::InvalidColourRange {
            field: "yuv.u_min",
            ..
        }
    ));

    let mut out = Detections::new();
    let rgb = ImageBuf::new(8, 8, PixelFormat::Rgb24).unwrap();
    let mut det = Detector::new(DetectorConfig::default(), 8).unwrap();
    let e = det.detect(&rgb.view(), &mut out).unwrap_err();
    assert!(matches!(
        e,
        DetectError::WrongPixelFormat {
            mode: "bright",
            format: PixelFormat::Rgb24
        }
    ));
    let mut det = Detector::new(config(Mode::Colour(ColourTarget::red())), 8).unwrap();
    let g = gray(8, 8, 0);
    assert!(matches!(
        det.detect(&g.view(), &mut out),
        Err(DetectError::WrongPixelFormat {
            mode: "colour",
            format: PixelFormat::Gray8
        })
    ));
    let mut det = Detector::new(DetectorConfig::default(), 8).unwrap();
    assert!(matches!(
        det.detect_roi(&g.view(), &[[1.0, f64::NAN]], 3, &mut out),
        Err(DetectError::InvalidPrediction { index: 0, .. })
    ));
    let many = vec![[1.0, 1.0]; MAX_WINDOWS + 1];
    assert!(matches!(
        det.detect_roi(&g.view(), &many, 3, &mut out),
        Err(DetectError::TooManyWindows { .. })
    ));
}

// ---------------------------------------------------------------- no allocation per frame

// The counting allocator of tests/testkit: allocations of the calling thread.
#[global_allocator]
static ALLOC: ocellus_testkit::alloc::Counting = ocellus_testkit::alloc::Counting;

#[test]
fn detection_allocates_nothing_per_frame() {
    let centres: Vec<(f64, f64, f64)> = (0..10)
        .map(|i| (30.0 + 55.0 * f64::from(i), 40.0 + 37.0 * f64::from(i), 4.0))
        .collect();
    let frames = [
        multi_disc_frame(640, 480, &centres),
        // Worst case for runs and labels: random noise around the threshold.
        {
            let mut rng = Rng::xorshift64_star(99);
            let data = (0..640 * 480)
                .map(|_| (rng.next_u64() % 256) as u8)
                .collect();
            ImageBuf::from_vec(data, 640, 480, PixelFormat::Gray8).unwrap()
        },
        gray(640, 480, 255),
    ];
    let preds: Vec<[f64; 2]> = centres.iter().map(|&(x, y, _)| [x, y]).collect();
    let mut det = Detector::new(DetectorConfig::default(), 640).unwrap();
    let mut out = Detections::new();
    let caps = det.scratch_capacities();
    let before = ocellus_testkit::alloc::count();
    for _ in 0..3 {
        for f in &frames {
            det.detect(&f.view(), &mut out).unwrap();
            det.detect_roi(&f.view(), &preds, 8, &mut out).unwrap();
        }
    }
    let allocations = ocellus_testkit::alloc::count() - before;
    assert_eq!(allocations, 0, "detection allocated {allocations} times");
    assert_eq!(det.scratch_capacities(), caps, "scratch grew");

    // Colour mode too.
    let (rgb, _, _) = colour_scene();
    let mut det = Detector::new(config(Mode::Colour(ColourTarget::red())), 200).unwrap();
    let before = ocellus_testkit::alloc::count();
    for _ in 0..3 {
        det.detect(&rgb.view(), &mut out).unwrap();
    }
    assert_eq!(ocellus_testkit::alloc::count() - before, 0);
}

#[test]
fn detection_is_deterministic() {
    let img = multi_disc_frame(320, 240, &[(100.2, 50.7, 5.0), (10.0, 200.0, 3.0)]);
    let a = run(DetectorConfig::default(), &img);
    let b = run(DetectorConfig::default(), &img);
    assert_eq!(a.as_slice(), b.as_slice());
}

// ---------------------------------------------------------------- masks

/// The bounding rectangle of the disc at `(x, y, r)`, grown by `margin` pixels.
fn around_disc((x, y, r): (f64, f64, f64), margin: f64) -> Rect {
    Rect {
        x0: (x - r - margin).floor().max(0.0) as u32,
        y0: (y - r - margin).floor().max(0.0) as u32,
        x1: (x + r + margin).ceil() as u32 + 1,
        y1: (y + r + margin).ceil() as u32 + 1,
    }
}

#[test]
fn masked_blobs_vanish_and_the_others_are_untouched() {
    let centres = [
        (40.3, 30.2, 4.0),
        (200.7, 100.1, 6.0),
        (214.0, 100.0, 3.0), // right of the second, outside its mask
        (300.2, 200.9, 3.5),
        (636.0, 476.0, 5.0), // cut by the image border
    ];
    let img = multi_disc_frame(640, 480, &centres);
    let mut det = Detector::new(DetectorConfig::default(), 640).unwrap();
    let mut full = Detections::new();
    det.detect(&img.view(), &mut full).unwrap();
    assert_eq!(full.len(), centres.len());

    // Two overlapping rectangles over the second disc, one over the first, one reaching
    // past the image's corner over the last.
    let second = around_disc(centres[1], 1.0);
    let mask = [
        around_disc(centres[0], 1.0),
        Rect {
            x1: second.x0 + 5,
            ..second
        },
        Rect {
            x0: second.x0 + 3,
            ..second
        },
        Rect {
            x0: 625,
            y0: 465,
            x1: 700,
            y1: 700,
        },
    ];
    assert!(mask[2].x1 < 214 - 3, "the third disc lies outside the mask");
    det.set_mask(&mask).unwrap();
    let mut masked = Detections::new();
    det.detect(&img.view(), &mut masked).unwrap();
    let kept: Vec<Detection> = full
        .iter()
        .copied()
        .filter(|d| (d.x - 214.0).abs() < 1.0 || (d.x - 300.2).abs() < 1.0)
        .collect();
    assert_eq!(kept.len(), 2);
    // Bit for bit what the unmasked scan found for them.
    assert_eq!(masked.as_slice(), kept.as_slice());

    // ROI mode obeys the mask too, windows over every disc.
    let preds: Vec<[f64; 2]> = centres.iter().map(|&(x, y, _)| [x, y]).collect();
    let mut roi = Detections::new();
    det.detect_roi(&img.view(), &preds, 12, &mut roi).unwrap();
    assert_eq!(roi.as_slice(), kept.as_slice());

    // Half a disc masked: the other half is what is left of it.
    let (x, y, r) = centres[3];
    det.set_mask(&[Rect {
        x0: 0,
        y0: 0,
        x1: x as u32 + 1,
        y1: 480,
    }])
    .unwrap();
    det.detect(&img.view(), &mut masked).unwrap();
    let half = masked.iter().find(|d| (d.y - y).abs() < 2.0).unwrap();
    assert!(half.x > x + 0.5 && half.x < x + r, "{half:?}");
    assert!(half.bbox.x0 > x as u32, "{half:?}");

    // An empty list removes the mask.
    det.set_mask(&[]).unwrap();
    det.detect(&img.view(), &mut masked).unwrap();
    assert_eq!(masked.as_slice(), full.as_slice());
}

#[test]
fn labelling_with_a_random_mask_matches_flood_fill_of_the_masked_image() {
    let mut rng = Rng::xorshift64_star(17);
    for _ in 0..20 {
        let (w, h) = (97, 61);
        let data: Vec<u8> = (0..w * h)
            .map(|_| {
                if rng.next_u64().is_multiple_of(3) {
                    200
                } else {
                    10
                }
            })
            .collect();
        let img = ImageBuf::from_vec(data.clone(), w, h, PixelFormat::Gray8).unwrap();
        let mask: Vec<Rect> = (0..6)
            .map(|_| {
                let x0 = (rng.next_u64() % u64::from(w)) as u32;
                let y0 = (rng.next_u64() % u64::from(h)) as u32;
                Rect {
                    x0,
                    y0,
                    x1: x0 + 1 + (rng.next_u64() % 30) as u32,
                    y1: y0 + 1 + (rng.next_u64() % 20) as u32,
                }
            })
            .collect();
        // The reference: the mask painted black, no mask given.
        let mut painted = data;
        for m in &mask {
            for y in m.y0..m.y1.min(h) {
                for x in m.x0..m.x1.min(w) {
                    painted[(y * w + x) as usize] = 0;
                }
            }
        }
        let painted = ImageBuf::from_vec(painted, w, h, PixelFormat::Gray8).unwrap();
        let mut det = Detector::new(permissive(100), w).unwrap();
        let mut want = Detections::new();
        det.detect(&painted.view(), &mut want).unwrap();
        det.set_mask(&mask).unwrap();
        let mut got = Detections::new();
        det.detect(&img.view(), &mut got).unwrap();
        let key = |d: &Detection| (d.area, d.weight, d.bbox.x0, d.bbox.y0, d.bbox.x1, d.bbox.y1);
        let (mut a, mut b): (Vec<_>, Vec<_>) = (
            want.iter().map(key).collect(),
            got.iter().map(key).collect(),
        );
        a.sort_unstable();
        b.sort_unstable();
        assert_eq!(a, b);
        assert_eq!(want.rejected(), got.rejected());
    }
}

#[test]
fn masked_detection_allocates_nothing_and_bad_masks_are_errors() {
    let centres: Vec<(f64, f64, f64)> = (0..10)
        .map(|i| (30.0 + 55.0 * f64::from(i), 40.0 + 37.0 * f64::from(i), 4.0))
        .collect();
    let img = multi_disc_frame(640, 480, &centres);
    let mask: Vec<Rect> = (0..MAX_MASK_RECTS as u32)
        .map(|i| Rect {
            x0: i * 9,
            y0: i * 7,
            x1: i * 9 + 12,
            y1: i * 7 + 10,
        })
        .collect();
    let mut det = Detector::new(DetectorConfig::default(), 640).unwrap();
    det.set_mask(&mask).unwrap();
    let preds: Vec<[f64; 2]> = centres.iter().map(|&(x, y, _)| [x, y]).collect();
    let mut out = Detections::new();
    det.detect(&img.view(), &mut out).unwrap();
    let before = ocellus_testkit::alloc::count();
    for _ in 0..3 {
        det.detect(&img.view(), &mut out).unwrap();
        det.detect_roi(&img.view(), &preds, 8, &mut out).unwrap();
    }
    assert_eq!(ocellus_testkit::alloc::count() - before, 0);

    let too_many = vec![mask[0]; MAX_MASK_RECTS + 1];
    let err = det.set_mask(&too_many).unwrap_err();
    assert!(err.to_string().contains("65 mask rectangles"), "{err}");
    let empty = Rect {
        x0: 5,
        y0: 5,
        x1: 5,
        y1: 9,
    };
    let err = det.set_mask(&[mask[0], empty]).unwrap_err();
    assert!(
        err.to_string()
            .contains("mask rectangle 1 = [5, 5, 5, 9] is empty"),
        "{err}"
    );
    // A refused mask leaves the previous one in place.
    assert_eq!(det.mask(), mask.as_slice());
}
