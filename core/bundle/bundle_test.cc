#include "bundle/bundle.h"

#include <Eigen/Geometry>
#include <ceres/jet.h>
#include <gtest/gtest.h>

#include <cstdio>
#include <random>

#include "geometry/datum.h"
#include "geometry/rotation.h"

namespace photopose {
namespace {

using Points3 = Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>;

Intrinsics TrueCamera() {
  Intrinsics c;
  c << 3500, 3500.0, 1230, 1019, -0.09, 0.12, 2e-4, -3e-4, -0.05;
  return c;
}

Intrinsics NominalCamera() {
  Intrinsics c;
  c << 3450, 3450, 1223.5, 1023.5, 0, 0, 0, 0, 0;
  return c;
}

// C_from_P looking from `eye` at `target`, rolled about the optical axis.
Pose LookAt(const Eigen::Vector3d& eye, const Eigen::Vector3d& target, double roll_rad) {
  const Eigen::Vector3d z = (target - eye).normalized();
  Eigen::Vector3d x = z.cross(Eigen::Vector3d::UnitY()).normalized();
  Eigen::Vector3d y = z.cross(x);
  Eigen::Matrix3d R;
  R.col(0) = std::cos(roll_rad) * x + std::sin(roll_rad) * y;
  R.col(1) = -std::sin(roll_rad) * x + std::cos(roll_rad) * y;
  R.col(2) = z;
  return Pose(R, eye);
}

struct Block {
  std::vector<Pose> poses;
  Points3 points;
  std::vector<BundleObservation> obs;
};

// A field of 11×9 points, 1000×800 mm with ±30 mm relief at z = 0, seen from `images`
// stations 1.3–2.2 m away; convergent and rolled unless `flat`.
Block MakeBlock(int images, double noise_px, unsigned seed, bool flat = false) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> gauss(0, 1);
  std::uniform_real_distribution<double> uni(-1, 1);
  Block b;
  b.points.resize(99, 3);
  for (int r = 0, j = 0; r < 9; ++r)
    for (int c = 0; c < 11; ++c, ++j)
      b.points.row(j) << -500 + 100 * c + 10 * uni(rng), -400 + 100 * r + 10 * uni(rng), flat ? 0.0 : 30 * uni(rng);
  const Intrinsics cam = TrueCamera();
  for (int i = 0; i < images; ++i) {
    const double a = 2 * M_PI * i / images;
    const double dist = 1300 + 900 * (i % 4) / 3.0;
    Eigen::Vector3d eye, target(0, 0, 0);
    double roll = 0;
    if (flat) {
      eye << -300 + 600 * (i % 3) / 2.0, -200 + 400 * (i / 3 % 2), -1500;
      target = eye + Eigen::Vector3d(0, 0, 1500);
    } else {
      const double tilt = 0.45;
      eye << dist * std::sin(tilt) * std::cos(a), dist * std::sin(tilt) * std::sin(a), -dist * std::cos(tilt);
      roll = (i % 3) * M_PI / 2;
    }
    Pose p = LookAt(eye, target, roll);
    const auto uv = ProjectPoints(cam, p, b.points);
    for (int j = 0; j < b.points.rows(); ++j) {
      if (uv(j, 0) < 0 || uv(j, 1) < 0 || uv(j, 0) > 2447 || uv(j, 1) > 2047) continue;
      b.obs.push_back({i, j, Eigen::Vector2d(uv(j, 0) + noise_px * gauss(rng), uv(j, 1) + noise_px * gauss(rng))});
    }
    b.poses.push_back(p);
  }
  return b;
}

std::vector<Pose> Perturb(const std::vector<Pose>& poses, double mm, double rad, std::mt19937& rng) {
  std::normal_distribution<double> g(0, 1);
  std::vector<Pose> out;
  for (const Pose& p : poses)
    out.emplace_back(RotationFromRotationVector(Eigen::Vector3d(g(rng), g(rng), g(rng)) * rad) * p.R,
                     p.t + Eigen::Vector3d(g(rng), g(rng), g(rng)) * mm);
  return out;
}

TEST(BundleTest, ProjectionJacobianMatchesFiniteDifferences) {
  using Jet = ceres::Jet<double, 12>;
  const Intrinsics intr = TrueCamera();
  const double p[3] = {120.0, -80.0, 1500.0};
  Jet ij[kNumIntrinsics], pj[3], uv[2];
  for (int k = 0; k < kNumIntrinsics; ++k) ij[k] = Jet(intr[k], k);
  for (int k = 0; k < 3; ++k) pj[k] = Jet(p[k], kNumIntrinsics + k);
  ProjectOpenCv(ij, Jet(1.0), false, pj, uv);
  auto f = [&](const Intrinsics& in, const double* q, int c) {
    double out[2];
    ProjectOpenCv(in.data(), 1.0, false, q, out);
    return out[c];
  };
  for (int c = 0; c < 2; ++c) {
    EXPECT_NEAR(uv[c].a, f(intr, p, c), 1e-12);
    for (int k = 0; k < 12; ++k) {
      Intrinsics a = intr, b = intr;
      double qa[3] = {p[0], p[1], p[2]}, qb[3] = {p[0], p[1], p[2]};
      const double h = k < kNumIntrinsics ? 1e-6 * std::max(1.0, std::abs(intr[k])) : 1e-4;
      if (k < kNumIntrinsics) {
        a[k] += h;
        b[k] -= h;
      } else {
        qa[k - kNumIntrinsics] += h;
        qb[k - kNumIntrinsics] -= h;
      }
      const double numeric = (f(a, qa, c) - f(b, qb, c)) / (2 * h);
      EXPECT_NEAR(uv[c].v[k], numeric, 1e-6 * std::max(1.0, std::abs(numeric))) << "coordinate " << c << " unknown " << k;
    }
  }
}

TEST(BundleTest, ProjectionOnAxisIsPrincipalPointAndMatchesOpenCvFormula) {
  const Intrinsics c = TrueCamera();
  Points3 pts(2, 3);
  pts << 0, 0, 1000, 300, -200, 1000;
  const auto uv = ProjectPoints(c, Pose(), pts);
  EXPECT_NEAR(uv(0, 0), c[kCx], 1e-12);
  EXPECT_NEAR(uv(0, 1), c[kCy], 1e-12);
  // OpenCV's equations written out for x = 0.3, y = −0.2.
  const double x = 0.3, y = -0.2, r2 = x * x + y * y;
  const double radial = 1 + c[kK1] * r2 + c[kK2] * r2 * r2 + c[kK3] * r2 * r2 * r2;
  const double xd = x * radial + 2 * c[kP1] * x * y + c[kP2] * (r2 + 2 * x * x);
  const double yd = y * radial + c[kP1] * (r2 + 2 * y * y) + 2 * c[kP2] * x * y;
  EXPECT_NEAR(uv(1, 0), c[kFx] * xd + c[kCx], 1e-9);
  EXPECT_NEAR(uv(1, 1), c[kFy] * yd + c[kCy], 1e-9);
}

TEST(BundleTest, SelfCalibratingFreeNetworkRecoversTruth) {
  const Block b = MakeBlock(16, 0.03, 1);
  std::mt19937 rng(7);
  std::normal_distribution<double> g(0, 1);
  Points3 start = b.points;
  for (int j = 0; j < start.rows(); ++j) start.row(j) += Eigen::RowVector3d(g(rng), g(rng), g(rng)) * 3.0;
  BundleOptions opt;
  opt.self_calibrate = true;
  opt.sigma_px = 0.03;
  const std::vector<Pose> poses_start = Perturb(b.poses, 10, 0.01, rng);
  const BundleResult r = BundleAdjust(poses_start, start, NominalCamera(), b.obs, {}, opt);
  ASSERT_TRUE(r.summary.converged) << r.summary.message;
  EXPECT_TRUE(r.summary.free_network);
  EXPECT_EQ(r.summary.num_rejected, 0);
  EXPECT_NEAR(r.summary.sigma0_px, 0.03, 0.005);
  // The first camera is the gauge of the solve: it does not move.
  EXPECT_LT((r.world_from_camera[0].t - poses_start[0].t).norm(), 1e-9);
  EXPECT_NEAR((r.world_from_camera[1].t - r.world_from_camera[0].t).norm(), (poses_start[1].t - poses_start[0].t).norm(), 1e-3);
  DatumOptions dopt;
  dopt.estimate_scale = true;
  const DatumResult d = DatumTransform(r.points_mm, b.points, dopt);
  // RMS of the predicted point σ (length of the 3-vector), to compare the error with.
  const double sigma_rms = std::sqrt(r.point_sigma_mm.rowwise().squaredNorm().mean());
  EXPECT_LT(d.summary.rms_mm, 1.5 * sigma_rms);
  EXPECT_LT(d.summary.rms_mm, 0.02);
  const Intrinsics t = TrueCamera();
  for (int k : {kFx, kCx, kCy, kK1}) EXPECT_NEAR(r.intrinsics[k], t[k], 5 * r.intrinsic_sigma[k] + 1e-9) << k;
  EXPECT_NEAR(r.intrinsics[kFy], r.intrinsics[kFx], 1e-9);  // equal_focal
  EXPECT_GT(r.intrinsic_sigma[kFx], 0);
  // σ from the inner-constraint covariance agree with the errors after a 7-parameter fit.
  double chi2 = 0;
  for (int j = 0; j < b.points.rows(); ++j)
    for (int k = 0; k < 3; ++k) chi2 += std::pow(d.residuals_mm(j, k) / r.point_sigma_mm(j, k), 2);
  chi2 /= 3.0 * b.points.rows();
  std::printf("error RMS %.4f mm, predicted %.4f mm, chi2/dof %.2f\n", d.summary.rms_mm, sigma_rms, chi2);
  EXPECT_GT(chi2, 0.4);
  EXPECT_LT(chi2, 2.0);
  for (double rms : r.image_rms_px) EXPECT_LT(rms, 0.1);
}

TEST(BundleTest, WeightedControlFixesTheDatum) {
  const Block b = MakeBlock(10, 0.03, 2);
  std::mt19937 rng(3);
  std::normal_distribution<double> g(0, 1);
  std::vector<BundleControl> controls;
  for (int j : {0, 10, 88, 98, 49}) {
    BundleControl c;
    c.point = j;
    c.xyz_mm = b.points.row(j).transpose() + Eigen::Vector3d(g(rng), g(rng), g(rng)) * 0.005;
    c.sigma_mm = Eigen::Vector3d::Constant(0.005);
    controls.push_back(c);
  }
  Points3 start = b.points;
  for (int j = 0; j < start.rows(); ++j) start.row(j) += Eigen::RowVector3d(g(rng), g(rng), g(rng));
  BundleOptions opt;
  opt.sigma_px = 0.03;
  const BundleResult r = BundleAdjust(Perturb(b.poses, 5, 0.005, rng), start, TrueCamera(), b.obs, controls, opt);
  ASSERT_TRUE(r.summary.converged) << r.summary.message;
  EXPECT_FALSE(r.summary.free_network);
  const double rms = std::sqrt((r.points_mm - b.points).rowwise().squaredNorm().mean());
  EXPECT_LT(rms, 0.02);
  EXPECT_EQ(r.control_residuals_mm.rows(), 5);
  EXPECT_LT(r.control_residuals_mm.cwiseAbs().maxCoeff(), 0.03);
  EXPECT_TRUE((r.point_sigma_mm.array() > 0).all());
}

TEST(BundleTest, RejectsGrossErrors) {
  Block b = MakeBlock(8, 0.03, 4);
  std::vector<int> bad = {3, 40, 77, 150, 222};
  for (int k : bad) b.obs[k].xy_px += Eigen::Vector2d(4.0, -3.0);
  BundleOptions opt;
  opt.sigma_px = 0.03;
  const BundleResult r = BundleAdjust(b.poses, b.points, TrueCamera(), b.obs, {}, opt);
  for (int k : bad) EXPECT_FALSE(r.inlier[k]) << k;
  EXPECT_EQ(r.summary.num_rejected, static_cast<int>(bad.size()));
  EXPECT_LT(r.summary.rms_px, 0.06);
  EXPECT_NEAR(r.residuals_px.row(bad[0]).norm(), 5.0, 0.1);
}

TEST(BundleTest, WarnsWhenTheBlockCannotSelfCalibrate) {
  const Block b = MakeBlock(6, 0.03, 5, /*flat=*/true);
  BundleOptions opt;
  opt.self_calibrate = true;
  opt.sigma_px = 0.03;
  const BundleResult r = BundleAdjust(b.poses, b.points, NominalCamera(), b.obs, {}, opt);
  bool warned = false;
  for (const auto& w : r.summary.warnings) warned |= w.find("lacks the geometry") != std::string::npos;
  EXPECT_TRUE(warned);
  EXPECT_GT(r.summary.intrinsic_effect[kFx], 10);
  EXPECT_GT(r.summary.max_correlation_with_pose[kFx], 0.95);

  const Block good = MakeBlock(16, 0.03, 5);
  const BundleResult rg = BundleAdjust(good.poses, good.points, NominalCamera(), good.obs, {}, opt);
  EXPECT_LT(rg.summary.max_correlation_with_pose[kFx], 0.95);
  for (int k = 0; k < kNumIntrinsics; ++k) EXPECT_LT(rg.summary.intrinsic_effect[k], 10) << k;
  EXPECT_TRUE(rg.summary.warnings.empty()) << rg.summary.warnings.front();
}

TEST(BundleTest, RejectsBadInput) {
  const Block b = MakeBlock(4, 0.03, 6);
  BundleOptions opt;
  opt.sigma_px = -1;
  EXPECT_THROW(BundleAdjust(b.poses, b.points, TrueCamera(), b.obs, {}, opt), std::invalid_argument);
  auto obs = b.obs;
  obs[0].point = 1000;
  EXPECT_THROW(BundleAdjust(b.poses, b.points, TrueCamera(), obs, {}), std::invalid_argument);
  std::vector<BundleControl> two(2);
  EXPECT_THROW(BundleAdjust(b.poses, b.points, TrueCamera(), b.obs, two), std::invalid_argument);
}

}  // namespace
}  // namespace photopose
