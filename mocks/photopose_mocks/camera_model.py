"""Camera models of SPEC.md §2 in numpy, independent of the project's C++ camera model.

Both models map points in the camera frame P (OpenCV's: x right, y down, z forward) to
pixels (x right, y down, centre of the top-left pixel at (0, 0)) with `project`, and pixels
back to rays with `rays`, so the renderer can use the exact inverse map per sub-pixel.

"opencv": OpenCV's equations on normalised coordinates x = X/Z, y = Y/Z.

"australis" (the photogrammetric Brown model, image coordinates in mm), as implemented here:
    image plane (mm):  xi = (u − (width − 1)/2) · pixel_size_mm,
                       yi = −(v − (height − 1)/2) · pixel_size_mm   (y up)
    x̄ = xi − xp, ȳ = yi − yp, r² = x̄² + ȳ²
    Δx = x̄(K1 r² + K2 r⁴ + K3 r⁶) + P1 (r² + 2x̄²) + 2 P2 x̄ ȳ + B1 x̄ + B2 ȳ
    Δy = ȳ(K1 r² + K2 r⁴ + K3 r⁶) + P2 (r² + 2ȳ²) + 2 P1 x̄ ȳ
    collinearity:  x̄ + Δx = c · X/Z,  ȳ + Δy = −c · Y/Z
i.e. Δ is the correction added to the *measured* (distorted) coordinates, computed from them,
as in Australis; the photogrammetric camera frame is (X, −Y, −Z) of P. `rays` is therefore
direct and `project` solves the equation above by Newton's method.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_OPENCV_KEYS = ("width", "height", "fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
_AUSTRALIS_KEYS = ("width", "height", "c", "xp", "yp", "K1", "K2", "K3", "P1", "P2", "B1", "B2", "pixel_size_mm")


def _numbers(d: dict, keys: tuple[str, ...], model: str) -> dict[str, float]:
    missing = [k for k in keys if k not in d]
    if missing:
        raise ValueError(f"{model} camera: missing key(s) {', '.join(missing)}")
    unknown = sorted(set(d) - set(keys) - {"model"})
    if unknown:
        raise ValueError(f"{model} camera: unknown key(s) {', '.join(unknown)}")
    out = {}
    for k in keys:
        v = d[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{model} camera: {k} must be a finite number, got {v!r}")
        out[k] = float(v)
    for k in ("width", "height"):
        if out[k] < 1 or out[k] != int(out[k]):
            raise ValueError(f"{model} camera: {k} must be a positive integer, got {d[k]!r}")
    return out


@dataclass(frozen=True)
class CameraModel:
    model: str
    width: int
    height: int
    p: dict

    @staticmethod
    def from_dict(d: dict) -> "CameraModel":
        if not isinstance(d, dict):
            raise ValueError(f"camera must be a dict (SPEC camera JSON), got {type(d).__name__}")
        model = d.get("model")
        if model == "opencv":
            p = _numbers(d, _OPENCV_KEYS, model)
            if p["fx"] <= 0 or p["fy"] <= 0:
                raise ValueError("opencv camera: fx and fy must be > 0")
        elif model == "australis":
            p = _numbers(d, _AUSTRALIS_KEYS, model)
            if p["c"] <= 0 or p["pixel_size_mm"] <= 0:
                raise ValueError("australis camera: c and pixel_size_mm must be > 0")
        else:
            raise ValueError(f"camera: unknown model {model!r} (expected 'opencv' or 'australis')")
        return CameraModel(model, int(p["width"]), int(p["height"]), p)

    @property
    def focal_px(self) -> float:
        """Nominal focal length in pixels (for sizes and scales, not for projection)."""
        if self.model == "opencv":
            return 0.5 * (self.p["fx"] + self.p["fy"])
        return self.p["c"] / self.p["pixel_size_mm"]

    def project(self, X: np.ndarray) -> np.ndarray:
        """Pixels (N×2) of points X (N×3) in P; points with Z ≤ 0 give NaN."""
        X = np.asarray(X, dtype=np.float64).reshape(-1, 3)
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.where(X[:, 2] > 0, X[:, 2], np.nan)
            x, y = X[:, 0] / z, X[:, 1] / z
        if self.model == "opencv":
            return self._opencv_distort(x, y)
        return self._australis_project(x, y)

    def rays(self, uv: np.ndarray) -> np.ndarray:
        """Normalised image coordinates (x, y) = (X/Z, Y/Z) in P of pixels uv (..., 2)."""
        uv = np.asarray(uv, dtype=np.float64)
        if self.model == "opencv":
            return self._opencv_undistort(uv)
        return self._australis_rays(uv)

    # --- opencv ---------------------------------------------------------------------------
    def _opencv_distort(self, x, y):
        p = self.p
        r2 = x * x + y * y
        radial = 1 + r2 * (p["k1"] + r2 * (p["k2"] + r2 * p["k3"]))
        xd = x * radial + 2 * p["p1"] * x * y + p["p2"] * (r2 + 2 * x * x)
        yd = y * radial + p["p1"] * (r2 + 2 * y * y) + 2 * p["p2"] * x * y
        return np.stack([p["fx"] * xd + p["cx"], p["fy"] * yd + p["cy"]], axis=-1)

    def _opencv_undistort(self, uv):
        p = self.p
        xd = (uv[..., 0] - p["cx"]) / p["fx"]
        yd = (uv[..., 1] - p["cy"]) / p["fy"]
        x, y = xd.copy(), yd.copy()
        k1, k2, k3, p1, p2 = p["k1"], p["k2"], p["k3"], p["p1"], p["p2"]
        # Newton on the distortion map; converges to ~1e-15 in a few steps inside the frame.
        for _ in range(10):
            r2 = x * x + y * y
            radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            dradial = k1 + r2 * (2 * k2 + 3 * k3 * r2)  # d radial / d r2
            fx_ = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) - xd
            fy_ = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y - yd
            a = radial + 2 * x * x * dradial + 2 * p1 * y + 6 * p2 * x
            b = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
            c = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
            d = radial + 2 * y * y * dradial + 6 * p1 * y + 2 * p2 * x
            det = a * d - b * c
            dx_, dy_ = (d * fx_ - b * fy_) / det, (a * fy_ - c * fx_) / det
            x, y = x - dx_, y - dy_
            if np.nanmax(np.abs(dx_) + np.abs(dy_), initial=0.0) < 1e-15:
                break
        return np.stack([x, y], axis=-1)

    # --- australis ------------------------------------------------------------------------
    def _mm_from_px(self, uv):
        p = self.p
        xi = (uv[..., 0] - (self.width - 1) / 2) * p["pixel_size_mm"]
        yi = -(uv[..., 1] - (self.height - 1) / 2) * p["pixel_size_mm"]
        return xi - p["xp"], yi - p["yp"]

    def _australis_correction(self, xb, yb):
        p = self.p
        r2 = xb * xb + yb * yb
        radial = r2 * (p["K1"] + r2 * (p["K2"] + r2 * p["K3"]))
        dx = xb * radial + p["P1"] * (r2 + 2 * xb * xb) + 2 * p["P2"] * xb * yb + p["B1"] * xb + p["B2"] * yb
        dy = yb * radial + p["P2"] * (r2 + 2 * yb * yb) + 2 * p["P1"] * xb * yb
        return dx, dy

    def _australis_rays(self, uv):
        xb, yb = self._mm_from_px(uv)
        dx, dy = self._australis_correction(xb, yb)
        c = self.p["c"]
        return np.stack([(xb + dx) / c, -(yb + dy) / c], axis=-1)

    def _australis_project(self, x, y):
        p = self.p
        c = p["c"]
        tx, ty = c * x, -c * y  # ideal image coordinates (mm, y up) relative to the principal point
        xb, yb = tx.copy(), ty.copy()
        K1, K2, K3, P1, P2, B1, B2 = (p[k] for k in ("K1", "K2", "K3", "P1", "P2", "B1", "B2"))
        for _ in range(8):
            r2 = xb * xb + yb * yb
            radial = r2 * (K1 + r2 * (K2 + r2 * K3))
            dradial = K1 + r2 * (2 * K2 + 3 * K3 * r2)
            dx, dy = self._australis_correction(xb, yb)
            fx_, fy_ = xb + dx - tx, yb + dy - ty
            a = 1 + radial + 2 * xb * xb * dradial + 6 * P1 * xb + 2 * P2 * yb + B1
            b = 2 * xb * yb * dradial + 2 * P1 * yb + 2 * P2 * xb + B2
            cc = 2 * xb * yb * dradial + 2 * P2 * xb + 2 * P1 * yb
            d = 1 + radial + 2 * yb * yb * dradial + 6 * P2 * yb + 2 * P1 * xb
            det = a * d - b * cc
            xb = xb - (d * fx_ - b * fy_) / det
            yb = yb - (a * fy_ - cc * fx_) / det
        u = (xb + p["xp"]) / p["pixel_size_mm"] + (self.width - 1) / 2
        v = -(yb + p["yp"]) / p["pixel_size_mm"] + (self.height - 1) / 2
        return np.stack([u, v], axis=-1)
