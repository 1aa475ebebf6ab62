#!/usr/bin/env python3
"""The web UI's calibration view in a real browser (Debian's chromium, headless, playwright).

Runs `ocellus calibrate wand --live RIG --ui 127.0.0.1:PORT` on a synthetic rig filming a
waved wand, opens the page while the wand samples are collected, and follows what it
shows: the samples and each camera's coverage growing, then the result. Reads the
command's console (the collection's counts, the result) and the calibration file it
wrote, ends the command with SIGINT once the result is on the page, and prints one JSON
object with what it saw (tests/ui_calibration.rs asserts on it).
"""

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time

import toml
from playwright.sync_api import sync_playwright

sys.path.insert(0, os.path.dirname(__file__))
from ui_common import launch_chromium, wait_for_url  # noqa: E402


def console_counts(stdout):
    """The collection's counts as the console prints them: samples, and the pair matrix
    (diagonal: the camera alone)."""
    m = re.search(r"(\d+) frames read, (\d+) wand samples", stdout)
    if not m:
        return None
    lines = stdout.splitlines()
    start = next(i for i, l in enumerate(lines) if l.startswith("samples per camera pair"))
    names = lines[start + 1].split()
    matrix = []
    for row in lines[start + 2:start + 2 + len(names)]:
        cells = row.split()
        matrix.append([int(v) for v in cells[1:]])
    cover = {}
    for name in names:
        c = re.search(rf"^  {re.escape(name)} \((\d+) % of cells\):", stdout, re.M)
        cover[name] = int(c.group(1)) if c else None
    return {"frames": int(m.group(1)), "samples": int(m.group(2)), "cameras": names,
            "matrix": matrix, "coverage_percent": cover}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--exe", required=True)
    ap.add_argument("--rig", required=True)
    ap.add_argument("--initial", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--prefix", required=True)
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--chromium", required=True)
    ap.add_argument("--shots", required=True)
    ap.add_argument("--seconds", type=float, default=8)
    a = ap.parse_args()
    os.makedirs(a.shots, exist_ok=True)

    cmd = subprocess.Popen(
        [a.exe, "calibrate", "wand", "--calibration", a.initial, "--live", a.rig,
         "--seconds", str(a.seconds), "--iox-prefix", a.prefix, "--wand-length", "0.5",
         "--out", a.out, "--ui", f"127.0.0.1:{a.port}"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    stdout, stderr = [], []
    threading.Thread(target=lambda: stdout.extend(cmd.stdout), daemon=True).start()
    url = wait_for_url(cmd, stderr)
    if url is None:
        cmd.kill()
        print(json.dumps({"error": "no URL printed", "stderr": stderr}))
        return 1

    result = {"url": url}
    requests, console, series = [], [], []
    with sync_playwright() as p:
        browser = launch_chromium(p, a.chromium)
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.on("request", lambda r: requests.append(r.url))
        page.on("console", lambda m: console.append(m.text))
        page.on("pageerror", lambda e: console.append("page error: " + str(e)))
        page.goto(url)
        # Functions, not expressions: the page's CSP forbids playwright's eval().
        page.wait_for_function("() => window.ocellusState && window.ocellusState.calibration !== null",
                               timeout=60000)
        result["section_visible"] = page.locator("#calib").is_visible()
        shot_collecting = None
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline:
            s = page.evaluate("""() => {
                const c = ocellusState.calibration;
                return {phase: c.phase, samples: c.samples === undefined ? null : c.samples,
                        drawn: Object.assign({}, ocellusState.coverageDrawn),
                        updates: ocellusState.calibrationUpdates};
            }""")
            series.append(s)
            if s["phase"] == "collecting" and s["samples"] and shot_collecting is None and len(series) > 4:
                shot_collecting = os.path.join(a.shots, "calibration-collecting.png")
                page.screenshot(path=shot_collecting)
            if s["phase"] in ("done", "failed"):
                break
            time.sleep(0.25)
        final = page.evaluate("() => ocellusState.calibration")
        result["final"] = final
        result["drawn"] = page.evaluate("() => ocellusState.coverageDrawn")
        result["weakest_text"] = page.locator("#c-weakest").inner_text()
        result["phase_text"] = page.locator("#c-phase").inner_text()
        result["result_text"] = page.locator("#c-result").inner_text()
        shot_done = os.path.join(a.shots, "calibration-done.png")
        page.screenshot(path=shot_done)
        result["shots"] = [s for s in (shot_collecting, shot_done) if s]
        # The result stays served: a page opened now gets it at once.
        late = browser.new_page()
        late.goto(url)
        late.wait_for_function("() => window.ocellusState && window.ocellusState.calibration !== null",
                               timeout=10000)
        result["late_phase"] = late.evaluate("() => ocellusState.calibration.phase")
        browser.close()

    # The command waits for Ctrl-C with the result on the page.
    result["running_before_sigint"] = cmd.poll() is None
    cmd.send_signal(signal.SIGINT)
    try:
        result["exit"] = cmd.wait(timeout=30)
    except subprocess.TimeoutExpired:
        cmd.kill()
        result["exit"] = "did not end within 30 s of SIGINT"
    time.sleep(0.2)
    out = "".join(stdout)
    result["console"] = console_counts(out)
    result["stdout_tail"] = out[-1500:]
    result["stderr_tail"] = "".join(stderr)[-1500:]
    try:
        result["metadata_wand"] = toml.load(a.out)["metadata"]["wand"]
    except Exception as e:  # no file: the test says so
        result["metadata_wand"] = None
        result["out_error"] = str(e)
    result["series"] = series
    result["foreign_requests"] = [r for r in requests if not r.startswith(f"http://127.0.0.1:{a.port}/")
                                  and not r.startswith(f"ws://127.0.0.1:{a.port}/")]
    result["page_errors"] = [c for c in console if c.startswith("page error")]
    result["shm_left"] = sorted(f for f in os.listdir("/dev/shm") if a.prefix in f)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
