"""Laser tracker drivers against the mock tracker on the wire: ASCII over TCP and over a socat
pty pair, emScon over TCP, with every fault of the mock (noise, latency, beam breaks,
fragmented packets, malformed lines, dropped connections, the tracker gone and back)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import shutil
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from photopose.drivers.tracker import (
    AsciiTrackerSource,
    SerialTransport,
    TrackerError,
    open_tracker,
)
from photopose_mocks.scenes import tracker_sigma_mm
from photopose_mocks.tracker import ASCII_MALFORMED, MockTracker

FAST = dict(backoff_min_s=0.02, backoff_max_s=0.1)


@contextlib.asynccontextmanager
async def serving(mock: MockTracker, protocol: str = "ascii"):
    port = await (mock.start_ascii_tcp() if protocol == "ascii" else mock.start_emscon_tcp())
    try:
        yield port
    finally:
        await mock.stop()


async def _event(tracker, kind, timeout_s=2.0):
    while True:
        ev = await tracker.next_event(timeout_s)
        if ev.kind == kind:
            return ev


def _socat(a, b) -> subprocess.Popen:
    for link in (a, b):
        link.unlink(missing_ok=True)
    proc = subprocess.Popen(["socat", f"pty,raw,echo=0,link={a}", f"pty,raw,echo=0,link={b}"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 5
    while not (a.exists() and b.exists()):
        assert time.monotonic() < deadline and proc.poll() is None, "socat did not create the pty pair"
        time.sleep(0.01)
    return proc


@pytest.fixture
def pty_pair(tmp_path):
    """Two linked pseudo-terminals from socat: (mock end, driver end, restart()). restart()
    kills socat (a serial adapter pulled out) and makes a new pair under the same names."""
    if shutil.which("socat") is None:
        pytest.skip("socat is not installed")
    a, b = tmp_path / "tracker", tmp_path / "driver"
    procs = [_socat(a, b)]

    def restart(kill_only: bool = False):
        procs[-1].kill()
        procs[-1].wait(5)
        if not kill_only:
            procs.append(_socat(a, b))

    yield str(a), str(b), restart
    for proc in procs:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(5)


def test_noise_statistics_follow_the_tracker_spec(arun):
    truth = np.array([4000.0, 3000.0, 0.0])  # 5 m from the station: σ = 15 + 30 µm
    expected_sigma = 0.045
    assert tracker_sigma_mm(truth, (0, 0, 0))[0] == pytest.approx(expected_sigma)

    async def scenario():
        mock = MockTracker(targets={"T": truth}, seed=3)
        async with serving(mock) as port:
            async with open_tracker("ascii", host="127.0.0.1", port=port) as tracker:
                pts = [await tracker.measure("T") for _ in range(400)]
        return pts

    pts = arun(scenario())
    xyz = np.array([p.xyz for p in pts])
    assert [p.seq for p in pts] == list(range(1, 401))
    assert all(p.sigma == pytest.approx((expected_sigma,) * 3, abs=1e-4) for p in pts)
    std = xyz.std(axis=0, ddof=1)
    assert np.all(np.abs(std / expected_sigma - 1) < 0.15), std  # 400 samples: σ known to ~3.5 %
    assert np.all(np.abs(xyz.mean(axis=0) - truth) < 4 * expected_sigma / np.sqrt(400))
    assert np.all(np.diff([p.timestamp_ns for p in pts]) > 0)


def test_latency_and_timeout(arun):
    async def scenario():
        mock = MockTracker(latency_s=0.08)
        async with serving(mock) as port:
            async with open_tracker("ascii", host="127.0.0.1", port=port, **FAST) as tracker:
                t0 = time.monotonic()
                await tracker.measure("P")
                assert 0.08 <= time.monotonic() - t0 < 0.5
                with pytest.raises(TrackerError) as err:
                    await tracker.measure("P", timeout_s=0.02)
                assert err.value.reason == "timeout"
                p = await tracker.measure("P")  # sent before the late answer arrives
                assert p.seq == 3  # this request's answer, never the late one (seq 2)
                assert tracker.stats()["unsolicited"] == 1
                mock.latency_s = 1.0  # a bridge that stops answering: two timeouts reset the link
                for _ in range(2):
                    with pytest.raises(TrackerError):
                        await tracker.measure("P", timeout_s=0.05)
                await _event(tracker, "link_lost")

    arun(scenario())


async def _beam_break_scenario(tracker, mock):
    async with tracker.stream("SMR", rate_hz=100) as points:
        first = await points.next(2.0)
        mock.break_beam()
        ev = await _event(tracker, "beam_broken")
        assert ev.timestamp_ns > first.timestamp_ns
        with pytest.raises(TrackerError) as err:
            await tracker.measure("SMR")
        assert err.value.reason == "no_target"
        await asyncio.sleep(0.05)
        while not points._queue.empty():  # points already in flight before the break
            p = points._queue.get_nowait()
            assert p.timestamp_ns <= ev.timestamp_ns
        mock.restore_beam()
        back = await _event(tracker, "target_reacquired")
        after = await points.next(2.0)
        assert after.streamed and after.timestamp_ns > back.timestamp_ns
    assert (await tracker.measure("SMR")).status == "ok"


def test_beam_break_events_over_tcp(arun):
    async def scenario():
        mock = MockTracker()
        async with serving(mock) as port:
            async with open_tracker("ascii", host="127.0.0.1", port=port) as tracker:
                await _beam_break_scenario(tracker, mock)

    arun(scenario())


def test_fragmented_packets(arun):
    async def scenario():
        mock = MockTracker(fragment_bytes=3, targets={"A": (1000, 2, 3)}, noise=False)
        async with serving(mock) as port:
            async with open_tracker("ascii", host="127.0.0.1", port=port) as tracker:
                p = await tracker.measure("A")
                assert p.xyz == (1000.0, 2.0, 3.0)
                async with tracker.stream("A", rate_hz=50) as points:
                    got = [await points.next(2.0) for _ in range(5)]
                assert [g.seq for g in got] == list(range(got[0].seq, got[0].seq + 5))
                assert tracker.stats()["malformed"] == 0

    arun(scenario())


@pytest.mark.parametrize("kind", ASCII_MALFORMED)
def test_malformed_lines_are_skipped_and_counted(arun, kind):
    async def scenario():
        mock = MockTracker(targets={"A": (1000, 2, 3)}, noise=False)
        async with serving(mock) as port:
            async with open_tracker("ascii", host="127.0.0.1", port=port) as tracker:
                await tracker.measure("A")
                mock.inject_malformed(kind)
                p = await tracker.measure("A")
                assert p.xyz == (1000.0, 2.0, 3.0) and p.name == "A"
                stats = tracker.stats()
                assert stats["malformed"] == 1, stats
                assert stats["lost"] == 1  # the bad line took a sequence number: the gap shows

    arun(scenario())


def test_dropped_connection_reconnects_and_the_stream_resumes(arun):
    async def scenario():
        mock = MockTracker()
        async with serving(mock) as port:
            async with open_tracker("ascii", host="127.0.0.1", port=port, **FAST) as tracker:
                async with tracker.stream("P", rate_hz=100) as points:
                    await points.next(2.0)
                    mock.drop_connections()
                    await _event(tracker, "link_lost")
                    with pytest.raises(TrackerError) as err:
                        await tracker.measure("P")
                    assert err.value.reason == "link"
                    await _event(tracker, "link_restored")
                    t_back = time.monotonic_ns()
                    p = await points.next(2.0)
                    while p.timestamp_ns < t_back:
                        p = await points.next(2.0)
                assert (await tracker.measure("P")).seq >= 1
                assert tracker.stats()["reconnects"] == 1 and mock.stats["connections"] == 2

    arun(scenario())


def test_tracker_gone_and_back_with_back_off(arun):
    async def scenario():
        mock = MockTracker()
        port = await mock.start_ascii_tcp()
        tracker = open_tracker("ascii", host="127.0.0.1", port=port, **FAST)
        await tracker.open()
        try:
            await mock.stop()
            await _event(tracker, "link_lost")
            await asyncio.sleep(0.3)  # several refused attempts, spaced by the back-off
            failures = tracker.stats()["connect_failures"]
            assert 2 <= failures <= 12
            assert not tracker.connected
            await mock.start_ascii_tcp(port)
            await _event(tracker, "link_restored", timeout_s=3.0)
            assert (await tracker.measure("P")).name == "P"
        finally:
            await tracker.close()
            await mock.stop()

    arun(scenario())


def test_refusals_carry_the_error_code(arun):
    async def scenario():
        mock = MockTracker()
        async with serving(mock) as port:
            async with open_tracker("ascii", host="127.0.0.1", port=port) as tracker:
                await tracker.ping()
                with pytest.raises(TrackerError) as err:
                    await tracker._command(["FLY"], 1.0)
                assert err.value.code == 1 and err.value.reason == "unknown_command"
                with pytest.raises(TrackerError) as err:
                    await tracker._command(["MEAS"], 1.0)
                assert err.value.reason == "bad_arguments"
                with pytest.raises(ValueError):
                    await tracker.measure("no spaces")

    arun(scenario())


def test_open_fails_clearly_when_nothing_listens(arun):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]

    async def scenario():
        with pytest.raises(TrackerError, match=f"tcp://127.0.0.1:{port}"):
            await open_tracker("ascii", host="127.0.0.1", port=port).open()

    arun(scenario())
    with pytest.raises(ValueError, match="ascii, emscon"):
        open_tracker("faro", host="x")


# --- serial (socat pty pair) ----------------------------------------------------------

def test_ascii_over_a_pty_with_faults(arun, pty_pair):
    mock_end, driver_end, _ = pty_pair

    async def scenario():
        mock = MockTracker(targets={"A": (3000, 0, 0)}, seed=5)
        await mock.start_ascii_serial(mock_end)
        try:
            async with AsciiTrackerSource(SerialTransport(driver_end)) as tracker:
                pts = [await tracker.measure("A") for _ in range(100)]
                std = np.array([p.xyz for p in pts]).std(axis=0, ddof=1)
                assert np.all(np.abs(std / 0.033 - 1) < 0.3), std
                await _beam_break_scenario(tracker, mock)
                mock.fragment_bytes = 2
                mock.latency_s = 0.03
                t0 = time.monotonic()
                assert (await tracker.measure("A")).name == "A"
                assert time.monotonic() - t0 >= 0.03
                mock.fragment_bytes, mock.latency_s = None, 0.0
                for kind in ASCII_MALFORMED:
                    mock.inject_malformed(kind)
                    assert (await tracker.measure("A")).name == "A"
                assert tracker.stats()["malformed"] == len(ASCII_MALFORMED)
        finally:
            await mock.stop()

    arun(scenario())


def test_serial_adapter_pulled_and_plugged_back(arun, pty_pair):
    mock_end, driver_end, restart = pty_pair

    async def scenario():
        mock = MockTracker()
        await mock.start_ascii_serial(mock_end)
        try:
            async with AsciiTrackerSource(SerialTransport(driver_end), **FAST) as tracker:
                await tracker.measure("A")
                restart(kill_only=True)  # the pty pair disappears
                await _event(tracker, "link_lost")
                await asyncio.sleep(0.2)
                assert tracker.stats()["connect_failures"] >= 1  # the device node is gone
                restart()
                await mock.start_ascii_serial(mock_end)
                await _event(tracker, "link_restored", timeout_s=3.0)
                assert (await tracker.measure("A")).name == "A"
        finally:
            await mock.stop()

    arun(scenario())


def test_serial_device_missing_is_a_clear_error(arun, tmp_path):
    async def scenario():
        with pytest.raises(TrackerError, match="cannot open"):
            await open_tracker("ascii", device=str(tmp_path / "nope")).open()

    arun(scenario())


# --- emScon ---------------------------------------------------------------------------

@pytest.mark.parametrize("result_first", [False, True])
def test_emscon_measure_events_and_stream(arun, result_first):
    async def scenario():
        mock = MockTracker(default_target=(0, 6000, 0), seed=2, emscon_result_first=result_first)
        async with serving(mock, "emscon") as port:
            async with open_tracker("emscon", host="127.0.0.1", port=port, initialize=True, **FAST) as tracker:
                p = await tracker.measure("CP2")
                assert p.name == "CP2" and abs(p.y - 6000) < 0.3
                assert p.sigma == pytest.approx((0.051,) * 3)
                await _beam_break_scenario(tracker, mock)
                assert tracker.stats()["ignored"] == 0

    arun(scenario())


def test_emscon_timeout_resets_the_link_so_a_late_result_is_never_taken(arun):
    async def scenario():
        mock = MockTracker(latency_s=0.1)
        async with serving(mock, "emscon") as port:
            async with open_tracker("emscon", host="127.0.0.1", port=port, **FAST) as tracker:
                with pytest.raises(TrackerError) as err:
                    await tracker.measure("A", timeout_s=0.03)
                assert err.value.reason == "timeout"
                await _event(tracker, "link_restored")
                assert (await tracker.measure("A")).seq == 1  # the timed-out one was never counted
                assert mock.stats["measurements"] == 2

    arun(scenario())


def test_emscon_faults_fragments_malformed_drop(arun):
    async def scenario():
        mock = MockTracker(fragment_bytes=5, latency_s=0.01)
        async with serving(mock, "emscon") as port:
            async with open_tracker("emscon", host="127.0.0.1", port=port, **FAST) as tracker:
                assert (await tracker.measure("A")).status == "ok"
                mock.inject_malformed("unknown")  # a packet outside the subset: skipped
                await tracker.measure("A")
                mock.inject_malformed("bad_size")  # a result of the wrong length: reported
                await tracker.measure("A")
                assert tracker.stats()["ignored"] == 1 and tracker.stats()["malformed"] == 1
                mock.inject_malformed("oversized")  # the frame boundary is lost: reconnect
                with pytest.raises(TrackerError) as err:
                    await tracker.measure("A")
                assert err.value.reason == "link"
                await _event(tracker, "link_restored")
                assert (await tracker.measure("A")).status == "ok"
                mock.drop_connections()
                await _event(tracker, "link_restored")
                assert (await tracker.measure("A")).status == "ok"
                assert tracker.stats()["reconnects"] == 2

    arun(scenario())


def test_mock_tracker_program(arun):
    proc = subprocess.Popen([sys.executable, "-m", "photopose_mocks.tracker", "--port", "0", "--emscon-port", "0",
                             "--target", "0", "0", "1000", "--seed", "4"], stdout=subprocess.PIPE, text=True)
    try:
        listening = json.loads(proc.stdout.readline())["listening"]
        ascii_port = int(listening["ascii"].rsplit(":", 1)[1])
        emscon_port = int(listening["emscon"].rsplit(":", 1)[1])

        async def scenario():
            async with open_tracker("ascii", host="127.0.0.1", port=ascii_port) as t:
                assert abs((await t.measure("A")).z - 1000) < 0.2
            async with open_tracker("emscon", host="127.0.0.1", port=emscon_port) as t:
                assert abs((await t.measure("A")).z - 1000) < 0.2

        arun(scenario())
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=10)
        assert proc.returncode == 0 and json.loads(out)["stats"]["measurements"] == 2
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
