"""The bundle-adjustment binding: projection against OpenCV, a synthetic block, options."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import photopose
from survey_synth import look_at

INTR = np.array([3500.0, 3490.0, 1230.0, 1019.0, -0.09, 0.12, 2e-4, -3e-4, -0.05])


def test_projection_matches_cv2_project_points():
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-600, 600, 50), rng.uniform(-500, 500, 50), rng.uniform(-30, 30, 50)])
    C_from_P = look_at(np.array([300.0, -200.0, -1500.0]), [0, 0, 0], 30)
    uv = photopose.bundle_project(INTR, C_from_P, pts)
    P_from_C = C_from_P.inverse()
    rvec, _ = cv2.Rodrigues(P_from_C.R)
    K = np.array([[INTR[0], 0, INTR[2]], [0, INTR[1], INTR[3]], [0, 0, 1]])
    ref, _ = cv2.projectPoints(pts, rvec, P_from_C.t, K, INTR[4:])
    np.testing.assert_allclose(uv, ref.reshape(-1, 2), atol=1e-8)


def synthetic_block(n_images=12, noise_px=0.03, seed=1):
    rng = np.random.default_rng(seed)
    gx, gy = np.meshgrid(np.arange(-500, 501, 100.0), np.arange(-400, 401, 100.0))
    pts = np.column_stack([gx.ravel(), gy.ravel(), rng.uniform(-30, 30, gx.size)])
    poses, obs = [], []
    for i in range(n_images):
        a = 2 * np.pi * i / n_images
        d = 1300 + 300 * (i % 4)
        eye = np.array([d * 0.43 * np.cos(a), d * 0.43 * np.sin(a), -d * 0.9])
        pose = look_at(eye, [0, 0, 0], 90.0 * (i % 3))
        uv = photopose.bundle_project(INTR, pose, pts)
        for j, (u, v) in enumerate(uv):
            if 0 <= u < 2448 and 0 <= v < 2048:
                obs.append((i, j, u + rng.normal(0, noise_px), v + rng.normal(0, noise_px)))
        poses.append(pose)
    return poses, pts, np.array(obs)


def test_bundle_adjust_self_calibrates_a_synthetic_block():
    poses, pts, obs = synthetic_block()
    rng = np.random.default_rng(5)
    start = pts + rng.normal(0, 2, pts.shape)
    nominal = np.array([3450.0, 3450.0, 1223.5, 1023.5, 0, 0, 0, 0, 0])
    r = photopose.bundle_adjust(poses, start, nominal, obs[:, 0].astype(np.int32), obs[:, 1].astype(np.int32), obs[:, 2:],
                                self_calibrate=True, equal_focal=False, sigma_px=0.03)
    assert r.summary.converged, r.summary.message
    d = photopose.datum_transform(r.points, pts, scale=True)
    assert d.rms < 0.02
    np.testing.assert_allclose(r.intrinsics[:4], INTR[:4], atol=5 * r.intrinsic_sigma[:4].max())
    assert r.point_covariance.shape == (len(pts), 3, 3)
    np.testing.assert_allclose(np.sqrt(np.diagonal(r.point_covariance, axis1=1, axis2=2)), r.point_sigma)
    assert len(r.image_rms) == len(poses) and np.all(r.image_rms < 0.1)


def test_bundle_adjust_rejects_unknown_options_and_bad_sizes():
    poses, pts, obs = synthetic_block(4)
    i, j = obs[:, 0].astype(np.int32), obs[:, 1].astype(np.int32)
    with pytest.raises(ValueError, match="unknown option 'sigma'"):
        photopose.bundle_adjust(poses, pts, INTR, i, j, obs[:, 2:], sigma=0.1)
    with pytest.raises(ValueError, match="same length"):
        photopose.bundle_adjust(poses, pts, INTR, i[:-1], j, obs[:, 2:])
    with pytest.raises(ValueError, match="loss must be"):
        photopose.bundle_adjust(poses, pts, INTR, i, j, obs[:, 2:], loss="l1")


@pytest.mark.parametrize("solver", ["sparse_schur", "iterative_schur", "dense_schur"])
@pytest.mark.parametrize("loss", ["huber", "cauchy", "none"])
def test_solvers_and_losses_agree_and_reject_gross_errors(solver, loss):
    poses, pts, obs = synthetic_block(8, seed=2)
    obs = obs.copy()
    bad = [5, 60, 130]
    obs[bad, 2] += 3.0
    i, j = obs[:, 0].astype(np.int32), obs[:, 1].astype(np.int32)
    r = photopose.bundle_adjust(poses, pts + 0.5, INTR, i, j, obs[:, 2:], solver=solver, loss=loss, sigma_px=0.03)
    assert r.summary.converged, r.summary.message
    assert not any(r.inlier[k] for k in bad) and sum(r.inlier) == len(obs) - len(bad)
    d = photopose.datum_transform(r.points, pts, scale=True)
    assert d.rms < 0.03


def test_projection_matches_the_camera_module():
    cam = photopose.Camera.from_dict({"model": "opencv", "width": 2448, "height": 2048,
                                      **dict(zip(("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"), INTR.tolist()))})
    rng = np.random.default_rng(1)
    pts_P = np.column_stack([rng.uniform(-500, 500, 40), rng.uniform(-400, 400, 40), rng.uniform(1200, 2200, 40)])
    np.testing.assert_allclose(photopose.bundle_project(INTR, photopose.Pose(), pts_P), cam.project(pts_P), atol=1e-8)
