//! Tests of the synthetic renderer. Each computes what it checks from the rendered bytes.

use nalgebra::{Point3, Rotation3, Vector3};
use ocellus_triangulate::camera::{Intrinsics, Pose};
use ocellus_triangulate::distortion::Distortion;

use super::*;
use crate::synthetic::noise::SplitMix64;
use crate::synthetic::{
    BackgroundSettings, Colour, DistractorSettings, FnScene, MotionBlurSettings, SyntheticFormat,
    Trajectory, TrajectoryMarker, TrajectoryScene,
};

const BG: f64 = 20.0;
const FG: f32 = 235.0;

/// f = 600 px, centred principal point, no lens, at the origin looking down +Z.
fn pinhole(w: u32, h: u32) -> CameraModel {
    ocellus_testkit::rig::pinhole("pinhole", (w, h), 600.0)
}

/// The distorted, rotated camera of the geometry crate's tests.
fn distorted() -> CameraModel {
    CameraModel::new(
        "cam_a",
        (640, 480),
        Intrinsics::new(600.0, 605.0, 319.5, 239.5, 0.0).unwrap(),
        Distortion::from_opencv([-0.21, 0.05, 0.001, -0.0007, -0.004]),
        Pose::from_rodrigues(Vector3::new(0.1, -0.2, 0.05), Vector3::new(0.1, 0.2, 2.0)).unwrap(),
    )
    .unwrap()
}

/// Flat background at `BG`, no texture, no distractors, noise `sigma`.
fn flat(format: SyntheticFormat, sigma: f32) -> RenderSettings {
    RenderSettings {
        format,
        noise_sigma: sigma,
        background: BackgroundSettings {
            colour: Colour::grey(BG as f32),
            gradient_x: 0.0,
            gradient_y: 0.0,
            texture_amplitude: 0.0,
            ..BackgroundSettings::default()
        },
        distractors: DistractorSettings {
            count: 0,
            ..DistractorSettings::default()
        },
        ..RenderSettings::default()
    }
}

fn marker(p: Point3<f64>, radius_m: f64, colour: Colour) -> Marker {
    Marker {
        position_world_m: p,
        radius_m,
        colour,
    }
}

/// Intensity-weighted centroid and second central moments above `bg` of channel `c` in
/// the window `centre ± half` (pixel centres at integers).
fn moments(
    img: &ImageBuf,
    c: usize,
    bg: f64,
    centre: Point2<f64>,
    half: f64,
) -> (Point2<f64>, f64, f64, f64) {
    let ch = img.format().bytes_per_pixel();
    let (w, h) = (img.width() as i64, img.height() as i64);
    let x0 = ((centre.x - half).floor() as i64).max(0);
    let x1 = ((centre.x + half).ceil() as i64).min(w - 1);
    let y0 = ((centre.y - half).floor() as i64).max(0);
    let y1 = ((centre.y + half).ceil() as i64).min(h - 1);
    let (mut s, mut sx, mut sy, mut sxx, mut syy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let v = f64::from(img.data()[((y * w + x) as usize) * ch + c]) - bg;
            s += v;
            sx += v * x as f64;
            sy += v * y as f64;
            sxx += v * (x * x) as f64;
            syy += v * (y * y) as f64;
        }
    }
    let (mx, my) = (sx / s, sy / s);
    (Point2::new(mx, my), sxx / s - mx * mx, syy / s - my * my, s)
}

/// A world point whose sphere of radius giving `r_px` projects onto pixel `px` of `cam`.
fn marker_at_pixel(cam: &CameraModel, px: Point2<f64>, depth_m: f64, r_px: f64) -> Marker {
    let ray = cam.ray(px).unwrap();
    let p = ray.origin + ray.direction.into_inner() * depth_m;
    let z = cam.pose().to_camera(&p).z;
    let n = cam.undistort(px).unwrap();
    let det = cam.distortion().jacobian(n).determinant();
    let k = cam.intrinsics();
    let radius_m = r_px * z / (k.fx() * k.fy() * det).sqrt();
    marker(p, radius_m, Colour::grey(FG))
}

fn centroid_rms(sigma: f32, r_px: f64, n: usize, seed: u64) -> f64 {
    let cam = distorted();
    let mut r = SyntheticRenderer::new(cam.clone(), flat(SyntheticFormat::Gray8, sigma)).unwrap();
    let mut img = r.new_frame().unwrap();
    let mut truth = Vec::new();
    let mut rng = SplitMix64::new(seed);
    let mut sum2 = 0.0;
    for i in 0..n {
        let target = Point2::new(rng.uniform(40.0, 600.0), rng.uniform(40.0, 440.0));
        let mk = marker_at_pixel(&cam, target, rng.uniform(1.2, 3.0), r_px);
        r.render_markers(&[mk], i as u64 * 10_000_000, &mut img, &mut truth)
            .unwrap();
        let t = truth[0];
        assert_eq!(t.visibility, Visibility::Visible);
        let c = t.centre_px.unwrap();
        assert!((c - target).norm() < 1e-6, "truth {c} vs target {target}");
        assert!((t.radius_px - r_px).abs() < 1e-6);
        let (m, ..) = moments(&img, 0, BG, c, r_px + 2.5);
        sum2 += (m - c).norm_squared();
    }
    (sum2 / n as f64).sqrt()
}

#[test]
fn centroid_is_exact_to_a_hundredth_of_a_pixel_without_noise() {
    for (i, r_px) in [1.5, 2.5, 4.0, 8.0].into_iter().enumerate() {
        let rms = centroid_rms(0.0, r_px, 60, 100 + i as u64);
        println!("r = {r_px} px: centroid RMS {rms:.4} px (σ = 0)");
        assert!(rms <= 0.01, "r = {r_px} px: RMS {rms}");
    }
}

#[test]
fn centroid_with_noise_sigma_2_is_reported_and_within_the_issue_goal() {
    for (i, r_px) in [2.5, 4.0].into_iter().enumerate() {
        let rms = centroid_rms(2.0, r_px, 60, 200 + i as u64);
        println!("r = {r_px} px: centroid RMS {rms:.4} px (σ = 2)");
        assert!(rms <= 0.05, "r = {r_px} px: RMS {rms}");
    }
}

#[test]
fn sphere_bias_matches_the_exact_pinhole_silhouette() {
    // Under a pinhole the sphere's silhouette is an ellipse whose radial extremes are at
    // f·tan(θ ± α); its centre minus f·tan θ is the bias the truth reports.
    let cam = pinhole(640, 480);
    let mut r = SyntheticRenderer::new(cam, flat(SyntheticFormat::Gray8, 0.0)).unwrap();
    let mut img = r.new_frame().unwrap();
    let mut truth = Vec::new();
    let (rho, z, radius) = (0.5f64, 1.0f64, 0.01f64);
    r.render_markers(
        &[marker(Point3::new(rho, 0.0, z), radius, Colour::WHITE)],
        0,
        &mut img,
        &mut truth,
    )
    .unwrap();
    let theta = (rho / z).atan();
    let alpha = (radius / (rho * rho + z * z).sqrt()).asin();
    let exact = 600.0 * (0.5 * ((theta + alpha).tan() + (theta - alpha).tan()) - theta.tan());
    assert!(
        (truth[0].sphere_bias_px - exact).abs() < 1e-9 * exact.max(1.0),
        "{} vs {exact}",
        truth[0].sphere_bias_px
    );
    assert!((exact - 0.03).abs() < 1e-3);
}

#[test]
fn marker_behind_or_touching_the_camera_is_not_drawn() {
    let mut r = SyntheticRenderer::new(pinhole(64, 48), flat(SyntheticFormat::Gray8, 1.0)).unwrap();
    let mut empty = r.new_frame().unwrap();
    let mut img = r.new_frame().unwrap();
    let mut truth = Vec::new();
    r.render_markers(&[], 5, &mut empty, &mut truth).unwrap();
    let behind = marker(Point3::new(0.0, 0.0, -1.0), 0.05, Colour::WHITE);
    let straddling = marker(Point3::new(0.0, 0.0, 0.005), 0.01, Colour::WHITE);
    r.render_markers(&[behind, straddling], 5, &mut img, &mut truth)
        .unwrap();
    assert_eq!(img.data(), empty.data());
    for t in &truth {
        assert_eq!(t.visibility, Visibility::BehindCamera);
        assert_eq!(t.centre_px, None);
    }
}

#[test]
fn marker_off_image_or_outside_the_lens_model_is_not_drawn_and_does_not_panic() {
    let cam = distorted();
    let mut r = SyntheticRenderer::new(cam.clone(), flat(SyntheticFormat::Gray8, 0.0)).unwrap();
    let mut img = r.new_frame().unwrap();
    let mut truth = Vec::new();
    // Off to the left of the image, in the lens model.
    let off = marker_at_pixel(&cam, Point2::new(-40.0, 200.0), 2.0, 5.0);
    // Far outside the valid radius (normalised x = 5) and absurdly far away.
    let pose = cam.pose();
    let world =
        |pc: Vector3<f64>| Point3::from(pose.rotation().inverse() * (pc - pose.translation()));
    let wide = marker(world(Vector3::new(10.0, 0.0, 2.0)), 0.05, Colour::WHITE);
    let huge = marker(world(Vector3::new(1e12, -3e11, 1.0)), 0.5, Colour::WHITE);
    r.render_markers(&[off, wide, huge], 0, &mut img, &mut truth)
        .unwrap();
    assert!(img.data().iter().all(|&v| f64::from(v) == BG));
    assert_eq!(truth[0].visibility, Visibility::OffImage);
    assert!(truth[0].centre_px.unwrap().x < -30.0);
    assert_eq!(truth[1].visibility, Visibility::OutsideLensModel);
    assert_eq!(truth[2].visibility, Visibility::OutsideLensModel);
}

#[test]
fn marker_cut_by_the_border_is_drawn_as_a_crop_of_the_whole_marker() {
    // The same pixel grid, 20 px larger on every side: clipping must be a pure crop.
    let small = pinhole(64, 48);
    let big = pinhole(104, 88);
    let mut rs = SyntheticRenderer::new(small.clone(), flat(SyntheticFormat::Gray8, 3.0)).unwrap();
    let mut rb = SyntheticRenderer::new(big, flat(SyntheticFormat::Gray8, 0.0)).unwrap();
    let mut rs0 = SyntheticRenderer::new(small.clone(), flat(SyntheticFormat::Gray8, 3.0)).unwrap();
    let (mut is, mut ib, mut empty) = (
        rs.new_frame().unwrap(),
        rb.new_frame().unwrap(),
        rs0.new_frame().unwrap(),
    );
    let mut truth = Vec::new();
    rs0.render_markers(&[], 0, &mut empty, &mut truth).unwrap();
    for target in [
        Point2::new(-1.3, 20.2),
        Point2::new(63.9, 47.6),
        Point2::new(30.0, -3.5),
        Point2::new(0.5, 0.5),
    ] {
        let mk = marker_at_pixel(&small, target, 1.0, 4.0);
        rb.render_markers(&[mk], 0, &mut ib, &mut truth).unwrap();
        assert_eq!(truth[0].visibility, Visibility::Visible);
        rs.render_markers(&[mk], 0, &mut is, &mut truth).unwrap();
        assert_eq!(truth[0].visibility, Visibility::Partial);
        assert!((truth[0].centre_px.unwrap() - target).norm() < 1e-9);
        let mut touched = 0;
        for y in 0..48 {
            for x in 0..64 {
                let v_big = f64::from(ib.data()[(y + 20) * 104 + x + 20]);
                let (v, v0) = (is.data()[y * 64 + x], empty.data()[y * 64 + x]);
                if v_big == BG {
                    // Untouched: background plus the same noise as an empty frame.
                    assert_eq!(v, v0, "{target}: ({x}, {y})");
                } else {
                    touched += 1;
                    // Same radiance; noise (σ = 3) on top, far from clipping.
                    assert!((f64::from(v) - v_big).abs() <= 15.0, "{target}: ({x}, {y})");
                }
            }
        }
        assert!(touched >= 8, "{target}: only {touched} pixels drawn");
    }
}

#[test]
fn noise_has_the_configured_sigma_and_is_uncorrelated() {
    for sigma in [2.0f32, 5.0] {
        let mut s = flat(SyntheticFormat::Gray8, sigma);
        s.background.colour = Colour::grey(100.0);
        let mut r = SyntheticRenderer::new(pinhole(640, 480), s).unwrap();
        let mut a = r.new_frame().unwrap();
        let mut b = r.new_frame().unwrap();
        let mut truth = Vec::new();
        r.render_markers(&[], 1_000_000_000, &mut a, &mut truth)
            .unwrap();
        r.render_markers(&[], 1_010_000_000, &mut b, &mut truth)
            .unwrap();
        let za: Vec<f64> = a.data().iter().map(|&v| f64::from(v) - 100.0).collect();
        let zb: Vec<f64> = b.data().iter().map(|&v| f64::from(v) - 100.0).collect();
        let n = za.len() as f64;
        let mean = za.iter().sum::<f64>() / n;
        let var = za.iter().map(|z| (z - mean).powi(2)).sum::<f64>() / (n - 1.0);
        // 8-bit rounding adds 1/12 to the variance (Sheppard).
        let want = (f64::from(sigma).powi(2) + 1.0 / 12.0).sqrt();
        assert!(mean.abs() < 0.02, "σ = {sigma}: mean {mean}");
        assert!(
            (var.sqrt() - want).abs() < 0.02 * want,
            "σ = {sigma}: std {} vs {want}",
            var.sqrt()
        );
        let corr = |x: &[f64], y: &[f64]| {
            x.iter().zip(y).map(|(p, q)| p * q).sum::<f64>() / (x.len() as f64 * var)
        };
        let lag1 = corr(&za[..za.len() - 1], &za[1..]);
        let lag4 = corr(&za[..za.len() - 4], &za[4..]);
        let frames = corr(&za, &zb);
        assert!(
            lag1.abs() < 0.01 && lag4.abs() < 0.01,
            "spatial correlation {lag1}, {lag4}"
        );
        assert!(frames.abs() < 0.01, "frame-to-frame correlation {frames}");
    }
}

#[test]
fn motion_blur_elongates_along_the_motion_and_keeps_the_mid_exposure_centroid() {
    let cam = pinhole(160, 120);
    let mut s = flat(SyntheticFormat::Gray8, 0.0);
    s.motion_blur = MotionBlurSettings {
        exposure_ns: 4_000_000,
        sub_samples: 32,
    };
    let mut blurred = SyntheticRenderer::new(cam.clone(), s).unwrap();
    let mut sharp = SyntheticRenderer::new(cam.clone(), flat(SyntheticFormat::Gray8, 0.0)).unwrap();
    let t0_ns = 1_000_000_000;
    // 2 m/s along x at 1 m: 4.8 px over 4 ms, r = 1.8 px.
    let scene = TrajectoryScene::new(vec![TrajectoryMarker {
        trajectory: Trajectory::Linear {
            start_m: Point3::new(0.0123, -0.0071, 1.0),
            velocity_m_s: Vector3::new(2.0, 0.0, 0.0),
            t0_ns,
        },
        radius_m: 0.003,
        colour: Colour::grey(FG),
    }])
    .unwrap();
    let t_mid = t0_ns + 3_000_000;
    let mid_px = cam
        .project(&Point3::new(0.0123 + 0.006, -0.0071, 1.0))
        .unwrap();
    let mut img = blurred.new_frame().unwrap();
    let mut img_sharp = sharp.new_frame().unwrap();
    let mut truth = Vec::new();
    sharp
        .render(&scene, t_mid, &mut img_sharp, &mut truth)
        .unwrap();
    let (c_sharp, vx_sharp, vy_sharp, _) = moments(&img_sharp, 0, BG, mid_px, 6.0);
    blurred.render(&scene, t_mid, &mut img, &mut truth).unwrap();
    assert!((truth[0].centre_px.unwrap() - mid_px).norm() < 1e-6);
    let (c, vx, vy, _) = moments(&img, 0, BG, mid_px, 8.0);
    assert!(
        (c - mid_px).norm() < 0.01,
        "blurred centroid {c} vs mid-exposure {mid_px}"
    );
    assert!((c_sharp - mid_px).norm() < 0.01);
    assert!((vx_sharp - vy_sharp).abs() < 0.02, "sharp blob is round");
    // A uniform smear of length L adds L²/12 to the variance along the motion.
    let blur_px = 4.8;
    let want = blur_px * blur_px / 12.0 * (1.0 - 1.0 / 32.0f64.powi(2));
    assert!((vy - vy_sharp).abs() < 0.02, "no blur across the motion");
    assert!(
        ((vx - vx_sharp) - want).abs() < 0.05 * want,
        "added variance {} vs {want}",
        vx - vx_sharp
    );
}

fn demo_camera(w: u32, h: u32) -> CameraModel {
    CameraModel::new(
        "demo_cam_0",
        (w, h),
        Intrinsics::new(
            600.0 * w as f64 / 640.0,
            600.0 * w as f64 / 640.0,
            (w as f64 - 1.0) / 2.0,
            (h as f64 - 1.0) / 2.0,
            0.0,
        )
        .unwrap(),
        Distortion::from_opencv([-0.1, 0.02, 0.0, 0.0, 0.0]),
        Pose::from_centre(Rotation3::identity(), Point3::new(0.0, 0.0, -2.0)).unwrap(),
    )
    .unwrap()
}

#[test]
fn same_seed_gives_identical_bytes_and_other_seeds_or_stamps_differ() {
    for format in [SyntheticFormat::Gray8, SyntheticFormat::Rgb24] {
        let s = RenderSettings {
            format,
            seed: 7,
            motion_blur: MotionBlurSettings {
                exposure_ns: 2_000_000,
                sub_samples: 4,
            },
            ..RenderSettings::default()
        };
        let scene = TrajectoryScene::demo();
        let mut truth = Vec::new();
        let mut render = |s: RenderSettings, t: u64| {
            let mut r = SyntheticRenderer::new(demo_camera(320, 240), s).unwrap();
            let mut img = r.new_frame().unwrap();
            r.render(&scene, t, &mut img, &mut truth).unwrap();
            img
        };
        let a = render(s, 1_234_567_890);
        let b = render(s, 1_234_567_890);
        assert_eq!(a, b);
        assert_ne!(a, render(s, 1_244_567_890));
        assert_ne!(a, render(RenderSettings { seed: 8, ..s }, 1_234_567_890));
        // Re-rendering with one renderer is also a pure function of the stamp.
        let mut r = SyntheticRenderer::new(demo_camera(320, 240), s).unwrap();
        let mut img = r.new_frame().unwrap();
        r.render(&scene, 99, &mut img, &mut truth).unwrap();
        r.render(&scene, 1_234_567_890, &mut img, &mut truth)
            .unwrap();
        assert_eq!(img, a);
    }
}

#[test]
fn rgb_red_marker_is_red_and_white_is_white_and_gray_uses_luma() {
    let cam = pinhole(64, 48);
    let mut r = SyntheticRenderer::new(cam.clone(), flat(SyntheticFormat::Rgb24, 2.0)).unwrap();
    let mut img = r.new_frame().unwrap();
    let mut truth = Vec::new();
    let red = Marker {
        colour: Colour::RED,
        ..marker_at_pixel(&cam, Point2::new(15.2, 20.7), 1.0, 5.0)
    };
    let white = Marker {
        colour: Colour::WHITE,
        ..marker_at_pixel(&cam, Point2::new(45.6, 24.1), 1.0, 5.0)
    };
    r.render_markers(&[red, white], 0, &mut img, &mut truth)
        .unwrap();
    let px = |x: usize, y: usize| {
        let i = (y * 64 + x) * 3;
        [img.data()[i], img.data()[i + 1], img.data()[i + 2]]
    };
    let [rr, rg, rb] = px(15, 21);
    assert!(
        rr > 200 && rg < 40 && rb < 40,
        "red marker pixel {rr} {rg} {rb}"
    );
    assert!(
        px(46, 24).iter().all(|&c| c >= 245),
        "white marker pixel {:?}",
        px(46, 24)
    );
    let [br, bg, bb] = px(30, 5);
    assert!(br < 30 && bg < 30 && bb < 30);

    let mut g = SyntheticRenderer::new(cam, flat(SyntheticFormat::Gray8, 0.0)).unwrap();
    let mut img = g.new_frame().unwrap();
    g.render_markers(&[red], 0, &mut img, &mut truth).unwrap();
    assert_eq!(img.data()[21 * 64 + 15], Colour::RED.luma().round() as u8);
}

#[test]
fn overexposed_markers_saturate_at_255() {
    let cam = pinhole(64, 48);
    let mut r = SyntheticRenderer::new(cam.clone(), flat(SyntheticFormat::Gray8, 4.0)).unwrap();
    let mut img = r.new_frame().unwrap();
    let mut truth = Vec::new();
    let mk = Marker {
        colour: Colour::grey(600.0),
        ..marker_at_pixel(&cam, Point2::new(30.0, 20.0), 1.0, 6.0)
    };
    r.render_markers(&[mk], 0, &mut img, &mut truth).unwrap();
    for y in 17..=23 {
        for x in 27..=33 {
            assert_eq!(img.data()[y * 64 + x], 255, "({x}, {y})");
        }
    }
}

#[test]
fn nearer_marker_occludes_farther_one() {
    let cam = pinhole(64, 48);
    let mut r = SyntheticRenderer::new(cam.clone(), flat(SyntheticFormat::Rgb24, 0.0)).unwrap();
    let mut img = r.new_frame().unwrap();
    let mut truth = Vec::new();
    let near = Marker {
        colour: Colour::WHITE,
        ..marker_at_pixel(&cam, Point2::new(30.0, 20.0), 1.0, 3.0)
    };
    let far = Marker {
        colour: Colour::RED,
        ..marker_at_pixel(&cam, Point2::new(31.0, 20.0), 2.0, 6.0)
    };
    // Either order in the scene: depth decides.
    for markers in [[near, far], [far, near]] {
        r.render_markers(&markers, 0, &mut img, &mut truth).unwrap();
        let i = (20 * 64 + 30) * 3;
        assert_eq!(&img.data()[i..i + 3], &[255, 255, 255]);
        let j = (20 * 64 + 36) * 3;
        assert_eq!(&img.data()[j..j + 3], &[230, 25, 25]);
    }
}

#[test]
fn distractors_are_present_where_reported() {
    let s = RenderSettings {
        noise_sigma: 0.0,
        distractors: DistractorSettings {
            count: 5,
            ..DistractorSettings::default()
        },
        ..RenderSettings::default()
    };
    let mut r = SyntheticRenderer::new(demo_camera(320, 240), s).unwrap();
    assert_eq!(r.distractors().len(), 5);
    let mut img = r.new_frame().unwrap();
    let mut truth = Vec::new();
    r.render_markers(&[], 0, &mut img, &mut truth).unwrap();
    // The background without distractors is ≤ 30 + 6 + 4 + 8 = 48.
    for d in r.distractors() {
        let (cx, cy) = (
            d.centre_px.x.round() as usize,
            d.centre_px.y.round() as usize,
        );
        let peak = (cy.saturating_sub(1)..=(cy + 1).min(239))
            .flat_map(|y| (cx.saturating_sub(1)..=(cx + 1).min(319)).map(move |x| (x, y)))
            .map(|(x, y)| img.data()[y * 320 + x])
            .max()
            .unwrap();
        assert!(
            peak > 48 + 40,
            "distractor at {} peaks at {peak}",
            d.centre_px
        );
    }
    let same = SyntheticRenderer::new(demo_camera(320, 240), s).unwrap();
    assert_eq!(same.distractors(), r.distractors());
}

#[test]
fn wrong_buffers_and_bad_markers_are_errors() {
    let mut r = SyntheticRenderer::new(pinhole(64, 48), flat(SyntheticFormat::Gray8, 0.0)).unwrap();
    let mut truth = Vec::new();
    let mut small = ImageBuf::new(32, 48, PixelFormat::Gray8).unwrap();
    assert!(matches!(
        r.render_markers(&[], 0, &mut small, &mut truth),
        Err(SynthError::BufferSize {
            buffer_width: 32,
            camera_width: 64,
            ..
        })
    ));
    let mut rgb = ImageBuf::new(64, 48, PixelFormat::Rgb24).unwrap();
    assert!(matches!(
        r.render_markers(&[], 0, &mut rgb, &mut truth),
        Err(SynthError::FormatMismatch { .. })
    ));
    let mut raw = vec![0u8; 64 * 48 - 1];
    assert!(matches!(
        r.render_into(&TrajectoryScene::demo(), 0, &mut raw, &mut truth),
        Err(SynthError::BufferLength { .. })
    ));
    let mut img = r.new_frame().unwrap();
    let nan = marker(Point3::new(0.0, f64::NAN, 1.0), 0.01, Colour::WHITE);
    let ok = marker(Point3::new(0.0, 0.0, 1.0), 0.01, Colour::WHITE);
    assert!(matches!(
        r.render_markers(&[ok, nan], 0, &mut img, &mut truth),
        Err(SynthError::InvalidMarker {
            index: 1,
            field: "position_world_m",
            ..
        })
    ));
    let zero = marker(Point3::new(0.0, 0.0, 1.0), 0.0, Colour::WHITE);
    assert!(r.render_markers(&[zero], 0, &mut img, &mut truth).is_err());

    let mut s = flat(SyntheticFormat::Gray8, 0.0);
    s.motion_blur.sub_samples = 3;
    let mut r = SyntheticRenderer::new(pinhole(64, 48), s).unwrap();
    let flaky = FnScene(|t: u64, out: &mut Vec<Marker>| {
        for _ in 0..(t % 2) {
            out.push(ok);
        }
    });
    assert!(matches!(
        r.render(&flaky, 1_000_000, &mut img, &mut truth),
        Err(SynthError::MarkerCountChanged { .. })
    ));
    assert!(matches!(
        SyntheticRenderer::new(pinhole(10_000, 10), RenderSettings::default()),
        Err(SynthError::ImageTooLarge { .. })
    ));
}

#[test]
fn sample_times_are_symmetric_about_mid_exposure() {
    let mut s = flat(SyntheticFormat::Gray8, 0.0);
    s.motion_blur = MotionBlurSettings {
        exposure_ns: 1_000_000,
        sub_samples: 4,
    };
    let r = SyntheticRenderer::new(pinhole(8, 8), s).unwrap();
    let t: Vec<u64> = r.sample_times(10_000_000).collect();
    assert_eq!(t, vec![9_625_000, 9_875_000, 10_125_000, 10_375_000]);
}

#[test]
fn full_hd_rgb_renders() {
    let s = RenderSettings {
        format: SyntheticFormat::Rgb24,
        ..RenderSettings::default()
    };
    let mut r = SyntheticRenderer::new(demo_camera(1920, 1080), s).unwrap();
    let mut img = r.new_frame().unwrap();
    let mut truth = Vec::new();
    r.render(&TrajectoryScene::demo(), 500_000_000, &mut img, &mut truth)
        .unwrap();
    assert_eq!(truth.len(), 4);
    assert!(
        truth.iter().all(|t| t.visibility == Visibility::Visible),
        "{truth:?}"
    );
}

/// Render time per frame; prints, asserts nothing about speed. Run with
/// `cargo test -p ocellus-capture --release -- --ignored --nocapture render_time`.
#[test]
#[ignore = "timing report, run in release mode"]
fn render_time() {
    for (w, h, format, sub_samples) in [
        (640, 480, SyntheticFormat::Gray8, 1),
        (640, 480, SyntheticFormat::Gray8, 16),
        (640, 480, SyntheticFormat::Rgb24, 1),
        (1920, 1080, SyntheticFormat::Gray8, 1),
        (1920, 1080, SyntheticFormat::Rgb24, 1),
    ] {
        let s = RenderSettings {
            format,
            motion_blur: MotionBlurSettings {
                exposure_ns: 2_000_000,
                sub_samples,
            },
            ..RenderSettings::default()
        };
        let mut r = SyntheticRenderer::new(demo_camera(w, h), s).unwrap();
        let mut img = r.new_frame().unwrap();
        let mut truth = Vec::with_capacity(8);
        let scene = TrajectoryScene::demo();
        let n = 300u32;
        let start = std::time::Instant::now();
        for i in 0..n {
            r.render(&scene, u64::from(i) * 10_000_000, &mut img, &mut truth)
                .unwrap();
        }
        let per = start.elapsed() / n;
        println!(
            "{w}x{h} {format:?}, 4 markers, σ = 2, {sub_samples} sub-samples: {per:?} per frame"
        );
    }
}
