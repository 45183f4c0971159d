"""Frame sources: the camera interface the daemon depends on, and its three sources.

- ``aravis``: a GigE Vision camera through libaravis (C++ driver in drivers/aravis/),
  opened by IP address, or by serial number through discovery in a scope given explicitly
  (never Aravis's discovery, which broadcasts on every interface).
- ``files``: replays PNG/TIFF frames from a glob, one per grab, looping (a recorded session).
- ``mock``: renders frames of a target field from a pose given with ``set_pose``.

``open_source(kind, **settings)`` builds one with validated settings; an unknown setting or
a value of the wrong type is a ``ValueError`` naming it, never ignored.

A grab returns a ``Frame`` whose ``status`` is one of ``STATUSES``. Only an ``"ok"`` frame
carries an image: a frame with missing packets is reported as ``"incomplete"`` with
``image=None``, so it cannot be mistaken for a good one. Losing the device raises
``CameraError``; the aravis source reconnects on later grabs, with back-off.
"""

from __future__ import annotations

import abc
import glob as globlib
import os
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

STATUSES = ("ok", "timeout", "incomplete", "aborted")


class CameraError(Exception):
    """The camera link is lost or the device failed (not a single bad frame)."""


@dataclass
class Frame:
    """One grab. ``image`` is a 2-D uint8/uint16 array when ``status == "ok"``, else None.

    ``timestamp_ns`` is host wall-clock time (``time.time_ns()`` domain) when the frame
    arrived. For the aravis source the image views the driver's buffer without a copy; the
    buffer goes back to the stream once the last reference to the image is dropped
    (``release()`` drops the frame's own).
    """

    image: np.ndarray | None
    frame_id: int
    timestamp_ns: int
    status: str
    info: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def release(self) -> None:
        self.image = None


_REQUIRED = object()


def _check_type(kind: str, name: str, value: Any, typ: Any) -> Any:
    """Checks one setting: typ is a type, a tuple of allowed strings, or a validator
    function (kind, name, value) -> value."""
    if isinstance(typ, tuple):
        if value not in typ:
            raise ValueError(f"{kind} source: setting '{name}' must be one of {', '.join(typ)}, got {value!r}")
        return value
    if not isinstance(typ, type):
        return typ(kind, name, value)
    if typ is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if not isinstance(value, typ) or (isinstance(value, bool) and typ is not bool):
        raise ValueError(f"{kind} source: setting '{name}' must be {typ.__name__}, got {value!r}")
    return value


class FrameSource(abc.ABC):
    """A source of frames. Use as a context manager, or call open() and close()."""

    kind: str = ""
    #: name -> (type or tuple of allowed strings or validator, default); _REQUIRED if no default.
    SETTINGS: dict[str, tuple[Any, Any]] = {}

    def __init__(self, **settings: Any):
        unknown = sorted(set(settings) - set(self.SETTINGS))
        if unknown:
            raise ValueError(f"{self.kind} source: unknown setting(s) {', '.join(unknown)} (known: {', '.join(self.SETTINGS)})")
        self.settings: dict[str, Any] = {}
        for name, (typ, default) in self.SETTINGS.items():
            if name not in settings or settings[name] is None:
                if default is _REQUIRED:
                    raise ValueError(f"{self.kind} source: setting '{name}' is required")
                self.settings[name] = default
            else:
                self.settings[name] = _check_type(self.kind, name, settings[name], typ)

    @abc.abstractmethod
    def open(self) -> None: ...

    @abc.abstractmethod
    def close(self) -> None: ...

    @abc.abstractmethod
    def grab(self, timeout_s: float = 1.0) -> Frame:
        """The next frame (issuing a software trigger where the source has one)."""

    @abc.abstractmethod
    def stats(self) -> dict:
        """Counters since open(): at least ``delivered``, ``timeouts``, ``failures``."""

    def __enter__(self) -> "FrameSource":
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _positive(kind: str, name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
        raise ValueError(f"{kind} source: setting '{name}' must be a positive number, got {value!r}")
    return float(value)


def _non_negative(kind: str, name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value >= 0:
        raise ValueError(f"{kind} source: setting '{name}' must be a number >= 0, got {value!r}")
    return float(value)


def _count(kind: str, name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 64:
        raise ValueError(f"{kind} source: setting '{name}' must be an integer in 0..64, got {value!r}")
    return value


class FilesSource(FrameSource):
    """Replays image files matching ``glob`` (sorted by name), one per grab.

    The order is known, so the next ``read_ahead`` files are decoded on a background thread
    while the current frame is used (0: each grab decodes its file). With ``cache_mb``,
    decoded frames are kept, the first ones that fit in the budget (not the last used: in a
    looping replay those would be evicted just before their turn comes again); a cached
    frame is handed out read-only, as the same array each time. ``frame.info["decoded"]``
    says where a frame came from: "grab", "ahead" or "cache"."""

    kind = "files"
    SETTINGS = {
        "glob": (str, _REQUIRED),
        "loop": (bool, True),
        "rate_hz": (_positive, None),  # pace grabs like a camera running at this rate
        "read_ahead": (_count, 1),
        "cache_mb": (_non_negative, 0.0),
    }

    def __init__(self, **settings: Any):
        super().__init__(**settings)
        self._paths: list[str] = []
        self._next = 0
        self._frame_id = 0
        self._last_ns = 0
        self._counts = {"delivered": 0, "timeouts": 0, "failures": 0}
        self._open = False
        self._pool: ThreadPoolExecutor | None = None
        self._ahead: dict[int, Future] = {}  # file index -> its decode
        self._cache: dict[int, np.ndarray] = {}
        self._cache_bytes = 0

    def open(self) -> None:
        from photopose.errors import InputError

        pattern = os.path.expanduser(self.settings["glob"])
        paths = sorted(p for p in globlib.glob(pattern) if p.lower().endswith((".png", ".tif", ".tiff")))
        if not paths:
            raise InputError(pattern, "no PNG or TIFF files match")
        self.close()
        self._paths, self._next, self._frame_id = paths, 0, 0
        self._counts = dict.fromkeys(self._counts, 0)
        self._open = True
        if self.settings["read_ahead"]:
            self._pool = ThreadPoolExecutor(1, thread_name_prefix="photopose-files-ahead")
            self._decode_ahead()

    def close(self) -> None:
        self._open = False
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        self._ahead.clear()
        self._cache.clear()
        self._cache_bytes = 0

    def _decode_ahead(self) -> None:
        from photopose.imageio import read_image

        n = len(self._paths)
        for k in range(self.settings["read_ahead"]):
            i = self._next + k
            if i >= n and not self.settings["loop"]:
                break
            i %= n
            if i not in self._ahead and i not in self._cache:
                self._ahead[i] = self._pool.submit(read_image, self._paths[i])

    def _image(self, i: int) -> tuple[np.ndarray, str]:
        from photopose.imageio import read_image

        if i in self._cache:
            return self._cache[i], "cache"
        future = self._ahead.pop(i, None)
        image, how = (future.result(), "ahead") if future is not None else (read_image(self._paths[i]), "grab")
        if image.nbytes + self._cache_bytes <= self.settings["cache_mb"] * 1e6:
            image.flags.writeable = False  # shared by every later grab of this file
            self._cache[i] = image
            self._cache_bytes += image.nbytes
        return image, how

    def grab(self, timeout_s: float = 1.0) -> Frame:
        if not self._open:
            raise CameraError("files source is not open")
        if self._next >= len(self._paths):
            if not self.settings["loop"]:
                raise CameraError(f"replay finished: all {len(self._paths)} files delivered")
            self._next = 0
        if self.settings["rate_hz"]:
            period_ns = int(1e9 / self.settings["rate_hz"])
            wait_ns = self._last_ns + period_ns - time.monotonic_ns()
            if wait_ns > timeout_s * 1e9:
                time.sleep(timeout_s)
                self._counts["timeouts"] += 1
                return Frame(None, self._frame_id, time.time_ns(), "timeout")
            if wait_ns > 0:
                time.sleep(wait_ns / 1e9)
            self._last_ns = time.monotonic_ns()
        i = self._next
        self._next += 1
        image, how = self._image(i)
        if self._pool is not None:
            self._decode_ahead()
        self._frame_id += 1
        self._counts["delivered"] += 1
        return Frame(image, self._frame_id, time.time_ns(), "ok", {"path": self._paths[i], "decoded": how})

    def stats(self) -> dict:
        return {**self._counts, "files": len(self._paths)}


def _camera_dict(kind: str, name: str, value: Any) -> dict:
    if isinstance(value, (str, os.PathLike)):
        from photopose.io import read_json

        return read_json(value)
    if isinstance(value, dict):
        return value
    raise ValueError(f"{kind} source: setting '{name}' must be a camera dict or a camera JSON path, got {value!r}")


def _anything(kind: str, name: str, value: Any) -> Any:
    return value


class MockSource(FrameSource):
    """Renders frames of ``scene`` seen by ``camera`` from the pose given with set_pose()
    (photopose_mocks.render.render_frame). Each grab renders one frame with the next seed,
    so noise differs between frames; the truth of the last frame is in ``frame.info``."""

    kind = "mock"
    SETTINGS = {
        "camera": (_camera_dict, _REQUIRED),  # SPEC camera JSON dict, or a path to one
        "scene": (_anything, _REQUIRED),  # a target scene of photopose_mocks.scenes
        "W_from_P": (_anything, None),
        "seed": (int, 0),
        "render_options": (dict, {}),
    }

    def __init__(self, **settings: Any):
        super().__init__(**settings)
        self._pose = self.settings["W_from_P"]
        self._frame_id = 0
        self._counts = {"delivered": 0, "timeouts": 0, "failures": 0}
        self._render: Callable | None = None

    def set_pose(self, W_from_P) -> None:
        """The camera pose in W for the next frames."""
        self._pose = W_from_P

    def open(self) -> None:
        from photopose_mocks.render import render_frame

        self._render = render_frame
        self._frame_id = 0
        self._counts = dict.fromkeys(self._counts, 0)

    def close(self) -> None:
        self._render = None

    def grab(self, timeout_s: float = 1.0) -> Frame:
        if self._render is None:
            raise CameraError("mock source is not open")
        if self._pose is None:
            raise ValueError("mock source: no pose set (call set_pose(W_from_P) first)")
        rendered = self._render(
            self.settings["camera"], self._pose, self.settings["scene"], seed=self.settings["seed"] + self._frame_id, **self.settings["render_options"]
        )
        self._frame_id += 1
        self._counts["delivered"] += 1
        return Frame(np.ascontiguousarray(rendered.image), self._frame_id, time.time_ns(), "ok", {"truth": rendered.truth})

    def stats(self) -> dict:
        return dict(self._counts)


def _sources() -> dict[str, type[FrameSource]]:
    from photopose.drivers.aravis import AravisSource

    return {"aravis": AravisSource, "files": FilesSource, "mock": MockSource}


def open_source(kind: str, **settings: Any) -> FrameSource:
    """A frame source of this kind with validated settings (not yet opened)."""
    sources = _sources()
    if kind not in sources:
        raise ValueError(f"unknown frame source '{kind}' (known: {', '.join(sources)})")
    return sources[kind](**settings)

