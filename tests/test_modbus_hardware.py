"""Opt-in, read-only test against a real PLC: PHOTOPOSE_HARDWARE=1 and
PHOTOPOSE_PLC=HOST:PORT[:UNIT]. Reads the 14-register command block at
PHOTOPOSE_PLC_COMMAND_BASE (default 0); writes nothing."""

from __future__ import annotations

import os

import pytest

from photopose.drivers.modbus import ModbusClient

SPEC = os.environ.get("PHOTOPOSE_PLC", "")
pytestmark = [pytest.mark.hardware,
              pytest.mark.skipif(os.environ.get("PHOTOPOSE_HARDWARE") != "1" or not SPEC,
                                 reason="needs PHOTOPOSE_HARDWARE=1 and PHOTOPOSE_PLC")]


def test_read_the_command_block_of_the_real_plc():
    host, port, *unit = SPEC.split(":")
    base = int(os.environ.get("PHOTOPOSE_PLC_COMMAND_BASE", "0"))
    with ModbusClient(host, int(port), unit=int(unit[0]) if unit else 1, timeout_s=2.0) as plc:
        regs = plc.read_holding(base, 14)
    assert len(regs) == 14 and regs[0] in (0, 1, 2)
