"""Camera acquisition over GigE Vision on loopback: 5 MP Mono8 frames from the mock GigE camera
(Aravis's fake, serving the shared 2448x2048 samples) through the aravis source.

Prints frames per second, and per-frame latencies with medians and p99:
- arrival -> hand-off: from the frame's first packet reaching the host (Aravis's system
  timestamp) to the numpy array being in the caller's hands (includes the 5 MB transfer);
- driver -> hand-off: from the C++ driver handing the buffer on to the array in Python
  (the binding's cost, zero copy);
- the same with a copying hand-off (`image.copy()`), the peer this zero-copy path is
  measured against (same run, ratio printed);
- trigger round trip: a software-trigger grab call, trigger to image;
- loss and recovery: the mock camera killed (SIGKILL) while grabbing, time until a grab
  raises CameraError, then restarted, time until the first good frame again (medians over
  several kills, software trigger and free run).

Run inside the loopback-only namespace: `make bench`, or `tools/isolated .venv/bin/python bench/bench_camera.py`.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np


def percentile(values, q):
    return float(np.percentile(np.asarray(values, dtype=float), q)) if values else float("nan")


def frames_5mp(tmp: Path) -> list[str]:
    samples = Path(__file__).resolve().parents[2] / "shared" / "samples"
    paths = [samples / "sample0.png", samples / "sample1.png"]
    if all(p.exists() for p in paths):
        return [str(p) for p in paths]
    from photopose.imageio import write_image

    rng = np.random.default_rng(0)
    out = []
    for i in range(2):
        out.append(str(tmp / f"bench_{i}.png"))
        write_image(out[-1], rng.integers(0, 256, (2048, 2448), dtype=np.uint8))
    return out


def run(source, n: int, copy: bool):
    lat_arrival, lat_driver, calls, statuses = [], [], [], {}
    t0 = time.perf_counter()
    delivered = 0
    for _ in range(n):
        c0 = time.perf_counter_ns()
        frame = source.grab(5.0)
        image = frame.image.copy() if copy and frame.ok else frame.image
        handed = time.time_ns()
        calls.append((time.perf_counter_ns() - c0) / 1e6)
        statuses[frame.status] = statuses.get(frame.status, 0) + 1
        if frame.ok:
            delivered += 1
            lat_arrival.append((handed - frame.timestamp_ns) / 1e6)
            lat_driver.append((handed - frame.info["handed_ns"]) / 1e6)
        del image
        frame.release()
    elapsed = time.perf_counter() - t0
    return {"fps": delivered / elapsed, "arrival": lat_arrival, "driver": lat_driver, "call": calls, "statuses": statuses}


def lost_and_recovered(files, trigger: str, kills: int):
    """Seconds from kill to CameraError and from restart to the first good frame, per kill."""
    from photopose.drivers.camera import CameraError, open_source
    from photopose_mocks.gige_camera import MockGigECamera

    lost, back = [], []
    camera = MockGigECamera(files).start()
    try:
        with open_source("aravis", address=camera.address, trigger=trigger, reconnect_min_s=0.05, reconnect_max_s=0.2) as src:
            for _ in range(kills):
                while not src.grab(5.0).ok:
                    pass
                camera.kill()
                t = time.perf_counter()
                try:
                    while True:
                        src.grab(1.0).release()
                except CameraError:
                    lost.append(time.perf_counter() - t)
                camera.start()
                t = time.perf_counter()
                while True:
                    try:
                        if src.grab(1.0).ok:
                            back.append(time.perf_counter() - t)
                            break
                    except CameraError:
                        pass
    finally:
        camera.stop()
    return lost, back


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--packet-size", type=int, default=8192)
    ap.add_argument("--kills", type=int, default=5, help="camera kills per trigger mode for loss/recovery")
    args = ap.parse_args()
    if os.environ.get("PHOTOPOSE_ISOLATED") != "1":
        print("bench_camera: run inside tools/isolated (loopback-only network namespace)", file=sys.stderr)
        return 2

    import tempfile

    from photopose.drivers.camera import open_source
    from photopose_mocks.gige_camera import MockGigECamera

    with tempfile.TemporaryDirectory() as tmp:
        files = frames_5mp(Path(tmp))
        rows = []
        for label, settings, copy in [
            ("free run, zero copy", {"trigger": "free_run", "frame_rate_hz": 1000.0}, False),
            ("free run, copying hand-off", {"trigger": "free_run", "frame_rate_hz": 1000.0}, True),
            ("software trigger, zero copy", {"trigger": "software"}, False),
        ]:
            with MockGigECamera(files, trigger_rate_hz=1000.0) as mock, open_source(
                "aravis", address=mock.address, packet_size=args.packet_size, n_buffers=8, **settings
            ) as src:
                info = src.info()
                src.grab(5.0).release()  # warm-up: first frame allocates and opens the stream
                result = run(src, args.frames, copy)
                result["stats"] = src.stats()
            rows.append((label, result))
        recovery = {trigger: lost_and_recovered(files, trigger, args.kills) for trigger in ("software", "free_run")}

    w, h = info["width"], info["height"]
    print(f"camera acquisition, {w}x{h} {info['pixel_format']} ({w * h / 1e6:.1f} MP), GVSP packet {info['packet_size']} B, "
          f"loopback, {args.frames} frames per row")
    print(f"{'mode':<30} {'fps':>7} {'MB/s':>7} | {'arrival->hand-off ms':>21} | {'driver->hand-off ms':>21} | {'grab call ms':>15} | statuses")
    print(f"{'':<30} {'':>7} {'':>7} | {'median':>10} {'p99':>10} | {'median':>10} {'p99':>10} | {'median':>7} {'p99':>7} |")
    for label, r in rows:
        print(f"{label:<30} {r['fps']:7.1f} {r['fps'] * w * h / 1e6:7.0f} | "
              f"{percentile(r['arrival'], 50):10.3f} {percentile(r['arrival'], 99):10.3f} | "
              f"{percentile(r['driver'], 50):10.4f} {percentile(r['driver'], 99):10.4f} | "
              f"{percentile(r['call'], 50):7.2f} {percentile(r['call'], 99):7.2f} | {r['statuses']}")
    zero, copying = rows[0][1], rows[1][1]
    print(f"copying hand-off / zero copy, driver->hand-off median: {percentile(copying['driver'], 50) / percentile(zero['driver'], 50):.0f}x")
    for label, r in rows:
        s = r["stats"]
        print(f"  {label}: completed {s['completed']}, failures {s['failures']}, missing packets {s['missing_packets']}, "
              f"resent {s['resent_packets']}, underruns {s['underruns']}, incomplete {s['incomplete']}")
    print(f"camera killed while grabbing (link_timeout_s 0.3, grab timeout 1 s), {args.kills} kills per mode, seconds:")
    print(f"{'trigger':<10} | {'kill -> CameraError':>22} | {'restart -> good frame':>22}")
    print(f"{'':<10} | {'median':>10} {'max':>11} | {'median':>10} {'max':>11}")
    for trigger, (lost, back) in recovery.items():
        print(f"{trigger:<10} | {percentile(lost, 50):10.3f} {max(lost):11.3f} | {percentile(back, 50):10.3f} {max(back):11.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
