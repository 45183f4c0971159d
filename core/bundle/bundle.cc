#include "bundle/bundle.h"

#include <ceres/ceres.h>
#include <ceres/rotation.h>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <limits>
#include <memory>
#include <sstream>

#include "common/check.h"
#include "geometry/rotation.h"

namespace photopose {

void BundleOptions::Check() const {
  PHOTOPOSE_CHECK(sigma_px > 0 && std::isfinite(sigma_px), "bundle: sigma_px must be > 0");
  PHOTOPOSE_CHECK(loss_scale_px > 0 && std::isfinite(loss_scale_px), "bundle: loss_scale_px must be > 0");
  PHOTOPOSE_CHECK(reject_k > 0, "bundle: reject_k must be > 0");
  PHOTOPOSE_CHECK(reject_min_px >= 0, "bundle: reject_min_px must be >= 0");
  PHOTOPOSE_CHECK(max_reject_rounds >= 0, "bundle: max_reject_rounds must be >= 0");
  PHOTOPOSE_CHECK(min_rays_per_point >= 2, "bundle: min_rays_per_point must be >= 2");
  PHOTOPOSE_CHECK(max_iterations > 0, "bundle: max_iterations must be > 0");
  PHOTOPOSE_CHECK(function_tolerance > 0 && parameter_tolerance > 0, "bundle: tolerances must be > 0");
  PHOTOPOSE_CHECK(num_threads >= 1, "bundle: num_threads must be >= 1");
  PHOTOPOSE_CHECK(max_covariance_unknowns > 0, "bundle: max_covariance_unknowns must be > 0");
  PHOTOPOSE_CHECK(max_intrinsic_effect > 0, "bundle: max_intrinsic_effect must be > 0");
}

namespace {

using Points3 = Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>;
using Camera6 = std::array<double, 6>;  // P_from_C: angle-axis (rad), t (mm)

struct ReprojectionCost {
  ReprojectionCost(const Eigen::Vector2d& xy, double inv_sigma, double fy_over_fx, bool equal_focal)
      : xy(xy), inv_sigma(inv_sigma), fy_over_fx(fy_over_fx), equal_focal(equal_focal) {}
  template <typename T>
  bool operator()(const T* camera, const T* point, const T* intr, T* residual) const {
    T p[3];
    ceres::AngleAxisRotatePoint(camera, point, p);
    for (int k = 0; k < 3; ++k) p[k] += camera[3 + k];
    T uv[2];
    ProjectOpenCv(intr, T(fy_over_fx), equal_focal, p, uv);
    residual[0] = (uv[0] - xy[0]) * inv_sigma;
    residual[1] = (uv[1] - xy[1]) * inv_sigma;
    return true;
  }
  using Diff = ceres::AutoDiffCostFunction<ReprojectionCost, 2, 6, 3, kNumIntrinsics>;
  Eigen::Vector2d xy;
  double inv_sigma, fy_over_fx;
  bool equal_focal;
};

struct ControlCost {
  template <typename T>
  bool operator()(const T* point, T* residual) const {
    for (int k = 0; k < 3; ++k) residual[k] = (point[k] - xyz[k]) / sigma[k];
    return true;
  }
  Eigen::Vector3d xyz, sigma;
};

// Scale gauge of a free network: the distance of a camera's centre from a fixed one stays
// at its start value (C = −Rᵀ t). A minimal constraint, so it does not change the shape.
struct DistanceGauge {
  template <typename T>
  bool operator()(const T* camera, T* residual) const {
    const T minus_aa[3] = {-camera[0], -camera[1], -camera[2]};
    T c[3];
    ceres::AngleAxisRotatePoint(minus_aa, camera + 3, c);
    const T d = sqrt((c[0] + center0[0]) * (c[0] + center0[0]) + (c[1] + center0[1]) * (c[1] + center0[1]) +
                     (c[2] + center0[2]) * (c[2] + center0[2]));
    residual[0] = (d - distance) * weight;
    return true;
  }
  Eigen::Vector3d center0;  // the fixed camera's centre
  double distance, weight;
};

Camera6 CameraFromPose(const Pose& world_from_camera) {
  const Pose p = world_from_camera.Inverse();
  const Eigen::Vector3d aa = RotationVectorFromRotation(p.R);
  return {aa[0], aa[1], aa[2], p.t[0], p.t[1], p.t[2]};
}

Pose PoseFromCamera(const Camera6& c) {
  return Pose(RotationFromRotationVector(Eigen::Vector3d(c[0], c[1], c[2])), Eigen::Vector3d(c[3], c[4], c[5])).Inverse();
}

}  // namespace

Eigen::Matrix<double, Eigen::Dynamic, 2, Eigen::RowMajor> ProjectPoints(const Intrinsics& intrinsics,
                                                                       const Pose& world_from_camera,
                                                                       const Eigen::Ref<const Points3>& points) {
  const Pose camera_from_world = world_from_camera.Inverse();
  Eigen::Matrix<double, Eigen::Dynamic, 2, Eigen::RowMajor> uv(points.rows(), 2);
  for (Eigen::Index i = 0; i < points.rows(); ++i) {
    const Eigen::Vector3d p = camera_from_world * Eigen::Vector3d(points.row(i).transpose());
    double out[2];
    ProjectOpenCv(intrinsics.data(), 1.0, false, p.data(), out);
    uv(i, 0) = out[0];
    uv(i, 1) = out[1];
  }
  return uv;
}

BundleResult BundleAdjust(const std::vector<Pose>& world_from_camera_start, const Eigen::Ref<const Points3>& points_start,
                          const Intrinsics& intrinsics_start, const std::vector<BundleObservation>& observations,
                          const std::vector<BundleControl>& controls, const BundleOptions& options) {
  options.Check();
  const auto t0 = std::chrono::steady_clock::now();
  const int m = static_cast<int>(world_from_camera_start.size());
  const int n = static_cast<int>(points_start.rows());
  const int n_obs = static_cast<int>(observations.size());
  PHOTOPOSE_CHECK(m >= 2, "bundle: need at least 2 images, got ", m);
  PHOTOPOSE_CHECK(n >= 1 && points_start.allFinite(), "bundle: need finite start points");
  PHOTOPOSE_CHECK(intrinsics_start.allFinite() && intrinsics_start[kFx] > 0 && intrinsics_start[kFy] > 0,
                  "bundle: start intrinsics must be finite with fx, fy > 0");
  PHOTOPOSE_CHECK(controls.empty() || controls.size() >= 3, "bundle: need 0 or at least 3 control points, got ",
                  controls.size());

  std::vector<Camera6> cameras(m);
  for (int i = 0; i < m; ++i) cameras[i] = CameraFromPose(world_from_camera_start[i]);
  Points3 points = points_start;
  Intrinsics intr = intrinsics_start;
  const double fy_over_fx = intr[kFy] / intr[kFx];
  const double inv_sigma = 1.0 / options.sigma_px;

  BundleResult result;
  result.inlier.assign(n_obs, true);
  result.point_valid.assign(n, true);
  result.point_rays = Eigen::VectorXi::Zero(n);
  std::vector<int> image_obs(m, 0);
  for (int k = 0; k < n_obs; ++k) {
    const auto& o = observations[k];
    PHOTOPOSE_CHECK(o.image >= 0 && o.image < m && o.point >= 0 && o.point < n, "bundle: observation ", k,
                    " refers to image ", o.image, " point ", o.point, " out of range");
    PHOTOPOSE_CHECK(o.xy_px.allFinite(), "bundle: observation ", k, " is not finite");
    ++result.point_rays[o.point];
    ++image_obs[o.image];
  }
  for (const auto& c : controls) {
    PHOTOPOSE_CHECK(c.point >= 0 && c.point < n, "bundle: control point index ", c.point, " out of range");
    PHOTOPOSE_CHECK(c.xyz_mm.allFinite() && (c.sigma_mm.array() > 0).all(), "bundle: control ", c.point,
                    " needs finite coordinates and sigma > 0");
  }
  const bool free_network = controls.empty();
  result.summary.free_network = free_network;

  ceres::Problem problem;
  std::vector<ceres::ResidualBlockId> blocks(n_obs, nullptr);
  auto make_loss = [&]() -> ceres::LossFunction* {
    const double a = options.loss_scale_px * inv_sigma;
    switch (options.loss) {
      case RobustLoss::kHuber: return new ceres::HuberLoss(a);
      case RobustLoss::kCauchy: return new ceres::CauchyLoss(a);
      case RobustLoss::kNone: break;
    }
    return nullptr;
  };
  for (int k = 0; k < n_obs; ++k) {
    const auto& o = observations[k];
    if (result.point_rays[o.point] < options.min_rays_per_point) continue;
    blocks[k] = problem.AddResidualBlock(
        new ReprojectionCost::Diff(new ReprojectionCost(o.xy_px, inv_sigma, fy_over_fx, options.equal_focal)), make_loss(),
        cameras[o.image].data(), points.row(o.point).data(), intr.data());
  }
  for (int j = 0; j < n; ++j) result.point_valid[j] = result.point_rays[j] >= options.min_rays_per_point;
  for (int i = 0; i < m; ++i)
    if (image_obs[i] == 0) PHOTOPOSE_CHECK(false, "bundle: image ", i, " has no observations");
  for (const auto& c : controls) {
    if (!result.point_valid[c.point]) continue;
    problem.AddResidualBlock(new ceres::AutoDiffCostFunction<ControlCost, 3, 3>(new ControlCost{c.xyz_mm, c.sigma_mm}),
                             nullptr, points.row(c.point).data());
  }
  if (free_network) {
    problem.SetParameterBlockConstant(cameras[0].data());
    const Eigen::Vector3d c0 = world_from_camera_start[0].t;
    const double d = (world_from_camera_start[1].t - c0).norm();
    PHOTOPOSE_CHECK(d > 0, "bundle: the first two images have the same centre, which leaves the scale free");
    problem.AddResidualBlock(new ceres::AutoDiffCostFunction<DistanceGauge, 1, 6>(new DistanceGauge{c0, d, 1e3 / d}),
                             nullptr, cameras[1].data());
  }

  // Free intrinsics (tangent space of the intrinsics block).
  std::vector<int> free_intr;
  if (options.self_calibrate) {
    for (int k = 0; k < kNumIntrinsics; ++k) {
      const bool on = (k == kFx && options.calibrate_focal) || (k == kFy && options.calibrate_focal && !options.equal_focal) ||
                      ((k == kCx || k == kCy) && options.calibrate_principal_point) ||
                      ((k == kK1 || k == kK2 || k == kK3) && options.calibrate_radial) ||
                      ((k == kP1 || k == kP2) && options.calibrate_decentring);
      if (on) free_intr.push_back(k);
    }
  }
  if (free_intr.empty()) {
    problem.SetParameterBlockConstant(intr.data());
  } else if (static_cast<int>(free_intr.size()) < kNumIntrinsics) {
    std::vector<int> fixed;
    for (int k = 0; k < kNumIntrinsics; ++k)
      if (std::find(free_intr.begin(), free_intr.end(), k) == free_intr.end()) fixed.push_back(k);
    problem.SetManifold(intr.data(), new ceres::SubsetManifold(kNumIntrinsics, fixed));
  }

  ceres::Solver::Options solver;
  solver.linear_solver_type = options.solver == BundleSolver::kSparseSchur      ? ceres::SPARSE_SCHUR
                              : options.solver == BundleSolver::kIterativeSchur ? ceres::ITERATIVE_SCHUR
                                                                                : ceres::DENSE_SCHUR;
  if (options.solver == BundleSolver::kIterativeSchur) solver.preconditioner_type = ceres::SCHUR_JACOBI;
  auto* ordering = new ceres::ParameterBlockOrdering;
  for (int j = 0; j < n; ++j)
    if (result.point_valid[j]) ordering->AddElementToGroup(points.row(j).data(), 0);
  for (int i = 0; i < m; ++i) ordering->AddElementToGroup(cameras[i].data(), 1);
  ordering->AddElementToGroup(intr.data(), 1);
  solver.linear_solver_ordering.reset(ordering);
  solver.max_num_iterations = options.max_iterations;
  solver.function_tolerance = options.function_tolerance;
  solver.parameter_tolerance = options.parameter_tolerance;
  solver.gradient_tolerance = 1e-14;
  solver.num_threads = options.num_threads;
  solver.logging_type = ceres::SILENT;

  auto residual_of = [&](int k) -> Eigen::Vector2d {
    const auto& o = observations[k];
    double r[2];
    ReprojectionCost(o.xy_px, 1.0, fy_over_fx, options.equal_focal)(cameras[o.image].data(), points.row(o.point).data(),
                                                                     intr.data(), r);
    return Eigen::Vector2d(r[0], r[1]);
  };
  const int n_pose_unknowns = 6 * m - (free_network ? 7 : 0);
  auto accepted_stats = [&](double* sum_sq, int* count) {
    *sum_sq = 0;
    *count = 0;
    for (int k = 0; k < n_obs; ++k)
      if (blocks[k]) {
        *sum_sq += residual_of(k).squaredNorm();
        ++*count;
      }
  };
  {
    double s;
    int c;
    accepted_stats(&s, &c);
    result.summary.initial_rms_px = c ? std::sqrt(s / c) : 0.0;
  }

  int rejected = 0;
  double sigma0 = 0;
  for (int round = 0; round <= options.max_reject_rounds; ++round) {
    ceres::Solver::Summary summary;
    ceres::Solve(solver, &problem, &summary);
    result.summary.converged = summary.termination_type == ceres::CONVERGENCE;
    result.summary.message = summary.message;
    result.summary.num_iterations += static_cast<int>(summary.iterations.size());
    result.summary.num_rounds = round + 1;

    double sum_sq;
    int count;
    accepted_stats(&sum_sq, &count);
    int n_valid = 0;
    for (int j = 0; j < n; ++j) n_valid += result.point_valid[j];
    const int redundancy = 2 * count + 3 * static_cast<int>(controls.size()) -
                           (n_pose_unknowns + 3 * n_valid + static_cast<int>(free_intr.size()));
    sigma0 = redundancy > 0 ? std::sqrt(sum_sq / redundancy) : 0.0;
    if (round == options.max_reject_rounds) break;
    // Only the gross ones first (above half the largest residual): without a robust loss a
    // gross error also drags its neighbours' residuals over k·σ0 in the first round.
    double largest = 0;
    for (int k = 0; k < n_obs; ++k)
      if (blocks[k]) largest = std::max(largest, residual_of(k).norm());
    const double limit = std::max({options.reject_k * sigma0, options.reject_min_px, 0.5 * largest});
    int newly = 0;
    for (int k = 0; k < n_obs; ++k) {
      if (!blocks[k] || residual_of(k).norm() <= limit) continue;
      problem.RemoveResidualBlock(blocks[k]);
      blocks[k] = nullptr;
      result.inlier[k] = false;
      --result.point_rays[observations[k].point];
      ++newly;
    }
    // Points left with too few rays leave the adjustment entirely.
    for (int k = 0; k < n_obs; ++k) {
      const int j = observations[k].point;
      if (blocks[k] && result.point_rays[j] < options.min_rays_per_point) {
        problem.RemoveResidualBlock(blocks[k]);
        blocks[k] = nullptr;
        result.inlier[k] = false;
      }
    }
    for (int j = 0; j < n; ++j) {
      if (result.point_valid[j] && result.point_rays[j] < options.min_rays_per_point) {
        result.point_valid[j] = false;
        problem.RemoveParameterBlock(points.row(j).data());
      }
    }
    rejected += newly;
    if (newly == 0) break;
  }
  for (int k = 0; k < n_obs; ++k)
    if (!blocks[k]) result.inlier[k] = false;

  // Results.
  result.world_from_camera.resize(m);
  for (int i = 0; i < m; ++i) result.world_from_camera[i] = PoseFromCamera(cameras[i]);
  result.points_mm = points;
  result.intrinsics = intr;
  if (options.self_calibrate && options.equal_focal) result.intrinsics[kFy] = intr[kFx] * fy_over_fx;
  result.residuals_px.resize(n_obs, 2);
  Eigen::VectorXd image_sq = Eigen::VectorXd::Zero(m);
  Eigen::VectorXi image_n = Eigen::VectorXi::Zero(m);
  double sum_sq = 0;
  int count = 0;
  for (int k = 0; k < n_obs; ++k) {
    const Eigen::Vector2d r = residual_of(k);
    result.residuals_px.row(k) = r.transpose();
    if (!result.inlier[k]) continue;
    image_sq[observations[k].image] += r.squaredNorm();
    ++image_n[observations[k].image];
    sum_sq += r.squaredNorm();
    ++count;
  }
  result.image_rms_px.resize(m);
  for (int i = 0; i < m; ++i) {
    result.image_rms_px[i] = image_n[i] ? std::sqrt(image_sq[i] / image_n[i]) : std::numeric_limits<double>::quiet_NaN();
    if (image_n[i] < 6)
      result.summary.warnings.push_back(internal::Concat("image ", i, " keeps only ", image_n[i],
                                                         " observations: its pose is weakly determined"));
  }
  result.control_residuals_mm.resize(static_cast<Eigen::Index>(controls.size()), 3);
  for (size_t c = 0; c < controls.size(); ++c)
    result.control_residuals_mm.row(static_cast<Eigen::Index>(c)) =
        controls[c].xyz_mm.transpose() - points.row(controls[c].point);

  auto& s = result.summary;
  s.num_images = m;
  s.num_observations = count;
  s.num_rejected = rejected;
  for (int j = 0; j < n; ++j) s.num_points += result.point_valid[j];
  s.rms_px = count ? std::sqrt(sum_sq / count) : 0.0;
  s.sigma0_px = sigma0;
  if (!s.converged) s.warnings.push_back("the adjustment did not converge: " + s.message);

  result.point_sigma_mm = Points3::Constant(n, 3, std::numeric_limits<double>::quiet_NaN());
  result.point_covariance = Eigen::Matrix<double, Eigen::Dynamic, 9, Eigen::RowMajor>::Constant(
      n, 9, std::numeric_limits<double>::quiet_NaN());

  // Covariance from the dense normal equations N = Jᵀ J of the accepted observations
  // (unknown order: poses, free intrinsics, points), scaled by the variance factor (σ0/σ)².
  std::vector<int> point_col(n, -1);
  const int nf = static_cast<int>(free_intr.size());
  int u = 6 * m + nf;
  for (int j = 0; j < n; ++j)
    if (result.point_valid[j]) {
      point_col[j] = u;
      u += 3;
    }
  if (options.compute_covariance && u > options.max_covariance_unknowns) {
    s.warnings.push_back(internal::Concat("no covariance: ", u, " unknowns exceed max_covariance_unknowns ",
                                          options.max_covariance_unknowns));
  } else if (options.compute_covariance) {
    Eigen::MatrixXd N = Eigen::MatrixXd::Zero(u, u);
    Eigen::Matrix<double, 2, 6, Eigen::RowMajor> jc;
    Eigen::Matrix<double, 2, 3, Eigen::RowMajor> jp;
    Eigen::Matrix<double, 2, kNumIntrinsics, Eigen::RowMajor> ji;
    for (int k = 0; k < n_obs; ++k) {
      if (!result.inlier[k]) continue;
      const auto& o = observations[k];
      ReprojectionCost::Diff cost(new ReprojectionCost(o.xy_px, inv_sigma, fy_over_fx, options.equal_focal));
      const double* params[3] = {cameras[o.image].data(), points.row(o.point).data(), intr.data()};
      double r[2];
      double* jac[3] = {jc.data(), jp.data(), ji.data()};
      cost.Evaluate(params, r, jac);
      Eigen::Matrix<double, 2, Eigen::Dynamic> J = Eigen::Matrix<double, 2, Eigen::Dynamic>::Zero(2, 9 + nf);
      J.leftCols<6>() = jc;
      J.middleCols<3>(6) = jp;
      for (int f = 0; f < nf; ++f) J.col(9 + f) = ji.col(free_intr[f]);
      int cols[9 + kNumIntrinsics];
      for (int c = 0; c < 6; ++c) cols[c] = 6 * o.image + c;
      for (int c = 0; c < 3; ++c) cols[6 + c] = point_col[o.point] + c;
      for (int f = 0; f < nf; ++f) cols[9 + f] = 6 * m + f;
      const Eigen::MatrixXd JtJ = J.transpose() * J;
      for (int a = 0; a < 9 + nf; ++a)
        for (int b = 0; b < 9 + nf; ++b) N(cols[a], cols[b]) += JtJ(a, b);
    }
    for (const auto& c : controls) {
      if (point_col[c.point] < 0) continue;
      for (int k = 0; k < 3; ++k) N(point_col[c.point] + k, point_col[c.point] + k) += 1.0 / (c.sigma_mm[k] * c.sigma_mm[k]);
    }
    Eigen::MatrixXd Q;
    if (free_network) {
      // Inner constraints on the points (minimum trace datum): Gᵀ dX = 0 for the 7
      // similarity motions G of the centred points; Q = M⁻¹ N M⁻¹ with M = N + C Cᵀ.
      Eigen::Vector3d mean = Eigen::Vector3d::Zero();
      int nv = 0;
      for (int j = 0; j < n; ++j)
        if (point_col[j] >= 0) {
          mean += points.row(j).transpose();
          ++nv;
        }
      mean /= nv;
      Eigen::MatrixXd C = Eigen::MatrixXd::Zero(u, 7);
      for (int j = 0; j < n; ++j) {
        if (point_col[j] < 0) continue;
        const Eigen::Vector3d x = points.row(j).transpose() - mean;
        Eigen::Matrix<double, 3, 7> g;
        g << 1, 0, 0, 0, x[2], -x[1], x[0],  //
            0, 1, 0, -x[2], 0, x[0], x[1],    //
            0, 0, 1, x[1], -x[0], 0, x[2];
        C.middleRows(point_col[j], 3) = g;
      }
      C.colwise().normalize();
      C *= std::sqrt(N.trace() / u);
      Eigen::LDLT<Eigen::MatrixXd> M(N + C * C.transpose());
      const Eigen::MatrixXd Minv = M.solve(Eigen::MatrixXd::Identity(u, u));
      Q = Minv * N * Minv;
    } else {
      Eigen::LDLT<Eigen::MatrixXd> ldlt(N);
      Q = ldlt.solve(Eigen::MatrixXd::Identity(u, u));
    }
    const double variance_factor = std::pow(sigma0 / options.sigma_px, 2);
    if (!Q.allFinite()) {
      s.warnings.push_back("no covariance: the normal equations are singular");
    } else {
      Q *= variance_factor;
      for (int j = 0; j < n; ++j) {
        if (point_col[j] < 0) continue;
        const Eigen::Matrix3d qj = Q.block<3, 3>(point_col[j], point_col[j]);
        result.point_covariance.row(j) = Eigen::Map<const Eigen::Matrix<double, 1, 9>>(qj.data());
        result.point_sigma_mm.row(j) = qj.diagonal().cwiseMax(0).cwiseSqrt().transpose();
      }
      for (int f = 0; f < nf; ++f) {
        const int a = 6 * m + f;
        result.intrinsic_sigma[free_intr[f]] = std::sqrt(std::max(Q(a, a), 0.0));
        for (int g = 0; g < nf; ++g) {
          const int b = 6 * m + g;
          result.intrinsic_correlation(free_intr[f], free_intr[g]) = Q(a, b) / std::sqrt(Q(a, a) * Q(b, b));
        }
        double worst = 0;
        for (int c = 0; c < 6 * m; ++c)
          if (Q(c, c) > 0) worst = std::max(worst, std::abs(Q(a, c)) / std::sqrt(Q(a, a) * Q(c, c)));
        s.max_correlation_with_pose[free_intr[f]] = worst;
      }
      // Each group's effect: the largest 1-σ image shift, over the observed positions, that
      // the group's covariance causes (σ² = λmax(J Q Jᵀ), J = ∂uv/∂group, normalised
      // coordinates taken without distortion). Radial terms are judged together, since
      // k1 k2 k3 compensate each other and matter only as a profile.
      const std::vector<std::vector<int>> groups = {{kFx, kFy}, {kCx, kCy}, {kK1, kK2, kK3}, {kP1, kP2}};
      static const char* kGroupNames[] = {"the principal distance", "the principal point", "the radial distortion",
                                          "the decentring distortion"};
      for (size_t g = 0; g < groups.size(); ++g) {
        std::vector<int> cols;  // positions in free_intr
        for (int k : groups[g])
          for (int f = 0; f < nf; ++f)
            if (free_intr[f] == k) cols.push_back(f);
        if (cols.empty()) continue;
        const int ng = static_cast<int>(cols.size());
        Eigen::MatrixXd Qg(ng, ng);
        for (int a = 0; a < ng; ++a)
          for (int b = 0; b < ng; ++b) Qg(a, b) = Q(6 * m + cols[a], 6 * m + cols[b]);
        double effect = 0;
        for (int k = 0; k < n_obs; ++k) {
          if (!result.inlier[k]) continue;
          const Eigen::Vector2d& xy = observations[k].xy_px;
          const double p[3] = {(xy[0] - intr[kCx]) / intr[kFx], (xy[1] - intr[kCy]) / result.intrinsics[kFy], 1.0};
          Eigen::MatrixXd J(2, ng);
          for (int a = 0; a < ng; ++a) {
            Intrinsics hi = intr, lo = intr;
            const int idx = free_intr[cols[a]];
            const double h = 1e-6 * std::max(1.0, std::abs(intr[idx]));
            hi[idx] += h;
            lo[idx] -= h;
            double u1[2], u0[2];
            ProjectOpenCv(hi.data(), fy_over_fx, options.equal_focal, p, u1);
            ProjectOpenCv(lo.data(), fy_over_fx, options.equal_focal, p, u0);
            J(0, a) = (u1[0] - u0[0]) / (2 * h);
            J(1, a) = (u1[1] - u0[1]) / (2 * h);
          }
          const Eigen::Matrix2d S = J * Qg * J.transpose();
          effect = std::max(effect, std::sqrt(std::max(0.0, S.eigenvalues().real().maxCoeff())));
        }
        effect /= std::max(sigma0, 1e-12);
        double worst = 0;
        for (int c : cols) worst = std::max(worst, s.max_correlation_with_pose[free_intr[c]]);
        for (int c : cols) s.intrinsic_effect[free_intr[c]] = effect;
        if (effect > options.max_intrinsic_effect)
          s.warnings.push_back(internal::Concat(
              "self-calibration: ", kGroupNames[g], " is poorly determined (its sigma shifts image points by up to ",
              effect, " sigma0; largest correlation with a pose ", worst,
              "): the block lacks the geometry for it (more convergent or rolled views needed)"));
      }
    }
  }
  s.time_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return result;
}

}  // namespace photopose
