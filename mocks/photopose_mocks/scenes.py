"""Target fields with exact 3D truth, and the scenes built from them (SPEC.md §3).

A target is a flat retro-reflective sticker with its own centre, face normal n (pointing
out of the face, towards a viewer) and in-face axis u; v = n × u, so (u, v, n) is
right-handed and "from u towards v" is counter-clockwise as seen looking at the face.
Ring-coded targets (Schneider type), in units of the dot radius r: bright dot ρ < r, dark
annulus r…2r, code ring 2r…3r with N sectors, dark outside 3r. Bit k covers the angles
[k, k+1)·360°/N from u towards v. Plain targets: a bright dot of radius r on dark ground
(the sticker's dark ground is taken to reach 2r).
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass, field, replace

import numpy as np

from photopose import Pose
from photopose.handeye import tracker_sigma_mm
from photopose.io import PointSet, TargetField, write_field as _io_write_field, write_points as _io_write_points

PLAIN_ID_BASE = 100000
"""Plain targets get ids ≥ this (above every code value for N ≤ 16, as in the shared samples)."""


# --- codes ----------------------------------------------------------------------------------
def _check_bits(bits: int) -> None:
    if isinstance(bits, bool) or not isinstance(bits, (int, np.integer)) or bits % 2 or not 8 <= bits <= 20:
        raise ValueError(f"bits must be an even integer in 8..20, got {bits!r}")


@functools.lru_cache(maxsize=None)
def _valid_codes(bits: int) -> tuple[int, ...]:
    n = bits
    mask = (1 << n) - 1
    v = np.arange(1 << n, dtype=np.int64)
    popcount = np.zeros_like(v)
    for k in range(n):
        popcount += (v >> k) & 1
    half = n // 2
    keep = (popcount % 2 == 0) & ((v & (v >> half) & ((1 << half) - 1)) != 0) & (v != mask)
    v = v[keep]
    canonical = np.ones(len(v), dtype=bool)
    rot = v.copy()
    for _ in range(1, n):
        rot = ((rot << 1) | (rot >> (n - 1))) & mask
        canonical &= v <= rot
    return tuple(int(c) for c in v[canonical])


def valid_codes(bits: int = 14) -> np.ndarray:
    """All valid code values (= IDs) for N = bits, ascending (SPEC.md §3).

    A value is valid when it is the minimum over its N cyclic rotations, has an even number
    of bits set and at least one diametric pair (k, k + N/2) set. The all-ones ring (a plain
    bright annulus, no sector structure) is excluded: with it the counts would exceed the
    SPEC's (13, 42, 147, 516, 1861 for N = 8…16) by exactly one for every N."""
    _check_bits(bits)
    return np.array(_valid_codes(int(bits)), dtype=np.int64)


def code_bits(code: int, bits: int = 14) -> np.ndarray:
    """The N bits of a code value, bit k = (code >> k) & 1."""
    return (int(code) >> np.arange(bits)) & 1


def code_value(bit_list) -> int:
    """The ID of a ring read as bits b_0…b_{N−1} from any start: min over cyclic rotations."""
    b = [int(x) for x in bit_list]
    n = len(b)
    return min(sum(b[(k + s) % n] << k for k in range(n)) for s in range(n))


# --- scenes ---------------------------------------------------------------------------------
@dataclass
class Scene:
    """Targets with exact truth, in W (mm). Arrays are per target."""

    ids: np.ndarray  # int64
    coded: np.ndarray  # bool
    centres: np.ndarray  # N×3, the dot's centre
    normals: np.ndarray  # N×3 unit, out of the face
    u_axes: np.ndarray  # N×3 unit, in the face: bit 0 starts here
    radius_mm: np.ndarray  # dot radius r
    reflectivity: np.ndarray  # relative brightness of the retro material (1 = nominal)
    bits: int = 14

    def __post_init__(self):
        n = len(self.ids)
        self.ids = np.asarray(self.ids, dtype=np.int64)
        self.coded = np.asarray(self.coded, dtype=bool)
        self.centres = np.asarray(self.centres, dtype=np.float64).reshape(n, 3)
        self.normals = _unit(np.asarray(self.normals, dtype=np.float64).reshape(n, 3))
        u = np.asarray(self.u_axes, dtype=np.float64).reshape(n, 3)
        u = u - (u * self.normals).sum(1, keepdims=True) * self.normals  # exactly in the face
        self.u_axes = _unit(u)
        self.radius_mm = np.broadcast_to(np.asarray(self.radius_mm, dtype=np.float64), (n,)).copy()
        self.reflectivity = np.broadcast_to(np.asarray(self.reflectivity, dtype=np.float64), (n,)).copy()
        _check_bits(self.bits)
        if len(set(self.ids.tolist())) != n:
            raise ValueError("scene: target ids must be unique")
        if (self.radius_mm <= 0).any():
            raise ValueError("scene: radius_mm must be > 0")
        valid = set(_valid_codes(self.bits))
        bad = [int(i) for i, c in zip(self.ids, self.coded) if c and int(i) not in valid]
        if bad:
            raise ValueError(f"scene: ids {bad[:5]} are not valid {self.bits}-bit codes")
        clash = [int(i) for i, c in zip(self.ids, self.coded) if not c and int(i) in valid]
        if clash:
            raise ValueError(f"scene: plain target ids {clash[:5]} collide with code values")

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def v_axes(self) -> np.ndarray:
        return np.cross(self.normals, self.u_axes)

    def outer_radius_mm(self) -> np.ndarray:
        """Radius of the whole pattern: 3r for coded targets, 2r (dark ground) for dots."""
        return np.where(self.coded, 3.0, 2.0) * self.radius_mm

    def index(self, target_id: int) -> int:
        hits = np.flatnonzero(self.ids == target_id)
        if not len(hits):
            raise KeyError(f"no target {target_id}")
        return int(hits[0])

    def subset(self, mask) -> "Scene":
        m = np.asarray(mask)
        return replace(self, ids=self.ids[m], coded=self.coded[m], centres=self.centres[m], normals=self.normals[m],
                       u_axes=self.u_axes[m], radius_mm=self.radius_mm[m], reflectivity=self.reflectivity[m])

    def transformed(self, B_from_A: Pose) -> "Scene":
        """The same targets expressed in frame B (the scene is taken to be in A)."""
        R = np.asarray(B_from_A.R)
        return replace(self, centres=B_from_A.apply(self.centres), normals=self.normals @ R.T, u_axes=self.u_axes @ R.T)

    def field(self, coded_only: bool = False, sigma_mm: float | None = None) -> TargetField:
        m = self.coded if coded_only else np.ones(len(self), dtype=bool)
        sigma = None if sigma_mm is None else np.full((int(m.sum()), 3), float(sigma_mm))
        return TargetField(self.ids[m].copy(), self.centres[m].copy(), sigma)

    def write_field(self, path: str | os.PathLike, coded_only: bool = False) -> None:
        """Writes the field in the SPEC CSV format (`id,x,y,z`) via photopose.io."""
        _io_write_field(path, self.field(coded_only))


def _unit(a: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    if (n < 1e-12).any():
        raise ValueError("scene: zero-length normal or axis")
    return a / n


def _tilted_normals(rng: np.random.Generator, base: np.ndarray, n: int, max_tilt_deg: float) -> np.ndarray:
    """Unit normals within max_tilt_deg of `base` (uniform in tilt angle and azimuth)."""
    base = base / np.linalg.norm(base)
    helper = np.array([1.0, 0, 0]) if abs(base[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = np.cross(base, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(base, e1)
    tilt = np.radians(rng.uniform(0, max_tilt_deg, n))
    az = rng.uniform(0, 2 * np.pi, n)
    return (np.cos(tilt)[:, None] * base + np.sin(tilt)[:, None] * (np.cos(az)[:, None] * e1 + np.sin(az)[:, None] * e2))


def _random_u(rng: np.random.Generator, normals: np.ndarray) -> np.ndarray:
    """A random in-face direction per target (uniform rotation about the normal)."""
    helper = np.where(np.abs(normals[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    e1 = np.cross(normals, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(normals, e1)
    a = rng.uniform(0, 2 * np.pi, len(normals))[:, None]
    return np.cos(a) * e1 + np.sin(a) * e2


def planar_field(
    rng: np.random.Generator | int = 0,
    *,
    n_coded: int = 50,
    n_plain: int = 70,
    bits: int = 14,
    size_mm: tuple[float, float] = (1000.0, 1000.0),
    coded_radius_mm: float = 4.0,
    plain_radius_mm: float = 2.5,
    raised_fraction: float = 0.35,
    relief_mm: float = 30.0,
    max_tilt_deg: float = 0.0,
    reflectivity_spread: float = 0.12,
    gap_mm: float = 6.0,
) -> Scene:
    """A field on the plane z = 0 of W spanning [0, size] in x and y, faces towards +z.

    `raised_fraction` of the targets stand on posts up to `relief_mm` high; raised targets
    get a normal tilted by up to `max_tilt_deg`. Patterns never overlap (`gap_mm` between
    their outer radii). Coded ids are distinct random valid codes; plain ids count up from
    PLAIN_ID_BASE."""
    rng = np.random.default_rng(rng)
    codes = valid_codes(bits)
    if n_coded > len(codes):
        raise ValueError(f"only {len(codes)} valid {bits}-bit codes, asked for {n_coded}")
    n = n_coded + n_plain
    coded = np.r_[np.ones(n_coded, bool), np.zeros(n_plain, bool)]
    radius = np.where(coded, coded_radius_mm, plain_radius_mm)
    outer = np.where(coded, 3.0, 2.0) * radius
    xy = np.empty((n, 2))
    for i in range(n):  # rejection sampling; coded targets (the largest) first
        for _ in range(10000):
            p = rng.uniform([outer[i], outer[i]], [size_mm[0] - outer[i], size_mm[1] - outer[i]])
            if i == 0 or (np.hypot(*(xy[:i] - p).T) >= outer[:i] + outer[i] + gap_mm).all():
                xy[i] = p
                break
        else:
            raise ValueError("planar_field: cannot place the targets without overlap; use fewer or a larger field")
    raised = rng.random(n) < raised_fraction
    z = np.where(raised, rng.uniform(0.5, relief_mm, n), 0.0)
    normals = np.tile([0.0, 0.0, 1.0], (n, 1))
    if max_tilt_deg > 0 and raised.any():
        normals[raised] = _tilted_normals(rng, np.array([0.0, 0, 1]), int(raised.sum()), max_tilt_deg)
    ids = np.r_[rng.choice(codes, n_coded, replace=False), PLAIN_ID_BASE + np.arange(n_plain)]
    refl = rng.uniform(1 - reflectivity_spread, 1 + reflectivity_spread, n)
    return Scene(ids, coded, np.c_[xy, z], normals, _random_u(rng, normals), radius, refl, bits)


# --- cameras and poses ----------------------------------------------------------------------
def sample_camera() -> dict:
    """The camera of the shared samples (2448×2048, 3.45 µm pixels, 8 mm lens), opencv model."""
    return {"model": "opencv", "width": 2448, "height": 2048, "fx": 2318.840579710145, "fy": 2318.840579710145,
            "cx": 1226.1, "cy": 1021.4, "k1": -0.071, "k2": 0.083, "p1": 0.00012, "p2": 0.00041, "k3": -0.015}


def look_at(eye, target, roll_deg: float = 0.0, up=(0.0, 1.0, 0.0)) -> Pose:
    """W_from_P of a camera at `eye` whose optical axis (P's z) points at `target`, then
    rolled by `roll_deg` about its axis. Without roll, P's y (image down) is as close to
    −up as possible."""
    eye, target, up = (np.asarray(a, dtype=np.float64) for a in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    y = -(up - (up @ z) * z)
    if np.linalg.norm(y) < 1e-9:
        y = np.cross(z, [1.0, 0, 0])
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    R = np.c_[x, y, z]
    a = np.radians(roll_deg)
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    return Pose(R @ Rz, eye)


def random_view(rng: np.random.Generator, scene: Scene, *, distance_mm=(900.0, 1300.0), max_off_normal_deg: float = 35.0,
                aim_jitter_mm: float = 80.0) -> Pose:
    """A random W_from_P looking at the scene's centre from its +normal side (any roll)."""
    centre = scene.centres.mean(0)
    normal = _unit(scene.normals.mean(0)[None])[0]
    d = _tilted_normals(rng, normal, 1, max_off_normal_deg)[0]
    eye = centre + rng.uniform(*distance_mm) * d
    aim = centre + rng.normal(0, aim_jitter_mm, 3) * np.array([1, 1, 0.2])
    return look_at(eye, aim, roll_deg=rng.uniform(-180, 180))


# --- laser tracker --------------------------------------------------------------------------
# The simulated tracker uses the product's noise model (photopose.handeye.tracker_sigma_mm:
# 15 µm + 6 µm/m × distance), so the mocks, the mock tracker and hand-eye's default weights
# agree by construction.


def measure_with_tracker(points, tracker_position, rng: np.random.Generator) -> np.ndarray:
    """Points (N×3, W, mm) as the laser tracker measures them: isotropic Gaussian noise with
    σ = 15 µm + 6 µm/m × distance from the tracker on each coordinate. Seeded by `rng`."""
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy.random.Generator (seed it for reproducible data)")
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return p + rng.standard_normal(p.shape) * tracker_sigma_mm(p, tracker_position)[:, None]


def tracker_points(names, points, tracker_position, rng: np.random.Generator) -> PointSet:
    """A measured PointSet (`name,x,y,z,sx,sy,sz`) as the tracker would report it."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    sigma = np.repeat(tracker_sigma_mm(p, tracker_position)[:, None], 3, axis=1)
    return PointSet([str(n) for n in names], measure_with_tracker(p, tracker_position, rng), sigma)


def write_points(path: str | os.PathLike, points: PointSet) -> None:
    _io_write_points(path, points)


# --- scene builders -------------------------------------------------------------------------
def sample_like_field(seed: int = 0, **kwargs) -> Scene:
    """A 1 m × 1 m field like the shared samples: 50 coded (r = 4 mm, 14 bits) and 70 plain
    (r = 2.5 mm) targets, about a third raised up to 30 mm, all facing +z of W."""
    return planar_field(seed, **kwargs)


@dataclass
class SurveyBlock:
    scene: Scene
    camera: dict
    W_from_P: list  # list[Pose], one per station
    tracker_position: np.ndarray = field(default_factory=lambda: np.array([500.0, -1500.0, 800.0]))


def survey_camera() -> dict:
    """A 5 MP camera (2448×2048, 3.45 µm, 8 mm) with a realistic lens, opencv model."""
    return sample_camera()


def survey_block(seed: int = 0, *, n_stations: int = 16, n_coded: int = 60, n_plain: int = 70,
                 distance_mm=(1300.0, 2200.0)) -> SurveyBlock:
    """A photogrammetric block: 130 targets with relief (up to 30 mm, raised ones tilted up
    to 15°) on 1 m × 1 m, and `n_stations` convergent stations at 1.3–2.2 m from the field
    centre, 20°–40° off the field normal (four near it), every fourth station rolled +90°
    and every fourth −90°."""
    rng = np.random.default_rng(seed)
    scene = planar_field(rng, n_coded=n_coded, n_plain=n_plain, raised_fraction=0.5, max_tilt_deg=15.0)
    centre = np.array([500.0, 500.0, 0.0])
    poses = []
    for i in range(n_stations):
        az = 2 * np.pi * i / n_stations + rng.uniform(-0.1, 0.1)
        off = np.radians(rng.uniform(20, 40) if i % 4 else rng.uniform(0, 12))
        dist = distance_mm[0] + (distance_mm[1] - distance_mm[0]) * ((i * 7) % n_stations) / max(1, n_stations - 1)
        eye = centre + dist * np.array([np.sin(off) * np.cos(az), np.sin(off) * np.sin(az), np.cos(off)])
        roll = (0.0, 90.0, 0.0, -90.0)[i % 4] + rng.uniform(-3, 3)
        poses.append(look_at(eye, centre + rng.normal(0, 30, 3) * [1, 1, 0], roll_deg=roll))
    return SurveyBlock(scene, survey_camera(), poses)


@dataclass
class HandEyeStations:
    """Hand-eye calibration data: the field, the camera, the true M_from_P, the control
    points CP1… in M, and per station the robot pose W_from_M and camera pose W_from_P."""

    scene: Scene
    camera: dict
    M_from_P: Pose
    control_names: list
    control_in_M: np.ndarray  # K×3
    W_from_M: list
    W_from_P: list
    tracker_position: np.ndarray

    def control_in_W(self, station: int) -> np.ndarray:
        return self.W_from_M[station].apply(self.control_in_M)

    def measured_control(self, station: int, rng: np.random.Generator) -> PointSet:
        """The tracker's measurement of CP1… at a station (`name,x,y,z,sx,sy,sz`)."""
        return tracker_points(self.control_names, self.control_in_W(station), self.tracker_position, rng)


def handeye_stations(seed: int = 0, *, n_stations: int = 4, distance_mm: float = 1000.0, cp_spacing_mm: float = 180.0,
                     tracker_position=(500.0, -1500.0, 800.0)) -> HandEyeStations:
    """Stations like the seed paper's experiment: the camera about 1 m from a sample-like
    field, rigidly mounted on the end effector (known M_from_P: 120 mm off the control
    point, a few degrees off its axes), control points CP1–CP3 about 180 mm apart, so that
    SPEC §5's frame from CP1–CP3 is M itself."""
    rng = np.random.default_rng(seed)
    scene = sample_like_field(int(rng.integers(2**31)))
    s = cp_spacing_mm
    # CP1 at M's origin, CP2 on +x, CP3 in the xy plane with y > 0: the SPEC §5 frame is M.
    control = np.array([[0.0, 0, 0], [s, 0, 0], [0.5 * s, 0.866 * s, 0]])
    M_from_P = Pose.from_opk(60.0, -40.0, 120.0, 2.0, -3.0, 1.5)
    centre = np.array([500.0, 500.0, 0.0])
    W_from_M, W_from_P = [], []
    for i in range(n_stations):
        off = np.radians(rng.uniform(0, 20))
        az = rng.uniform(0, 2 * np.pi)
        eye = centre + distance_mm * np.array([np.sin(off) * np.cos(az), np.sin(off) * np.sin(az), np.cos(off)])
        wp = look_at(eye, centre + rng.normal(0, 40, 3) * [1, 1, 0], roll_deg=rng.uniform(-180, 180))
        wm = wp @ M_from_P.inverse()
        W_from_M.append(wm)
        W_from_P.append(wp)
    return HandEyeStations(scene, sample_camera(), M_from_P, ["CP1", "CP2", "CP3"], control, W_from_M, W_from_P,
                           np.asarray(tracker_position, dtype=np.float64))
