"""Shared fixtures. Every test is checked for leftovers: a test that leaves threads or child
processes running fails, and `arun` fails a coroutine that leaves asyncio tasks pending."""

from __future__ import annotations

import asyncio
import os
import sys
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# Beside the checkout (/work/main), or two levels up from a worktree (/work/wt/<name>).
SAMPLES = next((p for p in (ROOT.parent / "shared" / "samples", ROOT.parents[1] / "shared" / "samples") if p.is_dir()),
               ROOT.parent / "shared" / "samples")


def _children() -> set[int]:
    me, kids = os.getpid(), set()
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == me and fields[0] != "Z":
            kids.add(int(entry))
    return kids


@pytest.fixture(autouse=True)
def no_leftovers():
    threads_before = set(threading.enumerate())
    kids_before = _children()
    yield
    deadline = time.monotonic() + 2.0
    while True:
        threads = [t for t in threading.enumerate() if t not in threads_before and t.is_alive()]
        kids = _children() - kids_before
        if (not threads and not kids) or time.monotonic() > deadline:
            break
        time.sleep(0.02)
    assert not threads, f"test left threads running: {[t.name for t in threads]}"
    assert not kids, f"test left child processes running: {sorted(kids)}"


@pytest.fixture
def arun():
    """Runs a coroutine to completion and fails if it leaves tasks pending."""

    def run(coro, timeout: float = 60.0):
        async def wrapper():
            result = await asyncio.wait_for(coro, timeout)
            pending = [t for t in asyncio.all_tasks() if t is not asyncio.current_task() and not t.done()]
            assert not pending, f"coroutine left tasks pending: {pending}"
            return result

        return asyncio.run(wrapper())

    return run


@pytest.fixture
def samples() -> Path:
    if not SAMPLES.is_dir():
        pytest.skip(f"shared samples not found at {SAMPLES}")
    return SAMPLES


def run_cli(*argv: str, cwd=None):
    """Runs `python -m photopose ARGS` and returns the CompletedProcess."""
    import subprocess

    return subprocess.run([sys.executable, "-m", "photopose", *map(str, argv)], capture_output=True, text=True, cwd=cwd, timeout=600)
