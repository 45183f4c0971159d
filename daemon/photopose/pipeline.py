"""Online measurement: one frame → the end effector's pose in W, and the correction the robot
must apply to reach a commanded pose (issue 5, items 3–4). See docs/handeye.md."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field as dc_field
from typing import Any

import numpy as np

from photopose import uncertainty as unc

# PLC error codes (issue 7 register map).
ERROR_NONE = 0
ERROR_TOO_FEW_TARGETS = 1
ERROR_QUALITY_GATE = 2

# Gate defaults: a frame passing them gives a pose the daemon may publish.
GATE_DEFAULTS = {
    "min_targets": 6,  # detected targets whose id is in the field
    "max_rms_px": 0.5,  # image RMS of the resection
    "max_sigma_mm": None,  # largest of σx, σy, σz of W_from_M (None: no gate)
    "max_sigma_deg": None,  # largest of σω, σφ, σκ of W_from_M
}


@dataclass
class EndPose:
    """The result of measure_end_pose. When not ok, `reason` says why, `error_code` is the
    PLC's code and the poses are None: a refused pose is never a number."""

    ok: bool
    reason: str
    error_code: int
    W_from_M: Any = None  # Pose
    W_from_P: Any = None  # Pose
    sigma: np.ndarray | None = None  # 6: mm, mm, mm, deg, deg, deg (of W_from_M)
    covariance: np.ndarray | None = None  # 6×6 in (x, y, z, ω, φ, κ) of W_from_M, angles in rad
    rms_px: float = math.nan
    n_points: int = 0
    detections: Any = None
    resection: Any = None
    timing_ms: dict = dc_field(default_factory=dict)

    def to_json(self) -> dict:
        """The keys of `photopose pose --json` (SPEC.md §5)."""
        from photopose.io import pose_json

        if not self.ok:
            return {"ok": False, "reason": self.reason, "error_code": self.error_code, "n_points": self.n_points,
                    "rms_px": None if math.isnan(self.rms_px) else self.rms_px}
        return {**pose_json(self.W_from_M), "rms_px": self.rms_px, "n_points": self.n_points,
                "sigma": self.sigma.tolist(), "W_from_P": pose_json(self.W_from_P), "timing_ms": self.timing_ms}


def end_pose_covariance(W_from_P, cov_W_from_P_opk: np.ndarray, M_from_P, cov_M_from_P_opk: np.ndarray | None = None):
    """Covariance (x, y, z, ω, φ, κ; rad) of W_from_M = W_from_P ∘ P_from_M (the seed's
    Eq. 12–13) from the resection's covariance of W_from_P, to first order. With
    `cov_M_from_P_opk` the hand-eye transform's own uncertainty is added."""
    P_from_M = M_from_P.inverse()
    W_from_M = W_from_P @ P_from_M
    J1, J2 = unc.compose_jacobians(W_from_P, P_from_M)
    cov = J1 @ unc.tangent_from_opk_cov(W_from_P, cov_W_from_P_opk) @ J1.T
    if cov_M_from_P_opk is not None:
        Jinv = J2 @ unc.inverse_jacobian(M_from_P)
        cov = cov + Jinv @ unc.tangent_from_opk_cov(M_from_P, cov_M_from_P_opk) @ Jinv.T
    return W_from_M, unc.opk_from_tangent_cov(W_from_M, cov)


def _split_options(options: dict) -> tuple[dict, dict, dict]:
    gate = dict(GATE_DEFAULTS)
    detect_opts = dict(options.pop("detect", None) or {})
    resect_opts = dict(options.pop("resect", None) or {})
    unknown = [k for k in options if k not in GATE_DEFAULTS]
    if unknown:
        raise ValueError(f"unknown option(s) {', '.join(sorted(unknown))}; known: {', '.join(GATE_DEFAULTS)}, detect, resect")
    gate.update(options)
    return gate, detect_opts, resect_opts


def measure_end_pose(image, camera, field, M_from_P, *, bits: int = 14, prior=None, **options) -> EndPose:
    """Detects the targets in `image`, resects the camera (W_from_P) against `field` and
    returns W_from_M = W_from_P ∘ P_from_M with σ propagated from the resection.

    Options: the gates of GATE_DEFAULTS, `detect={...}` and `resect={...}` passed on to
    photopose.detect and photopose.resect, and `M_from_P_covariance` (6×6, (x, y, z, ω, φ, κ)
    in mm and rad) to include the hand-eye transform's uncertainty in σ. `prior` (W_from_P)
    goes to the resection. Unknown options raise ValueError."""
    import photopose

    options = dict(options)
    cov_hand_eye = options.pop("M_from_P_covariance", None)
    gate, detect_opts, resect_opts = _split_options(options)
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    dets = photopose.detect(image, bits=bits, **detect_opts)
    t1 = time.perf_counter()
    timing["detect"] = 1e3 * (t1 - t0)

    known = np.isin(np.asarray(dets.ids), np.asarray(field.ids)) & (np.asarray(dets.ids) >= 0)
    n_known = int(known.sum())
    if n_known < gate["min_targets"]:
        timing["total"] = timing["detect"]
        return EndPose(False, f"too few targets: {n_known} of the field's targets found, need {gate['min_targets']}",
                       ERROR_TOO_FEW_TARGETS, n_points=n_known, detections=dets, timing_ms=timing)

    res = photopose.resect(dets, camera, field, prior=prior, **resect_opts)
    t2 = time.perf_counter()
    timing["resect"] = 1e3 * (t2 - t1)
    common = dict(rms_px=float(res.rms_px), n_points=int(res.n_points), detections=dets, resection=res, timing_ms=timing)
    if not res.ok:
        timing["total"] = 1e3 * (t2 - t0)
        code = ERROR_TOO_FEW_TARGETS if "few" in res.reason.lower() else ERROR_QUALITY_GATE
        return EndPose(False, f"resection failed: {res.reason}", code, **common)

    W_from_M, cov = end_pose_covariance(res.pose, np.asarray(res.covariance), M_from_P, cov_hand_eye)
    sigma = unc.sigma_from_opk_cov(cov)
    timing["total"] = 1e3 * (time.perf_counter() - t0)
    failed = []
    if res.n_points < gate["min_targets"]:
        failed.append(f"{res.n_points} points used < {gate['min_targets']}")
    if gate["max_rms_px"] is not None and not res.rms_px <= gate["max_rms_px"]:
        failed.append(f"image RMS {res.rms_px:.3f} px > {gate['max_rms_px']} px")
    if gate["max_sigma_mm"] is not None and not sigma[:3].max() <= gate["max_sigma_mm"]:
        failed.append(f"position sigma {sigma[:3].max():.4f} mm > {gate['max_sigma_mm']} mm")
    if gate["max_sigma_deg"] is not None and not sigma[3:].max() <= gate["max_sigma_deg"]:
        failed.append(f"attitude sigma {sigma[3:].max():.5f} deg > {gate['max_sigma_deg']} deg")
    if failed:
        code = ERROR_TOO_FEW_TARGETS if res.n_points < gate["min_targets"] else ERROR_QUALITY_GATE
        return EndPose(False, "quality gate: " + "; ".join(failed), code, **common)
    return EndPose(True, "", ERROR_NONE, W_from_M, res.pose, sigma, cov, **common)


@dataclass
class Correction:
    """What the robot must apply to move from the measured to the commanded end pose.

    `d_mm` = t_cmd − t_meas, in W: translate the control point (M's origin) by it.
    `r_deg` = the rotation vector of R_cmd · R_measᵀ, in W, in degrees: rotate the end
    effector about its control point by |r| around the W axis r/|r|. Applying both to the
    measured pose gives the commanded one exactly:
        R_cmd = Exp(r) · R_meas,   t_cmd = t_meas + d.
    For small angles r ≈ (rx, ry, rz) are rotations about W's x, y, z axes, in any order."""

    d_mm: np.ndarray
    r_deg: np.ndarray
    distance_mm: float
    angle_deg: float
    in_tolerance: bool
    tol_mm: float
    tol_deg: float

    @property
    def vector(self) -> np.ndarray:
        """(dx, dy, dz, rx, ry, rz) in mm and degrees, as the PLC receives it."""
        return np.concatenate([self.d_mm, self.r_deg])

    def to_json(self) -> dict:
        return {"d_mm": self.d_mm.tolist(), "r_deg": self.r_deg.tolist(), "distance_mm": self.distance_mm,
                "angle_deg": self.angle_deg, "in_tolerance": self.in_tolerance, "tol_mm": self.tol_mm, "tol_deg": self.tol_deg}


def correction(measured_W_from_M, commanded_W_from_M, tol_mm: float, tol_deg: float) -> Correction:
    """The correction from the measured to the commanded end pose (see Correction) and
    whether the measured pose is within tolerance: |d| ≤ tol_mm and |r| ≤ tol_deg."""
    for name, tol in (("tol_mm", tol_mm), ("tol_deg", tol_deg)):
        if not (math.isfinite(tol) and tol >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {tol!r}")
    d = np.asarray(commanded_W_from_M.t - measured_W_from_M.t, dtype=float)
    r = np.degrees(unc.log_so3(commanded_W_from_M.R @ measured_W_from_M.R.T))
    dist, angle = float(np.linalg.norm(d)), float(np.linalg.norm(r))
    return Correction(d, r, dist, angle, bool(dist <= tol_mm and angle <= tol_deg), float(tol_mm), float(tol_deg))
