#pragma once
// Bundle adjustment of a photogrammetric block (Ceres): camera poses, object points and,
// optionally, the intrinsics of the SPEC "opencv" camera model (self-calibration).
//
// Observation equation, per image i and point j (SPEC.md §2):
//   X_P = R_i · X_j + t_i                      (P_from_C of image i, angle-axis + t)
//   x = X_P.x / X_P.z,  y = X_P.y / X_P.z,  r² = x² + y²
//   x' = x·(1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2x²)
//   y' = y·(1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2y²) + 2 p2 x y
//   u = fx·x' + cx,  v = fy·y' + cy           minimised: Σ ρ(|(u,v) − observed|² / σ²)
// C is the object frame of the block; with control points it is the control's frame.

#include <Eigen/Core>
#include <string>
#include <vector>

#include "geometry/pose.h"

namespace photopose {

// Intrinsics in this order (OpenCV's, fx fy cx cy then distCoeffs k1 k2 p1 p2 k3).
using Intrinsics = Eigen::Matrix<double, 9, 1>;
enum IntrinsicIndex { kFx = 0, kFy, kCx, kCy, kK1, kK2, kP1, kP2, kK3, kNumIntrinsics };

// The projection above for one point in P; templated so Ceres can differentiate it.
template <typename T>
void ProjectOpenCv(const T* intr, T fy_over_fx, bool equal_focal, const T* p, T* uv) {
  const T x = p[0] / p[2], y = p[1] / p[2];
  const T r2 = x * x + y * y;
  const T radial = T(1) + r2 * (intr[kK1] + r2 * (intr[kK2] + r2 * intr[kK3]));
  const T xd = x * radial + T(2) * intr[kP1] * x * y + intr[kP2] * (r2 + T(2) * x * x);
  const T yd = y * radial + intr[kP1] * (r2 + T(2) * y * y) + T(2) * intr[kP2] * x * y;
  const T fy = equal_focal ? intr[kFx] * fy_over_fx : intr[kFy];
  uv[0] = intr[kFx] * xd + intr[kCx];
  uv[1] = fy * yd + intr[kCy];
}

struct BundleObservation {
  int image = 0;
  int point = 0;
  Eigen::Vector2d xy_px = Eigen::Vector2d::Zero();
};

// A control point: the coordinates of a block point measured independently (laser tracker),
// used as weighted observations, so the block's frame C becomes the control's frame.
struct BundleControl {
  int point = 0;
  Eigen::Vector3d xyz_mm = Eigen::Vector3d::Zero();
  Eigen::Vector3d sigma_mm = Eigen::Vector3d::Constant(0.015);
};

enum class RobustLoss { kNone, kHuber, kCauchy };
enum class BundleSolver { kSparseSchur, kIterativeSchur, kDenseSchur };

struct BundleOptions {
  double sigma_px = 0.05;  // a-priori σ of an image coordinate (weights; σ0 is estimated)
  RobustLoss loss = RobustLoss::kHuber;
  double loss_scale_px = 0.5;  // where the loss leaves the quadratic, in px of residual

  bool self_calibrate = false;
  bool calibrate_focal = true;            // principal distance (fx, and fy with it)
  bool calibrate_principal_point = true;  // cx, cy
  bool calibrate_radial = true;           // k1 k2 k3
  bool calibrate_decentring = true;       // p1 p2
  bool equal_focal = true;                // fy = fx · (fy/fx of the start values): square pixels

  // Outlier rejection: after each adjustment, observations with |r| > max(k·σ0, min,
  // half the largest |r|) are removed and the block re-adjusted, at most this many rounds.
  double reject_k = 4.0;
  double reject_min_px = 0.1;
  int max_reject_rounds = 10;
  int min_rays_per_point = 2;  // points left with fewer observations are dropped

  BundleSolver solver = BundleSolver::kSparseSchur;
  int max_iterations = 100;
  double function_tolerance = 1e-12;
  double parameter_tolerance = 1e-12;
  int num_threads = 1;

  bool compute_covariance = true;
  // Covariances are dense (u² memory, u³ time: ~0.1 s for u = 500, some s for 2500);
  // larger blocks get no σ (and a warning).
  int max_covariance_unknowns = 2500;
  // Self-calibration needs geometry (convergent, rolled views). Poor geometry shows as an
  // intrinsic whose σ moves the image by much more than the noise: warn when σ_k's largest
  // effect on an observed image position exceeds this many σ0.
  double max_intrinsic_effect = 10.0;

  void Check() const;
};

struct BundleSummary {
  bool converged = false;
  std::string message;  // Ceres's termination message of the last round
  int num_images = 0, num_points = 0, num_observations = 0, num_rejected = 0;
  int num_rounds = 0, num_iterations = 0;
  double rms_px = 0.0;     // RMS of the accepted residuals (per coordinate)
  double sigma0_px = 0.0;  // a-posteriori σ of an image coordinate
  double initial_rms_px = 0.0;
  double time_s = 0.0;
  bool free_network = false;  // no control: σ refer to the inner-constraint datum of the points
  // Largest |correlation| of each intrinsic with any pose parameter, and the largest shift
  // of an observed image position that its σ causes, in units of σ0 (0 when not estimated).
  Intrinsics max_correlation_with_pose = Intrinsics::Zero();
  Intrinsics intrinsic_effect = Intrinsics::Zero();
  std::vector<std::string> warnings;
};

struct BundleResult {
  std::vector<Pose> world_from_camera;  // C_from_P per image
  Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor> points_mm;  // in C
  Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor> point_sigma_mm;  // NaN if not computed
  Eigen::Matrix<double, Eigen::Dynamic, 9, Eigen::RowMajor> point_covariance;  // 3×3 per row, mm²
  Intrinsics intrinsics = Intrinsics::Zero();
  Intrinsics intrinsic_sigma = Intrinsics::Zero();  // 0 for fixed ones
  Eigen::Matrix<double, 9, 9> intrinsic_correlation = Eigen::Matrix<double, 9, 9>::Identity();
  Eigen::Matrix<double, Eigen::Dynamic, 2, Eigen::RowMajor> residuals_px;  // projected − observed
  std::vector<bool> inlier;             // per observation
  Eigen::VectorXd image_rms_px;         // per image, accepted observations
  Eigen::VectorXi point_rays;           // accepted observations per point
  std::vector<bool> point_valid;        // false: dropped (too few rays)
  Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor> control_residuals_mm;  // measured − adjusted
  BundleSummary summary;
};

// Adjusts the block from the given start values. camera_start is the start camera
// (intrinsics), width/height unused here. Throws std::invalid_argument on inconsistent input
// (indices out of range, non-finite values, a point in front of no camera at the start).
// Without ≥ 3 control points the gauge is fixed during the solve by the first camera's pose
// and its distance to the second, and the σ refer to the inner-constraint datum of the points.
BundleResult BundleAdjust(const std::vector<Pose>& world_from_camera_start,
                          const Eigen::Ref<const Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>>& points_start,
                          const Intrinsics& intrinsics_start, const std::vector<BundleObservation>& observations,
                          const std::vector<BundleControl>& controls = {}, const BundleOptions& options = {});

// The projection of points (N×3 in C) into one image: for tests and the workflow.
Eigen::Matrix<double, Eigen::Dynamic, 2, Eigen::RowMajor> ProjectPoints(
    const Intrinsics& intrinsics, const Pose& world_from_camera,
    const Eigen::Ref<const Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>>& points);

}  // namespace photopose
