"""`photopose demo`: the whole cell on mocks, no hardware. A simulated robot moves its end
effector through waypoints; the mock camera renders the target field from where the camera
really is (W_from_P = W_from_M ∘ M_from_P); the mock PLC (Modbus TCP on 127.0.0.1) sends a
measurement request with each commanded pose; the daemon answers over Modbus. The terminal
shows each answer as it comes, then the accuracy against the simulated truth in the layout of
the seed's Table 1 and the HTML report of `photopose evaluate`."""

from __future__ import annotations

import asyncio
import contextlib
import io
import os
import time

import numpy as np

from photopose import Pose
from photopose.pipeline import correction

# The hand-eye transform's attitude error from CP1–CP3 is √(1/n) of one station's (0.021°
# RMS with the tracker 2 m away); 16 stations bring it to about 0.005° (bench_handeye.py D).
STATIONS = 16


def register(sub) -> None:
    p = sub.add_parser("demo", help="run the whole cell on mocks: robot, camera, PLC and the daemon")
    p.add_argument("--seed", type=int, default=1, help="random seed of the simulation")
    p.add_argument("--waypoints", type=int, default=8, help="robot waypoints to measure (default 8)")
    p.add_argument("--stations", type=int, default=STATIONS,
                   help=f"hand-eye calibration stations (default {STATIONS}; docs/handeye.md has the error budget)")
    p.add_argument("--out", default=os.path.join("build", "demo"), metavar="DIR",
                   help="where the cell's files, the poses and report.html go (default build/demo)")
    p.add_argument("--json", action="store_true", help="print one JSON object at the end instead of the tables")
    p.set_defaults(func=run)


def _say(args, text: str = "") -> None:
    if not args.json:
        print(text, flush=True)


def _sensors(cell) -> str:
    """What the simulation assumes, so the accuracy below can be judged (docs/handeye.md)."""
    from photopose import handeye as he

    st = cell.stations
    cp = np.vstack([st.control_in_W(i) for i in range(len(st.W_from_P))])
    range_m = np.linalg.norm(cp - st.tracker_position, axis=1) / 1000.0
    sigma_um = he.tracker_sigma_mm(cp, st.tracker_position) * 1e3
    return (f"simulated sensors: tracker {he.TRACKER_SIGMA_MM * 1e3:.0f} µm + {he.TRACKER_SIGMA_MM_PER_M * 1e3:.0f} µm/m "
            f"per coordinate as 1 σ (a tracker's transverse MPE, twice its typical error), {sigma_um.min():.0f}–{sigma_um.max():.0f} µm "
            f"at the control points {range_m.min():.1f}–{range_m.max():.1f} m away; "
            f"camera frames rendered with the renderer's noise (docs/renderer.md); robot misses each waypoint by "
            f"{cell.robot_error_mm} mm / {cell.robot_error_deg} deg (1 σ per axis)")


def _rms(values) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


def _fmt6(v) -> str:
    return " ".join("      nan" if not np.isfinite(x) else (f"{x:9.3f}" if i < 3 else f"{x:9.4f}") for i, x in enumerate(v))


async def _run_cell(args, cell, paths) -> dict:
    from photopose.daemon import app, config
    from photopose.drivers.camera import open_source
    from photopose_mocks.cell import cell_toml
    from photopose_mocks.plc import MockPlc
    from photopose_mocks.scenes import look_at

    rows = []
    async with MockPlc() as plc:
        cfg_path = os.path.join(args.out, "cell.toml")
        with open(cfg_path, "w", encoding="utf-8") as f:
            f.write(cell_toml(paths, plc_port=plc.port, diagnostics_dir=os.path.join(args.out, "failed")))
        cfg = config.load(cfg_path, check_camera=False)
        source = open_source("mock", camera=cell.camera, scene=cell.scene)
        daemon = app.build(cfg, source=source)
        stop = asyncio.Event()
        task = asyncio.create_task(daemon.run(stop))
        try:
            await plc.wait_ready(30, daemon=task)
            _say(args, f"daemon ready (status page http://127.0.0.1:{daemon.status_port}/), mock PLC on 127.0.0.1:{plc.port}\n")
            _say(args, f"{'':>7} {'id':>3} {'status':<22}" + "".join(f"{h:>9}" for h in ("x", "y", "z", "ω", "φ", "κ"))
                 + f"  {'|err| mm':>8} {'err deg':>8} {'|corr| mm':>9} {'RMS px':>6} {'pts':>4} {'ms':>6}")
            n = len(cell.commanded)
            for i in range(n + 1):
                if i < n:
                    source.set_pose(cell.W_from_P(i))
                    commanded = cell.commanded[i].opk()
                else:  # the last one looks away from the field: refused, never a pose
                    eye = cell.W_from_P(0).t
                    source.set_pose(look_at(eye, eye + np.array([0, 0, 2000.0])))
                    commanded = cell.commanded[0].opk()
                rid = plc.request(commanded)
                ans = await plc.wait_answer(rid, timeout_s=120)
                r = ans.result
                status = ("valid" if r.valid else f"REFUSED e{r.error_code}") + (" out-of-tol" if r.out_of_tolerance else "")
                pose = np.array(r.pose, dtype=float)
                row = {"waypoint": i, "request_id": rid, "valid": r.valid, "error_code": r.error_code, "pose": pose.tolist(),
                       "correction": list(r.correction), "rms_px": r.rms_px, "points": r.points,
                       "latency_ms": ans.latency_s * 1e3, "out_of_tolerance": r.out_of_tolerance}
                err = ""
                if i < n:
                    truth = cell.actual[i]
                    row["truth"] = truth.opk().tolist()
                    if r.valid:
                        err_pose = correction(Pose.from_opk(*pose), truth, 0, 0)
                        row["err_mm"], row["err_deg"] = err_pose.distance_mm, err_pose.angle_deg
                        err = f"  {row['err_mm']:8.4f} {row['err_deg']:8.5f}"
                rows.append(row)
                label = f"[{i + 1}/{n + 1}]"
                corr = float(np.linalg.norm(r.correction[:3]))
                _say(args, f"{label:>7} {rid:>3} {status:<22}{_fmt6(pose)}{err or ' ' * 18} {corr:9.4f} {r.rms_px:6.3f} {r.points:>4} {row['latency_ms']:6.0f}")
        finally:
            stop.set()
            await task
        return {"rows": rows, "plc": plc.report(), "daemon": daemon.snapshot()}


def run(args) -> int:
    from photopose import cli
    from photopose.errors import InputError
    from photopose.io import read_pose_json
    from photopose_mocks.cell import sim_cell, write_calibration

    for name in ("waypoints", "stations"):
        if getattr(args, name) < 1:
            raise InputError(None, f"--{name} must be >= 1, got {getattr(args, name)}")
    os.makedirs(args.out, exist_ok=True)
    t_start = time.monotonic()
    _say(args, f"photopose demo: a simulated cell (seed {args.seed}), files in {args.out}/")
    from photopose.daemon import logs

    logs.setup("info", file=os.path.abspath(os.path.join(args.out, "daemon.log")))  # the terminal is the table's
    cell = sim_cell(args.seed, args.waypoints, n_stations=args.stations)
    _say(args, _sensors(cell))
    paths = write_calibration(cell, os.path.join(args.out, "calibration"), seed=args.seed)
    M_from_P = read_pose_json(paths["handeye"])
    he_err = correction(M_from_P, cell.stations.M_from_P, 0, 0)
    _say(args, f"hand-eye calibrated from {len(cell.stations.W_from_P)} station(s) with tracker noise: "
               f"M_from_P off the truth by {he_err.distance_mm:.4f} mm, {he_err.angle_deg:.5f} deg")
    result = asyncio.run(_run_cell(args, cell, paths))
    rows = result["rows"]
    for r in rows:  # the resection's share: the daemon's W_from_P = W_from_M ∘ M_from_P (the file's)
        if "truth" in r and r["valid"]:
            r["resection_err_deg"] = correction(Pose.from_opk(*r["pose"]) @ M_from_P, cell.W_from_P(r["waypoint"]), 0, 0).angle_deg
    # The accuracy table: photopose evaluate on the measured and true poses.
    measured = os.path.join(args.out, "measured.csv")
    reference = os.path.join(args.out, "reference.csv")
    with open(measured, "w", encoding="utf-8") as fm, open(reference, "w", encoding="utf-8") as fr:
        for f in (fm, fr):
            f.write("name,x,y,z,omega,phi,kappa\n")
        for r in rows:
            if "truth" in r and r["valid"]:
                fm.write(f"P{r['waypoint'] + 1}," + ",".join(f"{v:.6f}" for v in r["pose"]) + "\n")
                fr.write(f"P{r['waypoint'] + 1}," + ",".join(f"{v:.6f}" for v in r["truth"]) + "\n")
    report = os.path.join(args.out, "report.html")
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        ev_status = cli.main(["evaluate", measured, reference, "--out", report])
    plc, snap = result["plc"], result["daemon"]
    valid = [r for r in rows if "truth" in r and r["valid"]]
    refused = [r for r in rows if not r["valid"]]
    _say(args, "\naccuracy against the simulated truth (the seed's Table 1 layout):\n" + out.getvalue().rstrip())
    _say(args, f"\n{len(valid)} of {args.waypoints} waypoints measured; {len(refused)} request(s) refused "
               f"(error codes {sorted({r['error_code'] for r in refused})}; the last waypoint looks away from the field on purpose)")
    if valid:
        _say(args, f"position error: median {np.median([r['err_mm'] for r in valid]):.4f} mm, max {max(r['err_mm'] for r in valid):.4f} mm; "
                   f"attitude error: median {np.median([r['err_deg'] for r in valid]):.5f} deg, max {max(r['err_deg'] for r in valid):.5f} deg")
        _say(args, f"attitude error budget: RMS {_rms([r['err_deg'] for r in valid]):.5f} deg = hand-eye {he_err.angle_deg:.5f} deg (constant) "
                   f"with the resection's W_from_P, RMS {_rms([r['resection_err_deg'] for r in valid]):.5f} deg per frame")
    _say(args, f"PLC handshake: {plc['answered']} answers to {plc['requested']} requests, missed {plc['missed']}, "
               f"duplicated {plc['duplicated']}, non-atomic {plc['non_atomic']}, stale {plc['stale']}, "
               f"longest heartbeat gap {plc['heartbeat_max_gap_s'] * 1e3:.0f} ms")
    lat = snap["latency_ms"]
    _say(args, f"daemon latency (request seen → result written, the mock camera's rendering included): median {lat.get('p50', float('nan')):.0f} ms")
    _say(args, f"HTML report: {report}" if ev_status == 0 else f"photopose evaluate failed ({ev_status})")
    _say(args, f"daemon log: {os.path.join(args.out, 'daemon.log')}; failed frames: {os.path.join(args.out, 'failed')}/")
    _say(args, f"done in {time.monotonic() - t_start:.0f} s")
    if args.json:
        from photopose.cli import emit
        from photopose.daemon.service import json_clean

        emit(args, json_clean({"rows": rows, "plc": plc, "daemon": snap, "report": report,
                               "handeye_err_mm": he_err.distance_mm, "handeye_err_deg": he_err.angle_deg}), "")
    ok = len(valid) == args.waypoints and not (plc["missed"] or plc["duplicated"] or plc["non_atomic"] or plc["stale"])
    return 0 if ok else 1
