"""Hand-eye calibration with the laser tracker (issue 5, item 2; docs/handeye.md).

At each calibration station the camera's pose W_from_P comes from a resection and the
control frame's pose W_from_M from the tracker's control points; the seed's Eq. 11 gives

    M_from_P = M_from_W ∘ W_from_P = (W_from_M)⁻¹ ∘ W_from_P.

Several stations are combined by weighted least squares on SE(3): each station's estimate
carries the covariance propagated from its resection and from the tracker's noise on its
control points, and a station that disagrees with the others beyond that covariance is
flagged and left out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field as dc_field

import numpy as np

from photopose import uncertainty as unc
from photopose.errors import InputError

# The tracker's stated noise (1 σ per coordinate): 15 µm + 6 µm per metre of range. Used for
# points given without sx, sy, sz (range from W's origin, the tracker) and by the mocks.
TRACKER_SIGMA_MM = 0.015
TRACKER_SIGMA_MM_PER_M = 0.006

# χ² with 6 degrees of freedom at 99.9 %: a consistent station exceeds it once in 1000.
CHI2_6_999 = 22.458


def tracker_sigma_mm(xyz, tracker_position=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Per-point 1-σ per coordinate (N, mm) of the tracker's noise model."""
    d = np.asarray(xyz, dtype=float).reshape(-1, 3) - np.asarray(tracker_position, dtype=float)
    return TRACKER_SIGMA_MM + TRACKER_SIGMA_MM_PER_M * np.linalg.norm(d, axis=1) / 1000.0


@dataclass
class ControlFrame:
    """W_from_M at one station, from the tracker's control points."""

    W_from_M: object
    covariance: np.ndarray  # 6×6 tangent (ρ, δ) in W, from the points' σ
    names: list[str]  # the points used, in order
    xyz_W: np.ndarray  # their measured coordinates
    sigma_W: np.ndarray  # their 1-σ (N×3)
    nominal_M: np.ndarray | None  # the tool definition's coordinates (None: 3-point frame)
    fit_rms_mm: float  # residual RMS of the tool fit (0 for the 3-point frame)
    method: str  # "3-point" | "tool fit"


def _frame_from_points(xyz: np.ndarray, nominal: np.ndarray | None, weights: np.ndarray | None):
    import photopose

    if nominal is None:
        return photopose.control_frame(xyz[0], xyz[1], xyz[2]), 0.0
    fit = photopose.control_frame_fit(nominal, xyz, weights)
    return fit.pose, float(fit.rms)


def control_frame(points, path: str, tool=None, tool_path: str | None = None) -> ControlFrame:
    """W_from_M from a tracker point file (`points`, a PointSet read from `path`): CP1, CP2,
    CP3 by SPEC.md §5, or, with a tool definition (nominal coordinates in M), every point
    the two files share by an SVD fit. Its covariance is propagated (central differences)
    from the points' σ: the file's sx, sy, sz, else the tracker's noise model."""
    index = points.index()
    if tool is None:
        missing = [n for n in ("CP1", "CP2", "CP3") if n not in index]
        if missing:
            raise InputError(path, f"missing control point(s) {', '.join(missing)} (the control frame needs CP1, CP2, CP3)", field="name")
        names, nominal = ["CP1", "CP2", "CP3"], None
    else:
        tindex = tool.index()
        names = [n for n in tool.names if n in index]
        if len(names) < 3:
            raise InputError(path, f"only {len(names)} point name(s) in common with the tool definition {tool_path}, need at least 3", field="name")
        nominal = tool.xyz[[tindex[n] for n in names]]
    rows = [index[n] for n in names]
    xyz = points.xyz[rows]
    sigma = points.sigma[rows] if points.sigma is not None else np.repeat(tracker_sigma_mm(xyz)[:, None], 3, axis=1)
    weights = None if nominal is None else 1.0 / np.mean(sigma**2, axis=1)
    try:
        W_from_M, rms = _frame_from_points(xyz, nominal, weights)
    except ValueError as e:
        raise InputError(path, str(e)) from None

    # Covariance: J · diag(σ²) · Jᵀ with J by central differences (the frame is smooth in the
    # points; h is far below their noise and far above rounding).
    h = 1e-4
    J = np.zeros((6, xyz.size))
    for k in range(xyz.size):
        dp = np.zeros(xyz.size)
        dp[k] = h
        plus, _ = _frame_from_points(xyz + dp.reshape(xyz.shape), nominal, weights)
        minus, _ = _frame_from_points(xyz - dp.reshape(xyz.shape), nominal, weights)
        J[:, k] = (unc.tangent_difference(plus, W_from_M) - unc.tangent_difference(minus, W_from_M)) / (2 * h)
    cov = J @ np.diag(sigma.reshape(-1) ** 2) @ J.T
    return ControlFrame(W_from_M, cov, names, xyz, sigma, nominal, rms, "3-point" if nominal is None else "tool fit")


@dataclass
class Station:
    """One calibration station: the camera's and the control frame's pose in W, and the
    hand-eye transform they give (the seed's Eq. 11) with its covariance."""

    name: str
    W_from_P: object
    cov_W_from_P: np.ndarray  # tangent (ρ, δ) in W
    W_from_M: object
    cov_W_from_M: np.ndarray  # tangent in W
    M_from_P: object = None
    covariance: np.ndarray = None  # tangent (ρ, δ) of M_from_P, in M
    rms_px: float = math.nan
    n_points: int = 0
    control: ControlFrame | None = None

    def __post_init__(self):
        # M_from_P = M_from_W ∘ W_from_P (Eq. 11).
        M_from_W = self.W_from_M.inverse()
        self.M_from_P = M_from_W @ self.W_from_P
        J1, J2 = unc.compose_jacobians(M_from_W, self.W_from_P)
        Jm = J1 @ unc.inverse_jacobian(self.W_from_M)
        self.covariance = Jm @ self.cov_W_from_M @ Jm.T + J2 @ self.cov_W_from_P @ J2.T


def station_from_resection(name: str, resection, control: ControlFrame) -> Station:
    """A Station from a successful photopose.resect result and the station's control frame."""
    cov = unc.tangent_from_opk_cov(resection.pose, np.asarray(resection.covariance))
    return Station(name, resection.pose, cov, control.W_from_M, control.covariance, rms_px=float(resection.rms_px),
                   n_points=int(resection.n_points), control=control)


@dataclass
class StationResidual:
    name: str
    d_mm: np.ndarray  # t_i − t (M_from_P), mm
    r_deg: np.ndarray  # rotation vector of R_i·Rᵀ, deg
    chi2: float  # Mahalanobis² against the solution from the other stations (NaN: < 2 stations)
    used: bool
    flagged: bool

    def to_json(self) -> dict:
        return {"name": self.name, "d_mm": self.d_mm.tolist(), "distance_mm": float(np.linalg.norm(self.d_mm)),
                "r_deg": self.r_deg.tolist(), "angle_deg": float(np.linalg.norm(self.r_deg)),
                "chi2": None if math.isnan(self.chi2) else self.chi2, "used": self.used, "flagged": self.flagged}


@dataclass
class HandEye:
    """The joint solution M_from_P over the stations that agree."""

    ok: bool
    reason: str
    M_from_P: object
    covariance: np.ndarray  # tangent (ρ, δ) in M
    stations: list[StationResidual] = dc_field(default_factory=list)
    spread_mm: float = math.nan  # RMS distance of the used stations' t from the solution
    spread_deg: float = math.nan  # RMS angle of the used stations' R from the solution

    @property
    def covariance_opk(self) -> np.ndarray:
        """Covariance in (x, y, z, ω, φ, κ) of M_from_P, mm and rad."""
        return unc.opk_from_tangent_cov(self.M_from_P, self.covariance)

    @property
    def sigma(self) -> np.ndarray:
        return unc.sigma_from_opk_cov(self.covariance_opk)

    @property
    def flagged(self) -> list[str]:
        return [s.name for s in self.stations if s.flagged]


def weighted_mean(poses: list, covariances: list, iterations: int = 10):
    """The pose X minimising Σ ξᵢᵀ Σᵢ⁻¹ ξᵢ with ξᵢ = (tᵢ − t, log(Rᵢ·Rᵀ)) (Gauss-Newton on
    SE(3), decoupled tangent); returns X and its covariance (Σ Σᵢ⁻¹)⁻¹."""
    infos = [np.linalg.inv(c) for c in covariances]
    H = sum(infos)
    X = poses[0]
    for _ in range(iterations):
        g = sum(W @ unc.tangent_difference(p, X) for p, W in zip(poses, infos))
        step = np.linalg.solve(H, g)
        X = unc.perturb(X, step)
        if np.abs(step).max() < 1e-13:
            break
    return X, np.linalg.inv(H)


def _chi2(station: Station, others: list[Station]) -> float:
    X, cov = weighted_mean([s.M_from_P for s in others], [s.covariance for s in others])
    r = unc.tangent_difference(station.M_from_P, X)
    return float(r @ np.linalg.solve(station.covariance + cov, r))


def solve(stations: list[Station], max_chi2: float = CHI2_6_999) -> HandEye:
    """Joint hand-eye solution. With three or more stations, the station least consistent
    with the others (χ² of its difference to their joint solution, with both covariances) is
    flagged and dropped while it exceeds `max_chi2`; when the last two disagree neither can
    be blamed and the result is refused (ok False)."""
    if not stations:
        raise ValueError("no calibration station")
    used = list(range(len(stations)))
    chi2 = [math.nan] * len(stations)
    flagged: list[int] = []
    while len(used) >= 2:
        for i in used:
            chi2[i] = _chi2(stations[i], [stations[j] for j in used if j != i])
        worst = max(used, key=lambda i: chi2[i])
        if chi2[worst] <= max_chi2:
            break
        if len(used) == 2:
            flagged += used
            break
        flagged.append(worst)
        used.remove(worst)
    for i in flagged:
        if i in used:
            continue
        chi2[i] = _chi2(stations[i], [stations[j] for j in used])
    X, cov = weighted_mean([stations[i].M_from_P for i in used], [stations[i].covariance for i in used])
    residuals = []
    for i, s in enumerate(stations):
        xi = unc.tangent_difference(s.M_from_P, X)
        residuals.append(StationResidual(s.name, xi[:3], np.degrees(xi[3:]), chi2[i], i in used and i not in flagged, i in flagged))
    d = np.array([np.linalg.norm(r.d_mm) for r in residuals if r.used] or [math.nan])
    a = np.array([np.linalg.norm(r.r_deg) for r in residuals if r.used] or [math.nan])
    ok, reason = True, ""
    if len(flagged) == len(stations):
        ok, reason = False, (f"the last two stations disagree (chi2 {max(chi2[i] for i in used):.1f} > {max_chi2:.1f}): "
                             "add stations to tell which one is wrong")
    return HandEye(ok, reason, X, cov, residuals, float(np.sqrt(np.mean(d**2))), float(np.sqrt(np.mean(a**2))))


def control_point_residuals(result: HandEye, stations: list[Station]) -> tuple[float, list[dict]]:
    """Where each station's tracker points are against where its resection and the joint
    hand-eye transform put them: p_W − W_from_P ∘ P_from_M ∘ p_M, with p_M the tool
    definition, or for the 3-point frame the points' mean coordinates in M over the stations.
    Returns the RMS (datum_rms_mm) and the per-point residuals."""
    used = [s for s, r in zip(stations, result.stations) if r.used and s.control is not None]
    ref = used or [s for s in stations if s.control is not None]  # nothing used: the result is refused anyway
    if not ref:
        return math.nan, []
    P_from_M = result.M_from_P.inverse()
    rows, sq = [], []
    names, nominal = ref[0].control.names, ref[0].control.nominal_M
    if nominal is None:
        names = [n for n in names if all(n in s.control.names for s in ref)]
        nominal = np.mean([s.W_from_M.inverse().apply(s.control.xyz_W[[s.control.names.index(n) for n in names]]) for s in ref], axis=0)
    for s, r in zip(stations, result.stations):
        if s.control is None:
            continue
        idx = [s.control.names.index(n) for n in names if n in s.control.names]
        nom = np.array([nominal[names.index(n)] for n in names if n in s.control.names]).reshape(-1, 3)
        pred = (s.W_from_P @ P_from_M).apply(nom)
        for k, p_pred in zip(idx, pred):
            d = s.control.xyz_W[k] - p_pred
            rows.append({"station": s.name, "name": s.control.names[k], "dx": float(d[0]), "dy": float(d[1]), "dz": float(d[2]),
                         "d": float(np.linalg.norm(d)), "used": r.used})
            if r.used:
                sq.append(float(d @ d))
    return (float(np.sqrt(np.mean(sq))) if sq else math.nan), rows
