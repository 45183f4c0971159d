"""Opt-in test against a real tracker or bridge: PHOTOPOSE_HARDWARE=1 and
PHOTOPOSE_TRACKER=ascii:HOST:PORT | ascii-serial:DEVICE | emscon:HOST:PORT, with the tracker
locked on a reflector. Measures once; nothing is moved (emScon Initialize is not sent)."""

from __future__ import annotations

import os

import pytest

from photopose.drivers.tracker import open_tracker

SPEC = os.environ.get("PHOTOPOSE_TRACKER", "")
pytestmark = [pytest.mark.hardware,
              pytest.mark.skipif(os.environ.get("PHOTOPOSE_HARDWARE") != "1" or not SPEC,
                                 reason="needs PHOTOPOSE_HARDWARE=1 and PHOTOPOSE_TRACKER")]


def _settings(spec: str):
    kind, _, rest = spec.partition(":")
    if kind == "ascii-serial":
        return "ascii", {"device": rest}
    host, _, port = rest.rpartition(":")
    return kind, {"host": host, "port": int(port)}


def test_one_measurement_from_the_real_tracker(arun):
    kind, settings = _settings(SPEC)

    async def scenario():
        async with open_tracker(kind, **settings) as tracker:
            return await tracker.measure("HW1", timeout_s=20)

    p = arun(scenario())
    assert p.status in ("ok", "warn") and max(p.sigma) < 0.5
