"""In-process fakes for the daemon's tests: a PLC register bank and a frame source, with the
interfaces of photopose.drivers.modbus.ModbusClient and photopose.drivers.camera.FrameSource."""

from __future__ import annotations

import threading

import numpy as np

from photopose.drivers.camera import CameraError
from photopose.drivers.modbus import ModbusError


# The heartbeat's 200 ms goal is measured by bench/bench_daemon_heartbeat.py under load; a
# test only checks that it never stalls, since a shared CI machine can hold a thread for
# hundreds of milliseconds (0.56 s was seen while compilers ran on both cores).
HEARTBEAT_STALL_S = 1.0


class FakePlc:
    """A PLC's holding registers in process, with the client interface of ModbusClient.
    `down` makes every call fail as a lost link would; `writes` records (addr, values)."""

    def __init__(self):
        self.regs = [0] * 65536
        self.down = False
        self.connected = False
        self.writes: list[tuple[int, list[int]]] = []
        self.lock = threading.Lock()

    def connect(self):
        if self.down:
            raise ModbusError("connection refused")
        self.connected = True

    def close(self):
        self.connected = False

    def _check(self):
        if self.down or not self.connected:
            self.connected = False
            raise ModbusError("link down")

    def read_holding(self, addr, count):
        with self.lock:
            self._check()
            return list(self.regs[addr:addr + count])

    def write_holding(self, addr, values):
        with self.lock:
            self._check()
            self.regs[addr:addr + len(values)] = list(values)
            self.writes.append((addr, list(values)))

    # PLC side
    def poke(self, addr, values):
        with self.lock:
            self.regs[addr:addr + len(values)] = list(values)

    def peek(self, addr, count):
        with self.lock:
            return list(self.regs[addr:addr + count])


class Frame:
    def __init__(self, image, frame_id):
        self.image, self.frame_id, self.timestamp_ns, self.status = image, frame_id, 0, "ok"


class FakeSource:
    """Serves the given images in turn; `gone` makes grab and open fail as a lost camera."""

    def __init__(self, images):
        self.images = list(images)
        self.gone = False
        self.is_open = False
        self.n = 0
        self.opens = 0

    def open(self):
        if self.gone:
            raise CameraError("camera not found")
        self.is_open = True
        self.opens += 1

    def close(self):
        self.is_open = False

    def grab(self, timeout_s=1.0):
        if self.gone or not self.is_open:
            raise CameraError("camera lost")
        image = self.images[self.n % len(self.images)]
        self.n += 1
        return Frame(image, self.n)

    def stats(self):
        return {"frames": self.n}


def blank(shape=(48, 64)):
    return np.zeros(shape, np.uint8)
