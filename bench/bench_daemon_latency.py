"""Daemon latency: from the PLC's request being seen (the poll read that returns the new id)
to the result being written (the final write of status and id), over N requests answered by
the whole daemon — Modbus TCP on 127.0.0.1 against the mock PLC, 5 MP frames (2448×2048)
from the files driver, detection, resection, end pose, correction.

Prints the distribution and, from the same run, the bare pipeline (measure_end_pose on the
same frames, no daemon) as the peer: the difference is what the daemon adds.
Goal (issue 7): p99 ≤ 30 ms on the cell PC.

Each format is replayed in three ways (`--modes`): "cold", every grab decodes its file
(read_ahead = 0, as before read-ahead existed); "ahead", the next file decoded on the files
driver's background thread while the current frame is measured (read_ahead = 1, the
default); "cache", read-ahead plus every decoded frame kept (cache_mb), so after the first
pass no file is decoded again. "steady" rows leave out the first pass through the files. Requests come back to back (the next as soon as the answer is seen)
unless `--interval-ms` spaces them like a PLC's cycle: read-ahead can only hide a decode
that is shorter than the time between two requests.

    .venv/bin/python bench/bench_daemon_latency.py [--requests 1000] [--frames 8] [--modes cold,ahead,cache] [--interval-ms 0]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import sys
import tempfile
import time

import numpy as np


def _table(name: str, ms) -> str:
    a = np.asarray(ms, dtype=float)
    q = np.percentile(a, [0, 50, 90, 99, 100])
    return f"{name:<38} {a.size:>6} {q[0]:8.2f} {q[1]:8.2f} {q[2]:8.2f} {q[3]:8.2f} {q[4]:8.2f}"


async def _serve(tmp: str, paths: dict, frames_glob: str, cell, n_requests: int, camera_settings: str,
                 interval_s: float) -> tuple[list, dict, dict, list]:
    from photopose.daemon import app, config
    from photopose_mocks.cell import cell_toml
    from photopose_mocks.plc import MockPlc

    async with MockPlc() as plc:
        cfg_path = os.path.join(tmp, "cell.toml")
        with open(cfg_path, "w") as f:
            f.write(cell_toml(paths, plc_port=plc.port, driver="files", frames_glob=frames_glob, status_enabled=False,
                              camera_settings=camera_settings, extra='[logging]\nlevel = "warning"\n'))
        cfg = config.load(cfg_path)
        daemon = app.build(cfg)
        stop = asyncio.Event()
        task = asyncio.create_task(daemon.run(stop))
        try:
            await plc.wait_ready(daemon=task)
            for i in range(n_requests):
                t_next = time.monotonic() + interval_s
                rid = plc.request(cell.commanded[i % len(cell.commanded)].opk())
                ans = await plc.wait_answer(rid, timeout_s=10)
                if not ans.result.valid:
                    raise RuntimeError(f"request {rid} refused with error {ans.result.error_code}")
                await asyncio.sleep(max(0.0, t_next - time.monotonic()))
        finally:
            stop.set()
            await task
        return [h[2] for h in daemon.history if h[2] is not None], plc.report(), daemon.snapshot(), [h[3] for h in daemon.history]


def _write_frame(path: str, image) -> None:
    """PNG as a camera recorder writes it; TIFF uncompressed, which reads without decoding."""
    import cv2

    params = [cv2.IMWRITE_TIFF_COMPRESSION, 1] if path.endswith(".tif") else []
    ok, data = cv2.imencode(os.path.splitext(path)[1], image, params)
    assert ok
    with open(path, "wb") as f:
        f.write(data.tobytes())


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--requests", type=int, default=1000)
    p.add_argument("--frames", type=int, default=8, help="distinct rendered frames the files driver loops over")
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--formats", default="png,tif", help="frame files to replay: png (compressed) and/or tif (uncompressed)")
    p.add_argument("--modes", default="cold,ahead,cache", help="files driver: cold (no read-ahead), ahead (read_ahead = 1), cache")
    p.add_argument("--interval-ms", type=float, default=0.0, help="time from one request to the next (0: back to back)")
    args = p.parse_args()

    import photopose
    from photopose import pipeline
    from photopose.imageio import read_image
    from photopose.io import read_field, read_pose_json
    from photopose_mocks.cell import sim_cell, write_calibration
    from photopose_mocks.render import render_frame

    with tempfile.TemporaryDirectory(prefix="bench_daemon_") as tmp:
        cell = sim_cell(args.seed, args.frames)
        paths = write_calibration(cell, os.path.join(tmp, "cal"), seed=args.seed)
        images = [render_frame(cell.camera, cell.W_from_P(i), cell.scene, seed=i).image for i in range(args.frames)]
        camera, field, M_from_P = photopose.read_camera(paths["camera"]), read_field(paths["field"]), read_pose_json(paths["handeye"])
        # the peer: the bare pipeline on the same frames, in memory
        bare = []
        for k in range(min(args.requests, 200)):
            t0 = time.perf_counter()
            end = pipeline.measure_end_pose(images[k % args.frames], camera, field, M_from_P)
            bare.append((time.perf_counter() - t0) * 1e3)
            assert end.ok, end.reason
        print(f"daemon latency: request seen -> result written, {images[0].shape[1]}x{images[0].shape[0]} frames "
              f"from the files driver, {args.requests} requests per format and mode, "
              f"{'back to back' if not args.interval_ms else f'one every {args.interval_ms:g} ms'}, {os.cpu_count()} CPUs (shared), "
              f"load average {os.getloadavg()[0]:.2f} at start")
        print(f"{'ms':<38} {'n':>6} {'min':>8} {'p50':>8} {'p90':>8} {'p99':>8} {'max':>8}")
        print(_table("peer: measure_end_pose alone", bare))
        for fmt in args.formats.split(","):
            frames = os.path.join(tmp, f"frames_{fmt}")
            os.makedirs(frames)
            for i, image in enumerate(images):
                _write_frame(os.path.join(frames, f"f{i:03d}.{fmt}"), image)
            reads = []
            for k in range(min(args.requests, 50)):
                t0 = time.perf_counter()
                read_image(os.path.join(frames, f"f{k % args.frames:03d}.{fmt}"))
                reads.append((time.perf_counter() - t0) * 1e3)
            print(_table(f"peer: read_image alone ({fmt})", reads))
            settings = {"cold": "read_ahead = 0\n", "ahead": "read_ahead = 1\n", "cache": "read_ahead = 1\ncache_mb = 1000\n"}
            for mode in args.modes.split(","):
                latency, report, snap, timings = asyncio.run(_serve(tmp, paths, os.path.join(frames, f"*.{fmt}"), cell, args.requests,
                                                                    settings[mode], args.interval_ms / 1e3))
                steady = latency[args.frames:]
                print(_table(f"daemon, {fmt}, {mode}", latency))
                if mode != "cold":
                    print(_table(f"daemon, {fmt}, {mode}, steady", steady))
                for stage in ("grab", "detect", "resect"):
                    print(_table(f"  of which {stage}", [t[stage] for t in timings]))
                overhead = np.median(latency) - np.median([t["grab"] + t["measure"] for t in timings])
                print(f"  daemon's own share (latency - grab - measure), median: {overhead:.2f} ms; "
                      f"daemon / (read + pipeline) median ratio {np.median(latency) / (np.median(reads) + np.median(bare)):.2f}")
                print(f"  mock PLC: requested {report['requested']}, answered {report['answered']}, missed {len(report['missed'])}, "
                      f"duplicated {len(report['duplicated'])}, non-atomic {len(report['non_atomic'])}; PLC-side latency (incl. polling) "
                      f"median {report['latency_s']['median'] * 1e3:.2f} ms, max {report['latency_s']['max'] * 1e3:.2f} ms; "
                      f"heartbeat max gap {report['heartbeat_max_gap_s'] * 1e3:.0f} ms")
                p99 = float(np.percentile(steady if mode != "cold" else latency, 99))
                print(f"  goal p99 <= 30 ms ({'steady state' if mode != 'cold' else 'every request'}): "
                      f"{'met' if p99 <= 30 else 'NOT met'} (p99 {p99:.1f} ms)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
