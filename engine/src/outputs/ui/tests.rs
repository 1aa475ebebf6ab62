use std::io::{Read, Write};
use std::net::TcpStream;

use super::*;
use crate::outputs::Body;
use crate::wire::{RigidBodyPose, TrackedPoint};

fn rig() -> RigInfo {
    RigInfo {
        cameras: crate::sim::cameras::demo_cameras(3).unwrap(),
        ..RigInfo::of_bodies(
            "lab",
            100.0,
            vec![Body {
                id: 1,
                name: "wand".into(),
                markers_m: vec![[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0]],
            }],
        )
    }
}

fn server() -> Server {
    let s = UiSettings {
        name: None,
        address: "127.0.0.1".parse().unwrap(),
        port: 0,
    };
    Server::bind("ui", &s, &rig(), None).unwrap()
}

fn port(s: &Server) -> u16 {
    s.url()
        .trim_start_matches("http://127.0.0.1:")
        .trim_end_matches('/')
        .parse()
        .unwrap()
}

/// One raw HTTP exchange: the response's status line and the whole response.
fn get(port: u16, request: &str) -> (String, Vec<u8>) {
    let mut c = TcpStream::connect(("127.0.0.1", port)).unwrap();
    c.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    c.write_all(request.as_bytes()).unwrap();
    let mut out = Vec::new();
    let _ = c.read_to_end(&mut out);
    let status = String::from_utf8_lossy(&out)
        .lines()
        .next()
        .unwrap_or("")
        .to_owned();
    (status, out)
}

fn message(frame: u64) -> TracksMessage {
    let mut m = TracksMessage {
        frame_index: frame,
        n_points: 2,
        n_bodies: 1,
        ..TracksMessage::default()
    };
    m.stamps.exposure_ns = 1_000_000;
    m.stamps.received_ns = 4_000_000;
    m.stamps.tracked_ns = 5_000_000;
    m.points[0] = TrackedPoint {
        id: 7,
        flags: 0,
        camera_mask: 0b101,
        body_id: u32::MAX,
        position: [0.1, -0.2, 1.3],
        error_px: 0.25,
        speed: 0.0,
        reserved: 0,
    };
    m.points[1] = TrackedPoint {
        id: 9,
        body_id: 1,
        position: [f64::NAN, 0.0, 0.0],
        ..m.points[0]
    };
    m.bodies[0] = RigidBodyPose {
        id: 1,
        method: 0,
        markers: 3,
        reserved: 0,
        position: [0.5, 0.5, 1.0],
        quaternion: [1.0, 0.0, 0.0, 0.0],
        residual: 0.0001,
    };
    m
}

#[test]
fn serves_its_embedded_files_with_a_policy_that_forbids_other_hosts() {
    let s = server();
    let p = port(&s);
    let (status, body) = get(p, &format!("GET / HTTP/1.1\r\nHost: 127.0.0.1:{p}\r\n\r\n"));
    assert_eq!(status, "HTTP/1.1 200 OK");
    let text = String::from_utf8_lossy(&body);
    assert!(
        text.contains("Content-Security-Policy: default-src 'self'"),
        "{text}"
    );
    assert!(
        text.contains("<script type=\"module\" src=\"app.js\">"),
        "{text}"
    );
    // No asset names another host.
    for a in ASSETS {
        let t = String::from_utf8_lossy(a.body);
        for scheme in ["http://", "https://", "//cdn", "ws://"] {
            let hits: Vec<&str> = t.matches(scheme).collect();
            // three.js's sources carry URLs in comments and error messages only; the page
            // and app build theirs from `location.host`.
            if matches!(a.path, "/" | "/app.js" | "/style.css") {
                assert!(
                    hits.is_empty() || (scheme == "ws://" && t.contains("'ws://' + location.host")),
                    "{} names {scheme}",
                    a.path
                );
            }
        }
    }
    let (status, _) = get(
        p,
        &format!("GET /three.module.min.js HTTP/1.1\r\nHost: localhost:{p}\r\n\r\n"),
    );
    assert_eq!(status, "HTTP/1.1 200 OK");
    let (status, _) = get(
        p,
        &format!("GET /etc/passwd HTTP/1.1\r\nHost: 127.0.0.1:{p}\r\n\r\n"),
    );
    assert_eq!(status, "HTTP/1.1 404 Not Found");
    // DNS rebinding: a page of evil.example resolving to 127.0.0.1 is refused.
    let (status, _) = get(
        p,
        &format!("GET / HTTP/1.1\r\nHost: evil.example:{p}\r\n\r\n"),
    );
    assert_eq!(status, "HTTP/1.1 403 Forbidden");
    let (status, _) = get(
        p,
        &format!("POST / HTTP/1.1\r\nHost: 127.0.0.1:{p}\r\n\r\n"),
    );
    assert_eq!(status, "HTTP/1.1 405 Method Not Allowed");
    let (status, _) = get(p, "NONSENSE\r\n\r\n");
    assert_eq!(status, "HTTP/1.1 400 Bad Request");
    // An endless head is cut at 8 KiB.
    let (status, _) = get(
        p,
        &format!("GET / HTTP/1.1\r\nX: {}\r\n\r\n", "a".repeat(10_000)),
    );
    assert_eq!(status, "HTTP/1.1 400 Bad Request");
    assert!(s.counters().malformed >= 4);
}

fn ws_connect(p: u16, origin: &str) -> tungstenite::WebSocket<TcpStream> {
    let stream = TcpStream::connect(("127.0.0.1", p)).unwrap();
    stream
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let req = tungstenite::http::Request::builder()
        .uri(format!("ws://127.0.0.1:{p}/ws"))
        .header("Host", format!("127.0.0.1:{p}"))
        .header("Origin", origin)
        .header("Connection", "Upgrade")
        .header("Upgrade", "websocket")
        .header("Sec-WebSocket-Version", "13")
        .header(
            "Sec-WebSocket-Key",
            tungstenite::handshake::client::generate_key(),
        )
        .body(())
        .unwrap();
    tungstenite::client(req, stream).unwrap().0
}

fn read_json(ws: &mut tungstenite::WebSocket<TcpStream>) -> serde_json::Value {
    loop {
        if let tungstenite::Message::Text(t) = ws.read().unwrap() {
            return serde_json::from_str(t.as_str()).unwrap();
        }
    }
}

#[test]
fn a_page_gets_the_rig_then_the_tracks_and_a_stuck_one_costs_the_others_nothing() {
    let mut s = server();
    let p = port(&s);
    let mut ws = ws_connect(p, &format!("http://127.0.0.1:{p}"));
    let hello = read_json(&mut ws);
    assert_eq!(hello["type"], "hello");
    assert_eq!(hello["rig"], "lab");
    assert_eq!(hello["bodies"][0]["name"], "wand");
    let cams = hello["cameras"].as_array().unwrap();
    assert_eq!(cams.len(), 3);
    // A frustum corner lies FRUSTUM_DEPTH_M in front of its camera's centre (further,
    // off the axis).
    let c: Vec<f64> = cams[0]["centre"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let k: Vec<f64> = cams[0]["corners"][0]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let d = ((c[0] - k[0]).powi(2) + (c[1] - k[1]).powi(2) + (c[2] - k[2]).powi(2)).sqrt();
    assert!(d > FRUSTUM_DEPTH_M && d < 2.0 * FRUSTUM_DEPTH_M, "{d}");

    // A second page that never reads.
    let stuck = TcpStream::connect(("127.0.0.1", p)).unwrap();
    let mut stuck_ws = {
        let req = format!(
            "GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{p}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Version: 13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n"
        );
        let mut t = stuck;
        t.write_all(req.as_bytes()).unwrap();
        t
    };
    let deadline = std::time::Instant::now() + Duration::from_secs(5);
    while s.counters().clients < 2 && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(s.counters().clients, 2);

    // Updates at most 60 Hz: of two messages 1 ms apart, one goes out.
    let t0 = 10_000_000_000;
    assert_eq!(s.send(&message(0), t0), 2);
    assert_eq!(s.send(&message(1), t0 + 1_000_000), 0);
    let m = read_json(&mut ws);
    assert_eq!(m["type"], "tracks");
    assert_eq!(m["frame"], 0);
    assert_eq!(
        m["points"][0],
        serde_json::json!([7, 0.1, -0.2, 1.3, -1, 0, 0.25, 5])
    );
    // A non-finite coordinate goes out as null, never as NaN (which is not JSON).
    assert_eq!(m["points"][1][1], serde_json::Value::Null);
    assert_eq!(m["points"][1][4], 1);
    assert_eq!(
        m["bodies"][0],
        serde_json::json!([1, 0.5, 0.5, 1.0, 1.0, 0.0, 0.0, 0.0])
    );
    // As the summary computes them (HdrHistogram, 3 significant digits).
    let p50 = |k: &str| m["health"][k]["p50"].as_f64().unwrap();
    assert!(
        (4000.0..=4004.0).contains(&p50("exposure_to_tracks_us")),
        "{m}"
    );
    assert!(
        (1000.0..=1001.0).contains(&p50("received_to_tracks_us")),
        "{m}"
    );
    // Every stage of the summary, with its histogram: 4 ms lies in [2^11, 2^12) µs, bin 7.
    let stages = m["health"]["stages"].as_array().unwrap();
    let keys: Vec<&str> = stages.iter().map(|s| s["key"].as_str().unwrap()).collect();
    assert_eq!(
        keys,
        [
            "exposure_to_published",
            "exposure_to_received",
            "received_to_detected",
            "received_to_triangulated",
            "received_to_tracks",
            "exposure_to_tracks"
        ]
    );
    let e2t = &stages[5];
    assert_eq!(e2t["name"], "exposure → tracks");
    assert_eq!(e2t["count"], 1);
    let mut bins = vec![0; HISTOGRAM_BINS];
    bins[7] = 1;
    assert_eq!(e2t["bins"], serde_json::json!(bins));
    // The message has no published/detected stamps: those stages stay empty.
    assert_eq!(stages[0]["count"], 0);

    // Many more updates: the reading page gets them; the stuck one's queue fills and it
    // loses its own; `send` never waits.
    let mut slowest = Duration::ZERO;
    for k in 2..600u64 {
        let t = t0 + k * MIN_INTERVAL_NS;
        let start = std::time::Instant::now();
        s.send(&message(k), t);
        slowest = slowest.max(start.elapsed());
        if k % 50 == 0 {
            // Keep the reading page drained.
            while let Ok(tungstenite::Message::Text(_)) = {
                ws.get_ref().set_nonblocking(true).unwrap();
                let r = ws.read();
                ws.get_ref().set_nonblocking(false).unwrap();
                r
            } {}
        }
    }
    assert!(
        s.updates_dropped() > 0,
        "the stuck page's queue never filled"
    );
    assert!(
        slowest < Duration::from_millis(200),
        "send waited {slowest:?}"
    );
    let _ = stuck_ws.flush();
    drop(stuck_ws);

    // A WebSocket from another site's page is refused.
    let stream = TcpStream::connect(("127.0.0.1", p)).unwrap();
    stream
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let mut t = stream;
    t.write_all(format!("GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{p}\r\nOrigin: http://evil.example\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Version: 13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n").as_bytes()).unwrap();
    let mut out = String::new();
    let _ = t.read_to_string(&mut out);
    assert!(out.starts_with("HTTP/1.1 400"), "{out}");
    drop(s);
}

#[test]
fn heads_tokens_and_hosts_parse_as_http_says() {
    let r = parse_head("GET /ws?token=abc&x=1 HTTP/1.1\r\nHost: 127.0.0.1:8610\r\nCookie: a=1; ocellus_token=def\r\n\r\n").unwrap();
    assert_eq!((r.method.as_str(), r.path.as_str()), ("GET", "/ws"));
    assert_eq!(r.query_param("token"), Some("abc"));
    assert_eq!(r.cookie("ocellus_token"), Some("def"));
    assert_eq!(r.header("host"), Some("127.0.0.1:8610"));
    assert!(parse_head("GET http://x/ HTTP/1.1\r\n\r\n").is_none());
    assert!(parse_head("GET / SPDY/3\r\n\r\n").is_none());
    assert!(same_token("0123abcd", "0123abcd"));
    assert!(!same_token("0123abcd", "0123abce") && !same_token("0123", "0123abcd"));
    assert!(loopback_host("localhost:8610", 8610) && loopback_host("[::1]:8610", 8610));
    assert!(!loopback_host("127.0.0.1:8611", 8610) && !loopback_host("127.0.0.1.evil:8610", 8610));
    let t = new_token().unwrap();
    assert_eq!(t.len(), 32);
    assert_ne!(t, new_token().unwrap());
}

#[test]
fn thumbnails_are_block_means_of_the_luma_behind_a_header() {
    use ocellus_capture::image::{ImageBuf as Image, PixelFormat};
    // 640 × 480 grey, each pixel its column's parity × 200: a 2× reduction averages
    // every pair of columns to 100.
    let mut img = Image::new(640, 480, PixelFormat::Gray8).unwrap();
    for (i, v) in img.data_mut().iter_mut().enumerate() {
        *v = if i % 2 == 1 { 200 } else { 0 };
    }
    img.data_mut()[0] = 40; // the first block: (40 + 200 + 0 + 200) / 4 = 110
    let mut out = Vec::new();
    let mut scratch = cameras::Scratch::default();
    let size = cameras::thumbnail(&img.view(), 3, 0x1_0000_0007, &mut out, &mut scratch);
    assert_eq!(size, (320, 240));
    assert_eq!(&out[..4], b"OCTH");
    assert_eq!(u16::from_le_bytes([out[4], out[5]]), 3);
    assert_eq!(u16::from_le_bytes([out[6], out[7]]), 320);
    assert_eq!(u16::from_le_bytes([out[8], out[9]]), 240);
    assert_eq!(u32::from_le_bytes(out[12..16].try_into().unwrap()), 7);
    assert_eq!(out.len(), cameras::THUMB_HEADER + 320 * 240);
    assert_eq!(out[cameras::THUMB_HEADER], 110);
    assert!(out[cameras::THUMB_HEADER + 1..].iter().all(|&v| v == 100));
    // A frame that is not a whole multiple: 1000 × 10 is reduced 4× (to fit 320 wide).
    let img = Image::new(1000, 10, PixelFormat::Gray8).unwrap();
    assert_eq!(
        cameras::thumbnail(&img.view(), 0, 0, &mut out, &mut scratch),
        (250, 2)
    );
    // RGB and YUYV frames show their luma.
    let mut rgb = Image::new(2, 2, PixelFormat::Rgb24).unwrap();
    rgb.data_mut()
        .copy_from_slice(&[255, 255, 255, 255, 0, 0, 0, 255, 0, 0, 0, 255]);
    assert_eq!(
        cameras::thumbnail(&rgb.view(), 0, 0, &mut out, &mut scratch),
        (2, 2)
    );
    assert_eq!(&out[16..], &[255, 76, 149, 28]);
    let mut yuyv = Image::new(2, 1, PixelFormat::Yuyv).unwrap();
    yuyv.data_mut().copy_from_slice(&[10, 128, 90, 128]);
    cameras::thumbnail(&yuyv.view(), 0, 0, &mut out, &mut scratch);
    assert_eq!(&out[16..], &[10, 90]);
}

/// Reads until the next camera pane update of `camera`: its JSON and its thumbnail.
fn read_pane(
    ws: &mut tungstenite::WebSocket<TcpStream>,
    camera: u64,
) -> (serde_json::Value, Vec<u8>) {
    let deadline = std::time::Instant::now() + Duration::from_secs(20);
    while std::time::Instant::now() < deadline {
        if let tungstenite::Message::Text(t) = ws.read().unwrap() {
            let m: serde_json::Value = serde_json::from_str(t.as_str()).unwrap();
            if m["type"] == "camera" && m["camera"] == camera {
                match ws.read().unwrap() {
                    tungstenite::Message::Binary(b) => return (m, b.to_vec()),
                    other => panic!("a pane's text came without its pixels: {other:?}"),
                }
            }
        }
    }
    panic!("no pane update of camera {camera}");
}

#[test]
fn a_page_sees_each_cameras_frames_detections_masks_and_back_projections() {
    use nalgebra::Point3;
    use ocellus_capture::detect::Rect;
    use ocellus_capture::image::{ImageBuf as Image, PixelFormat};
    use ocellus_capture::transport::{
        FrameGeometry, FramePublisher, FrameStamps, config_with_prefix, create_node,
    };

    let prefix = format!("ocellus_uitest_{}_", std::process::id());
    let config = config_with_prefix(&prefix).unwrap();
    let mut rig = rig();
    // A reflection at (100, 100) in cam0, masked.
    rig.masks = vec![crate::fusion::pipeline::CameraMask {
        camera: "cam0".into(),
        rects: vec![Rect {
            x0: 90,
            y0: 90,
            x1: 111,
            y1: 111,
        }],
    }];
    let cam0 = rig.cameras[0].clone();
    let (w, h) = cam0.size();
    // The tracked point, and where cam0 sees it.
    let p = [0.05, -0.03, 1.1];
    let px = cam0.project(&Point3::new(p[0], p[1], p[2])).unwrap();
    let mut img = Image::new(w, h, PixelFormat::Gray8).unwrap();
    for y in 0..h {
        for x in 0..w {
            let near =
                |cx: f64, cy: f64| (f64::from(x) - cx).powi(2) + (f64::from(y) - cy).powi(2) <= 9.0;
            if near(px.x, px.y) || near(100.0, 100.0) {
                img.data_mut()[(y * w + x) as usize] = 250;
            }
        }
    }

    let s = UiSettings {
        name: None,
        address: "127.0.0.1".parse().unwrap(),
        port: 0,
    };
    let mut server = Server::bind("ui", &s, &rig, Some(&config)).unwrap();
    let port = port(&server);
    let mut ws = ws_connect(port, &format!("http://127.0.0.1:{port}"));
    assert_eq!(read_json(&mut ws)["type"], "hello");
    let mut msg = message(1);
    msg.n_points = 1;
    msg.points[0].position = p;
    msg.cameras_present = 0b110; // cam0 missing from this set
    // Tracked before any frame exists: every pane update projects it.
    server.send(&msg, 20_000_000_000);
    // A capture process: a frame every 10 ms.
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let capture = {
        let (stop, config, img) = (stop.clone(), config.clone(), img.clone());
        std::thread::spawn(move || {
            let node = create_node::<iceoryx2::prelude::ipc::Service>(&config).unwrap();
            let geometry = FrameGeometry::new(w, h, PixelFormat::Gray8).unwrap();
            let mut publisher = FramePublisher::create(&node, "lab", "cam0", 0, geometry).unwrap();
            while !stop.load(Ordering::Relaxed) {
                let stamps = FrameStamps {
                    exposure_mid_ns: ocellus_clock::monotonic_ns(),
                    trigger_offset_ns: 0,
                };
                publisher.publish(&img.view(), stamps).unwrap();
                std::thread::sleep(Duration::from_millis(10));
            }
        })
    };
    let (pane, thumb) = read_pane(&mut ws, 0);
    assert_eq!(pane["name"], "cam0");
    assert!(pane["error"].is_null(), "{pane}");
    assert_eq!(pane["size"], serde_json::json!([w, h]));
    // The frame's one unmasked blob, where the tracked point projects.
    let d = pane["detections"].as_array().unwrap();
    assert_eq!(d.len(), 1, "{pane}");
    let (dx, dy) = (d[0][0].as_f64().unwrap(), d[0][1].as_f64().unwrap());
    assert!(
        (dx - px.x).abs() < 0.6 && (dy - px.y).abs() < 0.6,
        "{pane} vs {px}"
    );
    let b = &pane["projected"][0];
    assert_eq!(b[0], 7);
    assert!((b[1].as_f64().unwrap() - px.x).abs() < 1e-3, "{pane}");
    assert!((b[2].as_f64().unwrap() - px.y).abs() < 1e-3, "{pane}");
    assert_eq!(pane["masks"], serde_json::json!([[90, 90, 111, 111]]));
    assert_eq!(pane["sets_without"], 1);
    assert!(pane["fps"].as_f64().unwrap() >= 0.0);
    // The thumbnail: 2× smaller, the blobs bright, the background dark.
    let (tw, th) = (
        u16::from_le_bytes([thumb[6], thumb[7]]),
        u16::from_le_bytes([thumb[8], thumb[9]]),
    );
    assert_eq!((u32::from(tw), u32::from(th)), (w / 2, h / 2));
    let at = |x: f64, y: f64| {
        thumb[cameras::THUMB_HEADER + (y / 2.0) as usize * usize::from(tw) + (x / 2.0) as usize]
    };
    assert!(at(px.x, px.y) > 150 && at(100.0, 100.0) > 150);
    assert_eq!(at(300.0, 50.0), 0);
    // A second update: a newer frame.
    let (next, _) = read_pane(&mut ws, 0);
    assert!(
        next["sequence"].as_u64() > pane["sequence"].as_u64(),
        "{next}"
    );
    stop.store(true, Ordering::Relaxed);
    capture.join().unwrap();
    drop(server);
    // Both nodes are gone with their files; the domain's node counter is the last one's
    // to remove (as the launcher does).
    assert!(crate::supervisor::remove_idle_global_mgmt(&prefix));
    assert_eq!(crate::supervisor::shm_files(&prefix), 0);
}

/// One raw POST of `body` to /masks with `headers`: the status and the JSON answer.
fn post(port: u16, headers: &str, body: &str) -> (String, serde_json::Value) {
    let (status, out) = get(
        port,
        &format!(
            "POST /masks HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: application/json\r\nContent-Length: {}\r\n{headers}\r\n{body}",
            body.len()
        ),
    );
    let text = String::from_utf8_lossy(&out);
    let json = text
        .split("\r\n\r\n")
        .nth(1)
        .and_then(|b| serde_json::from_str(b).ok())
        .unwrap_or(serde_json::Value::Null);
    (status, json)
}

#[test]
fn a_mask_edit_needs_the_token_and_the_pages_origin_and_is_saved_into_the_rig() {
    // A copy of an example rig.
    let dir = tempfile::tempdir().unwrap();
    let example =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/rigs/synthetic4");
    for f in ["rig.toml", "calibration.toml"] {
        std::fs::copy(example.join(f), dir.path().join(f)).unwrap();
    }
    let path = dir.path().join("rig.toml");
    let rig_file = crate::rig::Rig::load(&path).unwrap();
    let info = RigInfo::of(&rig_file);
    let cameras: Vec<String> = rig_file.camera_names().map(str::to_owned).collect();
    let s = UiSettings {
        name: None,
        address: "127.0.0.1".parse().unwrap(),
        port: 0,
    };
    let server = Server::bind("ui", &s, &info, None).unwrap();
    let p = port(&server);
    let token = server.shared.token.clone();
    let origin = format!("Origin: http://127.0.0.1:{p}\r\n");
    let cookie = format!("Cookie: ocellus_token={token}\r\n");
    let cam = &cameras[1];
    let before = std::fs::read_to_string(&path).unwrap();
    let edit = format!("{{\"camera\":\"{cam}\",\"rects\":[[10,20,60,45],[0,0,640,8]]}}");

    // Refused: no token, a wrong one, another site's page, no origin.
    assert_eq!(post(p, &origin, &edit).0, "HTTP/1.1 401 Unauthorized");
    let wrong = "Cookie: ocellus_token=00000000000000000000000000000000\r\n";
    assert_eq!(
        post(p, &format!("{origin}{wrong}"), &edit).0,
        "HTTP/1.1 401 Unauthorized"
    );
    let evil = format!("Origin: http://evil.example\r\n{cookie}");
    assert_eq!(post(p, &evil, &edit).0, "HTTP/1.1 403 Forbidden");
    assert_eq!(post(p, &cookie, &edit).0, "HTTP/1.1 403 Forbidden");
    // Refused, naming what is wrong: an unknown camera, a rectangle outside the frame,
    // an empty one, an unknown field, not JSON.
    let ok = format!("{origin}{cookie}");
    let (status, why) = post(p, &ok, "{\"camera\":\"nope\",\"rects\":[]}");
    assert_eq!(status, "HTTP/1.1 400 Bad Request");
    assert!(
        why["error"].as_str().unwrap().starts_with("camera:"),
        "{why}"
    );
    let (status, why) = post(
        p,
        &ok,
        &format!("{{\"camera\":\"{cam}\",\"rects\":[[0,0,1,1],[600,400,700,420]]}}"),
    );
    assert_eq!(status, "HTTP/1.1 400 Bad Request");
    assert!(
        why["error"].as_str().unwrap().starts_with("rects[1]:"),
        "{why}"
    );
    let (status, _) = post(
        p,
        &ok,
        &format!("{{\"camera\":\"{cam}\",\"rects\":[[5,5,5,9]]}}"),
    );
    assert_eq!(status, "HTTP/1.1 400 Bad Request");
    let (status, _) = post(
        p,
        &ok,
        &format!("{{\"camera\":\"{cam}\",\"rects\":[],\"x\":1}}"),
    );
    assert_eq!(status, "HTTP/1.1 400 Bad Request");
    let (status, _) = post(p, &ok, "masks please");
    assert_eq!(status, "HTTP/1.1 400 Bad Request");
    // An endless body is refused unread.
    let (status, _) = get(
        p,
        &format!(
            "POST /masks HTTP/1.1\r\nHost: 127.0.0.1:{p}\r\n{ok}Content-Length: 99999999\r\n\r\n"
        ),
    );
    assert_eq!(status, "HTTP/1.1 413 Content Too Large");
    assert_eq!(
        std::fs::read_to_string(&path).unwrap(),
        before,
        "a refused edit wrote"
    );

    // Accepted: the camera's masks are in the rig file, which loads with them; the rest
    // of the file (comments included) is as it was.
    let (status, answer) = post(p, &ok, &edit);
    assert_eq!(status, "HTTP/1.1 200 OK", "{answer}");
    let after = crate::rig::Rig::load(&path).unwrap();
    let masked = after
        .file()
        .cameras
        .iter()
        .find(|c| &c.name == cam)
        .unwrap();
    assert_eq!(masked.masks, vec![[10, 20, 60, 45], [0, 0, 640, 8]]);
    assert!(
        after
            .file()
            .cameras
            .iter()
            .filter(|c| &c.name != cam)
            .all(|c| c.masks.is_empty())
    );
    let text = std::fs::read_to_string(&path).unwrap();
    for line in before.lines().filter(|l| l.starts_with('#')) {
        assert!(text.contains(line), "lost {line:?}");
    }
    // An empty list removes them.
    let (status, _) = post(p, &ok, &format!("{{\"camera\":\"{cam}\",\"rects\":[]}}"));
    assert_eq!(status, "HTTP/1.1 200 OK");
    let again = crate::rig::Rig::load(&path).unwrap();
    assert!(again.file().cameras.iter().all(|c| c.masks.is_empty()));
    drop(server);
}
