"""One measurement as the daemon answers it: end pose and quality gate
(photopose.pipeline.measure_end_pose), the correction against the commanded pose and its
tolerance check (photopose.pipeline.correction), as register values."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from photopose import Pose
from photopose.daemon.registers import ErrorCode, Values


@dataclass
class Gate:
    min_points: int = 6
    max_rms_px: float = 0.5
    max_sigma_mm: float = 0.1
    max_sigma_deg: float = 0.01
    position_tol_mm: float = 0.5
    angle_tol_deg: float = 0.05

    @classmethod
    def from_config(cls, config) -> "Gate":
        q, t = config.quality, config.tolerance
        return cls(q["min_points"], q["max_rms_px"], q["max_sigma_mm"], q["max_sigma_deg"], t["position_mm"], t["angle_deg"])


@dataclass
class Outcome:
    """The answer to one request. `values` are what the PLC gets; NaN unless ok."""

    ok: bool
    error: ErrorCode = ErrorCode.NONE
    reason: str = ""
    values: Values = field(default_factory=Values)
    out_of_tolerance: bool = False
    W_from_P: Pose | None = None
    W_from_M: Pose | None = None
    detections: Any = None
    timing_ms: dict = field(default_factory=dict)

    @classmethod
    def failed(cls, error: ErrorCode, reason: str, **kw) -> "Outcome":
        return cls(False, ErrorCode(error), reason, **kw)


class Measurer:
    """Frame → Outcome with the calibration of the cell. Runs in a worker thread; the core
    releases the GIL, so the event loop keeps polling and beating meanwhile."""

    def __init__(self, calibration, gate: Gate):
        self.cal = calibration
        self.gate = gate

    def measure(self, image: np.ndarray, commanded: np.ndarray | None, prior: Pose | None) -> Outcome:
        from photopose import pipeline

        cam = self.cal.camera
        if image.ndim != 2 or image.shape != (cam.height, cam.width):
            size = "x".join(map(str, image.shape[::-1]))
            return Outcome.failed(ErrorCode.CONFIGURATION, f"frame is {size} px but the camera file says {cam.width}x{cam.height}")
        g = self.gate
        gates = dict(min_targets=g.min_points, max_rms_px=g.max_rms_px, max_sigma_mm=g.max_sigma_mm, max_sigma_deg=g.max_sigma_deg)
        t0 = time.perf_counter()
        end = pipeline.measure_end_pose(image, cam, self.cal.field, self.cal.M_from_P, bits=self.cal.bits, prior=prior, **gates)
        if not end.ok and prior is not None and end.error_code != ErrorCode.TOO_FEW_TARGETS:
            # A prior from another place can mislead the solution: try once without it.
            end = pipeline.measure_end_pose(image, cam, self.cal.field, self.cal.M_from_P, bits=self.cal.bits, prior=None, **gates)
        timing = dict(end.timing_ms)
        timing["measure"] = (time.perf_counter() - t0) * 1e3
        common = dict(detections=end.detections, timing_ms=timing)
        if not end.ok:
            return Outcome.failed(ErrorCode(end.error_code), end.reason, **common)
        pose6 = end.W_from_M.opk()
        if not np.isfinite(pose6).all():
            return Outcome.failed(ErrorCode.QUALITY_GATE, "pose is not finite", **common)
        correction, out_of_tol = self._correction(end.W_from_M, commanded)
        values = Values(pose6, correction, float(end.rms_px), int(end.n_points), np.asarray(end.sigma[:3], dtype=float))
        return Outcome(True, ErrorCode.NONE, "", values, out_of_tol, end.W_from_P, end.W_from_M, **common)

    def _correction(self, W_from_M: Pose, commanded: np.ndarray | None) -> tuple[np.ndarray, bool]:
        """NaN and within tolerance when the PLC sent no (finite) commanded pose."""
        from photopose import pipeline

        if commanded is None or not np.isfinite(commanded).all():
            return np.full(6, np.nan), False
        result = pipeline.correction(W_from_M, Pose.from_opk(*commanded), self.gate.position_tol_mm, self.gate.angle_tol_deg)
        return np.asarray(result.vector, dtype=float), not result.in_tolerance
