"""`photopose grab --driver aravis|files|mock --address ADDR [--count N] [--out DIR] [--json]`:
grabs N frames (software trigger where the source has one), saves the good ones as PNG when
asked, and prints per-frame status and the stream statistics. The first thing to run on a
new cell.

ADDR is the camera's IPv4 address (aravis), a glob of PNG/TIFF files (files), or for the mock
a pose `x,y,z,omega,phi,kappa` (mm, degrees) of the camera over the mock's sample field.
An aravis camera can instead be found by `--serial SN` with a discovery scope: unicast to
`--discovery-addresses A,B` and/or one broadcast out of the interface `--discovery-interface
LOCAL_IP` (never a broadcast on every interface).
"""

from __future__ import annotations

import os
import time

from photopose.errors import InputError


def register(sub) -> None:
    p = sub.add_parser("grab", help="grab frames from a camera (or files, or the mock) and print stream statistics")
    p.add_argument("--driver", choices=("aravis", "files", "mock"), required=True)
    p.add_argument("--address", help="camera IPv4 address (aravis), file glob (files), or pose (mock)")
    p.add_argument("--serial", help="(aravis) the camera's serial number: checked at --address, or found by discovery")
    p.add_argument("--discovery-addresses", metavar="A,B", help="(aravis, with --serial) unicast discovery to these addresses")
    p.add_argument("--discovery-interface", metavar="LOCAL_IP", help="(aravis, with --serial) one broadcast discovery out of this interface")
    p.add_argument("--count", type=int, default=1, help="frames to grab (default 1)")
    p.add_argument("--out", metavar="DIR", help="save good frames there as frame_NNNNNN.png")
    p.add_argument("--exposure-us", type=float, help="exposure time (aravis)")
    p.add_argument("--gain", type=float, help="gain in camera units (aravis)")
    p.add_argument("--pixel-format", choices=("Mono8", "Mono12", "Mono16"), help="(aravis, default Mono8)")
    p.add_argument("--trigger", choices=("software", "free_run", "line"), help="(aravis, default software)")
    p.add_argument("--packet-size", type=int, help="GVSP packet size in bytes (aravis)")
    p.add_argument("--roi", metavar="X,Y,W,H", help="region of interest (aravis)")
    p.add_argument("--timeout-s", type=float, default=2.0, help="wait per frame (default 2 s)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


# Settings of the aravis source given by an option of the same name (--exposure-us: exposure_us).
_CAMERA_ONLY = ("serial", "discovery_addresses", "discovery_interface", "exposure_us", "gain", "pixel_format", "trigger",
                "packet_size", "roi")


def _settings(args) -> dict:
    if args.driver == "files":
        return {"glob": args.address}
    if args.driver == "mock":
        return _mock_settings(args.address)
    return {"address": args.address, **{name: getattr(args, name) for name in _CAMERA_ONLY}}  # None: the default


def _mock_settings(address: str) -> dict:
    from photopose import Pose

    try:
        x, y, z, o, p, k = (float(v) for v in address.split(","))
    except ValueError:
        raise InputError(None, f"--address for the mock must be a pose x,y,z,omega,phi,kappa, got '{address}'") from None
    try:
        from photopose_mocks.scenes import sample_camera, sample_like_field
    except ImportError as e:
        raise InputError(None, f"the mock source needs the renderer (photopose_mocks): {e}") from None
    return {"camera": sample_camera(), "scene": sample_like_field(), "W_from_P": Pose.from_opk(x, y, z, o, p, k)}


def run(args) -> int:
    from photopose.cli import emit
    from photopose.drivers.camera import CameraError, open_source
    from photopose.imageio import write_image

    if args.count < 1:
        raise InputError(None, f"--count must be at least 1, got {args.count}")
    if args.timeout_s <= 0:
        raise InputError(None, f"--timeout-s must be > 0, got {args.timeout_s}")
    given = ["--" + name.replace("_", "-") for name in _CAMERA_ONLY if getattr(args, name) is not None]
    if args.driver != "aravis" and given:
        raise InputError(None, f"camera settings ({', '.join(given)}) apply to --driver aravis only, not {args.driver}")
    if args.address is None and not (args.driver == "aravis" and args.serial):
        raise InputError(None, "--address is required" + (" (or --serial with a discovery scope)" if args.driver == "aravis" else ""))
    where = args.address or f"serial {args.serial}"
    if args.out:
        os.makedirs(args.out, exist_ok=True)
    try:
        source = open_source(args.driver, **_settings(args))
    except ValueError as e:
        raise InputError(None, str(e)) from None

    frames = []
    start = time.monotonic()
    try:
        source.open()
        info = source.info() if hasattr(source, "info") else {}
        for i in range(args.count):
            try:
                frame = source.grab(args.timeout_s)
            except CameraError as e:
                frames.append({"index": i, "status": "lost", "error": str(e)})
                continue
            entry = {"index": i, "status": frame.status, "frame_id": frame.frame_id, "timestamp_ns": frame.timestamp_ns}
            if frame.ok:
                entry.update(width=int(frame.image.shape[1]), height=int(frame.image.shape[0]), dtype=str(frame.image.dtype))
                if args.out:
                    path = os.path.join(args.out, f"frame_{i:06d}.png")
                    write_image(path, frame.image)
                    entry["path"] = path
            frames.append(entry)
            frame.release()
        stats = source.stats()
    except CameraError as e:
        raise InputError(None, f"{args.driver} source at {where}: {e}") from None
    finally:
        source.close()
    elapsed = time.monotonic() - start

    good = sum(f["status"] == "ok" for f in frames)
    data = {"driver": args.driver, "address": info.get("address", args.address), "requested": args.count, "ok": good, "elapsed_s": elapsed,
            "frames": frames, "stats": stats, "camera": info}
    lines = [f"{args.driver} {where}: {good}/{args.count} frames ok in {elapsed:.2f} s"]
    if info:
        lines.append("  camera: " + ", ".join(f"{k}={v}" for k, v in info.items()))
    for f in frames:
        if f["status"] == "ok":
            lines.append(f"  #{f['index']} ok id={f['frame_id']} {f['width']}x{f['height']} {f['dtype']}" + (f" -> {f['path']}" if "path" in f else ""))
        else:
            lines.append(f"  #{f['index']} {f['status']}" + (f": {f['error']}" if "error" in f else ""))
    lines.append("  stream: " + ", ".join(f"{k}={v}" for k, v in stats.items()))
    emit(args, data, "\n".join(lines))
    return 0 if good == args.count else 1
