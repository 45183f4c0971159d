#pragma once
// Rotations in the (ω, φ, κ) convention of SPEC.md §1: R = Rx(ω) · Ry(φ) · Rz(κ), radians.

#include <Eigen/Core>
#include <Eigen/LU>

namespace photopose {

// R = Rx(omega) · Ry(phi) · Rz(kappa).
Eigen::Matrix3d RotationFromOpk(double omega_rad, double phi_rad, double kappa_rad);
Eigen::Matrix3d RotationFromOpk(const Eigen::Vector3d& opk_rad);

// Inverse of RotationFromOpk, φ in [-π/2, π/2], ω and κ in (-π, π]. Near gimbal lock
// (|φ| → 90°) only ω ± κ is defined: the returned angles still reproduce R to rounding,
// and at exact lock ω = 0.
Eigen::Vector3d OpkFromRotation(const Eigen::Matrix3d& R);

// True when R is orthonormal with det +1 to within tol (max abs entry of RᵀR − I).
bool IsRotation(const Eigen::Matrix3d& R, double tol = 1e-9);

// The rotation nearest to M in the Frobenius norm (SVD projection, det forced to +1).
Eigen::Matrix3d NearestRotation(const Eigen::Matrix3d& M);

// Rotation vector (axis · angle, radians) of R, and back. Small-angle corrections use these.
Eigen::Vector3d RotationVectorFromRotation(const Eigen::Matrix3d& R);
Eigen::Matrix3d RotationFromRotationVector(const Eigen::Vector3d& rotvec);

}  // namespace photopose
