"""The optional laser tracker: each good answer is checked against the tracker's reflector at
M's origin (mock tracker over TCP on 127.0.0.1); a required tracker that is gone makes the
daemon not ready with error 8, and it recovers when the tracker is back."""

from __future__ import annotations

import asyncio

import pytest

import daemon_fakes as fakes
from photopose.daemon.registers import ErrorCode, Status
from photopose.daemon.service import Daemon, Settings
from photopose.drivers.tracker import open_tracker
from photopose_mocks.tracker import MockTracker
from test_daemon_loop import REGMAP, FakeMeasurer, header, request, until

pytestmark = pytest.mark.timeout(60)  # see test_daemon_loop

POSE = (100.0, 200.0, 300.0, 1.0, 2.0, 3.0)


def test_tracker_checks_answers_and_a_required_tracker_gates_ready(arun):
    plc, source = fakes.FakePlc(), fakes.FakeSource([fakes.blank()])

    async def main():
        mock = MockTracker(targets={"CP1": POSE[:3]}, seed=1)
        port = await mock.start_ascii_tcp(0)
        tracker = open_tracker("ascii", host="127.0.0.1", port=port, backoff_min_s=0.05, backoff_max_s=0.2)
        d = Daemon(Settings(REGMAP, poll_s=0.005, reconnect_max_s=0.2, tracker_required=True), plc, source, FakeMeasurer(),
                   tracker=tracker)
        stop = asyncio.Event()
        task = asyncio.create_task(d.run(stop))
        try:
            await until(lambda: Status.READY in header(plc).status, timeout=5)
            request(plc, 1, pose=POSE)
            await until(lambda: header(plc).ack_id == 1)
            await until(lambda: "tracker" in d.last, timeout=5)
            check = d.last["tracker"]
            # the fake pose is the commanded one + 1 µm; the tracker's noise is about 15 µm
            assert check["point"] == "CP1" and check["diff_mm"] < 0.1
            await mock.stop()
            await until(lambda: header(plc).error == ErrorCode.TRACKER, timeout=5)
            assert Status.READY not in header(plc).status and Status.FAULT in header(plc).status
            request(plc, 2, pose=POSE)
            await until(lambda: header(plc).ack_id == 2)
            assert header(plc).error == ErrorCode.TRACKER and Status.RESULT_VALID not in header(plc).status
            await mock.start_ascii_tcp(port)
            await until(lambda: Status.READY in header(plc).status, timeout=5)
            request(plc, 3, pose=POSE)
            await until(lambda: header(plc).ack_id == 3)
            assert header(plc).status == Status.READY | Status.RESULT_VALID and header(plc).error == 0
        finally:
            stop.set()
            await task
            await mock.stop()
        return d

    d = arun(main())
    assert d.stats["tracker_lost"] >= 1 and d.snapshot()["tracker_connected"] is False
