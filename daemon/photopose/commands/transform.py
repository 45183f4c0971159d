"""`photopose transform --from A.csv --to B.csv [--scale]`: the datum transform B_from_A
between two `name,x,y,z` files matched by name, with per-point residuals."""

from __future__ import annotations

import numpy as np

from photopose import datum_transform
from photopose.errors import InputError
from photopose.io import pose_json, read_points


def register(sub) -> None:
    p = sub.add_parser("transform", help="datum transform between two point files matched by name")
    p.add_argument("--from", dest="src", required=True, metavar="A.csv", help="points in the source frame")
    p.add_argument("--to", dest="dst", required=True, metavar="B.csv", help="the same points in the target frame")
    p.add_argument("--scale", action="store_true", help="also estimate a scale (7 parameters)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args) -> int:
    from photopose.cli import emit

    src, dst = read_points(args.src), read_points(args.dst)
    dst_index = dst.index()
    common = [n for n in src.names if n in dst_index]
    if len(common) < 3:
        raise InputError(args.dst, f"only {len(common)} point name(s) in common with {args.src}, need at least 3")
    src_index = src.index()
    a = np.array([src.xyz[src_index[n]] for n in common])
    b = np.array([dst.xyz[dst_index[n]] for n in common])
    try:
        result = datum_transform(a, b, scale=args.scale)
    except ValueError as e:
        raise InputError(args.src, str(e)) from None
    d = np.linalg.norm(result.residuals, axis=1)
    data = {
        **pose_json(result.pose),
        "scale": result.scale,
        "rms_mm": result.rms,
        "max_mm": result.max,
        "n_points": len(common),
        "residuals": [
            {"name": n, "dx": float(r[0]), "dy": float(r[1]), "dz": float(r[2]), "d": float(di)}
            for n, r, di in zip(common, result.residuals, d)
        ],
        "unmatched": sorted(set(src.names) ^ set(dst.names)),
    }
    x, y, z, o, p, k = result.pose.opk()
    lines = [
        f"{args.dst} <- {args.src}: {len(common)} common points" + (f", scale {result.scale:.9f}" if args.scale else ""),
        f"  t = ({x:.4f}, {y:.4f}, {z:.4f}) mm   omega, phi, kappa = ({o:.6f}, {p:.6f}, {k:.6f}) deg",
        "  R = " + "\n      ".join(" ".join(f"{v: .9f}" for v in row) for row in result.pose.R),
        f"  {'name':<12} {'dx':>9} {'dy':>9} {'dz':>9} {'d':>9}  (mm)",
    ]
    lines += [f"  {n:<12} {r[0]:9.4f} {r[1]:9.4f} {r[2]:9.4f} {di:9.4f}" for n, r, di in zip(common, result.residuals, d)]
    lines.append(f"  RMS {result.rms:.4f} mm, max {result.max:.4f} mm")
    if data["unmatched"]:
        lines.append(f"  not in both files (ignored): {', '.join(data['unmatched'])}")
    emit(args, data, "\n".join(lines))
    return 0
