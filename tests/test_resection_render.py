"""Resection on frames from the renderer (photopose_mocks.render) through the real detector:
coded targets by ID, plain dots by projection, pose against the rendered truth."""

from __future__ import annotations

import numpy as np
import pytest

import photopose
from photopose_mocks import render, scenes
from test_resection import assert_honest


@pytest.mark.parametrize("seed", range(4))
def test_rendered_frames(seed):
    scene = scenes.planar_field(seed)
    cam_d = scenes.sample_camera()
    cam = photopose.Camera.from_dict(cam_d)
    W_from_P = scenes.random_view(np.random.default_rng(seed), scene, distance_mm=(800, 2000))
    frame = render.render_frame(cam_d, W_from_P, scene, seed=seed)
    det = photopose.detect(frame.image)
    r = photopose.resect(det, cam, scene.field())
    assert r.ok, r.reason
    assert assert_honest(r, W_from_P)
    assert r.rms_px < 0.1 and r.n_points >= 30 and r.summary.n_plain_matches > 0
    # Every used target, plain ones included, was matched to the detection of that target:
    # the measured centre (projection + residual) lies at the target's true image.
    truth = {int(i): xy for i, xy in zip(frame.ids, frame.xy)}
    projected = cam.project(r.pose.inverse().apply(scene.field().xyz))
    index = {int(i): k for k, i in enumerate(scene.ids)}
    for tid, res in zip(r.used_ids, r.residuals_px):
        assert np.linalg.norm(projected[index[tid]] + res - truth[tid]) < 0.5, tid
