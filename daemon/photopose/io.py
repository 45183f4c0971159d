"""File formats of SPEC.md §4: point and target-field CSV files, JSON files, atomic output.

Every reader raises InputError naming the file, the line and the problem; nothing here
returns a silently wrong number.
"""

from __future__ import annotations

import csv
import json
import math
import os
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Iterator

import numpy as np

from photopose.errors import InputError


@dataclass
class PointSet:
    """Named 3D points (mm), e.g. laser-tracker measurements (`name,x,y,z[,sx,sy,sz][,time]`)."""

    names: list[str]
    xyz: np.ndarray  # N×3
    sigma: np.ndarray | None = None  # N×3 1-σ, mm
    time: list[str] | None = None

    def __len__(self) -> int:
        return len(self.names)

    def index(self) -> dict[str, int]:
        return {n: i for i, n in enumerate(self.names)}


@dataclass
class TargetField:
    """Targets of a field (`id,x,y,z[,sx,sy,sz]`, mm, in the frame the field is given in)."""

    ids: np.ndarray  # int64
    xyz: np.ndarray  # N×3
    sigma: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.ids)

    def codes(self, bits: int = 14) -> list[int]:
        """The ids that are valid `bits`-bit codes: the coded targets (SPEC.md §4: plain
        targets' ids do not collide with code values)."""
        from photopose import valid_codes

        valid = set(valid_codes(bits))
        return [int(i) for i in self.ids if int(i) in valid]


def _read_table(path: str | os.PathLike, required: list[str], optional: list[str]) -> tuple[list[str], list[tuple[int, dict[str, str]]]]:
    path = os.fspath(path)
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            text = f.read()
    except FileNotFoundError:
        raise InputError(path, "file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(path, f"cannot read: {e}") from None
    lines = [(i + 1, line) for i, line in enumerate(text.splitlines()) if line.strip() and not line.lstrip().startswith("#")]
    if not lines:
        raise InputError(path, "empty file, expected a header " + ",".join(required))
    header_line, header_text = lines[0]
    header = [h.strip().lower() for h in next(csv.reader([header_text]))]
    missing = [c for c in required if c not in header]
    if missing:
        raise InputError(path, f"missing column(s) {', '.join(missing)} in header {header_text.strip()!r}", line=header_line)
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise InputError(path, f"duplicate column(s) {', '.join(dup)}", line=header_line)
    unknown = [h for h in header if h not in required and h not in optional]
    if unknown:
        raise InputError(path, f"unknown column(s) {', '.join(unknown)}", line=header_line)
    rows = []
    for lineno, line in lines[1:]:
        values = [v.strip() for v in next(csv.reader([line]))]
        if len(values) != len(header):
            raise InputError(path, f"expected {len(header)} values, got {len(values)}", line=lineno)
        rows.append((lineno, dict(zip(header, values))))
    if not rows:
        raise InputError(path, "no data rows after the header")
    return header, rows


def _number(path: str, lineno: int, field: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise InputError(path, f"not a number: {text!r}", line=lineno, field=field) from None
    if not math.isfinite(value):
        raise InputError(path, f"not a finite number: {text!r}", line=lineno, field=field)
    return value


def _sigma(path: str, header: list[str], rows: list[tuple[int, dict[str, str]]]) -> np.ndarray | None:
    present = [c for c in ("sx", "sy", "sz") if c in header]
    if not present:
        return None
    if len(present) != 3:
        raise InputError(path, "columns sx, sy, sz must be given together")
    sigma = np.array([[_number(path, ln, c, r[c]) for c in ("sx", "sy", "sz")] for ln, r in rows])
    for (ln, _), s in zip(rows, sigma):
        if (s <= 0).any():
            raise InputError(path, "sigma must be > 0", line=ln, field="sx/sy/sz")
    return sigma


def read_points(path: str | os.PathLike) -> PointSet:
    """Reads a `name,x,y,z[,sx,sy,sz][,time]` file; names must be unique."""
    path = os.fspath(path)
    header, rows = _read_table(path, ["name", "x", "y", "z"], ["sx", "sy", "sz", "time"])
    names, seen = [], {}
    for ln, r in rows:
        name = r["name"]
        if not name:
            raise InputError(path, "empty name", line=ln, field="name")
        if name in seen:
            raise InputError(path, f"duplicate name {name!r} (first on line {seen[name]})", line=ln, field="name")
        seen[name] = ln
        names.append(name)
    xyz = np.array([[_number(path, ln, c, r[c]) for c in ("x", "y", "z")] for ln, r in rows])
    time = [r["time"] for _, r in rows] if "time" in header else None
    return PointSet(names, xyz, _sigma(path, header, rows), time)


def read_field(path: str | os.PathLike) -> TargetField:
    """Reads a target field `id,x,y,z[,sx,sy,sz]`; ids must be unique integers."""
    path = os.fspath(path)
    header, rows = _read_table(path, ["id", "x", "y", "z"], ["sx", "sy", "sz"])
    ids, seen = [], {}
    for ln, r in rows:
        try:
            tid = int(r["id"])
        except ValueError:
            raise InputError(path, f"not an integer id: {r['id']!r}", line=ln, field="id") from None
        if tid in seen:
            raise InputError(path, f"duplicate id {tid} (first on line {seen[tid]})", line=ln, field="id")
        seen[tid] = ln
        ids.append(tid)
    xyz = np.array([[_number(path, ln, c, r[c]) for c in ("x", "y", "z")] for ln, r in rows])
    return TargetField(np.array(ids, dtype=np.int64), xyz, _sigma(path, header, rows))


_UMASK = os.umask(0o022)
os.umask(_UMASK)


@contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "w") -> Iterator[Any]:
    """Writes to a temporary file beside `path` and renames it into place only on success,
    so a reader never sees a half-written file and a failure leaves the old file intact."""
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".tmp", dir=directory)
    try:
        # mkstemp makes the file private (0600); give it the mode a plain open() would, or
        # keep the mode of the file it replaces.
        try:
            file_mode = os.stat(path).st_mode & 0o7777
        except FileNotFoundError:
            file_mode = 0o666 & ~_UMASK
        os.fchmod(fd, file_mode)
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8", "newline": ""})) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def _write_table(path: str | os.PathLike, key: str, keys: list[str], xyz: np.ndarray, sigma: np.ndarray | None) -> None:
    with atomic_write(path) as f:
        f.write(",".join([key, "x", "y", "z"] + (["sx", "sy", "sz"] if sigma is not None else [])) + "\n")
        for i, k in enumerate(keys):
            vals = [f"{v:.6f}" for v in xyz[i]] + ([f"{v:.6f}" for v in sigma[i]] if sigma is not None else [])
            f.write(",".join([k] + vals) + "\n")


def write_points(path: str | os.PathLike, points: PointSet) -> None:
    _write_table(path, "name", points.names, points.xyz, points.sigma)


def write_field(path: str | os.PathLike, field: TargetField) -> None:
    _write_table(path, "id", [str(int(i)) for i in field.ids], field.xyz, field.sigma)


def read_json(path: str | os.PathLike) -> dict:
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except FileNotFoundError:
        raise InputError(path, "file not found") from None
    except json.JSONDecodeError as e:
        raise InputError(path, f"invalid JSON: {e.msg}", line=e.lineno) from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(path, f"cannot read: {e}") from None
    if not isinstance(data, dict):
        raise InputError(path, "expected a JSON object")
    return data


def write_json(path: str | os.PathLike, data: dict) -> None:
    with atomic_write(path) as f:
        json.dump(data, f, indent=1)
        f.write("\n")


def read_pose_json(path: str | os.PathLike):
    """Reads a JSON file holding a pose as `R` (3×3) and `t` (3), e.g. HANDEYE (M_from_P)."""
    from photopose import Pose

    path = os.fspath(path)
    data = read_json(path)
    for key in ("R", "t"):
        if key not in data:
            raise InputError(path, "missing key", field=key)
    try:
        R = np.asarray(data["R"], dtype=float)
        t = np.asarray(data["t"], dtype=float)
    except (TypeError, ValueError):
        raise InputError(path, "R and t must be numeric arrays", field="R/t") from None
    if R.shape != (3, 3) or t.shape != (3,):
        raise InputError(path, f"R must be 3x3 and t 3 long, got {R.shape} and {t.shape}", field="R/t")
    try:
        return Pose.from_matrix(np.hstack([R, t[:, None]]), tol=1e-6)
    except ValueError as e:
        raise InputError(path, str(e), field="R") from None


def pose_json(pose) -> dict:
    """The JSON keys of a pose: `R`, `t`, `omega_phi_kappa_deg` (SPEC.md §5)."""
    return {"R": pose.R.tolist(), "t": pose.t.tolist(), "omega_phi_kappa_deg": pose.opk()[3:].tolist()}
