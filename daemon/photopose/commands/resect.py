"""`photopose resect IMAGE --camera CAM --field FIELD [--bits N] [--json]`: the camera's pose
W_from_P from one frame (SPEC.md §5), or exit 1 with the reason it was refused."""

from __future__ import annotations

from photopose.errors import MeasurementError


def register(sub) -> None:
    p = sub.add_parser("resect", help="solve the camera's pose W_from_P from one frame (space resection)")
    p.add_argument("image", metavar="IMAGE", help="8- or 16-bit mono PNG or TIFF")
    p.add_argument("--camera", required=True, metavar="CAM", help="camera JSON (SPEC.md §2)")
    p.add_argument("--field", required=True, metavar="FIELD", help="target field in W (id,x,y,z)")
    p.add_argument("--bits", type=int, default=14, choices=range(8, 21, 2), metavar="N", help="bits of the ring code (even, 8..20; default 14)")
    p.add_argument("--max-rms-px", type=float, default=None, metavar="PX", help="quality gate on the image RMS (default 1.0)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def resection_json(r) -> dict:
    """The JSON keys of SPEC.md §5 for an accepted resection."""
    from photopose.io import pose_json

    return {
        **pose_json(r.pose),
        "rms_px": float(r.rms_px),
        "n_points": int(r.n_points),
        "outliers": [int(i) for i in r.outliers],
        "sigma": [float(s) for s in r.sigma],
        "used_ids": [int(i) for i in r.used_ids],
    }


def run(args) -> int:
    import photopose
    from photopose.cli import emit
    from photopose.imageio import read_image
    from photopose.io import read_field

    camera = photopose.read_camera(args.camera)
    field = read_field(args.field)
    image = read_image(args.image)
    options = {} if args.max_rms_px is None else {"max_rms_px": args.max_rms_px}
    det = photopose.detect(image, bits=args.bits)
    r = photopose.resect(det, camera, field, **options)
    if not r.ok:
        raise MeasurementError(f"{args.image}: {r.reason}")
    data = resection_json(r)
    x, y, z, o, p, k = r.pose.opk()
    lines = [
        f"{args.image}: W_from_P from {r.n_points} of {len(det)} detected targets ({r.summary.n_plain_matches} plain), "
        f"image RMS {r.rms_px:.4f} px",
        f"  x, y, z = ({x:.4f}, {y:.4f}, {z:.4f}) mm   omega, phi, kappa = ({o:.6f}, {p:.6f}, {k:.6f}) deg",
        "  sigma   = ({:.4f}, {:.4f}, {:.4f}) mm   ({:.6f}, {:.6f}, {:.6f}) deg".format(*r.sigma),
        "  R = " + "\n      ".join(" ".join(f"{v: .9f}" for v in row) for row in r.pose.R),
    ]
    if r.outliers:
        lines.append(f"  rejected as outliers: {', '.join(map(str, r.outliers))}")
    emit(args, data, "\n".join(lines))
    return 0
