"""`[camera] driver = "mock"` from the config alone: a simulated robot cell with no hardware.

The camera renders the calibration's target field (the field file) with the calibration's
camera model, from where the commanded end pose puts it:

    W_from_P = W_from_M(commanded) ∘ M_from_M'(robot error) ∘ M_from_P(hand-eye file)

The robot error is a fixed `robot_offset` (x, y, z mm, ω, φ, κ deg, in M) plus, per frame,
Gaussian noise of `robot_noise_mm` / `robot_noise_deg` (1-σ per axis), seeded by `seed`.
The field file holds only ids and centres: a target whose id is a valid code is rendered as
a coded target (dot radius `coded_radius_mm`), any other as a plain dot (`plain_radius_mm`);
every target faces the camera along the field's best-fit plane normal. The hand-eye
transform used to place the camera is the calibrated one, so the simulation has no hand-eye
error: answers differ from the commanded pose by the robot error and the measurement only.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from photopose import Pose
from photopose.drivers.camera import CameraError, Frame, FrameSource, MockSource, _check_type, _non_negative, _positive


def _six_numbers(kind: str, name: str, value: Any) -> list[float]:
    if not isinstance(value, (list, tuple)) or len(value) != 6:
        raise ValueError(f"{kind} source: setting '{name}' must be 6 numbers (x, y, z mm, ω, φ, κ deg), got {value!r}")
    return [_check_type(kind, f"{name}[{i}]", v, float) for i, v in enumerate(value)]


class SimulatedCamera(FrameSource):
    kind = "mock"
    SETTINGS = {
        "robot_offset": (_six_numbers, [0.0] * 6),
        "robot_noise_mm": (_non_negative, 0.0),
        "robot_noise_deg": (_non_negative, 0.0),
        "seed": (int, 0),
        "coded_radius_mm": (_positive, 4.0),
        "plain_radius_mm": (_positive, 2.5),
    }

    def __init__(self, calibration=None, **settings: Any):
        """`calibration` (photopose.daemon.config.Calibration) may be None to check settings only."""
        super().__init__(**settings)
        self.cal = calibration
        self.offset = Pose.from_opk(*self.settings["robot_offset"])
        self._rng = np.random.default_rng(self.settings["seed"])
        self._W_from_M: Pose | None = None
        self._mock: MockSource | None = None
        self._scenes: tuple | None = None

    def _build(self) -> None:
        from photopose_mocks.scenes import Scene, valid_codes

        field, bits = self.cal.field, self.cal.bits
        xyz = np.asarray(field.xyz, dtype=float)
        if len(xyz) < 3:
            raise CameraError(f"mock camera: the field has {len(xyz)} targets, too few to render")
        centroid = xyz.mean(0)
        normal = np.linalg.svd(xyz - centroid)[2][2]
        u = np.cross(normal, [1.0, 0, 0] if abs(normal[0]) < 0.9 else [0, 1.0, 0])
        coded = np.isin(field.ids, valid_codes(bits))
        radius = np.where(coded, self.settings["coded_radius_mm"], self.settings["plain_radius_mm"])
        n = len(xyz)
        scene = Scene(field.ids, coded, xyz, np.tile(normal, (n, 1)), np.tile(u, (n, 1)), radius, np.ones(n), bits)
        flipped = dataclasses.replace(scene, normals=-scene.normals)
        self._scenes = (centroid, normal, scene, flipped)
        self._mock = MockSource(camera=self.cal.camera.to_dict(), scene=scene, seed=self.settings["seed"])

    def set_commanded(self, commanded) -> None:
        """The PLC's commanded end pose (x, y, z, ω, φ, κ); non-finite values keep the last one."""
        if commanded is not None and np.isfinite(commanded).all():
            self._W_from_M = Pose.from_opk(*commanded)

    def open(self) -> None:
        if self.cal is None:
            raise CameraError("mock camera: no calibration to render")
        if self._mock is None:
            self._build()
        self._mock.open()

    def close(self) -> None:
        if self._mock is not None:
            self._mock.close()

    def grab(self, timeout_s: float = 1.0) -> Frame:
        if self._mock is None:
            raise CameraError("mock camera is not open")
        if self._W_from_M is None:
            return Frame(None, 0, time.time_ns(), "aborted", {"reason": "mock camera: no commanded pose yet to render from"})
        s = self.settings
        noise = Pose.from_opk(*self._rng.normal(0, s["robot_noise_mm"], 3), *self._rng.normal(0, s["robot_noise_deg"], 3))
        W_from_M = self._W_from_M @ self.offset @ noise
        W_from_P = W_from_M @ self.cal.M_from_P
        centroid, normal, scene, flipped = self._scenes
        self._mock.settings["scene"] = scene if (W_from_P.t - centroid) @ normal > 0 else flipped
        self._mock.set_pose(W_from_P)
        frame = self._mock.grab(timeout_s)
        frame.info.update(W_from_M=W_from_M, W_from_P=W_from_P)
        return frame

    def stats(self) -> dict:
        return self._mock.stats() if self._mock is not None else {"delivered": 0, "timeouts": 0, "failures": 0}
