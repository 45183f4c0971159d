#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <random>

#include "common/units.h"
#include "geometry/control_frame.h"
#include "geometry/datum.h"
#include "geometry/pose.h"
#include "geometry/rotation.h"

namespace photopose {
namespace {

TEST(Rotation, MatchesSpecFactorOrder) {
  const double o = 0.3, p = -0.4, k = 1.1;
  const Eigen::Matrix3d expected = (Eigen::AngleAxisd(o, Eigen::Vector3d::UnitX()) *
                                    Eigen::AngleAxisd(p, Eigen::Vector3d::UnitY()) *
                                    Eigen::AngleAxisd(k, Eigen::Vector3d::UnitZ())).toRotationMatrix();
  EXPECT_LT((RotationFromOpk(o, p, k) - expected).cwiseAbs().maxCoeff(), 1e-15);
}

TEST(Rotation, RoundTripRandomAngles) {
  std::mt19937 rng(1);
  std::uniform_real_distribution<double> angle(-kPi, kPi), half(-kPi / 2 + 1e-6, kPi / 2 - 1e-6);
  for (int i = 0; i < 10000; ++i) {
    const Eigen::Vector3d opk(angle(rng), half(rng), angle(rng));
    const Eigen::Vector3d back = OpkFromRotation(RotationFromOpk(opk));
    EXPECT_LT((back - opk).cwiseAbs().maxCoeff(), 1e-8) << opk.transpose();
  }
}

TEST(Rotation, NearGimbalLockReproducesMatrix) {
  std::mt19937 rng(2);
  std::uniform_real_distribution<double> angle(-kPi, kPi);
  for (double eps : {0.0, 1e-15, 1e-12, 1e-9, 1e-6, 1e-3}) {
    for (double sign : {1.0, -1.0}) {
      for (int i = 0; i < 200; ++i) {
        const Eigen::Matrix3d R = RotationFromOpk(angle(rng), sign * (kPi / 2 - eps), angle(rng));
        const Eigen::Vector3d opk = OpkFromRotation(R);
        EXPECT_LT((RotationFromOpk(opk) - R).cwiseAbs().maxCoeff(), 1e-12) << eps;
        EXPECT_NEAR(std::abs(opk[1]), kPi / 2, eps + 1e-7);
      }
    }
  }
  // Exactly locked (φ = 90°, ω + κ = 0.9): ω and κ are not separable, ω = 0 by convention.
  Eigen::Matrix3d locked_R;
  locked_R << 0, 0, 1, std::sin(0.9), std::cos(0.9), 0, -std::cos(0.9), std::sin(0.9), 0;
  const Eigen::Vector3d locked = OpkFromRotation(locked_R);
  EXPECT_DOUBLE_EQ(locked[0], 0.0);
  EXPECT_DOUBLE_EQ(locked[1], kPi / 2);
  EXPECT_NEAR(locked[2], 0.9, 1e-12);
}

TEST(Pose, ComposeInverseApply) {
  const Pose b_from_a = Pose::FromOpk((Eigen::Matrix<double, 6, 1>() << 1, 2, 3, 0.1, 0.2, 0.3).finished());
  const Pose c_from_b = Pose::FromOpk((Eigen::Matrix<double, 6, 1>() << -5, 4, 9, -0.4, 0.5, 2.0).finished());
  const Eigen::Vector3d p_a(10, -20, 30);
  EXPECT_LT(((c_from_b * b_from_a) * p_a - c_from_b * (b_from_a * p_a)).norm(), 1e-12);
  const Pose identity = b_from_a.Inverse() * b_from_a;
  EXPECT_LT((identity.Matrix() - Eigen::Matrix4d::Identity()).cwiseAbs().maxCoeff(), 1e-12);
  EXPECT_LT((b_from_a.Inverse().t + b_from_a.R.transpose() * b_from_a.t).norm(), 1e-12);
}

TEST(Pose, FromMatrixRejectsNonRotation) {
  Eigen::MatrixXd m = Eigen::MatrixXd::Identity(3, 4);
  m(0, 0) = -1;  // a reflection
  EXPECT_THROW(Pose::FromMatrix(m), std::invalid_argument);
  EXPECT_THROW(Pose::FromMatrix(Eigen::MatrixXd::Identity(3, 3)), std::invalid_argument);
  m(0, 0) = 1.001;
  EXPECT_THROW(Pose::FromMatrix(m), std::invalid_argument);
  EXPECT_NO_THROW(Pose::FromMatrix(m, /*orthonormalize=*/true));
}

Points3 RandomPoints(std::mt19937& rng, int n) {
  std::uniform_real_distribution<double> u(-500, 500);
  Points3 p(n, 3);
  for (int i = 0; i < n; ++i) p.row(i) << u(rng), u(rng), u(rng);
  return p;
}

TEST(Datum, RecoversTransformWithNoiseScaleAndWeights) {
  std::mt19937 rng(3);
  std::normal_distribution<double> noise(0, 0.01);
  for (int trial = 0; trial < 50; ++trial) {
    const Pose truth = Pose::FromOpk((Eigen::Matrix<double, 6, 1>() << 100 * trial, -300, 50, 0.1 * trial,
                                      0.5 - 0.02 * trial, -2.0 + 0.08 * trial).finished());
    const double scale = 1.0 + 1e-4 * (trial - 25);
    const Points3 src = RandomPoints(rng, 12);
    Points3 dst = (scale * src * truth.R.transpose()).rowwise() + truth.t.transpose();
    for (int i = 0; i < dst.rows(); ++i)
      for (int j = 0; j < 3; ++j) dst(i, j) += noise(rng);
    DatumOptions opts;
    opts.estimate_scale = true;
    const DatumResult r = DatumTransform(src, dst, opts);
    EXPECT_NEAR(r.scale, scale, 5e-5);
    EXPECT_LT((r.dst_from_src.R - truth.R).norm(), 1e-4);
    EXPECT_LT((r.dst_from_src.t - truth.t).norm(), 0.1);
    EXPECT_GT(r.dst_from_src.R.determinant(), 0);
    EXPECT_NEAR(r.summary.rms_mm, 0.01 * std::sqrt(3.0), 0.01);

    // A gross error on one point disappears when its weight is zero.
    Points3 bad = dst;
    bad(0, 0) += 50;
    Eigen::VectorXd w = Eigen::VectorXd::Ones(12);
    w[0] = 0;
    const DatumResult rw = DatumTransform(src, bad, opts, w);
    EXPECT_LT((rw.dst_from_src.t - truth.t).norm(), 0.1);
    EXPECT_NEAR(rw.residuals_mm(0, 0), 50, 0.5);
  }
}

TEST(Datum, NeverReturnsReflection) {
  std::mt19937 rng(4);
  for (int trial = 0; trial < 100; ++trial) {
    const Points3 src = RandomPoints(rng, 5);
    Points3 mirrored = src;
    mirrored.col(0) *= -1;  // best fit by a reflection; we must still give a rotation
    const DatumResult r = DatumTransform(src, mirrored);
    EXPECT_NEAR(r.dst_from_src.R.determinant(), 1.0, 1e-12);
    EXPECT_TRUE(IsRotation(r.dst_from_src.R, 1e-12));
  }
}

TEST(Datum, RejectsDegenerateInput) {
  Points3 two(2, 3);
  two << 0, 0, 0, 1, 0, 0;
  EXPECT_THROW(DatumTransform(two, two), std::invalid_argument);
  Points3 line(4, 3);
  line << 0, 0, 0, 1, 1, 1, 2, 2, 2, 3, 3, 3;
  try {
    DatumTransform(line, line);
    FAIL() << "collinear points accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("collinear"), std::string::npos);
  }
  Points3 three(3, 3);
  three << 0, 0, 0, 1, 0, 0, 0, 1, 0;
  EXPECT_THROW(DatumTransform(three, line.topRows(3)), std::invalid_argument);
  EXPECT_NO_THROW(DatumTransform(three, three));
}

TEST(ControlFrame, AxesFollowSpec) {
  const Eigen::Vector3d cp1(100, 200, 300), cp2(280, 200, 300), cp3(150, 350, 300);
  const Pose w_from_m = WorldFromControlFrame(cp1, cp2, cp3);
  EXPECT_LT((w_from_m.t - cp1).norm(), 1e-12);
  EXPECT_LT((w_from_m.R.col(0) - Eigen::Vector3d::UnitX()).norm(), 1e-12);
  EXPECT_LT((w_from_m.R.col(2) - Eigen::Vector3d::UnitZ()).norm(), 1e-12);
  const Eigen::Vector3d cp3_in_m = w_from_m.Inverse() * cp3;
  EXPECT_GT(cp3_in_m.y(), 0);
  EXPECT_NEAR(cp3_in_m.z(), 0, 1e-12);
  EXPECT_THROW(WorldFromControlFrame(cp1, cp2, cp1 + 2 * (cp2 - cp1)), std::invalid_argument);
}

TEST(ControlFrame, ToolFitAgreesWithThreePointFrame) {
  const Pose w_from_m = Pose::FromOpk((Eigen::Matrix<double, 6, 1>() << 1200, 800, -300, 0.3, -0.2, 2.5).finished());
  Points3 nominal(4, 3);
  nominal << 0, 0, 0, 180, 0, 0, 40, 150, 0, 90, 60, 45;
  const Points3 measured = w_from_m.Apply(nominal);
  const DatumResult fit = WorldFromControlFrameFit(nominal, measured);
  EXPECT_LT((fit.dst_from_src.Matrix() - w_from_m.Matrix()).cwiseAbs().maxCoeff(), 1e-9);
  const Pose three = WorldFromControlFrame(measured.row(0).transpose(), measured.row(1).transpose(),
                                           measured.row(2).transpose());
  EXPECT_LT((three.Matrix() - w_from_m.Matrix()).cwiseAbs().maxCoeff(), 1e-9);
}

// The seed paper's datum chain (section 3.1): M_from_P (Eq. 16) = M_from_W (Eq. 14) ∘ W_from_P
// (Eq. 15) by its Eq. 11. Published values are rounded to 4 decimals.
TEST(SeedPaper, DatumChainReproducesEq16) {
  Eigen::MatrixXd eq14(3, 4), eq15(3, 4), eq16(3, 4);
  eq14 << 0.4019, -0.9156, 0.0096, 1247.5383, -0.9156, -0.4019, -0.0068, 1208.5681, 0.0101, -0.0061, -0.9999, -1134.3060;
  eq15 << -0.5352, -0.0066, -0.8447, 661.2051, -0.8447, 0.0068, 0.5351, 1482.1980, 0.0022, 1.0000, -0.0093, -1210.3281;
  eq16 << 0.5585, 0.0007, -0.8295, 144.4705, 0.8295, -0.0034, 0.5584, 15.5879, -0.0025, -1.0000, -0.0025, 73.6000;
  const Pose m_from_w = Pose::FromMatrix(eq14, true);
  const Pose w_from_p = Pose::FromMatrix(eq15, true);
  const Pose m_from_p = m_from_w * w_from_p;
  EXPECT_LT((m_from_p.R - eq16.block<3, 3>(0, 0)).cwiseAbs().maxCoeff(), 1e-3);
  EXPECT_LT((m_from_p.t - eq16.block<3, 1>(0, 3)).cwiseAbs().maxCoeff(), 0.2);

  // Eq. 12–13: P_from_M is the inverse, whose translation is −Rᵀt (not −t, not Rᵀt).
  const Pose p_from_m = m_from_p.Inverse();
  EXPECT_LT((p_from_m.t + m_from_p.R.transpose() * m_from_p.t).norm(), 1e-12);
  EXPECT_GT((p_from_m.t + m_from_p.t).norm(), 10.0);
  EXPECT_LT(((m_from_p * p_from_m).Matrix() - Eigen::Matrix4d::Identity()).cwiseAbs().maxCoeff(), 1e-12);
}

}  // namespace
}  // namespace photopose
