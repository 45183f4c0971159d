"""The mock renderer against the independent samples (../shared/samples): same projected
centres, same code layout, and frames that look alike."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from photopose import Pose
from photopose.imageio import read_image
from photopose.io import read_field
from photopose_mocks import scenes
from photopose_mocks.camera_model import CameraModel
from photopose_mocks.render import render_frame

DOT_RADIUS_MM = 4.0  # estimated from the samples (docs/renderer.md)


def _load(samples, k):
    cam = json.loads((samples / "camera.json").read_text())
    truth = json.loads((samples / "truth.json").read_text())
    field = read_field(samples / "field.csv")
    frame = truth["images"][k]
    p = frame["pose_W_from_P"]
    pose = Pose.from_matrix(np.c_[np.array(p["R"]), np.array(p["t"])], orthonormalize=True)
    return cam, field, frame, pose, read_image(samples / frame["image"])


def _bit0_directions(image, cam, pose, field, bits=14):
    """Estimates each coded target's in-face u axis from the sample image: the ring is read
    at 2.5 r on the face (z = +W) and circularly correlated with its code, counter-clockwise."""
    n_ang = 1440
    th = np.arange(n_ang) * 2 * np.pi / n_ang
    model = CameraModel.from_dict(cam)
    P_from_W = pose.inverse()
    u = []
    for tid, c in zip(field.ids, field.xyz):
        X = c + 2.5 * DOT_RADIUS_MM * np.c_[np.cos(th), np.sin(th), np.zeros(n_ang)]
        uv = model.project(P_from_W.apply(X)).astype(np.float32)
        seen = cv2.remap(image.astype(np.float32), uv[:, :1], uv[:, 1:], cv2.INTER_LINEAR)[:, 0]
        code = scenes.code_bits(tid, bits)[(th * bits / (2 * np.pi)).astype(int)].astype(float)
        corr = np.fft.ifft(np.fft.fft(seen - seen.mean()) * np.conj(np.fft.fft(code - code.mean()))).real
        off = th[int(np.argmax(corr))]
        u.append([np.cos(off), np.sin(off), 0.0])
    return np.array(u)


@pytest.mark.parametrize("k", [0, 1])
def test_projected_centres_match_sample_truth(samples, k):
    cam, field, frame, pose, _ = _load(samples, k)
    n = len(field)
    scene = scenes.Scene(field.ids, np.ones(n, bool), field.xyz, np.tile([0, 0, 1.0], (n, 1)), np.tile([1.0, 0, 0], (n, 1)), DOT_RADIUS_MM, 1.0, 14)
    r = render_frame(cam, pose, scene, noise=False)
    mine = {t["id"]: t for t in r.truth["targets"]}
    coded = [t for t in frame["targets"] if t["coded"]]
    assert len(coded) >= 40
    err = [np.hypot(mine[t["id"]]["x"] - t["x"], mine[t["id"]]["y"] - t["y"]) for t in coded]
    # field.csv has 4 decimals (±0.05 µm): that alone moves a centre by up to ~1.5e-4 px here.
    assert max(err) < 3e-4
    # Same targets fully visible, except where the pattern ends 0…1 r inside the border (the
    # samples leave out one at 3.28 r, their margin is unknown; ours is 3 r + 1 px), and where
    # a raised neighbour's pattern overlaps the ring: the samples draw the overlap but still
    # list the target (459 behind 1303 in both, 1833 behind 1097 in sample1); ours flags it occluded.
    W, H = cam["width"], cam["height"]

    def clear(t):
        return min(t["x"] + 0.5, W - 0.5 - t["x"], t["y"] + 0.5, H - 0.5 - t["y"]) / t["radius_px"] - 3

    behind = {t["id"] for t in r.truth["targets"] if t["occluded_by"]}
    assert len(behind) <= 2
    ours = {t["id"] for t in r.truth["targets"] if t["fully_visible"] and t["coded"] and not 0 < clear(t) < 1}
    assert {t["id"] for t in coded} - behind == ours


def test_rendered_frame_resembles_sample(samples):
    cam, field, frame, pose, img = _load(samples, 0)
    n = len(field)
    u = _bit0_directions(img, cam, pose, field)
    scene = scenes.Scene(field.ids, np.ones(n, bool), field.xyz, np.tile([0, 0, 1.0], (n, 1)), u, DOT_RADIUS_MM, 1.0, 14)
    mine = render_frame(cam, pose, scene, seed=0).image
    # Patches around every coded target look alike (pattern, orientation, size, blur).
    corrs = []
    for t in frame["targets"]:
        if not t["coded"]:
            continue
        x, y = int(round(t["x"])), int(round(t["y"]))
        a = img[y - 28:y + 29, x - 28:x + 29].astype(float)
        b = mine[y - 28:y + 29, x - 28:x + 29].astype(float)
        corrs.append(np.corrcoef(a.ravel(), b.ravel())[0, 1])
    assert np.median(corrs) > 0.97 and min(corrs) > 0.85, sorted(corrs)[:5]
    # Background level, gradient and noise in target-free areas.
    free = cv2.dilate((img > 30).astype(np.uint8) | (mine > 30).astype(np.uint8), np.ones((41, 41), np.uint8)) == 0
    for x0 in (0, 1200, 2300):
        s = np.s_[:, x0:x0 + 148]
        a, b = img[s][free[s]].astype(float), mine[s][free[s]].astype(float)
        assert abs(a.mean() - b.mean()) < 1.0 and abs(a.std() - b.std()) < 0.3, (x0, a.mean(), b.mean(), a.std(), b.std())
    # Plateau of the dots: same brightness range.
    pk_s = [img[int(round(t["y"])), int(round(t["x"]))] for t in frame["targets"] if t["coded"]]
    pk_m = [mine[int(round(t["y"])), int(round(t["x"]))] for t in frame["targets"] if t["coded"]]
    assert abs(np.median(pk_s) - np.median(pk_m)) < 0.15 * np.median(pk_s)
