"""Images of SPEC.md §4: 8- or 16-bit single-channel PNG or TIFF; in memory a C-contiguous
2-D numpy array of uint8 or uint16."""

from __future__ import annotations

import os

import numpy as np

from photopose.errors import InputError

_SUFFIXES = (".png", ".tif", ".tiff")


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Reads a mono 8/16-bit PNG or TIFF. Raises InputError naming the file otherwise."""
    import cv2

    path = os.fspath(path)
    if not os.path.exists(path):
        raise InputError(path, "file not found")
    if not path.lower().endswith(_SUFFIXES):
        raise InputError(path, "not a PNG or TIFF file name (.png, .tif, .tiff)")
    image = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError(path, "cannot decode image (corrupt or not PNG/TIFF)")
    if image.ndim != 2:
        raise InputError(path, f"expected a single-channel image, got shape {image.shape}")
    if image.dtype not in (np.uint8, np.uint16):
        raise InputError(path, f"expected 8- or 16-bit pixels, got {image.dtype}")
    return np.ascontiguousarray(image)


def write_image(path: str | os.PathLike, image: np.ndarray) -> None:
    """Writes a mono uint8/uint16 image (or an 8-bit BGR overlay) as PNG/TIFF, atomically."""
    import cv2

    from photopose.io import atomic_write

    path = os.fspath(path)
    suffix = os.path.splitext(path)[1].lower()
    if suffix not in _SUFFIXES:
        raise InputError(path, "output must be .png, .tif or .tiff")
    ok, data = cv2.imencode(suffix, image)
    if not ok:
        raise InputError(path, "cannot encode image")
    with atomic_write(path, "wb") as f:
        f.write(data.tobytes())
