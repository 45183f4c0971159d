"""Mock renderer speed: median time per 2448×2048 frame of ~130 targets (the benchmarks of
detection and the daemon render ≥ 1000 frames). Usage: bench_render.py [N_FRAMES]."""

from __future__ import annotations

import os
import statistics
import sys
import time

import numpy as np

import cv2

from photopose_mocks import scenes
from photopose_mocks.render import render_frame


def main(n: int = 20) -> None:
    cv2.setNumThreads(1)
    scene = scenes.planar_field(0, n_coded=60, n_plain=70)
    cam = scenes.sample_camera()
    rng = np.random.default_rng(1)
    poses = [scenes.random_view(rng, scene, distance_mm=(1100, 1400)) for _ in range(n)]
    rows = []
    for label, kw in [("plain", {}), ("glints 4, occluders 2, cable tie 1, clutter 4", dict(glints=4, occluders=2, cable_ties=1, clutter=4)),
                      ("16-bit, supersample 4", dict(bit_depth=16, supersample=4))]:
        render_frame(cam, poses[0], scene, **kw)  # warm-up
        wall, cpu, counts = [], [], []
        for i, pose in enumerate(poses):
            t0, c0 = time.perf_counter(), time.process_time()
            r = render_frame(cam, pose, scene, seed=i, **kw)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            counts.append(len(r.truth["targets"]))
        rows.append((label, statistics.median(counts), 1e3 * statistics.median(wall), 1e3 * statistics.median(cpu), 1e3 * max(wall)))
    print(f"render_frame, 2448x2048, {n} random views of a 130-target field, one thread")
    print("(CPU time is the steadier figure on a shared machine; os.getloadavg() =", ", ".join(f"{x:.1f}" for x in os.getloadavg()) + ")")
    print(f"{'options':48s} {'targets':>8s} {'wall ms':>8s} {'cpu ms':>8s} {'max wall':>9s}")
    for label, c, med, cpu_med, mx in rows:
        print(f"{label:48s} {c:8.0f} {med:8.1f} {cpu_med:8.1f} {mx:9.1f}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 20)
