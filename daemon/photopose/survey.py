"""Target-field survey: detections of several images → a bundle-adjusted field in W.

The steps (docs/survey.md): coded targets per image; images with fewer than
`min_coded` coded targets are rejected; relative orientation of the best pair (homography
or essential matrix, whichever explains the pair better); resection chaining and
triangulation; bundle adjustment (optionally self-calibrating); plain dots seen in
≥ `min_rays_plain` images added by epipolar and projection gating; re-adjustment; datum and
scale from the tracker's common points, by a 7-parameter transform or as weighted control.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from itertools import combinations

import numpy as np

import photopose
from photopose.errors import InputError, MeasurementError
from photopose.io import PointSet, TargetField

_INTRINSIC_KEYS = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


@dataclass
class SurveyOptions:
    bits: int = 14
    min_coded: int = 6  # images with fewer coded targets are rejected (as the seed does)
    self_calibrate: bool = False
    weighted_control: bool = False  # control as weighted observations instead of a 7-parameter transform
    sigma_px: float = 0.05  # a-priori σ of an image coordinate
    gate_px: float = 1.5  # epipolar and projection gate for plain dots
    min_rays_plain: int = 3
    min_angle_deg: float = 3.0  # smallest intersection angle of a new point's rays
    control_sigma_mm: float = 0.015  # tracker σ when the control file has no sx, sy, sz
    plain_id_start: int = 100000  # plain dots get ids from here (above every code value)
    bundle: dict = field(default_factory=dict)  # further BundleOptions

    def check(self) -> None:
        if self.min_coded < 4:
            raise ValueError("min_coded must be >= 4")
        if self.min_rays_plain < 2:
            raise ValueError("min_rays_plain must be >= 2")
        if self.gate_px <= 0 or self.sigma_px <= 0 or self.control_sigma_mm <= 0:
            raise ValueError("gate_px, sigma_px and control_sigma_mm must be > 0")
        reserved = {"self_calibrate", "sigma_px", "compute_covariance"} & set(self.bundle)
        if reserved:
            raise ValueError(f"set {', '.join(sorted(reserved))} on SurveyOptions, not in bundle")
        photopose.BundleOptions(**self.bundle)  # unknown names raise here


@dataclass
class ImageTargets:
    """The detections of one image: ids (int64, −1 for a plain dot), centres (N×2 px) and,
    optionally, each centre dot's semi-major axis (px)."""

    name: str
    ids: np.ndarray
    xy: np.ndarray
    size_px: np.ndarray | None = None

    @classmethod
    def from_detections(cls, name: str, det) -> "ImageTargets":
        """From a photopose.detect result."""
        axes = np.asarray(det.axes, dtype=float).reshape(-1, 2)
        return cls(name, np.asarray(det.ids, dtype=np.int64), np.asarray(det.xy, dtype=float).reshape(-1, 2), axes.max(axis=1))


@dataclass
class SurveyResult:
    field: TargetField  # in W with control, else in the block's frame C (arbitrary scale)
    frame: str  # "W" or "C"
    camera: dict  # SPEC camera dict: the refined one when self-calibrated
    W_from_P: dict  # image name → Pose
    image_rms_px: dict  # image name → RMS of its accepted residuals
    rejected_images: list  # {"image", "reason"}
    outliers: list  # {"image", "id", "residual_px"}
    datum: dict | None  # {"method", "rms_mm", "scale", "residuals": [{id, dx, dy, dz, d}], "unmatched"}
    relative_orientation: dict  # the starting pair: {"images", "method" (homography|essential), "rms_px"}
    bundle: object  # the final photopose.BundleResult
    n_coded: int
    n_plain: int
    warnings: list
    timing_s: dict


def intrinsics_from_camera(camera: dict) -> np.ndarray:
    return np.array([float(camera[k]) for k in _INTRINSIC_KEYS])


def camera_from_intrinsics(intrinsics: np.ndarray, width: int, height: int) -> dict:
    return {"model": "opencv", "width": int(width), "height": int(height), **{k: float(v) for k, v in zip(_INTRINSIC_KEYS, intrinsics)}}


def read_camera_dict(path) -> dict:
    """The camera file as an opencv-model dict (other models converted); InputError naming
    the file otherwise."""
    cam = photopose.read_camera(path)
    return (cam if cam.model == "opencv" else cam.to_opencv()).to_dict()


def _k_dist(intr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    K = np.array([[intr[0], 0, intr[2]], [0, intr[1], intr[3]], [0, 0, 1.0]])
    return K, intr[4:].copy()


def _normalise(xy: np.ndarray, intr: np.ndarray) -> np.ndarray:
    """Undistorted normalised coordinates (x/z, y/z in P) of pixel positions."""
    import cv2

    if len(xy) == 0:
        return np.zeros((0, 2))
    K, dist = _k_dist(intr)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    pts = np.ascontiguousarray(xy, float).reshape(-1, 1, 2)
    return cv2.undistortPoints(pts, K, dist, None, None, None, crit).reshape(-1, 2)


def _triangulate(views: list[tuple[photopose.Pose, np.ndarray]]) -> tuple[np.ndarray, float]:
    """Linear (DLT) intersection of rays given as (C_from_P, normalised xy); returns the point
    in C and the largest angle between its rays (deg)."""
    A, dirs = [], []
    for C_from_P, n in views:
        P = C_from_P.inverse()
        M = np.hstack([P.R, P.t[:, None]])
        A += [n[0] * M[2] - M[0], n[1] * M[2] - M[1]]
        d = C_from_P.R @ np.array([n[0], n[1], 1.0])
        dirs.append(d / np.linalg.norm(d))
    X = np.linalg.svd(np.array(A))[2][-1]
    dirs = np.array(dirs)
    cos = np.clip(dirs @ dirs.T, -1, 1)
    return X[:3] / X[3], float(np.degrees(np.arccos(cos.min())))


def _in_front(C_from_P: photopose.Pose, X: np.ndarray) -> np.ndarray:
    return C_from_P.inverse().apply(np.atleast_2d(X))[:, 2] > 0


def _two_view(C_from_P2: photopose.Pose, n1: np.ndarray, n2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Intersection of matched rays of P1 (= C) and P2, vectorised: points in C, whether each
    is in front of both cameras, its intersection angle (deg) and reprojection errors."""
    P2 = C_from_P2.inverse()
    M1 = np.hstack([np.eye(3), np.zeros((3, 1))])
    M2 = np.hstack([P2.R, P2.t[:, None]])
    A = np.stack([n1[:, :1] * M1[2] - M1[0], n1[:, 1:] * M1[2] - M1[1], n2[:, :1] * M2[2] - M2[0], n2[:, 1:] * M2[2] - M2[1]], axis=1)
    Xh = np.linalg.svd(A)[2][:, -1]
    X = Xh[:, :3] / Xh[:, 3:]
    q2 = X @ P2.R.T + P2.t
    front = (X[:, 2] > 0) & (q2[:, 2] > 0)
    err = np.hstack([X[:, :2] / X[:, 2:] - n1, q2[:, :2] / q2[:, 2:] - n2])
    d1 = np.column_stack([n1, np.ones(len(n1))])
    d2 = np.column_stack([n2, np.ones(len(n2))]) @ C_from_P2.R.T
    cos = np.sum(d1 * d2, axis=1) / np.linalg.norm(d1, axis=1) / np.linalg.norm(d2, axis=1)
    return X, front, np.degrees(np.arccos(np.clip(cos, -1, 1))), err


def _relative_orientation(n1: np.ndarray, n2: np.ndarray, f_px: float) -> tuple[photopose.Pose, str, float, float]:
    """C_from_P2 (the first camera is the block's frame C, baseline 1000) from matched
    normalised points, by homography decomposition and by the essential matrix: the solution
    with most points in front of both cameras and, among those, the smallest reprojection RMS
    wins — so a near-planar field takes the homography, a deep one the essential matrix.
    Returns the pose, the method, the RMS (px) and the median intersection angle (deg)."""
    import cv2

    thr = 2.0 / f_px
    candidates = []
    H, _ = cv2.findHomography(n1, n2, cv2.RANSAC, thr)
    if H is not None:
        _, Rs, ts, _ = cv2.decomposeHomographyMat(H, np.eye(3))
        candidates += [("homography", R, t.ravel()) for R, t in zip(Rs, ts)]
    E, _ = cv2.findEssentialMat(n1, n2, np.eye(3), cv2.RANSAC, 0.999, thr)
    if E is not None:
        for k in range(0, E.shape[0] - 2, 3):
            _, R, t, _ = cv2.recoverPose(E[k:k + 3], n1, n2, np.eye(3))
            candidates.append(("essential", R, t.ravel()))
    best = None
    for method, R, t in candidates:  # (R, t) maps P1 into P2
        if np.linalg.norm(t) < 1e-12:
            continue
        P2_from_P1 = photopose.Pose.from_matrix(np.hstack([R, 1000 * t[:, None] / np.linalg.norm(t)]), orthonormalize=True)
        C_from_P2 = P2_from_P1.inverse()
        _, front, angle, err = _two_view(C_from_P2, n1, n2)
        rms = float(np.sqrt(np.mean(err**2) * 2)) * f_px
        score = (int(front.sum()), -rms)
        if best is None or score > best[0]:
            best = (score, C_from_P2, method, rms, float(np.median(angle)))
    if best is None:
        raise MeasurementError("relative orientation of the first pair failed")
    return best[1:]


def _datum_covariance(y_control: np.ndarray, sigma_control: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Covariance (N×3×3) that a 7-parameter datum fitted to control points with σ
    `sigma_control` (N×3) adds to points y (in W): J Σθ Jᵀ, with X_W = (1+ds)(I+[dω]×)·y + t + dt,
    J = [I, −[y]×, y] and Σθ = (Σ Jᵀ W J)⁻¹ over the control points."""
    c = y_control.mean(axis=0)

    def jac(p):
        p = p - c
        skew = np.array([[0, -p[2], p[1]], [p[2], 0, -p[0]], [-p[1], p[0], 0]])
        return np.hstack([np.eye(3), -skew, p[:, None]])

    N = sum(jac(p).T @ np.diag(1 / s**2) @ jac(p) for p, s in zip(y_control, sigma_control))
    cov_theta = np.linalg.inv(N)
    return np.array([jac(p) @ cov_theta @ jac(p).T for p in y])


def _coded_table(images: list[ImageTargets]) -> list[dict[int, np.ndarray]]:
    """id → xy per image; an id seen twice in one image is ambiguous and dropped there."""
    out = []
    for im in images:
        ids = im.ids[im.ids >= 0]
        uniq, counts = np.unique(ids, return_counts=True)
        keep = set(uniq[counts == 1].tolist())
        out.append({int(i): im.xy[k] for k, i in enumerate(im.ids) if i in keep})
    return out


class _Block:
    """The block while it is being built: oriented images, points and observations."""

    def __init__(self, intr: np.ndarray):
        self.intr = intr
        self.poses: dict[int, photopose.Pose] = {}  # image index → C_from_P
        self.points: dict[int, np.ndarray] = {}  # target id → xyz in C
        self.obs: dict[tuple[int, int], np.ndarray] = {}  # (image, id) → xy px
        self.relative_orientation: dict = {}  # the starting pair: images, method, rms_px

    def adjust(self, options: SurveyOptions, *, covariance: bool, controls=None):
        images = sorted(self.poses)
        ids = sorted(self.points)
        im_index = {i: k for k, i in enumerate(images)}
        pt_index = {t: k for k, t in enumerate(ids)}
        keys = [k for k in self.obs if k[0] in im_index and k[1] in pt_index]
        obs_image = np.array([im_index[i] for i, _ in keys], dtype=np.int32)
        obs_point = np.array([pt_index[t] for _, t in keys], dtype=np.int32)
        obs_xy = np.array([self.obs[k] for k in keys])
        kw = {}
        if controls is not None:
            cid, cxyz, csig = controls
            kw = {"control_point": np.array([pt_index[t] for t in cid], dtype=np.int32), "control_xyz": cxyz, "control_sigma": csig}
        r = photopose.bundle_adjust([self.poses[i] for i in images], np.array([self.points[t] for t in ids]), self.intr,
                                    obs_image, obs_point, obs_xy, **kw, self_calibrate=options.self_calibrate,
                                    sigma_px=options.sigma_px, compute_covariance=covariance, **options.bundle)
        for k, i in enumerate(images):
            self.poses[i] = r.world_from_camera[k]
        valid = r.point_valid
        for k, t in enumerate(ids):
            if valid[k]:
                self.points[t] = r.points[k]
            else:
                del self.points[t]
        self.intr = np.array(r.intrinsics)
        return r, images, ids, keys


def _orient(images: list[ImageTargets], coded: list[dict], camera_dict: dict, options: SurveyOptions,
            rejected: list) -> _Block:
    """Initial block from coded targets alone, with no prior poses."""
    intr = intrinsics_from_camera(camera_dict)
    camera = photopose.Camera.from_dict(camera_dict)
    usable = [i for i in range(len(images)) if i not in {r["index"] for r in rejected}]
    f_px = float(intr[0])
    norm = {i: dict(zip(coded[i], _normalise(np.array(list(coded[i].values())), intr))) for i in usable}
    # Best pair: many common targets and a wide angle between the pair's views. The relative
    # orientation is tried on the pairs with the most common targets only.
    pairs = [(len(set(norm[a]) & set(norm[b])), a, b) for a, b in combinations(usable, 2)]
    pairs = sorted((p for p in pairs if p[0] >= max(options.min_coded, 8)), reverse=True)[:12]
    best = None
    for _, a, b in pairs:
        common = sorted(set(norm[a]) & set(norm[b]))
        n1 = np.array([norm[a][t] for t in common])
        n2 = np.array([norm[b][t] for t in common])
        C_from_P2, method, rms, angle = _relative_orientation(n1, n2, f_px)
        score = len(common) * min(angle, 30.0)
        if best is None or score > best[0]:
            best = (score, a, b, C_from_P2, method, rms, common)
    if best is None:
        raise MeasurementError(f"no pair of images shares {max(options.min_coded, 8)} coded targets: cannot start the block")
    _, a, b, C_from_P2, method, rms, common = best
    block = _Block(intr)
    block.poses = {a: photopose.Pose(), b: C_from_P2}
    block.relative_orientation = {"images": [images[a].name, images[b].name], "method": method, "rms_px": rms}
    for i in usable:
        for t, xy in coded[i].items():
            block.obs[(i, t)] = xy

    def triangulate_new():
        for t in {t for i in block.poses for t in coded[i]} - set(block.points):
            views = [(block.poses[i], norm[i][t]) for i in block.poses if t in norm[i]]
            if len(views) < 2:
                continue
            X, angle = _triangulate(views)
            if angle >= options.min_angle_deg and all(_in_front(p, X)[0] for p, _ in views):
                block.points[t] = X

    triangulate_new()
    while True:
        todo = [i for i in usable if i not in block.poses]
        if not todo:
            break
        counts = {i: len(set(coded[i]) & set(block.points)) for i in todo}
        i = max(todo, key=lambda k: counts[k])
        if counts[i] < options.min_coded:
            for k in todo:
                rejected.append({"index": k, "image": images[k].name,
                                 "reason": f"only {counts[k]} coded targets in common with the oriented block (need {options.min_coded})"})
            break
        ts = sorted(set(coded[i]) & set(block.points))
        # The chain's resection: the block's points so far are the field; its quality gates
        # are opened, since the start camera may miss the distortion by many pixels.
        sub = TargetField(np.array(ts, dtype=np.int64), np.array([block.points[t] for t in ts]))
        res = photopose.resect(np.array(ts, dtype=np.int64), np.array([coded[i][t] for t in ts]), camera, sub,
                               match_plain=False, outlier_threshold_px=8.0, max_rms_px=1e6, max_sigma_mm=1e9,
                               max_sigma_deg=1e9, min_points=options.min_coded, min_inlier_fraction=0.5)
        if not res.ok:
            if len(ts) < len(coded[i]) / 2:
                # Few ids in common and those do not fit: ids shared by chance with another field.
                raise InputError(images[i].name, f"its {len(coded[i])} coded targets do not fit the block "
                                 f"({res.reason}): an image of another field?")
            rejected.append({"index": i, "image": images[i].name, "reason": f"resection failed: {res.reason}"})
            usable.remove(i)
            continue
        block.poses[i] = res.pose
        triangulate_new()
        if len(block.poses) in (4, 8):  # keep the chain tight before it grows further
            block.adjust(options, covariance=False)
            camera = photopose.Camera.from_dict(camera_from_intrinsics(block.intr, camera.width, camera.height))
            norm = {k: dict(zip(coded[k], _normalise(np.array(list(coded[k].values())), block.intr))) for k in usable}
    return block


def _add_plain_dots(images: list[ImageTargets], block: _Block, options: SurveyOptions) -> dict:
    """Plain dots seen in ≥ min_rays_plain images: candidates along epipolar lines of seed
    pairs, intersected, then confirmed by their projection into every other image.
    Returns (image, id) → xy for the accepted dots, with ids from plain_id_start."""
    intr = block.intr
    gate = options.gate_px
    oriented = sorted(block.poses)
    coded_pts = np.array(list(block.points.values()))
    dots, dots_n = {}, {}
    for i in oriented:
        im = images[i]
        xy = im.xy[im.ids < 0]
        if len(xy) and len(coded_pts):
            # Blobs on a coded target (its centre when the ring was not read, a lone code
            # sector) are no plain targets: drop dots within the ring (3 dot radii) of a
            # coded point's image.
            radius = 3 * gate
            if im.size_px is not None and (im.ids >= 0).any():
                radius = max(radius, 3.5 * float(np.median(im.size_px[im.ids >= 0])))
            uv = photopose.bundle_project(intr, block.poses[i], coded_pts)
            near = np.min(np.linalg.norm(xy[:, None, :] - uv[None, :, :], axis=2), axis=1) < radius
            xy = xy[~near]
        dots[i] = xy
        dots_n[i] = _normalise(xy, intr)
    used = {i: np.zeros(len(dots[i]), bool) for i in oriented}
    axes = {i: block.poses[i].R[:, 2] for i in oriented}

    def seed_pairs():
        pairs = set()
        for a in oriented:
            others = sorted((b for b in oriented if b != a), key=lambda b: abs(np.degrees(np.arccos(np.clip(axes[a] @ axes[b], -1, 1))) - 30))
            for b in others[:3]:
                pairs.add((min(a, b), max(a, b)))
        return sorted(pairs)

    candidates = []
    for a, b in seed_pairs():
        if not len(dots[a]) or not len(dots[b]):
            continue
        b_from_a = block.poses[b].inverse() @ block.poses[a]
        tx = np.array([[0, -b_from_a.t[2], b_from_a.t[1]], [b_from_a.t[2], 0, -b_from_a.t[0]], [-b_from_a.t[1], b_from_a.t[0], 0]])
        E = tx @ b_from_a.R
        ha = np.column_stack([dots_n[a], np.ones(len(dots_n[a]))])
        hb = np.column_stack([dots_n[b], np.ones(len(dots_n[b]))])
        lines = ha @ E.T  # epipolar line in b of each dot of a
        dist = np.abs(lines @ hb.T) / np.linalg.norm(lines[:, :2], axis=1)[:, None] * intr[0]
        p, q = np.nonzero(dist < gate)
        if len(p):
            Xa, front, angle, _ = _two_view(block.poses[a].inverse() @ block.poses[b], dots_n[a][p], dots_n[b][q])
            keep = front & (angle >= options.min_angle_deg)
            candidates += list(block.poses[a].apply(Xa[keep]))
    if not candidates:
        return {}
    X = np.array(candidates)
    # Each candidate's nearest dot in every image, if within the gate and in front.
    hits = {}
    for i in oriented:
        if not len(dots[i]):
            continue
        uv = photopose.bundle_project(intr, block.poses[i], X)
        d = np.linalg.norm(uv[:, None, :] - dots[i][None, :, :], axis=2)
        k = np.argmin(d, axis=1)
        ok = (d[np.arange(len(X)), k] < gate) & _in_front(block.poses[i], X)
        hits[i] = np.where(ok, k, -1)
    tracks = [{i: int(hits[i][c]) for i in hits if hits[i][c] >= 0} for c in range(len(X))]
    order = sorted(range(len(X)), key=lambda c: -len(tracks[c]))
    accepted = {}
    next_id = options.plain_id_start
    seen = set()
    for c in order:
        tr = tracks[c]
        key = tuple(sorted(tr.items()))
        if len(tr) < options.min_rays_plain or key in seen or any(used[i][k] for i, k in tr.items()):
            continue
        seen.add(key)
        Xr, angle = _triangulate([(block.poses[i], dots_n[i][k]) for i, k in tr.items()])
        errs = [np.linalg.norm(photopose.bundle_project(intr, block.poses[i], Xr[None])[0] - dots[i][k]) for i, k in tr.items()]
        if max(errs) > gate or angle < options.min_angle_deg:
            continue
        for i, k in tr.items():
            used[i][k] = True
            accepted[(i, next_id)] = dots[i][k]
        block.points[next_id] = Xr
        next_id += 1
    return accepted


def survey(images: list[ImageTargets], camera: dict, control: PointSet | None = None, *,
           control_path: str | None = None, options: SurveyOptions | None = None) -> SurveyResult:
    """Surveys the field seen in `images`. Raises InputError for input that cannot belong to
    one block (an image of another field, control names that are not code ids or too few in
    common) and MeasurementError when the block cannot be built."""
    options = options or SurveyOptions()
    options.check()
    timing = {}
    t0 = time.perf_counter()
    warnings: list[str] = []
    coded = _coded_table(images)
    rejected = [{"index": i, "image": im.name, "reason": f"only {len(coded[i])} coded targets (need {options.min_coded})"}
                for i, im in enumerate(images) if len(coded[i]) < options.min_coded]
    bad = {r["index"] for r in rejected}
    for i, im in enumerate(images):
        if i in bad:
            continue
        others = set().union(*[set(coded[k]) for k in range(len(images)) if k != i and k not in bad])
        shared = len(set(coded[i]) & others)
        if shared < 3 or (shared < options.min_coded and shared < len(coded[i]) / 2):
            raise InputError(im.name, f"only {shared} of its {len(coded[i])} coded targets appear in the other images: an image of another field?")
    if len(images) - len(rejected) < 2:
        raise MeasurementError(f"only {len(images) - len(rejected)} image(s) with at least {options.min_coded} coded targets, need 2")

    block = _orient(images, coded, camera, options, rejected)
    timing["orientation"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    block.adjust(options, covariance=False)
    timing["adjust_coded"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    plain_obs = _add_plain_dots(images, block, options)
    block.obs.update(plain_obs)
    timing["plain_dots"] = time.perf_counter() - t1

    # Datum from the tracker's common points.
    datum = None
    controls = None
    if control is not None:
        cpath = control_path or "control points"
        ids = []
        for n in control.names:
            try:
                ids.append(int(n))
            except ValueError:
                raise InputError(cpath, f"name {n!r} is not a code id (an integer)", field="name") from None
        common = [k for k, t in enumerate(ids) if t in block.points]
        unmatched = [control.names[k] for k in range(len(ids)) if ids[k] not in block.points]
        if len(common) < 3:
            raise InputError(cpath, f"only {len(common)} of its {len(ids)} names are coded targets of the surveyed block, need at least 3 common points")
        if unmatched:
            warnings.append(f"control points not in the block (ignored): {', '.join(unmatched)}")
        src = np.array([block.points[ids[k]] for k in common])
        dst = control.xyz[common]
        try:
            d = photopose.datum_transform(src, dst, scale=True)
        except ValueError as e:
            raise InputError(cpath, f"common points: {e}") from None
        # Block into W: X_W = s·R·X_C + t, and the camera poses with it.
        s, W_from_C = d.scale, d.pose
        for t in block.points:
            block.points[t] = s * (W_from_C.R @ block.points[t]) + W_from_C.t
        for i, p in block.poses.items():
            block.poses[i] = photopose.Pose(W_from_C.R @ p.R, s * (W_from_C.R @ p.t) + W_from_C.t)
        datum = {"method": "weighted_control" if options.weighted_control else "transform", "scale": s,
                 "unmatched": unmatched, "common_ids": [ids[k] for k in common]}
        if options.weighted_control:
            sig = control.sigma[common] if control.sigma is not None else np.full((len(common), 3), options.control_sigma_mm)
            controls = ([ids[k] for k in common], dst, sig)
    t1 = time.perf_counter()
    r, im_list, pt_list, keys = block.adjust(options, covariance=True, controls=controls)
    timing["adjust_final"] = time.perf_counter() - t1
    warnings += list(r.summary.warnings)
    pts = np.array(r.points)
    cov = np.array(r.point_covariance)
    valid = np.array(r.point_valid)
    pt_ids = np.array(pt_list, dtype=np.int64)
    pos = {t: k for k, t in enumerate(pt_list)}
    if datum is not None:
        cid = [t for t in datum["common_ids"] if t in pos and valid[pos[t]]]
        ctrl_xyz = {int(n): control.xyz[k] for k, n in enumerate(control.names)}
        if options.weighted_control:
            res = np.array([ctrl_xyz[t] - pts[pos[t]] for t in cid])
        else:
            # A final 7-parameter fit of the adjusted (free-network) block: the common points'
            # residuals show how well the survey and the tracker agree.
            d = photopose.datum_transform(pts[[pos[t] for t in cid]], np.array([ctrl_xyz[t] for t in cid]), scale=True)
            s, R, t = d.scale, d.pose.R, d.pose.t
            pts = s * pts @ R.T + t
            cov = s * s * np.einsum("ij,njk,lk->nil", R, cov, R)
            # The datum's own uncertainty, from the tracker's σ and the block's σ at the common points.
            idx = [pos[t] for t in cid]
            ctrl_sig = {int(n): (control.sigma[k] if control.sigma is not None else np.full(3, options.control_sigma_mm))
                        for k, n in enumerate(control.names)}
            sig_c = np.sqrt(np.array([ctrl_sig[t] for t in cid]) ** 2 + np.diagonal(cov[idx], axis1=1, axis2=2))
            if np.isfinite(sig_c).all():
                cov = cov + _datum_covariance(pts[idx], sig_c, pts)
            block.poses = {i: photopose.Pose(R @ p.R, s * (R @ p.t) + t) for i, p in zip(im_list, r.world_from_camera)}
            datum["scale"] *= s
            res = d.residuals
        datum["residuals"] = [{"id": int(t), "dx": float(v[0]), "dy": float(v[1]), "dz": float(v[2]), "d": float(np.linalg.norm(v))}
                              for t, v in zip(cid, res)]
        datum["rms_mm"] = float(np.sqrt(np.mean(np.sum(res**2, axis=1))))
        del datum["common_ids"]
    else:
        warnings.append("no control points: the field is in the block's own frame C, with an arbitrary scale")
        block.poses = dict(zip(im_list, r.world_from_camera))
    sigma = np.sqrt(np.clip(np.diagonal(cov, axis1=1, axis2=2), 0, None))
    field_out = TargetField(pt_ids[valid], pts[valid], sigma[valid] if np.isfinite(sigma[valid]).all() else None)
    pos = {t: k for k, t in enumerate(pt_list)}
    outliers = [{"image": images[i].name, "id": int(t), "residual_px": float(np.linalg.norm(r.residuals[k]))}
                for k, (i, t) in enumerate(keys) if not r.inlier[k] and valid[pos[t]]]
    timing["total"] = time.perf_counter() - t0
    width, height = int(camera["width"]), int(camera["height"])
    return SurveyResult(
        field=field_out, frame="W" if datum else "C",
        camera=camera_from_intrinsics(np.array(r.intrinsics), width, height) if options.self_calibrate else dict(camera),
        W_from_P={images[i].name: block.poses[i] for i in im_list},
        image_rms_px={images[i].name: float(r.image_rms[k]) for k, i in enumerate(im_list)},
        rejected_images=[{"image": x["image"], "reason": x["reason"]} for x in rejected],
        outliers=outliers, datum=datum, relative_orientation=block.relative_orientation, bundle=r,
        n_coded=int(np.sum(valid & (pt_ids < options.plain_id_start))),
        n_plain=int(np.sum(valid & (pt_ids >= options.plain_id_start))),
        warnings=warnings, timing_s=timing)
