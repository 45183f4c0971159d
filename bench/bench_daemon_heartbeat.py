"""Heartbeat gaps under load: the daemon answering requests (5 MP frames from the files driver,
detection, resection) while `--hogs` processes spin on every core, judged by the mock PLC in
a process of its own (as a real PLC is), which stamps each change of the heartbeat register.

The peer, in the same run: a bare Python thread in the daemon's process sleeping the same
50 ms period and recording how late it wakes — what the machine's scheduler alone costs.
Goal (issue 7): the heartbeat changes at least every 200 ms.

    .venv/bin/python bench/bench_daemon_heartbeat.py [--seconds 60] [--hogs 4] [--rate-hz 10]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

HOG = "while True:\n    pass\n"


def _table(name: str, ms) -> str:
    a = np.asarray(ms, dtype=float)
    q = np.percentile(a, [50, 99, 99.9, 100])
    return f"{name:<44} {a.size:>7} {q[0]:8.1f} {q[1]:8.1f} {q[2]:8.1f} {q[3]:8.1f}"


class SleepProbe(threading.Thread):
    """Sleeps `period_s` over and over; records each wake-up's interval (ms)."""

    def __init__(self, period_s: float):
        super().__init__(name="bench-sleep-probe", daemon=True)
        self.period_s, self.intervals_ms, self.stop = period_s, [], threading.Event()

    def run(self) -> None:
        last = time.monotonic()
        while not self.stop.wait(self.period_s):
            now = time.monotonic()
            self.intervals_ms.append((now - last) * 1e3)
            last = now


async def _run(args, tmp: str, paths: dict, frames_glob: str) -> tuple[dict, dict]:
    from photopose.daemon import app, config
    from photopose.daemon.service import HEARTBEAT_S
    from photopose_mocks.cell import cell_toml

    count = int(args.seconds * args.rate_hz)
    mock = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "photopose_mocks.plc", "--port", "0", "--rate-hz", str(args.rate_hz), "--count", str(count),
        "--quiet", "--answer-timeout-s", "10", stdout=asyncio.subprocess.PIPE)
    try:
        listening = json.loads(await asyncio.wait_for(mock.stdout.readline(), 30))["listening"]
        port = int(listening.rsplit(":", 1)[1])
        cfg_path = os.path.join(tmp, "cell.toml")
        with open(cfg_path, "w") as f:
            f.write(cell_toml(paths, plc_port=port, driver="files", frames_glob=frames_glob, status_enabled=False,
                              extra='[logging]\nlevel = "warning"\n'))
        daemon = app.build(config.load(cfg_path))
        stop = asyncio.Event()
        probe = SleepProbe(HEARTBEAT_S)
        probe.start()
        task = asyncio.create_task(daemon.run(stop))
        try:
            out = await asyncio.wait_for(mock.stdout.read(), args.seconds * 3 + 60)
        finally:
            stop.set()
            await task
            probe.stop.set()
        report = json.loads(out.decode().strip().splitlines()[-1])["report"]
        await mock.wait()
        return report, {"sleep_ms": probe.intervals_ms, "snapshot": daemon.snapshot()}
    finally:
        if mock.returncode is None:
            mock.kill()
            await mock.wait()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--hogs", type=int, default=2 * (os.cpu_count() or 1), help="busy-looping processes (default 2 per core)")
    p.add_argument("--rate-hz", type=float, default=10.0, help="the mock PLC's request rate")
    p.add_argument("--frames", type=int, default=4)
    p.add_argument("--seed", type=int, default=3)
    args = p.parse_args()

    from photopose.imageio import write_image
    from photopose_mocks.cell import sim_cell, write_calibration
    from photopose_mocks.render import render_frame

    with tempfile.TemporaryDirectory(prefix="bench_heartbeat_") as tmp:
        cell = sim_cell(args.seed, args.frames)
        paths = write_calibration(cell, os.path.join(tmp, "cal"), seed=args.seed)
        os.makedirs(os.path.join(tmp, "frames"))
        for i in range(args.frames):
            write_image(os.path.join(tmp, "frames", f"f{i:03d}.png"), render_frame(cell.camera, cell.W_from_P(i), cell.scene, seed=i).image)
        load_before = os.getloadavg()[0]
        hogs = [subprocess.Popen([sys.executable, "-c", HOG]) for _ in range(args.hogs)]
        try:
            time.sleep(2.0)  # let the load establish
            report, seen = asyncio.run(_run(args, tmp, paths, os.path.join(tmp, "frames", "*.png")))
            load_during = os.getloadavg()[0]
        finally:
            for h in hogs:
                h.kill()
            for h in hogs:
                h.wait()
    gaps = report["heartbeat_gap_s"]
    print(f"heartbeat under load: {args.hogs} busy-looping processes on {os.cpu_count()} CPUs, daemon answering "
          f"{args.rate_hz:g} Hz requests for {args.seconds:g} s (5 MP PNG frames, files driver); load average "
          f"{load_before:.2f} before, {load_during:.2f} at the end")
    print(f"{'ms':<44} {'n':>7} {'p50':>8} {'p99':>8} {'p99.9':>8} {'max':>8}")
    print(f"{'heartbeat gap seen by the mock PLC (process)':<44} {gaps['n']:>7} {gaps['median'] * 1e3:8.1f} {gaps['p99'] * 1e3:8.1f} "
          f"{'':>8} {gaps['max'] * 1e3:8.1f}")
    print(_table("peer: bare thread sleeping 50 ms (interval)", seen["sleep_ms"]))
    lat = seen["snapshot"]["latency_ms"]
    print(f"requests {report['requested']}, answered {report['answered']}, missed {len(report['missed'])}, duplicated "
          f"{len(report['duplicated'])}, non-atomic {len(report['non_atomic'])}; answer latency p50 {lat.get('p50', float('nan')):.0f} ms, "
          f"p99 {lat.get('p99', float('nan')):.0f} ms")
    print(f"goal: heartbeat changes at least every 200 ms: {'met' if gaps['max'] <= 0.2 else 'NOT met'} (max gap {gaps['max'] * 1e3:.0f} ms)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
