"""The daemon's asyncio loop: poll the PLC, measure on request (or continuously), publish.

Threads: Modbus calls run on one thread (in order), camera calls on another, measurements
on a third (the core releases the GIL), diagnostics and status images on a fourth, so the
loop keeps polling meanwhile. The heartbeat has a thread of its own that writes only its
register (+3) through the thread-safe PLC link: neither the loop nor the compute path can
hold it up, only the one Modbus request in flight.

The PLC's result block always mirrors `_header()` and the last published values: every
status write (+0..+2) first flushes values waiting to be written (`_sync`), so the PLC never
sees a new acknowledged id beside old values.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from photopose import Pose
from photopose.daemon.measure import Outcome
from photopose.daemon.registers import COMMAND_LEN, HEADER_LEN, STATUS_LEN, Command, ErrorCode, Header, RegisterMap, Status
from photopose.drivers.camera import CameraError
from photopose.drivers.modbus import ModbusError

log = logging.getLogger("photopose.daemon")

_PLC_ERRORS = (ModbusError, OSError)
# Timeouts use `async with asyncio.timeout()`, never asyncio.wait_for: in Python 3.11,
# wait_for drops a cancellation that arrives as its awaitable completes, so a task cancelled
# at that moment (the stream loop on stop) runs on and the stop waits for it forever. The
# loops also end on `_stopping`, in case a driver's own wait_for swallows the cancellation.
HEARTBEAT_S = 0.05  # well inside the 200 ms the PLC may rely on, even on a loaded PC
SHUTDOWN_S = 5.0  # the longest a stop waits for one link to close or one worker to finish


@dataclass
class Settings:
    regmap: RegisterMap
    poll_s: float = 0.02
    mode: str = "request"
    grab_timeout_s: float = 1.0
    measure_timeout_s: float = 2.0
    prior_max_age_s: float = 10.0
    prior_max_mm: float = 50.0
    prior_max_deg: float = 5.0
    reconnect_max_s: float = 5.0
    tracker_point: str = "CP1"
    tracker_required: bool = False
    tracker_timeout_s: float = 2.0

    @classmethod
    def from_config(cls, config) -> "Settings":
        p, d, t = config.plc, config.daemon, config.tracker
        return cls(RegisterMap.from_plc(p), p["poll_ms"] / 1e3, d["mode"],
                   config.camera["timeout_ms"] / 1e3, d["measure_timeout_ms"] / 1e3, d["prior_max_age_s"],
                   d["prior_max_mm"], d["prior_max_deg"], d["reconnect_max_s"], t["point"], t["required"], t["timeout_ms"] / 1e3)


class Backoff:
    def __init__(self, first_s: float, max_s: float):
        self.first, self.max, self.next_s = first_s, max_s, first_s

    def __call__(self) -> float:
        delay, self.next_s = self.next_s, min(self.next_s * 2, self.max)
        return delay

    def reset(self) -> None:
        self.next_s = self.first


class Heartbeat:
    """A thread adding 1 to the heartbeat register (+3) every `period_s` while `enabled()`.
    `write(addr, values)` is the PLC link's; a failure goes to `on_error(exc)` (called on
    the thread: it must be thread-safe) and the next beat waits until enabled again."""

    def __init__(self, write, addr: int, period_s: float, enabled, on_error):
        self.write, self.addr, self.period_s, self.enabled, self.on_error = write, addr, period_s, enabled, on_error
        self.value = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="photopose-heartbeat", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(SHUTDOWN_S)

    def _run(self) -> None:
        next_t = time.monotonic()
        while True:
            # A fixed schedule, not sleep(period) after the write: a slow write does not add up.
            next_t = max(next_t + self.period_s, time.monotonic())
            if self._stop.wait(next_t - time.monotonic()):
                return
            if not self.enabled():
                continue
            self.value = (self.value + 1) & 0xFFFF
            try:
                self.write(self.addr, [self.value])
            except _PLC_ERRORS as e:
                self.on_error(e)


class Daemon:
    """`plc` has connect/close/read_holding/write_holding (photopose.drivers.modbus.ModbusClient),
    `source` is a photopose.drivers.camera.FrameSource (opened by the daemon), `measurer` has
    measure(image, commanded, prior) -> Outcome; `diagnostics` (optional) has save(frame, outcome, info)."""

    def __init__(self, settings: Settings, plc, source, measurer, diagnostics=None, status_addr: tuple[str, int] | None = None,
                 tracker=None, config_error: str = ""):
        self.s = settings
        # A bad configuration (apart from [plc]): the daemon only tells the PLC, fault and error 5
        # and every request answered with 5; no camera is opened (source and measurer unused).
        self.config_error = config_error
        self.tracker = tracker  # photopose.drivers.tracker.TrackerSource, optional
        self._tracker_tasks: set[asyncio.Task] = set()
        self.status_addr = status_addr
        self.status_port: int | None = None
        self.plc, self.source, self.measurer, self.diagnostics = plc, source, measurer, diagnostics
        self._plc_exec = ThreadPoolExecutor(1, thread_name_prefix="photopose-plc")
        self._cam_exec = ThreadPoolExecutor(1, thread_name_prefix="photopose-camera")
        self._work_exec = ThreadPoolExecutor(1, thread_name_prefix="photopose-measure")
        self.aux_exec = ThreadPoolExecutor(1, thread_name_prefix="photopose-aux")
        self._lock: asyncio.Lock | None = None
        # state mirrored in the PLC's result block
        self.ack_id = 0
        self.busy = False
        self.result_valid = False
        self.out_of_tolerance = False
        self.latched_error = ErrorCode.NONE
        self.camera_error = ErrorCode.CAMERA  # until the camera is open
        self._heartbeat: Heartbeat | None = None
        self._pending_values: list[int] | None = None
        # link and bookkeeping
        self.plc_up = False
        self._ack_known = False
        self._last_request_id: int | None = None
        self.commanded: np.ndarray | None = None
        self._last_good: tuple[Pose, Pose, float] | None = None  # W_from_P, W_from_M, monotonic s
        self._camera_task: asyncio.Task | None = None
        self._request_task: asyncio.Task | None = None
        self.stats = collections.Counter()
        self.latency_ms: collections.deque = collections.deque(maxlen=1000)
        self.history: collections.deque = collections.deque(maxlen=1000)  # (ok, error, latency_ms, timing_ms) per answer
        self.last: dict = {}
        self.last_frame = None  # (image, detections) of the last measured frame, for the status page
        self.started = time.time()
        self._stopping = False

    @property
    def heartbeat(self) -> int:
        return self._heartbeat.value if self._heartbeat is not None else 0

    # -- the PLC's view ----------------------------------------------------------------
    def device_error(self) -> ErrorCode:
        if self.config_error:
            return ErrorCode.CONFIGURATION
        if self.camera_error:
            return self.camera_error
        if self.s.tracker_required and not (self.tracker is not None and self.tracker.connected):
            return ErrorCode.TRACKER
        return ErrorCode.NONE

    def _header(self) -> Header:
        err = self.device_error() or self.latched_error
        status = Status(0)
        if self.busy:
            status |= Status.BUSY
        elif not self.device_error():
            status |= Status.READY
        if self.result_valid:
            status |= Status.RESULT_VALID
            if self.out_of_tolerance:
                status |= Status.OUT_OF_TOLERANCE
        if err:
            status |= Status.FAULT
        return Header(status, self.ack_id, ErrorCode(err), self.heartbeat)

    async def _plc_call(self, method: str, *args):
        if getattr(self.plc, "local", False):  # server mode: a copy into our own register image
            return getattr(self.plc, method)(*args)
        return await asyncio.get_running_loop().run_in_executor(self._plc_exec, getattr(self.plc, method), *args)

    def _status_regs(self, header: Header) -> list[int]:
        return self.s.regmap.encode_header(header)[:STATUS_LEN]  # +3, the heartbeat, is its thread's

    async def _sync(self, gone: bool = False) -> bool:
        """Writes waiting values, then status, acknowledged id and error in one write; `gone`
        (the daemon stopping) without READY and BUSY. False if the link is down (the poll loop
        reconnects and syncs again)."""
        if not self.plc_up:
            return False
        async with self._lock:
            try:
                if self._pending_values is not None:
                    await self._plc_call("write_holding", self.s.regmap.values_addr, self._pending_values)
                    self._pending_values = None
                h = self._header()
                if gone:
                    h = Header(h.status & ~(Status.READY | Status.BUSY), h.ack_id, h.error, h.heartbeat)
                await self._plc_call("write_holding", self.s.regmap.header_addr, self._status_regs(h))
                return True
            except _PLC_ERRORS as e:
                self._plc_lost(e)
                return False

    def _plc_lost(self, e: Exception) -> None:
        if self.plc_up:
            log.warning("PLC link lost: %s", e, extra={"event": "plc_lost"})
            self.stats["plc_lost"] += 1
        self.plc_up = False

    # -- tasks ------------------------------------------------------------------------
    async def run(self, stop: asyncio.Event, ready: asyncio.Event | None = None) -> None:
        """Runs until `stop` is set, then leaves the PLC a status without READY and closes everything."""
        from photopose.daemon.statuspage import StatusServer

        self._lock = asyncio.Lock()
        server = None
        if self.status_addr is not None:
            try:
                server = StatusServer(self, *self.status_addr)
                self.status_port = await server.start()
            except OSError as e:  # measuring matters more than the page
                log.error("status page on %s:%d not available: %s", *self.status_addr, e)
                server = None
        loop = asyncio.get_running_loop()
        self._heartbeat = Heartbeat(self.plc.write_holding, self.s.regmap.header_addr + 3, HEARTBEAT_S, lambda: self.plc_up,
                                    lambda e: loop.call_soon_threadsafe(self._plc_lost, e))
        self._heartbeat.start()
        tasks = [asyncio.create_task(self._plc_loop(), name="plc")]
        if not self.config_error:
            self._camera_task = asyncio.create_task(self._open_camera(), name="camera")
        if self.s.mode == "continuous":
            tasks.append(asyncio.create_task(self._stream_loop(), name="stream"))
        if self.tracker is not None:
            tasks.append(asyncio.create_task(self._tracker_loop(), name="tracker"))
        if ready is not None:
            ready.set()
        try:
            await stop.wait()
        finally:
            self._stopping = True  # every loop ends; a camera lost from now on is not reopened
            if self._camera_task is not None:
                tasks.append(self._camera_task)
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            if self._request_task is not None:
                # A request being answered is finished (or runs into its timeouts) first.
                done, _ = await asyncio.wait([self._request_task], timeout=self.s.grab_timeout_s + self.s.measure_timeout_s + 2)
                if not done:
                    self._request_task.cancel()
                    await asyncio.gather(self._request_task, return_exceptions=True)
            for t in self._tracker_tasks:
                t.cancel()
            await asyncio.gather(*self._tracker_tasks, return_exceptions=True)
            if self.tracker is not None:
                try:
                    async with asyncio.timeout(SHUTDOWN_S):
                        await self.tracker.close()
                except TimeoutError:
                    log.warning("closing the tracker took longer than %.0f s", SHUTDOWN_S)
            if server is not None:
                await server.close()
            await self._shutdown()

    async def _shutdown(self) -> None:
        self._heartbeat.stop()  # before the last status write: a stopped daemon does not beat
        try:  # tell the PLC we are gone: no READY, heartbeat stops
            async with asyncio.timeout(4.0):
                await self._sync(gone=True)
        except TimeoutError:
            pass
        loop = asyncio.get_running_loop()
        links = [(self._plc_exec, self.plc.close)] + ([(self._cam_exec, self.source.close)] if self.source is not None else [])
        for ex, fn in links:
            try:
                async with asyncio.timeout(SHUTDOWN_S):
                    await loop.run_in_executor(ex, fn)
            except Exception as e:  # closing is best effort; the process is ending
                log.warning("closing %s: %s", fn, e)
        # Bounded: a worker stuck in a driver call must not hang the stop. The executors are
        # shut down on plain threads, never on the loop's default executor, which asyncio.run
        # joins without a limit.
        for ex in (self._plc_exec, self._cam_exec, self._work_exec, self.aux_exec):
            joiner = threading.Thread(target=ex.shutdown, kwargs={"wait": True, "cancel_futures": True}, daemon=True)
            joiner.start()
            deadline = time.monotonic() + SHUTDOWN_S
            while joiner.is_alive() and time.monotonic() < deadline:
                await asyncio.sleep(0.01)
            if joiner.is_alive():
                log.error("a worker thread is still busy after %.0f s; stopping without it", SHUTDOWN_S)
        log.info("stopped", extra={"event": "stopped"})

    async def _connect_plc(self) -> None:
        await self._plc_call("close")
        await self._plc_call("connect")
        if not self._ack_known:
            # The PLC's memory says what was answered last, so a restart answers nothing twice.
            regs = await self._plc_call("read_holding", self.s.regmap.header_addr, HEADER_LEN)
            self.ack_id = regs[1]
            self._ack_known = True
        self.plc_up = True
        log.info("PLC connected", extra={"event": "plc_connected"})

    async def _plc_loop(self) -> None:
        backoff = Backoff(0.1, self.s.reconnect_max_s)
        regmap = self.s.regmap
        while not self._stopping:
            if not self.plc_up:
                try:
                    await self._connect_plc()
                except _PLC_ERRORS as e:
                    delay = backoff()
                    # A PLC not there yet is routine; our own server unable to listen is not.
                    level = logging.WARNING if getattr(self.plc, "local", False) else logging.DEBUG
                    log.log(level, "PLC connect failed (%s), retry in %.1f s", e, delay, extra={"event": "plc_connect_failed"})
                    await asyncio.sleep(delay)
                    continue
                backoff.reset()
                await self._sync()
            try:
                regs = await self._plc_call("read_holding", regmap.command_base, COMMAND_LEN)
            except _PLC_ERRORS as e:
                self._plc_lost(e)
                continue
            seen_ns = time.perf_counter_ns()
            request = regmap.decode_request(regs)
            self.commanded = request.commanded
            if self._is_new(request):
                self._request_task = asyncio.create_task(self._answer(request, seen_ns))
            await asyncio.sleep(self.s.poll_s)

    def _is_new(self, request) -> bool:
        if request.command == Command.IDLE or (self._request_task is not None and not self._request_task.done()):
            return False
        if self.s.mode == "continuous":
            # The acknowledged id counts results here; only a reset is taken, once per id.
            new = request.command == Command.RESET and request.request_id != self._last_request_id
            self._last_request_id = request.request_id
            return new
        return request.request_id != self.ack_id

    # -- answering --------------------------------------------------------------------
    async def _answer(self, request, seen_ns: int) -> None:
        if request.command == Command.RESET:
            self.latched_error = ErrorCode.NONE
            if self.s.mode != "continuous":  # an answer like any other: NaN values, then the id
                self._publish(Outcome(False), request.request_id)
            await self._sync()
            log.info("fault reset", extra={"event": "reset", "request_id": request.request_id})
            return
        self.busy, self.result_valid = True, False
        # Busy goes out while the frame is taken: the answer's writes queue behind it (one
        # PLC thread, a FIFO lock), so the order on the wire stays busy, values, id.
        busy_written = asyncio.create_task(self._sync())
        tracked = None
        if request.command == Command.MEASURE:
            if self.tracker is not None and self.tracker.connected and not self.device_error():
                # measured while the frame is taken, judged after the answer: no latency added
                tracked = asyncio.create_task(self.tracker.measure(self.s.tracker_point, timeout_s=self.s.tracker_timeout_s))
            outcome = await self._measure(request.commanded)
        else:
            outcome = Outcome.failed(ErrorCode.UNKNOWN_COMMAND, f"unknown command {request.command}")
        await busy_written
        self._publish(outcome, request.request_id)
        self.busy = False
        written = await self._sync()
        latency_ms = (time.perf_counter_ns() - seen_ns) / 1e6
        self._record(outcome, request.request_id, latency_ms if written else None)
        if tracked is not None:
            task = asyncio.create_task(self._tracker_check(tracked, outcome, request.request_id))
            self._tracker_tasks.add(task)
            task.add_done_callback(self._tracker_tasks.discard)

    def _publish(self, outcome: Outcome, ack_id: int) -> None:
        """Sets the state of an answer; the next _sync writes its values, then its header."""
        self._pending_values = self.s.regmap.encode_values(outcome.values)
        self.ack_id = ack_id & 0xFFFF
        self.result_valid = outcome.ok
        self.out_of_tolerance = outcome.out_of_tolerance
        if outcome.ok:
            self.latched_error = ErrorCode.NONE
        elif outcome.error != self.device_error():
            self.latched_error = outcome.error

    def _record(self, outcome: Outcome, ack_id: int, latency_ms: float | None) -> None:
        self.stats["answered"] += 1
        self.stats["ok" if outcome.ok else f"error_{int(outcome.error)}"] += 1
        if latency_ms is not None:
            self.latency_ms.append(latency_ms)
        self.history.append((outcome.ok, int(outcome.error), latency_ms, outcome.timing_ms))
        self.last = {"request_id": ack_id, "ok": outcome.ok, "error": int(outcome.error), "reason": outcome.reason,
                     "pose": outcome.values.pose.tolist(), "correction": outcome.values.correction.tolist(),
                     "rms_px": outcome.values.rms_px, "n_points": outcome.values.n_points,
                     "sigma_xyz_mm": outcome.values.sigma_xyz_mm.tolist(), "out_of_tolerance": outcome.out_of_tolerance,
                     "latency_ms": latency_ms, "timing_ms": outcome.timing_ms, "time": time.time()}
        level = logging.INFO if outcome.ok else logging.WARNING
        log.log(level, "answered %d: %s", ack_id, "ok" if outcome.ok else f"error {int(outcome.error)} ({outcome.reason})",
                extra={"event": "answer", **{k: v for k, v in self.last.items() if k != "time"}})

    def _prior(self, commanded: np.ndarray | None) -> Pose | None:
        """The last measured camera pose, when it is recent and the commanded pose (if any)
        is near it: the robot has not moved far, so it starts the resection close."""
        if self._last_good is None:
            return None
        W_from_P, W_from_M, t = self._last_good
        if time.monotonic() - t > self.s.prior_max_age_s:
            return None
        if commanded is not None and np.isfinite(commanded).all():
            from photopose.pipeline import correction

            d = correction(W_from_M, Pose.from_opk(*commanded), self.s.prior_max_mm, self.s.prior_max_deg)
            if not d.in_tolerance:
                return None
        return W_from_P

    async def _measure(self, commanded: np.ndarray | None) -> Outcome:
        """Trigger, grab, compute. Never raises: every failure is an Outcome with its code."""
        if err := self.device_error():
            why = {ErrorCode.CONFIGURATION: f"bad configuration: {self.config_error}", ErrorCode.CAMERA: "camera not available"}
            return Outcome.failed(err, why.get(err, "tracker not connected"))
        loop = asyncio.get_running_loop()
        t0 = time.perf_counter()
        try:
            frame = await loop.run_in_executor(self._cam_exec, self._grab, commanded)
        except TimeoutError as e:
            return Outcome.failed(ErrorCode.TIMEOUT, f"no frame within {self.s.grab_timeout_s:.3f} s: {e}")
        except CameraError as e:
            self._camera_lost(e)
            return Outcome.failed(ErrorCode.CAMERA, f"camera: {e}")
        except Exception as e:  # e.g. a recorded file that does not decode: this frame failed, not the link
            log.warning("grab failed: %s", e, extra={"event": "grab_failed"})
            return Outcome.failed(ErrorCode.CAMERA, f"grab failed: {e}")
        grab_ms = (time.perf_counter() - t0) * 1e3
        if frame.status == "timeout":
            return Outcome.failed(ErrorCode.TIMEOUT, f"no frame within {self.s.grab_timeout_s:.3f} s")
        if frame.status != "ok" or frame.image is None:
            # an incomplete frame is never measured; the link itself is still up
            why = getattr(frame, "info", {}).get("reason")
            return Outcome.failed(ErrorCode.CAMERA, f"frame {frame.frame_id} {frame.status}" + (f": {why}" if why else ""))
        image = frame.image
        prior = self._prior(commanded)
        try:
            async with asyncio.timeout(self.s.measure_timeout_s):
                outcome = await loop.run_in_executor(self._work_exec, self.measurer.measure, image, commanded, prior)
        except TimeoutError:
            return Outcome.failed(ErrorCode.TIMEOUT, f"measurement took longer than {self.s.measure_timeout_s:.3f} s")
        except Exception as e:  # a bug must become a fault the PLC sees, not a dead loop
            log.exception("measurement raised")
            outcome = Outcome.failed(ErrorCode.INTERNAL, f"{type(e).__name__}: {e}")
        outcome.timing_ms["grab"] = grab_ms
        self.last_frame = (image, outcome.detections, getattr(frame, "frame_id", None))
        if outcome.ok:
            self._last_good = (outcome.W_from_P, outcome.W_from_M, time.monotonic())
        elif self.diagnostics is not None:
            self.stats["diagnostics_saved"] += 1
            info = {"frame_id": getattr(frame, "frame_id", None), "commanded": None if commanded is None else commanded.tolist()}
            loop.run_in_executor(self.aux_exec, self.diagnostics.save, image, outcome, info)
        return outcome

    def _grab(self, commanded: np.ndarray | None):
        if hasattr(self.source, "set_commanded"):  # the simulated cell renders from the commanded pose
            self.source.set_commanded(commanded)
        return self.source.grab(timeout_s=self.s.grab_timeout_s)

    async def _stream_loop(self) -> None:
        """Continuous mode: measure back to back at camera rate, each result acknowledged
        with the next sequence number in the acknowledged-id register."""
        seq = self.ack_id
        while not self._stopping:
            if self.device_error() or not self.plc_up:
                await asyncio.sleep(0.05)
                continue
            t0 = time.perf_counter_ns()
            outcome = await self._measure(self.commanded)
            seq = (seq + 1) & 0xFFFF
            if self.result_valid:  # result valid drops while the values change under it
                self.result_valid = False
                await self._sync()
            self._publish(outcome, seq)
            written = await self._sync()
            self._record(outcome, seq, (time.perf_counter_ns() - t0) / 1e6 if written else None)

    # -- camera -----------------------------------------------------------------------
    def _camera_lost(self, e: Exception) -> None:
        log.warning("camera lost: %s", e, extra={"event": "camera_lost"})
        self.stats["camera_lost"] += 1
        self.camera_error = ErrorCode.CAMERA
        self.latched_error = ErrorCode.CAMERA  # stays until a reset or a good measurement
        if not self._stopping and (self._camera_task is None or self._camera_task.done()):
            self._camera_task = asyncio.create_task(self._open_camera(), name="camera")

    async def _open_camera(self) -> None:
        loop = asyncio.get_running_loop()
        backoff = Backoff(0.2, self.s.reconnect_max_s)
        await self._sync()
        while not self._stopping:
            try:
                await loop.run_in_executor(self._cam_exec, self.source.close)
                await loop.run_in_executor(self._cam_exec, self.source.open)
                break
            except Exception as e:  # CameraError, or InputError from a files source: retry either way
                delay = backoff()
                log.warning("camera open failed (%s), retry in %.1f s", e, delay, extra={"event": "camera_open_failed"})
                await asyncio.sleep(delay)
        else:  # stopping: the camera was not opened
            return
        self.camera_error = ErrorCode.NONE
        log.info("camera open", extra={"event": "camera_open"})
        await self._sync()

    # -- tracker ----------------------------------------------------------------------
    async def _tracker_loop(self) -> None:
        """Opens the tracker with back-off; the source then reconnects by itself, and this
        loop tells the PLC when a required tracker comes and goes."""
        from photopose.drivers.tracker import TrackerError

        backoff = Backoff(0.2, self.s.reconnect_max_s)
        while not self._stopping:
            try:
                await self.tracker.open()
                break
            except (TrackerError, OSError) as e:
                delay = backoff()
                log.warning("tracker open failed (%s), retry in %.1f s", e, delay, extra={"event": "tracker_open_failed"})
                await asyncio.sleep(delay)
        was = None
        while not self._stopping:
            now = self.tracker.connected
            if now != was:
                log.log(logging.INFO if now else logging.WARNING, "tracker %s", "connected" if now else "link lost",
                        extra={"event": "tracker_connected" if now else "tracker_lost"})
                if not now:
                    self.stats["tracker_lost"] += 1
                was = now
                await self._sync()
            await asyncio.sleep(HEARTBEAT_S)

    async def _tracker_check(self, tracked: asyncio.Task, outcome: Outcome, request_id: int) -> None:
        """The tracker's reflector at M's origin against the answer's position: an independent
        check, logged and shown on the status page (the PLC's answer does not wait for it)."""
        from photopose.drivers.tracker import TrackerError

        try:
            point = await tracked
        except (TrackerError, TimeoutError) as e:  # asyncio.TimeoutError is TimeoutError (3.11+)
            self.stats["tracker_errors"] += 1
            log.warning("tracker check of %d failed: %s", request_id, e, extra={"event": "tracker_failed"})
            return
        entry = {"request_id": request_id, "point": point.name, "xyz": list(point.xyz), "sigma": list(point.sigma)}
        if outcome.ok:
            entry["diff_mm"] = float(np.linalg.norm(np.array(point.xyz) - outcome.W_from_M.t))
        if self.last.get("request_id") == request_id:
            self.last["tracker"] = entry
        log.info("tracker check of %d: %s", request_id, f"{entry['diff_mm']:.4f} mm" if "diff_mm" in entry else "no pose",
                 extra={"event": "tracker_check", **entry})

    # -- status -----------------------------------------------------------------------
    def snapshot(self) -> dict:
        h = self._header()
        lat = np.array(self.latency_ms) if self.latency_ms else np.zeros(0)
        pct = {f"p{q}": float(np.percentile(lat, q)) for q in (50, 90, 99)} if lat.size else {}
        return {"status_bits": int(h.status), "status": [s.name.lower() for s in Status if s in h.status],
                "error": int(h.error), "error_name": ErrorCode(h.error).name.lower(), "ack_id": h.ack_id,
                "heartbeat": h.heartbeat, "mode": self.s.mode, "plc_connected": self.plc_up,
                "plc_clients": getattr(self.plc, "clients", None),  # server mode: PLC connections open
                "camera_ok": not self.camera_error, "uptime_s": time.time() - self.started,
                "tracker_connected": None if self.tracker is None else self.tracker.connected,
                "counters": dict(self.stats), "latency_ms": {"n": int(lat.size), **pct}, "last": json_clean(self.last),
                "status_port": self.status_port}


def json_clean(v):
    """NaN and infinities become null, numpy scalars plain numbers: the snapshot is strict JSON."""
    if isinstance(v, dict):
        return {k: json_clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_clean(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return float(v) if np.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v
