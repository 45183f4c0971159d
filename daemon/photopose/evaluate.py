"""Accuracy report: measured end poses against the tracker's reference, per axis as in the
seed's Table 1, with repeatability (the seed's Eq. 17) and plots like its Fig. 6.

File format (MEASURED and REFERENCE): CSV `name,x,y,z,omega,phi,kappa[,time]`, poses W_from_M
in W, mm and degrees (SPEC.md §1). REFERENCE names are unique; MEASURED may repeat a name,
one row per frame at that pose, for repeatability. See docs/handeye.md.
"""

from __future__ import annotations

import base64
import html
import io as _io
import math
import os
from dataclasses import dataclass

import numpy as np

from photopose.pipeline import correction
from photopose.errors import InputError
from photopose.io import _number, _read_table

AXES = ("X", "Y", "Z", "ω", "φ", "κ")
COLUMNS = ("x", "y", "z", "omega", "phi", "kappa")
UNITS = ("mm", "mm", "mm", "deg", "deg", "deg")


@dataclass
class PoseTable:
    names: list[str]
    values: np.ndarray  # N×6: mm, deg
    lines: list[int]


def read_poses(path: str | os.PathLike, unique: bool) -> PoseTable:
    """Reads `name,x,y,z,omega,phi,kappa[,time]`; with `unique`, a repeated name is an error."""
    path = os.fspath(path)
    _, rows = _read_table(path, ["name", *COLUMNS], ["time"])
    names, values, lines, seen = [], [], [], {}
    for ln, r in rows:
        if not r["name"]:
            raise InputError(path, "empty name", line=ln, field="name")
        if unique and r["name"] in seen:
            raise InputError(path, f"duplicate name {r['name']!r} (first on line {seen[r['name']]})", line=ln, field="name")
        seen.setdefault(r["name"], ln)
        v = [_number(path, ln, c, r[c]) for c in COLUMNS]
        if abs(v[4]) > 90:
            raise InputError(path, f"phi must be within ±90 deg, got {v[4]}", line=ln, field="phi")
        names.append(r["name"])
        values.append(v)
        lines.append(ln)
    return PoseTable(names, np.array(values), lines)


def _wrap_deg(a):
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


def _pose(v):
    from photopose import Pose

    return Pose.from_opk(*v)


@dataclass
class PoseResult:
    name: str
    n_frames: int
    reference: np.ndarray  # 6
    measured: np.ndarray  # 6: the mean of the frames
    error: np.ndarray  # measured − reference, angles wrapped to ±180
    repeatability: np.ndarray | None  # 6, Eq. 17 (None with one frame)
    deviations: np.ndarray  # n_frames×6: frame − mean
    distance_mm: float  # |t_meas − t_ref|
    angle_deg: float  # angle of R_meas·R_refᵀ

    def to_json(self) -> dict:
        return {"name": self.name, "n_frames": self.n_frames, "reference": self.reference.tolist(),
                "measured": self.measured.tolist(), "error": self.error.tolist(),
                "repeatability": None if self.repeatability is None else self.repeatability.tolist(),
                "distance_mm": self.distance_mm, "angle_deg": self.angle_deg}


def repeatability(deviations: np.ndarray) -> np.ndarray:
    """The seed's Eq. 17 per axis: the sample standard deviation about the mean,
    σ = sqrt(Σ (vᵢ − v̄)² / (n − 1)), from the n deviations vᵢ − v̄."""
    return np.sqrt((deviations**2).sum(axis=0) / (len(deviations) - 1))


def _mean_and_deviations(frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # Angles averaged about the first frame so a wrap at ±180° does not break the mean.
    base = frames[0]
    rel = frames - base
    rel[:, 3:] = _wrap_deg(rel[:, 3:])
    mean_rel = rel.mean(axis=0)
    return base + mean_rel, rel - mean_rel


def evaluate(measured: PoseTable, reference: PoseTable, measured_path: str) -> tuple[list[PoseResult], list[str]]:
    """Per-pose results in REFERENCE order, and the reference names nobody measured."""
    ref_index = {n: i for i, n in enumerate(reference.names)}
    for n, ln in zip(measured.names, measured.lines):
        if n not in ref_index:
            raise InputError(measured_path, f"pose {n!r} is not in the reference file", line=ln, field="name")
    results = []
    for name, ri in ref_index.items():
        rows = [i for i, n in enumerate(measured.names) if n == name]
        if not rows:
            continue
        frames = measured.values[rows]
        mean, dev = _mean_and_deviations(frames)
        ref = reference.values[ri]
        err = mean - ref
        err[3:] = _wrap_deg(err[3:])
        off = correction(_pose(mean), _pose(ref), 0, 0)
        rep = repeatability(dev) if len(rows) > 1 else None
        results.append(PoseResult(name, len(rows), ref, mean, err, rep, dev, off.distance_mm, off.angle_deg))
    missing = [n for n in reference.names if n not in set(measured.names)]
    if not results:
        raise InputError(measured_path, "no pose in common with the reference file")
    return results, missing


def summary(results: list[PoseResult]) -> dict:
    e = np.array([r.error for r in results])
    reps = [r.repeatability for r in results if r.repeatability is not None]
    return {"n_poses": len(results), "n_frames": int(sum(r.n_frames for r in results)),
            "rms_error": np.sqrt((e**2).mean(axis=0)).tolist(), "max_abs_error": np.abs(e).max(axis=0).tolist(),
            "rms_distance_mm": float(np.sqrt(np.mean([r.distance_mm**2 for r in results]))),
            "max_distance_mm": float(max(r.distance_mm for r in results)),
            "rms_angle_deg": float(np.sqrt(np.mean([r.angle_deg**2 for r in results]))),
            "max_angle_deg": float(max(r.angle_deg for r in results)),
            "max_repeatability": np.max(reps, axis=0).tolist() if reps else None}


# --- the report -------------------------------------------------------------------------------

_FMT = ("{:.4f}", "{:.4f}", "{:.4f}", "{:.5f}", "{:.5f}", "{:.5f}")


def _png(fig) -> str:
    buf = _io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    return base64.b64encode(buf.getvalue()).decode("ascii")


def plots(results: list[PoseResult], tol_mm: float | None, tol_deg: float | None) -> list[tuple[str, str]]:
    """(title, base64 PNG): the error per pose and axis, and the repeated frames' scatter."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [r.name for r in results]
    e = np.array([r.error for r in results])
    x = np.arange(len(results))
    colours = ("#1f77b4", "#ff7f0e", "#2ca02c")
    out = []
    fig, axs = plt.subplots(1, 2, figsize=(11, 3.8))
    for ax, sl, unit, tol, title in ((axs[0], slice(0, 3), "mm", tol_mm, "position error"),
                                     (axs[1], slice(3, 6), "deg", tol_deg, "attitude error")):
        w = 0.8 / 3
        for k, (axis, c) in enumerate(zip(AXES[sl], colours)):
            ax.bar(x + (k - 1) * w, e[:, sl][:, k], w, label=axis, color=c)
        ax.axhline(0, color="0.3", lw=0.8)
        lim = 1.25 * max(float(np.abs(e[:, sl]).max()), 1e-12)
        if tol and tol <= 3 * lim:  # the tolerance is drawn when it does not squash the bars
            lim = max(lim, 1.15 * tol)
            for sign in (-1, 1):
                ax.axhline(sign * tol, color="#c00", ls="--", lw=1, label=f"tolerance ±{tol:g} {unit}" if sign > 0 else None)
        elif tol:
            ax.text(0.99, 0.02, f"tolerance ±{tol:g} {unit} (off scale)", transform=ax.transAxes, ha="right", fontsize=8, color="#c00")
        ax.set_ylim(-lim, lim)
        ax.set_xticks(x, names, rotation=30 if len(names) > 6 else 0, ha="right" if len(names) > 6 else "center")
        ax.set_ylabel(f"measured − reference ({unit})")
        ax.set_title(title)
        ax.legend(ncol=4, fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.12 if len(names) <= 6 else -0.25), frameon=False)
        ax.grid(axis="y", alpha=0.3)
    fig.subplots_adjust(wspace=0.3)
    fig.suptitle("End pose error per pose (cf. the seed's Fig. 6)")
    out.append(("Error per pose", _png(fig)))
    plt.close(fig)

    rep = [r for r in results if r.repeatability is not None]
    if rep:
        fig, axs = plt.subplots(2, 3, figsize=(11, 5.2), sharex=True)
        for k, ax in enumerate(axs.flat):
            scale = 1000.0 if k < 3 else 3600.0  # µm and arc seconds read better here
            unit = "µm" if k < 3 else "arcsec"
            for j, r in enumerate(rep):
                d = r.deviations[:, k] * scale
                jitter = np.linspace(-0.15, 0.15, len(d)) if len(d) > 1 else np.zeros(1)
                ax.plot(j + jitter, d, "o", ms=3, color=colours[k % 3], alpha=0.7)
                s = r.repeatability[k] * scale
                ax.errorbar(j + 0.3, 0, yerr=s, color="k", capsize=3, lw=1)
            ax.axhline(0, color="0.5", lw=0.6)
            ax.set_title(f"{AXES[k]}  (black bar: ±σ of Eq. 17)", fontsize=9)
            ax.set_ylabel(f"frame − mean ({unit})", fontsize=8)
            ax.set_xticks(range(len(rep)), [r.name for r in rep], fontsize=8, rotation=30 if len(rep) > 6 else 0)
            ax.grid(axis="y", alpha=0.3)
        fig.suptitle("Repeatability: repeated frames about their mean (1 arcsec = 0.000278°)")
        fig.tight_layout()
        out.append(("Repeatability", _png(fig)))
        plt.close(fig)
    return out


def html_report(results: list[PoseResult], missing: list[str], measured_path: str, reference_path: str,
                tol_mm: float | None = None, tol_deg: float | None = None) -> str:
    esc = html.escape
    s = summary(results)
    head = "".join(f"<th>{a} ({u})</th>" for a, u in zip(AXES, UNITS))
    rows = []
    for r in results:
        for label, v, cls in (("reference", r.reference, ""), ("measured", r.measured, ""), ("error", r.error, "err")):
            first = f'<td rowspan="3" class="name">{esc(r.name)}<br><small>{r.n_frames} frame(s)</small></td>' if label == "reference" else ""
            cells = "".join(f"<td>{f.format(x)}</td>" for f, x in zip(_FMT, v))
            rows.append(f'<tr class="{cls}">{first}<td>{label}</td>{cells}</tr>')
    table = f"<table><tr><th>pose</th><th></th>{head}</tr>{''.join(rows)}</table>"
    rms = "".join(f"<td>{f.format(x)}</td>" for f, x in zip(_FMT, s["rms_error"]))
    mx = "".join(f"<td>{f.format(x)}</td>" for f, x in zip(_FMT, s["max_abs_error"]))
    stats = f"<table><tr><th></th>{head}</tr><tr><td>RMS error</td>{rms}</tr><tr><td>max |error|</td>{mx}</tr>"
    rep = [r for r in results if r.repeatability is not None]
    if rep:
        stats += "".join(f"<tr><td>repeatability {esc(r.name)} (n={r.n_frames})</td>"
                         + "".join(f"<td>{f.format(x)}</td>" for f, x in zip(_FMT, r.repeatability)) + "</tr>" for r in rep)
    stats += "</table>"
    images = "".join(f'<h2>{esc(t)}</h2><img alt="{esc(t)}" src="data:image/png;base64,{b}">' for t, b in plots(results, tol_mm, tol_deg))
    verdict = ""
    if tol_mm is not None and tol_deg is not None:
        bad = [r.name for r in results if r.distance_mm > tol_mm or r.angle_deg > tol_deg]
        verdict = (f"<p class='{'bad' if bad else 'good'}'>Tolerance {tol_mm:g} mm / {tol_deg:g}°: "
                   + (f"out of tolerance: {esc(', '.join(bad))}" if bad else "every pose within") + "</p>")
    note = f"<p>Reference poses not measured: {esc(', '.join(missing))}</p>" if missing else ""
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>photopose accuracy report</title>
<style>
body {{ font-family: sans-serif; margin: 2em; color: #222; }}
table {{ border-collapse: collapse; margin: 1em 0; font-variant-numeric: tabular-nums; }}
th, td {{ border: 1px solid #bbb; padding: 3px 8px; text-align: right; }}
td.name, td:nth-child(1) {{ text-align: left; }}
tr.err td {{ font-weight: bold; background: #f4f4f4; }}
.good {{ color: #176317; }} .bad {{ color: #a11; font-weight: bold; }}
img {{ max-width: 100%; }}
</style></head><body>
<h1>photopose accuracy report</h1>
<p>Measured <code>{esc(measured_path)}</code> against reference <code>{esc(reference_path)}</code>:
{s['n_poses']} pose(s), {s['n_frames']} frame(s). End poses W_from_M in W; error = measured − reference
(measured = mean of the frames at a pose); angles R = Rx(ω)·Ry(φ)·Rz(κ).
Position error RMS {s['rms_distance_mm']:.4f} mm (max {s['max_distance_mm']:.4f} mm),
attitude error RMS {s['rms_angle_deg']:.5f}° (max {s['max_angle_deg']:.5f}°).</p>
{verdict}
<h2>Per pose (layout of the seed's Table 1)</h2>
{table}
<h2>Summary</h2>
{stats}
<p>Repeatability (the seed's Eq. 17): per axis, the sample standard deviation of the frames at one pose
about their mean, σ = √(Σ(vᵢ − v̄)² / (n − 1)).</p>
{note}
{images}
</body></html>
"""
