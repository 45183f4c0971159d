"""A synthetic survey block for tests and benchmarks: projected targets plus noise (no
rendering), on the geometry of the issue's block (convergent, rolled, 1.3–2.2 m)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import photopose
from photopose.io import PointSet
from photopose.survey import ImageTargets, intrinsics_from_camera

TRUE_CAMERA = {"model": "opencv", "width": 2448, "height": 2048, "fx": 3500.0, "fy": 3500.0, "cx": 1230.0, "cy": 1019.0,
               "k1": -0.09, "k2": 0.12, "p1": 2e-4, "p2": -3e-4, "k3": -0.05}
# Nominal start values: zero distortion, principal point at the image centre.
NOMINAL_CAMERA = dict(TRUE_CAMERA, fx=3450.0, fy=3450.0, cx=1223.5, cy=1023.5, k1=0.0, k2=0.0, p1=0.0, p2=0.0, k3=0.0)


def look_at(eye, target, roll_deg=0.0) -> photopose.Pose:
    """C_from_P of a camera at `eye` looking at `target`, rolled about its axis."""
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0, 1, 0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(np.radians(roll_deg)), np.sin(np.radians(roll_deg))
    return photopose.Pose(np.column_stack([c * x + s * y, -s * x + c * y, z]), np.asarray(eye, float))


@dataclass
class SynthBlock:
    images: list  # ImageTargets
    ids: np.ndarray
    xyz_W: np.ndarray
    coded: np.ndarray
    W_from_P: list
    control: PointSet


def make_block(n_images=16, n_coded=60, n_plain=70, noise_px=0.02, seed=1, n_control=12, camera=TRUE_CAMERA) -> SynthBlock:
    rng = np.random.default_rng(seed)
    n = n_coded + n_plain
    ids = np.concatenate([rng.choice(np.arange(1, 16000), n_coded, replace=False), 100000 + np.arange(n_plain)])
    coded = ids < 100000
    relief = np.where(rng.random(n) < 0.2, rng.uniform(0, 30, n), 0.0)
    pts = np.column_stack([rng.uniform(-500, 500, n), rng.uniform(-400, 400, n), relief])
    intr = intrinsics_from_camera(camera)
    W_from_C = photopose.Pose.from_opk(2000, -500, 300, 10, -20, 95)
    images, poses = [], []
    for i in range(n_images):
        a = 2 * np.pi * i / n_images
        d = 1300 + 900 * (i % 4) / 3
        eye = np.array([d * 0.45 * np.cos(a), d * 0.45 * np.sin(a), -d * 0.9])
        pose = look_at(eye, rng.normal(0, 50, 3), [0, 90, 0, 270][i % 4] + rng.normal(0, 5))
        uv = photopose.bundle_project(intr, pose, pts)
        w, h = camera["width"], camera["height"]
        vis = (uv[:, 0] > 10) & (uv[:, 1] > 10) & (uv[:, 0] < w - 11) & (uv[:, 1] < h - 11)
        uv = uv + rng.normal(0, noise_px, uv.shape)
        images.append(ImageTargets(f"img{i:02d}.png", np.where(coded, ids, -1)[vis], uv[vis]))
        poses.append(W_from_C @ pose)
    xyz_W = W_from_C.apply(pts)
    cidx = np.where(coded)[0][:n_control]
    control = PointSet([str(ids[k]) for k in cidx], xyz_W[cidx] + rng.normal(0, 0.015, (len(cidx), 3)))
    return SynthBlock(images, ids, xyz_W, coded, poses, control)


def field_errors(block: SynthBlock, ids: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """Errors against the truth: coded targets by id, plain dots by the nearest true dot."""
    truth = dict(zip(block.ids.tolist(), block.xyz_W))
    plain = block.xyz_W[~block.coded]
    errs = []
    for tid, p in zip(ids, xyz):
        ref = truth[int(tid)] if int(tid) in truth and int(tid) < 100000 else plain[np.argmin(np.linalg.norm(plain - p, axis=1))]
        errs.append(p - ref)
    return np.array(errs)
