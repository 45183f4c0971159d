"""What the renderer draws besides targets: occluders (opaque, dark), glints (non-circular
bright shapes), cable ties (bright elongated bands) and background clutter (dim shapes).
Every shape is an image-space polygon rasterised with 8×8 supersampling; every target whose
pattern it touches (after a blur margin) is flagged in the truth."""

from __future__ import annotations

import math

import cv2
import numpy as np

_SS = 8
_SHIFT = 4


def _raster(poly: np.ndarray, H: int, W: int, sigma_px: float):
    """Area coverage of a polygon (K×2 px, pixel centres at integers), and the same blurred
    by the optics: (x0, y0, cov, blurred) over a patch with room for the blur, or None."""
    pad = int(math.ceil(3.5 * sigma_px)) + 1
    x0 = max(int(math.floor(poly[:, 0].min() + 0.5)) - pad, 0)
    y0 = max(int(math.floor(poly[:, 1].min() + 0.5)) - pad, 0)
    x1 = min(int(math.floor(poly[:, 0].max() + 0.5)) + pad, W - 1)
    y1 = min(int(math.floor(poly[:, 1].max() + 0.5)) + pad, H - 1)
    if x1 < x0 or y1 < y0:
        return None
    h, w = y1 - y0 + 1, x1 - x0 + 1
    canvas = np.zeros((h * _SS, w * _SS), np.uint8)
    # Supersample q covers [x0 − ½ + q/SS, x0 − ½ + (q+1)/SS): its centre is at q in canvas units.
    pts = ((poly - [x0 - 0.5, y0 - 0.5]) * _SS - 0.5) * (1 << _SHIFT)
    cv2.fillPoly(canvas, [np.round(pts).astype(np.int32)], 255, lineType=cv2.LINE_8, shift=_SHIFT)
    cov = cv2.resize(canvas.astype(np.float32) / 255.0, (w, h), interpolation=cv2.INTER_AREA)
    blurred = cv2.GaussianBlur(cov, (0, 0), sigma_px, borderType=cv2.BORDER_CONSTANT) if sigma_px > 0 else cov
    return x0, y0, cov, blurred


def _rect(centre, length, width, angle):
    c, s = math.cos(angle), math.sin(angle)
    ax, ay = np.array([c, s]) * length / 2, np.array([-s, c]) * width / 2
    return np.array([centre + ax + ay, centre - ax + ay, centre - ax - ay, centre + ax - ay])


def _rotate(poly, angle, centre):
    c, s = math.cos(angle), math.sin(angle)
    return (poly @ np.array([[c, s], [-s, c]])) + centre


def _glint_shape(rng: np.random.Generator, centre):
    kind = str(rng.choice(["bar", "hook", "triangle", "crescent", "star"]))
    ang = rng.uniform(0, 2 * np.pi)
    if kind == "bar":
        poly = _rect(centre, rng.uniform(8, 40), rng.uniform(1.5, 4.0), ang)
    elif kind == "hook":
        L1, L2, w = rng.uniform(8, 25), rng.uniform(4, 12), rng.uniform(1.5, 3.5)
        poly = _rotate(np.array([[0, 0], [L1, 0], [L1, L2], [L1 - w, L2], [L1 - w, w], [0, w]]) - [L1 / 2, w / 2], ang, centre)
    elif kind == "triangle":
        a, b = rng.uniform(6, 20), rng.uniform(2, 8)
        poly = _rotate(np.array([[-a / 2, -b / 2], [a / 2, 0.0], [-a / 2, b / 2]]), ang, centre)
    elif kind == "crescent":
        R = rng.uniform(4, 12)
        t = np.linspace(-0.8 * np.pi, 0.8 * np.pi, 24)
        outer = np.c_[np.cos(t), np.sin(t)] * R
        inner = (np.c_[np.cos(t), np.sin(t)] * 0.8 * R - [0.35 * R, 0])[::-1]
        poly = _rotate(np.r_[outer, inner], ang, centre)
    else:
        R = rng.uniform(4, 10)
        t = np.arange(10) * np.pi / 5
        rad = np.where(np.arange(10) % 2 == 0, R, 0.4 * R)
        poly = _rotate(np.c_[rad * np.cos(t), rad * np.sin(t)], ang, centre)
    return kind, poly


def _band(rng: np.random.Generator, W: int, H: int):
    """A cable tie: a bright band along a quadratic Bézier curve."""
    p0 = rng.uniform([0, 0], [W, H])
    L = rng.uniform(60, 300)
    a = rng.uniform(0, 2 * np.pi)
    p2 = p0 + L * np.array([math.cos(a), math.sin(a)])
    p1 = (p0 + p2) / 2 + rng.normal(0, 0.2 * L, 2)
    t = np.linspace(0, 1, 24)[:, None]
    curve = (1 - t) ** 2 * p0 + 2 * (1 - t) * t * p1 + t * t * p2
    tang = np.gradient(curve, axis=0)
    nrm = np.c_[-tang[:, 1], tang[:, 0]] / np.linalg.norm(tang, axis=1, keepdims=True)
    w = rng.uniform(3, 8) / 2
    return np.r_[curve + w * nrm, (curve - w * nrm)[::-1]]


def _clutter_shape(rng: np.random.Generator, centre):
    if rng.random() < 0.5:  # a screw head or rivet: small dim disc
        R = rng.uniform(3, 8)
        t = np.linspace(0, 2 * np.pi, 32, endpoint=False)
        return "disc", centre + R * np.c_[np.cos(t), np.sin(t)]
    return "plate", _rect(centre, rng.uniform(40, 400), rng.uniform(5, 120), rng.uniform(0, np.pi))


class _Touch:
    """Which targets' pattern supports a shape's coverage touches (with a blur margin)."""

    def __init__(self, support_of: dict, margin_px: int):
        self.support_of = support_of
        self.margin = margin_px
        self.kernel = np.ones((2 * margin_px + 1, 2 * margin_px + 1), np.uint8)

    def touched(self, x0, y0, cov) -> list:
        m = self.margin
        mask = cv2.copyMakeBorder((cov > 1e-3).astype(np.uint8), m, m, m, m, cv2.BORDER_CONSTANT, value=0)
        mask = cv2.dilate(mask, self.kernel).astype(bool)
        X0, Y0 = x0 - m, y0 - m
        h, w = mask.shape
        out = []
        for i, (tx, ty, sup) in self.support_of.items():
            th, tw = sup.shape
            ix0, iy0 = max(X0, tx), max(Y0, ty)
            ix1, iy1 = min(X0 + w, tx + tw), min(Y0 + h, ty + th)
            if ix1 > ix0 and iy1 > iy0 and (mask[iy0 - Y0:iy1 - Y0, ix0 - X0:ix1 - X0] & sup[iy0 - ty:iy1 - ty, ix0 - tx:ix1 - tx]).any():
                out.append(i)
        return out


def draw(signal: np.ndarray, frame, rng: np.random.Generator, records: list, support_of: dict, opts):
    H, W = signal.shape
    margin = int(math.ceil(3 * opts.blur_sigma_px)) + 1
    touch = _Touch(support_of, margin)
    hidden, overlaid, truth = {}, {}, []

    def add(kind, poly, level, flags, replace=False):
        r = _raster(poly, H, W, opts.blur_sigma_px)
        if r is None:
            return
        x0, y0, cov, blurred = r
        h, w = cov.shape
        view = signal[y0:y0 + h, x0:x0 + w]
        if replace:
            view *= 1 - blurred
        view += np.float32(level) * blurred
        for i in touch.touched(x0, y0, cov):
            flags[i] = True
        truth.append({"kind": kind, "polygon": np.asarray(poly, dtype=float).round(3).tolist(), "level": float(level)})

    def free_spot(extent):
        """A centre where a shape of radius `extent` touches no target (or a random one)."""
        for _ in range(40):
            c = rng.uniform([0, 0], [W, H])
            box = (c[0] - extent - margin, c[1] - extent - margin, c[0] + extent + margin, c[1] + extent + margin)
            if not any(box[0] < tx + s.shape[1] and tx < box[2] and box[1] < ty + s.shape[0] and ty < box[3]
                       for tx, ty, s in support_of.values()):
                return c
        return c

    for _ in range(opts.clutter):
        kind, poly = _clutter_shape(rng, np.zeros(2))
        extent = np.abs(poly).max()
        add(kind, poly + free_spot(extent), rng.uniform(0.01, 0.08), overlaid)

    for poly in opts.occluder_polygons:
        add("occluder", np.asarray(poly, dtype=float), opts.occluder_level, hidden, replace=True)
    candidates = [rec for rec in records if rec["in_frame"]]
    for rec in (rng.permutation(candidates)[: opts.occluders] if candidates else []):
        R = rec["radius_px"] * (3.0 if rec["coded"] else 2.0)
        width = rng.uniform(0.6, 2.0) * R
        edge = rng.uniform(-0.5, 0.9) * R  # distance of the bar's near edge from the centre
        a = rng.uniform(0, 2 * np.pi)
        nrm = np.array([math.cos(a), math.sin(a)])
        centre = np.array([rec["x"], rec["y"]]) + (edge + width / 2) * nrm
        add("occluder", _rect(centre, rng.uniform(4, 10) * R, width, a + np.pi / 2), opts.occluder_level, hidden, replace=True)

    for _ in range(opts.glints):
        kind, poly = _glint_shape(rng, np.zeros(2))
        add("glint:" + kind, poly + free_spot(np.abs(poly).max()), rng.uniform(*opts.glint_level), overlaid)
    for _ in range(opts.cable_ties):
        add("cable_tie", _band(rng, W, H), rng.uniform(0.3, 1.0), overlaid)
    return hidden, overlaid, truth
