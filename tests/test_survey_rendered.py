"""`photopose survey` end to end on rendered images: 8 small frames (1468×1228) of the
renderer's survey block, detected for real, self-calibrated from nominal values and tied to
W by simulated tracker measurements."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import run_cli

render = pytest.importorskip("photopose_mocks.render")
scenes = pytest.importorskip("photopose_mocks.scenes")

from photopose.imageio import write_image  # noqa: E402
from photopose.io import read_field, read_json, write_json, write_points  # noqa: E402

SCALE = 0.6


def small_camera(camera: dict) -> dict:
    cam = dict(camera, width=int(camera["width"] * SCALE), height=int(camera["height"] * SCALE))
    for k in ("fx", "fy"):
        cam[k] = camera[k] * SCALE
    for k in ("cx", "cy"):
        cam[k] = (camera[k] + 0.5) * SCALE - 0.5
    return cam


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("survey")
    blk = scenes.survey_block(5, n_stations=8, distance_mm=(1000.0, 1400.0))
    cam = small_camera(blk.camera)
    paths = []
    for i, pose in enumerate(blk.W_from_P):
        paths.append(tmp / f"frame{i}.png")
        write_image(paths[-1], render.render_frame(cam, pose, blk.scene, seed=i, supersample=4).image)
    nominal = dict(cam, cx=(cam["width"] - 1) / 2, cy=(cam["height"] - 1) / 2, k1=0.0, k2=0.0, p1=0.0, p2=0.0, k3=0.0)
    write_json(tmp / "nominal.json", nominal)
    sc = blk.scene
    coded = np.flatnonzero(sc.coded)[:12]
    write_points(tmp / "tracker.csv", scenes.tracker_points(sc.ids[coded], sc.centres[coded], blk.tracker_position, np.random.default_rng(0)))
    other = scenes.planar_field(99, n_coded=60)
    write_image(tmp / "other_field.png", render.render_frame(cam, blk.W_from_P[0], other, seed=1, supersample=4).image)
    return tmp, paths, cam, sc


def test_cli_survey_on_rendered_frames(rendered):
    tmp, paths, cam, sc = rendered
    r = run_cli("survey", *paths, "--camera", tmp / "nominal.json", "--self-calibrate", "--control", tmp / "tracker.csv",
                "--sigma-px", "0.03", "--out", tmp / "field.csv", "--camera-out", tmp / "camera.json", "--json")
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["n_images"] == 8 and data["rejected_images"] == []
    assert data["rms_px"] < 0.05 and data["datum_rms_mm"] < 0.1
    assert len(data["images"]) == 8 and len(data["datum"]["residuals"]) == 12
    field = read_field(tmp / "field.csv")
    assert field.sigma is not None
    truth = {i: c for i, c, k in zip(sc.ids.tolist(), sc.centres, sc.coded) if k}
    err = np.array([x - truth[i] for i, x in zip(field.ids.tolist(), field.xyz) if i in truth])
    assert len(err) >= 55  # coded targets found
    assert np.sqrt(np.mean(np.sum(err**2, axis=1))) < 0.05
    assert (field.ids >= 100000).sum() >= 60  # plain dots added
    refined = read_json(tmp / "camera.json")
    for k in ("fx", "cx", "cy"):
        assert abs(refined[k] - cam[k]) < 1.0, k


def test_cli_survey_refuses_an_image_of_another_field(rendered):
    tmp, paths, _, _ = rendered
    r = run_cli("survey", *paths, tmp / "other_field.png", "--camera", tmp / "nominal.json", "--control", tmp / "tracker.csv",
                "--out", tmp / "no_field.csv")
    assert r.returncode == 2, r.stderr
    assert "other_field.png" in r.stderr and "another field" in r.stderr
    assert not (tmp / "no_field.csv").exists()


def test_cli_survey_refuses_too_few_common_points(rendered):
    tmp, paths, _, _ = rendered
    (tmp / "two.csv").write_text("\n".join((tmp / "tracker.csv").read_text().splitlines()[:3]) + "\n")
    r = run_cli("survey", *paths, "--camera", tmp / "nominal.json", "--control", tmp / "two.csv", "--out", tmp / "no_field.csv")
    assert r.returncode == 2 and "two.csv" in r.stderr and "at least 3 common points" in r.stderr
    assert not (tmp / "no_field.csv").exists()
