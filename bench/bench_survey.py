"""Benchmark of the target-field survey (issue 5, "must reach"): a rendered block of 16 frames
(5 MP, 1.3–2.2 m, convergent, some rolled) of 130 targets with relief, self-calibrated from
nominal values (zero distortion, principal point at the image centre), tied to W by the
tracker's noisy measurements (15 µm + 6 µm/m) of 12 coded targets (--control N). Prints the accuracy against the truth in W
and the time of the adjustment, against two references in the same run: the survey with the
nominal camera kept fixed, and with the true camera kept fixed.

    .venv/bin/python bench/bench_survey.py [--seeds N] [--synthetic]

--synthetic (or when photopose_mocks has no renderer) uses projected target centres plus
0.02 px noise instead of rendered images and detection.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

import photopose
from photopose.survey import ImageTargets, SurveyOptions, survey



def nominal(camera: dict) -> dict:
    return dict(camera, cx=(camera["width"] - 1) / 2, cy=(camera["height"] - 1) / 2, k1=0.0, k2=0.0, p1=0.0, p2=0.0, k3=0.0)


def rendered_case(seed: int, n_control: int):
    from photopose_mocks import render, scenes

    blk = scenes.survey_block(seed)
    t0 = time.perf_counter()
    frames = [render.render_frame(blk.camera, pose, blk.scene, seed=seed * 100 + i) for i, pose in enumerate(blk.W_from_P)]
    t_render = time.perf_counter() - t0
    t0 = time.perf_counter()
    images = []
    for i, fr in enumerate(frames):
        d = photopose.detect(fr.image)
        images.append(ImageTargets.from_detections(f"frame{i:02d}", d))
    t_detect = time.perf_counter() - t0
    sc = blk.scene
    rng = np.random.default_rng(seed + 1000)
    coded = np.flatnonzero(sc.coded)
    pick = coded[np.argsort(rng.random(len(coded)))[:n_control]]
    control = scenes.tracker_points(sc.ids[pick], sc.centres[pick], blk.tracker_position, rng)
    return images, blk.camera, control, np.asarray(sc.ids), np.asarray(sc.centres), np.asarray(sc.coded), {"render": t_render, "detect": t_detect}


def synthetic_case(seed: int, n_control: int):
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
    from survey_synth import TRUE_CAMERA, make_block

    b = make_block(n_images=16, n_coded=60, n_plain=70, seed=seed, n_control=n_control)
    return b.images, TRUE_CAMERA, b.control, b.ids, b.xyz_W, b.coded, {}


def errors(ids, xyz, true_ids, true_xyz, true_coded):
    """Per surveyed point, its error against the truth (coded targets matched by id, plain dots,
    whose ids the survey assigns, to the nearest true dot), and whether it is coded."""
    truth = {int(i): p for i, p, c in zip(true_ids, true_xyz, true_coded) if c}
    plain = true_xyz[~true_coded]
    err = np.array([p - truth[int(i)] if int(i) in truth else p - plain[np.argmin(np.linalg.norm(plain - p, axis=1))]
                    for i, p in zip(ids, xyz)])
    return err, np.array([int(i) in truth for i in ids])


def rms(e):
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1)))) if len(e) else float("nan")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--synthetic", action="store_true")
    ap.add_argument("--control", type=int, default=12, help="coded targets the tracker measures (default 12)")
    args = ap.parse_args()
    try:
        from photopose_mocks import render  # noqa: F401
        have_renderer = not args.synthetic
    except ImportError:
        have_renderer = False
    print(f"survey benchmark: {'rendered images + photopose.detect' if have_renderer else 'SYNTHETIC observations (projected + 0.02 px), no rendering'}")
    rows, solver_rows = [], []
    for seed in range(args.seeds):
        images, camera, control, tid, txyz, tcoded, times = (rendered_case if have_renderer else synthetic_case)(seed, args.control)
        n_true = len(tid)
        # The floor that the tracker's noise alone leaves: the true field tied to the same
        # noisy control points by the same 7-parameter transform.
        pos = {int(i): k for k, i in enumerate(tid)}
        src = txyz[[pos[int(n)] for n in control.names]]
        tie = photopose.datum_transform(src, control.xyz, scale=True)
        floor = rms(tie.scale * txyz @ tie.pose.R.T + tie.pose.t - txyz)
        for label, cam, selfcal in (("self-calibrated from nominal", nominal(camera), True),
                                    ("nominal camera, fixed", nominal(camera), False),
                                    ("true camera, fixed", camera, False)):
            t0 = time.perf_counter()
            res = survey(images, cam, control, options=SurveyOptions(self_calibrate=selfcal, sigma_px=0.02))
            t = time.perf_counter() - t0
            err, is_coded = errors(res.field.ids, res.field.xyz, tid, txyz, tcoded)
            # The shape alone: the same errors after the best similarity fit to the truth.
            shape = photopose.datum_transform(res.field.xyz, res.field.xyz - err, scale=True).rms
            sig = np.linalg.norm(res.field.sigma, axis=1)
            intr_err = {k: res.camera[k] - camera[k] for k in ("fx", "cx", "cy", "k1")}
            rows.append((seed, label, len(res.W_from_P), len(res.field), n_true, rms(err), rms(err[is_coded]), rms(err[~is_coded]), shape,
                         float(np.sqrt(np.mean(sig**2))), res.datum["rms_mm"], res.bundle.summary.rms_px, t,
                         res.timing_s["adjust_coded"] + res.timing_s["adjust_final"], times.get("detect", float("nan")), intr_err,
                         len(res.warnings), floor))
        if seed == 0:
            # The linear solvers of the adjustment, same block, same run.
            for solver in ("sparse_schur", "dense_schur", "iterative_schur"):
                res = survey(images, nominal(camera), control,
                             options=SurveyOptions(self_calibrate=True, sigma_px=0.02, bundle={"solver": solver}))
                err, _ = errors(res.field.ids, res.field.xyz, tid, txyz, tcoded)
                solver_rows.append((solver, res.timing_s["adjust_coded"] + res.timing_s["adjust_final"],
                                    res.bundle.summary.time_s, res.bundle.summary.n_iterations, rms(err)))
    print(f"{'seed':>4} {'case':<30} {'img':>3} {'pts':>7} {'RMS all':>8} {'coded':>7} {'plain':>7} {'shape':>7} {'σ RMS':>7} "
          f"{'datum':>7} {'floor':>7} {'img px':>7} {'survey s':>8} {'BA s':>6} {'detect s':>8}")
    for r in rows:
        print(f"{r[0]:>4} {r[1]:<30} {r[2]:>3} {r[3]:>3}/{r[4]:<3} {r[5]:8.4f} {r[6]:7.4f} {r[7]:7.4f} {r[8]:7.4f} {r[9]:7.4f} "
              f"{r[10]:7.4f} {r[17]:7.4f} {r[11]:7.4f} {r[12]:8.2f} {r[13]:6.2f} {r[14]:8.2f}")
    print("  mm: RMS of 3D errors against the truth in W (all, coded, plain), shape = after the best similarity fit to")
    print("  the truth (the survey without its datum), σ RMS = predicted, datum = RMS of the common points' residuals,")
    print("  floor = RMS error of the exact field tied to the same noisy control points (the tracker's share)")
    for r in rows:
        if r[1].startswith("self"):
            e = r[15]
            print(f"  seed {r[0]} self-calibration errors: fx {e['fx']:+.3f} px, cx {e['cx']:+.3f} px, cy {e['cy']:+.3f} px, k1 {e['k1']:+.5f}; warnings {r[16]}")
    print(f"  seed 0, self-calibrated, by linear solver: {'solver':<16} {'BA s':>6} {'final BA s':>10} {'iterations':>10} {'RMS mm':>8}")
    for name, t_ba, t_final, iters, e in solver_rows:
        print(f"  {'':<41} {name:<16} {t_ba:6.2f} {t_final:10.2f} {iters:10d} {e:8.4f}")
    sc = [r for r in rows if r[1].startswith("self")]
    med_rms = float(np.median([r[5] for r in sc]))
    med_t = float(np.median([r[12] for r in sc]))
    fixed_true = float(np.median([r[5] for r in rows if r[1].startswith("true")]))
    med_floor = float(np.median([r[17] for r in sc]))
    print(f"median over {len(sc)} seed(s), self-calibrated: target RMS {med_rms:.4f} mm (goal < 0.030; tracker floor {med_floor:.4f}), "
          f"survey time {med_t:.2f} s (goal < 5 s); ratio to the true-camera survey {med_rms / fixed_true:.2f}")
    print("  survey time = orientation + adjustments + plain dots + datum (detection excluded, listed separately)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
