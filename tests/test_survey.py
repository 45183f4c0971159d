"""The survey workflow and CLI. The block here is synthetic (projected targets + noise, see
survey_synth.py); the CLI tests feed it through a stand-in for photopose.detect that returns
each image's synthetic detections, so they exercise the command (files, JSON, exit codes),
not the detector."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

import photopose
from photopose.cli import main
from photopose.errors import InputError
from photopose.imageio import write_image
from photopose.io import PointSet, read_field, read_json, write_points
from photopose.survey import ImageTargets, SurveyOptions, survey
from survey_synth import NOMINAL_CAMERA, TRUE_CAMERA, field_errors, make_block


@pytest.fixture(scope="module")
def block():
    return make_block(n_images=8, n_coded=45, n_plain=40, seed=3, n_control=10)


def test_self_calibrating_survey_recovers_the_field_in_W(block):
    res = survey(block.images, NOMINAL_CAMERA, block.control, options=SurveyOptions(self_calibrate=True, sigma_px=0.02))
    assert res.frame == "W" and not res.rejected_images
    assert res.n_coded == 45 and res.n_plain >= 35
    err = field_errors(block, res.field.ids, res.field.xyz)
    rms = np.sqrt(np.mean(np.sum(err**2, axis=1)))
    assert rms < 0.03
    # The σ are honest: errors and σ agree within a factor 2.
    sig = np.sqrt(np.mean(np.sum(res.field.sigma**2, axis=1)))
    assert 0.5 < rms / sig < 2.0
    for k in ("fx", "cx", "cy"):
        assert abs(res.camera[k] - TRUE_CAMERA[k]) < 1.0
    assert res.datum["rms_mm"] < 0.05 and len(res.datum["residuals"]) == 10
    assert max(res.image_rms_px.values()) < 0.05
    # Camera poses in W.
    for name, pose in res.W_from_P.items():
        i = int(name[3:5])
        assert np.linalg.norm(pose.t - block.W_from_P[i].t) < 0.5


def test_weighted_control_agrees_with_the_datum_transform(block):
    opts = SurveyOptions(self_calibrate=True, sigma_px=0.02, weighted_control=True)
    res = survey(block.images, NOMINAL_CAMERA, block.control, options=opts)
    assert res.datum["method"] == "weighted_control"
    err = field_errors(block, res.field.ids, res.field.xyz)
    assert np.sqrt(np.mean(np.sum(err**2, axis=1))) < 0.03


def test_gross_errors_are_reported_as_outliers(block):
    images = [ImageTargets(im.name, im.ids.copy(), im.xy.copy()) for im in block.images]
    k = int(np.flatnonzero(images[2].ids >= 0)[3])
    images[2].xy[k] += [3.0, -2.0]
    res = survey(images, TRUE_CAMERA, block.control, options=SurveyOptions(sigma_px=0.02))
    assert {"image": images[2].name, "id": int(images[2].ids[k])} in [{"image": o["image"], "id": o["id"]} for o in res.outliers]


def test_image_with_too_few_coded_targets_is_rejected(block):
    few = ImageTargets("few.png", block.images[0].ids.copy(), block.images[0].xy.copy())
    coded = np.flatnonzero(few.ids >= 0)
    few.ids[coded[5:]] = -1
    res = survey(block.images + [few], TRUE_CAMERA, block.control, options=SurveyOptions(sigma_px=0.02))
    assert [r["image"] for r in res.rejected_images] == ["few.png"]
    assert "5 coded targets" in res.rejected_images[0]["reason"]


def test_image_of_another_field_is_bad_input(block):
    other = ImageTargets("other.png", np.where(block.images[1].ids >= 0, block.images[1].ids + 16384, -1), block.images[1].xy)
    with pytest.raises(InputError, match="other.png.*another field"):
        survey(block.images + [other], TRUE_CAMERA, block.control)


def test_control_names_must_match(block):
    bad = PointSet(["CP1", "CP2", "CP3"], block.control.xyz[:3])
    with pytest.raises(InputError, match="ctrl.csv.*not a code id"):
        survey(block.images, TRUE_CAMERA, bad, control_path="ctrl.csv")
    few = PointSet(block.control.names[:2] + ["9999999"], block.control.xyz[:3])
    with pytest.raises(InputError, match="ctrl.csv.*only 2 .* at least 3 common points"):
        survey(block.images, TRUE_CAMERA, few, control_path="ctrl.csv")


def test_options_are_checked():
    with pytest.raises(ValueError, match="unknown option"):
        SurveyOptions(bundle={"bogus": 1}).check()
    with pytest.raises(ValueError, match="min_rays_plain"):
        SurveyOptions(min_rays_plain=1).check()


# --- the command line, through a stand-in detector ------------------------------------

@pytest.fixture
def cli_block(block, tmp_path, monkeypatch):
    """Writes one small PNG per synthetic image (its index in the first pixel) and makes
    photopose.detect return that image's synthetic detections."""
    paths = []
    for i, _ in enumerate(block.images):
        img = np.zeros((8, 8), np.uint8)
        img[0, 0] = i
        paths.append(str(tmp_path / f"img{i:02d}.png"))
        write_image(paths[-1], img)

    class Detections:
        def __init__(self, im):
            self.ids, self.xy = im.ids, im.xy
            self.axes = np.full((len(im.ids), 2), 3.0)

    monkeypatch.setattr(photopose, "detect", lambda image, bits=14: Detections(block.images[int(image[0, 0])]), raising=False)
    cam = tmp_path / "cam.json"
    cam.write_text(json.dumps(NOMINAL_CAMERA))
    ctrl = tmp_path / "ctrl.csv"
    write_points(ctrl, block.control)
    return paths, str(cam), str(ctrl), tmp_path


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_survey_end_to_end(cli_block, block, capsys):
    paths, cam, ctrl, tmp = cli_block
    code, out, err = run(capsys, "survey", *paths, "--camera", cam, "--self-calibrate", "--control", ctrl,
                         "--sigma-px", "0.02", "--out", tmp / "field.csv", "--camera-out", tmp / "cam2.json", "--json")
    assert code == 0, err
    data = json.loads(out)
    for key in ("rms_px", "n_images", "n_points", "rejected_images", "datum_rms_mm", "images", "point_sigma_mm", "datum", "outliers"):
        assert key in data
    assert data["n_images"] == 8 and data["rejected_images"] == [] and data["rms_px"] < 0.05
    field = read_field(tmp / "field.csv")
    assert field.sigma is not None and len(field) == data["n_points"]
    err = field_errors(block, field.ids, field.xyz)
    assert np.sqrt(np.mean(np.sum(err**2, axis=1))) < 0.03
    cam2 = read_json(tmp / "cam2.json")
    assert cam2["model"] == "opencv" and abs(cam2["fx"] - TRUE_CAMERA["fx"]) < 1.0
    code, out, _ = run(capsys, "survey", *paths, "--camera", cam, "--out", tmp / "field2.csv")
    assert code == 0 and "frame C" in out and "arbitrary scale" in out


def test_cli_unreadable_image_exits_2_naming_it(cli_block, capsys):
    paths, cam, ctrl, tmp = cli_block
    broken = tmp / "broken.png"
    broken.write_bytes(b"not a png")
    out_file = tmp / "field.csv"
    out_file.write_text("id,x,y,z\n1,0,0,0\n")
    code, _, err = run(capsys, "survey", *paths, broken, "--camera", cam, "--control", ctrl, "--out", out_file)
    assert code == 2 and "broken.png" in err
    assert out_file.read_text() == "id,x,y,z\n1,0,0,0\n"  # untouched
    assert not [f for f in os.listdir(tmp) if f.endswith(".tmp")]


def test_cli_bad_control_exits_2(cli_block, capsys):
    paths, cam, ctrl, tmp = cli_block
    bad = tmp / "names.csv"
    bad.write_text("name,x,y,z\nCP1,0,0,0\nCP2,1,0,0\nCP3,0,1,0\n")
    code, _, err = run(capsys, "survey", *paths, "--camera", cam, "--control", bad, "--out", tmp / "f.csv")
    assert code == 2 and "names.csv" in err and "not a code id" in err
    assert not (tmp / "f.csv").exists()
    code, _, err = run(capsys, "survey", *paths, "--camera", cam, "--camera-out", tmp / "c.json", "--out", tmp / "f.csv")
    assert code == 2 and "--self-calibrate" in err


def test_survey_of_the_shared_samples(samples):
    """The two independent frames, detected for real: a two-image block with the true camera,
    tied to the coded targets of field.csv (exact coordinates as control)."""
    from photopose.imageio import read_image
    from photopose.io import read_field

    camera = read_json(samples / "camera.json")
    fld = read_field(samples / "field.csv")
    images = []
    for k in (0, 1):
        d = photopose.detect(read_image(samples / f"sample{k}.png"))
        images.append(ImageTargets.from_detections(f"sample{k}.png", d))
    res = survey(images, camera, PointSet([str(i) for i in fld.ids], fld.xyz), options=SurveyOptions(sigma_px=0.02))
    truth = dict(zip(fld.ids.tolist(), fld.xyz))
    err = np.array([x - truth[i] for i, x in zip(res.field.ids.tolist(), res.field.xyz) if i in truth])
    assert len(err) >= 30 and res.bundle.summary.rms_px < 0.05
    assert np.sqrt(np.mean(np.sum(err**2, axis=1))) < 0.1
    poses = {im["image"]: im["pose_W_from_P"] for im in json.loads((samples / "truth.json").read_text())["images"]}
    for name, pose in res.W_from_P.items():
        ref = poses[name]
        assert np.linalg.norm(pose.t - np.array(ref["t"])) < 0.5


def test_an_australis_camera_file_is_read_as_opencv(tmp_path):
    from photopose import Camera, write_camera
    from photopose.survey import read_camera_dict

    write_camera(tmp_path / "a.json", Camera.from_dict(TRUE_CAMERA).to_australis())
    d = read_camera_dict(tmp_path / "a.json")
    assert d["model"] == "opencv"
    for k in ("fx", "fy", "cx", "cy"):
        assert d[k] == pytest.approx(TRUE_CAMERA[k], abs=1e-3)


@pytest.mark.parametrize("relief_mm, method", [(0.0, "homography"), (600.0, "essential")])
def test_relative_orientation_picks_the_model_by_the_scene(relief_mm, method):
    from photopose.survey import _relative_orientation
    from survey_synth import look_at

    rng = np.random.default_rng(4)
    pts = np.column_stack([rng.uniform(-500, 500, 40), rng.uniform(-400, 400, 40), rng.uniform(-relief_mm, relief_mm, 40) / 2])
    C_from_P1 = look_at(np.array([-400.0, 0, -1500]), [0, 0, 0], 0)
    C_from_P2 = look_at(np.array([400.0, 200, -1400]), [0, 0, 0], 30)
    n = [(p.inverse().apply(pts)[:, :2] / p.inverse().apply(pts)[:, 2:]) + rng.normal(0, 0.02 / 3500, (40, 2)) for p in (C_from_P1, C_from_P2)]
    P1_from_P2, got, rms, angle = _relative_orientation(n[0], n[1], 3500.0)
    assert got == method and rms < 0.5  # RANSAC estimates, before any refinement
    truth = C_from_P1.inverse() @ C_from_P2
    cos = (np.trace(P1_from_P2.R.T @ truth.R) - 1) / 2
    assert np.degrees(np.arccos(min(cos, 1.0))) < 0.2
    t = truth.t / np.linalg.norm(truth.t)
    assert np.dot(P1_from_P2.t / np.linalg.norm(P1_from_P2.t), t) > 0.999


def test_without_covariance_the_field_has_no_sigma(block):
    res = survey(block.images, TRUE_CAMERA, block.control, options=SurveyOptions(sigma_px=0.02, bundle={"max_covariance_unknowns": 10}))
    assert res.field.sigma is None
    assert any("no covariance" in w for w in res.warnings)
