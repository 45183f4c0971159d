"""`photopose pose IMAGE --camera CAM --field FIELD --handeye HANDEYE [--bits N]`: the end
effector's pose W_from_M from one frame (the seed's Eq. 12–13), or exit 1 with the reason."""

from __future__ import annotations

import numpy as np

from photopose.errors import InputError, MeasurementError
from photopose.io import read_field, read_json, read_pose_json


def register(sub) -> None:
    p = sub.add_parser("pose", help="measure the end effector's pose W_from_M from one frame")
    p.add_argument("image", metavar="IMAGE", help="8/16-bit PNG or TIFF frame")
    p.add_argument("--camera", required=True, metavar="CAM", help="camera JSON (SPEC.md §2)")
    p.add_argument("--field", required=True, metavar="FIELD", help="target field in W (id,x,y,z)")
    p.add_argument("--handeye", required=True, metavar="HANDEYE", help="JSON holding M_from_P (photopose handeye)")
    p.add_argument("--bits", type=int, default=14, help="code ring sectors (default 14)")
    p.add_argument("--max-rms-px", type=float, default=0.5, metavar="PX", help="quality gate on the image RMS (default 0.5)")
    p.add_argument("--min-targets", type=int, default=6, metavar="N", help="refuse with fewer known targets (default 6)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def _hand_eye_covariance(path: str):
    cov = read_json(path).get("covariance")
    if cov is None:
        return None
    cov = np.asarray(cov, dtype=float)
    if cov.shape != (6, 6) or not np.isfinite(cov).all():
        raise InputError(path, f"covariance must be a finite 6x6 matrix, got shape {cov.shape}", field="covariance")
    return cov


def run(args) -> int:
    import photopose
    from photopose.cli import emit
    from photopose.imageio import read_image
    from photopose.pipeline import measure_end_pose
    from photopose.uncertainty import sigma_from_opk_cov

    camera = photopose.read_camera(args.camera)
    field = read_field(args.field)
    M_from_P = read_pose_json(args.handeye)
    cov_he = _hand_eye_covariance(args.handeye)
    image = read_image(args.image)
    r = measure_end_pose(image, camera, field, M_from_P, bits=args.bits, max_rms_px=args.max_rms_px, min_targets=args.min_targets)
    if not r.ok:  # with --json the PLC's error code is part of the answer, not only of the message
        raise MeasurementError(f"{args.image}: {r.reason} (error code {r.error_code})", json=r.to_json())
    data = r.to_json()
    lines = [f"{args.image}: W_from_M from {r.n_points} points, image RMS {r.rms_px:.3f} px",
             "  x, y, z = ({:.4f}, {:.4f}, {:.4f}) mm   omega, phi, kappa = ({:.6f}, {:.6f}, {:.6f}) deg".format(*r.W_from_M.opk()),
             "  sigma   = ({:.4f}, {:.4f}, {:.4f}) mm   ({:.6f}, {:.6f}, {:.6f}) deg   (from the resection)".format(*r.sigma)]
    if cov_he is not None:
        from photopose.pipeline import end_pose_covariance

        _, cov = end_pose_covariance(r.W_from_P, np.asarray(r.resection.covariance), M_from_P, cov_he)
        data["sigma_with_handeye"] = sigma_from_opk_cov(cov).tolist()
        lines.append("  sigma   = ({:.4f}, {:.4f}, {:.4f}) mm   ({:.6f}, {:.6f}, {:.6f}) deg   (with the hand-eye calibration)".format(
            *data["sigma_with_handeye"]))
    emit(args, data, "\n".join(lines))
    return 0
