#pragma once
// A rigid pose between two frames (SPEC.md §1). A pose named B_from_A maps points of A into B:
//   p_B = R · p_A + t        (t is A's origin expressed in B)

#include <Eigen/Core>
#include <Eigen/LU>

namespace photopose {

struct Pose {
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Eigen::Vector3d t = Eigen::Vector3d::Zero();

  Pose() = default;
  Pose(const Eigen::Matrix3d& R_, const Eigen::Vector3d& t_) : R(R_), t(t_) {}

  // From a 3×4 or 4×4 matrix [R | t]. Throws unless R is a rotation within tol; with
  // orthonormalize, R is replaced by its nearest rotation first (for published, rounded
  // matrices), which still throws when it is further than 1e-2 from one.
  static Pose FromMatrix(const Eigen::MatrixXd& m, bool orthonormalize = false, double tol = 1e-9);
  // (x, y, z) in mm and (ω, φ, κ) in radians.
  static Pose FromOpk(const Eigen::Matrix<double, 6, 1>& xyz_opk_rad);

  Eigen::Matrix4d Matrix() const;
  // (x, y, z, ω, φ, κ): mm and radians.
  Eigen::Matrix<double, 6, 1> Opk() const;

  // (C_from_B ∘ B_from_A) = C_from_A:  R = R_cb · R_ba,  t = R_cb · t_ba + t_cb.
  Pose operator*(const Pose& b_from_a) const;
  // A_from_B from B_from_A:  R' = Rᵀ,  t' = −Rᵀ · t.
  Pose Inverse() const;

  Eigen::Vector3d operator*(const Eigen::Vector3d& p) const { return R * p + t; }
  // Applies the pose to each row of an N×3 array.
  Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor> Apply(
      const Eigen::Ref<const Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>>& points) const;
};

}  // namespace photopose
