#include "geometry/datum.h"

#include <Eigen/SVD>
#include <cmath>

#include "common/check.h"

namespace photopose {

void DatumOptions::Check() const {
  PHOTOPOSE_CHECK(min_spread_ratio >= 0 && min_spread_ratio < 1, "min_spread_ratio must be in [0, 1)");
}

namespace {

// σ₂/σ₁ of the weighted, centred points: 0 when they lie on a line.
double SpreadRatio(const Points3& centred, const Eigen::VectorXd& w) {
  const Eigen::Matrix3d cov = centred.transpose() * w.asDiagonal() * centred;
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(cov);
  const Eigen::Vector3d s = svd.singularValues();
  return s[0] > 0 ? std::sqrt(s[1] / s[0]) : 0.0;
}

}  // namespace

DatumResult DatumTransform(const Eigen::Ref<const Points3>& src, const Eigen::Ref<const Points3>& dst,
                           const DatumOptions& options, const Eigen::VectorXd& weights) {
  options.Check();
  const Eigen::Index n = src.rows();
  PHOTOPOSE_CHECK(dst.rows() == n, "datum transform: ", n, " source points but ", dst.rows(), " destination points");
  PHOTOPOSE_CHECK(src.allFinite() && dst.allFinite(), "datum transform: non-finite coordinates");
  Eigen::VectorXd w = weights.size() == 0 ? Eigen::VectorXd::Ones(n) : weights;
  PHOTOPOSE_CHECK(w.size() == n, "datum transform: ", w.size(), " weights for ", n, " points");
  PHOTOPOSE_CHECK(w.allFinite() && (w.array() >= 0).all(), "datum transform: weights must be finite and >= 0");
  const Eigen::Index used = (w.array() > 0).count();
  PHOTOPOSE_CHECK(used >= 3, "datum transform needs at least 3 common points, got ", used);

  const double w_sum = w.sum();
  const Eigen::RowVector3d src_mean = (w.transpose() * src) / w_sum;
  const Eigen::RowVector3d dst_mean = (w.transpose() * dst) / w_sum;
  const Points3 src_c = src.rowwise() - src_mean;
  const Points3 dst_c = dst.rowwise() - dst_mean;

  DatumResult result;
  result.summary.num_points = static_cast<int>(n);
  result.summary.spread_ratio = SpreadRatio(src_c, w);
  PHOTOPOSE_CHECK(result.summary.spread_ratio > options.min_spread_ratio,
                  "datum transform: source points are collinear (spread ratio ", result.summary.spread_ratio, ")");
  PHOTOPOSE_CHECK(SpreadRatio(dst_c, w) > options.min_spread_ratio,
                  "datum transform: destination points are collinear");

  // H = Σ w (src−s̄)(dst−d̄)ᵀ = U S Vᵀ;  R = V · diag(1, 1, det(V Uᵀ)) · Uᵀ (the last factor
  // turns a reflection into the nearest proper rotation).
  const Eigen::Matrix3d H = src_c.transpose() * w.asDiagonal() * dst_c;
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(H, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Vector3d d(1, 1, (svd.matrixV() * svd.matrixU().transpose()).determinant() < 0 ? -1.0 : 1.0);
  const Eigen::Matrix3d R = svd.matrixV() * d.asDiagonal() * svd.matrixU().transpose();

  double scale = 1.0;
  if (options.estimate_scale) {
    const double src_var = (src_c.rowwise().squaredNorm().transpose() * w)(0);
    scale = svd.singularValues().dot(d) / src_var;
  }
  const Eigen::Vector3d t = dst_mean.transpose() - scale * R * src_mean.transpose();

  result.dst_from_src = Pose(R, t);
  result.scale = scale;
  result.residuals_mm = dst - ((scale * src * R.transpose()).rowwise() + t.transpose());
  const Eigen::VectorXd norms = result.residuals_mm.rowwise().norm();
  result.summary.rms_mm = std::sqrt(norms.squaredNorm() / static_cast<double>(n));
  result.summary.max_mm = norms.maxCoeff();
  return result;
}

}  // namespace photopose
