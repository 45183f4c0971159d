"""`photopose detect IMAGE [--bits N] [--field FIELD] [--json] [--overlay OUT.png]`: the targets of
one frame (SPEC.md §5), optionally drawn over the frame for a person to check. With a field file
only its codes are read (docs/detection.md, "Codes of a known field")."""

from __future__ import annotations

import math

import numpy as np

from photopose.errors import InputError


def register(sub) -> None:
    p = sub.add_parser("detect", help="find the targets (centres, ellipses, ring codes) in an image")
    p.add_argument("image", metavar="IMAGE", help="8- or 16-bit mono PNG or TIFF")
    p.add_argument("--bits", type=int, default=14, choices=range(8, 21, 2), metavar="N", help="bits of the ring code (even, 8..20; default 14)")
    p.add_argument("--field", metavar="FIELD", help="target field CSV: read only its codes, and complete hidden bits to them")
    p.add_argument("--overlay", metavar="OUT.png", help="write the frame with centres, ellipses and IDs drawn")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def targets_json(det) -> list[dict]:
    """The `targets` list of SPEC.md §5."""
    return [
        {
            "id": None if i < 0 else int(i),
            "x": float(xy[0]),
            "y": float(xy[1]),
            "a": float(ab[0]),
            "b": float(ab[1]),
            "angle_deg": float(ang),
            "area": float(area),
            "peak": float(peak),
        }
        for i, xy, ab, ang, area, peak in zip(det.ids, det.xy, det.axes, det.angle_deg, det.area, det.peak)
    ]


def overlay(image: np.ndarray, det) -> np.ndarray:
    """An 8-bit BGR copy of the frame: coded targets green with their ID, plain dots yellow,
    unread rings red; each with its ellipse (3x for a ring, its outer edge) and a centre cross."""
    import cv2

    gray = image if image.dtype == np.uint8 else (image >> 8).astype(np.uint8)
    out = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    shift = 4  # sub-pixel drawing: coordinates in 1/16 px
    s = 1 << shift
    for i, (x, y), (a, b), ang, coded in zip(det.ids, det.xy, det.axes, det.angle_deg, det.coded):
        colour = (0, 255, 0) if i >= 0 else ((0, 0, 255) if coded else (0, 255, 255))
        centre = (int(round(x * s)), int(round(y * s)))
        for k in (1, 3) if coded else (1,):
            cv2.ellipse(out, centre, (int(round(k * a * s)), int(round(k * b * s))), float(ang), 0, 360, colour, 1, cv2.LINE_AA, shift)
        d = int(round(max(3.0, 0.5 * b) * s))
        cv2.line(out, (centre[0] - d, centre[1]), (centre[0] + d, centre[1]), colour, 1, cv2.LINE_AA, shift)
        cv2.line(out, (centre[0], centre[1] - d), (centre[0], centre[1] + d), colour, 1, cv2.LINE_AA, shift)
        if i >= 0:
            r = 3.2 * a if coded else 1.5 * a
            pos = (int(x + r * math.cos(math.radians(-45)) + 2), int(y - r * math.sin(math.radians(45))))
            cv2.putText(out, str(int(i)), pos, cv2.FONT_HERSHEY_SIMPLEX, 0.6, colour, 1, cv2.LINE_AA)
    return out


def field_codes(path: str, bits: int) -> list[int]:
    """The codes of a field file; InputError if it has none."""
    from photopose.io import read_field

    codes = read_field(path).codes(bits)
    if not codes:
        raise InputError(path, f"no id is a valid {bits}-bit code: --field needs the coded targets", field="id")
    return codes


def _finite(v: float) -> float | None:
    return v if math.isfinite(v) else None


def ground_warnings(summary, field_given: bool) -> list[str]:
    """What the frame's exposure keeps the detector from seeing: on a black or dim ground a dark
    occluder is no darker than the targets' own dark (docs/detection.md, "On a black or dim
    ground")."""
    level, sigma = summary.occluder_level_dn, summary.noise_sigma
    if not (math.isfinite(level) and level < sigma):
        return []
    ground = summary.sticker_ground_dn if math.isfinite(summary.sticker_ground_dn) else summary.background_median  # as occluder_level_dn
    return [f"targets' ground {ground:.1f} DN: an occluder over a ring is seen only where darker than "
            f"{level:.1f} DN, which is not clear of black (noise {sigma:.2f} DN), so a ring that a dark occluder partly "
            f"hides may be read as another valid code; raise the camera's black level (to about 0.03 of full scale)"
            + ("" if field_given else " or give --field")]


def run(args) -> int:
    from photopose import detect
    from photopose.cli import emit
    from photopose.imageio import read_image, write_image

    known = field_codes(args.field, args.bits) if args.field else None
    image = read_image(args.image)
    try:
        det = detect(image, bits=args.bits, known_codes=known)
    except ValueError as e:
        raise InputError(args.image, str(e)) from None
    if args.overlay:
        write_image(args.overlay, overlay(image, det))
    targets = targets_json(det)
    s = det.summary
    warnings = ground_warnings(s, bool(args.field))
    data = {"image": args.image, "bits": args.bits, "targets": targets, "n_targets": len(targets), "n_coded": s.coded,
            "background_dn": s.background_median, "noise_dn": s.noise_sigma, "sticker_ground_dn": _finite(s.sticker_ground_dn),
            "occluder_level_dn": _finite(s.occluder_level_dn), "warnings": warnings}
    if args.field:
        data |= {"field": args.field, "n_unlisted": s.codes_unlisted}
    unlisted = f", {s.codes_unlisted} rings read as codes not in {args.field}" if args.field else ""
    lines = [
        f"{args.image}: {len(targets)} targets, {s.coded} coded (N={args.bits}){unlisted}; "
        f"background {s.background_median:.1f} DN, noise {s.noise_sigma:.2f} DN"
        + (f", stickers {s.sticker_ground_dn:.1f} DN" if math.isfinite(s.sticker_ground_dn) else ""),
        f"  {'id':>6} {'x':>10} {'y':>10} {'a':>7} {'b':>7} {'angle':>7} {'area':>7} {'peak':>7}",
    ]
    lines += [
        f"  {'-' if t['id'] is None else t['id']:>6} {t['x']:10.3f} {t['y']:10.3f} {t['a']:7.2f} {t['b']:7.2f} "
        f"{t['angle_deg']:7.1f} {t['area']:7.0f} {t['peak']:7.0f}"
        for t in targets
    ]
    lines += [f"  warning: {w}" for w in warnings]
    if args.overlay:
        lines.append(f"  overlay written to {args.overlay}")
    emit(args, data, "\n".join(lines))
    return 0
