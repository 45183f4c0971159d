import numpy as np
import pytest

from photopose.errors import InputError
from photopose.imageio import read_image, write_image


@pytest.mark.parametrize("dtype, suffix", [(np.uint8, ".png"), (np.uint16, ".png"), (np.uint8, ".tif"), (np.uint16, ".tiff")])
def test_round_trip(tmp_path, dtype, suffix):
    img = (np.random.default_rng(0).integers(0, np.iinfo(dtype).max, (37, 53))).astype(dtype)
    write_image(tmp_path / f"a{suffix}", img)
    back = read_image(tmp_path / f"a{suffix}")
    assert back.dtype == dtype and back.flags.c_contiguous
    np.testing.assert_array_equal(back, img)


def test_bad_files(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        read_image(tmp_path / "none.png")
    (tmp_path / "junk.png").write_bytes(b"not a png")
    with pytest.raises(InputError, match="cannot decode"):
        read_image(tmp_path / "junk.png")
    write_image(tmp_path / "rgb.png", np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(InputError, match="single-channel"):
        read_image(tmp_path / "rgb.png")
    (tmp_path / "x.jpg").write_bytes(b"")
    with pytest.raises(InputError, match="PNG or TIFF"):
        read_image(tmp_path / "x.jpg")


def test_samples_load(samples):
    img = read_image(samples / "sample0.png")
    assert img.shape == (2048, 2448) and img.dtype == np.uint8


def test_atomic_write_gives_plain_file_mode(tmp_path):
    import os
    import stat

    from photopose.io import atomic_write

    umask = os.umask(0o022)
    os.umask(umask)
    with atomic_write(tmp_path / "a.txt") as f:
        f.write("x")
    assert stat.S_IMODE(os.stat(tmp_path / "a.txt").st_mode) == 0o666 & ~umask
    os.chmod(tmp_path / "a.txt", 0o640)
    with atomic_write(tmp_path / "a.txt") as f:
        f.write("y")
    assert stat.S_IMODE(os.stat(tmp_path / "a.txt").st_mode) == 0o640
    assert (tmp_path / "a.txt").read_text() == "y"
