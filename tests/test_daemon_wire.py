"""The daemon over real Modbus TCP on 127.0.0.1: photopose's ModbusClient against the mock
PLC (photopose_mocks.plc), with an in-process frame source and a fake measurement. The mock
judges the handshake: every request answered once, status and id in one write, values
written before the id, the heartbeat never silent for 200 ms."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

import daemon_fakes as fakes
from photopose.daemon.registers import RegisterMap, Status
from photopose.daemon.service import Daemon, Settings
from photopose.drivers.modbus import ModbusClient
from photopose_mocks.plc import MockPlc
from test_daemon_loop import FakeMeasurer, until

pytestmark = pytest.mark.timeout(60)  # see test_daemon_loop

POSE = (1000.0, -250.0, 400.0, 179.0, 1.5, -90.0)


async def with_daemon(plc, body, measurer=None, regmap=None):
    client = ModbusClient("127.0.0.1", plc.port, timeout_s=0.5, backoff_max_s=0.2)
    regmap = regmap or RegisterMap(plc.command_base, plc.result_base, plc.word_order)
    d = Daemon(Settings(regmap, poll_s=0.01, reconnect_max_s=0.2), client, fakes.FakeSource([fakes.blank()]), measurer or FakeMeasurer())
    stop = asyncio.Event()
    task = asyncio.create_task(d.run(stop))
    try:
        await plc.wait_ready(3.0)
        await body(d)
    finally:
        stop.set()
        await task
    return d


def test_handshake_judged_by_the_mock_plc(arun):
    async def main():
        async with MockPlc(word_order="CDAB", command_base=10, result_base=200) as plc:
            async def body(d):
                for i in range(20):
                    rid = plc.request(np.array(POSE) + i)
                    a = await plc.wait_answer(rid, timeout_s=2)
                    assert a.result.valid and a.result.ready and not a.result.fault
                    np.testing.assert_allclose(a.result.pose, np.array(POSE) + i + 0.001, atol=1e-3)
                    assert a.result.points == 40
                await asyncio.sleep(0.3)

            await with_daemon(plc, body)
            assert not plc.result().ready, "a stopped daemon leaves ready cleared"
            return plc.report()

    report = arun(main())
    assert report["requested"] == report["answered"] == 20, report
    assert report["missed"] == report["duplicated"] == report["unexpected"] == [], report
    assert report["non_atomic"] == [] and report["stale"] == [], report
    assert report["heartbeat_max_gap_s"] < fakes.HEARTBEAT_STALL_S, report


def test_plc_gone_and_back(arun):
    async def main():
        async with MockPlc() as plc:
            async def body(d):
                rid = plc.request(POSE)
                await plc.wait_answer(rid)
                await plc.stop()
                await until(lambda: not d.plc_up)
                await asyncio.sleep(0.3)
                await plc.start()
                await until(lambda: d.plc_up, timeout=3)
                rid = plc.request(POSE)
                a = await plc.wait_answer(rid, timeout_s=3)
                assert a.result.valid and a.result.status == Status.READY | Status.RESULT_VALID
                assert d.stats["plc_lost"] >= 1

            await with_daemon(plc, body)
            return plc.report()

    report = arun(main())
    assert report["missed"] == report["duplicated"] == [] and report["answered"] == 2
