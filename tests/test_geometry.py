import numpy as np
import pytest

import photopose
from photopose import Pose, datum_transform

rng = np.random.default_rng(7)


def random_pose() -> Pose:
    return Pose.from_opk(*rng.uniform(-1000, 1000, 3), rng.uniform(-180, 180), rng.uniform(-89, 89), rng.uniform(-180, 180))


def test_opk_round_trip_and_convention():
    for _ in range(2000):
        o, p, k = rng.uniform(-180, 180), rng.uniform(-89.999, 89.999), rng.uniform(-180, 180)
        R = photopose.rotation_from_opk(o, p, k)
        np.testing.assert_allclose(photopose.opk_from_rotation(R), [o, p, k], atol=1e-7)
    o, p, k = np.radians([10.0, 20.0, 30.0])
    Rx = np.array([[1, 0, 0], [0, np.cos(o), -np.sin(o)], [0, np.sin(o), np.cos(o)]])
    Ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    Rz = np.array([[np.cos(k), -np.sin(k), 0], [np.sin(k), np.cos(k), 0], [0, 0, 1]])
    np.testing.assert_allclose(photopose.rotation_from_opk(10, 20, 30), Rx @ Ry @ Rz, atol=1e-15)


@pytest.mark.parametrize("phi", [90.0, -90.0, 89.9999999, -89.9999999])
def test_gimbal_lock_reproduces_rotation(phi):
    for _ in range(100):
        R = photopose.rotation_from_opk(rng.uniform(-180, 180), phi, rng.uniform(-180, 180))
        back = photopose.opk_from_rotation(R)
        np.testing.assert_allclose(photopose.rotation_from_opk(*back), R, atol=1e-12)


def test_pose_algebra():
    a, b = random_pose(), random_pose()
    pts = rng.uniform(-500, 500, (10, 3))
    np.testing.assert_allclose((a @ b).apply(pts), a.apply(b.apply(pts)), atol=1e-9)
    np.testing.assert_allclose((a.inverse() @ a).matrix, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(a.inverse().t, -a.R.T @ a.t, atol=1e-12)
    np.testing.assert_allclose(Pose.from_matrix(a.matrix).matrix, a.matrix)
    np.testing.assert_allclose(Pose.from_matrix(a.matrix[:3]).matrix, a.matrix)
    np.testing.assert_allclose(Pose.from_opk(*a.opk()).matrix, a.matrix, atol=1e-9)
    assert a.matrix.shape == (4, 4) and a.opk().shape == (6,)
    import pickle

    np.testing.assert_allclose(pickle.loads(pickle.dumps(a)).matrix, a.matrix)


def test_pose_rejects_non_rotation():
    m = np.eye(4)
    m[0, 0] = -1
    with pytest.raises(ValueError, match="rotation"):
        Pose.from_matrix(m)
    with pytest.raises(ValueError, match="3x4 or 4x4"):
        Pose.from_matrix(np.eye(3))


@pytest.mark.parametrize("scale", [False, True])
def test_datum_recovers_known_transform(scale):
    for _ in range(30):
        truth = random_pose()
        s = rng.uniform(0.999, 1.001) if scale else 1.0
        src = rng.uniform(-800, 800, (15, 3))
        dst = s * src @ truth.R.T + truth.t + rng.normal(0, 0.01, (15, 3))
        r = datum_transform(src, dst, scale=scale)
        np.testing.assert_allclose(r.pose.R, truth.R, atol=1e-4)
        np.testing.assert_allclose(r.pose.t, truth.t, atol=0.05)
        assert abs(r.scale - s) < 3e-5
        assert np.linalg.det(r.pose.R) == pytest.approx(1.0)
        assert r.residuals.shape == (15, 3)
        assert r.rms == pytest.approx(np.sqrt((r.residuals**2).sum(1).mean()))
        assert 0.005 < r.rms < 0.03


def test_datum_weights_remove_a_blunder():
    truth = random_pose()
    src = rng.uniform(-800, 800, (8, 3))
    dst = src @ truth.R.T + truth.t
    dst[3] += [30, 0, 0]
    w = np.ones(8)
    w[3] = 0
    r = datum_transform(src, dst, weights=w)
    np.testing.assert_allclose(r.pose.t, truth.t, atol=1e-8)
    assert r.residuals[3, 0] == pytest.approx(30, abs=1e-6)


def test_datum_never_reflects_and_rejects_degenerate():
    src = rng.uniform(-800, 800, (6, 3))
    mirrored = src * [-1, 1, 1]
    assert np.linalg.det(datum_transform(src, mirrored).pose.R) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="at least 3"):
        datum_transform(src[:2], src[:2])
    line = np.outer(np.arange(5.0), [1, 2, 3])
    with pytest.raises(ValueError, match="collinear"):
        datum_transform(line, line)


def test_control_frame_per_spec_and_fit():
    cp1, cp2, cp3 = np.array([1000.0, 200, 50]), np.array([1000.0, 380, 50]), np.array([900.0, 300, 50])
    w_from_m = photopose.control_frame(cp1, cp2, cp3)
    np.testing.assert_allclose(w_from_m.t, cp1)
    np.testing.assert_allclose(w_from_m.R[:, 0], [0, 1, 0], atol=1e-12)
    assert w_from_m.inverse().apply(cp3)[1] > 0
    nominal = w_from_m.inverse().apply(np.vstack([cp1, cp2, cp3, [950.0, 250, 120]]))
    fit = photopose.control_frame_fit(nominal, w_from_m.apply(nominal))
    np.testing.assert_allclose(fit.pose.matrix, w_from_m.matrix, atol=1e-9)
    with pytest.raises(ValueError, match="collinear"):
        photopose.control_frame(cp1, cp2, 2 * cp2 - cp1)


def test_seed_paper_datum_chain():
    eq14 = np.array([[0.4019, -0.9156, 0.0096, 1247.5383], [-0.9156, -0.4019, -0.0068, 1208.5681], [0.0101, -0.0061, -0.9999, -1134.3060]])
    eq15 = np.array([[-0.5352, -0.0066, -0.8447, 661.2051], [-0.8447, 0.0068, 0.5351, 1482.1980], [0.0022, 1.0000, -0.0093, -1210.3281]])
    eq16 = np.array([[0.5585, 0.0007, -0.8295, 144.4705], [0.8295, -0.0034, 0.5584, 15.5879], [-0.0025, -1.0000, -0.0025, 73.6000]])
    m_from_p = Pose.from_matrix(eq14, orthonormalize=True) @ Pose.from_matrix(eq15, orthonormalize=True)
    np.testing.assert_allclose(m_from_p.R, eq16[:, :3], atol=1e-3)
    np.testing.assert_allclose(m_from_p.t, eq16[:, 3], atol=0.2)
    p_from_m = m_from_p.inverse()
    np.testing.assert_allclose(p_from_m.t, -m_from_p.R.T @ m_from_p.t)
