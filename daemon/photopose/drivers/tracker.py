"""Laser tracker driver: a `TrackerSource` delivering timestamped points and events.

Two backends, each a pure codec (bytes <-> messages, no I/O) plus a transport:

- `AsciiTrackerSource`: the line protocol of docs/tracker-protocol.md, spoken by a bridge
  beside the tracker's own software, over TCP or a serial port (`TcpTransport`,
  `SerialTransport`).
- `EmsconTrackerSource`: a subset of Leica emScon TPI over TCP (photopose.drivers.emscon),
  written from the public API header and NOT yet verified on a real tracker.

Both reconnect with back-off after a lost link (and say so with "link_lost"/"link_restored"
events), count malformed input and lost lines, and never hand on a point they could not
decode whole. Coordinates are mm in the tracker's frame W; timestamps are the host's
`time.monotonic_ns()` when the point's last byte arrived.

Timeouts use `asyncio.timeout()`, never `asyncio.wait_for`: on Python 3.11 wait_for drops a
cancellation that arrives as its awaitable completes, and a cancelled loop then runs on.

    async with open_tracker("ascii", host="127.0.0.1", port=7000) as tracker:
        p = await tracker.measure("CP1")
        async with tracker.stream("SMR", rate_hz=20) as points:
            async for p in points: ...
        ev = await tracker.next_event(timeout_s=1.0)
"""

from __future__ import annotations

import abc
import asyncio
import contextlib
import dataclasses
import logging
import math
import re
import time
from dataclasses import dataclass
from typing import Sequence

log = logging.getLogger(__name__)

# --- messages -----------------------------------------------------------------------------


@dataclass(frozen=True)
class TrackerPoint:
    """One measured point: x, y, z (mm, tracker frame W), 1-σ per coordinate (mm)."""

    name: str
    x: float
    y: float
    z: float
    sigma: tuple[float, float, float]
    status: str  # "ok" or "warn" (a measurement the tracker flagged, e.g. a speed warning)
    seq: int  # the device's sequence number (ASCII) or the driver's count (emScon)
    timestamp_ns: int = 0  # host time.monotonic_ns() at receipt
    device_time_s: float | None = None  # the bridge's own time stamp, when it sends one
    streamed: bool = False  # from a stream (ST line) rather than a single measurement

    @property
    def xyz(self) -> tuple[float, float, float]:
        return (self.x, self.y, self.z)


EVENT_KINDS = ("beam_broken", "target_reacquired", "link_lost", "link_restored")


@dataclass(frozen=True)
class TrackerEvent:
    kind: str  # one of EVENT_KINDS
    seq: int = 0
    timestamp_ns: int = 0
    device_time_s: float | None = None
    detail: str = ""


class TrackerError(Exception):
    """A measurement was refused (no target, not ready, …) or the link failed. `code` is the
    protocol's error code when the tracker sent one, `reason` a short machine-readable word."""

    def __init__(self, message: str, *, reason: str = "error", code: int | None = None):
        super().__init__(message)
        self.reason = reason
        self.code = code


# --- ASCII line codec (docs/tracker-protocol.md) ----------------------------------------

MAX_LINE = 200  # bytes, terminator included
NAME_RE = re.compile(r"[A-Za-z0-9_.:\-]{1,32}\Z")
ERROR_CODES = {1: "unknown_command", 2: "bad_arguments", 3: "no_target", 4: "busy", 5: "bad_line", 6: "not_ready"}


@dataclass(frozen=True)
class NeedMore:
    """The buffer holds no complete message yet."""


NEED_MORE = NeedMore()


@dataclass(frozen=True)
class Malformed:
    """Input that could not be decoded; it has been consumed and skipped."""

    reason: str
    data: bytes = b""


@dataclass(frozen=True)
class Reply:
    """A reply to a command that carries no point: PONG, OK,<what>."""

    kind: str
    fields: tuple[str, ...] = ()


@dataclass(frozen=True)
class ErrorReply:
    code: int
    text: str


def checksum(body: bytes) -> int:
    value = 0
    for b in body:
        value ^= b
    return value


def encode_line(fields: Sequence[object]) -> bytes:
    """`BODY*CS\\n`: fields joined by commas, CS = XOR of the body's bytes in two hex digits."""
    body = ",".join(str(f) for f in fields).encode("ascii")
    if b"*" in body or b"\n" in body or len(body) + 4 > MAX_LINE:
        raise ValueError(f"cannot frame {body[:40]!r}…: '*' or newline inside, or longer than {MAX_LINE - 4} bytes")
    return body + b"*%02X\n" % checksum(body)


def format_point(kind: str, p: TrackerPoint) -> list[object]:
    """The fields of a PT (single) or ST (streamed) line."""
    t = p.device_time_s if p.device_time_s is not None else 0.0
    return [kind, p.seq, p.name, f"{t:.6f}", f"{p.x:.4f}", f"{p.y:.4f}", f"{p.z:.4f}",
            *(f"{s:.4f}" for s in p.sigma), p.status.upper()]


class LineDecoder:
    """Framing of the ASCII protocol: feed bytes, take checked field lists out.

    `next()` returns a tuple of fields, NEED_MORE, or Malformed (bad checksum, non-ASCII,
    oversized — an oversized line is skipped up to its newline, reported once)."""

    def __init__(self, max_line: int = MAX_LINE):
        self.max_line = max_line
        self._buf = bytearray()
        self._skipping = False

    def feed(self, data: bytes) -> None:
        self._buf += data

    @property
    def pending(self) -> int:
        return len(self._buf)

    def next(self) -> tuple[str, ...] | NeedMore | Malformed:
        end = self._buf.find(b"\n")
        if self._skipping:
            if end < 0:
                self._buf.clear()
                return NEED_MORE
            del self._buf[: end + 1]
            self._skipping = False
            end = self._buf.find(b"\n")
        if end < 0:
            if len(self._buf) >= self.max_line:
                head = bytes(self._buf[:40])
                self._buf.clear()
                self._skipping = True
                return Malformed(f"oversized line (no newline within {self.max_line} bytes)", head)
            return NEED_MORE
        line = bytes(self._buf[:end])
        del self._buf[: end + 1]
        if end + 1 > self.max_line:
            return Malformed(f"oversized line ({end + 1} bytes > {self.max_line})", line[:40])
        return decode_frame(line)


def decode_frame(line: bytes) -> tuple[str, ...] | Malformed:
    """One line without its LF (a CR before it is tolerated) -> checked fields."""
    if line.endswith(b"\r"):
        line = line[:-1]
    star = line.rfind(b"*")
    if star < 0 or len(line) - star != 3:
        return Malformed("no '*XX' checksum at the end of the line", line)
    body, cs = line[:star], line[star + 1 :]
    if any(b < 0x20 or b > 0x7E for b in body):
        return Malformed("non-printable byte in line", line)
    try:
        expected = int(cs, 16)
    except ValueError:
        return Malformed(f"checksum {cs!r} is not two hex digits", line)
    if checksum(body) != expected:
        return Malformed(f"checksum mismatch (line says {expected:02X}, body gives {checksum(body):02X})", line)
    if not body:
        return Malformed("empty line", line)
    return tuple(body.decode("ascii").split(","))


def _finite(text: str, what: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"{what} is not finite")
    return value


def parse_reply(fields: Sequence[str]) -> TrackerPoint | TrackerEvent | Reply | ErrorReply | Malformed:
    """Bridge -> client messages. A field that does not parse makes the whole line Malformed."""
    kind, args = fields[0], fields[1:]
    try:
        if kind in ("PT", "ST"):
            if len(args) != 10:
                raise ValueError(f"{kind} needs 10 fields, got {len(args)}")
            seq = int(args[0])
            t, x, y, z, sx, sy, sz = (_finite(v, n) for v, n in zip(args[2:9], ("time", "x", "y", "z", "sx", "sy", "sz")))
            if min(sx, sy, sz) < 0:
                raise ValueError("negative sigma")
            status = args[9].lower()
            if status not in ("ok", "warn"):
                raise ValueError(f"unknown status {args[9]!r}")
            return TrackerPoint(args[1], x, y, z, (sx, sy, sz), status, seq, device_time_s=t, streamed=kind == "ST")
        if kind == "EV":
            if len(args) != 3:
                raise ValueError(f"EV needs 3 fields, got {len(args)}")
            what = {"BEAM_BROKEN": "beam_broken", "REACQUIRED": "target_reacquired"}.get(args[2])
            if what is None:
                raise ValueError(f"unknown event {args[2]!r}")
            return TrackerEvent(what, int(args[0]), device_time_s=_finite(args[1], "time"))
        if kind == "ERR":
            if len(args) < 1:
                raise ValueError("ERR without a code")
            return ErrorReply(int(args[0]), ",".join(args[1:]))
        if kind in ("OK", "PONG"):
            return Reply(kind, tuple(args))
        raise ValueError(f"unknown message {kind!r}")
    except ValueError as exc:
        return Malformed(f"bad {kind} line: {exc}", ",".join(fields).encode())


# --- transports ---------------------------------------------------------------------------


class Link(abc.ABC):
    """A connected byte stream."""

    @abc.abstractmethod
    async def read(self) -> bytes:
        """Some bytes, or b"" once the other side has gone."""

    @abc.abstractmethod
    async def write(self, data: bytes) -> None: ...

    @abc.abstractmethod
    async def close(self) -> None: ...


class Transport(abc.ABC):
    @abc.abstractmethod
    async def open(self) -> Link:
        """Connects; raises OSError when the device cannot be reached."""

    @abc.abstractmethod
    def describe(self) -> str: ...


class _StreamLink(Link):
    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter):
        self._reader, self._writer = reader, writer

    async def read(self) -> bytes:
        try:
            return await self._reader.read(65536)
        except (ConnectionError, OSError):
            return b""

    async def write(self, data: bytes) -> None:
        self._writer.write(data)
        await self._writer.drain()

    async def close(self) -> None:
        self._writer.close()
        with contextlib.suppress(ConnectionError, OSError):
            await self._writer.wait_closed()


class TcpTransport(Transport):
    def __init__(self, host: str, port: int, connect_timeout_s: float = 2.0):
        self.host, self.port, self.connect_timeout_s = host, port, connect_timeout_s

    async def open(self) -> Link:
        try:
            async with asyncio.timeout(self.connect_timeout_s):
                reader, writer = await asyncio.open_connection(self.host, self.port)
        except TimeoutError:
            raise OSError(f"connect to {self.describe()} timed out after {self.connect_timeout_s} s") from None
        return _StreamLink(reader, writer)

    def describe(self) -> str:
        return f"tcp://{self.host}:{self.port}"


class _SerialLink(Link):
    """pyserial port in non-blocking mode, woken by the event loop's reader callback."""

    def __init__(self, port):
        self._port = port
        self._ready: asyncio.Future | None = None

    async def read(self) -> bytes:
        import serial

        loop = asyncio.get_running_loop()
        while self._port.is_open:
            try:
                data = self._port.read(self._port.in_waiting or 1)
            except (serial.SerialException, OSError, TypeError):
                return b""  # the device went away (a closed pty reports EIO)
            if data:
                return data
            self._ready = ready = loop.create_future()
            fd = self._port.fileno()
            loop.add_reader(fd, lambda: ready.done() or ready.set_result(None))
            try:
                await ready
            finally:
                loop.remove_reader(fd)
        return b""

    async def write(self, data: bytes) -> None:
        import serial

        try:
            self._port.write(data)
        except serial.SerialException as exc:
            raise OSError(str(exc)) from None

    async def close(self) -> None:
        if self._ready is not None and not self._ready.done():
            asyncio.get_running_loop().remove_reader(self._port.fileno())
            self._ready.set_result(None)  # wakes a pending read, which then sees the port closed
        self._port.close()


class SerialTransport(Transport):
    def __init__(self, device: str, baudrate: int = 115200):
        self.device, self.baudrate = device, baudrate

    async def open(self) -> Link:
        import serial

        try:
            port = serial.Serial(self.device, self.baudrate, timeout=0, write_timeout=2.0, exclusive=True)
        except (serial.SerialException, ValueError) as exc:
            raise OSError(f"cannot open {self.device}: {exc}") from None
        return _SerialLink(port)

    def describe(self) -> str:
        return f"serial://{self.device}@{self.baudrate}"


# --- the interface and the common machinery ----------------------------------------------


class TrackerSource(abc.ABC):
    """What the daemon depends on. Use as `async with`; all methods run on one event loop."""

    @abc.abstractmethod
    async def open(self) -> None: ...

    @abc.abstractmethod
    async def close(self) -> None: ...

    @abc.abstractmethod
    async def measure(self, name: str = "P", timeout_s: float = 5.0) -> TrackerPoint:
        """One point; TrackerError (reason "no_target", "timeout", "link", …) if none."""

    @abc.abstractmethod
    def stream(self, name: str = "P", rate_hz: float = 10.0) -> "PointStream":
        """`async with tracker.stream(...) as points: async for p in points` — points as they
        come; leaving the block stops the stream. A stream survives a reconnect."""

    @abc.abstractmethod
    async def next_event(self, timeout_s: float | None = None) -> TrackerEvent:
        """The oldest event not yet taken; TimeoutError after timeout_s."""

    @abc.abstractmethod
    def stats(self) -> dict: ...

    async def __aenter__(self):
        await self.open()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()


class _LinkedSource(TrackerSource):
    """Reader task, request/response matching, event queue and reconnect with back-off."""

    def __init__(self, transport: Transport, *, reconnect: bool = True, backoff_min_s: float = 0.1,
                 backoff_max_s: float = 5.0, queue_size: int = 256):
        if not 0 < backoff_min_s <= backoff_max_s:
            raise ValueError(f"back-off {backoff_min_s}..{backoff_max_s} s must satisfy 0 < min <= max")
        self.transport = transport
        self.reconnect, self.backoff_min_s, self.backoff_max_s = reconnect, backoff_min_s, backoff_max_s
        self._link: Link | None = None
        self._task: asyncio.Task | None = None
        self._connected = asyncio.Event()
        self._replies: asyncio.Queue | None = None  # set while a request waits for its answer
        self._request_lock = asyncio.Lock()
        self._events: asyncio.Queue[TrackerEvent] = asyncio.Queue(queue_size)
        self._streams: list[asyncio.Queue] = []
        self._streaming: tuple[str, float] | None = None
        self._stats = dict(received_bytes=0, messages=0, malformed=0, lost=0, unsolicited=0, reconnects=0,
                           connect_failures=0, dropped_events=0, dropped_points=0)
        self.last_malformed: Malformed | None = None

    # life cycle
    async def open(self) -> None:
        if self._task is not None:
            raise RuntimeError("tracker source already open")
        self._link = await self._connect_or_raise()
        await self._on_connected()
        self._task = asyncio.create_task(self._run(), name=f"tracker {self.transport.describe()}")

    async def close(self) -> None:
        task, self._task = self._task, None
        await cancel_task(task)
        await self._drop_link()
        for q in self._streams:
            _put_latest(q, None)

    @property
    def connected(self) -> bool:
        return self._connected.is_set()

    async def wait_connected(self, timeout_s: float) -> None:
        async with asyncio.timeout(timeout_s):
            await self._connected.wait()

    def stats(self) -> dict:
        return dict(self._stats, connected=self.connected, transport=self.transport.describe())

    def stream(self, name: str = "P", rate_hz: float = 10.0) -> "PointStream":
        return PointStream(self, name, rate_hz)

    @abc.abstractmethod
    async def _start_stream(self, name: str, rate_hz: float) -> None: ...

    @abc.abstractmethod
    async def _stop_stream(self) -> None: ...

    async def next_event(self, timeout_s: float | None = None) -> TrackerEvent:
        async with asyncio.timeout(timeout_s):
            return await self._events.get()

    # subclasses
    @abc.abstractmethod
    def _decoder_feed(self, data: bytes) -> None: ...

    @abc.abstractmethod
    def _decoder_next(self): ...

    async def _on_connected(self) -> None:
        """Called after every (re)connection, before the reader runs."""

    @abc.abstractmethod
    def _classify(self, msg) -> str:
        """"point" (streamed), "event" or "reply" (to the pending request)."""

    # internals
    async def _connect_or_raise(self) -> Link:
        try:
            link = await self.transport.open()
        except OSError as exc:
            self._stats["connect_failures"] += 1
            raise TrackerError(f"tracker at {self.transport.describe()}: {exc}", reason="link") from None
        self._reset_decoder()
        self._link = link
        self._connected.set()
        return link

    @abc.abstractmethod
    def _reset_decoder(self) -> None: ...

    async def _drop_link(self) -> None:
        self._connected.clear()
        link, self._link = self._link, None
        if link is not None:
            await link.close()

    def _emit(self, event: TrackerEvent) -> None:
        if self._events.full():
            self._events.get_nowait()
            self._stats["dropped_events"] += 1
        self._events.put_nowait(event)

    async def _run(self) -> None:
        backoff = self.backoff_min_s
        while True:
            data = await self._link.read() if self._link else b""
            if data:
                self._stats["received_bytes"] += len(data)
                self._decoder_feed(data)
                if not self._drain_decoder():
                    data = b""  # the stream cannot be resynchronised: reconnect
            if data:
                continue
            await self._drop_link()
            if self._replies is not None:
                _put_latest(self._replies, TrackerError(f"tracker at {self.transport.describe()}: link lost", reason="link"))
            log.warning("tracker at %s: link lost%s", self.transport.describe(), ", reconnecting" if self.reconnect else "")
            self._emit(TrackerEvent("link_lost", timestamp_ns=time.monotonic_ns(), detail=self.transport.describe()))
            if not self.reconnect:
                for q in self._streams:
                    _put_latest(q, None)
                return
            while True:
                await asyncio.sleep(backoff)
                try:
                    await self._connect_or_raise()
                    await self._on_connected()
                except (TrackerError, OSError, asyncio.TimeoutError):
                    await self._drop_link()
                    backoff = min(2 * backoff, self.backoff_max_s)
                    continue
                break
            backoff = self.backoff_min_s
            self._stats["reconnects"] += 1
            log.info("tracker at %s: link restored", self.transport.describe())
            self._emit(TrackerEvent("link_restored", timestamp_ns=time.monotonic_ns(), detail=self.transport.describe()))

    def _drain_decoder(self) -> bool:
        """Dispatches every complete message; False if the input cannot be resynchronised."""
        while True:
            msg = self._decoder_next()
            if msg is NEED_MORE:
                return True
            now = time.monotonic_ns()
            if isinstance(msg, Malformed):
                self._stats["malformed"] += 1
                self.last_malformed = msg
                if msg.reason.startswith("fatal:"):
                    return False
                continue
            self._stats["messages"] += 1
            if isinstance(msg, (TrackerPoint, TrackerEvent)):
                msg = dataclasses.replace(msg, timestamp_ns=now)
            where = self._classify(msg)
            if where == "event":
                self._emit(msg)
            elif where == "point":
                for q in self._streams:
                    if _put_latest(q, msg):
                        self._stats["dropped_points"] += 1
            elif where == "reply" and self._replies is not None:
                self._replies.put_nowait(msg)
            else:  # no request waiting, or the late answer to one that timed out
                self._stats["unsolicited"] += 1

    @contextlib.asynccontextmanager
    async def _exchange(self, request: bytes):
        """Sends one request and yields the queue its replies arrive on (one at a time)."""
        async with self._request_lock:
            if not self.connected or self._link is None:
                raise TrackerError(f"tracker at {self.transport.describe()}: not connected", reason="link")
            self._replies = asyncio.Queue()
            try:
                try:
                    await self._link.write(request)
                except (OSError, ConnectionError) as exc:
                    raise TrackerError(f"tracker at {self.transport.describe()}: write failed: {exc}", reason="link") from None
                yield self._replies
            finally:
                self._replies = None

    async def _on_timeout(self) -> None:
        """The answer may still come and must never be taken for the next request's: by
        default the link is reset (the reader sees it close and reconnects)."""
        if self._link is not None:
            await self._link.close()

    async def _reply(self, replies: asyncio.Queue, deadline: float, what: str):
        try:
            async with asyncio.timeout(max(0.0, deadline - time.monotonic())):
                msg = await replies.get()
        except TimeoutError:
            await self._on_timeout()
            raise TrackerError(f"tracker at {self.transport.describe()}: no reply to {what}", reason="timeout") from None
        if isinstance(msg, TrackerError):
            raise msg
        return msg


async def cancel_task(task: asyncio.Task | None) -> None:
    """Cancels a task and waits until it has finished."""
    if task is not None:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


def _put_latest(q: asyncio.Queue, item) -> bool:
    """Puts without blocking, dropping the oldest item of a full queue; True if one was dropped."""
    dropped = False
    if q.full():
        q.get_nowait()
        dropped = True
    q.put_nowait(item)
    return dropped


def _check_name(name: str) -> str:
    if not NAME_RE.match(name):
        raise ValueError(f"point name {name!r} must be 1-32 of A-Z a-z 0-9 _ . : -")
    return name


# --- backend 1: ASCII bridge --------------------------------------------------------------


class AsciiTrackerSource(_LinkedSource):
    """The bridge protocol of docs/tracker-protocol.md over TCP or serial."""

    def __init__(self, transport: Transport, **kw):
        super().__init__(transport, **kw)
        self._decoder = LineDecoder()
        self._last_seq: int | None = None
        self._late_replies = 0

    def _reset_decoder(self) -> None:
        self._decoder = LineDecoder()
        self._last_seq = None  # the bridge numbers lines per connection
        self._late_replies = 0

    async def _on_timeout(self) -> None:
        # The bridge answers every command exactly once and in order: skip the late answer.
        # If an earlier one is still missing the bridge is not answering: reset the link.
        if self._late_replies:
            await super()._on_timeout()
        self._late_replies += 1

    def _decoder_feed(self, data: bytes) -> None:
        self._decoder.feed(data)

    def _decoder_next(self):
        frame = self._decoder.next()
        return frame if isinstance(frame, (NeedMore, Malformed)) else parse_reply(frame)

    def _classify(self, msg) -> str:
        if isinstance(msg, (TrackerPoint, TrackerEvent)):
            if self._last_seq is not None and msg.seq > self._last_seq + 1:
                self._stats["lost"] += msg.seq - self._last_seq - 1
            self._last_seq = msg.seq
        if isinstance(msg, TrackerEvent):
            return "event"
        if isinstance(msg, TrackerPoint) and msg.streamed:
            return "point"
        if self._late_replies:
            self._late_replies -= 1
            return "late"
        return "reply"

    async def _command(self, fields: Sequence[object], timeout_s: float):
        deadline = time.monotonic() + timeout_s
        async with self._exchange(encode_line(fields)) as replies:
            msg = await self._reply(replies, deadline, str(fields[0]))
        if isinstance(msg, ErrorReply):
            raise TrackerError(f"tracker at {self.transport.describe()}: {fields[0]} refused: ERR {msg.code} {msg.text}",
                               reason=ERROR_CODES.get(msg.code, "error"), code=msg.code)
        return msg

    async def ping(self, timeout_s: float = 2.0) -> None:
        msg = await self._command(["PING"], timeout_s)
        if msg != Reply("PONG"):
            raise TrackerError(f"tracker at {self.transport.describe()}: PING answered with {msg}", reason="protocol")

    async def measure(self, name: str = "P", timeout_s: float = 5.0) -> TrackerPoint:
        msg = await self._command(["MEAS", _check_name(name)], timeout_s)
        if not isinstance(msg, TrackerPoint) or msg.name != name:
            raise TrackerError(f"tracker at {self.transport.describe()}: MEAS {name} answered with {msg}", reason="protocol")
        return msg

    async def _start_stream(self, name: str, rate_hz: float) -> None:
        self._streaming = (name, rate_hz)
        await self._command(["STREAM", name, f"{rate_hz:g}"], 5.0)

    async def _stop_stream(self) -> None:
        self._streaming = None
        if self.connected:
            with contextlib.suppress(TrackerError):
                await self._command(["STOP"], 2.0)

    async def _on_connected(self) -> None:
        if self._streaming is not None:  # a stream survives a reconnect; its OK is unsolicited
            name, rate = self._streaming
            await self._link.write(encode_line(["STREAM", name, f"{rate:g}"]))


class PointStream:
    """A running stream of points; see TrackerSource.stream."""

    def __init__(self, source: "_LinkedSource", name: str, rate_hz: float, queue_size: int = 1024):
        _check_name(name)
        if not 0 < rate_hz <= 1000:
            raise ValueError(f"stream rate {rate_hz} Hz is outside (0, 1000]")
        self.source, self.name, self.rate_hz = source, name, rate_hz
        self._queue: asyncio.Queue = asyncio.Queue(queue_size)

    async def __aenter__(self) -> "PointStream":
        if self.source._streams:
            raise RuntimeError("a stream is already running on this tracker source")
        self.source._streams.append(self._queue)
        try:
            await self.source._start_stream(self.name, self.rate_hz)
        except BaseException:
            self.source._streams.remove(self._queue)
            raise
        return self

    async def __aexit__(self, *exc) -> None:
        self.source._streams.remove(self._queue)
        await self.source._stop_stream()

    def __aiter__(self) -> "PointStream":
        return self

    async def __anext__(self) -> TrackerPoint:
        item = await self._queue.get()
        if item is None:
            raise StopAsyncIteration
        return item

    async def next(self, timeout_s: float | None = None) -> TrackerPoint:
        """The next point; TimeoutError after timeout_s, TrackerError if the source closed."""
        async with asyncio.timeout(timeout_s):
            item = await self._queue.get()
        if item is None:
            raise TrackerError("tracker stream ended (source closed or link lost for good)", reason="link")
        return item


def open_tracker(kind: str, **settings) -> TrackerSource:
    """Factory: "ascii" (host, port | device, baudrate) or "emscon" (host, port=700).
    Extra settings go to the source (reconnect, backoff_min_s, backoff_max_s)."""
    def need(key):
        if key not in settings:
            raise ValueError(f"tracker kind {kind!r} needs the setting {key!r}")
        return settings.pop(key)

    if kind == "ascii":
        if "device" in settings:
            transport: Transport = SerialTransport(settings.pop("device"), settings.pop("baudrate", 115200))
        else:
            transport = TcpTransport(need("host"), need("port"), settings.pop("connect_timeout_s", 2.0))
        return AsciiTrackerSource(transport, **settings)
    if kind == "emscon":
        from photopose.drivers.emscon import EmsconTrackerSource

        transport = TcpTransport(need("host"), settings.pop("port", 700), settings.pop("connect_timeout_s", 2.0))
        return EmsconTrackerSource(transport, **settings)
    raise ValueError(f"tracker kind {kind!r} is not one of ascii, emscon")
