"""Mock renderer: projection truth, coverage, options, visibility, code layout, determinism."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from photopose import Pose
from photopose_mocks import scenes
from photopose_mocks.camera_model import CameraModel
from photopose_mocks.render import make_options, render_frame

CAM = scenes.sample_camera()
PINHOLE = {**CAM, "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0, "k3": 0.0}
FLAT = dict(noise=False, background=0.0, background_slope=(0.0, 0.0), vignetting=0.0, flash_falloff=0.0, retro_exponent=0.0)


def one_target(coded=True, code=None, radius_mm=4.0, u=(1.0, 0, 0), normal=(0, 0, 1.0), centre=(0, 0, 0)):
    code = int(scenes.valid_codes(14)[100]) if code is None else code
    return scenes.Scene([code if coded else scenes.PLAIN_ID_BASE], [coded], [centre], [normal], [u], radius_mm, 1.0, 14)


def K_dist(cam):
    K = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1.0]])
    return K, np.array([cam[k] for k in ("k1", "k2", "p1", "p2", "k3")])


def test_truth_matches_cv2_projectpoints():
    scene = scenes.sample_like_field(3)
    pose = scenes.random_view(np.random.default_rng(4), scene)
    r = render_frame(CAM, pose, scene, seed=1, noise=False)
    assert len(r.truth["targets"]) > 60
    R, t = np.asarray(pose.R), np.asarray(pose.t)
    K, dist = K_dist(CAM)
    idx = [scene.index(i) for i in r.ids]
    ref, _ = cv2.projectPoints(scene.centres[idx], cv2.Rodrigues(R.T)[0], -R.T @ t, K, dist)
    assert np.abs(ref[:, 0] - r.xy).max() < 1e-9


@pytest.mark.parametrize("model", ["opencv", "australis"])
def test_camera_model_round_trip(model):
    cam = CAM if model == "opencv" else {
        "model": "australis", "width": 2448, "height": 2048, "c": 8.0, "xp": 0.02, "yp": -0.015, "K1": 2.0e-3,
        "K2": -3.0e-5, "K3": 1.0e-7, "P1": 1.0e-5, "P2": -2.0e-5, "B1": 1.0e-4, "B2": -5.0e-5, "pixel_size_mm": 0.00345}
    m = CameraModel.from_dict(cam)
    gx, gy = np.meshgrid(np.linspace(-0.5, m.width - 0.5, 25), np.linspace(-0.5, m.height - 0.5, 21))
    uv = np.c_[gx.ravel(), gy.ravel()]
    xn = m.rays(uv)
    back = m.project(np.c_[xn * 1000.0, np.full(len(xn), 1000.0)])
    assert np.abs(back - uv).max() < 1e-8


def test_australis_without_distortion_is_a_pinhole():
    ps, c = 0.00345, 8.0
    cam = {"model": "australis", "width": 2448, "height": 2048, "c": c, "xp": 0.03, "yp": 0.02, "K1": 0.0, "K2": 0.0, "K3": 0.0,
           "P1": 0.0, "P2": 0.0, "B1": 0.0, "B2": 0.0, "pixel_size_mm": ps}
    X = np.random.default_rng(0).uniform([-400, -300, 800], [400, 300, 1500], (50, 3))
    uv = CameraModel.from_dict(cam).project(X)
    # y is up in Australis image coordinates: yp > 0 moves the principal point up (smaller v).
    cx, cy = (2448 - 1) / 2 + 0.03 / ps, (2048 - 1) / 2 - 0.02 / ps
    ref = np.c_[c / ps * X[:, 0] / X[:, 2] + cx, c / ps * X[:, 1] / X[:, 2] + cy]
    assert np.abs(uv - ref).max() < 1e-9


def test_australis_renders_like_equivalent_opencv():
    """A distortion-free Australis camera and the same pinhole in OpenCV form give the same frame."""
    ps = 0.00345
    aus = {"model": "australis", "width": 2448, "height": 2048, "c": CAM["fx"] * ps, "xp": 0.0, "yp": 0.0, "K1": 0.0, "K2": 0.0,
           "K3": 0.0, "P1": 0.0, "P2": 0.0, "B1": 0.0, "B2": 0.0, "pixel_size_mm": ps}
    ocv = {**PINHOLE, "cx": 1223.5, "cy": 1023.5}
    scene = scenes.sample_like_field(5, n_coded=10, n_plain=10)
    pose = scenes.look_at([500, 500, 1100], [500, 500, 0], roll_deg=20)
    a = render_frame(aus, pose, scene, noise=False)
    b = render_frame(ocv, pose, scene, noise=False)
    assert np.abs(a.xy - b.xy).max() < 1e-9
    assert np.abs(a.image.astype(int) - b.image).max() <= 1


def test_deterministic_for_a_seed():
    scene = scenes.sample_like_field(1, n_coded=20, n_plain=20)
    pose = scenes.look_at([500, 500, 1100], [500, 500, 0])
    kw = dict(glints=4, occluders=2, cable_ties=1, clutter=3)
    a = render_frame(CAM, pose, scene, seed=7, **kw)
    b = render_frame(CAM, pose, scene, seed=7, **kw)
    c = render_frame(CAM, pose, scene, seed=8, **kw)
    assert np.array_equal(a.image, b.image) and a.truth == b.truth
    assert not np.array_equal(a.image, c.image)


def test_coverage_sums_to_area_and_centroid_is_truth():
    """A large frontal dot: integrated brightness = ellipse area, centroid = projected centre."""
    scene = one_target(coded=False, radius_mm=10.0, centre=(3.3, -2.1, 0.0))
    pose = scenes.look_at([0.0, 0.0, 1000.0], [0.0, 0.0, 0.0])
    # A sharp image needs many samples; under the usual blur the default 2×2 is exact enough.
    for blur, S, tol_px in ((0.0, 8, 2e-3), (0.8, 2, 1e-4), (0.6, 2, 1e-4)):
        r = render_frame(PINHOLE, pose, scene, peak=1.0, bit_depth=16, blur_sigma_px=blur, supersample=S, **FLAT)
        img = r.image.astype(np.float64) / 65535
        area_px = math.pi * (10.0 * CAM["fx"] / 1000.0) ** 2
        assert img.sum() == pytest.approx(area_px, rel=2e-4)
        ys, xs = np.mgrid[: img.shape[0], : img.shape[1]]
        cx, cy = (img * xs).sum() / img.sum(), (img * ys).sum() / img.sum()
        t = r.truth["targets"][0]
        assert abs(cx - t["x"]) < tol_px and abs(cy - t["y"]) < tol_px
        assert t["radius_px"] == pytest.approx(10.0 * CAM["fx"] / 1000.0, rel=1e-3)


def test_options_are_validated():
    scene = one_target()
    pose = scenes.look_at([0, 0, 1000.0], [0, 0, 0])
    with pytest.raises(TypeError, match="unknown render option.*blur_sigma"):
        render_frame(CAM, pose, scene, blur_sigma=0.7)
    for bad in (dict(supersample=0), dict(bit_depth=9), dict(gain=0.0), dict(blur_sigma_px=-1.0), dict(noise="yes"),
                dict(glints=-1), dict(peak=float("nan")), dict(occluder_polygons=[[[0, 0], [1, 1]]])):
        with pytest.raises(ValueError):
            make_options(**bad)
    with pytest.raises(ValueError, match="unknown key"):
        render_frame({**CAM, "k4": 0.0}, pose, scene)
    with pytest.raises(ValueError, match="unknown model"):
        render_frame({**CAM, "model": "fisheye"}, pose, scene)


def test_bit_depth_and_saturation():
    scene = one_target()
    pose = scenes.look_at([0, 0, 1000.0], [0, 0, 0])
    r8 = render_frame(CAM, pose, scene, peak=2.0)
    assert r8.image.dtype == np.uint8 and r8.image.max() == 255 and r8.truth["targets"][0]["saturated"]
    r12 = render_frame(CAM, pose, scene, bit_depth=12, gain=0.5)
    assert r12.image.dtype == np.uint16 and r12.image.max() <= 4095 and not r12.truth["targets"][0]["saturated"]


def test_visibility_at_frame_edges():
    scene = scenes.sample_like_field(2)
    pose = scenes.look_at([500, 500, 600], [500, 500, 0], roll_deg=10)  # the frame cuts the field: many cut targets
    r = render_frame(CAM, pose, scene, noise=False)
    W, H = CAM["width"], CAM["height"]
    n_cut = 0
    for t in r.truth["targets"]:
        R = t["radius_px"] * (3 if t["coded"] else 2)
        margin = min(t["x"] + 0.5, W - 0.5 - t["x"], t["y"] + 0.5, H - 0.5 - t["y"])
        if margin > 1.15 * R + 1:
            assert t["fully_visible"], t
        elif margin < 0.85 * R + 1:
            assert not t["fully_visible"], t
            n_cut += 1
    assert n_cut >= 3
    # targets listed but whose centre is outside the frame are partly rendered, never fully visible
    assert all(not t["fully_visible"] for t in r.truth["targets"] if not (0 <= t["x"] < W and 0 <= t["y"] < H))


def test_occluders_hide_targets():
    scene = scenes.sample_like_field(2)
    pose = scenes.look_at([500, 500, 1100], [500, 500, 0])
    free = render_frame(CAM, pose, scene, noise=False)
    t = next(t for t in free.truth["targets"] if t["coded"] and t["fully_visible"])
    R = 3 * t["radius_px"]
    bar = [[t["x"] + 2.5 * R, t["y"] - 0.4 * R], [t["x"] + 2.5 * R, t["y"] - 2 * R], [t["x"] - 2.5 * R, t["y"] - 2 * R],
           [t["x"] - 2.5 * R, t["y"] - 0.4 * R]]  # covers the top part of the ring only
    r = render_frame(CAM, pose, scene, noise=False, occluder_polygons=[bar])
    flags = {x["id"]: x for x in r.truth["targets"]}
    assert flags[t["id"]]["occluded"] and not flags[t["id"]]["fully_visible"]
    assert sum(x["occluded"] for x in r.truth["targets"]) == 1
    iy, ix = int(round(t["y"] - 0.8 * R)), int(round(t["x"]))
    assert r.image[iy, ix] <= 4  # the occluder (level 0.01) replaces ring and background
    assert r.image[int(round(t["y"])), ix] == free.image[int(round(t["y"])), ix]  # the dot itself still shows
    rr = render_frame(CAM, pose, scene, noise=False, occluders=5, seed=3)
    assert 5 <= sum(x["occluded"] for x in rr.truth["targets"]) <= 10


def test_stickers_hide_the_surface():
    # `surface`: the part around the targets, lit and shaded like them; a target's sticker hides
    # it, so the annulus of a coded target stays at the background while the part beyond is lighter.
    scene = scenes.sample_like_field(2)
    pose = scenes.look_at([500, 500, 1100], [500, 500, 0])
    plain = render_frame(CAM, pose, scene, noise=False, background_slope=(0.0, 0.0))
    lit = render_frame(CAM, pose, scene, noise=False, background_slope=(0.0, 0.0), surface=0.1)
    t = next(x for x in lit.truth["targets"] if x["coded"] and x["fully_visible"])
    R = t["radius_px"]
    annulus = int(round(t["y"])), int(round(t["x"] + 1.5 * R))
    assert lit.image[annulus] == plain.image[annulus]
    # Most of the frame is the part: its median is the background plus the shaded surface.
    assert np.median(plain.image) == 12 and 12 + 0.1 * 255 * 0.6 <= np.median(lit.image) <= 12 + 0.1 * 255 + 1
    with pytest.raises(ValueError, match="surface must be"):
        make_options(surface=-0.1)


def test_glints_and_cable_ties_are_flagged_when_they_touch():
    scene = scenes.sample_like_field(2)
    pose = scenes.look_at([500, 500, 1100], [500, 500, 0])
    r = render_frame(CAM, pose, scene, glints=8, cable_ties=3, clutter=5, seed=11)
    kinds = [o["kind"] for o in r.truth["overlays"]]
    assert sum(k.startswith("glint:") for k in kinds) == 8 and kinds.count("cable_tie") == 3
    for t in r.truth["targets"]:
        assert t["fully_visible"] == (t["in_frame"] and not t["occluded"] and not t["overlaid"])


def _read_bits(image, cam, pose, scene, i):
    """Reads the N bits of target i by sampling the ring at its known image (ellipse)."""
    n = scene.bits
    th = (np.arange(n) + 0.5) * 2 * np.pi / n
    c, r, u, v = scene.centres[i], scene.radius_mm[i], scene.u_axes[i], scene.v_axes[i]
    X = c + 2.5 * r * (np.cos(th)[:, None] * u + np.sin(th)[:, None] * v)
    uv = CameraModel.from_dict(cam).project(pose.inverse().apply(X)).astype(np.float32)
    vals = cv2.remap(image.astype(np.float32), uv[:, :1], uv[:, 1:], cv2.INTER_LINEAR)[:, 0]
    dot = image[int(round(uv[:, 1].mean())), int(round(uv[:, 0].mean()))]
    return (vals > 0.5 * (float(dot) + float(np.median(image)))).astype(int)


def test_code_layout_round_trip():
    rng = np.random.default_rng(5)
    codes = scenes.valid_codes(14)
    for trial in range(4):
        code = int(rng.choice(codes))
        normal = scenes._tilted_normals(rng, np.array([0.0, 0, 1]), 1, 40.0)[0]
        scene = one_target(code=code, radius_mm=5.0, normal=normal, u=scenes._random_u(rng, normal[None])[0])
        pose = scenes.look_at(rng.normal(0, 250, 3) * [1, 1, 0] + [0, 0, 900], [0, 0, 0], roll_deg=rng.uniform(-180, 180))
        img = render_frame(CAM, pose, scene, seed=trial).image
        bits = _read_bits(img, CAM, pose, scene, 0)
        assert bits.tolist() == scenes.code_bits(code, 14).tolist()
        assert scenes.code_value(bits) == code


def test_bit_order_is_counter_clockwise_on_the_face():
    """Independent of the renderer's own projection: a camera straight above a face-up
    target, with the image x along W's +x, sees W's +y as image −y (up). Counter-clockwise
    as seen on the face is then counter-clockwise in the picture: bit k at picture angle
    (k + ½)·360°/N measured from +x towards picture-up."""
    code = 0b00000010000111  # sectors 0, 1, 2 and 7 set
    pose = Pose(np.diag([1.0, -1.0, -1.0]), np.array([0.0, 0.0, 1000.0]))
    scene = one_target(code=code, radius_mm=6.0)
    img = render_frame(PINHOLE, pose, scene, noise=False).image.astype(float)
    cx, cy, rad = PINHOLE["cx"], PINHOLE["cy"], 2.5 * 6.0 * CAM["fx"] / 1000.0
    for k in range(14):
        a = (k + 0.5) * 2 * np.pi / 14
        val = img[int(round(cy - rad * math.sin(a))), int(round(cx + rad * math.cos(a)))]
        assert (val > 100) == (k in (0, 1, 2, 7)), k


def test_rendered_pose_in_truth():
    scene = one_target()
    pose = Pose.from_opk(10, -20, 1000, 175, 4, 30)
    truth = render_frame(CAM, pose, scene).truth
    assert np.allclose(truth["pose_W_from_P"]["R"], pose.R) and np.allclose(truth["pose_W_from_P"]["t"], pose.t)
    assert np.allclose(truth["pose_W_from_P"]["omega_phi_kappa_deg"], [175, 4, 30])


def test_raised_target_hides_the_one_behind():
    """Seen obliquely, a target on a 30 mm post covers part of its neighbour on the plane:
    the neighbour is flagged occluded and the image shows the front sticker, not a sum."""
    codes = scenes.valid_codes(14)
    scene = scenes.Scene([int(codes[10]), int(codes[20])], [True, True], [[0, 0, 0], [0, 30.0, 30.0]], [[0, 0, 1]] * 2,
                         [[1, 0, 0]] * 2, 4.0, 1.0, 14)
    pose = scenes.look_at([100, 700, 700], [0, 15, 15])
    r = render_frame(CAM, pose, scene, noise=False, peak=0.5, retro_exponent=0.0, flash_falloff=0.0, vignetting=0.0)
    t = {x["id"]: x for x in r.truth["targets"]}
    back, front = t[int(codes[10])], t[int(codes[20])]
    assert back["occluded"] and not back["fully_visible"]
    assert front["fully_visible"] and not front["occluded"]
    assert r.image.max() <= round(255 * (0.5 + 0.047 + 0.01)) + 1  # overlapping patterns are not added up


@pytest.mark.parametrize("model", ["opencv", "australis"])
def test_numpy_camera_models_agree_with_the_core(model):
    """Two independent implementations of SPEC §2 (this numpy one and the C++ core's)."""
    import photopose

    if not hasattr(photopose, "Camera"):
        pytest.skip("photopose.Camera not built")
    cam = CAM if model == "opencv" else {
        "model": "australis", "width": 2448, "height": 2048, "c": 8.0, "xp": 0.02, "yp": -0.015, "K1": 2.0e-3,
        "K2": -3.0e-5, "K3": 1.0e-7, "P1": 1.0e-4, "P2": -2.0e-4, "B1": 1.0e-3, "B2": -5.0e-4, "pixel_size_mm": 0.00345}
    X = np.random.default_rng(0).uniform([-400, -300, 800], [400, 300, 1500], (200, 3))
    core = np.asarray(photopose.Camera.from_dict(cam).project(X))
    assert np.abs(CameraModel.from_dict(cam).project(X) - core).max() < 1e-9
