"""Frame sources without a network: the interface, settings validation, the files source,
the mock (rendering) source, and the grab command on files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import run_cli
from photopose.drivers.camera import STATUSES, CameraError, FilesSource, Frame, FrameSource, open_source
from photopose.errors import InputError
from photopose.imageio import read_image, write_image


@pytest.fixture
def recorded(tmp_path):
    rng = np.random.default_rng(6)
    images = [rng.integers(0, 256, (48, 64), dtype=np.uint8), rng.integers(0, 65536, (48, 64), dtype=np.uint16), rng.integers(0, 256, (48, 64), dtype=np.uint8)]
    for i, (im, ext) in enumerate(zip(images, ("png", "tif", "png"))):
        write_image(tmp_path / f"frame_{i}.{ext}", im)
    (tmp_path / "notes.txt").write_text("not an image")
    return tmp_path, images


def test_every_source_implements_the_interface():
    from photopose.drivers.aravis import AravisSource
    from photopose.drivers.camera import MockSource

    for cls in (AravisSource, FilesSource, MockSource):
        assert issubclass(cls, FrameSource)
        assert not getattr(cls, "__abstractmethods__", None)
    assert STATUSES == ("ok", "timeout", "incomplete", "aborted")


def test_files_source_replays_in_order_and_loops(recorded):
    folder, images = recorded
    with open_source("files", glob=str(folder / "frame_*")) as src:
        got = [src.grab() for _ in range(7)]
        stats = src.stats()
    for i, frame in enumerate(got):
        assert isinstance(frame, Frame) and frame.ok and frame.status == "ok"
        assert frame.frame_id == i + 1
        assert frame.image.dtype == images[i % 3].dtype
        np.testing.assert_array_equal(frame.image, images[i % 3])
        assert frame.info["path"].endswith(("frame_0.png", "frame_1.tif", "frame_2.png")[i % 3])
    assert [f.timestamp_ns for f in got] == sorted(f.timestamp_ns for f in got)
    assert stats == {"delivered": 7, "timeouts": 0, "failures": 0, "files": 3}


def test_files_source_without_loop_ends_with_camera_error(recorded):
    folder, _ = recorded
    with open_source("files", glob=str(folder / "*.png"), loop=False) as src:
        src.grab(), src.grab()
        with pytest.raises(CameraError, match="replay finished"):
            src.grab()


def test_files_source_paces_at_rate_and_times_out(recorded):
    folder, _ = recorded
    with open_source("files", glob=str(folder / "*.png"), rate_hz=20.0) as src:
        assert src.grab(1.0).ok
        frame = src.grab(0.01)  # the next frame is due in 50 ms
        assert frame.status == "timeout" and frame.image is None
        assert src.grab(1.0).ok
        assert src.stats()["timeouts"] == 1


def test_files_source_errors(tmp_path):
    with pytest.raises(InputError, match="no PNG or TIFF files match"):
        open_source("files", glob=str(tmp_path / "*.png")).open()
    with pytest.raises(CameraError, match="not open"):
        open_source("files", glob="x").grab()


@pytest.mark.parametrize(
    "kind, settings, message",
    [
        ("files", {"glob": "x", "exposure_us": 100}, "unknown setting.*exposure_us"),
        ("files", {}, "'glob' is required"),
        ("files", {"glob": "x", "loop": "yes"}, "'loop' must be bool"),
        ("files", {"glob": "x", "rate_hz": -1}, "'rate_hz' must be a positive number"),
        ("aravis", {"address": "127.0.0.1", "exposure": 100}, "unknown setting.*exposure"),
        ("aravis", {"address": "127.0.0.1", "pixel_format": "RGB8"}, "pixel_format' must be one of Mono8, Mono12, Mono16"),
        ("aravis", {"address": "127.0.0.1", "trigger": "hardware"}, "trigger' must be one of"),
        ("aravis", {"address": "127.0.0.1", "roi": "1,2,3"}, "roi' must be x,y,width,height"),
        ("aravis", {"address": "127.0.0.1", "exposure_us": 0}, "exposure_us' must be a positive number"),
        ("aravis", {"address": "cam1.local"}, "IPv4 address"),  # never resolved or discovered
        ("aravis", {"address": "127.0.0.1", "packet_size": 100}, "packet_size"),
        ("aravis", {"address": "127.0.0.1", "n_buffers": 1}, "n_buffers"),
        ("aravis", {}, "'address' is required \\(or 'serial' with discovery_addresses or discovery_interface\\)"),
        ("aravis", {"serial": "S1"}, "never broadcasts on every interface"),
        ("aravis", {"address": "127.0.0.1", "discovery_interface": "127.0.0.1"}, "only when opening by serial"),
        ("aravis", {"serial": "S1", "discovery_addresses": "127.0.0.1,cam2"}, "discovery_addresses must be IPv4"),
        ("aravis", {"serial": "S1", "discovery_addresses": [1, 2]}, "'discovery_addresses' must be a list of IPv4"),
        ("aravis", {"serial": "S1", "discovery_interface": "eth0"}, "discovery_interface must be a local IPv4"),
        ("aravis", {"address": "127.0.0.1", "link_timeout_s": 0.001}, "link_timeout_s"),
        ("aravis", {"address": "127.0.0.1", "heartbeat_timeout_ms": 1000}, "heartbeat_timeout_ms must be 1500"),
        ("mock", {"scene": None}, "'camera' is required"),
        ("gige", {}, "unknown frame source 'gige'"),
    ],
)
def test_settings_are_validated(kind, settings, message):
    with pytest.raises(ValueError, match=message):
        open_source(kind, **settings)


def test_aravis_defaults_are_the_cpp_drivers():
    """One source of the aravis settings' defaults: the C++ Options, as the binding exposes them."""
    from photopose import _core
    from photopose.drivers.aravis import AravisSource

    defaults = _core.AravisCamera.defaults
    assert {name: default for name, (_, default) in AravisSource.SETTINGS.items()} == defaults
    assert open_source("aravis", address="127.0.0.1").settings == {**defaults, "address": "127.0.0.1"}


def test_aravis_source_not_open_is_an_error_not_a_frame():
    src = open_source("aravis", address="127.0.0.1")
    with pytest.raises(CameraError, match="not open"):
        src.grab(0.1)
    assert src.stats()["connected"] is False


def test_mock_source_renders_from_the_given_pose():
    render = pytest.importorskip("photopose_mocks.render")
    scenes = pytest.importorskip("photopose_mocks.scenes")
    camera, scene = scenes.sample_camera(), scenes.sample_like_field()
    pose = scenes.random_view(np.random.default_rng(1), scene)
    with open_source("mock", camera=camera, scene=scene) as src:
        with pytest.raises(ValueError, match="no pose set"):
            src.grab()
        src.set_pose(pose)
        a, b = src.grab(), src.grab()
    assert a.ok and a.frame_id == 1 and b.frame_id == 2
    assert a.image.shape == (camera["height"], camera["width"])
    expected = render.render_frame(camera, pose, scene, seed=0)
    np.testing.assert_array_equal(a.image, expected.image)
    assert not np.array_equal(a.image, b.image)  # the next seed: fresh noise
    assert a.info["truth"] is not None


def test_grab_cli_on_files_saves_exact_pngs(recorded, tmp_path):
    folder, images = recorded
    out = tmp_path / "out"
    r = run_cli("grab", "--driver", "files", "--address", str(folder / "frame_*"), "--count", "4", "--out", out, "--json")
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["ok"] == 4 and data["stats"]["delivered"] == 4
    for i, f in enumerate(data["frames"]):
        assert f["status"] == "ok"
        np.testing.assert_array_equal(read_image(f["path"]), images[i % 3])
    assert sorted(p.name for p in out.iterdir()) == [f"frame_{i:06d}.png" for i in range(4)]


def test_grab_cli_bad_input(tmp_path):
    r = run_cli("grab", "--driver", "files", "--address", str(tmp_path / "*.png"))
    assert r.returncode == 2 and "no PNG or TIFF files match" in r.stderr
    r = run_cli("grab", "--driver", "files", "--address", "x", "--exposure-us", "100")
    assert r.returncode == 2 and "(--exposure-us) apply to --driver aravis only" in r.stderr
    r = run_cli("grab", "--driver", "aravis", "--address", "not-an-ip")
    assert r.returncode == 2 and "IPv4 address" in r.stderr
    r = run_cli("grab", "--driver", "files", "--address", "x", "--count", "0")
    assert r.returncode == 2 and "--count" in r.stderr


def test_grab_cli_on_the_mock_renders_the_sample_field(tmp_path):
    pytest.importorskip("photopose_mocks.render")
    r = run_cli("grab", "--driver", "mock", "--address", "0,0,-1100,180,0,0", "--count", "2", "--out", tmp_path, "--json")
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["ok"] == 2
    assert read_image(data["frames"][0]["path"]).ndim == 2
    r = run_cli("grab", "--driver", "mock", "--address", "1,2,3")
    assert r.returncode == 2 and "pose x,y,z,omega,phi,kappa" in r.stderr
