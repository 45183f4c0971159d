"""`photopose resect` on the shared samples: SPEC.md §5 keys, exit 1 on refusal, exit 2 on bad input."""

from __future__ import annotations

import json

import numpy as np
from conftest import run_cli


def truth_pose(samples, k):
    return json.loads((samples / "truth.json").read_text())["images"][k]["pose_W_from_P"]


def test_resect_json_on_samples(samples):
    for k in (0, 1):
        out = run_cli("resect", samples / f"sample{k}.png", "--camera", samples / "camera.json", "--field", samples / "field.csv", "--json")
        assert out.returncode == 0, out.stderr
        data = json.loads(out.stdout)
        assert {"R", "t", "omega_phi_kappa_deg", "rms_px", "n_points", "outliers", "sigma"} <= set(data)
        truth = truth_pose(samples, k)
        assert np.abs(np.array(data["t"]) - truth["t"]).max() < 0.05
        assert np.abs(np.array(data["R"]) - truth["R"]).max() < 1e-4
        assert len(data["sigma"]) == 6 and data["n_points"] >= 40 and data["rms_px"] < 0.1


def test_resect_human_output(samples):
    out = run_cli("resect", samples / "sample0.png", "--camera", samples / "camera.json", "--field", samples / "field.csv")
    assert out.returncode == 0, out.stderr
    assert "W_from_P" in out.stdout and "omega, phi, kappa" in out.stdout


def test_resect_refused_is_exit_1(samples, tmp_path):
    field = tmp_path / "other.csv"  # the field's ids with scrambled positions
    lines = (samples / "field.csv").read_text().splitlines()
    rng = np.random.default_rng(0)
    rows = [ln.split(",") for ln in lines[1:]]
    xyz = [r[1:] for r in rows]
    rng.shuffle(xyz)
    field.write_text("\n".join([lines[0]] + [",".join([r[0]] + x) for r, x in zip(rows, xyz)]) + "\n")
    out = run_cli("resect", samples / "sample0.png", "--camera", samples / "camera.json", "--field", field, "--json")
    assert out.returncode == 1, out.stdout + out.stderr
    assert "measurement failed" in out.stderr and "error" in json.loads(out.stdout)


def test_resect_bad_input_is_exit_2(samples, tmp_path):
    cam = tmp_path / "cam.json"
    cam.write_text(json.dumps({**json.loads((samples / "camera.json").read_text()), "fx": -1}))
    out = run_cli("resect", samples / "sample0.png", "--camera", cam, "--field", samples / "field.csv")
    assert out.returncode == 2 and "cam.json" in out.stderr and "fx" in out.stderr
    out = run_cli("resect", samples / "sample0.png", "--camera", samples / "camera.json", "--field", tmp_path / "none.csv")
    assert out.returncode == 2 and "none.csv" in out.stderr
