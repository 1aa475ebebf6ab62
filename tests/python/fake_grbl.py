#!/usr/bin/env python3
"""A fake Grbl 1.1 on a pseudo-terminal, for tests/grbl_fake.rs (stdlib only).

An independent implementation of the parts of Grbl's serial protocol that
control::grbl uses, written from Grbl 1.1's interface documentation:

* a 128-byte serial RX buffer: real-time bytes (`?`, 0x85, 0x18, `!`, `~`) are picked
  off as they arrive; line bytes wait in the buffer until the line is processed (one
  line per --line-delay-ms, and only while the 15-block planner has room); bytes that
  arrive when it is full are lost, as on the real controller, and reported;
* `$J=G91 G21 X.. Y.. Z.. F..` jogs (mm, incremental) → `ok`, queued in the planner and
  executed at the feed; `error:22` without F, `error:9` in alarm, `error:15` beyond
  --max-travel, `error:16` for a jog without G91/with other words, `error:20` otherwise;
* `$X` unlock, `?` status `<State|MPos:..|FS:..|WCO:..|Ov:..>` (or `WPos` with --wpos;
  WCO on the first and every 10th report, Ov every 20th), jog cancel 0x85 (flushes the
  planner, stops), soft reset 0x18 (banner, alarm lock with --lock-on-reset);
* faults: --alarm-after-jogs N raises ALARM:1 (hard limit) once the Nth jog starts;
  --silent answers nothing at all.

stdout: first `PTY <path>`, then one JSON object per event (lines received with their
exact bytes, real-time bytes, overflows, the RX buffer's high-water mark). Exits when
stdin closes or after --lifetime seconds.
"""

import argparse
import json
import os
import re
import select
import sys
import time
import tty

PLANNER_BLOCKS = 15
WORD = re.compile(r"([A-Z])(-?\d+(?:\.\d*)?|-?\.\d+)")


def emit(event):
    try:
        print(json.dumps(event), flush=True)
    except BrokenPipeError:
        pass  # the test is gone (it failed); keep serving until stdin closes


class FakeGrbl:
    def __init__(self, args, fd):
        self.a = args
        self.fd = fd
        self.rx = bytearray()
        self.rx_high = 0
        self.mpos = [0.0, 0.0, 0.0]
        self.wco = [float(v) for v in args.wco.split(",")]
        self.planner = []  # [target(list), feed mm/min]
        self.state = "Idle"
        self.reports = 0
        self.jogs = 0
        self.alarm_pending = False
        self.next_line_at = 0.0
        self.feed = 0.0

    def write(self, text):
        if not self.a.silent:
            os.write(self.fd, text.encode())

    def banner(self):
        self.write("\r\nGrbl 1.1h ['$' for help]\r\n")
        if self.a.lock_on_reset or self.state == "Alarm":
            self.state = "Alarm"
            self.write("[MSG:'$H'|'$X' to unlock]\r\n")

    def status(self):
        work = [m - w for m, w in zip(self.mpos, self.wco)]
        pos = ("WPos", work) if self.a.wpos else ("MPos", self.mpos)
        fields = [self.state, "%s:%s" % (pos[0], ",".join("%.3f" % v for v in pos[1]))]
        if self.a.feed_only:
            fields.append("F:%d" % round(self.feed))
        else:
            fields.append("FS:%d,0" % round(self.feed))
        if self.reports % 10 == 0:
            fields.append("WCO:" + ",".join("%.3f" % v for v in self.wco))
        if self.reports % 20 == 5:
            fields.append("Ov:100,100,100")
        self.reports += 1
        self.write("<" + "|".join(fields) + ">\r\n")

    def realtime(self, b):
        emit({"rt": b})
        if b == ord("?"):
            self.status()
        elif b == 0x85:
            if self.state == "Jog":
                self.planner.clear()
                self.feed = 0.0
                self.state = "Idle"
        elif b == 0x18:
            self.rx.clear()
            self.planner.clear()
            self.feed = 0.0
            if self.state != "Alarm":
                self.state = "Idle"
            self.banner()

    def line(self, raw):
        text = raw.decode(errors="replace").strip()
        emit({"line": raw.decode(errors="replace"), "rx_used": len(self.rx)})
        if text == "":
            return "ok"
        if text == "$X":
            if self.state == "Alarm":
                self.state = "Idle"
                self.write("[MSG:Caution: Unlocked]\r\n")
            return "ok"
        if text.startswith("$J="):
            return self.jog(text[3:])
        if self.state == "Alarm":
            return "error:9"
        return "error:20"

    def jog(self, body):
        if self.state == "Alarm":
            return "error:9"
        words = WORD.findall(body.replace(" ", ""))
        if "".join(l + v for l, v in words) != body.replace(" ", ""):
            return "error:2"
        gs = [float(v) for l, v in words if l == "G"]
        if 91 not in gs:
            return "error:16"
        if any(g not in (91, 21, 90, 20) for g in gs):
            return "error:16"
        axes = {l: float(v) for l, v in words if l in "XYZ"}
        feeds = [float(v) for l, v in words if l == "F"]
        if not feeds:
            return "error:22"
        if any(l not in "GXYZF" for l, _ in words):
            return "error:16"
        end = self.planner[-1][0] if self.planner else self.mpos
        target = [end[i] + axes.get("XYZ"[i], 0.0) for i in range(3)]
        if self.a.max_travel > 0 and any(abs(t) > self.a.max_travel for t in target):
            return "error:15"
        self.planner.append([target, feeds[0]])
        self.state = "Jog"
        self.jogs += 1
        if self.jogs == self.a.alarm_after_jogs:
            self.alarm_pending = True
        return "ok"

    def move(self, dt):
        if self.alarm_pending and self.planner:
            self.alarm_pending = False
            self.planner.clear()
            self.feed = 0.0
            self.state = "Alarm"
            emit({"alarm": 1})
            self.write("ALARM:1\r\n")
            return
        while dt > 0 and self.planner:
            target, feed = self.planner[0]
            self.feed = feed
            d = [t - m for t, m in zip(target, self.mpos)]
            dist = sum(v * v for v in d) ** 0.5
            step = feed / 60.0 * dt
            if step >= dist:
                self.mpos = list(target)
                self.planner.pop(0)
                dt -= dist / (feed / 60.0) if feed > 0 else dt
            else:
                self.mpos = [m + v / dist * step for m, v in zip(self.mpos, d)]
                dt = 0
        if not self.planner and self.state == "Jog":
            self.state = "Idle"
            self.feed = 0.0

    def receive(self, data):
        for b in data:
            if b in (ord("?"), 0x85, 0x18, ord("!"), ord("~")):
                self.realtime(b)
            elif len(self.rx) >= self.a.rx_size:
                emit({"overflow": b})
            else:
                self.rx.append(b)
        self.rx_high = max(self.rx_high, len(self.rx))

    def process(self, now):
        if now < self.next_line_at or b"\n" not in self.rx:
            return
        if len(self.planner) >= PLANNER_BLOCKS and self.rx.startswith(b"$J="):
            return
        i = self.rx.index(b"\n")
        raw = bytes(self.rx[: i + 1])
        del self.rx[: i + 1]
        self.write(self.line(raw) + "\r\n")
        self.next_line_at = now + self.a.line_delay_ms / 1000.0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rx-size", type=int, default=128)
    ap.add_argument("--line-delay-ms", type=float, default=0.0)
    ap.add_argument("--wpos", action="store_true")
    ap.add_argument("--feed-only", action="store_true", help="F: instead of FS:")
    ap.add_argument("--wco", default="0,0,0")
    ap.add_argument("--lock-on-reset", action="store_true")
    ap.add_argument("--alarm-after-jogs", type=int, default=0)
    ap.add_argument("--max-travel", type=float, default=0.0)
    ap.add_argument("--silent", action="store_true")
    ap.add_argument("--lifetime", type=float, default=60.0)
    args = ap.parse_args()

    master, slave = os.openpty()
    tty.setraw(slave)
    print("PTY " + os.ttyname(slave), flush=True)
    g = FakeGrbl(args, master)
    # A real Grbl greets on power-up; the driver resets it anyway.
    g.banner()
    start = last = time.monotonic()
    stdin = sys.stdin.fileno()
    while time.monotonic() - start < args.lifetime:
        r, _, _ = select.select([master, stdin], [], [], 0.002)
        if stdin in r and not os.read(stdin, 4096):
            break
        if master in r:
            try:
                g.receive(os.read(master, 4096))
            except OSError:
                break
        now = time.monotonic()
        g.move(now - last)
        last = now
        g.process(now)
    emit({"rx_high": g.rx_high, "mpos": g.mpos, "jogs": g.jogs})
    os.close(slave)
    os.close(master)
    return 0


if __name__ == "__main__":
    sys.exit(main())
