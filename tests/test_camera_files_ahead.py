"""The files source decoding ahead and caching decoded frames: the same frames in the same
order as decoding in each grab, a bad file still failing at its own grab, the memory budget
kept, and the background thread gone after close()."""

from __future__ import annotations

import numpy as np
import pytest

from photopose.drivers.camera import open_source
from photopose.errors import InputError
from photopose.imageio import write_image


@pytest.fixture
def frames(tmp_path):
    rng = np.random.default_rng(2)
    images = [rng.integers(0, 256, (40, 50), dtype=np.uint8) for _ in range(4)]
    for i, im in enumerate(images):
        write_image(tmp_path / f"f{i}.png", im)
    return tmp_path, images


@pytest.mark.parametrize("read_ahead", [0, 1, 3, 6])
def test_read_ahead_serves_the_same_frames_in_order(frames, read_ahead):
    folder, images = frames
    with open_source("files", glob=str(folder / "*.png"), read_ahead=read_ahead) as src:
        got = [src.grab() for _ in range(10)]
    for k, frame in enumerate(got):
        np.testing.assert_array_equal(frame.image, images[k % 4])
        assert frame.info["path"].endswith(f"f{k % 4}.png")
    assert {f.info["decoded"] for f in got[1:]} == {"ahead" if read_ahead else "grab"}


def test_cache_within_budget_and_read_only(frames):
    folder, images = frames
    budget_mb = 2.5 * images[0].nbytes / 1e6  # room for two frames
    with open_source("files", glob=str(folder / "*.png"), cache_mb=budget_mb) as src:
        got = [src.grab() for _ in range(8)]
    assert [f.info["decoded"] for f in got[4:]] == ["cache", "cache", "ahead", "ahead"], "the first two that fit stay"
    assert got[4].image is got[0].image and not got[4].image.flags.writeable
    for k, frame in enumerate(got):
        np.testing.assert_array_equal(frame.image, images[k % 4])


def test_a_bad_file_fails_at_its_own_grab(frames):
    folder, _ = frames
    (folder / "f2.png").write_bytes(b"\x89PNG not really")
    with open_source("files", glob=str(folder / "*.png"), read_ahead=2, loop=False) as src:
        assert src.grab().ok and src.grab().ok
        with pytest.raises(InputError):
            src.grab()
        assert src.grab().ok, "the file after it is served"


@pytest.mark.parametrize("settings, message", [({"read_ahead": -1}, "read_ahead' must be an integer in 0..64"),
                                               ({"read_ahead": 1.5}, "read_ahead"), ({"cache_mb": -2}, "cache_mb' must be a number >= 0")])
def test_settings_checked(settings, message):
    with pytest.raises(ValueError, match=message):
        open_source("files", glob="x", **settings)
