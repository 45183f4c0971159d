"""photopose.detect on the shared samples (independent renderer), on edge cases and bad arrays,
and the `photopose detect` command."""

from __future__ import annotations

import json

import numpy as np
import pytest

import photopose
from photopose.imageio import read_image, write_image
from conftest import run_cli
from detection_truth import match


def _sample_truth(samples):
    return json.loads((samples / "truth.json").read_text())


def test_valid_code_counts():
    # SPEC.md §3 (the same enumeration the decoder checks against).
    assert {n: len(photopose.valid_codes(n)) for n in (8, 10, 12, 14, 16)} == {8: 13, 10: 42, 12: 147, 14: 516, 16: 1861}


def test_samples_centres_and_ids(samples):
    truth = _sample_truth(samples)
    errors = []
    for frame in truth["images"]:
        image = read_image(samples / frame["image"])
        det = photopose.detect(image, bits=truth["bits"])
        m = match(det, frame["targets"], image.shape)
        assert m.wrong_ids == [], f"{frame['image']}: wrong IDs {m.wrong_ids}"
        # Every coded target whose pattern is in the frame (the truth lists only those): 2045 of
        # sample0 with a glint across its ring too, and sample1's 459 and 1303, whose rings
        # overlap, each showing bright parts of the other in its sectors (read without those
        # samples, then the sectors left unknown from the image between the two patterns).
        assert m.unread_coded == [], f"{frame['image']}: coded targets without ID {m.unread_coded}"
        assert len(m.missed) <= 1, f"{frame['image']}: targets not found {m.missed}"
        assert m.false_positives_inside == [], f"{frame['image']}: detections that are no target {m.false_positives_inside}"
        errors.append(m.errors)
    e = np.vstack(errors)
    rms = float(np.sqrt((e**2).sum(axis=1).mean()))
    assert rms < 0.015, f"centre RMS {rms:.4f} px against truth"


@pytest.mark.parametrize("delta_dn", [10, 50])
def test_samples_on_a_part_lighter_than_their_stickers(samples, delta_dn):
    # The samples' renderer draws each sticker at the background's level. Here the part beyond
    # each sticker (3.3 a for a coded target, 2.3 a for a plain one, its edge blurred) is made
    # delta_dn lighter: session 19's detector found no target at 10 DN (docs/detection.md,
    # "Stickers darker than the part"); every count must be as on the samples themselves.
    import cv2

    truth = _sample_truth(samples)
    for frame in truth["images"]:
        image = read_image(samples / frame["image"])
        plain = photopose.detect(image, bits=truth["bits"])
        part = np.ones(image.shape, np.float32)
        for (x, y), (a, _), coded in zip(plain.xy, plain.axes, plain.coded):
            centre, radius = (round(x * 16), round(y * 16)), round((3.3 if coded else 2.3) * a * 16)
            cv2.circle(part, centre, radius, 0.0, -1, cv2.LINE_AA, 4)
        lit = np.clip(image + delta_dn * cv2.GaussianBlur(part, (0, 0), 0.8), 0, 255).round().astype(np.uint8)
        det = photopose.detect(lit, bits=truth["bits"])
        m, m0 = match(det, frame["targets"], image.shape), match(plain, frame["targets"], image.shape)
        assert det.summary.sticker_ground_dn < det.summary.background_median - delta_dn / 2
        assert len(m.errors) == len(m0.errors) and m.n_decoded == m0.n_decoded == m.n_coded, frame["image"]
        assert m.wrong_ids == [] and m.false_positives_inside == []
        assert np.sqrt((m.errors**2).sum(axis=1).mean()) < 0.015


def _field_codes(samples):
    from photopose.io import read_field

    return read_field(samples / "field.csv").codes(14)


def test_samples_with_the_field_codes_every_ring_read(samples):
    # With the field's codes too: a ring is completed only to a listed code.
    truth = _sample_truth(samples)
    for frame in truth["images"]:
        image = read_image(samples / frame["image"])
        det = photopose.detect(image, bits=truth["bits"], known_codes=_field_codes(samples))
        m = match(det, frame["targets"], image.shape)
        assert m.wrong_ids == [] and m.unread_coded == [], (frame["image"], m.wrong_ids, m.unread_coded)
        assert det.summary.codes_unlisted == 0


def test_a_code_not_in_the_list_is_refused(samples):
    image = read_image(samples / "sample0.png")
    codes = _field_codes(samples)
    open_ids = set(photopose.detect(image).ids.tolist())
    # 5503 is read whole; 2045, a glint across one of its sectors, is completed to the one
    # valid code its other sectors allow, which must now be listed too.
    listed = photopose.detect(image, known_codes=[c for c in codes if c not in (5503, 2045)])
    assert {5503, 2045} <= open_ids
    assert set(listed.ids.tolist()) == open_ids - {5503, 2045} - {c for c in open_ids if c >= 0 and c not in codes}
    assert listed.summary.codes_unlisted == 1
    assert set(photopose.detect(image, known_codes=[]).ids.tolist()) == open_ids  # empty: any code
    with pytest.raises(ValueError, match="known_codes: 5 is not a valid 14-bit code"):
        photopose.detect(image, known_codes=[5])
    for bad in (-1, 1 << 14):
        with pytest.raises(ValueError, match="known_codes"):
            photopose.detect(image, known_codes=[bad])


def test_detector_reuse_gives_same_result(samples):
    image = read_image(samples / "sample0.png")
    det = photopose.Detector(bits=14)
    a, b = det.detect(image), det.detect(image)
    np.testing.assert_array_equal(a.xy, b.xy)
    np.testing.assert_array_equal(a.ids, b.ids)
    c = photopose.detect(image)
    np.testing.assert_array_equal(a.xy, c.xy)


def test_result_arrays():
    img = np.full((120, 160), 10, np.uint8)
    yy, xx = np.mgrid[:120, :160]
    img[np.hypot(xx - 80.3, yy - 60.6) <= 6] = 200
    d = photopose.detect(img)
    assert len(d) == 1
    assert d.ids.dtype == np.int64 and d.ids[0] == -1
    assert d.xy.shape == (1, 2) and d.axes.shape == (1, 2)
    for name in ("angle_deg", "area", "peak", "quality"):
        assert getattr(d, name).shape == (1,)
    np.testing.assert_allclose(d.xy[0], [80.3, 60.6], atol=0.1)
    assert d.peak[0] == 200


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_featureless_frames_give_nothing(dtype):
    top = np.iinfo(dtype).max
    rng = np.random.default_rng(3)
    for img in (
        np.zeros((300, 400), dtype),
        np.full((300, 400), top, dtype),
        rng.integers(0, top, (300, 400), endpoint=True).astype(dtype),
        np.clip(rng.normal(top / 8, top / 50, (300, 400)), 0, top).astype(dtype),
    ):
        assert len(photopose.detect(img)) == 0


def test_bad_arrays():
    with pytest.raises(ValueError, match="empty"):
        photopose.detect(np.zeros((0, 10), np.uint8))
    with pytest.raises(ValueError, match="2-D"):
        photopose.detect(np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(ValueError, match="2-D"):
        photopose.detect(np.zeros(10, np.uint8))
    with pytest.raises(ValueError, match="C-contiguous"):
        photopose.detect(np.zeros((20, 20), np.uint8)[:, ::2])
    with pytest.raises(TypeError, match="uint8 or uint16"):
        photopose.detect(np.zeros((20, 20), np.float32))
    with pytest.raises(TypeError, match="uint8 or uint16"):
        photopose.detect(np.zeros((20, 20), np.int16))
    with pytest.raises(TypeError):
        photopose.detect([[1, 2], [3, 4]])
    with pytest.raises(TypeError, match="unexpected option 'treshold_sigma'"):
        photopose.detect(np.zeros((20, 20), np.uint8), treshold_sigma=3)
    with pytest.raises(ValueError, match="bits"):
        photopose.detect(np.zeros((20, 20), np.uint8), bits=13)
    with pytest.raises(ValueError, match="centre_method"):
        photopose.Detector(centre_method="median")


def test_gil_released_and_threads_agree(samples):
    import threading

    image = read_image(samples / "sample1.png")
    ref = photopose.detect(image)
    out = []
    threads = [threading.Thread(target=lambda: out.append(photopose.detect(image))) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for d in out:
        np.testing.assert_array_equal(d.xy, ref.xy)


def test_cli_json_and_overlay(samples, tmp_path):
    out = tmp_path / "overlay.png"
    r = run_cli("detect", samples / "sample0.png", "--json", "--overlay", out)
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert len(data["targets"]) > 100
    t = data["targets"][0]
    assert set(t) >= {"id", "x", "y", "a", "b", "angle_deg", "area", "peak"}
    ids = [t["id"] for t in data["targets"] if t["id"] is not None]
    assert len(ids) > 40 and all(isinstance(i, int) for i in ids)
    import cv2  # the overlay is BGR, which read_image refuses

    ov = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    assert ov.shape == (2048, 2448, 3)
    assert data["warnings"] == [] and data["occluder_level_dn"] > data["noise_dn"] > 0 and data["background_dn"] > 8
    assert data["sticker_ground_dn"] is None  # the samples' stickers are as bright as the background
    r = run_cli("detect", samples / "sample0.png")
    assert r.returncode == 0 and "coded" in r.stdout and "warning" not in r.stdout


def test_cli_bad_input(tmp_path):
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not an image")
    r = run_cli("detect", bad)
    assert r.returncode == 2 and str(bad) in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = run_cli("detect", tmp_path / "missing.png")
    assert r.returncode == 2 and "file not found" in r.stderr
    write_image(tmp_path / "ok.png", np.zeros((50, 50), np.uint8))
    r = run_cli("detect", tmp_path / "ok.png", "--bits", "13")
    assert r.returncode == 2
    r = run_cli("detect", tmp_path / "ok.png", "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["targets"] == []
    plain = tmp_path / "plain.csv"
    plain.write_text("id,x,y,z\n100001,0,0,0\n")
    r = run_cli("detect", tmp_path / "ok.png", "--field", plain)
    assert r.returncode == 2 and str(plain) in r.stderr and "no id is a valid 14-bit code" in r.stderr
    r = run_cli("detect", tmp_path / "ok.png", "--field", tmp_path / "missing.csv")
    assert r.returncode == 2 and "missing.csv" in r.stderr


def test_cli_with_a_field(samples):
    r = run_cli("detect", samples / "sample1.png", "--field", samples / "field.csv", "--json")
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["n_coded"] == 43 and data["n_unlisted"] == 0 and data["field"] == str(samples / "field.csv")
    assert {459, 1303} <= {t["id"] for t in data["targets"]}


def test_cli_warns_of_a_ground_too_dark_to_show_occluders(tmp_path):
    # A frame of the bench's row 2 on a black ground (docs/detection.md, "On a black or dim
    # ground"): a dark occluder is no darker than the targets' dark, and the command says so.
    pytest.importorskip("photopose_mocks.render", reason="renderer not available")
    from detection_truth import ROW_2, rendered_frame

    frame, _, _ = rendered_frame(2320, background=0.0, background_slope=(0.0, 0.0), **ROW_2)
    write_image(tmp_path / "black.png", frame.image)
    r = run_cli("detect", tmp_path / "black.png", "--json")
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["n_coded"] > 30 and data["occluder_level_dn"] < 0 and data["background_dn"] < 1
    assert len(data["warnings"]) == 1 and "black level" in data["warnings"][0] and "--field" in data["warnings"][0]
    r = run_cli("detect", tmp_path / "black.png")
    assert r.returncode == 0 and "warning: targets' ground" in r.stdout
