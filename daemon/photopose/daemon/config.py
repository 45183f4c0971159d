"""The daemon's configuration file (TOML), validated as a whole: every problem is collected
and reported at once as `key = value: why`, so one run of `photopose run` shows them all.
Unknown sections and keys are errors. Relative paths are relative to the config file."""

from __future__ import annotations

import glob
import os
import tomllib
from dataclasses import dataclass, field
from typing import Any

from photopose.daemon.registers import WORD_ORDERS
from photopose.errors import InputError

_REQUIRED = object()
_MISSING = object()  # marks an error about an absent key

# section -> key -> (type(s), default, check). A check returns None or the reason.
def _range(lo, hi):
    return lambda v: None if lo <= v <= hi else f"must be in {lo}..{hi}"


def _positive(v):
    return None if v > 0 else "must be > 0"


def _choice(*options):
    return lambda v: None if v in options else "must be one of " + ", ".join(repr(o) for o in options)


_NUM = (int, float)
SCHEMA: dict[str, dict[str, tuple]] = {
    "camera": {
        "driver": (str, _REQUIRED, _choice("aravis", "files", "mock")),
        "path": (str, None, None),  # files: glob of PNG/TIFF frames
        "timeout_ms": (int, 1000, _range(1, 60000)),
        # any other key is a setting of the driver (address, exposure_us, trigger, ...),
        # checked by photopose.drivers.camera.open_source
    },
    "calibration": {
        "camera": (str, _REQUIRED, None),
        "field": (str, _REQUIRED, None),
        "handeye": (str, _REQUIRED, None),
        "bits": (int, 14, lambda v: None if 8 <= v <= 20 and v % 2 == 0 else "must be even, 8..20"),
    },
    "plc": {
        "mode": (str, "client", _choice("client", "server")),  # server: the PLC polls the daemon
        "host": (str, "127.0.0.1", lambda v: None if v else "must not be empty"),  # client: the PLC's address
        "bind": (str, "127.0.0.1", lambda v: None if v else "must not be empty"),  # server: the address to listen on
        "port": (int, 502, _range(1, 65535)),
        "unit": (int, 1, _range(0, 255)),
        "word_order": (str, "ABCD", _choice(*WORD_ORDERS)),
        "command_base": (int, 0, _range(0, 65535)),
        "result_base": (int, 100, _range(0, 65535)),
        "poll_ms": (int, 20, _range(1, 1000)),
        "timeout_ms": (int, 500, _range(1, 10000)),
    },
    "quality": {
        "min_points": (int, 6, _range(4, 100000)),
        "max_rms_px": (_NUM, 0.5, _positive),
        "max_sigma_mm": (_NUM, 0.1, _positive),
        "max_sigma_deg": (_NUM, 0.01, _positive),
    },
    "tolerance": {
        "position_mm": (_NUM, 0.5, _positive),
        "angle_deg": (_NUM, 0.05, _positive),
    },
    "daemon": {
        "mode": (str, "request", _choice("request", "continuous")),
        "measure_timeout_ms": (int, 2000, _range(1, 60000)),
        "prior_max_age_s": (_NUM, 10.0, lambda v: None if v >= 0 else "must be >= 0"),
        "prior_max_mm": (_NUM, 50.0, _positive),
        "prior_max_deg": (_NUM, 5.0, _positive),
        "reconnect_max_s": (_NUM, 5.0, _positive),
    },
    "tracker": {  # optional: present means a laser tracker checks each answer
        "kind": (str, None, _choice("ascii", "emscon")),
        "point": (str, "CP1", lambda v: None if v else "must not be empty"),  # the reflector at M's origin
        "required": (bool, False, None),  # without the tracker the daemon is not ready (error 8)
        "timeout_ms": (int, 2000, _range(1, 60000)),
        # any other key is a setting of photopose.drivers.tracker.open_tracker (host, port, device, …)
    },
    "status": {
        "enabled": (bool, True, None),
        "host": (str, "127.0.0.1", None),
        "port": (int, 8470, _range(0, 65535)),
    },
    "logging": {
        "level": (str, "info", _choice("debug", "info", "warning", "error")),
        "json": (bool, False, None),
        "file": (str, None, None),
    },
    "diagnostics": {
        "dir": (str, None, None),
        "max_mb": (_NUM, 200.0, _positive),
    },
}

_PATHS = {("camera", "path"), ("calibration", "camera"), ("calibration", "field"), ("calibration", "handeye"),
          ("logging", "file"), ("diagnostics", "dir")}


class ConfigError(InputError):
    """Every problem of a config file: `errors` is a list of (key, value, why)."""

    def __init__(self, path: str, errors: list[tuple[str, Any, str]], sections: dict | None = None):
        self.errors = errors
        self.sections = sections or {}  # what was valid, e.g. to tell the PLC about the fault
        lines = [f"{key} = {value!r}: {why}" if value is not _MISSING else f"{key}: {why}" for key, value, why in errors]
        super().__init__(path, f"{len(errors)} configuration error(s): " + "; ".join(lines))


@dataclass
class Config:
    path: str
    sections: dict[str, dict[str, Any]] = field(default_factory=dict)

    def __getattr__(self, name: str) -> Any:
        try:
            return self.__dict__["sections"][name]
        except KeyError:
            raise AttributeError(name) from None


def _type_ok(value, types) -> bool:
    types = types if isinstance(types, tuple) else (types,)
    if isinstance(value, bool) and bool not in types:
        return False
    return isinstance(value, types)


def _type_name(types) -> str:
    types = types if isinstance(types, tuple) else (types,)
    return {str: "a string", int: "an integer", bool: "true or false"}.get(types[0], "a number") if len(types) == 1 else "a number"


def parse(text: str, path: str = "<config>", *, check_camera: bool = True) -> Config:
    """Parses and validates the config; raises ConfigError listing every problem.
    `check_camera=False` leaves the driver's settings unchecked, for a caller that brings
    its own frame source (the demo's mock camera, which needs a scene object)."""
    config, errors = _parse(text, path, check_camera)
    if errors:
        raise ConfigError(path, errors, config.sections)
    return config


def _parse(text: str, path: str, check_camera: bool = True) -> tuple[Config, list[tuple[str, Any, str]]]:
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise InputError(path, f"invalid TOML: {e}") from None
    base = os.path.dirname(os.path.abspath(path)) if path != "<config>" else os.getcwd()
    errors: list[tuple[str, Any, str]] = []
    sections: dict[str, dict[str, Any]] = {}
    for name in raw:
        if name not in SCHEMA:
            errors.append((name, _MISSING, "unknown section (known: " + ", ".join(SCHEMA) + ")"))
        elif not isinstance(raw[name], dict):
            errors.append((name, raw[name], "must be a [section]"))
    for sname, keys in SCHEMA.items():
        given = raw.get(sname, {}) if isinstance(raw.get(sname, {}), dict) else {}
        out = {}
        for key in given:
            if sname in ("camera", "tracker") and key not in keys:
                out.setdefault("settings", {})[key] = given[key]
            elif key not in keys:
                errors.append((f"{sname}.{key}", given[key], "unknown key (known: " + ", ".join(keys) + ")"))
        for key, (types, default, check) in keys.items():
            if key not in given:
                if default is _REQUIRED:
                    errors.append((f"{sname}.{key}", _MISSING, "required"))
                out[key] = None if default is _REQUIRED else default
                continue
            value = given[key]
            if not _type_ok(value, types):
                errors.append((f"{sname}.{key}", value, f"must be {_type_name(types)}"))
                out[key] = None
                continue
            why = check(value) if check else None
            if why:
                errors.append((f"{sname}.{key}", value, why))
            if (sname, key) in _PATHS:
                value = os.path.normpath(os.path.join(base, os.path.expanduser(value)))
            out[key] = value
        sections[sname] = out
    errors += _cross_checks(sections, raw, check_camera)
    return Config(path, sections), errors


def _cross_checks(s: dict, raw: dict, check_camera: bool) -> list[tuple[str, Any, str]]:
    errors = []
    cam, cal, plc = s["camera"], s["calibration"], s["plc"]
    if cam["driver"] == "files":
        if not cam["path"]:
            errors.append(("camera.path", _MISSING, "required for driver 'files'"))
        elif not glob.glob(cam["path"]):
            errors.append(("camera.path", raw["camera"]["path"], "matches no file"))
    cam.setdefault("settings", {})
    if check_camera and cam["driver"] in ("aravis", "files", "mock"):
        from photopose.daemon.app import camera_settings, open_camera

        if cam["driver"] != "files" or cam["path"]:
            try:
                open_camera(cam["driver"], None, camera_settings(cam))  # checks the settings, opens nothing
            except ValueError as e:
                errors.append(("camera.driver", cam["driver"], str(e)))
    for key in ("camera", "field", "handeye"):
        p = cal[key]
        if p and not os.path.isfile(p):
            errors.append((f"calibration.{key}", raw["calibration"][key], f"file not found: {p}"))
    trk = s["tracker"]
    trk.setdefault("settings", {})
    trk["enabled"] = "tracker" in raw
    if trk["enabled"]:
        if not trk["kind"]:
            errors.append(("tracker.kind", _MISSING, "required in a [tracker] section"))
        elif trk["kind"] in ("ascii", "emscon"):
            from photopose.drivers.tracker import open_tracker

            try:
                open_tracker(trk["kind"], **trk["settings"])  # checks the settings, connects nothing
            except (KeyError, TypeError, ValueError) as e:
                errors.append(("tracker.kind", trk["kind"], f"bad tracker settings {trk['settings']}: {e!r}"))
    log_file = s["logging"]["file"]
    if log_file and not os.path.isdir(os.path.dirname(log_file)):
        errors.append(("logging.file", raw["logging"]["file"], f"directory {os.path.dirname(log_file)} does not exist"))
    diag = s["diagnostics"]["dir"]
    if diag and not (os.path.isdir(diag) or os.path.isdir(os.path.dirname(diag))):
        errors.append(("diagnostics.dir", raw["diagnostics"]["dir"], "neither it nor its parent directory exists"))
    given = raw.get("plc", {}) if isinstance(raw.get("plc"), dict) else {}
    other = {"client": ("bind",), "server": ("host", "unit", "timeout_ms")}.get(plc["mode"], ())
    for key in other:  # set, but meaningless in this mode: an error, never silently ignored
        if key in given:
            why = ("only for mode 'server' (the address the daemon listens on)" if key == "bind" else
                   "not used in mode 'server': the PLC connects to the daemon (set plc.bind, plc.port)")
            errors.append((f"plc.{key}", given[key], why))
    cb, rb = plc["command_base"], plc["result_base"]
    if isinstance(cb, int) and isinstance(rb, int):
        from photopose.daemon.registers import COMMAND_LEN, RESULT_LEN

        if cb + COMMAND_LEN > 65536:
            errors.append(("plc.command_base", cb, f"the command block needs {COMMAND_LEN} registers below 65536"))
        if rb + RESULT_LEN > 65536:
            errors.append(("plc.result_base", rb, f"the result block needs {RESULT_LEN} registers below 65536"))
        if cb < rb + RESULT_LEN and rb < cb + COMMAND_LEN:
            errors.append(("plc.result_base", rb, f"result block {rb}..{rb + RESULT_LEN - 1} overlaps command block {cb}..{cb + COMMAND_LEN - 1}"))
    return errors


def load(path: str | os.PathLike, *, check_camera: bool = True) -> Config:
    """Reads, validates and loads the calibration files: every problem in one ConfigError."""
    path = os.fspath(path)
    try:
        with open(path, "rb") as f:
            data = f.read()
    except FileNotFoundError:
        raise InputError(path, "file not found") from None
    except OSError as e:
        raise InputError(path, f"cannot read: {e}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(path, "not UTF-8 text") from None
    config, errors = _parse(text, path, check_camera)
    if not any(key.startswith("calibration.") for key, _, _ in errors):
        config.sections["calibration"]["loaded"], more = load_calibration(config.calibration)
        errors += more
    if errors:
        raise ConfigError(path, errors, config.sections)
    return config


@dataclass
class Calibration:
    camera: Any  # photopose.Camera
    field: Any  # io.TargetField, in W
    M_from_P: Any  # Pose (the hand-eye transform)
    bits: int


def load_calibration(cal: dict) -> tuple[Calibration | None, list[tuple[str, Any, str]]]:
    """Reads the camera, field and hand-eye files, collecting the problems of all three."""
    import photopose
    from photopose.io import read_field, read_pose_json

    loaded, errors = {}, []
    for key, reader in (("camera", photopose.read_camera), ("field", read_field), ("handeye", read_pose_json)):
        try:
            loaded[key] = reader(cal[key])
        except InputError as e:
            errors.append((f"calibration.{key}", cal[key], str(e)))
    if errors:
        return None, errors
    return Calibration(loaded["camera"], loaded["field"], loaded["handeye"], cal["bits"]), []
