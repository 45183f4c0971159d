"""Resection on frames from the renderer (photopose_mocks.render) through the real detector:
coded targets by ID, plain dots by projection, pose against the rendered truth."""

from __future__ import annotations

import numpy as np
import pytest

import photopose
from photopose_mocks import render, scenes
from test_resection import assert_honest


def assert_used_at_their_images(r, cam, scene, frame):
    """Every used target, plain ones included, was matched to the detection of that target: the
    measured centre (projection + residual) lies at the target's true image."""
    truth = {int(i): xy for i, xy in zip(frame.ids, frame.xy)}
    projected = cam.project(r.pose.inverse().apply(scene.field().xyz))
    index = {int(i): k for k, i in enumerate(scene.ids)}
    for tid, res in zip(r.used_ids, r.residuals_px):
        assert tid in truth and np.linalg.norm(projected[index[tid]] + res - truth[tid]) < 0.5, tid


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
    assert_used_at_their_images(r, cam, scene, frame)


@pytest.mark.parametrize("seed, field_codes", [(2320, False), (2386, False), (2386, True), (2594, True)])
def test_wrong_ids_of_a_black_ground_do_not_reach_the_pose(seed, field_codes):
    # On a black ground (background 0) a dark occluder is no darker than the targets' own dark,
    # and one that hides two 1 sectors of a ring with its edges in 0 sectors leaves the image of
    # another valid code (docs/detection.md, "On a black or dim ground"). In these frames of the
    # bench's row 2 rendered so, the detector reports one: 2320's 3579 as 507; 2386's 1771 as 221
    # and 2594's 1723 as 187, with the field's codes too, as those are codes of targets in view
    # (an ID detected twice is not used). Resection must keep the pose right and use no point
    # under a wrong ID.
    from detection_truth import ROW_2, rendered_frame

    frame, scene, W_from_P = rendered_frame(seed, background=0.0, background_slope=(0.0, 0.0), **ROW_2)
    cam = photopose.Camera.from_dict(scenes.sample_camera())
    known = [int(i) for i in scene.ids[scene.coded]] if field_codes else None
    det = photopose.detect(frame.image, known_codes=known)
    r = photopose.resect(det, cam, scene.field())
    assert r.ok, r.reason
    assert assert_honest(r, W_from_P)
    assert_used_at_their_images(r, cam, scene, frame)
