"""Soak: the daemon answering the mock PLC at 10 Hz for --minutes (default 10), 5 MP frames
from the files driver. Reports missed and duplicated answers (judged by the mock PLC),
refused answers, the heartbeat's longest gap, and the process's resident memory over time
(daemon and mock PLC share the process; the mock's records are judged and dropped every 30 s).

    .venv/bin/python bench/bench_daemon_soak.py [--minutes 10] [--rate-hz 10]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import sys
import tempfile
import time

import numpy as np


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def _add(a: dict | None, b: dict) -> dict:
    """Two of the mock PLC's reports as one (counts and id lists added, worst latency and gap)."""
    if a is None:
        return b
    out = {k: a[k] + b[k] for k in ("requested", "answered", "missed", "duplicated", "unexpected", "rewrites", "non_atomic", "stale")}
    out["heartbeat_max_gap_s"] = max(x for x in (a["heartbeat_max_gap_s"], b["heartbeat_max_gap_s"], 0) if x is not None)
    lat = [x for x in (a["latency_s"], b["latency_s"]) if x]
    out["latency_s"] = {"median": float(np.median([x["median"] for x in lat])), "max": max(x["max"] for x in lat)} if lat else None
    return out


async def soak(tmp, paths, frames_glob, cell, minutes: float, rate_hz: float) -> dict:
    from photopose.daemon import app, config
    from photopose_mocks.cell import cell_toml
    from photopose_mocks.plc import MockPlc

    async with MockPlc() as plc:
        cfg_path = os.path.join(tmp, "cell.toml")
        with open(cfg_path, "w") as f:
            f.write(cell_toml(paths, plc_port=plc.port, driver="files", frames_glob=frames_glob, status_enabled=False,
                              extra='[logging]\nlevel = "warning"\n'))
        daemon = app.build(config.load(cfg_path))
        stop = asyncio.Event()
        task = asyncio.create_task(daemon.run(stop))
        memory, refused, late, totals = [], 0, 0, None
        try:
            await plc.wait_ready(daemon=task)
            t_start = time.monotonic()
            period = 1.0 / rate_hz
            next_t, next_mem, i = t_start, t_start, 0
            while time.monotonic() - t_start < minutes * 60:
                rid = plc.request(cell.commanded[i % len(cell.commanded)].opk())
                i += 1
                try:
                    ans = await plc.wait_answer(rid, timeout_s=2.0)
                    refused += not ans.result.valid
                except TimeoutError:
                    pass  # counted as missed by the mock's report
                if time.monotonic() >= next_mem:
                    # The mock's records are judged and dropped, so memory shows the daemon's.
                    totals = _add(totals, plc.report())
                    plc.clear()
                    memory.append((time.monotonic() - t_start, rss_mb()))
                    next_mem += 30.0
                next_t += period
                delay = next_t - time.monotonic()
                if delay > 0:
                    await asyncio.sleep(delay)
                else:
                    late += 1
            memory.append((time.monotonic() - t_start, rss_mb()))
        finally:
            stop.set()
            await task
        return {"report": _add(totals, plc.report()), "memory": memory, "refused": refused, "late": late, "snapshot": daemon.snapshot()}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--rate-hz", type=float, default=10.0)
    p.add_argument("--frames", type=int, default=8)
    p.add_argument("--seed", type=int, default=4)
    p.add_argument("--format", default="tif", choices=("png", "tif"), help="frame files (tif: uncompressed, fastest to replay)")
    args = p.parse_args()

    from bench_daemon_latency import _write_frame
    from photopose_mocks.cell import sim_cell, write_calibration
    from photopose_mocks.render import render_frame

    with tempfile.TemporaryDirectory(prefix="soak_daemon_") as tmp:
        cell = sim_cell(args.seed, args.frames)
        paths = write_calibration(cell, os.path.join(tmp, "cal"), seed=args.seed)
        frames = os.path.join(tmp, "frames")
        os.makedirs(frames)
        for i in range(args.frames):
            _write_frame(os.path.join(frames, f"f{i:03d}.{args.format}"), render_frame(cell.camera, cell.W_from_P(i), cell.scene, seed=i).image)
        r = asyncio.run(soak(tmp, paths, os.path.join(frames, f"*.{args.format}"), cell, args.minutes, args.rate_hz))
    rep, mem = r["report"], r["memory"]
    print(f"soak: {args.rate_hz:g} Hz for {args.minutes:g} min, 5 MP {args.format} frames from the files driver")
    print(f"requests {rep['requested']}, answered {rep['answered']}, missed {len(rep['missed'])}, duplicated {len(rep['duplicated'])}, "
          f"unexpected {len(rep['unexpected'])}, non-atomic {len(rep['non_atomic'])}, stale {len(rep['stale'])}, refused {r['refused']}")
    print(f"requests issued late (answer slower than the period): {r['late']}")
    print(f"PLC-side latency median (of 30 s medians) {rep['latency_s']['median'] * 1e3:.1f} ms, max {rep['latency_s']['max'] * 1e3:.1f} ms; "
          f"heartbeat max gap {rep['heartbeat_max_gap_s'] * 1e3:.0f} ms")
    print("resident memory (MB) at t (s): " + ", ".join(f"{t:.0f}:{m:.1f}" for t, m in mem))
    if len(mem) >= 3:
        warm = [m for t, m in mem if t >= 60] or [m for _, m in mem[1:]]
        print(f"growth after the first minute: {warm[-1] - warm[0]:+.1f} MB")
    ok = not (rep["missed"] or rep["duplicated"] or rep["unexpected"])
    print("no missed or duplicated answer" if ok else "FAILED: missed or duplicated answers")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
