"""Server mode (`[plc] mode = "server"`): the daemon serves the register map from its own
Modbus TCP server on 127.0.0.1 and the mock PLC, a Modbus client here, writes requests and
polls the result block. The same handshake as in client mode, judged by the polling mock:
every request answered once, status and id together, the heartbeat changing, faults and
their reset, the PLC disconnecting and coming back."""

from __future__ import annotations

import asyncio
import math
import sys

import numpy as np
import pytest

import daemon_fakes as fakes
from photopose.daemon.registers import ErrorCode, RegisterMap, Status
from photopose.daemon.served import ServedRegisters
from photopose.daemon.service import Daemon, Settings
from photopose_mocks.plc import MockPlcClient
from test_daemon_loop import FakeMeasurer, until

pytestmark = pytest.mark.timeout(60)  # see test_daemon_loop

POSE = np.array([1000.0, -250.0, 400.0, 179.0, 1.5, -90.0])


async def serve(body, measurer=None, regmap=RegisterMap(10, 200, "CDAB")):
    """Runs the daemon in server mode (any free port) and a polling mock PLC against it."""
    link = ServedRegisters("127.0.0.1", 0, regmap.command_base, regmap.result_base)
    d = Daemon(Settings(regmap, poll_s=0.005, reconnect_max_s=0.2), link, fakes.FakeSource([fakes.blank()]), measurer or FakeMeasurer(),
               status_addr=("127.0.0.1", 0))
    stop = asyncio.Event()
    task = asyncio.create_task(d.run(stop))
    plc = None
    try:
        await until(lambda: d.plc_up)
        assert link.server.host == "127.0.0.1"
        plc = MockPlcClient("127.0.0.1", link.port, word_order=regmap.word_order, command_base=regmap.command_base,
                            result_base=regmap.result_base)
        await plc.start()
        await plc.wait_ready(3.0)
        await body(d, plc, link)
    finally:
        if plc is not None:
            await plc.stop()
        stop.set()
        await task
    return d, plc


def test_server_mode_handshake(arun):
    async def body(d, plc, link):
        for i in range(20):
            rid = plc.request(POSE + i)
            a = await plc.wait_answer(rid, timeout_s=3)
            assert a.result.status == Status.READY | Status.RESULT_VALID and a.result.error_code == 0
            np.testing.assert_allclose(a.result.pose, POSE + i + 0.001, atol=1e-3)
            assert a.result.points == 40
        await asyncio.sleep(0.3)  # the id stays answered: nothing more comes
        assert d.snapshot()["plc_clients"] == 1
        proc = await asyncio.create_subprocess_exec(sys.executable, "-m", "photopose", "status", "--url", f"http://127.0.0.1:{d.status_port}",
                                                    stdout=asyncio.subprocess.PIPE)
        out, _ = await proc.communicate()
        assert proc.returncode == 0 and b"PLC server listening with 1 PLC connection(s)" in out, out

    d, plc = arun(serve(body))
    report = plc.report()
    assert report["requested"] == report["answered"] == 20, report
    assert report["missed"] == report["duplicated"] == report["unexpected"] == [], report
    assert report["non_atomic"] == [] and report["stale"] == [], report
    assert report["heartbeat_max_gap_s"] < fakes.HEARTBEAT_STALL_S, report
    assert d.stats["answered"] == 20


def test_server_mode_faults_reset_and_plc_reconnect(arun):
    m = FakeMeasurer()

    async def body(d, plc, link):
        m.fail = ErrorCode.TOO_FEW_TARGETS
        r = (await plc.wait_answer(plc.request(POSE), timeout_s=3)).result
        assert r.status == Status.READY | Status.FAULT and r.error_code == ErrorCode.TOO_FEW_TARGETS
        assert all(math.isnan(v) for v in r.pose + r.correction + r.sigma), "no stale pose"
        r = (await plc.wait_answer(plc.reset_fault(), timeout_s=3)).result
        assert r.status == Status.READY and r.error_code == 0
        m.fail = None
        # the PLC goes away; a request it writes on coming back is answered once
        await plc.stop()
        await until(lambda: link.clients == 0)
        beat = d.heartbeat
        await asyncio.sleep(0.2)
        assert d.heartbeat != beat, "the daemon beats on while no PLC is connected"
        rid = plc.request(POSE + 1)
        await plc.start()
        r = (await plc.wait_answer(rid, timeout_s=3)).result
        assert r.status == Status.READY | Status.RESULT_VALID and r.error_code == 0
        np.testing.assert_allclose(r.pose, POSE + 1.001, atol=1e-3)

    d, plc = arun(serve(body, m))
    report = plc.report()
    assert report["missed"] == report["duplicated"] == report["non_atomic"] == [] and report["answered"] == 3, report
    assert d.stats["plc_lost"] == 0, "a PLC disconnecting is not a lost link in server mode"


def test_server_mode_registers_outside_the_map_are_refused(arun):
    from pymodbus.client import AsyncModbusTcpClient

    async def body(d, plc, link):
        client = AsyncModbusTcpClient("127.0.0.1", port=link.port, timeout=1, retries=0, reconnect_delay=0)
        await client.connect()
        try:
            rr = await client.read_holding_registers(200 + 37, count=1)
            assert rr.isError(), "the image ends at the last register of the map"
            rr = await client.read_holding_registers(200, count=37)
            assert not rr.isError() and rr.registers[0] & Status.READY
        finally:
            client.close()

    arun(serve(body))


def test_server_mode_port_taken_then_free(arun, caplog):
    import logging
    import socket

    async def main():
        blocker = socket.socket()
        blocker.bind(("127.0.0.1", 0))
        blocker.listen()
        port = blocker.getsockname()[1]
        regmap = RegisterMap(0, 100, "ABCD")
        link = ServedRegisters("127.0.0.1", port, 0, 100)
        d = Daemon(Settings(regmap, poll_s=0.005, reconnect_max_s=0.2), link, fakes.FakeSource([fakes.blank()]), FakeMeasurer())
        stop = asyncio.Event()
        task = asyncio.create_task(d.run(stop))
        try:
            await asyncio.sleep(0.3)
            assert not d.plc_up and not d.snapshot()["plc_connected"]
            blocker.close()
            await until(lambda: d.plc_up, timeout=5)
            async with MockPlcClient("127.0.0.1", port) as plc:
                await plc.wait_ready(3.0)
                assert (await plc.wait_answer(plc.request(POSE), timeout_s=3)).result.valid
        finally:
            blocker.close()
            stop.set()
            await task

    with caplog.at_level(logging.WARNING, logger="photopose.daemon"):
        arun(main())
    assert any("PLC connect failed" in r.getMessage() and r.levelno == logging.WARNING for r in caplog.records)
