"""Camera files (SPEC.md §2): JSON with "model", "width", "height" and the model's parameters.

`Camera.from_dict` / `read_camera` check everything and name the field that is wrong;
`write_camera` writes atomically. The models themselves are C++ (photopose._core.Camera).
"""

from __future__ import annotations

import math
import os
from numbers import Integral, Real

from photopose._core import Camera
from photopose.errors import InputError
from photopose.io import read_json, write_json

# Parameter names per model, in the core's order (Camera.parameter_names).
MODELS = {
    "opencv": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"),
    "australis": ("c", "xp", "yp", "K1", "K2", "K3", "P1", "P2", "B1", "B2", "pixel_size_mm"),
}
# Must be > 0 (a focal length, principal distance or pixel size).
_POSITIVE = {"fx", "fy", "c", "pixel_size_mm"}


def camera_from_dict(data: dict, path: str | os.PathLike | None = None) -> Camera:
    """A Camera from a camera-file dict; InputError (naming `path` and the field) on any problem."""
    if not isinstance(data, dict):
        raise InputError(path, "a camera must be a JSON object")
    model = data.get("model")
    if model is None:
        raise InputError(path, "missing key", field="model")
    if model not in MODELS:
        raise InputError(path, f"unknown camera model {model!r} (expected one of {', '.join(MODELS)})", field="model")
    names = MODELS[model]
    unknown = sorted(set(data) - {"model", "width", "height", *names})
    if unknown:
        raise InputError(path, f"unknown key(s) {', '.join(unknown)} for model {model!r}", field=unknown[0])
    size = {}
    for key in ("width", "height"):
        if key not in data:
            raise InputError(path, "missing key", field=key)
        v = data[key]
        if isinstance(v, bool) or not isinstance(v, Integral):
            raise InputError(path, f"expected an integer, got {v!r}", field=key)
        if v <= 0:
            raise InputError(path, f"must be > 0, got {v}", field=key)
        size[key] = int(v)
    params = {}
    for key in names:
        if key not in data:
            raise InputError(path, "missing key", field=key)
        v = data[key]
        if isinstance(v, bool) or not isinstance(v, Real) or not math.isfinite(v):
            raise InputError(path, f"expected a finite number, got {v!r}", field=key)
        if key in _POSITIVE and v <= 0:
            raise InputError(path, f"must be > 0, got {v}", field=key)
        params[key] = float(v)
    try:
        return Camera(model, size["width"], size["height"], params)
    except ValueError as e:  # constraints between parameters the core checks (e.g. B1 > -0.5)
        raise InputError(path, str(e)) from None


def camera_to_dict(camera: Camera) -> dict:
    """The camera-file dict, keys in the model's order."""
    params = camera.params
    return {"model": camera.model, "width": camera.width, "height": camera.height, **{n: params[n] for n in camera.parameter_names}}


def read_camera(path: str | os.PathLike) -> Camera:
    """Reads a camera JSON file (SPEC.md §2); InputError naming the file and field."""
    return camera_from_dict(read_json(path), path)


def write_camera(path: str | os.PathLike, camera: Camera) -> None:
    """Writes a camera JSON file atomically."""
    write_json(path, camera_to_dict(camera))


def _to_opencv(self: Camera) -> Camera:
    """This camera as "opencv" (fitted when not exact; see .convert for the residual)."""
    return self.convert("opencv").camera


def _to_australis(self: Camera, pixel_size_mm: float | None = None) -> Camera:
    """This camera as "australis"; an opencv camera has no pixel size, 0.00345 mm is assumed
    unless given (it sets the unit of the mm parameters only, not the projection)."""
    if self.model == "australis" and pixel_size_mm is None:
        return self
    return self.convert("australis", pixel_size_mm=0.00345 if pixel_size_mm is None else pixel_size_mm).camera


# The agreed Python interface of the C++ class (COMMON.md): from_dict/to_dict and conversions.
Camera.from_dict = staticmethod(camera_from_dict)
Camera.to_dict = camera_to_dict
Camera.to_opencv = _to_opencv
Camera.to_australis = _to_australis
