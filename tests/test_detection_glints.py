"""Things that are not target images must not be reported as dots (issue 3): frames of the
1000-frame benchmark (bench/bench_detection.py rows 2 and 3) where the detector of 20:00 UTC,
13 December, reported one; every fully visible target must still be found."""

from __future__ import annotations

import pytest

from detection_truth import evaluate_rendered

pytest.importorskip("photopose_mocks.render", reason="renderer not available")

ROW2 = dict(occluders=3, glints=4, cable_ties=2)
ROW3 = dict(occluders=12, glints=8, cable_ties=4)


@pytest.mark.parametrize("seeds, overlays, what", [
    ([2145, 2231], ROW3, "a code ring's sector next to an occluder hiding its dot"),
    ([1060], ROW2, "ring sectors accepted before their dot, which came from a merged component"),
    ([2238, 2672], ROW3, "star glints that passed the edge test"),
    ([2312], ROW3, "a coded dot with a cable tie inside its centroid window (centre 2.2 px off)"),
])
def test_no_false_positive_and_every_visible_target_found(seeds, overlays, what):
    stats = evaluate_rendered(seeds, **overlays)
    assert stats.false_positives == [], f"{what}: {stats.false_positives}"
    assert stats.wrong_ids == []
    assert stats.unread == [], f"fully visible coded targets (r >= 4 px) without ID: {stats.unread}"
    assert stats.n_lost == 0, f"{stats.n_lost} fully visible targets lost"
    assert stats.rms_px < 0.015
