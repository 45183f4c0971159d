#include "geometry/pose.h"

#include "common/check.h"
#include "geometry/rotation.h"

namespace photopose {

Pose Pose::FromMatrix(const Eigen::MatrixXd& m, bool orthonormalize, double tol) {
  PHOTOPOSE_CHECK((m.rows() == 3 || m.rows() == 4) && m.cols() == 4,
                  "pose matrix must be 3x4 or 4x4, got ", m.rows(), "x", m.cols());
  PHOTOPOSE_CHECK(m.allFinite(), "pose matrix has non-finite entries");
  if (m.rows() == 4) {
    const Eigen::RowVector4d last = m.row(3);
    PHOTOPOSE_CHECK((last - Eigen::RowVector4d(0, 0, 0, 1)).cwiseAbs().maxCoeff() <= tol,
                    "last row of a 4x4 pose matrix must be [0 0 0 1]");
  }
  Eigen::Matrix3d R = m.block<3, 3>(0, 0);
  if (orthonormalize) {
    const Eigen::Matrix3d nearest = NearestRotation(R);
    PHOTOPOSE_CHECK((nearest - R).cwiseAbs().maxCoeff() <= 1e-2 && R.determinant() > 0,
                    "matrix is too far from a rotation to orthonormalize");
    R = nearest;
  }
  PHOTOPOSE_CHECK(IsRotation(R, tol), "matrix is not a rotation (orthonormal, det +1) within ", tol);
  return Pose(R, m.block<3, 1>(0, 3));
}

Pose Pose::FromOpk(const Eigen::Matrix<double, 6, 1>& v) {
  return Pose(RotationFromOpk(v.tail<3>()), v.head<3>());
}

Eigen::Matrix4d Pose::Matrix() const {
  Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
  m.block<3, 3>(0, 0) = R;
  m.block<3, 1>(0, 3) = t;
  return m;
}

Eigen::Matrix<double, 6, 1> Pose::Opk() const {
  Eigen::Matrix<double, 6, 1> v;
  v << t, OpkFromRotation(R);
  return v;
}

Pose Pose::operator*(const Pose& b_from_a) const { return Pose(R * b_from_a.R, R * b_from_a.t + t); }

Pose Pose::Inverse() const { return Pose(R.transpose(), -(R.transpose() * t)); }

Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor> Pose::Apply(
    const Eigen::Ref<const Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>>& points) const {
  return (points * R.transpose()).rowwise() + t.transpose();
}

}  // namespace photopose
