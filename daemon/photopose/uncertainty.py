"""First-order propagation of pose covariances through composition and inversion.

A pose B_from_A = (R, t) is perturbed in its *tangent* form, decoupled and on the left,
both parts expressed in B:

    R = Exp(δ) · R̂,    t = t̂ + ρ,        ξ = (ρ [mm], δ [rad])

The interfaces give covariances in (x, y, z, ω, φ, κ) with angles in radians (the
resection's `covariance`); `E(ω, φ, κ)` maps angle rates to δ:  δ = E · d(ω, φ, κ) with
E = [e_x, Rx(ω)·e_y, Rx(ω)·Ry(φ)·e_z]  (R = Rx(ω)·Ry(φ)·Rz(κ), SPEC.md §1).
"""

from __future__ import annotations

import numpy as np


def skew(v) -> np.ndarray:
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def exp_so3(w) -> np.ndarray:
    """Rotation matrix of the rotation vector w (rad), Rodrigues' formula."""
    w = np.asarray(w, dtype=float)
    theta = float(np.linalg.norm(w))
    K = skew(w)
    if theta < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + np.sin(theta) / theta * K + (1.0 - np.cos(theta)) / theta**2 * K @ K


def log_so3(R) -> np.ndarray:
    """Rotation vector (rad) of R, accurate for small angles and up to π."""
    R = np.asarray(R, dtype=float)
    v = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s, c = float(np.linalg.norm(v)), 0.5 * (np.trace(R) - 1.0)
    theta = np.arctan2(s, c)
    if s < 1e-12:
        if c > 0:
            return v
        # θ = π: the axis is the column of R + I with the largest norm.
        B = R + np.eye(3)
        axis = B[:, int(np.argmax(np.linalg.norm(B, axis=0)))]
        return np.pi * axis / np.linalg.norm(axis)
    if c < -0.99:  # near π, v loses precision: take the axis from R + I, sign from v
        B = 0.5 * (R + R.T) - c * np.eye(3)
        axis = B[:, int(np.argmax(np.linalg.norm(B, axis=0)))]
        axis /= np.linalg.norm(axis)
        return theta * (axis if axis @ v >= 0 else -axis)
    return theta / s * v


def opk_rate_matrix(opk_rad) -> np.ndarray:
    """E with δ = E · d(ω, φ, κ) for R = Rx(ω)·Ry(φ)·Rz(κ); singular at φ = ±90°."""
    o, p, _ = opk_rad
    co, so, cp, sp = np.cos(o), np.sin(o), np.cos(p), np.sin(p)
    return np.array([[1.0, 0.0, sp], [0.0, co, -so * cp], [0.0, so, co * cp]])


def _block(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    J = np.zeros((6, 6))
    J[:3, :3], J[3:, 3:] = a, b
    return J


def tangent_from_opk_cov(pose, cov_opk: np.ndarray) -> np.ndarray:
    """Covariance in (x, y, z, ω, φ, κ) [mm, rad] → tangent ξ = (ρ, δ)."""
    J = _block(np.eye(3), opk_rate_matrix(np.radians(pose.opk()[3:])))
    return J @ cov_opk @ J.T


def opk_from_tangent_cov(pose, cov_tangent: np.ndarray) -> np.ndarray:
    """Covariance in tangent ξ = (ρ, δ) → (x, y, z, ω, φ, κ) [mm, rad]."""
    J = _block(np.eye(3), np.linalg.inv(opk_rate_matrix(np.radians(pose.opk()[3:]))))
    return J @ cov_tangent @ J.T


def sigma_from_opk_cov(cov_opk: np.ndarray) -> np.ndarray:
    """The 6 standard deviations (mm, mm, mm, deg, deg, deg) of an (x, y, z, ω, φ, κ) covariance."""
    s = np.sqrt(np.clip(np.diag(cov_opk), 0.0, None))
    s[3:] = np.degrees(s[3:])
    return s


def compose_jacobians(C_from_B, B_from_A) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians of ξ(C_from_A) with respect to ξ(C_from_B) and ξ(B_from_A), where
    C_from_A = C_from_B ∘ B_from_A:  δ = δ₁ + R_cb·δ₂,  ρ = ρ₁ + R_cb·ρ₂ − [R_cb·t_ba]×·δ₁."""
    R = C_from_B.R
    J1 = np.eye(6)
    J1[:3, 3:] = -skew(R @ B_from_A.t)
    return J1, _block(R, R)


def inverse_jacobian(B_from_A) -> np.ndarray:
    """Jacobian of ξ(A_from_B) with respect to ξ(B_from_A):  δ' = −Rᵀ·δ,  ρ' = −Rᵀ·ρ − Rᵀ·[t]×·δ."""
    Rt = B_from_A.R.T
    J = _block(-Rt, -Rt)
    J[:3, 3:] = -Rt @ skew(B_from_A.t)
    return J


def tangent_difference(a, b) -> np.ndarray:
    """ξ such that a = Exp(ξ) · b in the decoupled sense: (t_a − t_b, log(R_a·R_bᵀ))."""
    return np.concatenate([a.t - b.t, log_so3(a.R @ b.R.T)])


def perturb(pose, xi):
    """The pose (Exp(δ)·R, t + ρ) for ξ = (ρ, δ)."""
    from photopose import Pose

    xi = np.asarray(xi, dtype=float)
    return Pose(exp_so3(xi[3:]) @ pose.R, pose.t + xi[:3])
