#include "resection/resection.h"

#include <gtest/gtest.h>

#include <random>

#include "common/units.h"
#include "geometry/rotation.h"

namespace photopose {
namespace {

using IdVector = Eigen::Matrix<int64_t, Eigen::Dynamic, 1>;

Camera TestCamera() {
  return Camera(CameraModel::kOpenCv, 2448, 2048,
                {2318.84, 2318.84, 1226.1, 1021.4, -0.071, 0.083, 0.00012, 0.00041, -0.015});
}

// A 1 m × 1 m field in z = 0 with up to 30 mm relief, seen from about `distance` mm.
struct Scene {
  IdVector field_ids;
  FieldPoints field;
  Pose W_from_P;
  IdVector ids;
  ImagePoints px;
};

Scene MakeScene(unsigned seed, double distance = 1100, double noise_px = 0.0, int n = 60, double relief_mm = 30) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(0, 1000), h(0, relief_mm);
  std::normal_distribution<double> g(0, 1);
  Scene s;
  s.field_ids.resize(n);
  s.field.resize(n, 3);
  for (int i = 0; i < n; ++i) {
    s.field_ids[i] = 100 + 7 * i;
    s.field.row(i) << u(rng), u(rng), (i % 3 == 0) ? h(rng) : 0.0;
  }
  // Camera above the field centre looking down (-z of W), tilted a little.
  const Eigen::Matrix3d R = RotationFromOpk(RadFromDeg(180 + 8 * g(rng)), RadFromDeg(6 * g(rng)), RadFromDeg(30 * g(rng)));
  s.W_from_P = Pose(R, Eigen::Vector3d(500 + 50 * g(rng), 500 + 50 * g(rng), distance));
  const Camera cam = TestCamera();
  const Pose P_from_W = s.W_from_P.Inverse();
  std::vector<int64_t> ids;
  std::vector<Eigen::Vector2d> pts;
  for (int i = 0; i < n; ++i) {
    Eigen::Vector2d p;
    if (cam.Project(P_from_W * Eigen::Vector3d(s.field.row(i).transpose()), &p) && p.x() >= 0 && p.y() >= 0 &&
        p.x() < cam.width() && p.y() < cam.height()) {
      ids.push_back(s.field_ids[i]);
      pts.push_back(p + noise_px * Eigen::Vector2d(g(rng), g(rng)));
    }
  }
  s.ids = Eigen::Map<IdVector>(ids.data(), ids.size());
  s.px.resize(pts.size(), 2);
  for (size_t i = 0; i < pts.size(); ++i) s.px.row(i) = pts[i].transpose();
  return s;
}

void ExpectPoseNear(const Pose& a, const Pose& b, double mm, double deg) {
  EXPECT_LT((a.t - b.t).norm(), mm);
  EXPECT_LT(DegFromRad(RotationVectorFromRotation(a.R.transpose() * b.R).norm()), deg);
}

TEST(Resection, ExactDataGivesTruePose) {
  for (unsigned seed = 1; seed <= 20; ++seed) {
    const Scene s = MakeScene(seed);
    const ResectionResult r = Resect(s.ids, s.px, TestCamera(), s.field_ids, s.field, std::nullopt);
    ASSERT_TRUE(r.ok) << seed << ": " << r.reason;
    ExpectPoseNear(r.world_from_camera, s.W_from_P, 1e-6, 1e-7);
    EXPECT_LT(r.rms_px, 1e-6);
    EXPECT_TRUE(r.outlier_ids.empty());
  }
}

TEST(Resection, NoisyDataWithinSigma) {
  for (unsigned seed = 1; seed <= 20; ++seed) {
    const Scene s = MakeScene(seed, 1500, 0.05);
    const ResectionResult r = Resect(s.ids, s.px, TestCamera(), s.field_ids, s.field, std::nullopt);
    ASSERT_TRUE(r.ok) << r.reason;
    EXPECT_NEAR(r.rms_px, 0.05 * std::sqrt(2.0), 0.03);
    for (int k = 0; k < 3; ++k) EXPECT_LT(std::abs(r.world_from_camera.t[k] - s.W_from_P.t[k]), 5 * r.sigma[k] + 1e-9);
  }
}

TEST(Resection, WrongCorrespondencesAreRejectedOrRefused) {
  for (unsigned seed = 1; seed <= 20; ++seed) {
    Scene s = MakeScene(seed, 1200, 0.03);
    std::mt19937 rng(seed);
    const int n = static_cast<int>(s.ids.size());
    std::vector<int> wrong;
    for (int i = 0; i < n; ++i)
      if (i % 10 < 3) wrong.push_back(i);  // 30 %
    // Rotate the IDs among the wrong ones: every one of them now names another target.
    const IdVector orig = s.ids;
    for (size_t k = 0; k < wrong.size(); ++k) s.ids[wrong[k]] = orig[wrong[(k + 1) % wrong.size()]];
    const ResectionResult r = Resect(s.ids, s.px, TestCamera(), s.field_ids, s.field, std::nullopt);
    if (!r.ok) {
      EXPECT_FALSE(r.reason.empty());
      continue;
    }
    ExpectPoseNear(r.world_from_camera, s.W_from_P, 0.5, 0.05);
    EXPECT_EQ(r.outlier_ids.size(), wrong.size());
  }
}

TEST(Resection, PoseJacobianMatchesFiniteDifferences) {
  const Scene s = MakeScene(3);
  const Camera cam = TestCamera();
  const Eigen::Matrix3d R = s.W_from_P.R;
  const Eigen::Vector3d C = s.W_from_P.t;
  for (Eigen::Index i = 0; i < s.field.rows(); ++i) {
    const Eigen::Vector3d X = s.field.row(i).transpose();
    Eigen::Vector2d p;
    Eigen::Matrix<double, 2, 6> J;
    if (!ProjectWorldPoint(cam, X, R, C, &p, &J)) continue;
    for (int k = 0; k < 6; ++k) {
      const double h = k < 3 ? 1e-3 : 1e-6;
      Vector6d delta = Vector6d::Zero();
      delta[k] = h;
      Eigen::Vector2d pa, pb;
      ASSERT_TRUE(ProjectWorldPoint(cam, X, RotationFromRotationVector(delta.tail<3>()) * R, C + delta.head<3>(), &pa));
      ASSERT_TRUE(ProjectWorldPoint(cam, X, RotationFromRotationVector(-delta.tail<3>()) * R, C - delta.head<3>(), &pb));
      const Eigen::Vector2d fd = (pa - pb) / (2 * h);
      EXPECT_NEAR((fd - J.col(k)).norm(), 0, 1e-5 * (1 + J.col(k).norm())) << "parameter " << k;
    }
  }
}

TEST(Resection, RefinementConvergesFromPerturbedStart) {
  const Scene s = MakeScene(3, 1100, 0.05);
  FieldPoints w(s.ids.size(), 3);
  for (Eigen::Index i = 0; i < s.ids.size(); ++i) w.row(i) = s.field.row((s.ids[i] - 100) / 7);
  const Pose start(RotationFromRotationVector(Eigen::Vector3d(0.03, -0.02, 0.05)) * s.W_from_P.R,
                   s.W_from_P.t + Eigen::Vector3d(20, -10, 30));
  const RefineResult r = RefinePose(TestCamera(), w, s.px, start, 50);
  EXPECT_TRUE(r.converged);
  EXPECT_LT(r.iterations, 20);
  ExpectPoseNear(r.world_from_camera, s.W_from_P, 0.2, 0.01);
}

// The refinement's normal equations (written out for the opencv model) are Σ JᵀJ and Σ Jᵀr of
// ProjectWorldPoint's Jacobians; the coarse start and the same-solution stop give the same pose.
TEST(Resection, NormalEquationsMatchProjectWorldPoint) {
  const Scene s = MakeScene(3, 1100, 0.05);
  FieldPoints w(s.ids.size(), 3);
  for (Eigen::Index i = 0; i < s.ids.size(); ++i) w.row(i) = s.field.row((s.ids[i] - 100) / 7);
  const Camera cam = TestCamera();
  const Pose start(RotationFromRotationVector(Eigen::Vector3d(0.03, -0.02, 0.05)) * s.W_from_P.R,
                   s.W_from_P.t + Eigen::Vector3d(20, -10, 30));
  const RefineResult r = RefinePose(cam, w, s.px, start, 50);
  Matrix6d H = Matrix6d::Zero();
  double cost = 0;
  for (Eigen::Index i = 0; i < w.rows(); ++i) {
    Eigen::Vector2d p;
    Eigen::Matrix<double, 2, 6> J;
    ASSERT_TRUE(ProjectWorldPoint(cam, w.row(i).transpose(), r.world_from_camera.R, r.world_from_camera.t, &p, &J));
    H += J.transpose() * J;
    cost += (p - s.px.row(i).transpose()).squaredNorm();
  }
  EXPECT_LT((H - r.normal).norm(), 1e-9 * H.norm());
  EXPECT_NEAR(cost, r.cost, 1e-9 * cost);

  RefineOptions o;
  o.coarse_points = 10;
  const RefineResult c = RefinePose(cam, w, s.px, start, o);
  ASSERT_TRUE(c.converged && c.has_coarse);
  ExpectPoseNear(c.world_from_camera, r.world_from_camera, 1e-5, 1e-6);
  const std::vector<RefineResult> known = {c};
  o.known = &known;
  const RefineResult again = RefinePose(cam, w, s.px, start, o);
  EXPECT_EQ(again.same_as, 0);
  EXPECT_FALSE(again.converged);
}

TEST(Resection, TooFewPointsRefused) {
  Scene s = MakeScene(4);
  const ResectionResult r = Resect(s.ids.head(5), s.px.topRows(5), TestCamera(), s.field_ids, s.field, std::nullopt);
  EXPECT_FALSE(r.ok);
  EXPECT_NE(r.reason.find("too few"), std::string::npos) << r.reason;
}

TEST(Resection, PriorIsUsedAndBadPriorFallsBack) {
  const Scene s = MakeScene(5, 1000, 0.02);
  Pose near(s.W_from_P.R, s.W_from_P.t + Eigen::Vector3d(5, -5, 10));
  ResectionResult r = Resect(s.ids, s.px, TestCamera(), s.field_ids, s.field, near);
  ASSERT_TRUE(r.ok) << r.reason;
  EXPECT_EQ(r.summary.init, "prior");
  // A prior with the targets behind the camera.
  Pose behind(s.W_from_P.R * RotationFromOpk(kPi, 0, 0), s.W_from_P.t);
  r = Resect(s.ids, s.px, TestCamera(), s.field_ids, s.field, behind);
  ASSERT_TRUE(r.ok) << r.reason;
  EXPECT_NE(r.summary.init, "prior");
  ExpectPoseNear(r.world_from_camera, s.W_from_P, 0.1, 0.01);
}

TEST(Resection, OptionsAreChecked) {
  ResectionOptions o;
  o.min_points = 2;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = ResectionOptions();
  o.outlier_threshold_px = 0;
  EXPECT_THROW(o.Check(), std::invalid_argument);
}

}  // namespace
}  // namespace photopose
