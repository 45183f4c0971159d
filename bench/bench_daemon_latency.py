"""Daemon latency: from the PLC's request being seen (the poll read that returns the new id)
to the result being written (the final write of status and id), over N requests answered by
the whole daemon — Modbus TCP on 127.0.0.1 against the mock PLC, 5 MP frames (2448×2048)
from the files driver, detection, resection, end pose, correction.

Prints the distribution and, from the same run, the bare pipeline (measure_end_pose on the
same frames, no daemon) as the peer: the difference is what the daemon adds.
Goal (issue 7): p99 ≤ 30 ms on the cell PC.

    .venv/bin/python bench/bench_daemon_latency.py [--requests 1000] [--frames 8]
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


async def _serve(tmp: str, paths: dict, frames_glob: str, cell, n_requests: int) -> tuple[list, dict, dict, list]:
    from photopose.daemon import app, config
    from photopose_mocks.cell import cell_toml
    from photopose_mocks.plc import MockPlc

    async with MockPlc() as plc:
        cfg_path = os.path.join(tmp, "cell.toml")
        with open(cfg_path, "w") as f:
            f.write(cell_toml(paths, plc_port=plc.port, driver="files", frames_glob=frames_glob, status_enabled=False,
                              extra='[logging]\nlevel = "warning"\n'))
        cfg = config.load(cfg_path)
        daemon = app.build(cfg)
        stop = asyncio.Event()
        task = asyncio.create_task(daemon.run(stop))
        try:
            while not plc.result().ready:
                await asyncio.sleep(0.01)
            for i in range(n_requests):
                rid = plc.request(cell.commanded[i % len(cell.commanded)].opk())
                ans = await plc.wait_answer(rid, timeout_s=10)
                if not ans.result.valid:
                    raise RuntimeError(f"request {rid} refused with error {ans.result.error_code}")
        finally:
            stop.set()
            await task
        return list(daemon.latency_ms), plc.report(), daemon.snapshot(), [h[3] for h in daemon.history]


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
              f"from the files driver, {args.requests} requests per format, {os.cpu_count()} CPUs (shared)")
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
            latency, report, snap, timings = asyncio.run(_serve(tmp, paths, os.path.join(frames, f"*.{fmt}"), cell, args.requests))
            print(_table(f"peer: read_image alone ({fmt})", reads))
            print(_table(f"daemon, {fmt} frames", latency))
            for stage in ("grab", "detect", "resect"):
                print(_table(f"  of which {stage}", [t[stage] for t in timings]))
            overhead = np.median(latency) - np.median([t["grab"] + t["measure"] for t in timings])
            print(f"  daemon's own share (latency - grab - measure), median: {overhead:.2f} ms; "
                  f"daemon / (read + pipeline) median ratio {np.median(latency) / (np.median(reads) + np.median(bare)):.2f}")
            print(f"  mock PLC: requested {report['requested']}, answered {report['answered']}, missed {len(report['missed'])}, "
                  f"duplicated {len(report['duplicated'])}, non-atomic {len(report['non_atomic'])}; PLC-side latency (incl. polling) "
                  f"median {report['latency_s']['median'] * 1e3:.2f} ms, max {report['latency_s']['max'] * 1e3:.2f} ms; "
                  f"heartbeat max gap {report['heartbeat_max_gap_s'] * 1e3:.0f} ms")
            p99 = float(np.percentile(latency, 99))
            print(f"  goal p99 <= 30 ms: {'met' if p99 <= 30 else 'NOT met'} (p99 {p99:.1f} ms)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
