"""photopose.detect on frames of the project's renderer (photopose_mocks.render): random
poses of a sample-like field with occluders, glints and cable ties. The full count (≥ 1000
frames) is bench/bench_detection.py; CI runs a few."""

from __future__ import annotations

import numpy as np
import pytest

from detection_truth import evaluate_rendered

render = pytest.importorskip("photopose_mocks.render", reason="renderer not available")


def test_rendered_frames_zero_wrong_ids_and_centres():
    stats = evaluate_rendered(range(4), occluders=3, glints=4, cable_ties=2)
    assert stats.wrong_ids == [], f"wrong IDs: {stats.wrong_ids}"
    assert stats.unread == [], f"fully visible coded targets (r >= 4 px) without ID: {stats.unread}"
    assert stats.false_positives == [], f"detections that are no target: {stats.false_positives}"
    assert stats.rms_px < 0.015, f"centre RMS {stats.rms_px:.4f} px"
    assert stats.n_coded > 100


def test_rendered_16_bit():
    stats = evaluate_rendered(range(1), bit_depth=12)
    assert stats.wrong_ids == [] and stats.unread == []
    assert stats.rms_px < 0.015


def test_occluded_rings_get_no_wrong_id():
    # Many occluders: every coded target either decodes to its own ID or gets none.
    stats = evaluate_rendered(range(10, 13), occluders=25)
    assert stats.wrong_ids == []
    assert stats.n_occluded_coded > 0


def test_rings_hidden_by_a_raised_target_or_crossed_by_a_cable_tie_get_no_wrong_id():
    # Frames of the 1000-frame benchmark that once gave wrong IDs: 752 and 923, a raised target
    # hiding two 1 sectors of the ring behind it; 1369, a cable tie across two 0 sectors.
    stats = evaluate_rendered([752, 923])
    assert stats.wrong_ids == [], f"wrong IDs: {stats.wrong_ids}"
    stats = evaluate_rendered([1369], occluders=3, glints=4, cable_ties=2)
    assert stats.wrong_ids == [], f"wrong IDs: {stats.wrong_ids}"
