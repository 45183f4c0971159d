"""Mock PLC: a Modbus TCP server (pymodbus) on 127.0.0.1 playing the PLC's side of the
daemon's handshake (issue 7, register map in docs/plc-mock.md). `MockPlcClient` plays the
same side as a Modbus client, for the daemon's server mode (the PLC polls the PC).

The PLC side writes a request into its own holding registers from `command_base` (command,
request id, commanded pose); the daemon, a Modbus client, writes its answer from
`result_base`. The mock records every write with a timestamp and turns writes into answers:
an answer is a write that changes the acknowledged request id (+1 of the result block).
From those it reports missed, duplicated and unexpected answers, rewrites of an id already
acknowledged, answers whose status was not in the same write as the id, answers whose data
was not written after the request, and the longest heartbeat gap.

Use it from asyncio code (all methods run on the loop that started it):

    async with MockPlc(word_order="CDAB") as plc:      # port 0: any free port, see plc.port
        rid = plc.request((100, 0, 50, 0, 0, 90))
        answer = await plc.wait_answer(rid, timeout_s=2)
        assert answer.result.valid and plc.report()["missed"] == []

or as a program: `python -m photopose_mocks.plc --port 1502 --rate-hz 10 --count 100`.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import signal
import statistics
import sys
import time
from dataclasses import asdict, dataclass, field
from typing import Sequence

from pymodbus.server import ModbusTcpServer
from pymodbus.simulator import DataType, SimData, SimDevice

from photopose.drivers.modbus import WORD_ORDERS, pack_float32, unpack_float32

COMMAND_IDLE, COMMAND_MEASURE, COMMAND_RESET_FAULT = 0, 1, 2
COMMAND_WORDS = 14  # +0 command, +1 request id, +2..+13 commanded pose (6 float32)
RESULT_WORDS = 37  # +0 status .. +36 last word of sigma z
STATUS_BITS = {"ready": 0, "valid": 1, "busy": 2, "fault": 3, "out_of_tolerance": 4}
ERROR_CODES = {0: "none", 1: "too few targets", 2: "quality gate", 3: "camera fault", 4: "timeout", 5: "configuration"}
_WRITE_CODES = (6, 16, 23)  # write single register, write multiple registers, read/write multiple


@dataclass
class Result:
    """The daemon's result block, decoded."""

    status: int
    ack_id: int
    error_code: int
    heartbeat: int
    pose: list[float]  # measured end pose x, y, z (mm), ω, φ, κ (deg)
    correction: list[float]
    rms_px: float
    points: int
    sigma: list[float]  # σ of x, y, z (mm)

    @classmethod
    def decode(cls, regs: Sequence[int], order: str) -> "Result":
        f = unpack_float32(regs[4:30], order) + unpack_float32(regs[31:37], order)
        return cls(regs[0], regs[1], regs[2], regs[3], f[0:6], f[6:12], f[12], regs[30], f[13:16])

    def bit(self, name: str) -> bool:
        return bool(self.status >> STATUS_BITS[name] & 1)

    ready = property(lambda self: self.bit("ready"))
    valid = property(lambda self: self.bit("valid"))
    busy = property(lambda self: self.bit("busy"))
    fault = property(lambda self: self.bit("fault"))
    out_of_tolerance = property(lambda self: self.bit("out_of_tolerance"))


@dataclass
class Request:
    request_id: int
    command: int
    commanded: list[float]
    issued_at: float  # time.monotonic() s


@dataclass
class Answer:
    request_id: int  # the acknowledged id written by the daemon
    answered_at: float  # time.monotonic() s of the write that carried the id
    result: Result  # the result block right after that write
    requested_at: float | None  # None: the mock never issued this id (unexpected)
    atomic: bool  # status (+0) was in the same write as the acknowledged id (+1)
    fresh: bool  # pose/quality data (+4..+36) was written after the request was issued

    @property
    def latency_s(self) -> float | None:
        return None if self.requested_at is None else self.answered_at - self.requested_at


@dataclass
class Write:
    at: float
    address: int
    values: list[int]


@dataclass
class _State:
    requests: dict[int, Request] = field(default_factory=dict)
    answers: list[Answer] = field(default_factory=list)
    rewrites: list[Write] = field(default_factory=list)
    heartbeats: list[tuple[float, int]] = field(default_factory=list)
    writes: list[Write] = field(default_factory=list)
    data_written_at: float = -1.0


class _PlcSide:
    """What both mocks do as the PLC: issue requests, wait for answers, judge the handshake.
    A subclass puts the command block where the daemon reads it (`_put_command`)."""

    word_order: str
    command_base: int
    result_base: int

    def _init_side(self) -> None:
        self._state = _State()
        self._next_id = 1
        self._answered: asyncio.Condition | None = None  # created on the serving loop in start()

    def _put_command(self, words: list[int]) -> None:
        raise NotImplementedError

    def request(self, commanded: Sequence[float] = (0.0,) * 6, *, request_id: int | None = None,
                command: int = COMMAND_MEASURE) -> int:
        """Writes a request (command, a new request id, commanded pose) and returns its id.
        Ids count 1, 2, … 65535, 1, … (0 is never used, so it can mean "none")."""
        if len(commanded) != 6:
            raise ValueError(f"a commanded pose has 6 values (x, y, z, ω, φ, κ), got {len(commanded)}")
        if request_id is None:
            request_id = self._next_id
            self._next_id = self._next_id % 0xFFFF + 1
        if not 0 <= request_id <= 0xFFFF:
            raise ValueError(f"request id {request_id} is outside 0..65535")
        self._state.requests[request_id] = Request(request_id, command, list(map(float, commanded)), time.monotonic())
        self._put_command([command, request_id] + pack_float32(commanded, self.word_order))
        return request_id

    def reset_fault(self) -> int:
        return self.request(command=COMMAND_RESET_FAULT)

    async def wait_answer(self, request_id: int, timeout_s: float = 5.0) -> Answer:
        """The first answer acknowledging `request_id`; TimeoutError naming the id if none comes."""
        assert self._answered is not None, "start() the mock PLC first"

        def found():
            return next((a for a in self._state.answers if a.request_id == request_id), None)

        async with self._answered:
            try:  # asyncio.timeout, not wait_for, which in Python 3.11 can lose a cancellation
                async with asyncio.timeout(timeout_s):
                    await self._answered.wait_for(found)
            except TimeoutError:
                raise TimeoutError(f"mock PLC: no answer to request {request_id} within {timeout_s} s "
                                   f"(acknowledged id is {self.result().ack_id})") from None
        return found()

    def result(self) -> Result:
        raise NotImplementedError

    async def wait_ready(self, timeout_s: float = 30.0, *, daemon: asyncio.Task | None = None) -> None:
        """Returns once the daemon has set ready; TimeoutError if it does not within `timeout_s`,
        RuntimeError if the `daemon` task ends first (awaiting it then gives its reason)."""
        deadline = time.monotonic() + timeout_s
        while not self.result().ready:
            if daemon is not None and daemon.done():
                raise RuntimeError("mock PLC: the daemon ended before it set ready")
            if time.monotonic() > deadline:
                raise TimeoutError(f"mock PLC: the daemon did not set ready within {timeout_s} s")
            await asyncio.sleep(0.01)

    @property
    def answers(self) -> list[Answer]:
        return list(self._state.answers)

    def clear(self) -> None:
        """Forgets the recorded requests, answers and writes (the registers stay)."""
        self._state = _State()

    def report(self) -> dict:
        """Handshake summary: ids missed (requested, never answered), duplicated (answered more
        than once), unexpected (answered, never requested), rewrites of the current id,
        non-atomic and stale answers, latency (s) and the heartbeat's gaps (s)."""
        st = self._state
        answered: dict[int, int] = {}
        for a in st.answers:
            answered[a.request_id] = answered.get(a.request_id, 0) + 1
        latencies = sorted(a.latency_s for a in st.answers if a.latency_s is not None)
        beats = [t for t, _ in st.heartbeats]
        gaps = sorted(b - a for a, b in zip(beats, beats[1:]))
        return {
            "requested": len(st.requests),
            "answered": len(st.answers),
            "missed": sorted(set(st.requests) - set(answered)),
            "duplicated": sorted(i for i, n in answered.items() if n > 1),
            "unexpected": sorted(i for i in answered if i not in st.requests),
            "rewrites": self._rewrites(),
            "non_atomic": sorted({a.request_id for a in st.answers if not a.atomic}),
            "stale": sorted({a.request_id for a in st.answers if not a.fresh}),
            "latency_s": {"median": statistics.median(latencies), "max": latencies[-1]} if latencies else None,
            "heartbeat_max_gap_s": gaps[-1] if gaps else None,
            "heartbeat_gap_s": {"n": len(gaps), "median": statistics.median(gaps), "p99": gaps[min(len(gaps) - 1, int(0.99 * len(gaps)))],
                                "max": gaps[-1]} if gaps else None,
        }

    def _rewrites(self) -> int | None:
        return len(self._state.rewrites)

    def _answer_seen(self, answer: Answer, request: Request | None) -> None:
        self._state.answers.append(answer)
        asyncio.get_running_loop().call_soon(self._notify)

    def _notify(self) -> None:
        async def notify():
            async with self._answered:
                self._answered.notify_all()

        asyncio.ensure_future(notify())


class MockPlc(_PlcSide):
    """The PLC's side of the handshake, on a pymodbus server bound to `host` (127.0.0.1)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0, *, word_order: str = "ABCD", command_base: int = 0,
                 result_base: int = 100, registers: int | None = None, auto_idle: bool = True, keep_writes: int = 100_000):
        if word_order not in WORD_ORDERS:
            raise ValueError(f"word order {word_order!r} is not one of {', '.join(WORD_ORDERS)}")
        blocks = sorted([(command_base, COMMAND_WORDS), (result_base, RESULT_WORDS)])
        if blocks[0][0] < 0 or blocks[0][0] + blocks[0][1] > blocks[1][0]:
            raise ValueError(f"command block {command_base}..{command_base + COMMAND_WORDS - 1} and result block "
                             f"{result_base}..{result_base + RESULT_WORDS - 1} overlap or are negative")
        self.registers_count = registers or blocks[1][0] + blocks[1][1]
        if self.registers_count < blocks[1][0] + blocks[1][1] or self.registers_count > 65536:
            raise ValueError(f"{self.registers_count} registers do not hold both blocks (or exceed 65536)")
        self.host, self.word_order = host, word_order
        self.command_base, self.result_base = command_base, result_base
        self.auto_idle, self.keep_writes = auto_idle, keep_writes
        self._port = port
        self._server: ModbusTcpServer | None = None
        self._regs: list[int] = [0] * self.registers_count
        self._init_side()

    # -- lifecycle ---------------------------------------------------------------------

    async def start(self) -> None:
        """Starts serving; after a stop() it serves again on the same port with the same registers."""
        if self._server is not None:
            raise RuntimeError("the mock PLC is already running")
        device = SimDevice(0, simdata=[SimData(0, count=self.registers_count, values=0, datatype=DataType.REGISTERS)],
                           action=self._on_access)
        server = ModbusTcpServer(device, address=(self.host, self._port))
        # pymodbus keeps the register image in its runtime block ("x": shared registers);
        # replace its list by ours so the image survives a restart and the mock reads it directly.
        runtime = server.context.devices[0]
        start, size, _, flags = runtime.block["x"]
        runtime.block["x"] = (start, size, self._regs + [0] * (size - len(self._regs)), flags)
        self._regs = runtime.block["x"][2]
        await server.serve_forever(background=True)
        self._server = server
        self._port = server.transport.sockets[0].getsockname()[1]
        if self._answered is None:
            self._answered = asyncio.Condition()

    async def stop(self) -> None:
        """Stops serving and drops every connection (as a PLC switched off would)."""
        if self._server is not None:
            server, self._server = self._server, None
            await server.shutdown()

    async def __aenter__(self) -> "MockPlc":
        await self.start()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.stop()

    @property
    def port(self) -> int:
        return self._port

    @property
    def running(self) -> bool:
        return self._server is not None

    # -- the PLC's actions -------------------------------------------------------------

    def _put_command(self, words: list[int]) -> None:
        self._regs[self.command_base : self.command_base + COMMAND_WORDS] = words

    def set_idle(self) -> None:
        self._regs[self.command_base] = COMMAND_IDLE

    # -- what the PLC sees -------------------------------------------------------------

    def registers(self, address: int, count: int) -> list[int]:
        return list(self._regs[address : address + count])

    def result(self) -> Result:
        return Result.decode(self.registers(self.result_base, RESULT_WORDS), self.word_order)

    def command_block(self) -> tuple[int, int, list[float]]:
        regs = self.registers(self.command_base, COMMAND_WORDS)
        return regs[0], regs[1], unpack_float32(regs[2:], self.word_order)

    @property
    def writes(self) -> list[Write]:
        return list(self._state.writes)

    # -- recording -----------------------------------------------------------------------

    async def _on_access(self, func_code, start_address, address, count, registers, set_values):
        """pymodbus calls this before it applies a request; writes are recorded and decoded."""
        if func_code not in _WRITE_CODES or set_values is None:
            return None
        values = [int(v) for v in set_values]
        now = time.monotonic()
        st = self._state
        write = Write(now, address, values)
        st.writes.append(write)
        del st.writes[: -self.keep_writes]
        rb = self.result_base
        covers = lambda reg: address <= rb + reg < address + len(values)  # noqa: E731
        after = list(registers[rb : rb + RESULT_WORDS])
        for i, v in enumerate(values):
            if 0 <= address + i - rb < RESULT_WORDS:
                after[address + i - rb] = v
        if covers(3) and (not st.heartbeats or st.heartbeats[-1][1] != after[3]):
            st.heartbeats.append((now, after[3]))
        if covers(1):
            if after[1] != registers[rb + 1]:
                request = st.requests.get(after[1])
                self._answer_seen(Answer(
                    request_id=after[1], answered_at=now, result=Result.decode(after, self.word_order),
                    requested_at=request.issued_at if request else None, atomic=covers(0),
                    fresh=request is not None and st.data_written_at >= request.issued_at), request)
                if self.auto_idle and request is not None and self._regs[self.command_base + 1] == after[1]:
                    self._regs[self.command_base] = COMMAND_IDLE
            else:
                st.rewrites.append(write)
        if any(covers(r) for r in range(4, RESULT_WORDS)):
            st.data_written_at = now
        return None


class MockPlcClient(_PlcSide):
    """The PLC's side for the daemon's server mode: a pymodbus client that writes the command
    block into the daemon's server and polls its result block every `poll_s`, as a PLC
    program polling the PC does. Same actions and report as MockPlc, judged from what the
    polls see: an answer is a poll showing a new acknowledged id; it is non-atomic when that
    poll still shows busy (status and id not written together), stale when it is valid but
    its values are those polled before the request was issued (so give successive requests
    different commanded poses); rewrites are not observable (None). stop() drops the
    connection (the PLC gone), start() connects again."""

    def __init__(self, host: str = "127.0.0.1", port: int = 502, *, word_order: str = "ABCD", command_base: int = 0,
                 result_base: int = 100, unit: int = 1, poll_s: float = 0.005, auto_idle: bool = True, timeout_s: float = 1.0):
        if word_order not in WORD_ORDERS:
            raise ValueError(f"word order {word_order!r} is not one of {', '.join(WORD_ORDERS)}")
        self.host, self.port, self.word_order, self.unit = host, port, word_order, unit
        self.command_base, self.result_base, self.poll_s, self.auto_idle, self.timeout_s = command_base, result_base, poll_s, auto_idle, timeout_s
        self._init_side()
        self._client = None
        self._task: asyncio.Task | None = None
        self._outbox: list[list[int]] = []
        self._last: list[int] | None = None  # the result block of the last poll
        self._values_at_issue: dict[int, list[int]] = {}
        self.poll_errors = 0

    async def start(self) -> None:
        """Connects (ConnectionError if the daemon's server does not answer) and starts polling."""
        from pymodbus.client import AsyncModbusTcpClient

        if self._task is not None:
            raise RuntimeError("the mock PLC client is already running")
        client = AsyncModbusTcpClient(self.host, port=self.port, timeout=self.timeout_s, retries=0, reconnect_delay=0)
        if not await client.connect():
            client.close()
            raise ConnectionError(f"mock PLC client: no Modbus server at {self.host}:{self.port}")
        self._client = client
        if self._answered is None:
            self._answered = asyncio.Condition()
        self._task = asyncio.create_task(self._poll(), name="mock-plc-client")

    async def stop(self) -> None:
        if self._task is not None:
            task, self._task = self._task, None
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
        if self._client is not None:
            self._client.close()
            self._client = None

    async def __aenter__(self) -> "MockPlcClient":
        await self.start()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.stop()

    @property
    def running(self) -> bool:
        return self._task is not None

    def _put_command(self, words: list[int]) -> None:
        self._outbox.append(words)  # sent by the poll loop before its next read

    def set_idle(self) -> None:
        self._outbox.append([COMMAND_IDLE])

    def result(self) -> Result:
        """The result block as the last poll read it."""
        return Result.decode(self._last or [0] * RESULT_WORDS, self.word_order)

    def _rewrites(self) -> None:
        return None

    async def _poll(self) -> None:
        from pymodbus.exceptions import ModbusException

        while self._task is not None:  # stop() clears it: the loop ends even if pymodbus swallowed the cancel
            try:
                while self._outbox:
                    words = self._outbox[0]
                    if len(words) > 1:
                        request = self._state.requests.get(words[1])
                        if request is not None:
                            request.issued_at = time.monotonic()
                            self._values_at_issue[words[1]] = (self._last or [0] * RESULT_WORDS)[4:]
                    await self._call(self._client.write_registers(self.command_base, words, device_id=self.unit))
                    self._outbox.pop(0)
                rr = await self._call(self._client.read_holding_registers(self.result_base, count=RESULT_WORDS, device_id=self.unit))
                self._seen(list(rr.registers), time.monotonic())
            except (ModbusException, OSError, asyncio.TimeoutError):
                self.poll_errors += 1  # the daemon is gone: keep trying, as a PLC does
                if not self._client.connected:
                    await asyncio.sleep(0.05)
                    await self._client.connect()
            await asyncio.sleep(self.poll_s)

    async def _call(self, coro):
        from pymodbus.exceptions import ModbusException

        async with asyncio.timeout(self.timeout_s * 2):
            rr = await coro
        if rr.isError():
            raise ModbusException(f"mock PLC client: {rr}")
        return rr

    def _seen(self, regs: list[int], now: float) -> None:
        st, last = self._state, self._last
        self._last = regs
        if not st.heartbeats or st.heartbeats[-1][1] != regs[3]:
            st.heartbeats.append((now, regs[3]))
        if last is None or regs[1] == last[1]:
            return
        result = Result.decode(regs, self.word_order)
        request = st.requests.get(regs[1])
        before = self._values_at_issue.pop(regs[1], None)
        self._answer_seen(Answer(request_id=regs[1], answered_at=now, result=result,
                                 requested_at=request.issued_at if request else None, atomic=not result.busy,
                                 fresh=request is not None and not (result.valid and before == regs[4:])), request)
        if self.auto_idle and request is not None:
            self._outbox.append([COMMAND_IDLE])


async def _run(args) -> dict:
    plc = MockPlc(args.host, args.port, word_order=args.word_order, command_base=args.command_base, result_base=args.result_base)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    async with plc:
        print(json.dumps({"listening": f"{plc.host}:{plc.port}", "word_order": plc.word_order,
                          "command_base": plc.command_base, "result_base": plc.result_base}), flush=True)
        sent = 0
        while not stop.is_set() and (args.count == 0 or sent < args.count):
            if args.rate_hz <= 0:
                await stop.wait()
                break
            rid = plc.request(args.pose)
            sent += 1
            try:
                answer = await plc.wait_answer(rid, timeout_s=args.answer_timeout_s)
                if not args.quiet:
                    print(json.dumps({"request_id": rid, "latency_ms": round(answer.latency_s * 1e3, 3),
                                      "result": asdict(answer.result)}), flush=True)
            except TimeoutError as exc:
                print(json.dumps({"request_id": rid, "missed": str(exc)}), flush=True)
            try:
                async with asyncio.timeout(1.0 / args.rate_hz):
                    await stop.wait()
            except TimeoutError:
                pass
        return plc.report()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m photopose_mocks.plc", description=__doc__.split("\n\n")[0])
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=1502, help="0: any free port (printed on start)")
    p.add_argument("--word-order", default="ABCD", choices=WORD_ORDERS)
    p.add_argument("--command-base", type=int, default=0)
    p.add_argument("--result-base", type=int, default=100)
    p.add_argument("--rate-hz", type=float, default=0.0, help="issue measure requests at this rate (0: only serve)")
    p.add_argument("--count", type=int, default=0, help="stop after this many requests (0: until SIGINT/SIGTERM)")
    p.add_argument("--pose", type=float, nargs=6, default=[0.0] * 6, metavar=("X", "Y", "Z", "OMEGA", "PHI", "KAPPA"))
    p.add_argument("--answer-timeout-s", type=float, default=2.0)
    p.add_argument("--quiet", action="store_true", help="print only the final report")
    args = p.parse_args(argv)
    report = asyncio.run(_run(args))
    print(json.dumps({"report": report}), flush=True)
    return 0 if not (report["missed"] or report["duplicated"] or report["unexpected"]) else 1


if __name__ == "__main__":
    sys.exit(main())
