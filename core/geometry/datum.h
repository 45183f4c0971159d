#pragma once
// Datum transform between two matched point sets by SVD (the seed's Eq. 3–8; Horn/Umeyama):
//   dst_i ≈ s · R · src_i + t        minimising Σ w_i |dst_i − (s·R·src_i + t)|²

#include <Eigen/Core>
#include <string>

#include "geometry/pose.h"

namespace photopose {

using Points3 = Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>;

struct DatumOptions {
  bool estimate_scale = false;  // 7 parameters instead of 6.
  // Points closer than this (relative to the spread) to a common line make the problem
  // degenerate: the rotation about that line is undetermined.
  double min_spread_ratio = 1e-6;
  void Check() const;
};

struct DatumSummary {
  int num_points = 0;
  double rms_mm = 0.0;       // sqrt(Σ|r_i|² / n), unweighted
  double max_mm = 0.0;       // largest |r_i|
  double spread_ratio = 0.0; // σ₂/σ₁ of the centred source points (1 = isotropic, 0 = collinear)
};

struct DatumResult {
  Pose dst_from_src;
  double scale = 1.0;
  Points3 residuals_mm;   // dst_i − (s·R·src_i + t), one row per point
  DatumSummary summary;
};

// Throws std::invalid_argument for mismatched sizes, fewer than 3 points with positive
// weight, non-finite input, negative weights, or collinear points (in src or dst).
// The returned rotation is always proper (det = +1), never a reflection.
DatumResult DatumTransform(const Eigen::Ref<const Points3>& src, const Eigen::Ref<const Points3>& dst,
                           const DatumOptions& options = {},
                           const Eigen::VectorXd& weights = Eigen::VectorXd());

}  // namespace photopose
