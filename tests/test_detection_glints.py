"""Things that are not target images must not be reported as dots (issue 3): frames of the
1000-frame benchmark (bench/bench_detection.py rows 1 and 2) where the detector of 20:00 UTC,
13 December, reported one; every fully visible target must still be found."""

from __future__ import annotations

import pytest

from detection_truth import ROW_1, ROW_2, evaluate_rendered

pytest.importorskip("photopose_mocks.render", reason="renderer not available")


@pytest.mark.parametrize("seeds, overlays, what", [
    ([2145, 2231], ROW_2, "a code ring's sector next to an occluder hiding its dot"),
    ([1060], ROW_1, "ring sectors accepted before their dot, which came from a merged component"),
    ([2238, 2672], ROW_2, "star glints that passed the edge test"),
    ([2312], ROW_2, "a coded dot with a cable tie inside its centroid window (centre 2.2 px off)"),
])
def test_no_false_positive_and_every_visible_target_found(seeds, overlays, what):
    stats = evaluate_rendered(seeds, **overlays)
    assert stats.false_positives == [], f"{what}: {stats.false_positives}"
    assert stats.wrong_ids == []
    assert stats.unread == [], f"fully visible coded targets (r >= 4 px) without ID: {stats.unread}"
    assert stats.n_lost == 0, f"{stats.n_lost} fully visible targets lost"
    assert stats.rms_px < 0.015
