#!/usr/bin/env python3
"""The web UI in a real browser: Debian's chromium, headless, driven by playwright.

Starts `ocellus demo --ui 127.0.0.1:PORT`, reads the tracks topic beside the page
(iceoryx2, the ctypes mirror of examples/python/print_tracks.py), and checks that the
page's 3-D scene holds the marker IDs and body names of the topic's message of the same
frame; that the page asks nothing of another host; that a WebSocket client that never
reads costs the page nothing. Saves screenshots. Prints one JSON object with what it saw
(tests/ui_browser.rs asserts on it).
"""

import argparse
import base64
import http.client
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time

import toml
from playwright.sync_api import sync_playwright

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "examples", "python"))
import iceoryx2 as iox2  # noqa: E402
from print_tracks import MAGIC, TracksMessage  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))
from ui_common import launch_chromium, wait_for_url  # noqa: E402


def subscribe(prefix, seen, stop, errors):
    """Records each tracks message: frame -> (marker IDs, body IDs)."""
    config = iox2.config.default()
    config.global_cfg.prefix = iox2.FileName.new(prefix)
    node = iox2.NodeBuilder.new().config(config).create(iox2.ServiceType.Ipc)
    name = iox2.ServiceName.new("ocellus/demo/tracks")
    deadline = time.monotonic() + 60
    while True:
        try:
            tracks = node.service_builder(name).publish_subscribe(TracksMessage).open()
            events = node.service_builder(name).event().open()
            break
        except Exception as e:  # the stage may not have made the service yet
            if time.monotonic() > deadline or stop.is_set():
                errors.append(f"cannot open {name}: {e}")
                return
            time.sleep(0.05)
    sub = tracks.subscriber_builder().create()
    listener = events.listener_builder().create()
    while not stop.is_set():
        listener.timed_wait(iox2.Duration.from_secs_f64(0.1))
        while True:
            sample = sub.receive()
            if sample is None:
                break
            m = sample.payload().contents
            if m.magic != MAGIC:
                errors.append(f"bad magic {m.magic:#x}")
                return
            ids = sorted(p.id for p in m.points[: m.n_points] if all(math.isfinite(v) for v in p.position))
            bodies = sorted(b.id for b in m.bodies[: m.n_bodies])
            seen[m.frame_index] = (ids, bodies)
            del m, sample


def stuck_client(port):
    """A WebSocket client that completes the handshake and then never reads."""
    s = socket.create_connection(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall(
        (
            f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Version: 13\r\nSec-WebSocket-Key: {key}\r\n\r\n"
        ).encode()
    )
    # Keep the receive buffer small so the server's writes block soon.
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    return s


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--exe", required=True)
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--chromium", required=True)
    ap.add_argument("--shots", required=True)
    ap.add_argument("--seconds", type=float, default=180)
    a = ap.parse_args()

    work = tempfile.mkdtemp()
    rig_dir = os.path.join(work, "rig")
    summary = os.path.join(work, "summary.json")
    takes_dir = os.path.join(work, "takes")
    demo = subprocess.Popen(
        [a.exe, "demo", "--seconds", str(a.seconds), "--ui", f"127.0.0.1:{a.port}",
         "--rig-dir", rig_dir, "--summary", summary, "--takes", takes_dir],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    stderr_lines = []
    url = wait_for_url(demo, stderr_lines)
    if url is None:
        print(json.dumps({"error": "no URL printed", "stderr": stderr_lines}))
        return 1

    rig = toml.load(os.path.join(rig_dir, "rig.toml"))
    body_names = {i + 1: b["name"] for i, b in enumerate(rig.get("rigid_bodies", []))}

    seen, stop, errors = {}, threading.Event(), []
    sub = threading.Thread(target=subscribe, args=(f"ocellus_demo_{demo.pid}_", seen, stop, errors), daemon=True)
    sub.start()

    result = {"url": url}
    requests, sockets, console = [], [], []
    with sync_playwright() as p:
        browser = launch_chromium(p, a.chromium)
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.on("request", lambda r: requests.append(r.url))
        page.on("websocket", lambda w: sockets.append(w.url))
        page.on("console", lambda m: console.append(m.text))
        page.on("pageerror", lambda e: console.append("page error: " + str(e)))
        failed = []
        page.on("requestfailed", lambda r: failed.append(f"{r.method} {r.url}: {r.failure}"))
        opened = time.monotonic()
        page.goto(url)
        # A function, not an expression: playwright would eval() an expression on each
        # poll, and the page's CSP (no 'unsafe-eval') refuses that once the first poll fails.
        page.wait_for_function(
            "() => window.ocellusState && window.ocellusState.markers.length > 0 && window.ocellusState.bodies.length > 0",
            timeout=30000,
        )
        result["shown_s"] = time.monotonic() - opened
        state = page.evaluate("({cameras: ocellusState.cameras, webgl: ocellusState.webgl, rig: ocellusState.rig})")
        result.update(state)

        # Draw a mask on the first camera's pane and save it into the rig.
        first = state["cameras"][0]
        pane = page.locator("#cams .pane").first
        pane.locator("button.edit").click()
        box = pane.locator("canvas").bounding_box()
        page.mouse.move(box["x"] + box["width"] * 0.05, box["y"] + box["height"] * 0.05)
        page.mouse.down()
        page.mouse.move(box["x"] + box["width"] * 0.20, box["y"] + box["height"] * 0.15, steps=5)
        page.mouse.up()
        pane.locator("button.save").click()
        page.wait_for_function("() => window.ocellusState.maskSave !== undefined", timeout=10000)
        result["mask_save"] = page.evaluate("() => ocellusState.maskSave")
        try:
            page.wait_for_function(
                f"() => (ocellusState.panes[{json.dumps(first)}] || {{}}).masks === 1", timeout=30000)
            result["pane_masks"] = 1
        except Exception as e:
            result["pane_masks"] = str(e)
        saved = toml.load(os.path.join(rig_dir, "rig.toml"))
        result["rig_masks"] = {c["name"]: c.get("masks") for c in saved["cameras"]}
        result["canvas_size"] = [box["width"], box["height"]]
        # The same edit without the token, and from another site's page, is refused.
        token = re.search(r"token=([0-9a-f]+)", url).group(1)
        body = json.dumps({"camera": first, "rects": []})
        def post(headers):
            c = http.client.HTTPConnection("127.0.0.1", a.port, timeout=10)
            c.request("POST", "/masks", body=body, headers={"Content-Type": "application/json", **headers})
            status = c.getresponse().status
            c.close()
            return status
        origin = f"http://127.0.0.1:{a.port}"
        result["post_refused"] = {
            "no_token": post({"Origin": origin}),
            "other_origin": post({"Origin": "http://evil.example", "Cookie": f"ocellus_token={token}"}),
        }

        # The scene against the topic, frame by frame.
        compared, mismatches = 0, []
        for _ in range(40):
            st = page.evaluate("({frame: ocellusState.frame, markers: ocellusState.markers, bodies: ocellusState.bodies})")
            deadline = time.monotonic() + 1.0
            while st["frame"] not in seen and time.monotonic() < deadline:
                time.sleep(0.01)
            if st["frame"] in seen:
                ids, bodies = seen[st["frame"]]
                names = sorted(body_names.get(b, f"body {b}") for b in bodies)
                compared += 1
                if st["markers"] != ids or st["bodies"] != names:
                    mismatches.append({"frame": st["frame"], "page": st, "topic": [ids, names]})
            time.sleep(0.1)
        result["compared"] = compared
        result["mismatches"] = mismatches[:5]

        # The camera panes: each shows new frames (its sequence and its pixels change),
        # with detections and back-projected tracks drawn over them.
        # The panes' thread runs under SCHED_IDLE (it must never slow the run), so on a
        # loaded machine it gets only what CPU is left: watch for up to 8 s until every
        # pane has taken 3 new frames.
        panes_before = page.evaluate("() => ocellusState.panes")
        watch_until = time.monotonic() + 8.0
        while True:
            time.sleep(0.5)
            panes_after = page.evaluate("() => ocellusState.panes")
            # A pane that had no frame yet starts being watched at its first one.
            for n in state["cameras"]:
                if not panes_before.get(n) and panes_after.get(n):
                    panes_before[n] = panes_after[n]
            grown = all(
                panes_before.get(n) and panes_after.get(n)
                and panes_after[n]["updates"] >= panes_before[n]["updates"] + 3
                and panes_after[n]["checksum"] != panes_before[n]["checksum"]
                for n in state["cameras"])
            if grown or time.monotonic() > watch_until:
                break
        result["panes_watched_s"] = round(8.0 - (watch_until - time.monotonic()), 2)
        result["panes"] = {name: {"before": panes_before.get(name), "after": panes_after.get(name)}
                           for name in state["cameras"]}

        # A client that never reads: the page keeps getting its updates.
        before = page.evaluate("ocellusState.updates")
        stuck = stuck_client(a.port)
        time.sleep(3.0)
        after = page.evaluate("ocellusState.updates")
        result["updates_while_stuck"] = after - before
        # Until the server has counted the stuck client's lost updates (the kernel's
        # socket buffers take a while to fill on a loaded machine).
        t_stuck = time.monotonic()
        try:
            page.wait_for_function(
                "() => ocellusState.outputs.some((o) => o.kind === 'ui' && o.send_errors > 0)",
                timeout=30000)
        except Exception as e:
            result["stuck_loss_timeout"] = str(e)[:200]
        result["stuck_loss_seen_s"] = round(time.monotonic() - t_stuck, 2)

        # Click a marker in the list: its details show.
        page.click("#markers li")
        result["selected"] = page.inner_text("#selected")

        # A take: Record, a second start and a mask edit refused while it records, the
        # same stop without the token or from another site refused, then Stop.
        page.wait_for_function("() => window.ocellusState.recording !== null", timeout=10000)
        result["rec_visible"] = page.locator("#rec").is_visible()
        page.click("#rec-button")
        try:
            page.wait_for_function(
                "() => ocellusState.recordResult && ocellusState.recording.active"
                " && ocellusState.recording.active.records >= 50",
                timeout=20000)
        except Exception as e:
            result["rec_timeout"] = str(e)[:300]
            result["rec_state_at_timeout"] = page.evaluate("() => ocellusState.recording")
        result["rec_start"] = page.evaluate("() => ocellusState.recordResult")
        page_post = """async ([path, body]) => {
            try {
                const r = await fetch(path, {method: 'POST', headers: {'Content-Type': 'application/json'},
                                             body: JSON.stringify(body)});
                return Object.assign({status: r.status}, await r.json());
            } catch (e) {
                return {status: 0, error: String(e)};
            }
        }"""
        result["rec_again"] = page.evaluate(page_post, ["/record", {"action": "start"}])
        result["mask_while_recording"] = page.evaluate(page_post, ["/masks", {"camera": first, "rects": []}])

        def post_record(headers):
            c = http.client.HTTPConnection("127.0.0.1", a.port, timeout=10)
            c.request("POST", "/record", body=json.dumps({"action": "stop"}),
                      headers={"Content-Type": "application/json", **headers})
            status = c.getresponse().status
            c.close()
            return status
        result["record_refused"] = {
            "no_token": post_record({"Origin": origin}),
            "other_origin": post_record({"Origin": "http://evil.example", "Cookie": f"ocellus_token={token}"}),
        }
        page.click("#rec-button")
        page.wait_for_function(
            "() => ocellusState.recordResult && ocellusState.recordResult.action === 'stop'"
            " && ocellusState.recording.active === null && ocellusState.recording.takes.length === 1",
            timeout=20000)
        result["rec_stop"] = page.evaluate("() => ocellusState.recordResult")
        result["rec_state"] = page.evaluate("() => ocellusState.recording")
        result["rec_text"] = page.inner_text("#rec")
        result["requests_failed"] = failed

        os.makedirs(a.shots, exist_ok=True)
        page.screenshot(path=os.path.join(a.shots, "ui-page.png"))
        page.locator("#view").screenshot(path=os.path.join(a.shots, "ui-3d.png"))
        page.locator("#cams").screenshot(path=os.path.join(a.shots, "ui-cams.png"))
        # The health figures once the run has ended: the page keeps the last ones it got,
        # which cover the whole run, as the summary does.
        # The demo runs until told (SIGINT, as Ctrl-C): the steps above take what they take
        # on a loaded machine.
        stuck.close()
        demo.send_signal(signal.SIGINT)
        demo.wait(timeout=120)
        result["health"] = page.evaluate("() => ocellusState.health")
        result["stages"] = page.evaluate("() => ocellusState.stages")
        result["page_outputs"] = page.evaluate("() => ocellusState.outputs")
        result["page_sets"] = page.evaluate("() => ocellusState.sets")
        browser.close()
    stop.set()
    sub.join(timeout=5)
    # This script's node was the domain's last: its node counter (iceoryx2 0.10's
    # `…global_mgmt`, owned by no node) is ours to remove, and nothing else may be left.
    prefix = f"ocellus_demo_{demo.pid}_"
    import gc
    gc.collect()
    deadline = time.monotonic() + 3
    while True:
        left = [f for f in os.listdir("/dev/shm") if f.startswith(prefix)]
        if all(f.endswith(".global_mgmt") for f in left) or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    if all(f.endswith(".global_mgmt") for f in left):
        for f in left:
            os.remove(os.path.join("/dev/shm", f))
        left = []
    result["shm_left"] = left
    result["demo_exit"] = demo.returncode
    result["subscriber_errors"] = errors
    result["frames_seen_on_topic"] = len(seen)
    origin = f"127.0.0.1:{a.port}"
    result["requests"] = sorted(set(requests))
    result["websockets"] = sorted(set(sockets))
    result["foreign"] = [u for u in requests + sockets
                         if not (u.startswith(f"http://{origin}/") or u.startswith(f"ws://{origin}/"))]
    result["console"] = console[:20]
    with open(summary) as f:
        s = json.load(f)
    result["summary_outputs"] = s.get("outputs", [])
    result["summary_fused_hz"] = s.get("fused_hz")
    result["summary_sets"] = {k: s.get(k) for k in ("frames_complete", "frames_partial", "frames_dropped")}
    result["summary_latency"] = s.get("latency_us", {})
    result["summary_takes"] = s.get("takes", [])
    # The take is a session recording: `ocellus replay` reads it whole.
    take = os.path.join(takes_dir, "take-001")
    replay_summary = os.path.join(work, "replay.json")
    r = subprocess.run([a.exe, "replay", take, "--summary", replay_summary],
                       capture_output=True, text=True, timeout=120)
    result["replay_exit"] = r.returncode
    result["replay_stderr"] = r.stderr[-2000:]
    if r.returncode == 0:
        with open(replay_summary) as f:
            result["replay"] = json.load(f)
    # Its live tracks, exported, against the topic's messages of the same frames.
    csv_path = os.path.join(work, "take.csv")
    r = subprocess.run([a.exe, "export", take, "--format", "csv", "--out", csv_path],
                       capture_output=True, text=True, timeout=120)
    result["export_exit"] = r.returncode
    result["export_stderr"] = r.stderr[-2000:]
    take_frames = {}
    if r.returncode == 0:
        with open(csv_path) as f:
            next(f)
            for line in f:
                cols = line.rstrip("\n").split(",")
                ids = take_frames.setdefault(int(cols[0]), [])
                if all(math.isfinite(float(v)) for v in cols[3:6]):
                    ids.append(int(cols[2]))
    common = [k for k in take_frames if k in seen]
    result["take_frames"] = len(take_frames)
    result["take_frames_on_topic"] = len(common)
    result["take_mismatches"] = [
        {"frame": k, "take": sorted(take_frames[k]), "topic": seen[k][0]}
        for k in common if sorted(take_frames[k]) != seen[k][0]][:5]
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
