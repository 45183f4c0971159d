"""Space resection (core/resection): true poses from the shared samples, and a degenerate suite
in which every answer is a pose within its own stated uncertainty or a refusal with a reason."""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import pytest

import photopose
from photopose import Camera, Pose, read_camera, resect
from photopose.io import TargetField, read_field

CAMERA = {"model": "opencv", "width": 2448, "height": 2048, "fx": 2318.84, "fy": 2318.84, "cx": 1226.1, "cy": 1021.4,
          "k1": -0.071, "k2": 0.083, "p1": 0.00012, "p2": 0.00041, "k3": -0.015}


@dataclass
class Scene:
    camera: Camera
    field: TargetField
    W_from_P: Pose
    ids: np.ndarray
    xy: np.ndarray


def make_scene(seed=0, distance=1100.0, noise_px=0.0, n=60, relief_mm=30.0, tilt_deg=8.0, camera=None, field_xyz=None):
    rng = np.random.default_rng(seed)
    cam = camera or Camera.from_dict(CAMERA)
    if field_xyz is None:
        field_xyz = np.column_stack([rng.uniform(0, 1000, n), rng.uniform(0, 1000, n), rng.uniform(0, relief_mm, n) * (np.arange(n) % 3 == 0)])
    ids = 100 + 7 * np.arange(len(field_xyz))
    W_from_P = Pose.from_opk(500 + rng.normal(0, 50), 500 + rng.normal(0, 50), distance,
                             180 + rng.normal(0, tilt_deg), rng.normal(0, tilt_deg), rng.uniform(-180, 180))
    xy = cam.project(W_from_P.inverse().apply(field_xyz))
    inside = np.isfinite(xy).all(axis=1) & (xy[:, 0] >= 0) & (xy[:, 1] >= 0) & (xy[:, 0] < cam.width) & (xy[:, 1] < cam.height)
    xy = xy[inside] + rng.normal(0, noise_px, (inside.sum(), 2))
    return Scene(cam, TargetField(ids, field_xyz), W_from_P, ids[inside], xy)


def pose_error(a: Pose, b: Pose):
    dt = np.linalg.norm(a.t - b.t)
    # The angle from both sin and cos: arccos alone cannot resolve angles below ~2e-8 rad.
    D = a.R.T @ b.R
    sin = np.linalg.norm([D[2, 1] - D[1, 2], D[0, 2] - D[2, 0], D[1, 0] - D[0, 1]]) / 2
    return dt, np.degrees(np.arctan2(sin, (np.trace(D) - 1) / 2))


def assert_honest(r, truth: Pose, what=""):
    """A refusal with a reason, or a pose within 6 of its own sigmas (plus rounding)."""
    if not r.ok:
        assert r.reason and r.pose is None, what
        return False
    assert r.reason == ""
    dt, dang = pose_error(r.pose, truth)
    assert dt <= 6 * np.linalg.norm(r.sigma[:3]) + 1e-4, f"{what}: position off by {dt} mm, sigma {r.sigma[:3]}"
    assert dang <= 6 * np.linalg.norm(r.sigma[3:]) + 1e-5, f"{what}: attitude off by {dang} deg, sigma {r.sigma[3:]}"
    return True


# ---- the shared samples ----

def sample_frames(samples):
    truth = json.loads((samples / "truth.json").read_text())
    for frame in truth["images"]:
        t = frame["targets"]
        ids = np.array([x["id"] if x["coded"] else -1 for x in t])
        xy = np.array([[x["x"], x["y"]] for x in t])
        P = frame["pose_W_from_P"]
        yield ids, xy, Pose.from_matrix(np.hstack([np.array(P["R"]), np.array(P["t"])[:, None]]), tol=1e-6)


def test_samples_true_positions_give_true_pose(samples):
    cam, field = read_camera(samples / "camera.json"), read_field(samples / "field.csv")
    for ids, xy, truth in sample_frames(samples):
        r = resect(ids, xy, cam, field)
        assert r.ok, r.reason
        dt, dang = pose_error(r.pose, truth)
        assert dt < 1e-3 and dang < 1e-5
        assert r.rms_px < 1e-3 and r.outliers == [] and r.n_points == (ids >= 0).sum()
        assert r.covariance.shape == (6, 6) and r.sigma.shape == (6,)
        np.testing.assert_allclose(r.sigma, np.sqrt(np.diag(r.covariance)) * np.r_[1, 1, 1, [180 / np.pi] * 3])
        assert r.residuals_px.shape == (r.n_points, 2)


def test_samples_with_centroid_noise_are_within_sigma(samples):
    cam, field = read_camera(samples / "camera.json"), read_field(samples / "field.csv")
    rng = np.random.default_rng(7)
    for ids, xy, truth in sample_frames(samples):
        for _ in range(5):
            assert assert_honest(resect(ids, xy + rng.normal(0, 0.012, xy.shape), cam, field), truth)


# ---- interface ----

def test_accepts_a_detections_object_and_a_prior():
    s = make_scene(1, noise_px=0.02)

    class Detections:  # the shape of photopose.detect's result
        ids, xy = s.ids, s.xy

    r1 = resect(Detections(), s.camera, s.field)
    r2 = resect(Detections(), camera=s.camera, field=s.field, prior=r1.pose)
    assert r1.ok and r2.ok and r2.summary.init == "prior"
    assert pose_error(r1.pose, r2.pose)[0] < 1e-6


def test_unknown_or_bad_options_are_errors():
    s = make_scene(1)
    with pytest.raises(TypeError, match="unknown resection option"):
        resect(s.ids, s.xy, s.camera, s.field, max_rms=2)
    with pytest.raises(ValueError, match="min_points"):
        resect(s.ids, s.xy, s.camera, s.field, min_points=3)
    with pytest.raises(ValueError, match="differ in length"):
        resect(s.ids[:-1], s.xy, s.camera, s.field)
    with pytest.raises(TypeError):
        resect(s.ids, s.xy, CAMERA, s.field)


def test_plain_dots_are_added_by_projection():
    s = make_scene(2, noise_px=0.02, n=80)
    ids = s.ids.copy()
    ids[::2] = -1  # half the targets seen as plain dots
    # An extra plain dot far from any target must stay unmatched.
    xy = np.vstack([s.xy, [[5.0, 5.0]]])
    ids = np.append(ids, -1)
    r = resect(ids, xy, s.camera, s.field)
    assert assert_honest(r, s.W_from_P)
    assert r.summary.n_plain_matches == (s.ids[::2]).size
    assert sorted(r.used_ids) == sorted(s.ids.tolist())
    r = resect(ids, xy, s.camera, s.field, match_plain=False)
    assert r.ok and r.n_points == (ids >= 0).sum()


def test_ambiguous_plain_dots_are_not_matched():
    s = make_scene(3, noise_px=0.02)
    ids, xy = s.ids.copy(), s.xy.copy()
    ids[0] = -1
    # A second plain dot 2 px from the first: neither is unique.
    xy = np.vstack([xy, xy[0] + [2.0, 0.0]])
    ids = np.append(ids, -1)
    r = resect(ids, xy, s.camera, s.field)
    assert r.ok and r.summary.n_plain_matches == 0 and s.ids[0] not in r.used_ids


# ---- the degenerate suite: a pose within tolerance or a refusal, never a wrong pose ----

def test_three_points_refused():
    s = make_scene(4)
    r = resect(s.ids[:3], s.xy[:3], s.camera, s.field)
    assert not r.ok and "too few" in r.reason


def test_collinear_field_refused():
    t = np.linspace(0, 1000, 30)
    s = make_scene(5, field_xyz=np.column_stack([t, 0.7 * t + 100, 0.02 * t]), noise_px=0.02)
    r = resect(s.ids, s.xy, s.camera, s.field)
    assert not r.ok, r
    assert r.reason


@pytest.mark.parametrize("seed", range(5))
def test_points_on_a_line_in_the_image_refused(seed):
    # Field points in a plane through the camera centre project onto one image line.
    s0 = make_scene(seed)
    rng = np.random.default_rng(seed)
    d = rng.uniform(600, 1500, 40)
    u = rng.uniform(-0.4, 0.4, 40)
    pts_P = np.column_stack([u * d, 0.3 * u * d + 0.05 * d, d])  # plane through the origin of P
    field = TargetField(100 + 7 * np.arange(40), s0.W_from_P.apply(pts_P))
    xy = s0.camera.project(pts_P) + rng.normal(0, 0.02, (40, 2))
    r = resect(field.ids, xy, s0.camera, field)
    assert not assert_honest(r, s0.W_from_P), "a pose from image points on a line"


@pytest.mark.parametrize("seed", range(10))
def test_wrong_field_refused(seed):
    s = make_scene(seed, noise_px=0.02)
    other = make_scene(seed + 100)  # same ids, different positions
    r = resect(s.ids, s.xy, s.camera, other.field)
    assert not r.ok, f"a pose from the wrong field: {r}"
    shuffled = TargetField(np.random.default_rng(seed).permutation(s.field.ids), s.field.xyz)
    r = resect(s.ids, s.xy, s.camera, shuffled)
    assert not r.ok, f"a pose from shuffled ids: {r}"


@pytest.mark.parametrize("seed", range(20))
def test_thirty_percent_wrong_correspondences(seed):
    s = make_scene(seed, noise_px=0.03)
    rng = np.random.default_rng(seed)
    ids = s.ids.copy()
    wrong = rng.choice(len(ids), int(round(0.3 * len(ids))), replace=False)
    ids[wrong] = np.roll(ids[wrong], 1)  # each names another visible target
    r = resect(ids, s.xy, s.camera, s.field)
    if assert_honest(r, s.W_from_P, f"seed {seed}"):
        assert sorted(r.outliers) == sorted(ids[wrong].tolist())


@pytest.mark.parametrize("seed", range(5))
def test_field_behind_the_camera_refused(seed):
    # The field mirrored through the camera centre has the same image; every target is behind.
    s = make_scene(seed, noise_px=0.02, relief_mm=300)
    mirrored = TargetField(s.field.ids, 2 * s.W_from_P.t - s.field.xyz)
    r = resect(s.ids, s.xy, s.camera, mirrored)
    assert not r.ok, r
    r = resect(s.ids, s.xy, s.camera, mirrored, prior=s.W_from_P)
    assert not r.ok, r


@pytest.mark.parametrize("seed", range(10))
@pytest.mark.parametrize("distance", [800.0, 2000.0])
def test_fronto_parallel_planar_field(seed, distance):
    s = make_scene(seed, distance=distance, relief_mm=0.0, tilt_deg=0.0, noise_px=0.05)  # straight down, flat
    assert_honest(resect(s.ids, s.xy, s.camera, s.field), s.W_from_P)


@pytest.mark.parametrize("seed", range(30))
def test_random_corruptions_never_give_a_wrong_pose(seed):
    """Mixed troubles: few points, gross errors, duplicated ids, flat or steep views."""
    rng = np.random.default_rng(1000 + seed)
    s = make_scene(seed, distance=rng.uniform(700, 2200), noise_px=rng.uniform(0.0, 0.3), n=int(rng.integers(8, 80)),
                   relief_mm=rng.choice([0.0, 30.0, 200.0]), tilt_deg=rng.uniform(0, 25))
    ids, xy = s.ids.copy(), s.xy.copy()
    k = len(ids)
    bad = rng.random(k) < rng.uniform(0, 0.45)
    xy[bad] += rng.normal(0, 200, (bad.sum(), 2))
    if k > 2 and rng.random() < 0.3:
        ids[1] = ids[0]  # a duplicated ID
    r = resect(ids, xy, s.camera, s.field)
    assert_honest(r, s.W_from_P, f"seed {seed}")


def test_australis_camera_gives_the_same_pose():
    # The same scene through an australis camera (converted from the opencv one): the
    # resection works with either model and finds the true pose.
    s = make_scene(11, noise_px=0.0)
    cam_a = s.camera.to_australis()
    xy = cam_a.project(s.W_from_P.inverse().apply(s.field.xyz[np.isin(s.field.ids, s.ids)]))
    r = resect(s.ids, xy, cam_a, s.field)
    assert r.ok, r.reason
    dt, dang = pose_error(r.pose, s.W_from_P)
    assert dt < 1e-5 and dang < 1e-7
