"""The aravis source against the mock GigE Vision camera (mocks/gige_camera/) over real
GVCP/GVSP on loopback. Runs only inside the loopback-only network namespace of `make test`
(tools/isolated), checked both by its marker and by no interface but lo being up: discovery
broadcasts, and nothing here may reach a real network."""

from __future__ import annotations

import json
import os
import time
from collections import Counter

import numpy as np
import pytest

from conftest import run_cli
from photopose.drivers.camera import CameraError, open_source
from photopose.imageio import write_image
from photopose_mocks.gige_camera import MockGigECamera


def _interfaces_up() -> list[str]:
    """Names of this network namespace's interfaces that are up (SIOCGIFFLAGS; /sys/class/net
    would show the namespace sysfs was mounted in, not this one)."""
    import fcntl
    import socket
    import struct

    up = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for _, name in socket.if_nameindex():
            request = struct.pack("16sH14x", name.encode(), 0)
            flags = struct.unpack("16sH14x", fcntl.ioctl(s.fileno(), 0x8913, request))[1]  # SIOCGIFFLAGS
            if flags & 0x1:  # IFF_UP
                up.append(name)
    return up


pytestmark = pytest.mark.skipif(
    os.environ.get("PHOTOPOSE_ISOLATED") != "1" or set(_interfaces_up()) != {"lo"},
    reason="GigE Vision tests run only in tools/isolated, where only loopback is up",
)

ADDRESS = "127.0.0.1"


def aravis(**settings):
    """An aravis source with a link probe patient enough for a loaded CI machine (the fake
    camera runs niced beside compilers): a 0.3 s probe was seen unanswered there. Tests of
    the loss detection give their own."""
    return open_source("aravis", **{"link_timeout_s": 1.0, **settings})


@pytest.fixture
def served(tmp_path):
    """Three distinct 8-bit frames written as PNG, and the arrays."""
    rng = np.random.default_rng(60)
    images = [rng.integers(0, 256, (120, 160), dtype=np.uint8) for _ in range(3)]
    paths = []
    for i, im in enumerate(images):
        paths.append(tmp_path / f"served_{i}.png")
        write_image(paths[-1], im)
    return paths, images


def which(image, images) -> int:
    """Index of the served image equal to this frame, -1 if none."""
    return next((i for i, im in enumerate(images) if im.shape == image.shape and np.array_equal(im, image)), -1)


def test_software_trigger_delivers_the_exact_pixels_in_order(served):
    paths, images = served
    with MockGigECamera(paths), aravis(address=ADDRESS) as src:
        frames = [src.grab(2.0) for _ in range(7)]
        stats = src.stats()
        info = src.info()
    assert [f.status for f in frames] == ["ok"] * 7
    order = [which(f.image, images) for f in frames]
    first = order[0]
    assert order == [(first + i) % 3 for i in range(7)]  # one file per trigger, cycling
    assert all(f.image.dtype == np.uint8 and f.image.shape == (120, 160) for f in frames)
    assert len({f.frame_id for f in frames}) == 7
    assert stats["delivered"] == 7 and stats["completed"] == 7 and stats["incomplete"] == 0
    assert stats["missing_packets"] == 0 and stats["lost"] == 0
    assert info["trigger"] == "Software" and info["serial"] == "PP0001"


def test_the_5mp_sample_frames_arrive_exactly(samples):
    from photopose.imageio import read_image

    paths = [samples / "sample0.png", samples / "sample1.png"]
    images = [read_image(p) for p in paths]
    with MockGigECamera(paths), aravis(address=ADDRESS, packet_size=8000) as src:
        frames = [src.grab(3.0) for _ in range(4)]
        assert all(f.ok for f in frames)
        assert sorted(which(f.image, images) for f in frames) == [0, 0, 1, 1]


def test_settings_are_applied_and_read_back(served):
    paths, images = served
    with MockGigECamera(paths, serial="CELL7"):
        with aravis(address=ADDRESS, serial="CELL7", exposure_us=2500.0, gain=3.0, packet_size=1500,
                         roi=[16, 8, 64, 32], pixel_format="Mono16") as src:
            info = src.info()
            frames = [src.grab(2.0) for _ in range(3)]
    assert info["exposure_us"] == 2500.0 and info["gain"] == 3.0 and info["packet_size"] == 1500
    assert (info["x"], info["y"], info["width"], info["height"]) == (16, 8, 64, 32)
    assert info["pixel_format"] == "Mono16" and info["payload_bytes"] == 64 * 32 * 2
    crops = [(im[8:40, 16:80].astype(np.uint16) << 8) for im in images]  # the mock widens 8-bit files to 16
    for f in frames:
        assert f.ok and f.image.dtype == np.uint16 and f.image.shape == (32, 64)
        assert which(f.image, crops) >= 0


def test_wrong_serial_and_refused_settings_are_errors(served):
    paths, _ = served
    with MockGigECamera(paths):
        with pytest.raises(ValueError, match="serial number 'PP0001', not 'XYZ'"):
            aravis(address=ADDRESS, serial="XYZ").open()
        with pytest.raises(ValueError, match="roi"):
            aravis(address=ADDRESS, roi=[0, 0, 4000, 100]).open()


def test_free_run_streams_frames(served):
    paths, images = served
    with MockGigECamera(paths), aravis(address=ADDRESS, trigger="free_run", frame_rate_hz=50.0) as src:
        frames = [src.grab(2.0) for _ in range(5)]
    assert all(f.ok and which(f.image, images) >= 0 for f in frames)
    ids = [f.frame_id for f in frames]
    assert ids == sorted(ids)


def test_no_camera_at_the_address_is_a_camera_error():
    t = time.monotonic()
    with pytest.raises(CameraError, match="127.0.0.1"):
        aravis(address=ADDRESS).open()
    assert time.monotonic() - t < 15


def test_images_view_pool_buffers_which_return_when_released(served):
    paths, images = served
    with MockGigECamera(paths), aravis(address=ADDRESS, n_buffers=2) as src:
        a = src.grab(2.0)
        b = src.grab(2.0)
        assert a.image.base is not None and not a.image.flags.owndata  # a view, not a copy
        # Both pool buffers are lent out: the camera's next frame has nowhere to go.
        assert src.grab(0.5).status == "timeout"
        assert src.stats()["underruns"] >= 1
        kept = b.image
        a.release(), b.release()
        frame = src.grab(2.0)
        assert frame.ok and which(frame.image, images) >= 0
        assert which(kept, images) >= 0  # a held image stays valid while it is referenced
        del kept


def test_lost_packets_never_give_a_good_frame_with_wrong_pixels(served):
    paths, images = served
    with MockGigECamera(paths, lost_ratio=0.02), aravis(address=ADDRESS, packet_size=600) as src:
        frames = [src.grab(0.5) for _ in range(25)]
        stats = src.stats()
    statuses = Counter(f.status for f in frames)
    assert statuses["incomplete"] + statuses["timeout"] > 0, statuses  # 2 % of ~40 packets per frame
    assert stats["missing_packets"] > 0
    for f in frames:
        if f.ok:
            assert which(f.image, images) >= 0
        else:
            assert f.image is None


def test_camera_killed_mid_stream_is_reported_and_recovered(served):
    paths, images = served
    camera = MockGigECamera(paths).start()
    try:
        with aravis(address=ADDRESS, reconnect_min_s=0.1, reconnect_max_s=0.5) as src:
            assert all(src.grab(2.0).ok for _ in range(3))
            camera.kill()
            with pytest.raises(CameraError, match="lost"):
                for _ in range(5):  # the frame in flight may still arrive; then the link is found dead
                    frame = src.grab(1.0)
                    assert not frame.ok or which(frame.image, images) >= 0
            assert src.stats()["lost"] == 1 and not src.stats()["connected"]
            t = time.monotonic()
            with pytest.raises(CameraError, match="reconnecting"):
                src.grab(0.5)  # still down: fails within about its timeout
            assert time.monotonic() - t < 2.0
            camera.start()
            frames = []
            for _ in range(20):
                try:
                    frames.append(src.grab(1.0))
                except CameraError:
                    continue
                if sum(f.ok for f in frames) >= 3:
                    break
            good = [f for f in frames if f.ok]
            assert len(good) >= 3
            assert all(which(f.image, images) >= 0 for f in good)
            stats = src.stats()
            assert stats["reconnects"] == 1 and stats["connected"]
    finally:
        camera.stop()


def test_grab_cli_against_the_mock_camera(served, tmp_path):
    paths, images = served
    out = tmp_path / "grabbed"
    with MockGigECamera(paths):
        r = run_cli("grab", "--driver", "aravis", "--address", ADDRESS, "--count", "3", "--exposure-us", "1200", "--out", out, "--json")
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["ok"] == 3 and data["stats"]["completed"] == 3 and data["camera"]["exposure_us"] == 1200.0
    from photopose.imageio import read_image

    assert all(which(read_image(f["path"]), images) >= 0 for f in data["frames"])
    human = run_cli("grab", "--driver", "aravis", "--address", ADDRESS, "--count", "1")
    assert human.returncode == 2 and "127.0.0.1" in human.stderr  # the camera is gone now


@pytest.fixture
def second_loopback_address():
    """127.0.0.2 on lo, inside this test namespace only (the fake listens on interface addresses)."""
    import subprocess

    address = "127.0.0.2"
    r = subprocess.run(["ip", "-4", "addr", "show", "dev", "lo"], capture_output=True, text=True, check=True)
    if f"inet {address}/" not in r.stdout:
        subprocess.run(["ip", "addr", "add", f"{address}/8", "dev", "lo"], check=True)
    return address


def test_two_cameras_each_opened_by_its_address(served, second_loopback_address):
    paths, images = served
    with MockGigECamera(paths[:1], serial="LEFT"), MockGigECamera(paths[1:2], address=second_loopback_address, serial="RIGHT"):
        with aravis(address=ADDRESS) as left, aravis(address=second_loopback_address, serial="RIGHT") as right:
            assert left.info()["serial"] == "LEFT" and right.info()["serial"] == "RIGHT"
            for _ in range(2):
                assert which(left.grab(2.0).image, images) == 0
                assert which(right.grab(2.0).image, images) == 1


def test_hardware_line_trigger_waits_without_losing_the_link(served):
    paths, _ = served
    with MockGigECamera(paths):
        with pytest.raises(ValueError, match="trigger_edge falling"):  # the mock's line has rising edges only
            aravis(address=ADDRESS, trigger="line", trigger_edge="falling").open()
        with pytest.raises(ValueError, match="trigger_line Line7"):
            aravis(address=ADDRESS, trigger="line", trigger_line="Line7").open()
    with MockGigECamera(paths), aravis(address=ADDRESS, trigger="line", trigger_line="Line0", trigger_edge="rising") as src:
        info = src.info()  # read back from the camera's registers over GVCP
        assert (info["trigger"], info["trigger_selector"], info["trigger_edge"]) == ("Line0", "FrameStart", "RisingEdge")
        import threading

        ticks, done = [0], threading.Event()

        def count():  # runs only if the grab below waits with the GIL released
            while not done.is_set():
                ticks[0] += 1
                time.sleep(0.001)

        counter = threading.Thread(target=count)
        counter.start()
        try:
            frame = src.grab(0.5)  # no edge ever comes on the mock's line
        finally:
            done.set()
            counter.join()
        assert frame.status == "timeout" and frame.image is None
        assert ticks[0] > 50
        assert src.stats()["connected"] and src.stats()["lost"] == 0


def test_open_by_serial_with_unicast_discovery(served, second_loopback_address):
    paths, images = served
    with MockGigECamera(paths[:1], serial="LEFT"), MockGigECamera(paths[1:2], address=second_loopback_address, serial="RIGHT"):
        scope = {"discovery_addresses": [ADDRESS, second_loopback_address]}
        with aravis(serial="RIGHT", **scope) as right, aravis(serial="LEFT", **scope) as left:
            assert right.info()["address"] == second_loopback_address and right.info()["serial"] == "RIGHT"
            assert left.info()["address"] == ADDRESS
            assert which(right.grab(2.0).image, images) == 1 and which(left.grab(2.0).image, images) == 0
        with pytest.raises(CameraError, match=r"no camera with serial NOPE .*found: .*RIGHT at 127.0.0.2"):
            aravis(serial="NOPE", discovery_timeout_s=0.3, **scope).open()


def test_open_by_serial_with_a_broadcast_on_one_interface(served, second_loopback_address):
    paths, images = served
    with MockGigECamera(paths[:1], serial="LEFT"), MockGigECamera(paths[1:2], address=second_loopback_address, serial="RIGHT"):
        with aravis(serial="RIGHT", discovery_interface=ADDRESS) as src:
            assert src.info()["address"] == second_loopback_address
            assert which(src.grab(2.0).image, images) == 1
    with pytest.raises(ValueError, match="discovery_interface 10.254.0.1: no local interface"):
        aravis(serial="RIGHT", discovery_interface="10.254.0.1").open()
    with pytest.raises(ValueError, match="never broadcasts on every interface"):
        aravis(serial="RIGHT")


def test_camera_opened_by_serial_recovers_after_a_restart(served):
    paths, images = served
    camera = MockGigECamera(paths, serial="CELL7").start()
    try:
        with aravis(serial="CELL7", discovery_addresses=[ADDRESS], discovery_timeout_s=0.3,
                         reconnect_min_s=0.1, reconnect_max_s=0.3) as src:
            assert src.grab(2.0).ok
            camera.kill()
            with pytest.raises(CameraError, match="serial CELL7.*lost"):
                for _ in range(3):
                    src.grab(1.0)
            camera.start()
            good = []
            for _ in range(20):
                try:
                    frame = src.grab(1.0)
                except CameraError:
                    continue
                if frame.ok:
                    good.append(which(frame.image, images))
                    break
            assert good and good[0] >= 0
            assert src.stats()["reconnects"] == 1
    finally:
        camera.stop()


@pytest.mark.parametrize("trigger", ["software", "free_run"])
def test_a_killed_camera_is_found_lost_within_a_bounded_wait(served, trigger):
    """Loose bounds, not a benchmark: before, an unacknowledged software trigger alone took
    Aravis's ~2.5 s of GVCP retries."""
    paths, images = served
    camera = MockGigECamera(paths).start()
    try:
        with aravis(address=ADDRESS):  # GLib's first use starts a thread for good
            pass
        native_threads = len(os.listdir("/proc/self/task"))  # a closed live camera leaves none
        with aravis(address=ADDRESS, trigger=trigger, link_timeout_s=0.5, reconnect_min_s=0.1) as src:
            assert all(src.grab(2.0).ok for _ in range(2))
            camera.kill()
            t = time.monotonic()
            with pytest.raises(CameraError, match="lost"):
                for _ in range(10):
                    src.grab(1.0)  # a frame still in flight may arrive first
            elapsed = time.monotonic() - t
            # software: trigger unacknowledged for 0.5 s, then the probe; free run: the 1 s grab
            # timeout, then the probe (answered at once by ICMP on loopback, else 0.5 s).
            assert elapsed < (1.5 if trigger == "software" else 2.5), elapsed
            assert src.stats()["lost"] == 1
    finally:
        camera.stop()
    if trigger != "software":
        return
    # The lost device's teardown and the trigger still waiting for its ack run on detached
    # threads (Aravis's retries: stopping the stream, leaving control): they end, ~7 s here.
    deadline = time.monotonic() + 15.0
    while len(os.listdir("/proc/self/task")) > native_threads and time.monotonic() < deadline:
        time.sleep(0.05)
    assert len(os.listdir("/proc/self/task")) <= native_threads


@pytest.fixture
def frame12(samples, tmp_path):
    """The shared sample 0 widened to 12-bit content (v << 4 plus random low bits), its truth,
    and a 16-bit PNG of it shifted up 4 bits plus 4 random bits more, which the mock's Mono12
    must drop again."""
    from photopose.imageio import read_image

    truth = json.loads((samples / "truth.json").read_text())["images"][0]
    image8 = read_image(samples / truth["image"])
    rng = np.random.default_rng(12)
    image12 = (image8.astype(np.uint16) << 4) | rng.integers(0, 16, image8.shape, dtype=np.uint16)
    return image12, truth, tmp_path


def _detects_the_coded_targets(image, truth):
    import photopose

    det = photopose.detect(image, bits=14)
    coded = {t["id"]: (t["x"], t["y"]) for t in truth["targets"] if t["coded"]}
    found = {int(i): xy for i, xy in zip(det.ids, det.xy) if i in coded}
    assert len(found) >= 0.9 * len(coded)
    errors = [np.hypot(*(found[i] - np.array(coded[i]))) for i in found]
    assert np.median(errors) < 0.03 and max(errors) < 0.1


def test_mono16_frames_arrive_exactly_and_detection_runs_on_them(frame12):
    """12-bit content in 16-bit words, served as Mono16 from a 16-bit file holding it as is."""
    image12, truth, tmp_path = frame12
    write_image(tmp_path / "frame12.png", image12)
    with MockGigECamera([tmp_path / "frame12.png"]), aravis(address=ADDRESS, pixel_format="Mono16", packet_size=8000) as src:
        assert src.info()["pixel_format"] == "Mono16"
        frame = src.grab(3.0)
        assert frame.ok and frame.image.dtype == np.uint16 and frame.image.shape == image12.shape
        np.testing.assert_array_equal(frame.image, image12)
        image = frame.image.copy()
        frame.release()
    _detects_the_coded_targets(image, truth)


def test_mono12_frames_arrive_exactly_and_detection_runs_on_them(frame12):
    """A camera offering Mono12 (the mock's GenICam XML with the entry added) sends 12-bit
    pixels unpacked, 2 bytes each: the driver delivers exactly those values (0..4095)."""
    image12, truth, tmp_path = frame12
    rng = np.random.default_rng(13)
    write_image(tmp_path / "frame16.png", (image12 << 4) | rng.integers(0, 16, image12.shape, dtype=np.uint16))
    with MockGigECamera([tmp_path / "frame16.png"]), aravis(address=ADDRESS, pixel_format="Mono12", packet_size=8000) as src:
        info = src.info()  # read back from the camera's PixelFormat register over GVCP
        assert info["pixel_format"] == "Mono12" and info["payload_bytes"] == image12.size * 2
        frames = [src.grab(3.0) for _ in range(2)]
        assert all(f.ok and f.image.dtype == np.uint16 and f.image.shape == image12.shape for f in frames)
        for f in frames:
            np.testing.assert_array_equal(f.image, image12)
        image = frames[0].image.copy()
        for f in frames:
            f.release()
    assert image.max() <= 4095 and image.max() > 4000  # 12-bit values, full range, not scaled
    _detects_the_coded_targets(image, truth)


def test_mono12_is_refused_by_a_camera_without_it(served):
    paths, _ = served
    with MockGigECamera(paths, mono12=False), pytest.raises(ValueError, match="pixel_format Mono12"):
        aravis(address=ADDRESS, pixel_format="Mono12").open()
    with MockGigECamera(paths, mono12=False), aravis(address=ADDRESS, pixel_format="Mono16") as src:
        assert src.grab(2.0).ok  # the stock formats still work on it


def test_heartbeat_timeout_is_written_and_aravis_heartbeat_keeps_control(served):
    paths, images = served
    with MockGigECamera(paths), aravis(address=ADDRESS, heartbeat_timeout_ms=1500) as src:
        assert src.info()["heartbeat_timeout_ms"] == 1500  # read back over GVCP
        assert src.info()["has_control"]
        # Longer than the camera's timeout: only Aravis's heartbeat keeps control (the fake
        # releases a controller silent for longer at the next packet, which is this read).
        time.sleep(2.5)
        assert src.info()["has_control"]
        frame = src.grab(2.0)
        assert frame.ok and which(frame.image, images) >= 0
        assert src.stats()["lost"] == 0


def test_grab_cli_opens_by_serial(served):
    paths, _ = served
    with MockGigECamera(paths, serial="CELL7"):
        r = run_cli("grab", "--driver", "aravis", "--serial", "CELL7", "--discovery-addresses", ADDRESS, "--count", "2", "--json")
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["ok"] == 2 and data["address"] == ADDRESS and data["camera"]["serial"] == "CELL7"
    r = run_cli("grab", "--driver", "aravis", "--count", "1")
    assert r.returncode == 2 and "--address is required (or --serial" in r.stderr
    r = run_cli("grab", "--driver", "aravis", "--serial", "CELL7")
    assert r.returncode == 2 and "never broadcasts on every interface" in r.stderr


def test_discovery_ignores_malformed_answers(tmp_path):
    """A device on the wire (127.0.0.3:3956, a UDP socket here) answers each discovery with a
    truncated packet, another request's id, an error status and a valid answer: only the valid
    one counts."""
    import socket
    import subprocess
    import threading

    address = "127.0.0.3"
    r = subprocess.run(["ip", "-4", "addr", "show", "dev", "lo"], capture_output=True, text=True, check=True)
    if f"inet {address}/" not in r.stdout:
        subprocess.run(["ip", "addr", "add", f"{address}/8", "dev", "lo"], check=True)
    registers = bytearray(0xF8)
    registers[0x24:0x28] = socket.inet_aton(address)
    registers[0xD8:0xD8 + 6] = b"PYFAKE"
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind((address, 3956))
    server.settimeout(0.1)
    stop = threading.Event()
    commands = []

    def serve():
        while not stop.is_set():
            try:
                command, peer = server.recvfrom(64)
            except TimeoutError:
                continue
            commands.append(command)
            request_id = command[6:8]
            good = b"\x00\x00\x00\x03\x00\xf8" + request_id + registers
            for reply in (good[:100], good[:6] + bytes([command[6] ^ 0xFF, command[7]]) + registers, b"\x80\x01" + good[2:], good):
                server.sendto(reply, peer)

    thread = threading.Thread(target=serve)
    thread.start()
    try:
        with pytest.raises(CameraError, match=r"no camera with serial OTHER answers GVCP discovery \(found: PYFAKE at 127\.0\.0\.3\)$"):
            aravis(serial="OTHER", discovery_addresses=[address], discovery_timeout_s=0.3).open()
    finally:
        stop.set()
        thread.join()
        server.close()
    assert len(commands) == 1 and commands[0][:4] == b"\x42\x01\x00\x02"  # one DISCOVERY_CMD, nothing else


_SILENT_CONTROLLER = """
import os, signal, subprocess, sys, time
from photopose.drivers.camera import CameraError, open_source
from photopose_mocks.gige_camera import MockGigECamera
with MockGigECamera(sys.argv[1:]), open_source("aravis", address="127.0.0.1", heartbeat_timeout_ms=1500, link_timeout_s=1.0,
                                               reconnect_min_s=0.1) as src:
    assert src.grab(2.0).ok
    waker = subprocess.Popen(["sh", "-c", f"sleep 2.5; kill -CONT {os.getpid()}"])
    os.kill(os.getpid(), signal.SIGSTOP)  # all of this process, Aravis's heartbeat too, falls silent
    waker.wait()
    events = []
    for _ in range(6):
        try:
            events.append(src.grab(2.0).status)
        except CameraError as e:
            events.append(str(e))
    print(repr((events, src.stats()["lost"], src.stats()["reconnects"], src.info()["has_control"])))
"""


def test_control_taken_away_by_the_heartbeat_timeout_is_reported_and_recovered(served):
    """The camera drops a controller silent for longer than its heartbeat timeout (a frozen PC
    program); Aravis's control-lost signal then ends the next grab and the driver reconnects.
    Run in a child process, which stops itself (SIGSTOP) for 2.5 s."""
    import ast
    import subprocess
    import sys

    paths, _ = served
    r = subprocess.run([sys.executable, "-c", _SILENT_CONTROLLER, *map(str, paths)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    events, lost, reconnects, has_control = ast.literal_eval(r.stdout.strip().splitlines()[-1])
    # The first grab may still get its frame before the heartbeat thread has found out.
    assert any("control channel lost" in e for e in events[:2]), events
    assert events[-3:] == ["ok"] * 3 and lost == 1 and reconnects == 1 and has_control
