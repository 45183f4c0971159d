"""Camera models (core/camera): projection against OpenCV, analytic Jacobians against finite
differences, undistortion round trips, model conversion, and camera files."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

import photopose
from photopose import Camera, read_camera, write_camera
from photopose.errors import InputError

OPENCV = {"model": "opencv", "width": 2448, "height": 2048, "fx": 2318.84, "fy": 2321.5, "cx": 1226.1, "cy": 1021.4,
          "k1": -0.071, "k2": 0.083, "p1": 0.00012, "p2": 0.00041, "k3": -0.015}
AUSTRALIS = {"model": "australis", "width": 2448, "height": 2048, "c": 8.0, "xp": 0.012, "yp": -0.021, "K1": -1.2e-4,
             "K2": 3.1e-6, "K3": -2.0e-8, "P1": 1.5e-5, "P2": -2.2e-5, "B1": 1.2e-4, "B2": -3.0e-5, "pixel_size_mm": 0.00345}


def points_in_view(n=300, seed=0):
    rng = np.random.default_rng(seed)
    z = rng.uniform(400, 2500, n)
    return np.column_stack([rng.uniform(-0.5, 0.5, n) * z, rng.uniform(-0.42, 0.42, n) * z, z])


@pytest.fixture(params=["opencv", "australis"])
def camera(request):
    return Camera.from_dict(OPENCV if request.param == "opencv" else AUSTRALIS)


def test_projection_matches_cv2_project_points():
    cam = Camera.from_dict(OPENCV)
    X = points_in_view()
    K = np.array([[OPENCV["fx"], 0, OPENCV["cx"]], [0, OPENCV["fy"], OPENCV["cy"]], [0, 0, 1]])
    dist = np.array([OPENCV[k] for k in ("k1", "k2", "p1", "p2", "k3")])
    ref, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), K, dist)
    np.testing.assert_allclose(cam.project(X), ref.reshape(-1, 2), atol=1e-8)


def test_undistort_matches_cv2_undistort_points():
    cam = Camera.from_dict(OPENCV)
    px = np.column_stack([np.linspace(0, 2447, 50), np.linspace(2047, 0, 50)])
    K = np.array([[OPENCV["fx"], 0, OPENCV["cx"]], [0, OPENCV["fy"], OPENCV["cy"]], [0, 0, 1]])
    dist = np.array([OPENCV[k] for k in ("k1", "k2", "p1", "p2", "k3")])
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)
    ref = cv2.undistortPoints(px.reshape(-1, 1, 2), K, dist, None, None, criteria=crit).reshape(-1, 2)
    # OpenCV iterates a fixed-point scheme to its criteria; the comparison is to its precision.
    np.testing.assert_allclose(cam.undistort(px), ref, atol=1e-7)


def test_points_behind_do_not_project(camera):
    out = camera.project(np.array([[0.0, 0, -100], [10, 10, 1000]]))
    assert np.isnan(out[0]).all() and np.isfinite(out[1]).all()
    assert camera.project_jacobian([0, 0, -1.0]) is None


def test_point_jacobian_matches_finite_differences(camera):
    for X in points_in_view(40, 1):
        _, J, _ = camera.project_jacobian(X)
        h = 1e-4 * X[2]
        fd = np.column_stack([(camera.project((X + h * e)[None]) - camera.project((X - h * e)[None]))[0] / (2 * h) for e in np.eye(3)])
        np.testing.assert_allclose(J, fd, rtol=1e-6, atol=1e-8)


def test_intrinsics_jacobian_matches_finite_differences(camera):
    d = camera.to_dict()
    for X in points_in_view(10, 2):
        _, _, J = camera.project_jacobian(X)
        assert J.shape == (2, len(camera.intrinsic_names))
        for k, name in enumerate(camera.intrinsic_names):
            h = 1e-3 / max(np.linalg.norm(J[:, k]), 1e-12)  # moves the pixel by ~1e-3 px
            plus, minus = dict(d, **{name: d[name] + h}), dict(d, **{name: d[name] - h})
            fd = (Camera.from_dict(plus).project(X[None]) - Camera.from_dict(minus).project(X[None]))[0] / (2 * h)
            np.testing.assert_allclose(J[:, k], fd, rtol=1e-5, atol=1e-6 * (1 + np.abs(J[:, k]).max()), err_msg=name)


def test_undistort_distort_round_trip(camera):
    u, v = np.meshgrid(np.linspace(0, camera.width - 1, 35), np.linspace(0, camera.height - 1, 29))
    px = np.column_stack([u.ravel(), v.ravel()])
    xn = camera.undistort(px)
    assert np.isfinite(xn).all()
    np.testing.assert_allclose(camera.distort(xn), px, atol=1e-8)
    X = points_in_view(100, 3)
    np.testing.assert_allclose(camera.undistort(camera.project(X)), X[:, :2] / X[:, 2:], atol=1e-12)


def test_australis_image_convention():
    # No corrections: the image centre is pixel ((W-1)/2, (H-1)/2); y in mm points up.
    cam = Camera.from_dict({**AUSTRALIS, **{k: 0.0 for k in ("xp", "yp", "K1", "K2", "K3", "P1", "P2", "B1", "B2")}})
    np.testing.assert_allclose(cam.project(np.array([[0.0, 0, 1000]])), [[1223.5, 1023.5]], atol=1e-9)
    # A principal point offset xp > 0, yp > 0 moves the axis right and up in the image.
    shifted = Camera.from_dict({**cam.to_dict(), "xp": 0.0345, "yp": 0.0345})
    np.testing.assert_allclose(shifted.project(np.array([[0.0, 0, 1000]])), [[1233.5, 1013.5]], atol=1e-9)
    # x̄ + Δx = ideal with Δx = x̄ K1 r²: K1 < 0 puts the measured point farther out than the ideal.
    barrel = Camera.from_dict({**cam.to_dict(), "K1": -1e-3})
    X = np.array([[400.0, 0, 1000]])
    assert barrel.project(X)[0, 0] > cam.project(X)[0, 0]


def test_pinhole_conversion_is_exact_both_ways():
    pin = Camera.from_dict({**OPENCV, **{k: 0.0 for k in ("k1", "k2", "p1", "p2", "k3")}})
    conv = pin.convert("australis", pixel_size_mm=0.00345)
    assert conv.exact and conv.max_px < 1e-6
    a = conv.camera.to_dict()
    assert a["c"] == pytest.approx(OPENCV["fy"] * 0.00345)
    assert a["B1"] == pytest.approx(OPENCV["fy"] / OPENCV["fx"] - 1)
    back = conv.camera.to_opencv().to_dict()
    for k in ("fx", "fy", "cx", "cy"):
        assert back[k] == pytest.approx(OPENCV[k], rel=1e-9)


@pytest.mark.parametrize("src,dst", [(OPENCV, "australis"), (AUSTRALIS, "opencv")])
def test_distorted_conversion_reports_its_true_residual(src, dst):
    cam = Camera.from_dict(src)
    conv = cam.convert(dst)
    assert conv.camera.model == dst
    assert conv.rms_px < 0.05
    # Check the reported residual on rays the fit did not see.
    rng = np.random.default_rng(4)
    px = rng.uniform([0, 0], [cam.width - 1, cam.height - 1], (2000, 2))
    err = np.linalg.norm(conv.camera.distort(cam.undistort(px)) - px, axis=1)
    assert np.sqrt(np.mean(err**2)) < 2 * conv.rms_px + 1e-9
    assert err.max() <= 1.5 * conv.max_px + 1e-9


def test_to_dict_from_dict_round_trip(camera):
    again = Camera.from_dict(camera.to_dict())
    assert again == camera
    assert list(camera.to_dict())[:3] == ["model", "width", "height"]


def test_read_write_camera(tmp_path, camera):
    p = tmp_path / "cam.json"
    write_camera(p, camera)
    assert read_camera(p) == camera
    assert not [f for f in tmp_path.iterdir() if f.name != "cam.json"]  # no temporary left behind
    assert json.loads(p.read_text())["model"] == camera.model


def test_read_shared_sample_camera(samples):
    cam = read_camera(samples / "camera.json")
    assert (cam.model, cam.width, cam.height) == ("opencv", 2448, 2048)


@pytest.mark.parametrize(
    "change,field,words",
    [
        ({"fx": None}, "fx", "missing"),
        ({"model": None}, "model", "missing"),
        ({"width": None}, "width", "missing"),
        ({"fx": "2300"}, "fx", "number"),
        ({"k1": True}, "k1", "number"),
        ({"width": 2448.5}, "width", "integer"),
        ({"height": 0}, "height", "> 0"),
        ({"model": "fisheye"}, "model", "unknown camera model"),
        ({"fx": 0}, "fx", "> 0"),
        ({"fy": -1.0}, "fy", "> 0"),
        ({"k4": 0.1}, "k4", "unknown key"),
    ],
)
def test_read_camera_errors_name_file_and_field(tmp_path, change, field, words):
    d = dict(OPENCV)
    for k, v in change.items():
        if v is None:
            d.pop(k)
        else:
            d[k] = v
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))
    with pytest.raises(InputError) as e:
        read_camera(p)
    assert e.value.path == str(p) and e.value.field == field
    assert words in str(e.value)


def test_read_camera_file_errors(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_camera(tmp_path / "none.json")
    p = tmp_path / "broken.json"
    p.write_text("{ not json")
    with pytest.raises(InputError, match="invalid JSON"):
        read_camera(p)
    p.write_text(json.dumps({**AUSTRALIS, "pixel_size_mm": 0}))
    with pytest.raises(InputError, match="pixel_size_mm"):
        read_camera(p)


def test_constructor_is_strict():
    with pytest.raises(ValueError, match="missing camera parameter"):
        Camera("opencv", 10, 10, {"fx": 1.0})
    with pytest.raises(ValueError, match="unknown camera model"):
        Camera("pinhole", 10, 10, {})
    assert photopose.Camera is Camera
