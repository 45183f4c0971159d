"""PLC link: word orders against known values, the libmodbus client against the pymodbus
mock PLC (every word order, exception replies, timeouts, the PLC killed and restarted), the
libmodbus server mode, and the mock PLC's handshake bookkeeping."""

from __future__ import annotations

import asyncio
import math
import signal
import socket
import subprocess
import sys
import time

import pytest

from photopose.drivers.modbus import (
    WORD_ORDERS,
    ModbusClient,
    ModbusError,
    ModbusServer,
    pack_float32,
    pack_int32,
    unpack_float32,
    unpack_int32,
)
from photopose_mocks.plc import RESULT_WORDS, MockPlc

# 123.456 is 0x42F6E979 in IEEE-754 single precision (bytes A=42 B=F6 C=E9 D=79).
KNOWN = {"ABCD": [0x42F6, 0xE979], "CDAB": [0xE979, 0x42F6], "BADC": [0xF642, 0x79E9], "DCBA": [0x79E9, 0xF642]}


@pytest.mark.parametrize("order", WORD_ORDERS)
def test_float32_word_orders_match_known_registers(order):
    assert pack_float32([123.456], order) == KNOWN[order]
    assert unpack_float32(KNOWN[order], order) == pytest.approx([123.456], rel=1e-7)
    values = [0.0, -1.5, 1e-20, -273.15, 3.0e38, math.inf]
    assert unpack_float32(pack_float32(values, order), order) == pytest.approx(values, rel=1e-7)
    assert math.isnan(unpack_float32(pack_float32([math.nan], order), order)[0])


@pytest.mark.parametrize("order", WORD_ORDERS)
def test_scaled_int32_word_orders(order):
    # -123456 = 0xFFFE1DC0
    expected = {"ABCD": [0xFFFE, 0x1DC0], "CDAB": [0x1DC0, 0xFFFE], "BADC": [0xFEFF, 0xC01D], "DCBA": [0xC01D, 0xFEFF]}
    assert pack_int32([-123.456], order, scale=1000) == expected[order]
    assert unpack_int32(expected[order], order, scale=1000) == [-123.456]


def test_packing_refuses_bad_input():
    with pytest.raises(ValueError, match="word order 'ABDC'"):
        pack_float32([1.0], "ABDC")
    with pytest.raises(ValueError, match="does not fit in a float32"):
        pack_float32([1e39])
    with pytest.raises(ValueError, match="whole 32-bit"):
        unpack_float32([1, 2, 3])
    with pytest.raises(ValueError, match="0..65535"):
        unpack_float32([70000, 0])
    with pytest.raises(ValueError, match="int32"):
        pack_int32([3e6], scale=1000)
    with pytest.raises(ValueError, match="scaled int32"):
        pack_int32([math.nan])


def test_client_refuses_bad_requests_before_sending():
    client = ModbusClient("127.0.0.1", 1, timeout_s=0.2)
    with pytest.raises(ValueError, match="count 126"):
        client.read_holding(0, 126)
    with pytest.raises(ValueError, match="0..65535"):
        client.write_holding(0, [1, -2])
    with pytest.raises(ValueError, match="timeout"):
        ModbusClient("127.0.0.1", 502, timeout_s=0)


def _result_block(order, ack_id, status=0b11, error=0, pose=(1, 2, 3, 4, 5, 6), corr=(0.1,) * 6, rms=0.05, points=20, sigma=(0.01, 0.02, 0.03)):
    data = pack_float32([*pose, *corr, rms], order) + [points] + pack_float32(sigma, order)
    return [status, ack_id, error, 0], data


async def _answer(client, plc, ack_id, order, **kw):
    """The daemon's side as issue 7 specifies: data first, then id and status in one write."""
    head, data = _result_block(order, ack_id, **kw)
    await asyncio.to_thread(client.write_holding, plc.result_base + 4, data)
    await asyncio.to_thread(client.write_holding, plc.result_base, head)


@pytest.mark.parametrize("order", WORD_ORDERS)
def test_client_against_mock_plc_in_every_word_order(arun, order):
    async def scenario():
        async with MockPlc(word_order=order, command_base=10, result_base=200) as plc:
            with ModbusClient("127.0.0.1", plc.port, unit=1, timeout_s=1.0) as client:
                commanded = (812.5, -40.25, 1200.0, 0.5, -89.0, 179.75)
                rid = plc.request(commanded)
                regs = await asyncio.to_thread(client.read_holding, plc.command_base, 14)
                assert regs[:2] == [1, rid]
                assert unpack_float32(regs[2:], order) == pytest.approx(commanded, rel=1e-7)
                # the same value the PLC programmer sees in the known table
                await asyncio.to_thread(client.write_float32, plc.result_base + 4, [123.456], order)
                assert plc.registers(plc.result_base + 4, 2) == KNOWN[order]
                await _answer(client, plc, rid, order, pose=(123.456, 0, 0, 0, 0, 0))
                answer = await plc.wait_answer(rid, timeout_s=2)
                assert answer.result.valid and answer.result.ready and not answer.result.fault
                assert answer.result.pose[0] == pytest.approx(123.456, rel=1e-7)
                assert answer.result.sigma == pytest.approx([0.01, 0.02, 0.03], rel=1e-6)
                assert answer.result.points == 20 and answer.atomic and answer.fresh
                assert plc.command_block()[0] == 0  # auto idle once answered
                report = plc.report()
                assert report["missed"] == [] and report["duplicated"] == [] and report["rewrites"] == 0

    arun(scenario())


def test_exception_reply_is_reported_and_keeps_the_link(arun):
    async def scenario():
        async with MockPlc() as plc:
            with ModbusClient("127.0.0.1", plc.port, timeout_s=0.5) as client:
                with pytest.raises(ModbusError) as err:
                    await asyncio.to_thread(client.read_holding, plc.registers_count - 2, 10)
                e = err.value
                assert e.exception_reply and "Illegal data address" in e.text
                assert e.request == f"read_holding(address={plc.registers_count - 2}, count=10)"
                assert e.request in str(e) and f"127.0.0.1:{plc.port}" in str(e)
                assert client.connected
                assert await asyncio.to_thread(client.read_holding, 0, 2) == [0, 0]

    arun(scenario())


def test_timeout_is_reported_within_the_timeout():
    silent = socket.create_server(("127.0.0.1", 0))
    try:
        client = ModbusClient("127.0.0.1", silent.getsockname()[1], timeout_s=0.3)
        client.connect()
        t0 = time.monotonic()
        with pytest.raises(ModbusError) as err:
            client.read_holding(0, 1)
        assert 0.25 < time.monotonic() - t0 < 1.5
        assert "timed out" in err.value.text and not err.value.exception_reply
        assert not client.connected  # a late answer must not be taken for the next one
        client.close()
    finally:
        silent.close()


def test_mock_plc_stopped_and_restarted_client_reports_and_reconnects(arun):
    async def scenario():
        plc = MockPlc(word_order="CDAB")
        await plc.start()
        client = ModbusClient("127.0.0.1", plc.port, timeout_s=0.5, backoff_min_s=0.2, backoff_max_s=0.4)
        try:
            client.connect()
            await asyncio.to_thread(client.write_holding, plc.result_base + 3, [7])
            await plc.stop()
            with pytest.raises(ModbusError) as err:  # the request on the dead link
                await asyncio.to_thread(client.read_holding, 0, 1)
            assert not err.value.exception_reply
            with pytest.raises(ModbusError, match="reconnect failed"):
                await asyncio.to_thread(client.read_holding, 0, 1)
            with pytest.raises(ModbusError, match="link down, next reconnect attempt in"):
                await asyncio.to_thread(client.read_holding, 0, 1)  # within the back-off: no traffic
            await plc.start()  # same port, same register image
            await asyncio.sleep(0.45)
            assert await asyncio.to_thread(client.read_holding, plc.result_base + 3, 1) == [7]
            stats = client.stats()
            assert stats["connects"] == 2 and stats["connect_failures"] == 1 and stats["errors"] == 3
        finally:
            client.close()
            await plc.stop()

    arun(scenario())


def _start_plc_process(port: int) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "photopose_mocks.plc", "--port", str(port), "--quiet"],
                            stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    assert "listening" in line, line
    return proc


def test_mock_plc_process_killed_and_restarted():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = _start_plc_process(port)
    client = ModbusClient("127.0.0.1", port, timeout_s=0.5, backoff_min_s=0.05, backoff_max_s=0.05)
    try:
        client.connect()
        client.write_holding(100, [1, 2])
        proc.send_signal(signal.SIGKILL)
        proc.wait(5)
        proc.stdout.close()
        with pytest.raises(ModbusError):
            client.read_holding(100, 2)
        proc = _start_plc_process(port)
        time.sleep(0.1)
        assert client.read_holding(100, 2) == [0, 0]  # a fresh PLC
        proc.send_signal(signal.SIGTERM)  # a clean stop prints the report and exits 0
        out, _ = proc.communicate(timeout=10)
        assert proc.returncode == 0 and '"report"' in out
    finally:
        client.close()
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def test_mock_plc_detects_duplicated_missed_unexpected_and_non_atomic_answers(arun):
    async def scenario():
        async with MockPlc() as plc:
            with ModbusClient("127.0.0.1", plc.port) as client:
                r1 = plc.request()
                await _answer(client, plc, r1, "ABCD")
                await _answer(client, plc, r1, "ABCD")  # same id again: a rewrite, not a new answer
                r2 = plc.request()  # never answered
                r3 = plc.request()
                _, data = _result_block("ABCD", r3)
                await asyncio.to_thread(client.write_holding, plc.result_base + 1, [r3])  # id without status
                await asyncio.to_thread(client.write_holding, plc.result_base, [0b11, 4242])  # never requested
                await _answer(client, plc, r1, "ABCD")  # r1 answered a second time
                await asyncio.sleep(0.05)
                rep = plc.report()
                assert rep["missed"] == [r2]
                assert rep["duplicated"] == [r1]
                assert rep["unexpected"] == [4242]
                assert rep["non_atomic"] == [r3]
                assert r3 in rep["stale"] and r1 not in rep["stale"]
                assert rep["rewrites"] == 1
                assert rep["answered"] == 4 and rep["requested"] == 3
                with pytest.raises(TimeoutError, match=f"no answer to request {r2}"):
                    await plc.wait_answer(r2, timeout_s=0.1)

    arun(scenario())


def test_mock_plc_records_heartbeat_gaps(arun):
    async def scenario():
        async with MockPlc() as plc:
            with ModbusClient("127.0.0.1", plc.port) as client:
                for beat in range(1, 5):
                    await asyncio.to_thread(client.write_holding, plc.result_base + 3, [beat])
                    await asyncio.sleep(0.05)
                gap = plc.report()["heartbeat_max_gap_s"]
                assert 0.04 < gap < 0.5

    arun(scenario())


def test_mock_plc_refuses_overlapping_blocks():
    with pytest.raises(ValueError, match="overlap"):
        MockPlc(command_base=0, result_base=10)
    assert MockPlc(command_base=100, result_base=0).registers_count == 114
    assert RESULT_WORDS == 37


def test_server_mode_serves_a_polling_plc(arun):
    """libmodbus server in a thread; a pymodbus client plays a PLC polling the PC."""
    from pymodbus.client import AsyncModbusTcpClient

    async def scenario():
        with ModbusServer(port=0, registers=300) as server:
            assert server.running and server.port > 0
            server.write_holding(100, pack_float32([123.456], "DCBA"))
            plc = AsyncModbusTcpClient("127.0.0.1", port=server.port, timeout=2)
            await plc.connect()
            try:
                rr = await plc.read_holding_registers(100, count=2, device_id=1)
                assert rr.registers == KNOWN["DCBA"]
                await plc.write_registers(0, [1, 77], device_id=1)
                assert server.read_holding(0, 2) == [1, 77]
                rr = await plc.read_holding_registers(299, count=2, device_id=1)
                assert rr.isError()  # beyond the served registers: an exception reply
            finally:
                plc.close()
            assert server.requests == 3
        assert not server.running

    arun(scenario())


def test_server_mode_reports_a_busy_port():
    with ModbusServer(port=0) as first:
        second = ModbusServer(port=first.port)
        with pytest.raises(ModbusError, match=f"listen on 127.0.0.1:{first.port}"):
            second.start()
        assert not second.running


def test_server_default_binds_loopback_only():
    server = ModbusServer(port=0)
    assert server.host == "127.0.0.1"
    with server:
        with ModbusClient("127.0.0.1", server.port) as client:
            client.write_holding(5, [65535, 0])
            assert client.read_holding(5, 2) == [65535, 0]


def test_server_mode_drops_a_client_that_stalls_mid_request():
    with ModbusServer(port=0) as server:
        with socket.create_connection(("127.0.0.1", server.port)) as stalled:
            stalled.sendall(b"\x00\x01\x00")  # three bytes of a request header, then nothing
            time.sleep(0.05)
            with ModbusClient("127.0.0.1", server.port, timeout_s=1.0) as client:
                t0 = time.monotonic()
                assert client.read_holding(0, 1) == [0]
                assert time.monotonic() - t0 < 0.5  # held up by at most the 0.2 s byte timeout
            stalled.settimeout(1.0)
            assert stalled.recv(10) == b""  # the server closed the stalled connection
