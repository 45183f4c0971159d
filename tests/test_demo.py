"""`photopose demo` (what `make demo` runs): the whole simulated cell, its printed accuracy
against the simulated truth and its attitude error budget (docs/handeye.md, "Error budget")."""

import re

from conftest import run_cli

# The published study reaches 0.19 mm and 0.011° at 1 m; the demo's default cell (seed 1, 16
# stations, the tracker's MPE taken as 1 σ) prints 0.0095 mm and 0.0045° (0.018° with the 4
# stations it had before). Bench D: 1 cell in 100 is above 0.011° with 16 stations.
MAX_RMS_MM, MAX_RMS_DEG = 0.03, 0.0075


def number(pattern: str, text: str) -> float:
    m = re.search(pattern, text)
    assert m, f"{pattern!r} not in the demo's output:\n{text}"
    return float(m.group(1))


def test_demo_prints_accuracy_beyond_the_study(tmp_path):
    r = run_cli("demo", "--out", tmp_path / "demo")
    assert r.returncode == 0, r.stdout + r.stderr
    out = r.stdout
    assert "simulated sensors: tracker 15 µm + 6 µm/m per coordinate as 1 σ" in out
    assert "hand-eye calibrated from 16 station(s)" in out
    assert "8 of 8 waypoints measured; 1 request(s) refused (error codes [1]" in out
    pos = number(r"position error RMS ([0-9.]+) mm", out)
    att = number(r"attitude error RMS ([0-9.]+) deg", out)
    assert pos <= MAX_RMS_MM and att <= MAX_RMS_DEG, out
    # The budget adds up: a constant hand-eye error and the per-frame resection error, the
    # latter far below (the demo's frames are 0.9–1.3 m from a 1 m field).
    he = number(r"M_from_P off the truth by [0-9.]+ mm, ([0-9.]+) deg", out)
    res = number(r"the resection's W_from_P, RMS ([0-9.]+) deg", out)
    assert res < 0.1 * he and abs(att - he) <= 2 * res, out
    assert (tmp_path / "demo" / "report.html").stat().st_size > 1000


def test_demo_rejects_zero_stations(tmp_path):
    r = run_cli("demo", "--stations", "0", "--out", tmp_path / "demo")
    assert r.returncode == 2 and "--stations must be >= 1" in r.stderr
