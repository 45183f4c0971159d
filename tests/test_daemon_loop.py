"""The daemon's loop against an in-process PLC register bank and frame source, with a fake
measurement: the handshake, write order, exactly-once answers, faults and recovery."""

from __future__ import annotations

import asyncio
import math
import time

import numpy as np
import pytest

import daemon_fakes as fakes
from photopose import Pose
from photopose.daemon.measure import Outcome
from photopose.daemon.registers import ErrorCode, RegisterMap, Status, Values
from photopose.daemon.service import Daemon, Settings

# Each test takes seconds: a wait that never ends fails here, with every thread's stack, not
# at the suite's 600 s.
pytestmark = pytest.mark.timeout(60)

REGMAP = RegisterMap(0, 100, "CDAB")


class FakeMeasurer:
    def __init__(self):
        self.fail: ErrorCode | None = None
        self.priors = []

    def measure(self, image, commanded, prior):
        self.priors.append(prior)
        if self.fail:
            return Outcome.failed(self.fail, "fake failure")
        pose = Pose.from_opk(*commanded)
        values = Values(commanded + 0.001, np.full(6, 0.001), 0.05, 40, np.full(3, 0.002))
        return Outcome(True, values=values, W_from_P=pose, W_from_M=pose)


async def until(cond, timeout=3.0):
    t = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > t:
            raise AssertionError("condition not reached in time")
        await asyncio.sleep(0.005)


def header(plc):
    return REGMAP.decode_header(plc.peek(100, 4))


def request(plc, rid, command=1, pose=(100.0, 200.0, 300.0, 1.0, 2.0, 3.0)):
    plc.poke(0, REGMAP.encode_request(command, rid, pose))


async def run_with(plc, source, measurer, body, mode="request"):
    d = Daemon(Settings(REGMAP, poll_s=0.005, mode=mode, reconnect_max_s=0.2), plc, source, measurer)
    stop = asyncio.Event()
    task = asyncio.create_task(d.run(stop))
    try:
        await until(lambda: Status.READY in header(plc).status)
        await body(d)
    finally:
        stop.set()
        await task
    return d


def test_request_answered_once_values_before_ack(arun):
    plc, source, m = fakes.FakePlc(), fakes.FakeSource([fakes.blank()]), FakeMeasurer()

    async def body(d):
        hb = header(plc).heartbeat
        await asyncio.sleep(0.25)
        assert header(plc).heartbeat != hb, "heartbeat must change at least every 200 ms"
        for rid in (7, 8):
            request(plc, rid)
            await until(lambda: header(plc).ack_id == rid)
            h = header(plc)
            assert h.status == Status.READY | Status.RESULT_VALID and h.error == ErrorCode.NONE
            v = REGMAP.decode_values(plc.peek(104, 33))
            np.testing.assert_allclose(v.pose, np.array([100, 200, 300, 1, 2, 3]) + 0.001, atol=1e-4)
            assert v.n_points == 40 and v.rms_px == pytest.approx(0.05)
        await asyncio.sleep(0.1)  # more polls of the same id answer nothing

    d = arun(run_with(plc, source, m, body))
    # Every status write with a new ack id comes right after the values write (the heartbeat
    # thread's writes of +3 may come between); each id once.
    writes = [(a, w) for a, w in plc.writes if a != 103]
    assert all(len(w) == 1 for a, w in plc.writes if a == 103), "the heartbeat writes only its register"
    header_writes = [(i, w) for i, (a, w) in enumerate(writes) if a == 100]
    first_ack = {}
    for i, w in header_writes:
        first_ack.setdefault(w[1], i)
    for rid in (7, 8):
        i = first_ack[rid]
        assert writes[i - 1][0] == 104, "values must be written before the acknowledging header"
        busy = [w for j, w in header_writes if j < i and w[0] & Status.BUSY]
        assert busy, "busy must be shown before the answer"
    assert source.n == 2 and d.stats["answered"] == 2
    assert m.priors[0] is None and m.priors[1] is not None, "the last pose is the prior when it fits"
    assert header(plc).status & Status.READY == 0, "a stopped daemon is not ready"


def test_failures_reset_and_camera_loss(arun):
    plc, source, m = fakes.FakePlc(), fakes.FakeSource([fakes.blank()]), FakeMeasurer()

    async def body(d):
        m.fail = ErrorCode.TOO_FEW_TARGETS
        request(plc, 1)
        await until(lambda: header(plc).ack_id == 1)
        h = header(plc)
        assert h.status == Status.READY | Status.FAULT and h.error == ErrorCode.TOO_FEW_TARGETS
        assert all(math.isnan(x) for x in REGMAP.decode_values(plc.peek(104, 33)).pose), "no stale pose"
        request(plc, 2, command=2)
        await until(lambda: header(plc).ack_id == 2)
        assert header(plc).status == Status.READY and header(plc).error == ErrorCode.NONE
        request(plc, 3, command=9)
        await until(lambda: header(plc).ack_id == 3)
        assert header(plc).error == ErrorCode.UNKNOWN_COMMAND
        m.fail = None
        source.gone = True
        request(plc, 4)
        await until(lambda: header(plc).ack_id == 4)
        h = header(plc)
        assert h.error == ErrorCode.CAMERA and Status.FAULT in h.status and Status.READY not in h.status
        request(plc, 5)
        await until(lambda: header(plc).ack_id == 5)
        assert header(plc).error == ErrorCode.CAMERA, "requests while the camera is gone are answered with the fault"
        source.gone = False
        await until(lambda: Status.READY in header(plc).status)
        assert header(plc).error == ErrorCode.CAMERA, "the camera fault stays latched until reset"
        request(plc, 6)
        await until(lambda: header(plc).ack_id == 6)
        assert header(plc).status == Status.READY | Status.RESULT_VALID and header(plc).error == 0

    arun(run_with(plc, source, m, body))
    assert source.opens >= 2


def test_plc_gone_and_back(arun):
    plc, source, m = fakes.FakePlc(), fakes.FakeSource([fakes.blank()]), FakeMeasurer()

    async def body(d):
        plc.down = True
        await until(lambda: not d.plc_up)
        request(plc, 11)  # the PLC asks while the link is down
        hb = plc.peek(103, 1)
        await asyncio.sleep(0.3)
        assert plc.peek(103, 1) == hb, "no heartbeat while the link is down"
        plc.down = False
        await until(lambda: header(plc).ack_id == 11)
        assert header(plc).status == Status.READY | Status.RESULT_VALID
        hb = header(plc).heartbeat
        await asyncio.sleep(0.25)
        assert header(plc).heartbeat != hb

    d = arun(run_with(plc, source, m, body))
    assert d.stats["plc_lost"] >= 1 and d.stats["answered"] == 1


def test_restart_answers_nothing_twice(arun):
    plc, source, m = fakes.FakePlc(), fakes.FakeSource([fakes.blank()]), FakeMeasurer()
    request(plc, 21)
    plc.poke(100, [Status.READY | Status.RESULT_VALID, 21, 0, 0])  # answered by a previous run

    async def body(d):
        await asyncio.sleep(0.1)
        assert d.stats["answered"] == 0
        request(plc, 22)
        await until(lambda: header(plc).ack_id == 22)

    d = arun(run_with(plc, source, m, body))
    assert d.stats["answered"] == 1


def test_continuous_mode_streams(arun):
    plc, source, m = fakes.FakePlc(), fakes.FakeSource([fakes.blank()]), FakeMeasurer()
    request(plc, 0, command=0)

    async def body(d):
        seen = set()
        t = time.monotonic() + 10.0  # generous: the machine may be loaded; exits at 5
        while time.monotonic() < t and len(seen) < 5:
            seen.add(header(plc).ack_id)
            seen.discard(0)  # the header before the first result, not a result
            await asyncio.sleep(0.002)
        assert len(seen) >= 5, "results must stream with a changing sequence number"

    d = arun(run_with(plc, source, m, body, mode="continuous"))
    assert d.stats["ok"] >= 5


def _http(port, method, path):
    import http.client

    c = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
    try:
        c.request(method, path)
        r = c.getresponse()
        return r.status, r.getheader("Content-Type"), r.read()
    finally:
        c.close()


def test_status_page_is_read_only_and_shows_the_state(arun):
    import json

    plc, source, m = fakes.FakePlc(), fakes.FakeSource([fakes.blank((200, 300))]), FakeMeasurer()

    async def main():
        d = Daemon(Settings(REGMAP, poll_s=0.005), plc, source, m, status_addr=("127.0.0.1", 0))
        stop = asyncio.Event()
        task = asyncio.create_task(d.run(stop))
        try:
            await until(lambda: Status.READY in header(plc).status)
            status, _, body = await asyncio.to_thread(_http, d.status_port, "GET", "/frame.png")
            assert status == 404, "no frame before the first measurement"
            for rid in (1, 2, 3):
                request(plc, rid)
                await until(lambda: header(plc).ack_id == rid)
            status, ctype, body = await asyncio.to_thread(_http, d.status_port, "GET", "/status.json")
            snap = json.loads(body)
            assert status == 200 and snap["ack_id"] == 3 and snap["status"] == ["ready", "result_valid"]
            assert snap["latency_ms"]["n"] == 3 and snap["last"]["n_points"] == 40
            status, ctype, body = await asyncio.to_thread(_http, d.status_port, "GET", "/")
            assert status == 200 and b"<svg" in body and b"polyline" in body and b"100.0010" in body
            status, ctype, body = await asyncio.to_thread(_http, d.status_port, "GET", "/frame.png")
            assert status == 200 and ctype == "image/png" and body.startswith(b"\x89PNG")
            status, _, _ = await asyncio.to_thread(_http, d.status_port, "POST", "/status.json")
            assert status == 405
            status, _, _ = await asyncio.to_thread(_http, d.status_port, "GET", "/nothing")
            assert status == 404
            m.fail = ErrorCode.QUALITY_GATE
            request(plc, 4)
            await until(lambda: header(plc).ack_id == 4)
            snap = json.loads((await asyncio.to_thread(_http, d.status_port, "GET", "/status.json"))[2])
            assert snap["error"] == 2 and snap["last"]["pose"] == [None] * 6, "NaN is null in strict JSON"
        finally:
            stop.set()
            await task

    arun(main())


def test_diagnostics_bounded(tmp_path):
    from photopose.daemon.diagnostics import Diagnostics

    diag = Diagnostics(str(tmp_path), max_bytes=60_000)
    rng = np.random.default_rng(0)
    for _ in range(12):
        diag.save(rng.integers(0, 255, (100, 200), dtype=np.uint8), Outcome.failed(ErrorCode.TOO_FEW_TARGETS, "too few"), {"frame_id": 1})
    files = sorted(tmp_path.iterdir())
    assert sum(f.stat().st_size for f in files) <= 60_000
    assert 2 <= len(files) < 24 and files[-1].name.endswith("_000012_e1.png"), "the newest stay, the oldest go"


def test_json_logs(capsys):
    import json
    import logging

    from photopose.daemon import logs

    handler = logs.setup("info", as_json=True)
    try:
        logging.getLogger("photopose.daemon").info("answered %d", 5, extra={"event": "answer", "pose": [1.0, float("nan")]})
    finally:
        logging.getLogger("photopose").removeHandler(handler)
    line = json.loads(capsys.readouterr().err.strip().splitlines()[-1])
    assert line["message"] == "answered 5" and line["event"] == "answer" and line["pose"] == [1.0, None] and line["level"] == "info"


def test_measurer_refuses_a_frame_of_another_camera():
    import photopose
    from photopose.daemon.config import Calibration
    from photopose.daemon.measure import Gate, Measurer
    from photopose.io import TargetField
    from photopose_mocks.scenes import sample_camera

    cal = Calibration(photopose.Camera.from_dict(sample_camera()), TargetField(np.arange(3), np.zeros((3, 3))), Pose(), 14)
    out = Measurer(cal, Gate()).measure(np.zeros((480, 640), np.uint8), None, None)
    assert not out.ok and out.error == ErrorCode.CONFIGURATION and "frame is 640x480 px" in out.reason


def test_grab_timeout_and_incomplete_frame(arun):
    plc, source, m = fakes.FakePlc(), fakes.FakeSource([fakes.blank()]), FakeMeasurer()
    statuses = iter(["timeout", "incomplete"])
    grab = source.grab

    def bad_grab(timeout_s=1.0):
        frame = grab(timeout_s)
        frame.status = next(statuses, "ok")
        if frame.status != "ok":
            frame.image = None
        return frame

    source.grab = bad_grab

    async def body(d):
        request(plc, 1)
        await until(lambda: header(plc).ack_id == 1)
        assert header(plc).error == ErrorCode.TIMEOUT and Status.READY in header(plc).status
        request(plc, 2)
        await until(lambda: header(plc).ack_id == 2)
        assert header(plc).error == ErrorCode.CAMERA, "an incomplete frame is never measured"
        request(plc, 3)
        await until(lambda: header(plc).ack_id == 3)
        assert header(plc).status == Status.READY | Status.RESULT_VALID

    d = arun(run_with(plc, source, m, body))
    assert source.opens == 1, "a bad frame is not a lost camera: no reconnect"
    assert d.stats["ok"] == 1


def test_a_frame_that_fails_to_load_is_answered(arun):
    from photopose.errors import InputError

    plc, source, m = fakes.FakePlc(), fakes.FakeSource([fakes.blank()]), FakeMeasurer()
    grab = source.grab
    failures = iter([InputError("f1.png", "not a PNG file")])

    def bad_grab(timeout_s=1.0):
        e = next(failures, None)
        if e is not None:
            raise e
        return grab(timeout_s)

    source.grab = bad_grab

    async def body(d):
        request(plc, 1)
        await until(lambda: header(plc).ack_id == 1)
        assert header(plc).error == ErrorCode.CAMERA and Status.READY in header(plc).status, "answered, not busy forever"
        assert "f1.png" in d.last["reason"]
        request(plc, 2)
        await until(lambda: header(plc).ack_id == 2)
        assert header(plc).status == Status.READY | Status.RESULT_VALID

    arun(run_with(plc, source, m, body))


def test_stop_is_never_lost_in_continuous_mode(arun):
    """The stream loop is cancelled while measurements complete back to back: in Python 3.11
    asyncio.wait_for dropped such a cancellation, and the stop then waited forever (the stall
    of a whole test run). Every one of many stops must end the daemon at once."""

    async def main():
        for attempt in range(15):
            plc, source, m = fakes.FakePlc(), fakes.FakeSource([fakes.blank()]), FakeMeasurer()
            request(plc, 0, command=0)
            d = Daemon(Settings(REGMAP, poll_s=0.005, mode="continuous"), plc, source, m)
            stop = asyncio.Event()
            task = asyncio.create_task(d.run(stop))
            await until(lambda: d.stats["ok"] >= 3 + attempt % 4, timeout=10)
            stop.set()
            done, _ = await asyncio.wait([task], timeout=10)
            assert done, f"stop {attempt} lost: the daemon still runs"

    arun(main(), timeout=50)


def test_simulated_camera_refuses_without_a_commanded_pose():
    import photopose
    from photopose.daemon.config import Calibration
    from photopose.daemon.simcamera import SimulatedCamera
    from photopose_mocks.scenes import sample_camera, sample_like_field

    scene = sample_like_field(1)
    cal = Calibration(photopose.Camera.from_dict(sample_camera()), scene.field(), Pose(), 14)
    with SimulatedCamera(cal) as cam:
        frame = cam.grab()
        assert frame.status == "aborted" and frame.image is None and "no commanded pose" in frame.info["reason"]
        cam.set_commanded(np.full(6, np.nan))  # the PLC sent none: still nothing to render from
        assert cam.grab().status == "aborted"
