#pragma once
// Space resection: the camera's pose W_from_P from detected targets and a known field.
// Either a pose that passed every gate, or no pose and the reason. See docs/resection.md.
//
// Collinearity (the observation equation refined here), for field point X_W and camera
// position C and attitude R = R_W_from_P:   px = camera.Project(Rᵀ · (X_W − C)).

#include <Eigen/Core>

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "camera/camera.h"
#include "geometry/pose.h"

namespace photopose {

using Matrix6d = Eigen::Matrix<double, 6, 6>;
using Vector6d = Eigen::Matrix<double, 6, 1>;
using ImagePoints = Eigen::Matrix<double, Eigen::Dynamic, 2, Eigen::RowMajor>;
using FieldPoints = Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>;

struct ResectionOptions {
  int min_points = 6;                 // fewer used points: no pose
  double max_rms_px = 1.0;            // RMS of the used points above this: no pose
  double outlier_threshold_px = 3.0;  // RANSAC inlier threshold and final outlier test, px
  double min_inlier_fraction = 0.5;   // of the ID-matched points: fewer agree -> no pose
  int ransac_max_iterations = 500;
  double ransac_confidence = 0.999;
  unsigned ransac_seed = 1;
  bool match_plain = true;            // add plain dots by projection after a first pose
  int min_coded_with_prior = 3;       // fewer than min_points codes: plain dots at a prior need this many agreeing
  double plain_gate_px = 5.0;         // a plain dot matches the projection nearest to it within this...
  double plain_ambiguity_ratio = 2.0;  // ...if the next candidate either way is this much farther
  double ambiguity_rms_ratio = 1.5;   // a distinct second minimum fitting this well -> ambiguous
  double max_condition = 1e7;         // of the correlation matrix of the 6 pose parameters
  double min_line_ratio = 0.05;       // σ₂/σ₁ of the used image points (targets on a line)
  double min_coverage = 0.01;         // bounding-box area of the used points / image area
  double max_sigma_mm = 1.0;          // σ of a position coordinate above this: no pose
  double max_sigma_deg = 0.1;         // σ of an angle above this: no pose
  double min_sigma_px = 0.01;         // floor of the residual σ when scaling the covariance
  int max_iterations = 50;            // Levenberg–Marquardt
  void Check() const;
};

struct ResectionSummary {
  std::string init;               // "prior", "ippe" or "dlt" (from all matches), "ransac"; "" if none
  int n_id_matches = 0;           // detections whose code ID is in the field
  int n_plain_matches = 0;        // plain dots added by projection
  int n_unknown_ids = 0;          // decoded IDs not in the field
  int n_beyond_fold = 0;          // rejected matches that lie beyond the distortion fold at the solution
  std::vector<int64_t> duplicate_ids;  // IDs detected more than once (not used)
  int ransac_iterations = 0;
  int lm_iterations = 0;
  double condition = 0;           // of the pose parameters' correlation matrix
  double line_ratio = 0;          // σ₂/σ₁ of the used image points
  double coverage = 0;            // bounding box of the used points / image area
  double second_minimum_rms_px = 0;  // best distinct alternative (mirror) solution, 0 if none
};

struct ResectionResult {
  bool ok = false;
  std::string reason;             // empty when ok
  Pose world_from_camera;         // the estimate (meaningful when ok; kept for diagnostics)
  double rms_px = 0;              // sqrt(Σ|r|² / n) over used points
  int n_points = 0;               // used points
  std::vector<int64_t> used_ids;  // field ids of the used points
  std::vector<int64_t> outlier_ids;  // field ids matched but rejected
  ImagePoints residuals_px;       // measured − projected, per used point (order of used_ids)
  // Covariance of (x, y, z, ω, φ, κ) of W_from_P (mm, radians): s² (JᵀJ)⁻¹ with
  // s² = max(Σ|r|² / (2n − 6), min_sigma_px²).
  Matrix6d covariance = Matrix6d::Zero();
  Vector6d sigma = Vector6d::Zero();  // sqrt of its diagonal (mm, radians)
  ResectionSummary summary;
};

// ids: code IDs of the detections (−1 for a plain dot); image_px: their centres.
// field_ids / field_xyz: the target field in W. prior: a W_from_P to start from (e.g. the
// last pose); if it does not lead to an acceptable pose the solver starts without it.
ResectionResult Resect(const Eigen::Ref<const Eigen::Matrix<int64_t, Eigen::Dynamic, 1>>& ids,
                       const Eigen::Ref<const ImagePoints>& image_px, const Camera& camera,
                       const Eigen::Ref<const Eigen::Matrix<int64_t, Eigen::Dynamic, 1>>& field_ids,
                       const Eigen::Ref<const FieldPoints>& field_xyz, const std::optional<Pose>& prior,
                       const ResectionOptions& options = {});

// ---- building blocks (exposed for tests and benchmarks) ----

struct RefineResult {
  Pose world_from_camera;
  double cost = 0;        // Σ|r|² px²
  int iterations = 0;
  bool converged = false;
  bool in_front = true;   // every point projects at the start (Z > 0 in P, inside the distortion fold)
  bool beyond_fold = false;  // not in_front because a point lies beyond the distortion fold
  int same_as = -1;       // index of the known refinement this one ran into (RefineOptions::known)
  bool has_coarse = false;  // a coarse phase ran and converged to coarse_pose (RefineOptions::coarse_points)
  Pose coarse_pose;
  Matrix6d normal = Matrix6d::Zero();  // JᵀJ at the solution, parameters (C, δθ_W)
};

struct RefineOptions {
  int max_iterations = 50;
  // With at least twice this many points, iterate first on about this many evenly spread
  // ones (by index) to 1e-5 of the distance, and finish on all; 0: always all points.
  int coarse_points = 0;
  // Earlier refinements of the same points: stop as soon as the iterate is within
  // same_tolerance (of the distance, and rad) of one's solution, or the coarse phase ends
  // within 10× that of its coarse pose (the same minimum of the same subset), reporting its
  // index in RefineResult::same_as.
  const std::vector<RefineResult>* known = nullptr;
  double same_tolerance = 1e-5;
  void Check() const;
};

// Pixel of field point X_W at W_from_P = (R, C) and, optionally, its analytic Jacobian w.r.t.
// (C, δθ_W) where the rotation is perturbed in W: R ← exp(δθ)·R. False if it does not project.
bool ProjectWorldPoint(const Camera& camera, const Eigen::Vector3d& X_W, const Eigen::Matrix3d& R, const Eigen::Vector3d& C,
                       Eigen::Vector2d* px, Eigen::Matrix<double, 2, 6>* d_pose = nullptr);

// Levenberg–Marquardt on the collinearity equations with analytic Jacobians over the 6 pose
// parameters (camera position C in W, and a rotation increment applied in W: R ← exp(δθ)·R).
RefineResult RefinePose(const Camera& camera, const FieldPoints& world, const ImagePoints& image_px, const Pose& start,
                        int max_iterations = 50);
RefineResult RefinePose(const Camera& camera, const FieldPoints& world, const ImagePoints& image_px, const Pose& start,
                        const RefineOptions& options);

// Initial poses from normalised image coordinates without a prior: the two planar (IPPE)
// solutions from the points' best-fit plane. Returns 0, 1 or 2 poses (W_from_P).
std::vector<Pose> PlanarPoses(const FieldPoints& world, const Eigen::Matrix<double, Eigen::Dynamic, 2>& normalized);

}  // namespace photopose
