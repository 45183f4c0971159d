"""Runs the mock GigE Vision camera (mocks/gige_camera/, the `photopose-mock-gige` program)
serving image files over real GVCP/GVSP on a loopback address.

It offers Mono8, Mono12 and Mono16 (``mono12=False``: the stock fake's Mono8 and Mono16 only,
a camera without Mono12). The fake keeps its settings between clients, so start a fresh one per test; ``kill()`` and
``start()`` simulate a camera that dies (cable pulled) and comes back.
"""

from __future__ import annotations

import ipaddress
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

_NAME = "photopose-mock-gige"


def binary() -> str:
    """The mock's executable: $PHOTOPOSE_MOCK_GIGE, the venv's bin/, the build tree, or PATH."""
    candidates = [os.environ.get("PHOTOPOSE_MOCK_GIGE", ""), str(Path(sys.prefix) / "bin" / _NAME)]
    root = Path(__file__).resolve().parents[2]
    candidates += [str(p) for p in sorted(root.glob(f"build/*/mocks/gige_camera/{_NAME}"))]
    candidates.append(shutil.which(_NAME) or "")
    for c in candidates:
        if c and os.access(c, os.X_OK):
            return c
    raise FileNotFoundError(f"{_NAME} not found: run `make build` (or set PHOTOPOSE_MOCK_GIGE)")


class MockGigECamera:
    """``with MockGigECamera(["a.png", "b.png"]) as cam: ...`` serves a.png, b.png, a.png, …"""

    def __init__(self, files, address: str = "127.0.0.1", serial: str = "PP0001", lost_ratio: float = 0.0, trigger_rate_hz: float = 500.0,
                 mono12: bool = True):
        if not ipaddress.ip_address(address).is_loopback:
            raise ValueError(f"the mock camera serves loopback addresses only, not {address}")
        self.files = [os.fspath(f) for f in files]
        self.address, self.serial = address, serial
        self.args = ["--address", address, "--serial", serial, "--lost-ratio", str(lost_ratio), "--trigger-rate", str(trigger_rate_hz),
                     "--mono12", "yes" if mono12 else "no"]
        self.process: subprocess.Popen | None = None

    def start(self, timeout_s: float = 10.0) -> "MockGigECamera":
        """Starts the camera and waits until it listens."""
        self.process = subprocess.Popen([binary(), *self.args, *self.files], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = self.process.stdout.readline()  # "ready ADDRESS WxH", or EOF when it failed
        if not line.startswith("ready"):
            err = self.process.stderr.read()
            self.process.wait(timeout_s)
            self.process = None
            raise RuntimeError(f"{_NAME} did not start: {err.strip() or line.strip()}")
        self.size = tuple(int(v) for v in line.split()[2].split("x"))
        return self

    def kill(self) -> None:
        """Kills the camera at once (SIGKILL), like pulling its cable."""
        self._end(signal.SIGKILL)

    def stop(self) -> None:
        self._end(signal.SIGTERM)

    def _end(self, sig: int) -> None:
        if self.process is None:
            return
        if self.process.poll() is None:
            self.process.send_signal(sig)
        try:
            self.process.wait(10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        self.process.stdout.close()
        self.process.stderr.close()
        self.process = None

    def __enter__(self) -> "MockGigECamera":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
