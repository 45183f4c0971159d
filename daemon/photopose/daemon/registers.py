"""The PLC register map of issue 7 (docs/plc-interface.md is the PLC programmer's reference).

A pure codec between Modbus holding-register values (uint16) and the daemon's messages;
float32 values take two registers each in the configured word order.

    command block (PLC writes), from command_base:
      +0 command  +1 request id  +2..+13 commanded end pose x, y, z, ω, φ, κ (float32)
    result block (daemon writes), from result_base:
      +0 status bits  +1 acknowledged id  +2 error code  +3 heartbeat       (the header)
      +4..+15 measured end pose  +16..+27 correction  +28..+29 image RMS px
      +30 points used  +31..+36 σ of x, y, z                                  (the values)
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from photopose.drivers.modbus import pack_float32, unpack_float32

COMMAND_LEN = 14
RESULT_LEN = 37
HEADER_LEN = 4
STATUS_LEN = 3  # status, acknowledged id, error: one write; the heartbeat (+3) is written alone
VALUES_OFFSET = 4
VALUES_LEN = RESULT_LEN - VALUES_OFFSET
WORD_ORDERS = ("ABCD", "CDAB", "BADC", "DCBA")


class Command(enum.IntEnum):
    IDLE = 0
    MEASURE = 1
    RESET = 2


class Status(enum.IntFlag):
    READY = 1 << 0
    RESULT_VALID = 1 << 1
    BUSY = 1 << 2
    FAULT = 1 << 3
    OUT_OF_TOLERANCE = 1 << 4


class ErrorCode(enum.IntEnum):
    NONE = 0
    TOO_FEW_TARGETS = 1
    QUALITY_GATE = 2
    CAMERA = 3
    TIMEOUT = 4
    CONFIGURATION = 5
    UNKNOWN_COMMAND = 6
    INTERNAL = 7
    TRACKER = 8


@dataclass(frozen=True)
class Request:
    """The command block as the PLC wrote it."""

    command: int
    request_id: int
    commanded: np.ndarray  # x, y, z mm, ω, φ, κ deg of the commanded W_from_M


@dataclass(frozen=True)
class Header:
    status: Status
    ack_id: int
    error: ErrorCode
    heartbeat: int


@dataclass(frozen=True)
class Values:
    """The values part of the result block. NaN where there is no valid number, so a PLC
    that ignores the status bits still cannot use a stale pose."""

    pose: np.ndarray = field(default_factory=lambda: np.full(6, np.nan))
    correction: np.ndarray = field(default_factory=lambda: np.full(6, np.nan))
    rms_px: float = math.nan
    n_points: int = 0
    sigma_xyz_mm: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))


@dataclass(frozen=True)
class RegisterMap:
    command_base: int = 0
    result_base: int = 100
    word_order: str = "ABCD"

    def __post_init__(self):
        if self.word_order not in WORD_ORDERS:
            raise ValueError(f"word order must be one of {', '.join(WORD_ORDERS)}, got {self.word_order!r}")
        for name, base, n in (("command_base", self.command_base, COMMAND_LEN), ("result_base", self.result_base, RESULT_LEN)):
            if not 0 <= base <= 65536 - n:
                raise ValueError(f"{name} must be 0..{65536 - n}, got {base}")
        if self.command_base < self.result_base + RESULT_LEN and self.result_base < self.command_base + COMMAND_LEN:
            raise ValueError(f"command block {self.command_base}..{self.command_base + COMMAND_LEN - 1} overlaps "
                             f"result block {self.result_base}..{self.result_base + RESULT_LEN - 1}")

    @classmethod
    def from_plc(cls, plc: dict) -> "RegisterMap":
        """The map of a config's `[plc]` section."""
        return cls(plc["command_base"], plc["result_base"], plc["word_order"])

    @property
    def header_addr(self) -> int:
        return self.result_base

    @property
    def values_addr(self) -> int:
        return self.result_base + VALUES_OFFSET

    # daemon side
    def decode_request(self, regs: list[int]) -> Request:
        if len(regs) != COMMAND_LEN:
            raise ValueError(f"command block is {COMMAND_LEN} registers, got {len(regs)}")
        return Request(regs[0], regs[1], np.array(unpack_float32(regs[2:14], self.word_order), dtype=float))

    def encode_header(self, header: Header) -> list[int]:
        return [int(header.status) & 0xFFFF, header.ack_id & 0xFFFF, int(header.error), header.heartbeat & 0xFFFF]

    def encode_values(self, values: Values) -> list[int]:
        floats = list(values.pose) + list(values.correction) + [values.rms_px]
        regs = list(pack_float32([float(v) for v in floats], self.word_order))
        regs.append(max(0, min(int(values.n_points), 0xFFFF)))
        regs += list(pack_float32([float(v) for v in values.sigma_xyz_mm], self.word_order))
        assert len(regs) == VALUES_LEN
        return regs

    # PLC side (mocks, tests, the demo)
    def encode_request(self, command: int, request_id: int, commanded=(0.0,) * 6) -> list[int]:
        return [int(command), request_id & 0xFFFF] + list(pack_float32([float(v) for v in commanded], self.word_order))

    def decode_header(self, regs: list[int]) -> Header:
        return Header(Status(regs[0] & 0x1F), regs[1], ErrorCode(regs[2]) if regs[2] in ErrorCode._value2member_map_ else regs[2], regs[3])

    def decode_values(self, regs: list[int]) -> Values:
        f = list(unpack_float32(regs[0:26], self.word_order))
        sigma = list(unpack_float32(regs[27:33], self.word_order))
        return Values(np.array(f[0:6]), np.array(f[6:12]), f[12], regs[26], np.array(sigma))
