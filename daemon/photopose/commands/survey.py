"""`photopose survey IMAGES… --camera CAM [--self-calibrate] [--control POINTS] --out FIELD`:
the target field by bundle adjustment of several images, tied to the tracker's frame W."""

from __future__ import annotations

import time

import numpy as np

from photopose.errors import InputError


def register(sub) -> None:
    p = sub.add_parser("survey", help="survey the target field by bundle adjustment and tie it to the tracker")
    p.add_argument("images", nargs="+", metavar="IMAGE", help="images of the field (PNG/TIFF)")
    p.add_argument("--camera", required=True, metavar="CAM", help="camera file (start values when self-calibrating)")
    p.add_argument("--self-calibrate", action="store_true", help="estimate principal distance, principal point and distortion")
    p.add_argument("--control", metavar="POINTS", help="tracker points name,x,y,z with code ids as names: output in W")
    p.add_argument("--weighted-control", action="store_true",
                   help="use the control points as weighted observations in the adjustment (default: 7-parameter transform)")
    p.add_argument("--bits", type=int, default=14, help="code bits N of the ring-coded targets (default 14)")
    p.add_argument("--sigma-px", type=float, default=0.05, help="a-priori sigma of an image coordinate (default 0.05 px)")
    p.add_argument("--out", required=True, metavar="FIELD", help="output target field id,x,y,z,sx,sy,sz")
    p.add_argument("--camera-out", metavar="CAM2", help="write the self-calibrated camera here")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def _detect_all(paths: list[str], bits: int):
    import photopose
    from photopose.imageio import read_image
    from photopose.survey import ImageTargets

    detect = getattr(photopose, "detect", None)
    if detect is None:
        raise InputError(None, "this build has no target detector (photopose.detect)")
    out = []
    for path in paths:
        image = read_image(path)
        try:
            det = detect(image, bits=bits)
        except ValueError as e:
            raise InputError(path, f"detection failed: {e}") from None
        out.append(ImageTargets.from_detections(path, det))
    return out


def run(args) -> int:
    from photopose.cli import emit
    from photopose import camera_from_dict, write_camera
    from photopose.io import read_points, write_field
    from photopose.survey import SurveyOptions, read_camera_dict, survey

    if args.camera_out and not args.self_calibrate:
        raise InputError(args.camera_out, "--camera-out needs --self-calibrate")
    if args.weighted_control and not args.control:
        raise InputError(None, "--weighted-control needs --control")
    if len(set(args.images)) != len(args.images):
        dup = next(p for p in args.images if args.images.count(p) > 1)
        raise InputError(dup, "image given more than once")
    camera = read_camera_dict(args.camera)
    control = read_points(args.control) if args.control else None
    t0 = time.perf_counter()
    images = _detect_all(args.images, args.bits)
    t_detect = time.perf_counter() - t0
    for im in images:
        if len(im.xy) and (im.xy.max(axis=0) >= [camera["width"], camera["height"]]).any():
            raise InputError(im.name, f"targets beyond the camera's {camera['width']}x{camera['height']} image: wrong camera file?")
    try:
        options = SurveyOptions(bits=args.bits, self_calibrate=args.self_calibrate, weighted_control=args.weighted_control,
                                sigma_px=args.sigma_px)
        options.check()
    except ValueError as e:
        raise InputError(None, str(e)) from None
    res = survey(images, camera, control, control_path=args.control, options=options)
    # All inputs were good and the block adjusted: write the outputs, each atomically.
    write_field(args.out, res.field)
    if args.camera_out:
        write_camera(args.camera_out, camera_from_dict(res.camera))

    s = res.bundle.summary
    sig = np.linalg.norm(res.field.sigma, axis=1) if res.field.sigma is not None else None
    data = {
        "rms_px": s.rms_px,
        "n_images": len(res.W_from_P),
        "n_points": len(res.field),
        "rejected_images": res.rejected_images,
        "datum_rms_mm": res.datum["rms_mm"] if res.datum else None,
        "frame": res.frame,
        "n_coded": res.n_coded,
        "n_plain": res.n_plain,
        "sigma0_px": s.sigma0_px,
        "images": [{"image": name, "rms_px": rms, **{"W_from_P" if res.frame == "W" else "C_from_P": {"R": res.W_from_P[name].R.tolist(), "t": res.W_from_P[name].t.tolist()}}}
                   for name, rms in res.image_rms_px.items()],
        "point_sigma_mm": None if sig is None else {"rms": float(np.sqrt(np.mean(sig**2))), "median": float(np.median(sig)),
                                                    "max": float(np.max(sig))},
        "datum": res.datum,
        "relative_orientation": res.relative_orientation,
        "outliers": res.outliers,
        "camera": res.camera if args.self_calibrate else None,
        "warnings": res.warnings,
        "timing_s": {"detect": t_detect, **res.timing_s},
    }
    lines = [f"survey: {data['n_images']} images, {res.n_coded} coded + {res.n_plain} plain targets, "
             f"image RMS {s.rms_px:.4f} px (sigma0 {s.sigma0_px:.4f} px), {len(res.outliers)} outlier observations"]
    ro = res.relative_orientation
    lines.append(f"  start pair {ro['images'][0]} + {ro['images'][1]}: {ro['method']}, RMS {ro['rms_px']:.2f} px (start camera)")
    for r in res.rejected_images:
        lines.append(f"  rejected {r['image']}: {r['reason']}")
    lines += [f"  {name}: RMS {rms:.4f} px" for name, rms in res.image_rms_px.items()]
    if sig is not None:
        lines.append(f"  point sigma (3D): RMS {data['point_sigma_mm']['rms']:.4f} mm, max {data['point_sigma_mm']['max']:.4f} mm")
    if res.datum:
        lines.append(f"  datum ({res.datum['method']}, scale {res.datum['scale']:.6f}): RMS {res.datum['rms_mm']:.4f} mm over "
                     f"{len(res.datum['residuals'])} common points")
        lines.append(f"    {'id':>6} {'dx':>9} {'dy':>9} {'dz':>9} {'d':>9}")
        lines += [f"    {r['id']:>6} {r['dx']:9.4f} {r['dy']:9.4f} {r['dz']:9.4f} {r['d']:9.4f} mm" for r in res.datum["residuals"]]
    if args.self_calibrate:
        lines.append("  camera: " + ", ".join(f"{k} {res.camera[k]:.6g}" for k in ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")))
    lines += [f"  warning: {w}" for w in res.warnings]
    lines.append(f"  wrote {args.out}" + (f" and {args.camera_out}" if args.camera_out else "") + f" (frame {res.frame})")
    emit(args, data, "\n".join(lines))
    return 0
