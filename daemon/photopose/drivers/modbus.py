"""PLC link over Modbus TCP (libmodbus, bound in photopose._core).

`ModbusClient` reads and writes blocks of holding registers and reports every failed request
as a `ModbusError` naming the request; after a transport fault it reconnects on the next
request, with exponential back-off between attempts. `ModbusServer` serves holding registers
for cells where the PLC polls the PC. Values travel as raw 16-bit registers: float32 and
scaled int32 are packed here, in the four word orders of docs/modbus.md, never with
libmodbus 3.1.6's modbus_set_float_* helpers (their names are paired with the wrong orders).
"""

from __future__ import annotations

import logging
import math
import struct
import threading
import time
from typing import Iterable, Sequence

from photopose import _core

log = logging.getLogger(__name__)
WORD_ORDERS = ("ABCD", "CDAB", "BADC", "DCBA")
MAX_READ = _core.MODBUS_MAX_READ
MAX_WRITE = _core.MODBUS_MAX_WRITE

# Byte positions of the big-endian value ABCD (A most significant) in the two registers,
# high byte first: "CDAB" sends the low word first, "BADC" swaps the bytes in each word.
_BYTE_PERMUTATION = {"ABCD": (0, 1, 2, 3), "CDAB": (2, 3, 0, 1), "BADC": (1, 0, 3, 2), "DCBA": (3, 2, 1, 0)}


class ModbusError(Exception):
    """A Modbus request failed. `request` names it (function, address, count), `errno` is
    libmodbus's code, `text` its message, `exception_reply` is True when the PLC answered with
    a Modbus exception (illegal address, ...) rather than the link failing."""

    def __init__(self, message: str, *, request: str = "", errno: int | None = None, text: str = "", exception_reply: bool = False):
        super().__init__(message)
        self.request = request
        self.errno = errno
        self.text = text
        self.exception_reply = exception_reply


def _check_order(order: str) -> tuple[int, int, int, int]:
    try:
        return _BYTE_PERMUTATION[order]
    except KeyError:
        raise ValueError(f"word order {order!r} is not one of {', '.join(WORD_ORDERS)}") from None


def _to_registers(raw: bytes, order: str) -> list[int]:
    perm = _check_order(order)
    regs: list[int] = []
    for i in range(0, len(raw), 4):
        b = [raw[i + p] for p in perm]
        regs += [(b[0] << 8) | b[1], (b[2] << 8) | b[3]]
    return regs


def _from_registers(regs: Sequence[int], order: str) -> bytes:
    perm = _check_order(order)
    if len(regs) % 2:
        raise ValueError(f"{len(regs)} registers do not hold whole 32-bit values")
    raw = bytearray()
    for i in range(0, len(regs), 2):
        wire = _check_registers(regs[i : i + 2])
        b = [wire[0] >> 8, wire[0] & 0xFF, wire[1] >> 8, wire[1] & 0xFF]
        value = [0] * 4
        for k, p in enumerate(perm):
            value[p] = b[k]
        raw += bytes(value)
    return bytes(raw)


def _check_registers(values: Iterable[int]) -> list[int]:
    out = []
    for v in values:
        if isinstance(v, float) or int(v) != v or not 0 <= int(v) <= 0xFFFF:
            raise ValueError(f"register value {v!r} is not an integer in 0..65535")
        out.append(int(v))
    return out


def _check_block(addr: int, count: int, max_count: int) -> None:
    # Checked before any traffic, so a caller's mistake never costs a reconnect.
    if not 1 <= count <= max_count:
        raise ValueError(f"register count {count} is outside 1..{max_count}")
    if not 0 <= addr <= 65536 - count:
        raise ValueError(f"registers {addr}..{addr + count - 1} are outside 0..65535")


def pack_float32(values: Iterable[float], order: str = "ABCD") -> list[int]:
    """IEEE-754 float32 values to registers, two per value, in the given word order.
    A finite value beyond float32's range is an error, not silently infinity."""
    values = [float(v) for v in values]
    for v in values:
        if math.isfinite(v) and abs(v) > 3.4028234663852886e38:
            raise ValueError(f"{v!r} does not fit in a float32")
    return _to_registers(struct.pack(f">{len(values)}f", *values), order)


def unpack_float32(regs: Sequence[int], order: str = "ABCD") -> list[float]:
    raw = _from_registers(regs, order)
    return list(struct.unpack(f">{len(raw) // 4}f", raw))


def pack_int32(values: Iterable[float], order: str = "ABCD", scale: float = 1.0) -> list[int]:
    """Scaled int32: round(value × scale), two's complement, two registers per value.
    Example: scale 1000 sends mm as µm. A value out of int32 range is an error."""
    ints = []
    for v in values:
        if not math.isfinite(v):
            raise ValueError(f"{v!r} cannot be sent as a scaled int32")
        n = round(float(v) * scale)
        if not -(2**31) <= n < 2**31:
            raise ValueError(f"{v!r} × {scale} = {n} does not fit in an int32")
        ints.append(n)
    return _to_registers(struct.pack(f">{len(ints)}i", *ints), order)


def unpack_int32(regs: Sequence[int], order: str = "ABCD", scale: float = 1.0) -> list[float]:
    raw = _from_registers(regs, order)
    return [n / scale for n in struct.unpack(f">{len(raw) // 4}i", raw)]


def _error(exc: OSError, request: str) -> ModbusError:
    """ModbusLinkError(errno, message naming the request) -> ModbusError."""
    errno, message = exc.args
    return ModbusError(message, request=request, errno=errno, text=_core.modbus_error_text(errno),
                       exception_reply=_core.modbus_is_exception_reply(errno))


class ModbusClient:
    """Modbus TCP client. A request on a lost link first reconnects; while the PLC stays
    away, reconnect attempts are spaced from `backoff_min_s` doubling up to `backoff_max_s`,
    and requests in between fail at once with a ModbusError saying when the next attempt is.
    Safe to call from several threads (requests are serialised); blocking calls release the GIL."""

    def __init__(self, host: str, port: int = 502, unit: int = 1, timeout_s: float = 1.0, *, backoff_min_s: float = 0.1, backoff_max_s: float = 5.0):
        if not 0 < backoff_min_s <= backoff_max_s:
            raise ValueError(f"back-off {backoff_min_s}..{backoff_max_s} s must satisfy 0 < min <= max")
        self._link = _core.ModbusLink(host, port, unit, timeout_s)
        self.host, self.port, self.unit, self.timeout_s = host, port, unit, timeout_s
        self.backoff_min_s, self.backoff_max_s = backoff_min_s, backoff_max_s
        self._backoff_s = backoff_min_s
        self._next_attempt = 0.0
        self._lock = threading.Lock()
        self._stats = {"requests": 0, "errors": 0, "connects": 0, "connect_failures": 0}
        self.last_error: ModbusError | None = None

    def __enter__(self) -> "ModbusClient":
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def connected(self) -> bool:
        return self._link.connected

    def connect(self) -> None:
        """Connects now (ignoring the back-off); raises ModbusError when the PLC is unreachable."""
        with self._lock:
            self._connect("connect")

    def close(self) -> None:
        with self._lock:
            self._link.close()

    def stats(self) -> dict:
        # Without the request lock: a status page must not wait for a request that times out.
        return dict(self._stats, connected=self._link.connected, backoff_s=self._backoff_s)

    def _connect(self, request: str) -> None:
        try:
            self._link.connect()
        except _core.ModbusLinkError as exc:
            self._stats["connect_failures"] += 1
            self._next_attempt = time.monotonic() + self._backoff_s
            self._backoff_s = min(2 * self._backoff_s, self.backoff_max_s)
            error = _error(exc, request)
            if request != "connect":
                error = ModbusError(f"{request}: reconnect failed: {error}", request=request, errno=error.errno, text=error.text)
            raise self._record(error) from None
        if self._stats["connects"] or self._stats["connect_failures"]:
            log.info("PLC at %s:%d: connected again", self.host, self.port)
        self._stats["connects"] += 1
        self._backoff_s = self.backoff_min_s

    def _record(self, error: ModbusError) -> ModbusError:
        self._stats["errors"] += 1
        self.last_error = error
        return error

    def _request(self, name: str, call, *args):
        with self._lock:
            self._stats["requests"] += 1
            if not self._link.connected:
                wait = self._next_attempt - time.monotonic()
                if wait > 0:
                    raise self._record(ModbusError(f"{name} at {self.host}:{self.port}: link down, next reconnect attempt in {wait:.2f} s",
                                                   request=name, text="link down"))
                self._connect(name)
            try:
                return call(*args)
            except _core.ModbusLinkError as exc:
                error = _error(exc, name)
                if not error.exception_reply:
                    # A transport fault closed the link: the next request reconnects at once.
                    log.warning("PLC link lost: %s", error)
                    self._next_attempt = time.monotonic()
                raise self._record(error) from None

    def read_holding(self, addr: int, count: int) -> list[int]:
        _check_block(addr, count, MAX_READ)
        return self._request(f"read_holding(address={addr}, count={count})", self._link.read_holding, addr, count)

    def write_holding(self, addr: int, values: Sequence[int]) -> None:
        values = _check_registers(values)
        _check_block(addr, len(values), MAX_WRITE)
        self._request(f"write_holding(address={addr}, count={len(values)})", self._link.write_holding, addr, values)

    def read_float32(self, addr: int, count: int, order: str = "ABCD") -> list[float]:
        _check_order(order)
        return unpack_float32(self.read_holding(addr, 2 * count), order)

    def write_float32(self, addr: int, values: Iterable[float], order: str = "ABCD") -> None:
        self.write_holding(addr, pack_float32(values, order))


class ModbusServer:
    """Modbus TCP server (libmodbus, in a background thread) holding `registers` holding
    registers, bound to 127.0.0.1 by default; port 0 picks a free port (see `.port`).
    The owner reads and writes the same register image; a block write is atomic for clients."""

    def __init__(self, host: str = "127.0.0.1", port: int = 502, registers: int = 1000, max_clients: int = 4):
        self._core = _core.ModbusServerCore(host, port, registers, max_clients)
        self.host = host

    def __enter__(self) -> "ModbusServer":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def start(self) -> None:
        try:
            self._core.start()
        except _core.ModbusLinkError as exc:
            raise _error(exc, "listen") from None

    def stop(self) -> None:
        self._core.stop()

    @property
    def running(self) -> bool:
        return self._core.running

    @property
    def port(self) -> int:
        return self._core.port

    @property
    def requests(self) -> int:
        return self._core.requests

    @property
    def clients(self) -> int:
        return self._core.clients

    def read_holding(self, addr: int, count: int) -> list[int]:
        return self._core.read(addr, count)

    def write_holding(self, addr: int, values: Sequence[int]) -> None:
        self._core.write(addr, _check_registers(values))
