#include "geometry/control_frame.h"

#include <Eigen/Geometry>

#include "common/check.h"

namespace photopose {

Pose WorldFromControlFrame(const Eigen::Vector3d& cp1, const Eigen::Vector3d& cp2, const Eigen::Vector3d& cp3) {
  PHOTOPOSE_CHECK(cp1.allFinite() && cp2.allFinite() && cp3.allFinite(), "control points must be finite");
  const Eigen::Vector3d a = cp2 - cp1, b = cp3 - cp1;
  const double scale = std::max(a.norm(), b.norm());
  PHOTOPOSE_CHECK(a.norm() > 1e-9 * std::max(1.0, scale) && scale > 0, "control points CP1 and CP2 coincide");
  const Eigen::Vector3d x = a.normalized();
  const Eigen::Vector3d zn = x.cross(b);
  PHOTOPOSE_CHECK(zn.norm() > 1e-6 * b.norm() && b.norm() > 0, "control points CP1, CP2, CP3 are collinear");
  const Eigen::Vector3d z = zn.normalized();
  const Eigen::Vector3d y = z.cross(x);
  Eigen::Matrix3d R;
  R.col(0) = x;
  R.col(1) = y;
  R.col(2) = z;
  return Pose(R, cp1);
}

DatumResult WorldFromControlFrameFit(const Eigen::Ref<const Points3>& nominal_in_M,
                                     const Eigen::Ref<const Points3>& measured_in_W,
                                     const Eigen::VectorXd& weights) {
  return DatumTransform(nominal_in_M, measured_in_W, DatumOptions{}, weights);
}

}  // namespace photopose
