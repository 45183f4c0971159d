"""photopose.detect on frames of the project's renderer (photopose_mocks.render): random
poses of a sample-like field with occluders, glints and cable ties. The full count (≥ 1000
frames) is bench/bench_detection.py; CI runs a few."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT
from detection_truth import ROW_1, ROW_2, evaluate_rendered

render = pytest.importorskip("photopose_mocks.render", reason="renderer not available")


def test_rendered_frames_zero_wrong_ids_and_centres():
    stats = evaluate_rendered(range(4), **ROW_1)
    assert stats.wrong_ids == [], f"wrong IDs: {stats.wrong_ids}"
    assert stats.unread == [], f"fully visible coded targets (r >= 4 px) without ID: {stats.unread}"
    assert stats.false_positives == [], f"detections that are no target: {stats.false_positives}"
    assert stats.rms_px < 0.015, f"centre RMS {stats.rms_px:.4f} px"
    assert stats.n_coded > 100


def test_rendered_16_bit():
    stats = evaluate_rendered(range(1), bit_depth=12)
    assert stats.wrong_ids == [] and stats.unread == []
    assert stats.rms_px < 0.015


@pytest.mark.parametrize("bits", [8, 10, 12, 16, 18, 20])
def test_every_code_length(bits):
    # Fields whose rings have N sectors (SPEC §3: even, 8–20), read with bits=N; 14 is above.
    stats = evaluate_rendered(range(2), bits=bits, **ROW_1)
    assert stats.wrong_ids == [] and stats.unread == [], (stats.wrong_ids, stats.unread)
    assert stats.false_positives == [] and stats.rms_px < 0.015
    assert stats.n_coded > (10 if bits == 8 else 50)


def test_short_sectors_are_not_reported_as_dots():
    # 20-sector rings of the benchmark's N = 20 rows whose single sectors were once reported as
    # plain dots: 21051's beside 392927, split from the arcs around the dot after it was read;
    # 22031's beside 179195, which found "a ring" around it (the others) and cost 179195 its ID.
    stats = evaluate_rendered([21051], bits=20, **ROW_1)
    assert stats.false_positives == [] and stats.wrong_ids == [], (stats.false_positives, stats.wrong_ids)
    stats = evaluate_rendered([22031], bits=20, **ROW_2)
    assert stats.false_positives == [] and stats.unread == [] and stats.wrong_ids == [], (stats.false_positives, stats.unread)


def test_adjacent_sectors_split_from_one_blob_are_not_reported_as_dots():
    # 20084 of the N = 20 rows: 43411's dot, half behind a raised target, fails the shape test, so
    # its ring is never read; two adjacent 1 sectors, one component above threshold, split into
    # two "plain dots" at half maximum.
    stats = evaluate_rendered([20084], bits=20)
    assert stats.false_positives == [] and stats.wrong_ids == [], (stats.false_positives, stats.wrong_ids)


def test_a_lone_ring_sector_is_not_reported_as_a_dot():
    # Frames of the N = 18 and 20 benchmark rows where a ring's dot was cut by an occluder (22105,
    # 22418, 22076) or merged with a cable tie (22943), so the ring was never read, and sectors
    # of it passed as plain dots: five of them.
    for bits, seeds in ((20, [22076, 22105, 22943]), (18, [22418])):
        stats = evaluate_rendered(seeds, bits=bits, **ROW_2)
        assert stats.false_positives == [] and stats.wrong_ids == [], (bits, stats.false_positives, stats.wrong_ids)


def test_a_plain_dot_in_the_ring_band_is_not_read_as_a_sector():
    # Frames of the N = 18 benchmark rows that gave wrong IDs: a raised plain target's dot in the
    # ring's band read as a 1 sector, its dark ground hiding 1 sectors beside it, and the word still
    # valid (22118: 15183 read as 23375; 41056: 15343 read as 14703).
    stats = evaluate_rendered([22118], bits=18, **ROW_2)
    assert stats.wrong_ids == [], stats.wrong_ids
    stats = evaluate_rendered([41056], bits=18, **ROW_1)
    assert stats.wrong_ids == [], stats.wrong_ids


def test_a_plain_dot_raised_at_the_ring_edge_is_not_taken_for_a_ring_behind():
    # 20236 of the N = 16 rows: a raised plain target 3r from 10599's centre hid two 1 sectors
    # with its dark ground, its own ring test saw 10599's ring, and as an unreadable ring "behind"
    # it did not make those sectors unknown (read 2649).
    stats = evaluate_rendered([20236], bits=16)
    assert stats.wrong_ids == [], stats.wrong_ids


def test_a_cable_tie_along_the_ring_band_gets_no_wrong_id():
    # 22927 of the N = 18 rows: a cable tie tangent to 29481's ring, inside the band, made two 0
    # sectors 1 (read 29487); it is bright beyond the ring only past the 1 sectors it lies over.
    stats = evaluate_rendered([22927], bits=18, **ROW_2)
    assert stats.wrong_ids == [], stats.wrong_ids


def test_occluded_rings_get_no_wrong_id():
    # Many occluders: every coded target either decodes to its own ID or gets none.
    stats = evaluate_rendered(range(10, 13), occluders=25)
    assert stats.wrong_ids == []
    assert stats.n_occluded_coded > 0


@pytest.mark.parametrize("level, seeds", [(0.12, [2039, 2069, 2084]), (0.25, [2016, 2022]), (0.12, [2001, 2074])])
def test_grey_occluders_get_no_wrong_id(level, seeds):
    # Occluders lit above the background (0.047) and below the rings' mid hide 1 sectors as 0s;
    # these frames of row 2 gave wrong IDs at that level before session 12's tests in front of the
    # 0 sectors and on each profile's edges, and 2001 and 2074 (chords across the band only)
    # before session 13's on the 0 sectors' cores (docs/detection.md, "Occluders of any grey").
    stats = evaluate_rendered(seeds, **ROW_2, occluder_level=level, background_slope=(0.0, 0.0))
    assert stats.wrong_ids == [], f"wrong IDs: {stats.wrong_ids}"
    assert stats.n_occluded_coded > 0


def test_lit_occluders_leave_no_piece_of_a_ring_as_a_dot():
    # An occluder lit above threshold that cuts a coded target's dot joins it to pieces of its
    # ring; split at half maximum the cut dot is no ellipse and a piece of a 1 sector passed for a
    # plain dot: these five frames of row 2 at that level (every false positive of its 1000 frames)
    # before session 16 (docs/detection.md, "Occluders of any grey").
    stats = evaluate_rendered([2045, 2079, 2195, 2627, 2695], **ROW_2, occluder_level=0.12,
                              background_slope=(0.0, 0.0))
    assert stats.false_positives == [], stats.false_positives
    assert stats.wrong_ids == [] and stats.n_decoded == stats.n_coded, (stats.wrong_ids, stats.unread)


def test_dim_frames_get_no_wrong_id():
    # Exposed at a fifth (gain 0.2) the dark occluders are 2 DN under a ground of 2.4 DN; with the
    # noise σ at the floor of 0.5 DN they were within 4σ of it, and these frames of row 2 gave
    # wrong IDs before session 15's floor of 0.4 DN; 2537 (sectors 1.2-1.4 DN under the ground)
    # before the test on a 0 sector's mean (docs/detection.md, "In dim frames").
    stats = evaluate_rendered([62022, 62050, 62051, 62056, 2537], **ROW_2, gain=0.2)
    assert stats.wrong_ids == [], f"wrong IDs: {stats.wrong_ids}"
    assert stats.n_decoded == stats.n_coded, stats.unread
    assert stats.n_occluded_coded > 0


@pytest.mark.parametrize("seeds, row, gain", [([2079, 2761], ROW_2, 0.2), ([1136], ROW_1, 0.2),
                                              ([72026, 72628, 72877], ROW_2, 0.1)])
def test_dim_frames_leave_no_piece_of_a_ring_beside_an_occluder_as_a_dot(seeds, row, gain):
    # A dark occluder that cuts a coded target's dot leaves a piece of a 1 sector beside it, which
    # is refused as next to an occluder. At gain 0.2 (ground 2.4 DN, occluders 0.5) 2079 and 2761
    # gave a false positive each until session 17 placed the background within its integer bin, and
    # 1136, where the ground's slope left the occluder within 3σ, until session 19. At gain 0.1
    # (ground 1 DN, occluders 0) 3σ under the ground is below 0: these frames gave one each until
    # session 19 took an eighth under half the ground and 1.5σ under it for an occluder too
    # (docs/detection.md, "In dim frames").
    stats = evaluate_rendered(seeds, bits=14, gain=gain, **row)
    assert stats.false_positives == [], stats.false_positives
    assert stats.wrong_ids == [] and stats.n_decoded == stats.n_coded, (stats.wrong_ids, stats.unread)


@pytest.mark.parametrize("surface, seeds, row", [(0.03, range(3), {}), (0.1, [2000, 2001], ROW_2)])
def test_targets_on_a_part_lighter_than_their_stickers_are_found_and_read(surface, seeds, row):
    # Black stickers on a lighter part (`surface` over them): against the part's level each
    # sticker passed for an occluder beside its dot and over its 0 sectors, and from 5 DN over
    # the stickers every target was lost (session 19; docs/detection.md, "Stickers darker than
    # the part"). The stickers' own ground now caps the background.
    stats = evaluate_rendered(seeds, surface=surface, **row)
    assert stats.n_lost == 0 and stats.n_decoded == stats.n_coded, (stats.n_lost, stats.unread)
    assert stats.wrong_ids == [] and stats.false_positives == [], (stats.wrong_ids, stats.false_positives)
    assert stats.rms_px < 0.015


def test_black_background_loses_no_target_to_the_occluder_test():
    # A short exposure on a black background (background 0: the ground is the read noise, 1.5 DN,
    # cut at 0). By noise alone an eighth around a target is often under half that ground; the
    # occluder test's half of the background alone lost 4-6 % of fully visible targets there
    # (session 19, docs/detection.md "In dim frames"), so it must also be 1.5σ under it.
    stats = evaluate_rendered(range(6), background=0.0, background_slope=(0.0, 0.0))
    assert stats.n_lost == 0, stats.n_lost
    assert stats.n_decoded == stats.n_coded, stats.unread


def test_very_dim_frames_refuse_a_zero_sector_dark_on_two_profiles():
    # At gain 0.1 the ground is 1 DN and the dark occluders 0 DN, within one sample's 4σ of it. An
    # occluder's edge along 72888's 1725 left a sliver of two 1 sectors inside 2.25r, dark at 2.5r
    # and 2.75r: read as 0s whose cores' means the sliver lifted over the occluder level, a wrong
    # ID before session 18's test on the profiles' means (docs/detection.md, "In dim frames").
    stats = evaluate_rendered([72888], **ROW_2, gain=0.1)
    assert stats.wrong_ids == [], f"wrong IDs: {stats.wrong_ids}"
    assert stats.n_decoded == stats.n_coded, stats.unread
    assert stats.n_occluded_coded > 0


@pytest.mark.parametrize("item, says", [("nokey=1", "expected KEY=VALUE"), ("occluders=3", "what the rows vary"),
                                        ("peak=abc", "not a number"), ("peak=-1", "peak must be")])
def test_bench_refuses_a_bad_render_option(item, says):
    done = subprocess.run([sys.executable, str(ROOT / "bench" / "bench_detection.py"), "--frames", "1", "--render", item],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and says in done.stderr, done.stderr
    assert "rendered frames" not in done.stdout  # refused before anything ran


def test_rings_hidden_by_a_raised_target_or_crossed_by_a_cable_tie_get_no_wrong_id():
    # Frames of the 1000-frame benchmark that once gave wrong IDs: 752 and 923, a raised target
    # hiding two 1 sectors of the ring behind it; 1369, a cable tie across two 0 sectors.
    stats = evaluate_rendered([752, 923])
    assert stats.wrong_ids == [], f"wrong IDs: {stats.wrong_ids}"
    stats = evaluate_rendered([1369], **ROW_1)
    assert stats.wrong_ids == [], f"wrong IDs: {stats.wrong_ids}"


def test_rings_read_despite_noise_and_neighbours_and_refused_when_hidden():
    # Frames of the 1000-frame benchmark whose fully visible rings were once left unread: 109 and
    # 16, one noise sample 4σ below the background; 301, a sector under a plain neighbour's
    # sticker that shows its bit beyond it; 251 and 5, in front of a target whose unread ring
    # cannot be whole; 336, one sector within the sticker of the target behind, completed by
    # parity. And frames that gave wrong IDs on the way: 2089 and 2571, an occluder over 1
    # sectors beside a bright sliver; 10680 (a fresh seed), a plain target raised over a ring.
    stats = evaluate_rendered([109, 16, 301, 251, 5, 336, 10680])
    assert stats.unread == [] and stats.wrong_ids == [], (stats.unread, stats.wrong_ids)
    stats = evaluate_rendered([2089, 2571], **ROW_2)
    assert stats.wrong_ids == [], f"wrong IDs: {stats.wrong_ids}"


def test_sectors_under_a_neighbours_sticker_read_where_the_image_shows_them():
    # Benchmark frames with a ring behind a raised neighbour: 531's 745 and 743's 2043, whose
    # sectors under the neighbour's sticker show their bit beside it (ShownBit).
    stats = evaluate_rendered([531, 743])
    assert {(531, 745), (743, 2043)} <= set(stats.decoded_partly_hidden), stats.decoded_partly_hidden
    assert stats.wrong_ids == []


def test_rings_the_image_leaves_ambiguous_are_read_with_the_field_codes():
    # Benchmark frames whose fully visible rings no image test can read: 191's 753 and 752's
    # 455, in front of a target whose sticker they overlap, both rings dark over the overlap
    # (the same image, were the other in front, over 1 sectors of this one); 821, 860 and 923,
    # bright beyond two 1 sectors from a neighbour whose dot is hidden (two unknown sectors).
    # Several valid codes fit each, so open they stay unread (a code would be a guess); the
    # field lists one.
    stats = evaluate_rendered([191, 752])
    assert {(191, 753), (752, 455)} <= set(stats.unread) and stats.wrong_ids == []
    stats = evaluate_rendered([191, 752, 821, 860, 923], field_codes=True)
    assert stats.unread == [] and stats.wrong_ids == [], (stats.unread, stats.wrong_ids)


def test_with_the_field_codes_a_neighbour_in_front_must_show_a_listed_code():
    # 2361's 581 overlaps the sticker of 1013, 48 mm behind it. Three of its sectors lie under
    # that sticker, and 1013's ring read through 581's, as if 1013 were in front, is a valid code
    # (1277): open, 581 is unread, and so it was with the field's codes, two of which fit its
    # known bits. 1277 is not listed, so with the field's codes 1013 cannot be in front (session 17).
    stats = evaluate_rendered([2361], **ROW_2)
    assert (2361, 581) in stats.unread and stats.wrong_ids == []
    stats = evaluate_rendered([2361], **ROW_2, field_codes=True)
    assert stats.unread == [] and stats.wrong_ids == [], (stats.unread, stats.wrong_ids)


def test_plain_dots_just_beyond_a_ring_are_found():
    # Frames of the benchmark where a fully visible plain dot 3.1–3.8 r from a coded target's
    # centre was once taken for one of its ring segments.
    stats = evaluate_rendered([21, 30, 58, 93])
    assert stats.n_lost == 0, f"{stats.n_lost} fully visible targets lost"
    assert stats.false_positives == [] and stats.wrong_ids == []


def _raised_pair(raised: int, roll_deg: float, ranks=(-1, -2)):
    """Two coded targets (r = 4 mm) 4.4 r apart, the codes of these ranks among the valid ones,
    target `raised` 3 mm nearer the camera: its sticker hides the other's ring up to its annulus
    and its own ring lies over the other's annulus. Returns the front's and the back's id and
    the rendered frame."""
    from photopose_mocks import scenes

    codes = scenes.valid_codes(14)
    ids = [int(codes[k]) for k in ranks]
    r, d = 4.0, 4.4 * 4.0
    heights = [3.0 if k == raised else 0.0 for k in range(2)]
    scene = scenes.Scene(ids=ids, coded=[True, True], centres=[[0, 0, heights[0]], [d, 0, heights[1]]],
                         normals=[[0, 0, 1]] * 2, u_axes=[[1, 0, 0]] * 2, radius_mm=r, reflectivity=1.0)
    pose = scenes.look_at((d / 2 + 30, 10, 700), (d / 2, 0, 0), roll_deg=roll_deg)
    rendered = render.render_frame(scenes.sample_camera(), pose, scene, seed=1, blur_sigma_px=0.8)
    return ids[raised], ids[1 - raised], rendered


@pytest.mark.parametrize("raised", [0, 1])
@pytest.mark.parametrize("roll_deg", [0.0, 60.0, 150.0])
def test_raised_target_in_front_keeps_its_id_the_one_behind_loses_it(raised, roll_deg):
    import photopose

    front, back, rendered = _raised_pair(raised, roll_deg)
    truth = {t["id"]: t for t in rendered.truth["targets"]}
    assert truth[back]["occluded_by"] == [front] and truth[front]["fully_visible"]
    det = photopose.detect(rendered.image, bits=14)
    assert len(det) == 2
    near_front = np.hypot(*(det.xy - [truth[front]["x"], truth[front]["y"]]).T) < 1.0
    assert det.ids[near_front].tolist() == [front]
    assert det.ids[~near_front].tolist() == [-1]


@pytest.mark.parametrize("raised", [0, 1])
@pytest.mark.parametrize("roll_deg", [0.0, 60.0, 150.0])
def test_with_the_field_codes_the_one_behind_is_completed_to_the_listed_code(raised, roll_deg):
    # Read without the samples inside the front's sticker, the ring behind keeps 3 or 4
    # unknown sectors: several valid codes fit them, one listed code does. Codes of ranks -1
    # and -2 (8127, 8063) differ in few bits: both fit, and it stays unread.
    import photopose

    for ranks, expect_back in (((100, 300), True), ((7, 450), True), ((-1, -2), False)):
        front, back, rendered = _raised_pair(raised, roll_deg, ranks)
        truth = {t["id"]: t for t in rendered.truth["targets"]}
        det = photopose.detect(rendered.image, bits=14, known_codes=[front, back])
        near_front = np.hypot(*(det.xy - [truth[front]["x"], truth[front]["y"]]).T) < 1.0
        assert det.ids[near_front].tolist() == [front]
        assert det.ids[~near_front].tolist() == [back if expect_back else -1], ranks
