"""`photopose handeye --image IMG --control-points POINTS [--image … --control-points …]
--camera CAM --field FIELD --out HANDEYE [--tool TOOL.csv]`: the camera-to-control-frame
transform M_from_P (the seed's Eq. 11), one image and tracker point file per station, solved
jointly over the stations (docs/handeye.md)."""

from __future__ import annotations

import datetime
import os

import numpy as np

from photopose import handeye as he
from photopose import uncertainty as unc
from photopose.errors import InputError, MeasurementError
from photopose.io import PointSet, pose_json, read_field, read_points, write_json


def register(sub) -> None:
    p = sub.add_parser("handeye", help="calibrate the camera to the end effector's control frame (M_from_P)")
    p.add_argument("--image", action="append", required=True, metavar="IMG", help="a frame at a calibration station (repeat per station)")
    p.add_argument("--control-points", action="append", required=True, metavar="POINTS",
                   help="the tracker's name,x,y,z[,sx,sy,sz] of CP1, CP2, CP3… at that station (repeat, same order as --image)")
    p.add_argument("--camera", required=True, metavar="CAM", help="camera JSON (SPEC.md §2)")
    p.add_argument("--field", required=True, metavar="FIELD", help="target field in W (id,x,y,z)")
    p.add_argument("--out", required=True, metavar="HANDEYE", help="output JSON holding M_from_P")
    p.add_argument("--tool", metavar="TOOL.csv", help="tool definition: name,x,y,z of the points in M (fit by SVD instead of CP1–CP3)")
    p.add_argument("--bits", type=int, default=14, help="code ring sectors (default 14)")
    p.add_argument("--cp-sigma-mm", type=float, metavar="MM",
                   help="1-σ of the tracker points when the file has no sx,sy,sz (default: 15 µm + 6 µm/m of range from W's origin)")
    p.add_argument("--max-station-chi2", type=float, default=he.CHI2_6_999, metavar="X",
                   help=f"flag a station whose χ² against the others exceeds this (default {he.CHI2_6_999}, 99.9%% for 6 dof)")
    p.add_argument("--max-rms-px", type=float, default=0.5, metavar="PX", help="refuse a station whose resection RMS exceeds this")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def _points(path: str, sigma_mm: float | None) -> PointSet:
    points = read_points(path)
    if points.sigma is None and sigma_mm is not None:
        if not sigma_mm > 0:
            raise InputError(None, f"--cp-sigma-mm must be > 0, got {sigma_mm}")
        points.sigma = np.full(points.xyz.shape, float(sigma_mm))
    return points


def run(args) -> int:
    import photopose
    from photopose.cli import emit
    from photopose.imageio import read_image

    if len(args.image) != len(args.control_points):
        raise InputError(None, f"--image and --control-points must come in pairs: got {len(args.image)} image(s) "
                               f"and {len(args.control_points)} point file(s)")
    out_dir = os.path.dirname(os.path.abspath(args.out))
    if not os.path.isdir(out_dir):
        raise InputError(args.out, f"output directory {out_dir} does not exist")
    # Every input is read and checked before any measurement, so bad input fails fast.
    camera = photopose.read_camera(args.camera)
    field = read_field(args.field)
    tool = read_points(args.tool) if args.tool else None
    controls = [he.control_frame(_points(p, args.cp_sigma_mm), p, tool, args.tool) for p in args.control_points]
    images = [read_image(p) for p in args.image]

    stations = []
    for path, image, control in zip(args.image, images, controls):
        res = photopose.resect(photopose.detect(image, bits=args.bits), camera, field)
        if not res.ok:
            raise MeasurementError(f"{path}: resection failed: {res.reason}")
        if not res.rms_px <= args.max_rms_px:
            raise MeasurementError(f"{path}: resection RMS {res.rms_px:.3f} px > {args.max_rms_px} px")
        stations.append(he.station_from_resection(os.path.basename(path), res, control))
    result = he.solve(stations, args.max_station_chi2)
    datum_rms, cp_rows = he.control_point_residuals(result, stations)
    per_station = []
    for s, r in zip(stations, result.stations):
        per_station.append({**r.to_json(), "image": s.name, "rms_px": s.rms_px, "n_points": s.n_points,
                            "control_method": s.control.method, "control_fit_rms_mm": s.control.fit_rms_mm,
                            "M_from_P": pose_json(s.M_from_P),
                            "sigma": unc.sigma_from_opk_cov(unc.opk_from_tangent_cov(s.M_from_P, s.covariance)).tolist()})
    data = {**pose_json(result.M_from_P), "datum_rms_mm": datum_rms, "sigma": result.sigma.tolist(),
            "n_stations": len(stations), "n_used": sum(r.used for r in result.stations), "flagged": result.flagged,
            "spread_mm": result.spread_mm, "spread_deg": result.spread_deg, "stations": per_station,
            "control_point_residuals": cp_rows}
    if not result.ok:
        raise MeasurementError(result.reason + "; " + ", ".join(
            f"{r.name}: {np.linalg.norm(r.d_mm):.4f} mm {np.linalg.norm(r.r_deg):.5f} deg" for r in result.stations))
    write_json(args.out, {
        "frame": "M_from_P", **pose_json(result.M_from_P),
        "covariance": result.covariance_opk.tolist(),
        "covariance_units": "x, y, z, omega, phi, kappa of M_from_P; mm and rad",
        "sigma": result.sigma.tolist(), "datum_rms_mm": datum_rms,
        "spread_mm": result.spread_mm, "spread_deg": result.spread_deg,
        "stations": [{"image": os.path.abspath(i), "control_points": os.path.abspath(c), "used": r.used, "flagged": r.flagged}
                     for i, c, r in zip(args.image, args.control_points, result.stations)],
        "camera": os.path.abspath(args.camera), "field": os.path.abspath(args.field),
        "tool": os.path.abspath(args.tool) if args.tool else None, "control_method": controls[0].method,
        "created_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "photopose_version": photopose.__version__,
    })
    x, y, z, o, p, k = result.M_from_P.opk()
    sx = result.sigma
    lines = [f"{args.out}: M_from_P from {data['n_used']} of {len(stations)} station(s) ({controls[0].method} control frame)",
             f"  t = ({x:.4f}, {y:.4f}, {z:.4f}) mm   omega, phi, kappa = ({o:.6f}, {p:.6f}, {k:.6f}) deg",
             f"  sigma = ({sx[0]:.4f}, {sx[1]:.4f}, {sx[2]:.4f}) mm  ({sx[3]:.5f}, {sx[4]:.5f}, {sx[5]:.5f}) deg",
             f"  control points vs. solution: RMS {datum_rms:.4f} mm",
             f"  {'station':<24} {'rms px':>7} {'pts':>4} {'d mm':>8} {'angle deg':>10} {'chi2':>7}"]
    for s in per_station:
        chi2 = "-" if s["chi2"] is None else f"{s['chi2']:.1f}"
        lines.append(f"  {s['image']:<24} {s['rms_px']:7.3f} {s['n_points']:4d} {s['distance_mm']:8.4f} {s['angle_deg']:10.5f} {chi2:>7}"
                     + ("  FLAGGED, not used" if s["flagged"] else ""))
    if len(stations) > 1:
        lines.append(f"  spread between stations: {result.spread_mm:.4f} mm, {result.spread_deg:.5f} deg (RMS)")
    emit(args, data, "\n".join(lines))
    return 0
