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


def test_server_mode_restart_starts_empty_and_the_plc_can_tell(arun):
    """A restarted daemon's server starts from zero: what the PLC wrote into the old one is
    gone with it. The PLC can tell: its connection drops, and the fresh server shows
    acknowledged id 0 (never a request id) and an empty command block; a request written
    again, even with an id answered before the restart, is answered."""
    from photopose.drivers.modbus import ModbusClient

    regmap = RegisterMap(0, 100, "ABCD")

    async def one_daemon(port, body):
        link = ServedRegisters("127.0.0.1", port, 0, 100)
        d = Daemon(Settings(regmap, poll_s=0.005, reconnect_max_s=0.2), link, fakes.FakeSource([fakes.blank()]), FakeMeasurer())
        stop = asyncio.Event()
        task = asyncio.create_task(d.run(stop))
        try:
            await until(lambda: d.plc_up)
            await body(link)
        finally:
            stop.set()
            await task

    def command_block(port):
        client = ModbusClient("127.0.0.1", port=port)
        client.connect()
        try:
            return client.read_holding(0, 14)
        finally:
            client.close()

    async def main():
        plc = MockPlcClient("127.0.0.1", 0, auto_idle=False)  # the request stays in the command block

        async def first(link):
            plc.port = link.port
            await plc.start()
            await plc.wait_ready(3.0)
            assert (await plc.wait_answer(plc.request(POSE, request_id=7), timeout_s=3)).result.valid
            assert command_block(link.port)[:2] == [1, 7]
            errors.append(plc.poll_errors)

        async def second(link):
            await until(lambda: plc.result().ack_id == 0, timeout=5)  # the PLC's poll reconnected
            await plc.wait_ready(3.0)
            assert command_block(link.port) == [0] * 14, "what the PLC wrote into the old server is gone"
            plc.clear()
            r = (await plc.wait_answer(plc.request(POSE + 2, request_id=7), timeout_s=3)).result
            assert r.valid and r.ack_id == 7
            np.testing.assert_allclose(r.pose, POSE + 2.001, atol=1e-3)

        errors = []
        try:
            await one_daemon(0, first)
            await one_daemon(plc.port, second)
            assert plc.poll_errors > errors[0], "the PLC saw the connection drop"
        finally:
            await plc.stop()

    arun(main(), timeout=30)


def test_server_mode_bad_config_is_served_as_error_5(tmp_path, arun):
    """`photopose run` in server mode with `[plc]` valid but other sections bad: the PLC finds
    the server and reads fault + error 5 without ready, a request is answered with 5 at once,
    the heartbeat runs; SIGTERM ends it with exit status 2 and every problem listed."""
    import signal
    import subprocess

    from test_daemon_e2e import free_port

    port = free_port()
    cfg = tmp_path / "bad.toml"
    cfg.write_text(f'[camera]\ndriver = "usb"\n[calibration]\ncamera = "cam.json"\nfield = "field.csv"\nhandeye = "he.json"\n'
                   f'[plc]\nmode = "server"\nport = {port}\nword_order = "CDAB"\ncommand_base = 10\nresult_base = 200\npoll_ms = 5\n')

    async def main():
        proc = await asyncio.create_subprocess_exec(sys.executable, "-m", "photopose", "run", "--config", str(cfg),
                                                    stderr=subprocess.PIPE)
        plc = MockPlcClient("127.0.0.1", port, word_order="CDAB", command_base=10, result_base=200)
        try:
            async with asyncio.timeout(30):
                while True:
                    try:
                        await plc.start()
                        break
                    except ConnectionError:
                        assert proc.returncode is None, "the daemon exited instead of serving the fault"
                        await asyncio.sleep(0.1)
            await until(lambda: plc.result().error_code == ErrorCode.CONFIGURATION, timeout=5)
            r = plc.result()
            assert r.fault and not r.ready and not r.valid
            a = (await plc.wait_answer(plc.request(POSE), timeout_s=3)).result
            assert a.error_code == ErrorCode.CONFIGURATION and a.fault and not a.valid and all(math.isnan(v) for v in a.pose)
            beat = plc.result().heartbeat
            await until(lambda: plc.result().heartbeat != beat)
            proc.send_signal(signal.SIGTERM)
            _, err = await asyncio.wait_for(proc.communicate(), 20)
        finally:
            await plc.stop()
            if proc.returncode is None:
                proc.kill()
                await proc.wait()
        return proc.returncode, err.decode()

    code, err = arun(main(), timeout=60)
    assert code == 2, err
    assert "configuration error(s)" in err and "camera.driver = 'usb'" in err and "calibration.camera" in err
    assert "serving fault and error 5" in err
