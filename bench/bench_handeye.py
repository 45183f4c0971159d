"""Hand-eye calibration and end pose against the truth (issue 5, "what it must reach").

Simulated calibrations like the seed's experiment (photopose_mocks.scenes.handeye_stations):
a sample-like field, the camera about 1 m from it on the end effector, CP1–CP3 180 mm apart
measured by the simulated laser tracker (15 µm + 6 µm/m). Per calibration: 4 calibration
stations and 2 test poses. For the first --rendered calibrations every frame is rendered
(photopose_mocks.render) and goes through photopose.detect and photopose.resect (test poses
through pipeline.measure_end_pose); for the rest the resection gets the true projections of
the field with Gaussian centre noise of the RMS measured on the rendered frames.

The floor: the same control-point measurements with exact camera poses (an exact
resection), at calibration and at test. Reported:
  A. one station (CP1–CP3): the end pose's distance from the floor's, per axis RMS;
     must be ≤ 0.015 mm and ≤ 0.0015°.
  B. median attitude error of the end pose vs the truth: 4 stations solved jointly, and a
     tool definition (6 points) fitted by SVD, against one station; must be ≥ 1.7× better.
  C. false flags on consistent stations, and detection of a station whose CP2 is off
     0.2 mm or 0.5 mm.
  D. the error budget of `photopose demo`'s cell (photopose_mocks.cell.sim_cell, 8
     waypoints, CP1–CP3) for 4, 8 and 16 calibration stations: the hand-eye transform vs
     its truth, the same from exact camera poses (the tracker's share alone), its predicted
     σ, the resection's W_from_P per frame vs the truth, and the end pose vs the truth.
     The resections get true centres with the noise measured on the rendered frames.

Usage: bench/bench_handeye.py [--trials 100] [--rendered 6] [--seed 0] [--report DIR] [--budget-cells 100]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import photopose
from photopose import handeye as he
from photopose import pipeline
from photopose.io import PointSet
from photopose_mocks import render, scenes

N_CAL, N_TEST = 4, 2
# Three more reflector nests on the tool for the SVD fit (M, mm), beyond CP1–CP3.
TOOL_EXTRA = np.array([[180.0, 155.9, 60.0], [-60.0, 100.0, 80.0], [90.0, -80.0, 40.0]])
BAD_CP2_OFFSETS_MM = (0.2, 0.5)  # a station whose CP2 is off by this (along M's y) should be flagged
DEFAULT_CENTRE_SIGMA_PX = 0.02  # used only when nothing is rendered


def opk_difference(a, b) -> np.ndarray:
    d = a.opk() - b.opk()
    d[3:] = (d[3:] + 180.0) % 360.0 - 180.0
    return d


def angle_deg(a, b) -> float:
    return pipeline.correction(a, b, 0, 0).angle_deg


def resect_true_centres(camera, field, W_from_P, sigma_px, rng):
    """photopose.resect on the true projections of the field's targets in the frame, plus noise."""
    X_P = W_from_P.inverse().apply(field.xyz)
    front = X_P[:, 2] > 100
    xy = np.asarray(camera.project(X_P[front]))
    inside = (xy[:, 0] > 20) & (xy[:, 0] < camera.width - 21) & (xy[:, 1] > 20) & (xy[:, 1] < camera.height - 21)
    ids = field.ids[front][inside]
    xy = xy[inside] + rng.normal(0.0, sigma_px, (int(inside.sum()), 2))
    return photopose.resect(ids, np.ascontiguousarray(xy), camera, field)


def centre_errors(dets, truth) -> np.ndarray:
    """Detected − true centre of the coded targets found whole in the frame (px, N×2)."""
    true = {t["id"]: (t["x"], t["y"]) for t in truth["targets"] if t["coded"] and t["fully_visible"]}
    return np.array([np.subtract(xy, true[i]) for i, xy in zip(np.asarray(dets.ids), np.asarray(dets.xy)) if i in true]).reshape(-1, 2)


class Rendering:
    def __init__(self):
        self.errors, self.frames, self.seconds_render, self.seconds_measure = [], 0, 0.0, 0.0

    def frame(self, hs, W_from_P, seed):
        t0 = time.perf_counter()
        r = render.render_frame(hs.camera, W_from_P, hs.scene, seed=seed)
        self.seconds_render += time.perf_counter() - t0
        self.frames += 1
        return r

    def resect(self, hs, camera, field, W_from_P, seed):
        r = self.frame(hs, W_from_P, seed)
        t0 = time.perf_counter()
        dets = photopose.detect(r.image, bits=hs.scene.bits)
        res = photopose.resect(dets, camera, field)
        self.seconds_measure += time.perf_counter() - t0
        self.errors.append(centre_errors(dets, r.truth))
        return res

    @property
    def sigma_px(self) -> float:
        e = np.vstack(self.errors) if self.errors else np.zeros((0, 2))
        return float(np.sqrt(np.mean(e**2))) if len(e) else DEFAULT_CENTRE_SIGMA_PX


METHODS = ("1 station, CP1-3", "4 stations joint, CP1-3", "1 station, tool fit (6 pts)", "4 stations joint, tool fit")


def calibration(trial: int, rendered: bool, rendering: Rendering, refused: list, report: list | None = None) -> dict | None:
    hs = scenes.handeye_stations(seed=trial, n_stations=N_CAL + N_TEST)
    names6 = hs.control_names + ["CP4", "CP5", "CP6"]
    hs.control_names, hs.control_in_M = names6, np.vstack([hs.control_in_M, TOOL_EXTRA])
    tool = PointSet(names6, hs.control_in_M, None)
    field = hs.scene.field()
    camera = photopose.Camera.from_dict(hs.camera)
    rng = np.random.default_rng(10_000 + trial)
    sigma_px = rendering.sigma_px

    def resect(W_from_P, k):
        if rendered:
            return rendering.resect(hs, camera, field, W_from_P, seed=100 * trial + k)
        return resect_true_centres(camera, field, W_from_P, sigma_px, rng)

    st3, st6, fl3, fl6 = [], [], [], []
    bad = [[] for _ in BAD_CP2_OFFSETS_MM]
    for s in range(N_CAL):
        pts = hs.measured_control(s, rng)
        pts3 = PointSet(pts.names[:3], pts.xyz[:3], pts.sigma[:3])
        res = resect(hs.W_from_P[s], s)
        if not res.ok:
            refused.append(f"calibration {trial} station {s}: {res.reason}")
            return None
        cf3 = he.control_frame(pts3, "cp.csv")
        cf6 = he.control_frame(pts, "cp.csv", tool, "tool.csv")
        st3.append(he.station_from_resection(f"s{s}", res, cf3))
        st6.append(he.station_from_resection(f"s{s}", res, cf6))
        # The floor: the same tracker points, the camera's pose exact (weights as the pipeline's).
        fl3.append(he.Station(f"s{s}", hs.W_from_P[s], st3[-1].cov_W_from_P, cf3.W_from_M, cf3.covariance))
        fl6.append(he.Station(f"s{s}", hs.W_from_P[s], st6[-1].cov_W_from_P, cf6.W_from_M, cf6.covariance))
        if s == 2:
            for k, off in enumerate(BAD_CP2_OFFSETS_MM):
                xyz = pts3.xyz.copy()
                xyz[1] += off * cf3.W_from_M.R[:, 1]
                bad[k].append(he.station_from_resection("bad", res, he.control_frame(PointSet(pts3.names, xyz, pts3.sigma), "cp.csv")))
        else:
            for b in bad:
                b.append(st3[-1])
    sets = {METHODS[0]: (st3[:1], fl3[:1]), METHODS[1]: (st3, fl3), METHODS[2]: (st6[:1], fl6[:1]), METHODS[3]: (st6, fl6)}
    sols = {m: (he.solve(a), he.solve(b)) for m, (a, b) in sets.items()}
    out = {m: {"diff": [], "err": [], "att": [], "att_floor": [], "pos": [], "pos_floor": [], "z": []} for m in METHODS}
    for j in range(N_TEST):
        k = N_CAL + j
        truth = hs.W_from_M[k]
        if rendered:
            r = rendering.frame(hs, hs.W_from_P[k], seed=100 * trial + k)
            t0 = time.perf_counter()
            ep = pipeline.measure_end_pose(r.image, camera, field, sols[METHODS[0]][0].M_from_P, bits=hs.scene.bits)
            rendering.seconds_measure += time.perf_counter() - t0
            if not ep.ok:
                refused.append(f"calibration {trial} test {j}: {ep.reason}")
                continue
            W_from_P, cov_P = ep.W_from_P, np.asarray(ep.resection.covariance)
            if report is not None:  # repeated frames at this test pose for the evaluate report
                M_from_P = sols[METHODS[1]][0].M_from_P
                name = f"c{trial}t{j}"
                report.append((name, truth, [W_from_P @ M_from_P.inverse()] + [
                    e.W_from_M for e in (pipeline.measure_end_pose(rendering.frame(hs, hs.W_from_P[k], seed=100 * trial + k + 50 * rep).image,
                                                                   camera, field, M_from_P) for rep in (1, 2)) if e.ok]))
        else:
            res = resect(hs.W_from_P[k], k)
            if not res.ok:
                refused.append(f"calibration {trial} test {j}: {res.reason}")
                continue
            W_from_P, cov_P = res.pose, np.asarray(res.covariance)
        for m, (sol, floor) in sols.items():
            pipe = W_from_P @ sol.M_from_P.inverse()
            flo = hs.W_from_P[k] @ floor.M_from_P.inverse()
            o = out[m]
            o["diff"].append(opk_difference(pipe, flo))
            o["err"].append(opk_difference(pipe, truth))
            o["att"].append(angle_deg(pipe, truth))
            o["att_floor"].append(angle_deg(flo, truth))
            o["pos"].append(float(np.linalg.norm(pipe.t - truth.t)))
            o["pos_floor"].append(float(np.linalg.norm(flo.t - truth.t)))
            _, cov = pipeline.end_pose_covariance(W_from_P, cov_P, sol.M_from_P, sol.covariance_opk)
            s = np.sqrt(np.diag(cov))
            e = o["err"][-1].copy()
            e[3:] = np.radians(e[3:])
            o["z"].append(e / s)
    flags = {"false": sum(len(sols[m][0].flagged) for m in (METHODS[1], METHODS[3])), "solves": 2}
    flags["bad_caught"] = [he.solve(b).flagged == ["bad"] for b in bad]
    return {"methods": out, "flags": flags}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--rendered", type=int, default=6, help="calibrations whose frames are rendered and detected")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--budget-cells", type=int, default=100, help="demo cells per row of the error budget (D)")
    ap.add_argument("--report", metavar="DIR", help="write measured.csv, reference.csv and report.html (evaluate) of the rendered test poses")
    args = ap.parse_args()
    report = [] if args.report else None
    rendering, refused, results = Rendering(), [], []
    t0 = time.perf_counter()
    for i in range(args.trials):
        r = calibration(args.seed + i, i < args.rendered, rendering, refused, report)
        if r is not None:
            r["rendered"] = i < args.rendered
            results.append(r)
    wall = time.perf_counter() - t0
    n_r = sum(r["rendered"] for r in results)
    print(f"hand-eye benchmark: {len(results)} calibrations ({N_CAL} stations + {N_TEST} test poses each) in {wall:.0f} s")
    print(f"  rendered and detected: {n_r} calibrations, {rendering.frames} frames "
          f"(render {rendering.seconds_render / max(1, rendering.frames):.2f} s/frame, "
          f"detect+resect {rendering.seconds_measure / max(1, rendering.frames):.3f} s/frame)")
    print(f"  true-correspondence centres with noise {rendering.sigma_px:.4f} px per coordinate "
          f"({'measured on the rendered frames' if rendering.errors else 'default, nothing rendered'}): {len(results) - n_r} calibrations")
    print("  the field is exact (survey errors not included); tracker: 15 µm + 6 µm/m from (500, -1500, 800) mm")
    if refused:
        print(f"  refused ({len(refused)}): " + "; ".join(refused[:5]) + (" …" if len(refused) > 5 else ""))

    def gather(method, key, subset=None):
        rows = [x for r in results if subset is None or r["rendered"] == subset for x in r["methods"][method][key]]
        return np.array(rows)

    print("\nA. end pose, one station (CP1-3): pipeline minus floor (exact resection, same tracker points)")
    print(f"  {'frames':<26}{'n':>5}" + "".join(f"{a:>10}" for a in ("X mm", "Y mm", "Z mm", "ω deg", "φ deg", "κ deg")) + f"{'|d| p95 mm':>12}{'∠ p95 deg':>11}")
    ok_a = True
    for label, subset in (("rendered", True), ("true centres + noise", False), ("all", None)):
        d = gather(METHODS[0], "diff", subset)
        if not len(d):
            continue
        rms = np.sqrt((d**2).mean(axis=0))
        dist = np.percentile(np.linalg.norm(d[:, :3], axis=1), 95)
        ang = np.percentile(np.linalg.norm(d[:, 3:], axis=1), 95)
        print(f"  {label + ' (RMS)':<26}{len(d):>5}" + "".join(f"{v:10.4f}" for v in rms[:3]) + "".join(f"{v:10.5f}" for v in rms[3:]) + f"{dist:12.4f}{ang:11.5f}")
        if subset is None:
            ok_a = bool(rms[:3].max() <= 0.015 and rms[3:].max() <= 0.0015)
    print(f"  must: every axis RMS ≤ 0.015 mm and ≤ 0.0015 deg  ->  {'PASS' if ok_a else 'FAIL'}")

    print("\nB. end pose vs truth, median over test poses (attitude: angle of R·R_trueᵀ)")
    print(f"  {'method':<30}{'pos mm':>9}{'floor':>9}{'att deg':>10}{'floor':>10}{'gain':>7}{'σ-RMS z (x..κ)':>40}")
    med = {}
    for m in METHODS:
        att, pos = gather(m, "att"), gather(m, "pos")
        med[m] = np.median(att)
        z = gather(m, "z")
        zr = np.sqrt((z**2).mean(axis=0))
        print(f"  {m:<30}{np.median(pos):9.4f}{np.median(gather(m, 'pos_floor')):9.4f}{med[m]:10.5f}{np.median(gather(m, 'att_floor')):10.5f}"
              f"{med[METHODS[0]] / med[m]:7.2f}x  " + " ".join(f"{v:5.2f}" for v in zr))
    gain = max(med[METHODS[0]] / med[METHODS[1]], med[METHODS[0]] / med[METHODS[2]])
    print(f"  must: 4 stations joint or tool fit ≥ 1.7x better than one station  ->  "
          f"{med[METHODS[0]] / med[METHODS[1]]:.2f}x joint, {med[METHODS[0]] / med[METHODS[2]]:.2f}x tool  ->  {'PASS' if gain >= 1.7 else 'FAIL'}")
    print("  (σ-RMS z: RMS of error/σ per axis with σ from resection + hand-eye covariance; 1 = honest σ)")

    false = sum(r["flags"]["false"] for r in results)
    solves = sum(r["flags"]["solves"] for r in results)
    caught = np.sum([r["flags"]["bad_caught"] for r in results], axis=0)
    print(f"\nC. station check (χ² > {he.CHI2_6_999} with 6 dof): consistent stations flagged in {false} of {solves * N_CAL} "
          f"({solves} joint solves of {N_CAL})")
    for off, c in zip(BAD_CP2_OFFSETS_MM, caught):
        print(f"  a station whose CP2 is off {off} mm: flagged (and only it) in {c} of {len(results)} calibrations")
    if args.budget_cells > 0:
        budget(args.budget_cells, rendering.sigma_px)
    if report:
        write_report(args.report, report)
    return 0 if ok_a and gain >= 1.7 else 1


BUDGET_STATIONS = (4, 8, 16)
BUDGET_WAYPOINTS = 8
STUDY_DEG = 0.011  # the published study's attitude at 1 m
TYPICAL_TRACKER_SCALE = 0.5  # Leica AT500/AT960 manuals: "typical results are half of the MPE values"


def budget_cell(seed: int, n_stations: int, sigma_px: float, tracker_scale: float = 1.0, one_pose: bool = False) -> dict:
    """One cell of `photopose demo --seed SEED` (its stations, tracker draws and waypoints)
    with true-centre resections: the attitude errors (deg, angle of R·R_trueᵀ) of each link.
    tracker_scale multiplies the tracker's σ (1: the demo's); one_pose puts every station at
    the first one's pose (no spread at all)."""
    from photopose_mocks.cell import sim_cell

    cell = sim_cell(seed, BUDGET_WAYPOINTS, n_stations=n_stations)
    hs = cell.stations
    if one_pose:
        hs.W_from_P, hs.W_from_M = hs.W_from_P[:1] * n_stations, hs.W_from_M[:1] * n_stations
    field, camera = hs.scene.field(), photopose.Camera.from_dict(hs.camera)
    rng_cp, rng_px = np.random.default_rng(seed + 1), np.random.default_rng(20_000 + seed)  # the tracker's draws as write_calibration's
    stations, floor = [], []
    for i, W_from_P in enumerate(hs.W_from_P):
        pts = hs.measured_control(i, rng_cp)
        pts.xyz = hs.control_in_W(i) + tracker_scale * (pts.xyz - hs.control_in_W(i))
        pts.sigma = tracker_scale * pts.sigma
        cf = he.control_frame(pts, "cp.csv")
        res = resect_true_centres(camera, field, W_from_P, sigma_px, rng_px)
        if not res.ok:
            return {}
        stations.append(he.station_from_resection(f"s{i}", res, cf))
        floor.append(he.Station(f"s{i}", W_from_P, stations[-1].cov_W_from_P, cf.W_from_M, cf.covariance))
    sol, flo = he.solve(stations), he.solve(floor)
    out = {"he": angle_deg(sol.M_from_P, hs.M_from_P), "he_floor": angle_deg(flo.M_from_P, hs.M_from_P),
           "he_sigma": float(np.degrees(np.sqrt(np.trace(sol.covariance[3:, 3:])))), "res": [], "end": []}
    for i in range(BUDGET_WAYPOINTS):
        res = resect_true_centres(camera, field, cell.W_from_P(i), sigma_px, rng_px)
        if res.ok:
            out["res"].append(angle_deg(res.pose, cell.W_from_P(i)))
            out["end"].append(angle_deg(res.pose @ sol.M_from_P.inverse(), cell.actual[i]))
    return out


def budget(n_cells: int, sigma_px: float) -> None:
    def rms(x):
        return float(np.sqrt(np.mean(np.square(x))))

    print(f"\nD. error budget of the demo's cell (sim_cell: {BUDGET_WAYPOINTS} waypoints 0.9–1.3 m, CP1-3 180 mm apart, tracker at "
          f"(500, -1500, 800) mm, {he.TRACKER_SIGMA_MM * 1e3:.0f} µm + {he.TRACKER_SIGMA_MM_PER_M * 1e3:.0f} µm/m per coordinate; centres {sigma_px:.4f} px): attitude in deg, RMS over "
          f"{n_cells} cells (seeds 1…) of the angle of R·R_trueᵀ")
    print(f"  {'stations':>12}{'hand-eye':>10}{'tracker only':>14}{'pred. σ':>9}{'resection':>11}{'end pose':>10}{'end p95':>9}{'cells':>7}{f'> {STUDY_DEG}°':>9}")
    n_max = BUDGET_STATIONS[-1]
    rows = [(f"{n}", n, 1.0, False) for n in BUDGET_STATIONS] + [(f"{n_max}, 1 pose", n_max, 1.0, True)]
    rows += [(f"{n}, σ×{TYPICAL_TRACKER_SCALE:g}", n, TYPICAL_TRACKER_SCALE, False) for n in (BUDGET_STATIONS[0], n_max)]
    for label, n, scale, one_pose in rows:
        cells = [c for c in (budget_cell(seed, n, sigma_px, scale, one_pose) for seed in range(1, n_cells + 1)) if c]
        end = [x for c in cells for x in c["end"]]
        print(f"  {label:>12}{rms([c['he'] for c in cells]):10.5f}{rms([c['he_floor'] for c in cells]):14.5f}"
              f"{rms([c['he_sigma'] for c in cells]):9.5f}{rms([x for c in cells for x in c['res']]):11.5f}"
              f"{rms(end):10.5f}{np.percentile(end, 95):9.5f}{len(cells):>7}"
              f"{sum(rms(c['end']) > STUDY_DEG for c in cells):>9}")
    print("  (hand-eye: M_from_P solved vs true; tracker only: solved from exact camera poses and the same tracker points;\n"
          "   pred. σ: √trace of its rotation covariance; resection: W_from_P per frame vs true; end pose: W_from_M vs true;\n"
          f"   > {STUDY_DEG}°: cells whose end pose RMS over the waypoints (what the demo prints) is above the published study's;\n"
          f"   1 pose: every station at the first one's pose, so no spread of orientations;\n"
          f"   σ×{TYPICAL_TRACKER_SCALE:g}: the tracker at its maker's \"typical\" level, half the MPE the demo uses as 1 σ; not the demo's)")


def write_report(directory: str, report: list) -> None:
    """The rendered test poses (4 stations joint, CP1-3) through `photopose evaluate`."""
    import os

    from photopose import evaluate as ev
    from photopose.io import atomic_write

    os.makedirs(directory, exist_ok=True)
    header = "name,x,y,z,omega,phi,kappa\n"
    with atomic_write(os.path.join(directory, "reference.csv")) as f:
        f.write(header + "".join(f"{n}," + ",".join(f"{v:.6f}" for v in t.opk()) + "\n" for n, t, _ in report))
    with atomic_write(os.path.join(directory, "measured.csv")) as f:
        f.write(header + "".join(f"{n}," + ",".join(f"{v:.6f}" for v in m.opk()) + "\n" for n, _, ms in report for m in ms))
    meas, ref = (os.path.join(directory, x) for x in ("measured.csv", "reference.csv"))
    results, missing = ev.evaluate(ev.read_poses(meas, unique=False), ev.read_poses(ref, unique=True), meas)
    with atomic_write(os.path.join(directory, "report.html")) as f:
        f.write(ev.html_report(results, missing, meas, ref, 0.05, 0.01))
    print(f"\nevaluate report of the rendered test poses (4 stations joint): {os.path.join(directory, 'report.html')}")


if __name__ == "__main__":
    raise SystemExit(main())
