"""Matching detections to ground truth (shared samples, rendered frames); used by the
detection tests and bench/bench_detection.py."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


# The benchmark's rows (bench/bench_detection.py): row k renders seeds S + 1000 k with these
# overlays; the tests' frames are named by their row.
ROW_1 = dict(occluders=3, glints=4, cable_ties=2)
ROW_2 = dict(occluders=12, glints=8, cable_ties=4)
ROWS = [("none", {}), ("3 occluders, 4 glints, 2 cable ties", ROW_1), ("12 occluders, 8 glints, 4 cable ties", ROW_2)]


@dataclass
class Match:
    errors: np.ndarray  # detected − true centre, px, one row per matched target
    wrong_ids: list = field(default_factory=list)  # (true id, reported id)
    unread_coded: list = field(default_factory=list)  # true ids of coded targets found without ID
    decoded: list = field(default_factory=list)  # true ids of coded targets found with their ID
    missed: list = field(default_factory=list)  # true ids not found
    false_positives_inside: list = field(default_factory=list)  # (x, y, id) of detections far from any target
    n_coded: int = 0

    @property
    def n_decoded(self) -> int:
        return len(self.decoded)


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
                m.decoded.append(t["id"])
        elif got >= 0:
            m.wrong_ids.append((t["id"], got))
    m.errors = np.array(errs).reshape(-1, 2)
    h, w = shape
    for i in np.flatnonzero(~used):
        x, y = det.xy[i]
        if min(x, y, w - 1 - x, h - 1 - y) >= ignore_near_px:
            m.false_positives_inside.append((float(x), float(y), int(det.ids[i])))
    return m


@dataclass
class RenderedStats:
    frames: int = 0
    errors: list = field(default_factory=list)
    wrong_ids: list = field(default_factory=list)  # (frame, true id, reported id)
    unread: list = field(default_factory=list)  # (frame, id) fully visible coded, r >= 4 px, no ID
    false_positives: list = field(default_factory=list)  # (frame, x, y, id)
    n_coded: int = 0  # fully visible coded targets with r >= 4 px
    n_decoded: int = 0
    n_occluded_coded: int = 0
    decoded_partly_hidden: list = field(default_factory=list)  # (frame, id) right IDs of targets not fully visible
    n_visible: int = 0  # fully visible targets (the rows of errors are the ones found)
    detect_ms: list = field(default_factory=list)

    @property
    def n_lost(self) -> int:
        """Fully visible targets not found."""
        return self.n_visible - sum(len(e) for e in self.errors)

    @property
    def rms_px(self) -> float:
        e = np.vstack(self.errors) if self.errors else np.zeros((0, 2))
        return float(np.sqrt((e**2).sum(axis=1).mean())) if len(e) else float("nan")


def rendered_frame(seed: int, *, bits: int = 14, **render_options):
    """The frame of `seed` as evaluate_rendered renders it: a sample-like field of `bits`-sector
    rings seen from a random pose, blur σ 0.6–0.9 px. Returns (Rendered, Scene, W_from_P)."""
    from photopose_mocks import render, scenes

    rng = np.random.default_rng(seed)
    n_coded = min(50, len(scenes.valid_codes(bits)))
    scene = scenes.sample_like_field(seed=seed, bits=bits, n_coded=n_coded, n_plain=120 - n_coded)
    W_from_P = scenes.random_view(rng, scene)
    frame = render.render_frame(scenes.sample_camera(), W_from_P, scene, seed=seed,
                                blur_sigma_px=float(rng.uniform(0.6, 0.9)), **render_options)
    return frame, scene, W_from_P


def evaluate_rendered(seeds, *, bits: int = 14, field_codes: bool = False, **render_options) -> RenderedStats:
    """Renders a sample-like field from a random pose per seed (blur σ 0.6–0.9 px) and scores
    photopose.detect against the truth: centres of fully visible targets, IDs of every target
    (occluded or cut ones must not get a wrong ID), detections far from any target. With
    `field_codes` the detector is given the field's codes (known_codes), as from a field file.
    The field's rings have `bits` sectors: 50 coded targets, or all the valid codes there are
    (13 for 8 bits, 42 for 10), and plain ones to 120 targets."""
    import time

    import photopose

    stats = RenderedStats()
    for seed in seeds:
        r, scene, _ = rendered_frame(seed, bits=bits, **render_options)
        t0 = time.perf_counter()
        known = [int(i) for i in scene.ids[scene.coded]] if field_codes else None
        det = photopose.detect(r.image, bits=bits, known_codes=known)
        stats.detect_ms.append(1e3 * (time.perf_counter() - t0))
        targets = r.truth["targets"]
        visible = [t for t in targets if t["fully_visible"]]
        stats.errors.append(match(det, visible, r.image.shape).errors)
        stats.n_visible += len(visible)
        everything = match(det, targets, r.image.shape)
        stats.wrong_ids += [(seed, *w) for w in everything.wrong_ids]
        visible_ids = {t["id"] for t in visible}
        stats.decoded_partly_hidden += [(seed, i) for i in everything.decoded if i not in visible_ids]
        stats.false_positives += [(seed, *p) for p in everything.false_positives_inside]
        big = [t for t in visible if t["coded"] and t["radius_px"] >= 4.0]
        m = match(det, big, r.image.shape)
        stats.n_coded += len(big)
        stats.n_decoded += m.n_decoded
        stats.unread += [(seed, i) for i in m.unread_coded + m.missed]
        stats.n_occluded_coded += sum(1 for t in targets if t["coded"] and t["occluded"])
        stats.frames += 1
    return stats
