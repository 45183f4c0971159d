#include "camera/camera.h"

#include <gtest/gtest.h>

#include <random>

namespace photopose {
namespace {

Camera SampleOpenCv() {
  return Camera(CameraModel::kOpenCv, 2448, 2048,
                {2318.84, 2320.1, 1226.1, 1021.4, -0.071, 0.083, 0.00012, 0.00041, -0.015});
}

Camera SampleAustralis() {
  // c = 8 mm, 3.45 µm pixels; corrections of realistic size (K1 r² ≈ 1e-3 at r = 4 mm).
  return Camera(CameraModel::kAustralis, 2448, 2048,
                {8.0, 0.012, -0.021, -1.2e-4, 3.1e-6, -2.0e-8, 1.5e-5, -2.2e-5, 1.2e-4, -3.0e-5, 0.00345});
}

std::vector<Eigen::Vector3d> RandomPoints(int n, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(-0.45, 0.45), z(500, 2000);
  std::vector<Eigen::Vector3d> pts;
  for (int i = 0; i < n; ++i) {
    const double Z = z(rng);
    pts.emplace_back(u(rng) * Z, u(rng) * Z * 0.8, Z);
  }
  return pts;
}

class CameraModels : public ::testing::TestWithParam<int> {
 protected:
  Camera cam() const { return GetParam() == 0 ? SampleOpenCv() : SampleAustralis(); }
};

TEST_P(CameraModels, PointJacobianMatchesFiniteDifferences) {
  const Camera c = cam();
  for (const auto& X : RandomPoints(50, 1)) {
    Eigen::Vector2d p;
    Eigen::Matrix<double, 2, 3> J;
    ASSERT_TRUE(c.Project(X, &p, &J));
    for (int k = 0; k < 3; ++k) {
      const double h = 1e-4 * X.z();
      Eigen::Vector3d a = X, b = X;
      a[k] += h, b[k] -= h;
      Eigen::Vector2d pa, pb;
      ASSERT_TRUE(c.Project(a, &pa));
      ASSERT_TRUE(c.Project(b, &pb));
      const Eigen::Vector2d fd = (pa - pb) / (2 * h);
      EXPECT_NEAR((fd - J.col(k)).norm(), 0, 1e-6 * (1 + J.col(k).norm())) << "coordinate " << k;
    }
  }
}

TEST_P(CameraModels, IntrinsicsJacobianMatchesFiniteDifferences) {
  const Camera c = cam();
  for (const auto& X : RandomPoints(20, 2)) {
    Eigen::Vector2d p;
    Camera::IntrinsicsJacobian J;
    ASSERT_TRUE(c.Project(X, &p, nullptr, &J));
    ASSERT_EQ(J.cols(), c.num_intrinsics());
    for (int k = 0; k < c.num_intrinsics(); ++k) {
      // A step that moves the pixel by about 1e-3 px: small against curvature, large against rounding.
      const double h = 1e-3 / std::max(J.col(k).norm(), 1e-12);
      std::vector<double> a = c.params(), b = c.params();
      a[k] += h, b[k] -= h;
      Eigen::Vector2d pa, pb;
      ASSERT_TRUE(Camera(c.model(), c.width(), c.height(), a).Project(X, &pa));
      ASSERT_TRUE(Camera(c.model(), c.width(), c.height(), b).Project(X, &pb));
      const Eigen::Vector2d fd = (pa - pb) / (2 * h);
      EXPECT_NEAR((fd - J.col(k)).norm(), 0, 1e-5 * (1 + J.col(k).norm()))
          << Camera::ParameterNames(c.model())[k];
    }
  }
}

TEST_P(CameraModels, UndistortInvertsProjection) {
  const Camera c = cam();
  for (const auto& X : RandomPoints(200, 3)) {
    Eigen::Vector2d p, xn;
    ASSERT_TRUE(c.Project(X, &p));
    ASSERT_TRUE(c.NormalizedFromPixel(p, &xn));
    EXPECT_NEAR((xn - Eigen::Vector2d(X.x() / X.z(), X.y() / X.z())).norm(), 0, 1e-12);
  }
}

TEST_P(CameraModels, PointsBehindAreNotProjected) {
  Eigen::Vector2d p;
  EXPECT_FALSE(cam().Project(Eigen::Vector3d(1, 2, -5), &p));
  EXPECT_FALSE(cam().Project(Eigen::Vector3d(1, 2, 0), &p));
}

INSTANTIATE_TEST_SUITE_P(Both, CameraModels, ::testing::Values(0, 1));

// Strong barrel distortion, k1 = −0.5: ρ(r) = r − 0.5 r³ turns at r² = 2/3 (ρ = 0.544) and
// maps r = 1 back onto ρ = 0.5, the image of r ≈ 0.60: not a valid image point.
TEST(CameraFold, OpenCvRadiusAndProjection) {
  const Camera c(CameraModel::kOpenCv, 2448, 2048, {1000, 1000, 1224, 1024, -0.5, 0, 0, 0, 0});
  EXPECT_NEAR(c.fold_r2(), 2.0 / 3.0, 1e-12);
  Eigen::Vector2d p, xn;
  EXPECT_TRUE(c.Project({0.8, 0, 1}, &p));   // r² = 0.64 < 2/3
  EXPECT_FALSE(c.Project({1.0, 0, 1}, &p));  // folded back to u = 1224 + 500
  EXPECT_FALSE(c.PixelFromNormalized({0.6, 0.6}, &p));
  // The pixel at ρ = 0.5 has exactly one valid ray, inside the fold.
  ASSERT_TRUE(c.NormalizedFromPixel({1224 + 500, 1024}, &xn));
  EXPECT_LT(xn.squaredNorm(), c.fold_r2());
  EXPECT_NEAR(xn.x() - 0.5 * xn.x() * xn.x() * xn.x(), 0.5, 1e-12);
  // Beyond ρ(fold) no ray reaches the image.
  EXPECT_FALSE(c.NormalizedFromPixel({1224 + 600, 1024}, &xn));
}

TEST(CameraFold, PolynomialCases) {
  // No distortion, or a polynomial that never turns: no fold.
  EXPECT_TRUE(std::isinf(Camera(CameraModel::kOpenCv, 100, 100, {100, 100, 50, 50, 0, 0, 0, 0, 0}).fold_r2()));
  EXPECT_TRUE(std::isinf(Camera(CameraModel::kOpenCv, 100, 100, {100, 100, 50, 50, 0.1, 0.01, 0, 0, 0}).fold_r2()));
  EXPECT_GT(SampleOpenCv().fold_r2(), 3.9);  // the samples' lens: r ≈ 2, far outside its image (r < 0.7)
  // k3 < 0 alone: 1 + 7 k3 s³ = 0.
  const double k3 = -0.01;
  EXPECT_NEAR(Camera(CameraModel::kOpenCv, 100, 100, {100, 100, 50, 50, 0, 0, 0, 0, k3}).fold_r2(),
              std::cbrt(-1 / (7 * k3)), 1e-9);
  // Australis, in mm²: K1 = −1e-3 /mm² turns at r² = 1/(3e-3) mm².
  const Camera a(CameraModel::kAustralis, 2448, 2048, {8.0, 0, 0, -1e-3, 0, 0, 0, 0, 0, 0, 0.00345});
  EXPECT_NEAR(a.fold_r2(), 1 / 3e-3, 1e-6);
  Eigen::Vector2d p;
  const double r_fold = std::sqrt(a.fold_r2());
  const double ideal_at_fold = r_fold * (1 - 1e-3 * r_fold * r_fold);  // mm: the largest ideal radius reached
  EXPECT_TRUE(a.PixelFromNormalized({0.99 * ideal_at_fold / 8.0, 0}, &p));
  // Beyond it the only solution of m + Δ(m) = ideal is a measured point on the other side.
  EXPECT_FALSE(a.PixelFromNormalized({1.01 * ideal_at_fold / 8.0, 0}, &p));
  EXPECT_FALSE(a.NormalizedFromPixel({0.5 * 2447 + 1.01 * r_fold / 0.00345, 0.5 * 2047}, &p));
}

TEST(Camera, AustralisConventionAxes) {
  // No corrections: the principal point at the image centre maps to pixel ((W-1)/2, (H-1)/2);
  // a point right of and above the axis in P (x > 0, y < 0) has x_mm > 0, y_mm > 0.
  Camera c(CameraModel::kAustralis, 101, 81, {10, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0.01});
  Eigen::Vector2d p;
  ASSERT_TRUE(c.Project({0, 0, 100}, &p));
  EXPECT_NEAR(p.x(), 50, 1e-12);
  EXPECT_NEAR(p.y(), 40, 1e-12);
  ASSERT_TRUE(c.Project({1, -1, 100}, &p));
  EXPECT_NEAR(p.x(), 50 + 10 * 0.01 / 0.01, 1e-9);  // c·X/Z = 0.1 mm = 10 px right
  EXPECT_NEAR(p.y(), 40 - 10, 1e-9);                // up in the image
}

TEST(Camera, RejectsBadParameters) {
  EXPECT_THROW(Camera(CameraModel::kOpenCv, 100, 100, {0, 1, 0, 0, 0, 0, 0, 0, 0}), std::invalid_argument);
  EXPECT_THROW(Camera(CameraModel::kOpenCv, 0, 100, {1, 1, 0, 0, 0, 0, 0, 0, 0}), std::invalid_argument);
  EXPECT_THROW(Camera(CameraModel::kOpenCv, 100, 100, {1, 1, 0}), std::invalid_argument);
  EXPECT_THROW(Camera(CameraModel::kAustralis, 100, 100, {8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0}), std::invalid_argument);
  EXPECT_THROW(CameraModelFromName("pinhole"), std::invalid_argument);
}

TEST(CameraConversion, PinholeIsExactBothWays) {
  const Camera src(CameraModel::kOpenCv, 2448, 2048, {2300, 2310, 1220.5, 1030.25, 0, 0, 0, 0, 0});
  const CameraConversion a = ConvertCamera(src, CameraModel::kAustralis);
  EXPECT_TRUE(a.summary.exact);
  EXPECT_LT(a.max_px, 1e-6);
  const CameraConversion b = ConvertCamera(a.camera, CameraModel::kOpenCv);
  EXPECT_LT(b.max_px, 1e-6);
  for (int i = 0; i < 4; ++i) EXPECT_NEAR(b.camera.param(i), src.param(i), 1e-6 * src.param(i));
}

TEST(CameraConversion, DistortedFitsWithSmallResidual) {
  for (const Camera& src : {SampleOpenCv(), SampleAustralis()}) {
    const CameraModel to = src.model() == CameraModel::kOpenCv ? CameraModel::kAustralis : CameraModel::kOpenCv;
    const CameraConversion conv = ConvertCamera(src, to);
    EXPECT_LT(conv.rms_px, 0.05) << CameraModelName(src.model());
    // The reported residual is the real one: check at off-grid pixels.
    double worst = 0;
    for (double u = 31.7; u < src.width(); u += 97.3) {
      for (double v = 17.1; v < src.height(); v += 89.9) {
        Eigen::Vector2d xn, back;
        ASSERT_TRUE(src.NormalizedFromPixel({u, v}, &xn));
        ASSERT_TRUE(conv.camera.PixelFromNormalized(xn, &back));
        worst = std::max(worst, (back - Eigen::Vector2d(u, v)).norm());
      }
    }
    EXPECT_LT(worst, 1.5 * conv.max_px + 1e-9);
  }
}

}  // namespace
}  // namespace photopose
