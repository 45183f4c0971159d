"""Scenes for the mocks: code enumeration, fields, survey and hand-eye builders, tracker noise."""

from __future__ import annotations

import numpy as np
import pytest

from photopose import control_frame
from photopose.io import read_field, read_points
from photopose_mocks import scenes
from photopose_mocks.camera_model import CameraModel


@pytest.mark.parametrize("bits,count", [(8, 13), (10, 42), (12, 147), (14, 516), (16, 1861)])
def test_valid_code_counts_match_spec(bits, count):
    codes = scenes.valid_codes(bits)
    assert len(codes) == count
    for c in codes[:: max(1, len(codes) // 50)]:
        b = scenes.code_bits(c, bits)
        assert b.sum() % 2 == 0
        assert any(b[k] and b[k + bits // 2] for k in range(bits // 2))
        assert scenes.code_value(b) == c
        assert scenes.code_value(np.roll(b, 3)) == c


def test_bad_bits_rejected():
    for bits in (7, 9, 22, 6, True):
        with pytest.raises(ValueError):
            scenes.valid_codes(bits)


def test_planar_field(tmp_path):
    sc = scenes.sample_like_field(0)
    assert len(sc) == 120 and sc.coded.sum() == 50
    assert set(sc.ids[sc.coded].tolist()) <= set(scenes.valid_codes(14).tolist())
    assert (sc.ids[~sc.coded] >= scenes.PLAIN_ID_BASE).all()
    assert sc.centres[:, 2].max() <= 30.0 and (sc.centres[:, 2] > 0).sum() >= 20
    d = np.hypot(*(sc.centres[:, None, :2] - sc.centres[None, :, :2]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    outer = sc.outer_radius_mm()
    assert (d >= outer[:, None] + outer[None, :]).all()
    assert np.allclose(np.cross(sc.u_axes, sc.v_axes), sc.normals)
    sc.write_field(tmp_path / "field.csv")
    f = read_field(tmp_path / "field.csv")
    assert np.array_equal(f.ids, sc.ids) and np.abs(f.xyz - sc.centres).max() < 1e-6
    assert np.array_equal(scenes.sample_like_field(0).centres, sc.centres)


def test_scene_rejects_bad_ids():
    with pytest.raises(ValueError, match="not valid"):
        scenes.Scene([7], [True], [[0, 0, 0]], [[0, 0, 1]], [[1, 0, 0]], 4.0, 1.0, 14)
    code = int(scenes.valid_codes(14)[0])
    with pytest.raises(ValueError, match="collide"):
        scenes.Scene([code], [False], [[0, 0, 0]], [[0, 0, 1]], [[1, 0, 0]], 4.0, 1.0, 14)


def test_tracker_noise_model():
    rng = np.random.default_rng(0)
    tracker = np.array([0.0, 0.0, 0.0])
    pts = np.array([[1000.0, 0, 0], [0, 5000.0, 0]])
    many = np.array([scenes.measure_with_tracker(pts, tracker, rng) for _ in range(4000)])
    sd = (many - pts).std(axis=0).mean(axis=1)
    assert sd == pytest.approx([0.021, 0.045], rel=0.05)
    a = scenes.measure_with_tracker(pts, tracker, np.random.default_rng(3))
    b = scenes.measure_with_tracker(pts, tracker, np.random.default_rng(3))
    assert np.array_equal(a, b)
    with pytest.raises(TypeError):
        scenes.measure_with_tracker(pts, tracker, 3)


def test_survey_block_geometry():
    block = scenes.survey_block(0)
    assert len(block.scene) == 130 and len(block.W_from_P) == 16
    cam = CameraModel.from_dict(block.camera)
    assert cam.width * cam.height >= 5e6
    centre = block.scene.centres.mean(0)
    rolls, off_normal = [], []
    for pose in block.W_from_P:
        d = np.linalg.norm(np.asarray(pose.t) - centre)
        assert 1250 < d < 2250
        R = np.asarray(pose.R)
        off_normal.append(np.degrees(np.arccos(-R[2, 2])))
        rolls.append(np.degrees(np.arctan2(R[1, 0], R[0, 0])))
        uv = cam.project(pose.inverse().apply(block.scene.centres))
        inside = (uv[:, 0] > 30) & (uv[:, 0] < cam.width - 30) & (uv[:, 1] > 30) & (uv[:, 1] < cam.height - 30)
        assert inside.mean() > 0.9
    assert max(off_normal) > 25  # convergent
    assert sum(abs(abs(r) - 90) < 30 for r in rolls) >= 4  # rolled stations


def test_handeye_stations(tmp_path):
    he = scenes.handeye_stations(0)
    for i in range(len(he.W_from_M)):
        cp = he.control_in_W(i)
        M = control_frame(cp[0], cp[1], cp[2])
        assert np.allclose(M.matrix, he.W_from_M[i].matrix, atol=1e-9)
        assert np.allclose((he.W_from_M[i] @ he.M_from_P).matrix, he.W_from_P[i].matrix, atol=1e-9)
        assert 800 < np.linalg.norm(np.asarray(he.W_from_P[i].t) - [500, 500, 0]) < 1200
    assert np.linalg.norm(he.control_in_M[1] - he.control_in_M[0]) == pytest.approx(180.0)
    meas = he.measured_control(0, np.random.default_rng(1))
    assert meas.names == ["CP1", "CP2", "CP3"] and np.abs(meas.xyz - he.control_in_W(0)).max() < 0.2
    scenes.write_points(tmp_path / "cp.csv", meas)
    back = read_points(tmp_path / "cp.csv")
    assert back.names == meas.names and np.abs(back.xyz - meas.xyz).max() < 1e-6
