import json

import numpy as np
import pytest

from conftest import run_cli
from photopose import Pose


def write(path, text):
    path.write_text(text)
    return path


@pytest.fixture
def pair(tmp_path):
    truth = Pose.from_opk(100, -50, 20, 1.5, -2.0, 30.0)
    pts = np.array([[0, 0, 0], [500, 0, 0], [0, 400, 0], [100, 100, 300], [450, 380, 120.0]])
    moved = truth.apply(pts)
    a = write(tmp_path / "a.csv", "name,x,y,z\n" + "".join(f"P{i},{p[0]},{p[1]},{p[2]}\n" for i, p in enumerate(pts)))
    b = write(tmp_path / "b.csv", "name,x,y,z,sx,sy,sz\n" + "".join(f"P{i},{p[0]},{p[1]},{p[2]},0.01,0.01,0.01\n" for i, p in enumerate(moved)))
    return truth, a, b


def test_transform_json(pair):
    truth, a, b = pair
    r = run_cli("transform", "--from", a, "--to", b, "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    np.testing.assert_allclose(out["R"], truth.R, atol=1e-9)
    np.testing.assert_allclose(out["t"], truth.t, atol=1e-6)
    np.testing.assert_allclose(out["omega_phi_kappa_deg"], [1.5, -2.0, 30.0], atol=1e-7)
    assert out["n_points"] == 5 and len(out["residuals"]) == 5 and out["rms_mm"] < 1e-6


def test_transform_human(pair):
    _, a, b = pair
    r = run_cli("transform", "--from", a, "--to", b, "--scale")
    assert r.returncode == 0 and "RMS" in r.stdout and "P4" in r.stdout


@pytest.mark.parametrize(
    "text, expect",
    [
        ("name,x,y\nP0,1,2\n", "missing column(s) z"),
        ("name,x,y,z\nP0,1,2,abc\nP1,1,2,3\nP2,3,4,5\n", ":2: field 'z': not a number"),
        ("name,x,y,z\nP0,1,2,3\nP0,1,2,4\nP2,3,4,5\n", ":3: field 'name': duplicate name 'P0'"),
        ("name,x,y,z\nQ0,1,2,3\nQ1,1,2,4\nP2,3,4,5\n", "only 1 point name(s) in common"),
        ("name,x,y,z\nP0,1,2,3,4\n", ":2: expected 4 values, got 5"),
        ("", "empty file"),
    ],
)
def test_transform_bad_input(pair, tmp_path, text, expect):
    _, a, _ = pair
    bad = write(tmp_path / "bad.csv", text)
    r = run_cli("transform", "--from", a, "--to", bad)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "bad.csv" in lines[0] and expect in lines[0], r.stderr


def test_transform_missing_file_and_usage(pair, tmp_path):
    _, a, _ = pair
    r = run_cli("transform", "--from", a, "--to", tmp_path / "nope.csv")
    assert r.returncode == 2 and "nope.csv: file not found" in r.stderr
    assert run_cli("transform", "--from", a).returncode == 2
    assert run_cli("no-such-command").returncode == 2


def test_point_and_field_files_round_trip(tmp_path):
    from photopose.io import PointSet, TargetField, read_field, read_points, write_field, write_points

    pts = PointSet(["CP1", "CP2"], np.array([[1.0, 2, 3], [4, 5, 6.5]]), np.full((2, 3), 0.015))
    write_points(tmp_path / "p.csv", pts)
    back = read_points(tmp_path / "p.csv")
    assert back.names == pts.names
    np.testing.assert_allclose(back.xyz, pts.xyz)
    np.testing.assert_allclose(back.sigma, pts.sigma)
    field = TargetField(np.array([177, 100001]), np.array([[1.0, 2, 3], [4, 5, 6]]))
    write_field(tmp_path / "f.csv", field)
    f2 = read_field(tmp_path / "f.csv")
    assert f2.ids.tolist() == [177, 100001] and f2.sigma is None
    np.testing.assert_allclose(f2.xyz, field.xyz)
    assert [p.name for p in tmp_path.iterdir()] != [] and not any(p.name.endswith(".tmp") for p in tmp_path.iterdir())
