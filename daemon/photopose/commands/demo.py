"""`photopose demo`: the pose chain of the seed's method on simulated values — a hand-eye
transform calibrated from three tracker-measured control points, then end-effector poses
recovered at new stations from camera poses alone. (The simulated cell replaces this once
the daemon exists.)"""

from __future__ import annotations

import numpy as np

from photopose import Pose, control_frame


def register(sub) -> None:
    p = sub.add_parser("demo", help="run the main job on the embedded mock cell")
    p.add_argument("--seed", type=int, default=1, help="random seed of the simulation")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args) -> int:
    from photopose.cli import emit

    rng = np.random.default_rng(args.seed)
    m_from_p_true = Pose.from_opk(144.47, 15.59, 73.60, -90.1, -56.0, 0.1)  # the seed's Eq. 16, roughly
    cp_in_m = np.array([[0.0, 0, 0], [180, 0, 0], [60, 150, 0]])
    rows = []
    for station in range(5):
        w_from_m = Pose.from_opk(*rng.uniform([900, 900, -1200], [1300, 1300, -1000]), *rng.uniform(-10, 10, 2), rng.uniform(-180, 180))
        w_from_p = w_from_m @ m_from_p_true
        if station == 0:
            # Calibration: the tracker measures CP1..CP3 (15 µm), the camera gives W_from_P.
            cps = w_from_m.apply(cp_in_m) + rng.normal(0, 0.015, (3, 3))
            m_from_p = control_frame(*cps).inverse() @ w_from_p
            continue
        measured = w_from_p @ m_from_p.inverse()  # W_from_M = W_from_P ∘ P_from_M
        err = measured.opk() - w_from_m.opk()
        err[3:] = (err[3:] + 180) % 360 - 180
        rows.append((station, w_from_m.opk(), err))
    lines = ["photopose demo: end-effector pose from the camera through a hand-eye transform (simulated)",
             f"{'station':>7} {'x':>10} {'y':>10} {'z':>10}   {'dx':>7} {'dy':>7} {'dz':>7} mm  {'dω':>8} {'dφ':>8} {'dκ':>8} deg"]
    for s, ref, e in rows:
        lines.append(f"{s:>7} {ref[0]:10.3f} {ref[1]:10.3f} {ref[2]:10.3f}   {e[0]:7.4f} {e[1]:7.4f} {e[2]:7.4f}     {e[3]:8.5f} {e[4]:8.5f} {e[5]:8.5f}")
    data = {"stations": [{"station": s, "reference": ref.tolist(), "error": e.tolist()} for s, ref, e in rows]}
    emit(args, data, "\n".join(lines))
    return 0
