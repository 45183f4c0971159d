"""Resection accuracy (issue 4): rendered frames at 0.8–2 m against the Cramér–Rao bound, and
the shared samples against OpenCV's solvePnP fed with the same centres. Prints tables.

CRB: from the true geometry, J = ∂(pixels)/∂(x, y, z, ω, φ, κ) at the true pose (central
differences of Camera.project), and the centre noise σ_c measured in the same frames (detected
minus true centres, per coordinate): cov = σ_c² (JᵀJ)⁻¹. The efficiency ratio is
sqrt(mean((error / CRB σ)²)) pooled over frames and the six components (1.0 = efficient).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

import photopose
from photopose.imageio import read_image
from photopose.io import read_field
from photopose.pipeline import correction
from photopose_mocks import render, scenes

SAMPLES = Path(__file__).resolve().parents[1].parent / "shared" / "samples"
if not SAMPLES.is_dir():
    SAMPLES = Path(__file__).resolve().parents[2].parent / "shared" / "samples"


def opk_vec(pose):
    v = pose.opk()
    return np.r_[v[:3], np.radians(v[3:])]


def crb_sigma(cam, field_xyz, W_from_P, sigma_c):
    """σ (mm, rad) of (x, y, z, ω, φ, κ) from the true geometry and centre noise σ_c (px)."""
    p0 = opk_vec(W_from_P)
    steps = np.r_[[1e-3] * 3, [1e-7] * 3]
    cols = []
    for k in range(6):
        d = np.zeros(6)
        d[k] = steps[k]
        plus = photopose.Pose.from_opk(*(p0 + d)[:3], *np.degrees((p0 + d)[3:]))
        minus = photopose.Pose.from_opk(*(p0 - d)[:3], *np.degrees((p0 - d)[3:]))
        cols.append(((cam.project(plus.inverse().apply(field_xyz)) - cam.project(minus.inverse().apply(field_xyz))) / (2 * steps[k])).ravel())
    J = np.column_stack(cols)
    return np.sqrt(np.diag(sigma_c**2 * np.linalg.inv(J.T @ J)))


def pose_error_vec(est, truth):
    e = opk_vec(est) - opk_vec(truth)
    e[3:] = (e[3:] + np.pi) % (2 * np.pi) - np.pi
    return e


def rendered(frames_per_distance: int):
    cam_d = scenes.sample_camera()
    cam = photopose.Camera.from_dict(cam_d)
    print("Rendered frames (photopose_mocks.render + photopose.detect), 50 coded + 70 plain targets, 1 m field, 30 mm relief")
    print(f"{'distance mm':>12} {'frames':>6} {'refused':>7} {'pts':>5} {'sigma_c px':>10} {'|dt| mm':>9} {'CRB |t| mm':>10} "
          f"{'|dang| deg':>10} {'CRB ang deg':>11} {'ratio':>6}")
    all_z = []
    for distance in (800.0, 1200.0, 1600.0, 2000.0):
        z, dts, crbt, das, crba, npts, refused, sig = [], [], [], [], [], [], 0, []
        for k in range(frames_per_distance):
            seed = int(distance) + k
            scene = scenes.planar_field(seed)
            rng = np.random.default_rng(seed)
            W_from_P = scenes.random_view(rng, scene, distance_mm=(distance * 0.95, distance * 1.05))
            frame = render.render_frame(cam_d, W_from_P, scene, seed=seed)
            det = photopose.detect(frame.image)
            field = scene.field()
            r = photopose.resect(det, cam, field)
            if not r.ok:
                refused += 1
                continue
            # Centre noise: used detections against their true image positions.
            truth = {int(i): xy for i, xy in zip(frame.ids, frame.xy)}
            index = {int(i): j for j, i in enumerate(field.ids)}
            used = np.array([index[t] for t in r.used_ids])
            proj = cam.project(r.pose.inverse().apply(field.xyz[used]))
            measured = proj + r.residuals_px
            dev = measured - np.array([truth[t] for t in r.used_ids])
            sigma_c = float(np.sqrt(np.mean(dev**2)))
            crb = crb_sigma(cam, field.xyz[used], W_from_P, sigma_c)
            e = pose_error_vec(r.pose, W_from_P)
            z.append(e / crb)
            dts.append(np.linalg.norm(e[:3]))
            crbt.append(np.linalg.norm(crb[:3]))
            das.append(np.degrees(np.linalg.norm(e[3:])))
            crba.append(np.degrees(np.linalg.norm(crb[3:])))
            npts.append(r.n_points)
            sig.append(sigma_c)
        all_z += z
        ratio = float(np.sqrt(np.mean(np.square(z)))) if z else float("nan")
        print(f"{distance:12.0f} {frames_per_distance:6d} {refused:7d} {np.mean(npts):5.0f} {np.mean(sig):10.4f} {np.sqrt(np.mean(np.square(dts))):9.4f} "
              f"{np.sqrt(np.mean(np.square(crbt))):10.4f} {np.sqrt(np.mean(np.square(das))):10.6f} {np.sqrt(np.mean(np.square(crba))):11.6f} {ratio:6.2f}")
    total = float(np.sqrt(np.mean(np.square(all_z))))
    print(f"pooled efficiency ratio over {len(all_z)} frames: {total:.2f} (goal <= 1.2; note: detector centre errors are not"
          " independent Gaussian, so the CRB from their RMS is an approximation)\n")


def monte_carlo(trials: int):
    """Exact true centres + Gaussian noise: the estimator's efficiency without detector effects."""
    cam = photopose.Camera.from_dict(scenes.sample_camera())
    print(f"Monte Carlo, true centres + Gaussian noise 0.02 px, {trials} trials per distance")
    print(f"{'distance mm':>12} {'ratio t':>8} {'ratio ang':>9} {'refused':>7}")
    for distance in (800.0, 1200.0, 1600.0, 2000.0):
        scene = scenes.planar_field(int(distance))
        rng = np.random.default_rng(int(distance))
        W_from_P = scenes.random_view(rng, scene, distance_mm=(distance * 0.95, distance * 1.05))
        field = scene.field()
        xy = cam.project(W_from_P.inverse().apply(field.xyz))
        inside = np.isfinite(xy).all(1) & (xy[:, 0] > 0) & (xy[:, 1] > 0) & (xy[:, 0] < cam.width - 1) & (xy[:, 1] < cam.height - 1)
        crb = crb_sigma(cam, field.xyz[inside], W_from_P, 0.02)
        z, refused = [], 0
        for _ in range(trials):
            r = photopose.resect(field.ids[inside], xy[inside] + rng.normal(0, 0.02, (inside.sum(), 2)), cam, field)
            if not r.ok:
                refused += 1
                continue
            z.append(pose_error_vec(r.pose, W_from_P) / crb)
        z = np.array(z)
        print(f"{distance:12.0f} {np.sqrt(np.mean(z[:, :3] ** 2)):8.3f} {np.sqrt(np.mean(z[:, 3:] ** 2)):9.3f} {refused:7d}")
    print()


def samples_vs_solvepnp():
    if not SAMPLES.is_dir():
        print(f"shared samples not found at {SAMPLES}")
        return
    cam = photopose.read_camera(SAMPLES / "camera.json")
    field = read_field(SAMPLES / "field.csv")
    truth = json.loads((SAMPLES / "truth.json").read_text())
    d = cam.to_dict()
    K = np.array([[d["fx"], 0, d["cx"]], [0, d["fy"], d["cy"]], [0, 0, 1]])
    dist = np.array([d[k] for k in ("k1", "k2", "p1", "p2", "k3")])
    print("Shared samples: detected centres of the coded targets with true correspondences (IDs checked against truth.json)")
    print(f"{'frame':>6} {'method':<28} {'pts':>4} {'|dt| mm':>9} {'|dang| deg':>11}")
    index = {int(i): k for k, i in enumerate(field.ids)}
    for fr in truth["images"]:
        img = read_image(SAMPLES / fr["image"])
        det = photopose.detect(img, bits=truth["bits"])
        tpos = {t["id"]: np.array([t["x"], t["y"]]) for t in fr["targets"] if t["coded"]}
        keep = [k for k, i in enumerate(det.ids) if i in tpos and i in index and np.linalg.norm(det.xy[k] - tpos[i]) < 1.0]
        ids = det.ids[keep]
        xy = det.xy[keep]
        P = fr["pose_W_from_P"]
        true_pose = photopose.Pose.from_matrix(np.hstack([np.array(P["R"]), np.array(P["t"])[:, None]]), tol=1e-6)
        obj = field.xyz[[index[i] for i in ids]]
        rows = []
        r = photopose.resect(ids, xy, cam, field, match_plain=False)
        rows.append(("photopose.resect", r.pose if r.ok else None))
        for name, flag in (("cv2.solvePnP ITERATIVE", cv2.SOLVEPNP_ITERATIVE), ("cv2.solvePnP SQPNP", cv2.SOLVEPNP_SQPNP)):
            ok, rvec, tvec = cv2.solvePnP(obj, xy, K, dist, flags=flag)
            if flag == cv2.SOLVEPNP_SQPNP:  # SQPnP alone is algebraic: refine as OpenCV users would
                rvec, tvec = cv2.solvePnPRefineLM(obj, xy, K, dist, rvec, tvec)
                name += " + RefineLM"
            pose = photopose.Pose(cv2.Rodrigues(rvec)[0], tvec.ravel()).inverse() if ok else None
            rows.append((name, pose))
        for name, pose in rows:
            if pose is None:
                print(f"{fr['image']:>6} {name:<28} {len(ids):4d} {'refused':>9}")
                continue
            err = correction(pose, true_pose, 0, 0)
            print(f"{fr['image'][:6]:>6} {name:<28} {len(ids):4d} {err.distance_mm:9.5f} {err.angle_deg:11.6f}")
    print()


def main(argv):
    quick = "--quick" in argv
    t0 = time.time()
    samples_vs_solvepnp()
    monte_carlo(50 if quick else 300)
    rendered(2 if quick else 6)
    print(f"({time.time() - t0:.0f} s)")


if __name__ == "__main__":
    main(sys.argv[1:])
