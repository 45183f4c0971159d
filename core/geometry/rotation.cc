#include "geometry/rotation.h"

#include <Eigen/Geometry>
#include <Eigen/SVD>
#include <cmath>

namespace photopose {

Eigen::Matrix3d RotationFromOpk(double omega, double phi, double kappa) {
  const double so = std::sin(omega), co = std::cos(omega);
  const double sp = std::sin(phi), cp = std::cos(phi);
  const double sk = std::sin(kappa), ck = std::cos(kappa);
  Eigen::Matrix3d R;
  R << cp * ck, -cp * sk, sp,
       co * sk + so * sp * ck, co * ck - so * sp * sk, -so * cp,
       so * sk - co * sp * ck, so * ck + co * sp * sk, co * cp;
  return R;
}

Eigen::Matrix3d RotationFromOpk(const Eigen::Vector3d& opk) {
  return RotationFromOpk(opk[0], opk[1], opk[2]);
}

Eigen::Vector3d OpkFromRotation(const Eigen::Matrix3d& R) {
  // ω comes from entries scaled by cos φ, so near gimbal lock it is poorly determined;
  // κ is therefore taken from Rx(ω)ᵀ·R = Ry(φ)·Rz(κ), whose second row is (sin κ, cos κ, 0)
  // whatever φ is. An error in ω is then absorbed by κ and the angles still reproduce R.
  // At exact gimbal lock ω = 0 and κ carries the whole in-plane angle.
  const double omega = std::atan2(-R(1, 2), R(2, 2));
  const Eigen::Matrix3d M = Eigen::AngleAxisd(-omega, Eigen::Vector3d::UnitX()) * R;
  const double kappa = std::atan2(M(1, 0), M(1, 1));
  // atan2 rather than asin(R02): the same angle for a proper rotation, but accurate near ±90°.
  const double phi = std::atan2(R(0, 2), std::hypot(R(0, 0), R(0, 1)));
  return {omega, phi, kappa};
}

bool IsRotation(const Eigen::Matrix3d& R, double tol) {
  if (!R.allFinite()) return false;
  const double err = (R.transpose() * R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
  return err <= tol && R.determinant() > 0.0;
}

Eigen::Matrix3d NearestRotation(const Eigen::Matrix3d& M) {
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(M, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Matrix3d D = Eigen::Matrix3d::Identity();
  D(2, 2) = (svd.matrixU() * svd.matrixV().transpose()).determinant() < 0 ? -1.0 : 1.0;
  return svd.matrixU() * D * svd.matrixV().transpose();
}

Eigen::Vector3d RotationVectorFromRotation(const Eigen::Matrix3d& R) {
  const Eigen::AngleAxisd aa(R);
  return aa.axis() * aa.angle();
}

Eigen::Matrix3d RotationFromRotationVector(const Eigen::Vector3d& rotvec) {
  const double angle = rotvec.norm();
  if (angle < 1e-300) return Eigen::Matrix3d::Identity();
  return Eigen::AngleAxisd(angle, rotvec / angle).toRotationMatrix();
}

}  // namespace photopose
