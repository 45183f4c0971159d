"""Matching detections to ground truth (shared samples, rendered frames); used by the
detection tests and bench/bench_detection.py."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Match:
    errors: np.ndarray  # detected − true centre, px, one row per matched target
    wrong_ids: list = field(default_factory=list)  # (true id, reported id)
    unread_coded: list = field(default_factory=list)  # true ids of coded targets found without ID
    missed: list = field(default_factory=list)  # true ids not found
    false_positives_inside: list = field(default_factory=list)  # (x, y, id) of detections far from any target
    n_coded: int = 0
    n_decoded: int = 0


def match(det, truth: list[dict], shape: tuple[int, int], radius_px: float = 2.0, ignore_near_px: float = 60.0) -> Match:
    """Pairs each true target (dicts with id, coded, x, y) with the nearest detection within
    radius_px. A detection matching no target counts as a false positive unless it lies within
    ignore_near_px of the frame border (targets cut by the border are not in the truth)."""
    txy = np.array([[t["x"], t["y"]] for t in truth]).reshape(-1, 2)
    used = np.zeros(len(det), bool)
    m = Match(errors=np.zeros((0, 2)))
    errs = []
    for t, p in zip(truth, txy):
        if len(det) == 0:
            m.missed.append(t["id"])
            continue
        d = np.hypot(*(det.xy - p).T)
        i = int(np.argmin(d))
        if d[i] > radius_px or used[i]:
            m.missed.append(t["id"])
            continue
        used[i] = True
        errs.append(det.xy[i] - p)
        got = int(det.ids[i])
        if t["coded"]:
            m.n_coded += 1
            if got < 0:
                m.unread_coded.append(t["id"])
            elif got != t["id"]:
                m.wrong_ids.append((t["id"], got))
            else:
                m.n_decoded += 1
        elif got >= 0:
            m.wrong_ids.append((t["id"], got))
    m.errors = np.array(errs).reshape(-1, 2)
    h, w = shape
    for i in np.flatnonzero(~used):
        x, y = det.xy[i]
        if min(x, y, w - 1 - x, h - 1 - y) >= ignore_near_px:
            m.false_positives_inside.append((float(x), float(y), int(det.ids[i])))
    return m
