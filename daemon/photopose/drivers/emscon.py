"""Codec for a subset of Leica emScon TPI (binary, little-endian, structures packed to 4 bytes).

Written from the public API header ES_C_API_Def.h (TPI/SDK 3.6) and NOT verified on a real
tracker: the layouts below follow that header's structs; the order in which a server sends a
command's answer and its result packet is not stated there, so the driver accepts either.

Every packet starts with PacketHeaderT {int32 lPacketSize (whole packet, bytes); int32 type
(ES_DataType)}. Subset:

    client -> server  BasicCommandCT {header; int32 command}            12 bytes
                      SetUnitsCT     {BasicCommandCT; 5 x int32 units}   32 bytes
    server -> client  BasicCommandRT {header; command; status}           16 bytes
                      ErrorResponseT {header; command; status}           16 bytes
                      SystemStatusChangeT {header; int32 change}         12 bytes
                      SingleMeasResultT {ReturnDataT {header; status};
                          measMode; bIsTryMode; 17 doubles}              156 bytes
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import struct
import time
from dataclasses import dataclass, replace

from photopose.drivers.tracker import (
    NEED_MORE,
    Malformed,
    TrackerError,
    TrackerEvent,
    TrackerPoint,
    _check_name,
    _LinkedSource,
    _put_latest,
    cancel_task,
)

# ES_DataType
DT_COMMAND, DT_ERROR, DT_SINGLE_MEAS_RESULT, DT_SYSTEM_STATUS_CHANGE = 0, 1, 2, 8
# ES_Command
C_SET_UNITS, C_INITIALIZE, C_START_MEASUREMENT, C_GET_SYSTEM_STATUS = 5, 7, 49, 1
COMMAND_NAMES = {C_SET_UNITS: "SetUnits", C_INITIALIZE: "Initialize", C_START_MEASUREMENT: "StartMeasurement", C_GET_SYSTEM_STATUS: "GetSystemStatus"}
# ES_ResultStatus (a few; others are reported by number)
RS_ALL_OK = 0
RESULT_STATUS = {0: "AllOK", 1: "ServerBusy", 2: "NotImplemented", 3: "WrongParameter", 38: "NoTrackerConnected",
                 39: "TrackerNotInitialized", 10004: "MeasurementStatusNotReady", 10014: "SystemNotReadyForMeasurement"}
# ES_SystemStatusChange: measurement status changes, sent when the beam is lost / back
SSC_MEAS_NOT_READY, SSC_MEAS_BUSY, SSC_MEAS_READY = 25, 26, 27
# ES_LengthUnit, ES_AngleUnit, ES_TemperatureUnit, ES_PressureUnit, ES_HumidityUnit
LU_MILLIMETER, AU_DEGREE, TU_CELSIUS, PU_MBAR, HU_RH = 1, 1, 0, 0, 0

HEADER = struct.Struct("<ii")
BASIC_COMMAND = struct.Struct("<iii")
SET_UNITS = struct.Struct("<iii5i")
COMMAND_REPLY = struct.Struct("<iiii")  # BasicCommandRT and ErrorResponseT
STATUS_CHANGE = struct.Struct("<iii")
SINGLE_MEAS = struct.Struct("<iiiii17d")  # doubles at offset 20: 4-byte packing, no padding
MAX_PACKET = 64 * 1024  # larger sizes mean a lost frame boundary, not a real packet
assert (BASIC_COMMAND.size, SET_UNITS.size, COMMAND_REPLY.size, SINGLE_MEAS.size) == (12, 32, 16, 156)


@dataclass(frozen=True)
class CommandPacket:  # client -> server (decoded by the mock)
    command: int
    units: tuple[int, ...] = ()


@dataclass(frozen=True)
class CommandReply:
    command: int
    status: int


@dataclass(frozen=True)
class ErrorResponse:
    command: int
    status: int


@dataclass(frozen=True)
class StatusChange:
    change: int


@dataclass(frozen=True)
class SingleMeasResult:
    status: int
    meas_mode: int
    try_mode: bool
    x: float
    y: float
    z: float
    std: tuple[float, float, float]
    std_total: float
    temperature: float
    pressure: float
    humidity: float


@dataclass(frozen=True)
class UnknownPacket:
    """A well-framed packet of a type outside the subset (skipped, counted)."""

    type: int
    size: int


def status_text(status: int) -> str:
    return f"{RESULT_STATUS.get(status, 'status')} ({status})"


def encode_command(command: int) -> bytes:
    return BASIC_COMMAND.pack(BASIC_COMMAND.size, DT_COMMAND, command)


def encode_initialize() -> bytes:
    return encode_command(C_INITIALIZE)


def encode_start_measurement() -> bytes:
    return encode_command(C_START_MEASUREMENT)


def encode_set_units(length=LU_MILLIMETER, angle=AU_DEGREE, temperature=TU_CELSIUS, pressure=PU_MBAR, humidity=HU_RH) -> bytes:
    return SET_UNITS.pack(SET_UNITS.size, DT_COMMAND, C_SET_UNITS, length, angle, temperature, pressure, humidity)


def encode_command_reply(command: int, status: int = RS_ALL_OK) -> bytes:
    return COMMAND_REPLY.pack(COMMAND_REPLY.size, DT_COMMAND, command, status)


def encode_error(command: int, status: int) -> bytes:
    return COMMAND_REPLY.pack(COMMAND_REPLY.size, DT_ERROR, command, status)


def encode_status_change(change: int) -> bytes:
    return STATUS_CHANGE.pack(STATUS_CHANGE.size, DT_SYSTEM_STATUS_CHANGE, change)


def encode_single_result(r: SingleMeasResult) -> bytes:
    return SINGLE_MEAS.pack(SINGLE_MEAS.size, DT_SINGLE_MEAS_RESULT, r.status, r.meas_mode, int(r.try_mode),
                            r.x, r.y, r.z, *r.std, r.std_total, 0.0, 0.0, 0.0, *r.std, r.std_total,
                            r.temperature, r.pressure, r.humidity)


def decode(buf: bytes | bytearray, *, from_client: bool = False):
    """(message | NEED_MORE | Malformed, bytes consumed). A Malformed whose reason starts with
    "fatal:" means the frame boundary is lost: the caller must drop the connection."""
    if len(buf) < HEADER.size:
        return NEED_MORE, 0
    size, dtype = HEADER.unpack_from(buf)
    if size < HEADER.size or size > MAX_PACKET:
        return Malformed(f"fatal: packet size {size} outside {HEADER.size}..{MAX_PACKET} bytes", bytes(buf[:16])), len(buf)
    if len(buf) < size:
        return NEED_MORE, 0
    packet = bytes(buf[:size])
    expected = _expected_size(dtype, packet, from_client)
    if expected is None:
        return UnknownPacket(dtype, size), size
    if size != expected:
        return Malformed(f"type {dtype} packet of {size} bytes, expected {expected}", packet[:16]), size
    return _unpack(dtype, packet, from_client), size


def _expected_size(dtype: int, packet: bytes, from_client: bool) -> int | None:
    if from_client:
        if dtype != DT_COMMAND or len(packet) < BASIC_COMMAND.size:
            return None
        command = BASIC_COMMAND.unpack_from(packet)[2]
        return SET_UNITS.size if command == C_SET_UNITS else BASIC_COMMAND.size
    return {DT_COMMAND: COMMAND_REPLY.size, DT_ERROR: COMMAND_REPLY.size, DT_SYSTEM_STATUS_CHANGE: STATUS_CHANGE.size,
            DT_SINGLE_MEAS_RESULT: SINGLE_MEAS.size}.get(dtype)


def _unpack(dtype: int, packet: bytes, from_client: bool):
    if from_client:
        fields = (SET_UNITS if len(packet) == SET_UNITS.size else BASIC_COMMAND).unpack(packet)
        return CommandPacket(fields[2], tuple(fields[3:]))
    if dtype in (DT_COMMAND, DT_ERROR):
        _, _, command, status = COMMAND_REPLY.unpack(packet)
        return (CommandReply if dtype == DT_COMMAND else ErrorResponse)(command, status)
    if dtype == DT_SYSTEM_STATUS_CHANGE:
        return StatusChange(STATUS_CHANGE.unpack(packet)[2])
    f = SINGLE_MEAS.unpack(packet)
    status, mode, try_mode, d = f[2], f[3], f[4], f[5:]
    if not all(math.isfinite(v) for v in d[:7]):
        return Malformed("single measurement result with non-finite coordinates or σ", packet[:16])
    return SingleMeasResult(status, mode, bool(try_mode), d[0], d[1], d[2], (d[3], d[4], d[5]), d[6], d[14], d[15], d[16])


class PacketDecoder:
    """Stream framing: feed bytes, take packets out (same results as `decode`)."""

    def __init__(self, *, from_client: bool = False):
        self._buf = bytearray()
        self.from_client = from_client

    def feed(self, data: bytes) -> None:
        self._buf += data

    def next(self):
        msg, used = decode(self._buf, from_client=self.from_client)
        del self._buf[:used]
        return msg



# --- the emScon backend (transport: TcpTransport) ----------------------------------------

_NO_TARGET = {10004, 10014}  # MeasurementStatusNotReady, SystemNotReadyForMeasurement


class EmsconTrackerSource(_LinkedSource):
    """emScon TPI subset: units set to mm/degrees on every connection, Initialize on request
    (`initialize=True` at open, or `await initialize()`: it moves the tracker and takes long),
    single measurements with StartMeasurement. Streaming repeats single measurements at the
    asked rate (continuous modes are outside the subset). Measurement-status changes
    (not ready / ready) are reported as beam_broken / target_reacquired events."""

    def __init__(self, transport, *, initialize: bool = False, initialize_timeout_s: float = 180.0, **kw):
        super().__init__(transport, **kw)
        self.initialize_on_open, self.initialize_timeout_s = initialize, initialize_timeout_s
        self._decoder = PacketDecoder()
        self._count = 0
        self._ready = True
        self._opened = False
        self._stream_task: asyncio.Task | None = None
        self._stats["ignored"] = 0

    def _reset_decoder(self) -> None:
        self._decoder = PacketDecoder()

    def _decoder_feed(self, data: bytes) -> None:
        self._decoder.feed(data)

    def _decoder_next(self):
        while True:
            msg = self._decoder.next()
            if isinstance(msg, StatusChange):
                kind = {SSC_MEAS_NOT_READY: "beam_broken", SSC_MEAS_READY: "target_reacquired"}.get(msg.change)
                if kind is not None:
                    self._count += 1
                    return TrackerEvent(kind, self._count, detail=f"system status change {msg.change}")
            elif not isinstance(msg, UnknownPacket):
                return msg
            self._stats["ignored"] += 1

    def _classify(self, msg) -> str:
        return "event" if isinstance(msg, TrackerEvent) else "reply"

    async def open(self) -> None:
        await super().open()
        try:
            await self._command(C_SET_UNITS, encode_set_units(), 5.0)
            if self.initialize_on_open:
                await self.initialize()
        except BaseException:
            await self.close()
            raise
        self._opened = True

    async def close(self) -> None:
        await self._stop_stream()
        await super().close()

    async def initialize(self) -> None:
        await self._command(C_INITIALIZE, encode_initialize(), self.initialize_timeout_s)

    async def _on_connected(self) -> None:
        if self._opened:  # a reconnection: the server may have restarted with other units
            await self._link.write(encode_set_units())

    def _refusal(self, what: str, status: int) -> TrackerError:
        return TrackerError(f"tracker at {self.transport.describe()}: {what} refused: {status_text(status)}",
                            reason="no_target" if status in _NO_TARGET else "refused", code=status)

    async def _command(self, command: int, packet: bytes, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        name = COMMAND_NAMES.get(command, str(command))
        async with self._exchange(packet) as replies:
            while True:
                msg = await self._reply(replies, deadline, name)
                if isinstance(msg, (CommandReply, ErrorResponse)) and msg.command == command:
                    if isinstance(msg, ErrorResponse) or msg.status != RS_ALL_OK:
                        raise self._refusal(name, msg.status)
                    return
                self._stats["ignored"] += 1

    async def measure(self, name: str = "P", timeout_s: float = 5.0) -> TrackerPoint:
        _check_name(name)
        deadline = time.monotonic() + timeout_s
        acked, result = False, None
        async with self._exchange(encode_start_measurement()) as replies:
            while not (acked and result):
                msg = await self._reply(replies, deadline, "StartMeasurement")
                if isinstance(msg, (CommandReply, ErrorResponse)) and msg.command == C_START_MEASUREMENT:
                    if isinstance(msg, ErrorResponse) or msg.status != RS_ALL_OK:
                        raise self._refusal("StartMeasurement", msg.status)
                    acked = True
                elif isinstance(msg, SingleMeasResult):
                    if msg.status != RS_ALL_OK:
                        raise self._refusal("StartMeasurement", msg.status)
                    result = msg
                else:
                    self._stats["ignored"] += 1
        self._count += 1
        return TrackerPoint(name, result.x, result.y, result.z, result.std, "warn" if result.try_mode else "ok",
                            self._count, time.monotonic_ns())

    async def _start_stream(self, name: str, rate_hz: float) -> None:
        self._streaming = (name, rate_hz)
        self._stream_task = asyncio.create_task(self._repeat(name, 1.0 / rate_hz), name="emscon stream")

    async def _stop_stream(self) -> None:
        self._streaming = None
        task, self._stream_task = self._stream_task, None
        await cancel_task(task)

    async def _repeat(self, name: str, period_s: float) -> None:
        next_t = time.monotonic()
        while True:
            next_t += period_s
            try:
                p = await self.measure(name, timeout_s=max(1.0, 5 * period_s))
                for q in self._streams:
                    if _put_latest(q, replace(p, streamed=True)):
                        self._stats["dropped_points"] += 1
            except TrackerError as exc:
                if exc.reason == "link":
                    with contextlib.suppress(asyncio.TimeoutError):
                        await self.wait_connected(1.0)
            await asyncio.sleep(max(0.0, next_t - time.monotonic()))
            next_t = max(next_t, time.monotonic() - period_s)
