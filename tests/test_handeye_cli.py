"""`photopose handeye` and `photopose pose` end to end on rendered frames: the seed's chain
(Eq. 11–13) against the simulated truth, joint stations, a bad station, bad input."""

import json

import numpy as np
import pytest

from conftest import run_cli
from photopose import Pose
from photopose.pipeline import correction
from photopose.io import PointSet, write_field, write_json, write_points

scenes = pytest.importorskip("photopose_mocks.scenes")
render = pytest.importorskip("photopose_mocks.render")


def angle_deg(a, b):
    return correction(a, b, 0, 0).angle_deg


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    """Three calibration stations and one test pose, rendered; tracker points with noise."""
    from photopose.imageio import write_image

    d = tmp_path_factory.mktemp("cell")
    hs = scenes.handeye_stations(seed=3, n_stations=4)
    rng = np.random.default_rng(0)
    write_json(d / "camera.json", hs.camera)
    write_field(d / "field.csv", hs.scene.field())
    for i in range(4):
        write_image(d / f"s{i}.png", render.render_frame(hs.camera, hs.W_from_P[i], hs.scene, seed=i).image)
        write_points(d / f"cp{i}.csv", hs.measured_control(i, rng))
    return d, hs


def handeye(d, stations, *extra):
    args = ["handeye", "--camera", d / "camera.json", "--field", d / "field.csv", "--json", *extra]
    for i in stations:
        args += ["--image", d / f"s{i}.png", "--control-points", d / f"cp{i}.csv"]
    return run_cli(*args)


def test_one_station_then_end_pose(cell, tmp_path):
    d, hs = cell
    r = handeye(d, [0], "--out", tmp_path / "he.json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert {"R", "t", "datum_rms_mm", "stations", "sigma"} <= set(out) and out["datum_rms_mm"] < 1e-6
    saved = json.loads((tmp_path / "he.json").read_text())
    M_from_P = Pose(np.array(saved["R"]), np.array(saved["t"]))
    np.testing.assert_allclose(saved["R"], out["R"]) and np.testing.assert_allclose(saved["t"], out["t"])
    # Tracker noise ~20 µm on points 180 mm apart: ~0.01°; the resection adds little.
    assert np.linalg.norm(M_from_P.t - hs.M_from_P.t) < 0.15 and angle_deg(M_from_P, hs.M_from_P) < 0.04

    r = run_cli("pose", d / "s3.png", "--camera", d / "camera.json", "--field", d / "field.csv", "--handeye", tmp_path / "he.json", "--json")
    assert r.returncode == 0, r.stderr
    p = json.loads(r.stdout)
    assert {"R", "t", "omega_phi_kappa_deg", "rms_px", "n_points", "sigma", "sigma_with_handeye"} <= set(p)
    W_from_M = Pose(np.array(p["R"]), np.array(p["t"]))
    truth = hs.W_from_M[3]
    assert np.linalg.norm(W_from_M.t - truth.t) < 0.2 and angle_deg(W_from_M, truth) < 0.04
    np.testing.assert_allclose(p["omega_phi_kappa_deg"], W_from_M.opk()[3:], atol=1e-9)
    assert all(s > 0 for s in p["sigma"]) and p["sigma_with_handeye"][3] > p["sigma"][3]
    r = run_cli("pose", d / "s3.png", "--camera", d / "camera.json", "--field", d / "field.csv", "--handeye", tmp_path / "he.json")
    assert r.returncode == 0 and "W_from_M" in r.stdout and "sigma" in r.stdout


def test_three_stations_joint_and_bad_station_flagged(cell, tmp_path):
    d, hs = cell
    r = handeye(d, [0, 1, 2], "--out", tmp_path / "he.json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["n_used"] == 3 and out["flagged"] == [] and len(out["stations"]) == 3
    assert all(s["chi2"] is not None for s in out["stations"]) and 0 < out["datum_rms_mm"] < 0.2
    # CP2 of station 1 off by 0.4 mm (a nest knocked, a wrong reflector): flagged, left out.
    pts = PointSet(*(lambda p: (p.names, p.xyz + np.array([[0, 0, 0], [0, 0.4, 0], [0, 0, 0]]), p.sigma))(
        __import__("photopose.io", fromlist=["read_points"]).read_points(d / "cp1.csv")))
    write_points(tmp_path / "cp1_bad.csv", pts)
    args = ["handeye", "--camera", d / "camera.json", "--field", d / "field.csv", "--out", tmp_path / "he2.json", "--json"]
    for img, cp in ((d / "s0.png", d / "cp0.csv"), (d / "s1.png", tmp_path / "cp1_bad.csv"), (d / "s2.png", d / "cp2.csv")):
        args += ["--image", img, "--control-points", cp]
    r = run_cli(*args)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["flagged"] == ["s1.png"] and out["n_used"] == 2
    assert json.loads((tmp_path / "he2.json").read_text())["stations"][1]["flagged"] is True
    # Two stations that disagree: refused, nothing written.
    args = args[:args.index("--image")] + ["--image", d / "s0.png", "--control-points", d / "cp0.csv",
                                           "--image", d / "s1.png", "--control-points", tmp_path / "cp1_bad.csv"]
    args[args.index("--out") + 1] = tmp_path / "he3.json"
    r = run_cli(*args)
    assert r.returncode == 1 and "disagree" in r.stderr and not (tmp_path / "he3.json").exists()


def test_bad_input(cell, tmp_path):
    d, _ = cell
    out = tmp_path / "he.json"
    base = ["handeye", "--camera", d / "camera.json", "--field", d / "field.csv", "--out", out]
    r = run_cli(*base, "--image", d / "s0.png", "--image", d / "s1.png", "--control-points", d / "cp0.csv")
    assert r.returncode == 2 and "pairs" in r.stderr
    (tmp_path / "nocp2.csv").write_text("name,x,y,z\nCP1,0,0,0\nCP3,1,1,0\nCP4,2,0,0\n")
    r = run_cli(*base, "--image", d / "s0.png", "--control-points", tmp_path / "nocp2.csv")
    assert r.returncode == 2 and "nocp2.csv" in r.stderr and "CP2" in r.stderr
    (tmp_path / "broken.png").write_text("not an image")
    r = run_cli(*base, "--image", d / "s0.png", "--control-points", d / "cp0.csv", "--image", tmp_path / "broken.png", "--control-points", d / "cp1.csv")
    assert r.returncode == 2 and "broken.png" in r.stderr
    (tmp_path / "tool.csv").write_text("name,x,y,z\nCP1,0,0,0\nCP2,180,0,0\nT9,0,100,0\n")
    r = run_cli(*base, "--tool", tmp_path / "tool.csv", "--image", d / "s0.png", "--control-points", d / "cp0.csv")
    assert r.returncode == 2 and "only 2 point name(s)" in r.stderr and "cp0.csv" in r.stderr
    # An image of another field: the resection refuses (exit 1).
    other = scenes.handeye_stations(seed=99, n_stations=1)
    write_field(tmp_path / "other.csv", other.scene.field())
    r = run_cli("handeye", "--camera", d / "camera.json", "--field", tmp_path / "other.csv", "--out", out,
                "--image", d / "s0.png", "--control-points", d / "cp0.csv")
    assert r.returncode == 1 and "s0.png" in r.stderr
    assert not out.exists() and [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_pose_refuses_and_bad_handeye(cell, tmp_path):
    from photopose.imageio import write_image

    d, _ = cell
    write_json(tmp_path / "he.json", {"R": np.eye(3).tolist(), "t": [0, 0, 0]})
    write_image(tmp_path / "dark.png", np.zeros((2048, 2448), np.uint8))
    r = run_cli("pose", tmp_path / "dark.png", "--camera", d / "camera.json", "--field", d / "field.csv", "--handeye", tmp_path / "he.json", "--json")
    assert r.returncode == 1 and "too few targets" in r.stderr and "error code 1" in r.stderr
    refused = json.loads(r.stdout)
    assert refused["ok"] is False and refused["error_code"] == 1 and "too few targets" in refused["reason"]
    write_json(tmp_path / "bad.json", {"R": [[1, 0], [0, 1]], "t": [0, 0, 0]})
    r = run_cli("pose", d / "s3.png", "--camera", d / "camera.json", "--field", d / "field.csv", "--handeye", tmp_path / "bad.json")
    assert r.returncode == 2 and "bad.json" in r.stderr
    r = run_cli("pose", tmp_path / "missing.png", "--camera", d / "camera.json", "--field", d / "field.csv", "--handeye", tmp_path / "he.json")
    assert r.returncode == 2 and "missing.png" in r.stderr
