"""`photopose.resect`: the camera pose W_from_P from detections (or ids + xy), a camera and a
target field. The solver and its gates are C++ (core/resection); see docs/resection.md."""

from __future__ import annotations

import numpy as np

from photopose._core import Camera, Pose, Resection, ResectionOptions, _resect
from photopose.io import TargetField

_OPTION_NAMES = frozenset(n for n in dir(ResectionOptions) if not n.startswith("_") and n != "check")


def resection_options(**options) -> ResectionOptions:
    """ResectionOptions from keyword arguments; an unknown name is a TypeError, a bad value a ValueError."""
    opts = ResectionOptions()
    for name, value in options.items():
        if name not in _OPTION_NAMES:
            raise TypeError(f"unknown resection option {name!r} (known: {', '.join(sorted(_OPTION_NAMES))})")
        setattr(opts, name, value)
    opts.check()
    return opts


def resect(ids, xy=None, camera: Camera | None = None, field: TargetField | None = None, *, prior: Pose | None = None, **options) -> Resection:
    """Space resection. `resect(ids, xy, camera, field)` or `resect(detections, camera, field)`.

    ids: code IDs (int, -1 for plain dots); xy: Nx2 pixel centres; field: io.TargetField in W;
    prior: a W_from_P to start from (e.g. the last pose). Returns a Resection: `ok`, `reason`,
    `pose` (W_from_P or None), `rms_px`, `n_points`, `used_ids`, `outliers`, `sigma`,
    `covariance`, `residuals_px`, `summary`.
    """
    if hasattr(ids, "ids") and hasattr(ids, "xy"):  # a Detections object
        if xy is not None:  # resect(detections, camera, field): shift the positional arguments
            if field is not None:
                raise TypeError("resect(detections, camera, field) takes no separate xy")
            camera, field = xy, camera
        ids, xy = ids.ids, ids.xy
    if not isinstance(camera, Camera):
        raise TypeError(f"camera must be a photopose.Camera, got {type(camera).__name__}")
    if not isinstance(field, TargetField):
        raise TypeError(f"field must be a photopose.io.TargetField, got {type(field).__name__}")
    if prior is not None and not isinstance(prior, Pose):
        raise TypeError(f"prior must be a photopose.Pose (W_from_P) or None, got {type(prior).__name__}")
    ids = np.ascontiguousarray(ids, dtype=np.int64).reshape(-1)
    xy = np.ascontiguousarray(xy, dtype=np.float64).reshape(-1, 2)
    return _resect(ids, xy, camera, np.ascontiguousarray(field.ids, dtype=np.int64),
                   np.ascontiguousarray(field.xyz, dtype=np.float64).reshape(-1, 3), prior, resection_options(**options))
