"""Mock renderer: frames of a target field with exact ground truth (docs/renderer.md).

    render_frame(camera_dict, W_from_P, scene, *, seed=0, **options) -> Rendered(image, truth)

Each target is drawn by inverse mapping: the pixel corners of a patch around it go through
the camera model's exact inverse (pixel → ray), are intersected with the target's plane and
expressed in the target's face coordinates, where the pattern (SPEC.md §3) is evaluated.
Pixels whose corners do not all agree (and their neighbours) are supersampled S×S, with the
face coordinates interpolated bilinearly inside the pixel (the map's curvature over one pixel
is far below 1e-4 px). So the image holds the area coverage of each pixel; then come
overlays (occluders, glints, cable ties, clutter), optical blur, shading, sensor noise,
gain, saturation and quantisation.
"""

from __future__ import annotations

import dataclasses
import math
from collections import OrderedDict
from dataclasses import dataclass

import cv2
import numpy as np

from photopose import Pose
from photopose_mocks import _overlays
from photopose_mocks.camera_model import CameraModel
from photopose_mocks.scenes import Scene, code_bits


@dataclass(frozen=True)
class RenderOptions:
    """Every option of render_frame, with its default. Levels are fractions of full scale
    at gain 1 (0.85 ≈ 217 DN in 8 bits)."""

    supersample: int = 2  # S: S×S samples in every pixel near an edge, each integrated over its cell
    blur_sigma_px: float = 0.72  # Gaussian optical blur (on top of the pixel's own area)
    peak: float = 0.85  # plateau of a nominal target: head-on, on the optical axis (at reference_distance_mm)
    reference_distance_mm: float = 1100.0
    distance_falloff: bool = False  # retro return ∝ (reference_distance / distance)²; off: exposure set for the distance
    retro_exponent: float = 0.5  # brightness ∝ cos(incidence angle) ** retro_exponent
    retro_cutoff_deg: float = 75.0  # no retro return beyond this incidence angle
    flash_falloff: float = 0.2  # ring-flash irradiance lost at the frame corner (quadratic in radius)
    vignetting: float = 0.15  # lens vignetting lost at the frame corner (quadratic in radius)
    background: float = 0.047  # background (black level + ambient) at the image centre
    background_slope: tuple = (0.018, 0.0)  # background change across the full width, height
    surface: float = 0.0  # diffuse return of the surface around the targets, lit and shaded like them; their stickers hide it
    full_well_e: float = 17000.0  # electrons at full scale (gain 1): sets the shot noise
    read_noise_e: float = 100.0
    gain: float = 1.0
    bit_depth: int = 8  # 8 → uint8; 10, 12, 16 → uint16
    noise: bool = True
    edge_margin_px: float = 1.0  # a pattern closer than this to the frame border is not fully visible
    occluders: int = 0  # random dark bars, each partly hiding a random fully visible target
    occluder_polygons: tuple = ()  # explicit occluders: polygons (K×2, px)
    occluder_level: float = 0.01
    glints: int = 0  # random non-circular bright shapes (bars, hooks, triangles, crescents)
    glint_level: tuple = (0.5, 1.4)
    cable_ties: int = 0  # random bright elongated curved bands
    clutter: int = 0  # random dim background structures (plates, edges, screw heads)

    def check(self) -> None:
        def need(cond, what):
            if not cond:
                raise ValueError(f"render option {what}")

        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) or (isinstance(v, int) and not isinstance(v, bool)):
                need(math.isfinite(v), f"{f.name} must be finite, got {v!r}")
        need(isinstance(self.supersample, int) and 1 <= self.supersample <= 32, f"supersample must be an int in 1..32, got {self.supersample!r}")
        need(0 <= self.blur_sigma_px <= 10, f"blur_sigma_px must be in [0, 10], got {self.blur_sigma_px!r}")
        need(self.peak >= 0, f"peak must be ≥ 0, got {self.peak!r}")
        need(self.reference_distance_mm > 0, "reference_distance_mm must be > 0")
        need(self.retro_exponent >= 0, "retro_exponent must be ≥ 0")
        need(0 < self.retro_cutoff_deg <= 90, "retro_cutoff_deg must be in (0, 90]")
        need(0 <= self.flash_falloff < 1, "flash_falloff must be in [0, 1)")
        need(0 <= self.vignetting < 1, "vignetting must be in [0, 1)")
        need(self.background >= 0, "background must be ≥ 0")
        need(self.surface >= 0, "surface must be ≥ 0")
        need(len(self.background_slope) == 2 and all(math.isfinite(s) for s in self.background_slope), "background_slope must be 2 finite numbers")
        need(self.full_well_e > 0, "full_well_e must be > 0")
        need(self.read_noise_e >= 0, "read_noise_e must be ≥ 0")
        need(self.gain > 0, "gain must be > 0")
        need(self.bit_depth in (8, 10, 12, 16), f"bit_depth must be 8, 10, 12 or 16, got {self.bit_depth!r}")
        need(isinstance(self.noise, bool), "noise must be a bool")
        need(isinstance(self.distance_falloff, bool), "distance_falloff must be a bool")
        need(self.edge_margin_px >= 0, "edge_margin_px must be ≥ 0")
        for name in ("occluders", "glints", "cable_ties", "clutter"):
            v = getattr(self, name)
            need(isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 1000, f"{name} must be an int in 0..1000, got {v!r}")
        for poly in self.occluder_polygons:
            p = np.asarray(poly, dtype=float)
            need(p.ndim == 2 and p.shape[1] == 2 and len(p) >= 3 and np.isfinite(p).all(), "occluder_polygons must be K×2 (K ≥ 3) pixel arrays")
        need(len(self.glint_level) == 2 and 0 <= self.glint_level[0] <= self.glint_level[1], "glint_level must be (low, high), 0 ≤ low ≤ high")
        need(self.occluder_level >= 0, "occluder_level must be ≥ 0")


_OPTION_NAMES = tuple(f.name for f in dataclasses.fields(RenderOptions))


def make_options(**options) -> RenderOptions:
    """RenderOptions from keywords; an unknown option raises TypeError, a bad value ValueError."""
    unknown = sorted(set(options) - set(_OPTION_NAMES))
    if unknown:
        raise TypeError(f"unknown render option(s) {', '.join(unknown)}; known: {', '.join(_OPTION_NAMES)}")
    opts = RenderOptions(**options)
    opts.check()
    return opts


@dataclass
class Rendered:
    image: np.ndarray  # H×W uint8 / uint16
    truth: dict  # JSON-ready: see docs/renderer.md

    def _col(self, key, dtype):
        return np.array([t[key] for t in self.truth["targets"]], dtype=dtype)

    @property
    def ids(self) -> np.ndarray:
        return self._col("id", np.int64)

    @property
    def xy(self) -> np.ndarray:
        return self._col("x", np.float64)[:, None] * [1, 0] + self._col("y", np.float64)[:, None] * [0, 1] if self.truth["targets"] else np.zeros((0, 2))

    @property
    def fully_visible(self) -> np.ndarray:
        return self._col("fully_visible", bool)

    @property
    def coded(self) -> np.ndarray:
        return self._col("coded", bool)


def _as_pose(W_from_P) -> Pose:
    if isinstance(W_from_P, Pose):
        return W_from_P
    if isinstance(W_from_P, tuple) and len(W_from_P) == 2:
        return Pose(np.asarray(W_from_P[0], dtype=float), np.asarray(W_from_P[1], dtype=float))
    m = np.asarray(W_from_P, dtype=float)
    if m.shape in ((3, 4), (4, 4)):
        return Pose.from_matrix(m[:3], tol=1e-6)
    raise ValueError("W_from_P must be a photopose.Pose, an (R, t) tuple or a 3×4/4×4 matrix")


def _pattern(a, b, coded: bool, bits_arr: np.ndarray):
    """Reflectance (0/1) at face coordinates (a, b) in units of the dot radius."""
    rho2 = a * a + b * b
    value = (rho2 < 1.0).astype(np.float32)
    if coded:
        ring = (rho2 >= 4.0) & (rho2 < 9.0)
        if ring.any():
            n = len(bits_arr)
            theta = np.arctan2(b[ring], a[ring])  # from u towards v: counter-clockwise on the face
            k = np.floor(theta * (n / (2 * np.pi))).astype(np.int64) % n
            value[ring] = bits_arr[k]
    return value


def _phi(z):
    """Standard normal CDF, vectorised (Abramowitz & Stegun 7.1.26: |error| < 1.5e-7)."""
    x = np.abs(z) * (1 / math.sqrt(2))
    t = 1 / (1 + 0.3275911 * x)
    poly = t * (0.254829592 + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027 + t * 1.061405429))))
    half_erfc = 0.5 * poly * np.exp(-x * x)
    return np.where(z >= 0, 1 - half_erfc, half_erfc)


def _blurred_pattern(a, b, jac, sigma_px: float, coded: bool, bits_arr):
    """Reflectance at sub-pixel samples after a Gaussian blur of σ = sigma_px, with every
    edge taken as locally straight: a step at signed distance d (px, positive inside)
    becomes Φ(d/σ); a band between parallel edges Φ(d₁/σ) + Φ(d₂/σ) − 1; a sector corner
    (radial edge ⟂ arc) the product, exact for a separable Gaussian. Distances go from face
    units to pixels through the local Jacobian `jac` = ∂(a, b)/∂(x, y).

    Blurring before the pixel integration (as the optics do) instead of blurring pixel
    values afterwards matters: box-sampling a sharp dot leaves a ~1e-3 px centroid bias that
    a later discrete blur cannot remove; the optics' blur removes it."""
    ax, ay, bx, by = jac
    rho = np.sqrt(a * a + b * b) + 1e-12
    inv_sigma = 1.0 / sigma_px

    def px_dist(dist_face, na, nb):
        g = np.hypot(ax * na + bx * nb, ay * na + by * nb)  # face units per px along the normal
        return dist_face / np.maximum(g, 1e-12)

    na, nb = a / rho, b / rho
    ppf = px_dist(1.0, na, nb)  # px per face unit, radially
    # A blurred circle of radius R px is the straight-edge profile moved inwards by σ²/2R
    # (outwards for the concave inner edge of the ring), which keeps its integral πR².
    s2 = 0.5 * sigma_px * sigma_px / ppf
    value = _phi(((1.0 - rho) * ppf - s2) * inv_sigma)
    if coded:
        band = _phi(((rho - 2.0) * ppf + s2 / 2.0) * inv_sigma) + _phi(((3.0 - rho) * ppf - s2 / 3.0) * inv_sigma) - 1.0
        ring = band > 1e-7
        if ring.any():
            n = len(bits_arr)
            step = 2 * np.pi / n
            a_r, b_r, rho_r = a[ring], b[ring], rho[ring]
            axr, ayr, bxr, byr = (np.broadcast_to(j, a.shape)[ring] for j in jac)
            t = np.mod(np.arctan2(b_r, a_r), 2 * np.pi) / step  # from u towards v: counter-clockwise on the face
            k = np.floor(t).astype(np.int64) % n
            frac = t - np.floor(t)
            to_end = frac >= 0.5
            nbr = np.where(to_end, (k + 1) % n, (k - 1) % n)
            theta_b = np.where(to_end, k + 1, k) * step
            dist = rho_r * np.sin(np.where(to_end, 1.0 - frac, frac) * step)  # to the nearest radial edge
            sn, cs = -np.sin(theta_b), np.cos(theta_b)
            g = np.hypot(axr * sn + bxr * cs, ayr * sn + byr * cs)
            w = _phi(dist / np.maximum(g, 1e-12) * inv_sigma)
            value[ring] += band[ring] * (bits_arr[k] * w + bits_arr[nbr] * (1.0 - w))
    return value


class _Frame:
    """Geometry shared by the drawing steps of one frame."""

    def __init__(self, cam: CameraModel, pose: Pose, opts: RenderOptions):
        self.cam, self.opts = cam, opts
        self.H, self.W = cam.height, cam.width
        R = np.asarray(pose.R)
        self.R_PW = R.T
        self.t_PW = -R.T @ np.asarray(pose.t)
        self.centre_px = np.array([(self.W - 1) / 2, (self.H - 1) / 2])
        self.half_diag = math.hypot(self.W / 2, self.H / 2)

    def radial2(self, xy):
        d = (np.asarray(xy) - self.centre_px) / self.half_diag
        return (d * d).sum(-1)


_TILE = 64
_ray_tiles: OrderedDict = OrderedDict()  # camera key → {(tile_y, tile_x): rays}


def _corner_rays(cam: CameraModel, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    """Rays (X/Z, Y/Z) of the pixel corners (x − ½, y − ½) for x in x0…x1+1, y in y0…y1+1.

    The inverse camera map costs several Newton steps per point, so it is computed once per
    camera in tiles of 64×64 corners on first use and kept (a few cameras, ≤ 80 MB each):
    frames after the first reuse it."""
    key = (cam.model, cam.width, cam.height, tuple(sorted(cam.p.items())))
    tiles = _ray_tiles.get(key)
    if tiles is None:
        tiles = _ray_tiles[key] = {}
        while len(_ray_tiles) > 3:
            _ray_tiles.popitem(last=False)
    else:
        _ray_tiles.move_to_end(key)
    out = np.empty((y1 - y0 + 2, x1 - x0 + 2, 2))
    for ty in range(y0 // _TILE, (y1 + 1) // _TILE + 1):
        for tx in range(x0 // _TILE, (x1 + 1) // _TILE + 1):
            tile = tiles.get((ty, tx))
            if tile is None:
                gx, gy = np.meshgrid(np.arange(tx * _TILE, (tx + 1) * _TILE) - 0.5, np.arange(ty * _TILE, (ty + 1) * _TILE) - 0.5)
                tile = tiles[(ty, tx)] = cam.rays(np.stack([gx, gy], axis=-1))
            ya, yb = max(y0, ty * _TILE), min(y1 + 2, (ty + 1) * _TILE)
            xa, xb = max(x0, tx * _TILE), min(x1 + 2, (tx + 1) * _TILE)
            out[ya - y0:yb - y0, xa - x0:xb - x0] = tile[ya - ty * _TILE:yb - ty * _TILE, xa - tx * _TILE:xb - tx * _TILE]
    return out


def _target_patch(frame: _Frame, C, n, u, v, r, coded, bits_arr, outer_units):
    """Coverage of one target over its bounding patch: (x0, y0, coverage, support) or None."""
    cam, opts = frame.cam, frame.opts
    ang = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    rim = C + (outer_units * r) * (np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v)
    if (rim[:, 2] <= 1e-6).any():
        return None
    rim_px = cam.project(rim)
    if not np.isfinite(rim_px).all():
        return None
    S = opts.supersample
    # The blur acts on the continuous image, convolved with the sample's own cell.
    sigma = math.sqrt(opts.blur_sigma_px ** 2 + 1.0 / (12 * S * S))
    m = int(math.ceil(3.5 * sigma))  # the blurred pattern reaches 3.5σ beyond its edges
    x0 = max(int(math.floor(rim_px[:, 0].min())) - m - 2, 0)
    y0 = max(int(math.floor(rim_px[:, 1].min())) - m - 2, 0)
    x1 = min(int(math.ceil(rim_px[:, 0].max())) + m + 2, frame.W - 1)
    y1 = min(int(math.ceil(rim_px[:, 1].max())) + m + 2, frame.H - 1)
    if x1 < x0 or y1 < y0:
        return None
    # Pixel corners (x − ½, y − ½) → rays → the target's plane → face coordinates (a, b) / r.
    xn = _corner_rays(cam, x0, y0, x1, y1)
    d = np.concatenate([xn, np.ones(xn.shape[:-1] + (1,))], axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (n @ C) / (d @ n)
    s = np.where(s > 0, s, np.nan)
    rel = s[..., None] * d - C
    A = (rel @ u) / r
    B = (rel @ v) / r
    A = np.where(np.isfinite(A), A, 1e3)
    B = np.where(np.isfinite(B), B, 1e3)
    corner = _pattern(A, B, coded, bits_arr)
    h, w = y1 - y0 + 1, x1 - x0 + 1
    c00, c01, c10, c11 = corner[:-1, :-1], corner[:-1, 1:], corner[1:, :-1], corner[1:, 1:]
    edge = (c00 != c01) | (c00 != c10) | (c00 != c11)
    cov = c00.copy()
    radius_px = np.abs(rim_px - rim_px.mean(0)).max() / outer_units
    if radius_px < 2.0:
        edge[:] = True  # a tiny target may fall between corners: sample every pixel
    else:
        edge = cv2.dilate(edge.astype(np.uint8), np.ones((2 * m + 1, 2 * m + 1), np.uint8)).astype(bool)
    py, px = np.nonzero(edge)
    if len(py):
        f = ((np.arange(S) + 0.5) / S).astype(np.float32)
        fy, fx = (g.ravel()[None, :] for g in np.meshgrid(f, f, indexing="ij"))

        def interp(G):
            g00, g01, g10, g11 = (G[py + dy, px + dx][:, None] for dy, dx in ((0, 0), (0, 1), (1, 0), (1, 1)))
            return g00 + (g01 - g00) * fx + (g10 - g00) * fy + (g11 - g10 - g01 + g00) * (fx * fy)

        def d_dx(G):
            return 0.5 * (G[py, px + 1] - G[py, px] + G[py + 1, px + 1] - G[py + 1, px])[:, None]

        def d_dy(G):
            return 0.5 * (G[py + 1, px] - G[py, px] + G[py + 1, px + 1] - G[py, px + 1])[:, None]

        # float32 from here: face coordinates to ~1e-7 r are plenty for coverage, twice as fast.
        A32, B32 = A.astype(np.float32), B.astype(np.float32)
        jac = (d_dx(A32), d_dy(A32), d_dx(B32), d_dy(B32))
        cov[py, px] = _blurred_pattern(interp(A32), interp(B32), jac, sigma, coded, bits_arr).mean(axis=1)
    rho2 = A * A + B * B
    inside = rho2 < outer_units * outer_units
    support = inside[:-1, :-1] | inside[:-1, 1:] | inside[1:, :-1] | inside[1:, 1:]  # touches the pattern
    Ac = 0.25 * (A[:-1, :-1] + A[:-1, 1:] + A[1:, :-1] + A[1:, 1:])
    Bc = 0.25 * (B[:-1, :-1] + B[:-1, 1:] + B[1:, :-1] + B[1:, 1:])
    rho_c = np.sqrt(Ac * Ac + Bc * Bc)
    core = rho_c < outer_units  # pixel centre on the pattern

    def sticker():
        """Blurred coverage of the whole sticker (ρ < outer), at pixel centres: what this
        target hides of a target behind it."""
        scale = np.hypot(A[:-1, 1:] - A[:-1, :-1], B[:-1, 1:] - B[:-1, :-1])  # face units per px, roughly
        return _phi((outer_units - rho_c) / np.maximum(scale, 1e-12) / sigma).astype(np.float32)

    assert cov.shape == (h, w)
    return x0, y0, cov, support, core, sticker


def _hidden_by_targets(core_of: dict, dist: np.ndarray) -> list:
    """(far, near) index pairs: a nearer target's pattern overlaps the farther one's
    (pixel centres on both)."""
    idx = list(core_of)
    if len(idx) < 2:
        return []
    box = np.array([[x0, y0, x0 + c.shape[1], y0 + c.shape[0]] for x0, y0, c in (core_of[i] for i in idx)])
    overlap = (box[:, None, :2] < box[None, :, 2:]).all(-1) & (box[None, :, :2] < box[:, None, 2:]).all(-1)
    hidden = []
    for a, b in zip(*np.nonzero(np.triu(overlap, 1))):
        i, j = idx[a], idx[b]
        (ix, iy, ic), (jx, jy, jc) = core_of[i], core_of[j]
        x0, y0 = max(ix, jx), max(iy, jy)
        x1, y1 = min(ix + ic.shape[1], jx + jc.shape[1]), min(iy + ic.shape[0], jy + jc.shape[0])
        if x1 > x0 and y1 > y0 and (ic[y0 - iy:y1 - iy, x0 - ix:x1 - ix] & jc[y0 - jy:y1 - jy, x0 - jx:x1 - jx]).any():
            hidden.append((i, j) if dist[i] > dist[j] else (j, i))
    return hidden


def render_frame(camera: dict, W_from_P, scene: Scene, *, seed: int = 0, **options) -> Rendered:
    """Renders one frame of `scene` seen by `camera` (SPEC camera JSON dict) at W_from_P."""
    opts = make_options(**options)
    if not isinstance(scene, Scene):
        raise TypeError(f"scene must be a photopose_mocks.scenes.Scene, got {type(scene).__name__}")
    cam = CameraModel.from_dict(camera)
    pose = _as_pose(W_from_P)
    rng = np.random.default_rng(seed)
    frame = _Frame(cam, pose, opts)
    H, W = frame.H, frame.W

    C = scene.centres @ frame.R_PW.T + frame.t_PW
    N = scene.normals @ frame.R_PW.T
    U = scene.u_axes @ frame.R_PW.T
    V = np.cross(N, U)
    outer = np.where(scene.coded, 3.0, 2.0)
    dist = np.linalg.norm(C, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos_inc = -(N * C).sum(1) / dist
    centre_px = cam.project(C)

    signal = np.zeros((H, W), np.float32)
    if opts.surface > 0:  # under the targets, so that their stickers hide it
        y, x = np.mgrid[0:H, 0:W].astype(np.float32)
        rr = frame.radial2(np.stack([x, y], -1))
        signal += (opts.surface * (1 - opts.flash_falloff * rr) * (1 - opts.vignetting * rr)).astype(np.float32)
    support_of, core_of = {}, {}
    records = []
    ang = np.linspace(0, 2 * np.pi, 32, endpoint=False)  # rim samples of each target
    for i in np.argsort(-dist):  # far to near, so a raised target hides what is behind it
        if C[i, 2] <= 0 or cos_inc[i] <= 0 or not np.isfinite(centre_px[i]).all():
            continue
        bits_arr = code_bits(scene.ids[i], scene.bits).astype(np.float32) if scene.coded[i] else None
        patch = _target_patch(frame, C[i], N[i], U[i], V[i], scene.radius_mm[i], bool(scene.coded[i]), bits_arr, outer[i])
        if patch is None:
            continue
        x0, y0, cov, support, core, sticker = patch
        inc_deg = math.degrees(math.acos(min(1.0, cos_inc[i])))
        level = opts.peak * scene.reflectivity[i]
        level *= cos_inc[i] ** opts.retro_exponent if inc_deg < opts.retro_cutoff_deg else 0.0
        if opts.distance_falloff:
            level *= (opts.reference_distance_mm / dist[i]) ** 2
        rr = frame.radial2(centre_px[i])
        # Shading is evaluated at the target's centre and held constant over it, so it does
        # not move the centroid away from the truth (see docs/renderer.md).
        level *= (1 - opts.flash_falloff * rr) * (1 - opts.vignetting * rr)
        h, w = cov.shape
        view = signal[y0:y0 + h, x0:x0 + w]
        if view.any():
            view *= 1 - sticker()
        view += (level * cov).astype(np.float32)
        support_of[i] = (x0, y0, support)
        core_of[i] = (x0, y0, core)
        rim = np.cos(ang)[:, None] * U[i] + np.sin(ang)[:, None] * V[i]  # unit circle in the target's plane
        dot_rim = cam.project(C[i] + scene.radius_mm[i] * rim)
        out_rim = cam.project(C[i] + outer[i] * scene.radius_mm[i] * rim)
        m = opts.edge_margin_px
        in_frame = bool((out_rim[:, 0] >= -0.5 + m).all() and (out_rim[:, 0] <= W - 0.5 - m).all()
                        and (out_rim[:, 1] >= -0.5 + m).all() and (out_rim[:, 1] <= H - 0.5 - m).all())
        records.append(dict(index=i, id=int(scene.ids[i]), coded=bool(scene.coded[i]), x=float(centre_px[i, 0]), y=float(centre_px[i, 1]),
                            in_frame=in_frame, radius_px=float(np.linalg.norm(dot_rim - centre_px[i], axis=1).mean()),
                            distance_mm=float(dist[i]), incidence_deg=inc_deg, level=float(level)))

    # Background: black level plus ambient light, not shaded by the flash or the lens, with a
    # linear gradient (as in the shared samples).
    sx, sy = opts.background_slope
    signal += (opts.background + sx * (np.arange(W) / W - 0.5)).astype(np.float32)[None, :]
    signal += (sy * (np.arange(H) / H - 0.5)).astype(np.float32)[:, None]
    hidden, overlaid, overlay_truth = _overlays.draw(signal, frame, rng, records, support_of, opts)
    behind = {}
    for far, near in _hidden_by_targets(core_of, dist):
        behind.setdefault(far, []).append(int(scene.ids[near]))
    records.sort(key=lambda rec: rec["index"])

    image = _sensor(signal, rng, opts)

    max_dn = 2 ** opts.bit_depth - 1
    targets = []
    for rec in records:
        i = rec.pop("index")
        rec["occluded_by"] = sorted(behind.get(i, []))
        rec["occluded"] = bool(hidden.get(i, False)) or bool(rec["occluded_by"])
        rec["overlaid"] = bool(overlaid.get(i, False))
        rec["fully_visible"] = rec["in_frame"] and not rec["occluded"] and not rec["overlaid"]
        rec["peak_dn"] = rec.pop("level") * opts.gain * max_dn
        rec["saturated"] = rec["peak_dn"] >= max_dn
        targets.append(rec)
    truth = {
        "bits": int(scene.bits),
        "seed": int(seed),
        "camera": dict(camera),
        "pose_W_from_P": {"R": np.asarray(pose.R).tolist(), "t": np.asarray(pose.t).tolist(), "omega_phi_kappa_deg": np.asarray(pose.opk())[3:].tolist()},
        "targets": targets,
        "overlays": overlay_truth,
        "options": dataclasses.asdict(opts),
    }
    truth["options"]["occluder_polygons"] = [np.asarray(p, dtype=float).tolist() for p in opts.occluder_polygons]
    return Rendered(image, truth)


def _sensor(signal: np.ndarray, rng: np.random.Generator, opts: RenderOptions) -> np.ndarray:
    """Electrons with shot and read noise → DN with gain, saturation and quantisation."""
    fw = np.float32(opts.full_well_e)
    e = np.maximum(signal, 0, out=signal)
    e *= fw
    if opts.noise:
        # Poisson shot noise in its Gaussian limit plus read noise. cv2.randn, seeded from the
        # frame's generator, is 5× faster than numpy's normals on a 5 MP frame.
        sd = cv2.sqrt(e + np.float32(opts.read_noise_e) ** 2)
        z = np.empty_like(e)
        cv2.setRNGSeed(int(rng.integers(0, 2**31 - 1)))
        cv2.randn(z, 0.0, 1.0)
        sd *= z
        e += sd
    max_dn = 2 ** opts.bit_depth - 1
    e *= np.float32(opts.gain * max_dn / opts.full_well_e)
    np.clip(e, 0, max_dn, out=e)
    np.rint(e, out=e)
    return e.astype(np.uint8 if opts.bit_depth == 8 else np.uint16)
