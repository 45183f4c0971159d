"""End pose (W_from_M = W_from_P ∘ P_from_M), its σ, the error codes, and the correction."""

from types import SimpleNamespace

import numpy as np
import pytest

import photopose
from photopose import Pose
from photopose import pipeline
from photopose import uncertainty as unc
from photopose.io import TargetField

M_FROM_P = Pose.from_opk(40.0, -120.0, 85.0, 178.0, 2.0, -91.0)
W_FROM_P = Pose.from_opk(480.0, 530.0, -1020.0, 175.0, -4.0, 12.0)


def random_cov(rng, s_mm=0.02, s_rad=2e-5):
    A = rng.normal(size=(6, 6)) * np.array([s_mm] * 3 + [s_rad] * 3)[:, None]
    return A @ A.T + np.diag([s_mm**2] * 3 + [s_rad**2] * 3) * 0.1


def opk_perturbed(pose, dv):
    v = pose.opk() + np.concatenate([dv[:3], np.degrees(dv[3:])])
    return Pose.from_opk(*v)


def test_jacobians_match_finite_differences():
    h = 1e-6
    for f, J, args in (
        (lambda a, b: a @ b, lambda a, b: np.hstack(unc.compose_jacobians(a, b)), (W_FROM_P, M_FROM_P)),
        (lambda a: a.inverse(), unc.inverse_jacobian, (W_FROM_P,)),
    ):
        y0 = f(*args)
        num = []
        for k, a in enumerate(args):
            for i in range(6):
                e = np.zeros(6)
                e[i] = h
                pa = list(args)
                pa[k] = unc.perturb(a, e)
                pm = list(args)
                pm[k] = unc.perturb(a, -e)
                num.append((unc.tangent_difference(f(*pa), y0) - unc.tangent_difference(f(*pm), y0)) / (2 * h))
        np.testing.assert_allclose(np.array(num).T, J(*args), atol=1e-5)


def test_opk_rate_matrix_matches_finite_differences():
    opk = np.radians([20.0, -35.0, 140.0])
    R0 = photopose.rotation_from_opk(*np.degrees(opk))
    h = 1e-7
    cols = []
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        cols.append(unc.log_so3(photopose.rotation_from_opk(*np.degrees(opk + e)) @ R0.T) / h)
    np.testing.assert_allclose(np.array(cols).T, unc.opk_rate_matrix(opk), atol=1e-6)


def test_log_exp_roundtrip_including_near_pi():
    rng = np.random.default_rng(1)
    for angle in (1e-10, 1e-4, 0.5, 3.0, np.pi - 1e-7, np.pi):
        axis = rng.normal(size=3)
        w = angle * axis / np.linalg.norm(axis)
        R = unc.exp_so3(w)
        np.testing.assert_allclose(unc.exp_so3(unc.log_so3(R)), R, atol=1e-9)


def test_end_pose_sigma_matches_monte_carlo():
    rng = np.random.default_rng(7)
    cov = random_cov(rng)
    W_from_M, cov_M = pipeline.end_pose_covariance(W_FROM_P, cov, M_FROM_P)
    np.testing.assert_allclose(W_from_M.matrix, (W_FROM_P @ M_FROM_P.inverse()).matrix, atol=1e-12)
    L = np.linalg.cholesky(cov)
    samples = []
    ref = W_from_M.opk()
    for _ in range(4000):
        p = opk_perturbed(W_FROM_P, L @ rng.normal(size=6)) @ M_FROM_P.inverse()
        d = p.opk() - ref
        d[3:] = np.radians((d[3:] + 180) % 360 - 180)
        samples.append(d)
    mc = np.cov(np.array(samples).T)
    s_mc, s_lin = np.sqrt(np.diag(mc)), np.sqrt(np.diag(cov_M))
    np.testing.assert_allclose(s_lin, s_mc, rtol=0.06)
    # The lever arm matters: σ of W_from_M's position is not σ of the camera's position.
    assert not np.allclose(s_lin[:3], np.sqrt(np.diag(cov))[:3], rtol=0.05)


def test_end_pose_sigma_with_hand_eye_covariance_adds():
    rng = np.random.default_rng(3)
    cov, cov_he = random_cov(rng), random_cov(rng, 0.01, 1e-5)
    _, a = pipeline.end_pose_covariance(W_FROM_P, cov, M_FROM_P)
    _, b = pipeline.end_pose_covariance(W_FROM_P, cov, M_FROM_P, cov_he)
    assert (np.diag(b) > np.diag(a)).all()
    # Monte Carlo over the hand-eye part alone.
    _, c = pipeline.end_pose_covariance(W_FROM_P, np.zeros((6, 6)), M_FROM_P, cov_he)
    L = np.linalg.cholesky(cov_he)
    ref = (W_FROM_P @ M_FROM_P.inverse()).opk()
    d = []
    for _ in range(3000):
        v = (W_FROM_P @ opk_perturbed(M_FROM_P, L @ rng.normal(size=6)).inverse()).opk() - ref
        v[3:] = np.radians((v[3:] + 180) % 360 - 180)
        d.append(v)
    np.testing.assert_allclose(np.sqrt(np.diag(c)), np.std(d, axis=0, ddof=1), rtol=0.06)


# --- measure_end_pose with the detection and resection replaced by fakes of their interfaces ---

FIELD = TargetField(np.arange(10, 30, dtype=np.int64), np.zeros((20, 3)))


def fake_detect(ids):
    def detect(image, bits=14, **options):
        assert bits == 14 and not options
        return SimpleNamespace(ids=np.array(ids, dtype=np.int64), xy=np.zeros((len(ids), 2)))

    return detect


def fake_resect(ok=True, rms=0.05, n=12, reason="", cov=None):
    def resect(dets, camera, field, *, prior=None, **options):
        return SimpleNamespace(ok=ok, reason=reason, pose=W_FROM_P if ok else None, rms_px=rms, n_points=n,
                               covariance=cov if cov is not None else np.diag([1e-4] * 3 + [1e-10] * 3))

    return resect


@pytest.fixture
def fakes(monkeypatch):
    def install(ids, **resect_kw):
        monkeypatch.setattr(photopose, "detect", fake_detect(ids), raising=False)
        monkeypatch.setattr(photopose, "resect", fake_resect(**resect_kw), raising=False)

    return install


def test_measure_end_pose_ok(fakes):
    fakes(list(range(10, 22)) + [-1, -1, 999])
    r = pipeline.measure_end_pose(np.zeros((4, 4), np.uint8), None, FIELD, M_FROM_P)
    assert r.ok and r.error_code == 0 and r.reason == ""
    np.testing.assert_allclose(r.W_from_M.matrix, (W_FROM_P @ M_FROM_P.inverse()).matrix, atol=1e-12)
    assert r.sigma.shape == (6,) and (r.sigma > 0).all()
    assert set(r.timing_ms) >= {"detect", "resect", "total"}
    js = r.to_json()
    assert {"R", "t", "omega_phi_kappa_deg", "rms_px", "n_points", "sigma"} <= set(js)


def test_measure_end_pose_too_few_targets(fakes):
    fakes([10, 11, 12, -1, -1, -1, 500, 501])  # plain dots and unknown codes do not count
    r = pipeline.measure_end_pose(np.zeros((4, 4), np.uint8), None, FIELD, M_FROM_P)
    assert not r.ok and r.error_code == pipeline.ERROR_TOO_FEW_TARGETS and "3" in r.reason
    assert r.W_from_M is None and r.sigma is None


def test_measure_end_pose_quality_gate(fakes):
    fakes(list(range(10, 22)), rms=0.9)
    r = pipeline.measure_end_pose(np.zeros((4, 4), np.uint8), None, FIELD, M_FROM_P)
    assert not r.ok and r.error_code == pipeline.ERROR_QUALITY_GATE and "RMS" in r.reason and r.W_from_M is None
    r = pipeline.measure_end_pose(np.zeros((4, 4), np.uint8), None, FIELD, M_FROM_P, max_rms_px=1.0, max_sigma_mm=0.001)
    assert not r.ok and r.error_code == pipeline.ERROR_QUALITY_GATE and "sigma" in r.reason


def test_measure_end_pose_resection_refused(fakes):
    fakes(list(range(10, 22)), ok=False, reason="degenerate geometry")
    r = pipeline.measure_end_pose(np.zeros((4, 4), np.uint8), None, FIELD, M_FROM_P)
    assert not r.ok and r.error_code == pipeline.ERROR_QUALITY_GATE and "degenerate" in r.reason


def test_measure_end_pose_rejects_unknown_option(fakes):
    fakes(list(range(10, 22)))
    with pytest.raises(ValueError, match="max_rms"):
        pipeline.measure_end_pose(np.zeros((4, 4), np.uint8), None, FIELD, M_FROM_P, max_rms=1.0)


# --- correction ---


def test_correction_reaches_the_commanded_pose():
    meas = Pose.from_opk(1000.0, 200.0, 300.0, 10.0, -20.0, 30.0)
    cmd = Pose.from_opk(1000.5, 199.8, 300.1, 10.02, -20.01, 29.97)
    c = pipeline.correction(meas, cmd, tol_mm=1.0, tol_deg=0.1)
    np.testing.assert_allclose(c.d_mm, [0.5, -0.2, 0.1], atol=1e-9)
    # Applying it to the measured pose (rotation about the control point, W axes) gives the commanded.
    R = unc.exp_so3(np.radians(c.r_deg)) @ meas.R
    np.testing.assert_allclose(R, cmd.R, atol=1e-12)
    np.testing.assert_allclose(meas.t + c.d_mm, cmd.t, atol=1e-9)
    assert c.in_tolerance and c.vector.shape == (6,)
    assert not pipeline.correction(meas, cmd, tol_mm=0.5, tol_deg=0.1).in_tolerance
    assert not pipeline.correction(meas, cmd, tol_mm=1.0, tol_deg=0.01).in_tolerance


def test_correction_small_angle_components_are_w_axes():
    meas = Pose.from_opk(0, 0, 0, 30.0, 40.0, -50.0)
    for axis in range(3):
        w = np.zeros(3)
        w[axis] = np.radians(0.01)
        cmd = Pose(unc.exp_so3(w) @ meas.R, meas.t)
        c = pipeline.correction(meas, cmd, 0.1, 0.1)
        np.testing.assert_allclose(c.r_deg, np.degrees(w), atol=1e-12)
        assert c.distance_mm == 0.0 and c.angle_deg == pytest.approx(0.01)


def test_correction_rejects_bad_tolerance():
    with pytest.raises(ValueError, match="tol_mm"):
        pipeline.correction(Pose(), Pose(), -1.0, 0.1)
    with pytest.raises(ValueError, match="tol_deg"):
        pipeline.correction(Pose(), Pose(), 1.0, float("nan"))


def test_measure_end_pose_on_the_shared_samples(samples):
    """The real detection and resection on the independent renderer's frames."""
    import json

    from photopose.imageio import read_image
    from photopose.io import read_field

    camera = photopose.read_camera(samples / "camera.json")
    field = read_field(samples / "field.csv")
    truth = json.loads((samples / "truth.json").read_text())["images"]
    for frame in truth:
        W_from_P = Pose(np.array(frame["pose_W_from_P"]["R"]), np.array(frame["pose_W_from_P"]["t"]))
        r = pipeline.measure_end_pose(read_image(samples / frame["image"]), camera, field, M_FROM_P)
        assert r.ok, r.reason
        true_W_from_M = W_from_P @ M_FROM_P.inverse()
        err = unc.tangent_difference(r.W_from_M, true_W_from_M)
        assert np.linalg.norm(err[:3]) < 0.1 and np.degrees(np.linalg.norm(err[3:])) < 0.005, (err, r.sigma)
        # The error is within a few σ of the propagated uncertainty.
        assert (np.abs(r.W_from_M.opk() - true_W_from_M.opk()) < 5 * r.sigma + np.r_[0.01, 0.01, 0.01, 1e-4, 1e-4, 1e-4]).all()
        assert r.error_code == 0 and r.n_points >= 6 and r.timing_ms["total"] > 0
    blank = np.zeros((2048, 2448), np.uint8)
    r = pipeline.measure_end_pose(blank, camera, field, M_FROM_P)
    assert not r.ok and r.error_code == pipeline.ERROR_TOO_FEW_TARGETS
