"""Hand-eye calibration on simulated stations (no images): the seed's Eq. 11, the covariance
propagation against Monte Carlo, the joint multi-station solution and the bad-station flag."""

import numpy as np
import pytest

from photopose import Pose
from photopose.pipeline import correction
from photopose import handeye as he
from photopose import uncertainty as unc
from photopose.errors import InputError
from photopose.io import PointSet

M_FROM_P = Pose.from_opk(60.0, -40.0, 120.0, 2.0, -3.0, 1.5)
CP_IN_M = np.array([[0.0, 0, 0], [180.0, 0, 0], [90.0, 155.9, 0]])
TOOL_IN_M = np.vstack([CP_IN_M, [[180.0, 155.9, 60.0], [-60.0, 90.0, 80.0], [90.0, -70.0, 40.0]]])
SIGMA_CP = 0.02
# A resection's covariance (x, y, z, ω, φ, κ; mm, rad) at about 1 m, correlated like a real one.
_A = np.random.default_rng(0).normal(size=(6, 6)) * np.array([0.004] * 3 + [4e-6] * 3)[:, None]
COV_RESECT = _A @ _A.T + np.diag([0.003**2] * 3 + [3e-6**2] * 3)


def station_poses(rng, n):
    out = []
    for _ in range(n):
        W_from_P = Pose.from_opk(*rng.uniform([300, 300, 950, 170, -15, -180], [700, 700, 1050, 190, 15, 180]))
        out.append((W_from_P, W_from_P @ M_FROM_P.inverse()))
    return out


def measure(rng, W_from_P, W_from_M, names=("CP1", "CP2", "CP3"), nominal=CP_IN_M, bias=None):
    """A simulated station: the resection's W_from_P (drawn from its covariance) and the tracker's points."""
    d = np.linalg.cholesky(COV_RESECT) @ rng.normal(size=6)
    v = W_from_P.opk() + np.concatenate([d[:3], np.degrees(d[3:])])
    meas_P = Pose.from_opk(*v)
    xyz = W_from_M.apply(nominal) + rng.normal(0, SIGMA_CP, nominal.shape)
    if bias is not None:
        xyz = xyz + bias
    pts = PointSet(list(names), xyz, np.full(xyz.shape, SIGMA_CP))
    return meas_P, pts


def make_station(name, meas_P, pts, tool=None):
    cf = he.control_frame(pts, "pts.csv", tool, "tool.csv")
    return he.Station(name, meas_P, unc.tangent_from_opk_cov(meas_P, COV_RESECT), cf.W_from_M, cf.covariance, control=cf)


def angle_deg(a, b):
    return correction(a, b, 0, 0).angle_deg


def test_eq11_exact_without_noise():
    W_from_P, W_from_M = station_poses(np.random.default_rng(1), 1)[0]
    pts = PointSet(["CP1", "CP2", "CP3"], W_from_M.apply(CP_IN_M), None)
    cf = he.control_frame(pts, "pts.csv")
    s = he.Station("s", W_from_P, np.eye(6) * 1e-8, cf.W_from_M, cf.covariance)
    np.testing.assert_allclose(s.M_from_P.matrix, M_FROM_P.matrix, atol=1e-9)
    r = he.solve([s])
    assert r.ok and r.flagged == [] and np.isnan(r.stations[0].chi2)
    np.testing.assert_allclose(r.M_from_P.matrix, M_FROM_P.matrix, atol=1e-9)


def test_control_frame_covariance_matches_monte_carlo():
    rng = np.random.default_rng(2)
    _, W_from_M = station_poses(rng, 1)[0]
    for tool in (None, PointSet([f"CP{i + 1}" for i in range(6)], TOOL_IN_M, None)):
        nominal = CP_IN_M if tool is None else TOOL_IN_M
        names = [f"CP{i + 1}" for i in range(len(nominal))]
        truth = W_from_M.apply(nominal)
        ref = he.control_frame(PointSet(names, truth, np.full(truth.shape, SIGMA_CP)), "p", tool, "t")
        xi = [unc.tangent_difference(he.control_frame(PointSet(names, truth + rng.normal(0, SIGMA_CP, truth.shape),
                                                                np.full(truth.shape, SIGMA_CP)), "p", tool, "t").W_from_M, W_from_M)
              for _ in range(2000)]
        np.testing.assert_allclose(np.sqrt(np.diag(ref.covariance)), np.std(xi, axis=0, ddof=1), rtol=0.07)
    # The tracker's noise model stands in for missing sx, sy, sz.
    cf = he.control_frame(PointSet(names[:3], truth[:3], None), "p")
    np.testing.assert_allclose(cf.sigma_W[:, 0], 0.015 + 0.006 * np.linalg.norm(truth[:3], axis=1) / 1000)


def test_station_covariance_matches_monte_carlo():
    rng = np.random.default_rng(3)
    W_from_P, W_from_M = station_poses(rng, 1)[0]
    st = make_station("s", *measure(np.random.default_rng(0), W_from_P, W_from_M))
    xi = [unc.tangent_difference(make_station("s", *measure(rng, W_from_P, W_from_M)).M_from_P, M_FROM_P) for _ in range(2000)]
    np.testing.assert_allclose(np.sqrt(np.diag(st.covariance)), np.std(xi, axis=0, ddof=1), rtol=0.08)


def test_joint_stations_and_tool_fit_beat_one_station():
    rng = np.random.default_rng(4)
    tool = PointSet([f"CP{i + 1}" for i in range(6)], TOOL_IN_M, None)
    err = {"one": [], "joint4": [], "tool": []}
    for _ in range(150):
        poses = station_poses(rng, 4)
        stations = [make_station(f"s{i}", *measure(rng, *p)) for i, p in enumerate(poses)]
        err["one"].append(angle_deg(he.solve(stations[:1]).M_from_P, M_FROM_P))
        joint = he.solve(stations)
        assert joint.ok
        err["joint4"].append(angle_deg(joint.M_from_P, M_FROM_P))
        ts = make_station("t", *measure(rng, *poses[0], names=tool.names, nominal=TOOL_IN_M), tool=tool)
        err["tool"].append(angle_deg(he.solve([ts]).M_from_P, M_FROM_P))
    med = {k: np.median(v) for k, v in err.items()}
    assert med["one"] / med["joint4"] > 1.7, med
    assert med["one"] / med["tool"] > 1.7, med


def test_stations_average_down_to_their_bound():
    """The demo's 16 stations: the attitude error falls as 1/√n and matches the joint
    covariance (Σ Σᵢ⁻¹)⁻¹, the bound for independent station estimates."""
    rng = np.random.default_rng(7)
    err, bound = {4: [], 16: []}, {4: [], 16: []}
    for _ in range(80):
        stations = [make_station(f"s{i}", *measure(rng, *p)) for i, p in enumerate(station_poses(rng, 16))]
        for n in err:
            r = he.solve(stations[:n])
            err[n].append(angle_deg(r.M_from_P, M_FROM_P) ** 2)
            bound[n].append(np.degrees(np.sqrt(np.trace(r.covariance[3:, 3:]))) ** 2)
    rms = {n: np.sqrt(np.mean(v)) for n, v in err.items()}
    for n in err:
        assert 0.85 < rms[n] / np.sqrt(np.mean(bound[n])) < 1.15, (n, rms, np.sqrt(np.mean(bound[n])))
    assert 1.7 < rms[4] / rms[16] < 2.3, rms


def test_consistent_stations_are_rarely_flagged_and_sigma_is_honest():
    rng = np.random.default_rng(5)
    flagged, z = 0, []
    for _ in range(100):
        stations = [make_station(f"s{i}", *measure(rng, *p)) for i, p in enumerate(station_poses(rng, 4))]
        r = he.solve(stations)
        flagged += len(r.flagged)
        xi = unc.tangent_difference(r.M_from_P, M_FROM_P)
        z.append(xi / np.sqrt(np.diag(r.covariance)))
    assert flagged <= 3
    np.testing.assert_allclose(np.std(z, axis=0), 1.0, atol=0.2)


def test_bad_station_is_flagged_and_left_out():
    rng = np.random.default_rng(6)
    poses = station_poses(rng, 4)
    stations = [make_station(f"s{i}", *measure(rng, *p, bias=np.array([0.0, 0.0, 0.25]) * (i == 2) * np.array([[0], [1], [0]])))
                for i, p in enumerate(poses)]
    r = he.solve(stations)
    assert r.ok and r.flagged == ["s2"], [s.chi2 for s in r.stations]
    assert not r.stations[2].used and r.stations[2].chi2 > he.CHI2_6_999
    good = he.solve([s for i, s in enumerate(stations) if i != 2])
    np.testing.assert_allclose(r.M_from_P.matrix, good.M_from_P.matrix, atol=1e-12)
    # Two stations that disagree cannot be told apart: refused, both flagged.
    r2 = he.solve([stations[0], stations[2]])
    assert not r2.ok and set(r2.flagged) == {"s0", "s2"} and "disagree" in r2.reason
    rms, rows = he.control_point_residuals(r2, [stations[0], stations[2]])
    assert np.isnan(rms) and len(rows) == 6 and not any(row["used"] for row in rows)


def test_datum_rms_is_zero_for_one_3_point_station_and_reports_spread():
    rng = np.random.default_rng(7)
    stations = [make_station(f"s{i}", *measure(rng, *p)) for i, p in enumerate(station_poses(rng, 3))]
    rms1, rows1 = he.control_point_residuals(he.solve(stations[:1]), stations[:1])
    assert rms1 < 1e-9 and len(rows1) == 3
    rms3, rows3 = he.control_point_residuals(he.solve(stations), stations)
    assert 0.005 < rms3 < 0.2 and len(rows3) == 9


def test_control_frame_bad_input():
    pts = PointSet(["CP1", "CP3", "X"], np.eye(3), None)
    with pytest.raises(InputError, match="CP2"):
        he.control_frame(pts, "pts.csv")
    tool = PointSet(["A", "B", "CP1"], np.eye(3), None)
    with pytest.raises(InputError, match="only 1 point name"):
        he.control_frame(pts, "pts.csv", tool, "tool.csv")
    collinear = PointSet(["CP1", "CP2", "CP3"], np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]]), None)
    with pytest.raises(InputError, match="collinear"):
        he.control_frame(collinear, "pts.csv")
