"""Mock laser tracker: serves the ASCII bridge protocol (docs/tracker-protocol.md) and the
emScon TPI subset (photopose.drivers.emscon) over TCP on 127.0.0.1, and the ASCII protocol on
a serial device (one end of a `socat` pty pair), with faults on demand.

Measurements carry the tracker's noise of the simulated cell (photopose_mocks.scenes
`measure_with_tracker`): each coordinate gets Gaussian noise with σ = 15 µm + 6 µm/m ×
distance from the tracker station, and the reported σ is that value. Faults: `latency_s`, `break_beam()` / `restore_beam()` (events, then
measurements refused), `fragment_bytes` (every write split into small chunks),
`inject_malformed(kind)`, `drop_connections()`.

    mock = MockTracker(targets={"CP1": (2000, 0, 0)}, seed=1)
    port = await mock.start_ascii_tcp()        # port 0: any free port
    ...; await mock.stop()

or `python -m photopose_mocks.tracker --port 7000 --emscon-port 7001`.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import signal
import sys
import time
from typing import Callable, Sequence

import numpy as np

from photopose.drivers import emscon
from photopose_mocks import scenes
from photopose.drivers.tracker import (
    MAX_LINE,
    NAME_RE,
    Link,
    LineDecoder,
    Malformed,
    NeedMore,
    SerialTransport,
    TrackerPoint,
    _StreamLink,
    cancel_task,
    checksum,
    encode_line,
    format_point,
)

ASCII_MALFORMED = ("checksum", "garbage", "oversized", "truncated", "field")
EMSCON_MALFORMED = ("oversized", "unknown", "bad_size")


class MockTracker:
    def __init__(self, *, targets: dict[str, Sequence[float]] | None = None, default_target: Sequence[float] = (2000.0, 0.0, 0.0),
                 position_of: Callable[[str], Sequence[float]] | None = None, station: Sequence[float] = (0.0, 0.0, 0.0),
                 seed: int = 0, noise: bool = True, latency_s: float = 0.0, fragment_bytes: int | None = None,
                 emscon_result_first: bool = False, host: str = "127.0.0.1"):
        self.targets = {k: np.asarray(v, dtype=np.float64) for k, v in (targets or {}).items()}
        self.default_target = np.asarray(default_target, dtype=np.float64)
        self.position_of = position_of  # e.g. a simulated robot: name -> where the reflector is now
        self.station = np.asarray(station, dtype=np.float64)
        self.rng = np.random.default_rng(seed)
        self.noise, self.latency_s, self.fragment_bytes = noise, latency_s, fragment_bytes
        self.emscon_result_first = emscon_result_first
        self.host = host
        self.beam_broken = self._restoring = False
        self._pending_malformed: list[str] = []
        self._servers: list[asyncio.AbstractServer] = []
        self._conns: set["_Connection"] = set()
        self._tasks: set[asyncio.Task] = set()
        self._handlers: set[asyncio.Task] = set()  # asyncio.start_server's, ended by dropping their connection
        self._t0 = time.monotonic()
        self.stats = {"connections": 0, "commands": 0, "measurements": 0, "refused": 0, "malformed_sent": 0, "malformed_received": 0}

    # -- the model ---------------------------------------------------------------------

    def set_target(self, name: str, xyz: Sequence[float]) -> None:
        self.targets[name] = np.asarray(xyz, dtype=np.float64)

    def true_position(self, name: str) -> np.ndarray:
        if self.position_of is not None:
            return np.asarray(self.position_of(name), dtype=np.float64)
        return self.targets.get(name, self.default_target)

    def measure_xyz(self, name: str) -> tuple[np.ndarray, float]:
        """A noisy measurement of target `name` and its σ per coordinate (mm)."""
        truth = self.true_position(name)
        sigma = float(scenes.tracker_sigma_mm(truth, self.station)[0])
        noisy = scenes.measure_with_tracker(truth, self.station, self.rng)[0] if self.noise else truth.copy()
        return noisy, sigma

    def device_time_s(self) -> float:
        return time.monotonic() - self._t0

    # -- faults --------------------------------------------------------------------------

    def break_beam(self) -> None:
        if not self.beam_broken:
            self.beam_broken = True
            for c in list(self._conns):
                c.event("beam_broken")

    def restore_beam(self) -> None:
        """The event goes out first, then measurements resume (as a tracker reports it)."""
        async def restore():
            await asyncio.gather(*(c._send_event("target_reacquired") for c in list(self._conns)))
            self.beam_broken = self._restoring = False

        if self.beam_broken and not self._restoring:
            self._restoring = True
            self._spawn(restore())

    def inject_malformed(self, kind: str, count: int = 1) -> None:
        """The next `count` messages sent (on any connection) are each preceded by bad input."""
        if kind not in ASCII_MALFORMED + EMSCON_MALFORMED:
            raise ValueError(f"malformed kind {kind!r} is not one of {sorted(set(ASCII_MALFORMED + EMSCON_MALFORMED))}")
        self._pending_malformed += [kind] * count

    def drop_connections(self) -> None:
        for c in list(self._conns):
            c.abort()

    @property
    def connections(self) -> int:
        return len(self._conns)

    # -- serving -------------------------------------------------------------------------

    async def start_ascii_tcp(self, port: int = 0) -> int:
        return await self._listen(port, _AsciiConnection)

    async def start_emscon_tcp(self, port: int = 0) -> int:
        return await self._listen(port, _EmsconConnection)

    async def start_ascii_serial(self, device: str, baudrate: int = 115200) -> None:
        link = await SerialTransport(device, baudrate).open()
        self._spawn(_AsciiConnection(self, link).run())

    async def _listen(self, port: int, kind) -> int:
        async def on_client(reader, writer):
            task = asyncio.current_task()
            self._handlers.add(task)  # so stop() can wait for every connection's handler
            try:
                await kind(self, _StreamLink(reader, writer)).run()
            finally:
                self._handlers.discard(task)

        server = await asyncio.start_server(on_client, self.host, port)
        self._servers.append(server)
        return server.sockets[0].getsockname()[1]

    def _spawn(self, coro) -> None:
        task = asyncio.create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def stop(self) -> None:
        """Stops listening and closes every connection."""
        for server in self._servers:
            server.close()
        self.drop_connections()
        await asyncio.gather(*self._handlers, return_exceptions=True)
        for task in list(self._tasks):
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        for server in self._servers:
            await server.wait_closed()
        self._servers.clear()

    def _take_malformed(self, allowed: Sequence[str]) -> str | None:
        for i, kind in enumerate(self._pending_malformed):
            if kind in allowed:
                del self._pending_malformed[i]
                self.stats["malformed_sent"] += 1
                return kind
        return None


class _Connection:
    """One client, on any Link; writes go through `send` (latency is the caller's)."""

    def __init__(self, mock: MockTracker, link: Link):
        self.mock, self.link = mock, link
        self.seq = 0
        self._write_lock = asyncio.Lock()
        self._stream: asyncio.Task | None = None

    async def run(self) -> None:
        self.mock._conns.add(self)
        self.mock.stats["connections"] += 1
        try:
            await self.serve()
        except (ConnectionError, OSError):
            pass
        finally:
            self.mock._conns.discard(self)
            await self._stop_stream()
            with contextlib.suppress(ConnectionError, OSError):
                await self.link.close()

    async def send(self, data: bytes) -> None:
        async with self._write_lock:
            n = self.mock.fragment_bytes
            if not n:
                await self.link.write(data)
                return
            for i in range(0, len(data), n):
                await self.link.write(data[i : i + n])
                await asyncio.sleep(0.001)

    def abort(self) -> None:
        transport = getattr(getattr(self.link, "_writer", None), "transport", None)
        if transport is not None:
            transport.abort()  # a dropped TCP connection, as when a cable is pulled
        else:
            self.mock._spawn(self.link.close())

    def event(self, kind: str) -> None:
        self.mock._spawn(self._send_event(kind))

    async def _stop_stream(self) -> None:
        task, self._stream = self._stream, None
        await cancel_task(task)

    async def serve(self) -> None:
        decoder = self.decoder()
        while True:
            data = await self.link.read()
            if not data:
                return
            decoder.feed(data)
            while not isinstance(msg := decoder.next(), NeedMore):
                if isinstance(msg, Malformed):
                    self.mock.stats["malformed_received"] += 1
                    if not await self.malformed(msg):
                        return
                else:
                    await self.handle(msg)


class _AsciiConnection(_Connection):
    decoder = LineDecoder

    async def malformed(self, msg: Malformed) -> bool:
        await self.line(["ERR", 5, msg.reason.replace(",", ";").replace("*", "")[:80]])
        return True

    async def handle(self, frame: tuple[str, ...]) -> None:
        self.mock.stats["commands"] += 1
        await self.command(frame)

    async def line(self, fields: Sequence[object], numbered: bool = False) -> None:
        """Sends a line; a numbered one (PT, ST, EV) gets the next sequence number in fields[1]."""
        bad = self.mock._take_malformed(ASCII_MALFORMED)
        if bad:
            await self.send(self._malformed(bad))
        if numbered:
            self.seq += 1
            fields = [fields[0], self.seq, *fields[2:]]
        await self.send(encode_line(fields))

    def _malformed(self, kind: str) -> bytes:
        self.seq += 1  # the bad line used a sequence number: the client sees a gap
        body = f"PT,{self.seq},X,{self.mock.device_time_s():.6f},1.0,2.0,3.0,0.01,0.01,0.01,OK".encode()
        if kind == "checksum":
            return body + b"*%02X\n" % (checksum(body) ^ 0x5A)
        if kind == "garbage":
            return bytes(self.mock.rng.integers(0, 256, 40, dtype=np.uint8)).replace(b"\n", b"?") + b"\n"
        if kind == "oversized":
            return b"PT," + b"9" * (2 * MAX_LINE) + b"\n"
        if kind == "truncated":
            return body[: len(body) // 2] + b"\n"
        bad = body.replace(b",1.0,", b",1.O,")  # a letter O in a number, with a valid checksum
        return bad + b"*%02X\n" % checksum(bad)

    def _point(self, kind: str, name: str) -> list[object]:
        xyz, sigma = self.mock.measure_xyz(name)
        self.mock.stats["measurements"] += 1
        p = TrackerPoint(name, *map(float, xyz), (sigma,) * 3, "ok", 0, device_time_s=self.mock.device_time_s())
        return format_point(kind, p)

    async def command(self, fields: tuple[str, ...]) -> None:
        verb, args = fields[0], fields[1:]
        if self.mock.latency_s:
            await asyncio.sleep(self.mock.latency_s)
        if verb == "PING" and not args:
            await self.line(["PONG"])
        elif verb == "MEAS" and len(args) == 1 and NAME_RE.match(args[0]):
            if self.mock.beam_broken:
                self.mock.stats["refused"] += 1
                await self.line(["ERR", 3, "no target (beam broken)"])
            else:
                await self.line(self._point("PT", args[0]), numbered=True)
        elif verb == "STREAM" and len(args) == 2 and NAME_RE.match(args[0]) and _rate(args[1]):
            await self._stop_stream()
            await self.line(["OK", "STREAM"])
            self._stream = asyncio.create_task(self._streaming(args[0], _rate(args[1])))
        elif verb == "STOP" and not args:
            await self._stop_stream()
            await self.line(["OK", "STOP"])
        elif verb in ("PING", "MEAS", "STREAM", "STOP"):
            await self.line(["ERR", 2, f"bad arguments for {verb}"])
        else:
            await self.line(["ERR", 1, f"unknown command {verb[:20]}"])

    async def _streaming(self, name: str, rate_hz: float) -> None:
        period, next_t = 1.0 / rate_hz, time.monotonic()
        while True:
            next_t += period
            await asyncio.sleep(max(0.0, next_t - time.monotonic()))
            if not self.mock.beam_broken:
                await self.line(self._point("ST", name), numbered=True)

    async def _send_event(self, kind: str) -> None:
        token = {"beam_broken": "BEAM_BROKEN", "target_reacquired": "REACQUIRED"}[kind]
        with contextlib.suppress(ConnectionError, OSError):
            await self.line(["EV", 0, f"{self.mock.device_time_s():.6f}", token], numbered=True)


def _rate(text: str) -> float | None:
    try:
        rate = float(text)
    except ValueError:
        return None
    return rate if 0 < rate <= 1000 else None


class _EmsconConnection(_Connection):
    @staticmethod
    def decoder():
        return emscon.PacketDecoder(from_client=True)

    async def malformed(self, msg: Malformed) -> bool:
        return not msg.reason.startswith("fatal:")  # framing lost: a real server would drop the client too

    async def handle(self, msg) -> None:
        if isinstance(msg, emscon.UnknownPacket):
            await self.packet(emscon.encode_error(emscon.C_GET_SYSTEM_STATUS, 2))
            return
        self.mock.stats["commands"] += 1
        await self.command(msg)

    async def packet(self, data: bytes) -> None:
        bad = self.mock._take_malformed(EMSCON_MALFORMED)
        if bad == "oversized":
            data = emscon.HEADER.pack(10**6, emscon.DT_SINGLE_MEAS_RESULT) + data
        elif bad == "unknown":
            data = emscon.HEADER.pack(36, 7) + bytes(28) + data  # a ReflectorPosResultT: outside the subset
        elif bad == "bad_size":
            data = emscon.HEADER.pack(100, emscon.DT_SINGLE_MEAS_RESULT) + bytes(92) + data
        await self.send(data)

    async def command(self, msg: emscon.CommandPacket) -> None:
        if self.mock.latency_s:
            await asyncio.sleep(self.mock.latency_s)
        c = msg.command
        if c == emscon.C_SET_UNITS:
            ok = msg.units[:2] == (emscon.LU_MILLIMETER, emscon.AU_DEGREE)
            await self.packet(emscon.encode_command_reply(c, 0) if ok else emscon.encode_error(c, 4))
        elif c == emscon.C_INITIALIZE:
            await self.packet(emscon.encode_command_reply(c, 0))
        elif c == emscon.C_START_MEASUREMENT:
            if self.mock.beam_broken:
                self.mock.stats["refused"] += 1
                await self.packet(emscon.encode_error(c, 10004))
                return
            xyz, sigma = self.mock.measure_xyz("P")
            self.mock.stats["measurements"] += 1
            result = emscon.encode_single_result(emscon.SingleMeasResult(
                0, 0, False, *map(float, xyz), (sigma,) * 3, sigma * 3**0.5, 20.0, 1013.25, 45.0))
            ack = emscon.encode_command_reply(c, 0)
            for data in ((result, ack) if self.mock.emscon_result_first else (ack, result)):
                await self.packet(data)
        else:
            await self.packet(emscon.encode_error(c, 2))  # NotImplemented

    async def _send_event(self, kind: str) -> None:
        change = {"beam_broken": emscon.SSC_MEAS_NOT_READY, "target_reacquired": emscon.SSC_MEAS_READY}[kind]
        with contextlib.suppress(ConnectionError, OSError):
            await self.packet(emscon.encode_status_change(change))


async def _run(args) -> None:
    mock = MockTracker(default_target=args.target, station=args.station, seed=args.seed, latency_s=args.latency_ms / 1e3,
                       fragment_bytes=args.fragment, host=args.host)
    listening = {"ascii": f"{args.host}:{await mock.start_ascii_tcp(args.port)}"}
    if args.emscon_port is not None:
        listening["emscon"] = f"{args.host}:{await mock.start_emscon_tcp(args.emscon_port)}"
    if args.serial:
        await mock.start_ascii_serial(args.serial, args.baudrate)
        listening["serial"] = args.serial
    print(json.dumps({"listening": listening}), flush=True)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)

    async def every(period_s, action):
        while period_s:
            await asyncio.sleep(period_s)
            action()

    async def beam_breaks():
        while args.beam_break_every_s:
            await asyncio.sleep(args.beam_break_every_s)
            mock.break_beam()
            await asyncio.sleep(args.beam_break_for_s)
            mock.restore_beam()

    chores = [asyncio.create_task(c) for c in (beam_breaks(), every(args.drop_every_s, mock.drop_connections),
                                                 every(args.malformed_every_s, lambda: mock.inject_malformed("checksum")))]
    await stop.wait()
    for c in chores:
        c.cancel()
    await asyncio.gather(*chores, return_exceptions=True)
    await mock.stop()
    print(json.dumps({"stats": mock.stats}), flush=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m photopose_mocks.tracker", description=__doc__.split("\n\n")[0])
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=7000, help="ASCII protocol TCP port (0: any free port)")
    p.add_argument("--emscon-port", type=int, default=None, help="also serve emScon TPI on this port")
    p.add_argument("--serial", help="also serve the ASCII protocol on this serial device (e.g. a socat pty)")
    p.add_argument("--baudrate", type=int, default=115200)
    p.add_argument("--target", type=float, nargs=3, default=[2000.0, 0.0, 0.0], metavar=("X", "Y", "Z"))
    p.add_argument("--station", type=float, nargs=3, default=[0.0, 0.0, 0.0], metavar=("X", "Y", "Z"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--latency-ms", type=float, default=0.0)
    p.add_argument("--fragment", type=int, default=None, help="split every write into chunks of this many bytes")
    p.add_argument("--beam-break-every-s", type=float, default=0.0)
    p.add_argument("--beam-break-for-s", type=float, default=0.5)
    p.add_argument("--drop-every-s", type=float, default=0.0)
    p.add_argument("--malformed-every-s", type=float, default=0.0)
    asyncio.run(_run(p.parse_args(argv)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
