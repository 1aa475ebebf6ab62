"""What the web UI's browser tests share (tests/python/ui_browser.py, ui_calibration.py)."""

import re
import threading
import time


def wait_for_url(proc, stderr_lines, timeout_s=60):
    """Reads `proc`'s stderr (kept in `stderr_lines`) until the run prints the web UI's
    address; then goes on collecting the rest in a thread. The URL with its token, or
    None if the run printed none within `timeout_s`."""
    url = None
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        line = proc.stderr.readline()
        if not line:
            break
        stderr_lines.append(line)
        m = re.search(r"web UI at (\S+)", line)
        if m:
            url = m.group(1)
            break
    if url is not None:
        threading.Thread(target=lambda: stderr_lines.extend(proc.stderr), daemon=True).start()
    return url


def launch_chromium(p, path):
    """Debian's chromium, headless, WebGL in software (SwiftShader)."""
    return p.chromium.launch(
        executable_path=path,
        args=["--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader"],
    )
