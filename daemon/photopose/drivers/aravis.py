"""The ``aravis`` frame source: a GigE Vision camera through the C++ driver (drivers/aravis/).

The camera is opened by its IPv4 address, or by its serial number through GVCP discovery in a
scope given explicitly (unicast to ``discovery_addresses``, or one broadcast out of the
``discovery_interface`` only), never by Aravis's discovery, which broadcasts on every
interface. Images view the driver's buffers without a copy; see ``Frame``.
"""

from __future__ import annotations

import math
from typing import Any

from photopose import _core
from photopose.drivers.camera import CameraError, Frame, FrameSource, _positive


def _addresses(kind: str, name: str, value: Any) -> list[str]:
    if isinstance(value, str):
        value = [v.strip() for v in value.split(",") if v.strip()]
    if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
        raise ValueError(f"{kind} source: setting '{name}' must be a list of IPv4 addresses, got {value!r}")
    return list(value)


def _roi(kind: str, name: str, value: Any) -> list[int]:
    if isinstance(value, str):
        value = value.split(",")
    try:
        roi = [int(v) for v in value]
    except (TypeError, ValueError):
        roi = []
    if len(roi) != 4:
        raise ValueError(f"{kind} source: setting '{name}' must be x,y,width,height, got {value!r}")
    return roi


class AravisSource(FrameSource):
    kind = "aravis"
    # The defaults are the C++ driver's (Options in drivers/aravis/options.h), which also checks
    # the values' ranges; here only their types.
    SETTINGS = {name: (check, _core.AravisCamera.defaults[name]) for name, check in {
        "address": str,  # the camera's IPv4 address; or give serial and a discovery scope
        "serial": str,  # with address: the camera must report it; without: found by discovery
        "discovery_addresses": _addresses,  # unicast discovery to these addresses
        "discovery_interface": str,  # local IPv4 address: one broadcast out of that interface
        "discovery_timeout_s": _positive,
        "interface_address": str,  # local address facing the camera; "" = routed
        "pixel_format": ("Mono8", "Mono12", "Mono16"),
        "exposure_us": _positive,  # None keeps the camera's
        "gain": float,
        "frame_rate_hz": _positive,  # free run only
        "roi": _roi,  # x, y, width, height
        "packet_size": int,  # GVSP packet bytes; 0 keeps the camera's
        "trigger": ("software", "free_run", "line"),
        "trigger_line": str,
        "trigger_edge": ("rising", "falling"),
        "n_buffers": int,
        "reconnect_min_s": _positive,
        "reconnect_max_s": _positive,
        "link_timeout_s": _positive,  # unacknowledged trigger -> probe -> lost
        "heartbeat_timeout_ms": int,  # written to the camera; 0 keeps the camera's
    }.items()}

    def __init__(self, **settings: Any):
        super().__init__(**settings)
        if not self.settings["address"] and not self.settings["serial"]:
            raise ValueError(f"{self.kind} source: setting 'address' is required (or 'serial' with discovery_addresses or discovery_interface)")

        self._camera = _core.AravisCamera(**self.settings)  # checks the settings (ValueError)

    def open(self) -> None:
        try:
            self._camera.open()
        except _core.AravisLinkError as e:
            raise CameraError(str(e)) from None

    def close(self) -> None:
        self._camera.close()

    def grab(self, timeout_s: float = 1.0) -> Frame:
        try:
            f = self._camera.grab(timeout_s)
        except _core.AravisLinkError as e:
            raise CameraError(str(e)) from None
        info = {"device_timestamp_ns": f.device_timestamp_ns, "handed_ns": f.handed_ns}
        return Frame(f.image, f.frame_id, f.timestamp_ns, f.status, info)

    def stats(self) -> dict:
        return {**self._camera.stats(), "connected": self._camera.connected}

    def info(self) -> dict:
        """The camera's identity and settings as read back (raises CameraError if not connected)."""
        try:
            info = self._camera.info()
        except _core.AravisLinkError as e:
            raise CameraError(str(e)) from None
        return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in info.items()}  # features it lacks
