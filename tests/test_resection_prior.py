"""Space resection with few codes and a prior (plain dots matched by projection at the prior),
and the distortion-fold gate. Every answer is a pose within its own sigmas or a refusal."""

from __future__ import annotations

import numpy as np
import pytest

from photopose import Camera, Pose, resect
from photopose.io import TargetField
from test_resection import CAMERA, assert_honest, make_scene


def few_codes(seed, n_codes=4, noise_px=0.02, n=80):
    """A scene in which only `n_codes` targets show their code; the rest are plain dots."""
    s = make_scene(seed, noise_px=noise_px, n=n)
    ids = np.full_like(s.ids, -1)
    keep = np.random.default_rng(seed).choice(len(ids), n_codes, replace=False)
    ids[keep] = s.ids[keep]
    return s, ids


def nudge(pose: Pose, d, rotvec):
    """pose moved by d (mm, in W) and turned by the rotation vector rotvec (rad, in W)."""
    c, s = np.cos(np.linalg.norm(rotvec)), np.sin(np.linalg.norm(rotvec))
    k = rotvec / max(np.linalg.norm(rotvec), 1e-300)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    R = np.eye(3) + s * K + (1 - c) * K @ K
    return Pose.from_matrix(np.hstack([R @ pose.R, (pose.t + d)[:, None]]), tol=1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_four_codes_and_plain_dots_with_a_prior(seed):
    s, ids = few_codes(seed)
    r = resect(ids, s.xy, s.camera, s.field)
    assert not r.ok and "too few targets" in r.reason and "prior" in r.reason
    r = resect(ids, s.xy, s.camera, s.field, prior=nudge(s.W_from_P, [1.5, -1.0, 2.0], np.radians([0.1, -0.05, 0.08])))
    assert assert_honest(r, s.W_from_P), r.reason
    assert r.summary.init == "prior" and r.summary.n_id_matches == 4
    # Dots closer than the ambiguity distance (10 px) to another are rightly left out.
    assert r.summary.n_plain_matches >= 0.85 * (len(ids) - 4) and r.n_points == 4 + r.summary.n_plain_matches


def test_a_prior_centimetres_off_still_finds_the_dots():
    # The codes alone pull the prior close enough for the 5 px gate.
    s, ids = few_codes(11, n_codes=5)
    r = resect(ids, s.xy, s.camera, s.field, prior=nudge(s.W_from_P, [15.0, -10.0, 8.0], np.radians([0.6, -0.4, 0.5])))
    assert assert_honest(r, s.W_from_P), r.reason
    assert r.summary.n_plain_matches > 40


def test_too_few_codes_for_a_prior_refused():
    s, ids = few_codes(3, n_codes=2)
    r = resect(ids, s.xy, s.camera, s.field, prior=s.W_from_P)
    assert not r.ok and "too few targets" in r.reason and "at least 3" in r.reason
    with pytest.raises(ValueError, match="min_coded_with_prior"):
        resect(ids, s.xy, s.camera, s.field, prior=s.W_from_P, min_coded_with_prior=2)


@pytest.mark.parametrize("seed", range(30))
def test_wrong_priors_never_give_a_wrong_pose(seed):
    rng = np.random.default_rng(1000 + seed)
    s, ids = few_codes(seed, n_codes=int(rng.integers(3, 6)))
    dt = rng.uniform(20, 300)
    dang = rng.uniform(1, 30)
    prior = nudge(s.W_from_P, rng.normal(size=3) * dt / np.sqrt(3), np.radians(rng.normal(size=3) * dang / np.sqrt(3)))
    assert_honest(resect(ids, s.xy, s.camera, s.field, prior=prior), s.W_from_P, f"seed {seed}")


@pytest.mark.parametrize("shift", [(40.0, 0.0), (0.0, 40.0), (40.0, 40.0)])
def test_prior_one_grid_pitch_off_on_a_regular_grid(shift):
    # A regular plain grid matches just as uniquely one pitch off: the codes must disagree.
    g = np.arange(0, 1000, 40.0)
    xx, yy = np.meshgrid(g, g)
    xyz = np.column_stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)])
    s = make_scene(5, noise_px=0.02, field_xyz=xyz, tilt_deg=4)
    ids = np.full_like(s.ids, -1)
    ids[:: max(1, len(ids) // 4)][:4] = s.ids[:: max(1, len(ids) // 4)][:4]
    assert (ids >= 0).sum() == 4
    prior = Pose.from_matrix(np.hstack([s.W_from_P.R, (s.W_from_P.t + [shift[0], shift[1], 0.0])[:, None]]), tol=1e-9)
    r = resect(ids, s.xy, s.camera, s.field, prior=prior, outlier_threshold_px=3.0)
    assert_honest(r, s.W_from_P, f"shift {shift}")


def test_plain_dots_at_a_prior_can_be_switched_off():
    s, ids = few_codes(4)
    r = resect(ids, s.xy, s.camera, s.field, prior=s.W_from_P, match_plain=False)
    assert not r.ok and "too few targets" in r.reason


# ---- the distortion fold ----

# Strong barrel distortion: rho(r) = r (1 - 0.5 r^2) turns at r^2 = 2/3 (rho = 0.544, 544 px);
# a ray at r = 1 (45 deg) would fold back onto rho = 0.5, 500 px from the centre.
FOLD_CAMERA = {"model": "opencv", "width": 2448, "height": 2048, "fx": 1000.0, "fy": 1000.0, "cx": 1224.0, "cy": 1024.0,
               "k1": -0.5, "k2": 0.0, "p1": 0.0, "p2": 0.0, "k3": 0.0}


def fold_scene(n_valid=40, seed=0):
    cam = Camera.from_dict(FOLD_CAMERA)
    assert cam.fold_r2 == pytest.approx(2 / 3)
    rng = np.random.default_rng(seed)
    W_from_P = Pose.from_opk(0.0, 0.0, 1000.0, 180.0, 2.0, 10.0)
    # Valid targets: rays within r < 0.7 at 950-1050 mm depth; ghosts: rays at r = 1.0.
    r = 0.7 * np.sqrt(rng.uniform(0, 1, n_valid))
    a = rng.uniform(0, 2 * np.pi, n_valid)
    z = rng.uniform(950, 1050, n_valid)
    valid_P = np.column_stack([r * np.cos(a) * z, r * np.sin(a) * z, z])
    ghost_P = np.array([[1000.0, 0.0, 1000.0], [0.0, -1000.0, 1000.0]])
    return cam, W_from_P, valid_P, ghost_P


def folded_pixel(P):
    """Where the polynomial (without the fold test) would put a point: what a solver that
    ignores the fold would match."""
    x, y = P[:, 0] / P[:, 2], P[:, 1] / P[:, 2]
    a = 1 - 0.5 * (x * x + y * y)
    return np.column_stack([1000 * a * x + 1224, 1000 * a * y + 1024])


def test_points_beyond_the_fold_do_not_project():
    cam, _, valid_P, ghost_P = fold_scene()
    assert np.isfinite(cam.project(valid_P)).all()
    assert np.isnan(cam.project(ghost_P)).all()
    np.testing.assert_allclose(folded_pixel(ghost_P), [[1724, 1024], [1224, 524]])


def test_a_detection_matching_a_folded_projection_is_excluded():
    # Ghost detections exactly where the folded polynomial puts two targets outside the field
    # of view (e.g. reflections decoded with those IDs): they fit the polynomial perfectly but
    # are no valid image points, so they are outliers, counted in summary.n_beyond_fold.
    cam, W_from_P, valid_P, ghost_P = fold_scene()
    rng = np.random.default_rng(1)
    pts_P = np.vstack([valid_P, ghost_P])
    xy = np.vstack([cam.project(valid_P), folded_pixel(ghost_P)]) + rng.normal(0, 0.02, (len(pts_P), 2))
    ids = 100 + np.arange(len(pts_P))
    field = TargetField(ids, W_from_P.apply(pts_P))
    r = resect(ids, xy, cam, field)
    assert assert_honest(r, W_from_P), r.reason
    assert sorted(r.outliers) == ids[-2:].tolist() and r.summary.n_beyond_fold == 2
    r = resect(ids, xy, cam, field, prior=W_from_P)
    assert assert_honest(r, W_from_P) and sorted(r.outliers) == ids[-2:].tolist()


def test_too_few_valid_points_besides_folded_ones_refused_with_the_reason():
    cam, W_from_P, valid_P, ghost_P = fold_scene(n_valid=5, seed=2)
    pts_P = np.vstack([valid_P, ghost_P])
    xy = np.vstack([cam.project(valid_P), folded_pixel(ghost_P)])
    ids = 100 + np.arange(len(pts_P))
    r = resect(ids, xy, cam, TargetField(ids, W_from_P.apply(pts_P)), prior=W_from_P)
    assert not r.ok and "too few targets" in r.reason and "fold" in r.reason, r.reason
