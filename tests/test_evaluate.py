"""`photopose evaluate`: Table 1 layout, repeatability (Eq. 17), the HTML report, bad input."""

import base64
import json
import re

import numpy as np
import pytest

from conftest import run_cli
from photopose import evaluate as ev

HEADER = "name,x,y,z,omega,phi,kappa\n"


def write(path, rows):
    path.write_text(HEADER + "".join(",".join([n] + [f"{v:.6f}" for v in vals]) + "\n" for n, vals in rows))
    return path


@pytest.fixture
def files(tmp_path):
    rng = np.random.default_rng(0)
    ref = [(f"P{i}", np.array([800 + 100 * i, 300, 900, 179.9, -2 + i, 170.0 + 5 * i])) for i in range(4)]
    meas = []
    for n, v in ref:
        for _ in range(5 if n in ("P0", "P1") else 1):
            meas.append((n, v + np.array([0.01, -0.02, 0.005, 0.001, -0.002, 0.0]) + rng.normal(0, 0.002, 6)))
    return tmp_path, write(tmp_path / "meas.csv", meas), write(tmp_path / "ref.csv", ref), meas


def test_repeatability_is_the_sample_standard_deviation():
    v = np.array([[1.0] * 6, [2.0] * 6, [4.0] * 6])
    dev = v - v.mean(axis=0)
    np.testing.assert_allclose(ev.repeatability(dev), np.std(v, axis=0, ddof=1))


def test_evaluate_json_table_and_report(files):
    tmp, meas, ref, rows = files
    r = run_cli("evaluate", meas, ref, "--out", tmp / "report.html", "--json", "--tol-mm", "0.05", "--tol-deg", "0.005")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    p0 = out["poses"][0]
    assert p0["name"] == "P0" and p0["n_frames"] == 5
    frames = np.round([v for n, v in rows if n == "P0"], 6)  # as written
    np.testing.assert_allclose(p0["measured"], frames.mean(axis=0), atol=1e-9)
    np.testing.assert_allclose(p0["repeatability"], np.std(frames, axis=0, ddof=1), atol=1e-9)
    # κ = 170 + 5·i wraps past 180° for P2, P3: the error is still small.
    assert all(abs(e) < 0.05 for p in out["poses"] for e in p["error"])
    assert out["poses"][2]["repeatability"] is None
    html = (tmp / "report.html").read_text()
    assert "Table 1" in html and html.count("<tr") >= 3 * 4 and "P3" in html and "reference" in html and "error" in html
    images = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', html)
    assert len(images) == 2 and all(base64.b64decode(b)[:8] == b"\x89PNG\r\n\x1a\n" for b in images)
    assert "every pose within" in html


def test_evaluate_human_output(files):
    _, meas, ref, _ = files
    r = run_cli("evaluate", meas, ref)
    assert r.returncode == 0 and "Eq.17" in r.stdout and "RMS error" in r.stdout


def test_evaluate_bad_input(files):
    tmp, meas, ref, _ = files
    unknown = write(tmp / "m2.csv", [("P9", np.zeros(6))])
    r = run_cli("evaluate", unknown, ref, "--out", tmp / "bad.html")
    assert r.returncode == 2 and "m2.csv:2" in r.stderr and "P9" in r.stderr and not (tmp / "bad.html").exists()
    dup = write(tmp / "r2.csv", [("P0", np.zeros(6)), ("P0", np.ones(6))])
    r = run_cli("evaluate", meas, dup)
    assert r.returncode == 2 and "duplicate name" in r.stderr and "r2.csv:3" in r.stderr
    (tmp / "m3.csv").write_text("name,x,y,z,omega,phi\nP0,1,2,3,4,5\n")
    r = run_cli("evaluate", tmp / "m3.csv", ref)
    assert r.returncode == 2 and "kappa" in r.stderr
    (tmp / "m4.csv").write_text(HEADER + "P0,1,2,x,4,5,6\n")
    r = run_cli("evaluate", tmp / "m4.csv", ref)
    assert r.returncode == 2 and "field 'z'" in r.stderr
    assert [p.name for p in tmp.iterdir() if p.name.startswith(".")] == []
