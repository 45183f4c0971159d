// Speed of space resection on one core, side by side with cv::solvePnP on the same input:
// 60 targets of a 1 m field (30 mm relief) seen from 1.1 m by the shared samples' camera,
// centres with 0.02 px noise. Medians over many runs; prints a table.

#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <functional>
#include <random>
#include <vector>

#include "common/units.h"
#include "geometry/rotation.h"
#include "resection/resection.h"

using namespace photopose;
using IdVector = Eigen::Matrix<int64_t, Eigen::Dynamic, 1>;

namespace {

struct Input {
  IdVector ids, field_ids;
  FieldPoints field, world;  // world: the field point of each detection
  ImagePoints px;
  Pose truth;
};

Camera SampleCamera() {
  return Camera(CameraModel::kOpenCv, 2448, 2048,
                {2318.840579710145, 2318.840579710145, 1226.1, 1021.4, -0.071, 0.083, 0.00012, 0.00041, -0.015});
}

Input MakeInput(const Camera& cam, unsigned seed, int n_wanted) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(0, 1000), h(0, 30);
  std::normal_distribution<double> g(0, 1);
  Input in;
  in.truth = Pose(RotationFromOpk(RadFromDeg(172 + 3 * g(rng)), RadFromDeg(3 * g(rng)), RadFromDeg(20 * g(rng))),
                  Eigen::Vector3d(500 + 30 * g(rng), 500 + 30 * g(rng), 1100));
  const Pose P_from_W = in.truth.Inverse();
  std::vector<Eigen::Vector3d> f;
  std::vector<Eigen::Vector2d> p;
  while (static_cast<int>(p.size()) < n_wanted) {
    const Eigen::Vector3d X(u(rng), u(rng), f.size() % 3 == 0 ? h(rng) : 0.0);
    Eigen::Vector2d q;
    if (!cam.Project(P_from_W * X, &q) || q.x() < 20 || q.y() < 20 || q.x() > cam.width() - 20 || q.y() > cam.height() - 20)
      continue;
    f.push_back(X);
    p.push_back(q + 0.02 * Eigen::Vector2d(g(rng), g(rng)));
  }
  const int n = static_cast<int>(p.size());
  in.ids.resize(n), in.field_ids.resize(n), in.field.resize(n, 3), in.px.resize(n, 2);
  for (int i = 0; i < n; ++i) {
    in.ids[i] = in.field_ids[i] = 1000 + i;
    in.field.row(i) = f[i].transpose();
    in.px.row(i) = p[i].transpose();
  }
  in.world = in.field;
  return in;
}

double MedianUs(const std::function<void()>& fn, int runs) {
  std::vector<double> t(runs);
  for (int i = 0; i < runs; ++i) {
    const auto a = std::chrono::steady_clock::now();
    fn();
    const auto b = std::chrono::steady_clock::now();
    t[i] = std::chrono::duration<double, std::micro>(b - a).count();
  }
  std::nth_element(t.begin(), t.begin() + runs / 2, t.end());
  return t[runs / 2];
}

double PositionError(const Pose& a, const Pose& b) { return (a.t - b.t).norm(); }

}  // namespace

int main() {
  const Camera cam = SampleCamera();
  const int kInputs = 20, kRuns = 100;
  std::vector<Input> inputs;
  for (int s = 0; s < kInputs; ++s) inputs.push_back(MakeInput(cam, 100 + s, 60));

  const cv::Matx33d K(2318.840579710145, 0, 1226.1, 0, 2318.840579710145, 1021.4, 0, 0, 1);
  const std::vector<double> dist = {-0.071, 0.083, 0.00012, 0.00041, -0.015};

  struct Row {
    const char* name;
    std::vector<double> us;
    double err_mm = 0;
    int failures = 0;
  };
  Row refine{"photopose RefinePose (LM, 60 pts, start 2 mm / 0.1 deg off)", {}};
  Row whole{"photopose Resect, no prior (match, init, LM, gates, mirror)", {}};
  Row with_prior{"photopose Resect, prior 2 mm / 0.1 deg off", {}};
  Row cv_iter{"cv::solvePnP SOLVEPNP_ITERATIVE (no guess)", {}};
  Row cv_guess{"cv::solvePnP SOLVEPNP_ITERATIVE (guess 2 mm / 0.1 deg off)", {}};
  Row cv_sqpnp{"cv::solvePnP SOLVEPNP_SQPNP", {}};

  for (const Input& in : inputs) {
    const Pose start(RotationFromRotationVector(Eigen::Vector3d(1, -1, 0.5).normalized() * RadFromDeg(0.1)) * in.truth.R,
                     in.truth.t + Eigen::Vector3d(1.2, -1.2, 1.0));
    std::vector<cv::Point3d> obj;
    std::vector<cv::Point2d> img;
    for (Eigen::Index i = 0; i < in.px.rows(); ++i) {
      obj.emplace_back(in.world(i, 0), in.world(i, 1), in.world(i, 2));
      img.emplace_back(in.px(i, 0), in.px(i, 1));
    }
    // OpenCV solves P_from_W (rvec, tvec).
    const Pose P_from_start = start.Inverse();
    cv::Mat R0(3, 3, CV_64F);
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) R0.at<double>(r, c) = P_from_start.R(r, c);
    cv::Mat rvec0, tvec0 = (cv::Mat_<double>(3, 1) << P_from_start.t.x(), P_from_start.t.y(), P_from_start.t.z());
    cv::Rodrigues(R0, rvec0);
    auto cv_pose = [](const cv::Mat& rvec, const cv::Mat& tvec) {
      cv::Mat R;
      cv::Rodrigues(rvec, R);
      Eigen::Matrix3d Re;
      for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 3; ++c) Re(r, c) = R.at<double>(r, c);
      return Pose(Re, Eigen::Vector3d(tvec.at<double>(0), tvec.at<double>(1), tvec.at<double>(2))).Inverse();
    };

    RefineResult rr;
    refine.us.push_back(MedianUs([&] { rr = RefinePose(cam, in.world, in.px, start, 50); }, kRuns));
    refine.err_mm += PositionError(rr.world_from_camera, in.truth);
    refine.failures += !rr.converged;

    ResectionResult res;
    whole.us.push_back(MedianUs([&] { res = Resect(in.ids, in.px, cam, in.field_ids, in.field, std::nullopt); }, kRuns));
    whole.err_mm += PositionError(res.world_from_camera, in.truth);
    whole.failures += !res.ok;
    with_prior.us.push_back(MedianUs([&] { res = Resect(in.ids, in.px, cam, in.field_ids, in.field, start); }, kRuns));
    with_prior.err_mm += PositionError(res.world_from_camera, in.truth);
    with_prior.failures += !res.ok;

    cv::Mat rvec, tvec;
    bool ok = true;
    cv_iter.us.push_back(MedianUs([&] { ok = cv::solvePnP(obj, img, K, dist, rvec, tvec, false, cv::SOLVEPNP_ITERATIVE); }, kRuns));
    cv_iter.err_mm += PositionError(cv_pose(rvec, tvec), in.truth);
    cv_iter.failures += !ok;
    cv_guess.us.push_back(MedianUs([&] {
      rvec = rvec0.clone(), tvec = tvec0.clone();
      ok = cv::solvePnP(obj, img, K, dist, rvec, tvec, true, cv::SOLVEPNP_ITERATIVE);
    }, kRuns));
    cv_guess.err_mm += PositionError(cv_pose(rvec, tvec), in.truth);
    cv_guess.failures += !ok;
    cv_sqpnp.us.push_back(MedianUs([&] { ok = cv::solvePnP(obj, img, K, dist, rvec, tvec, false, cv::SOLVEPNP_SQPNP); }, kRuns));
    cv_sqpnp.err_mm += PositionError(cv_pose(rvec, tvec), in.truth);
    cv_sqpnp.failures += !ok;
  }

  auto median = [](std::vector<double> v) {
    std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
    return v[v.size() / 2];
  };
  std::printf("Resection speed, one thread, %d inputs x %d runs, 60 points, median of per-input medians\n", kInputs, kRuns);
  std::printf("%-64s %10s %14s %9s\n", "method", "median us", "mean |dt| mm", "failures");
  for (const Row* r : {&refine, &whole, &with_prior, &cv_iter, &cv_guess, &cv_sqpnp})
    std::printf("%-64s %10.1f %14.5f %9d\n", r->name, median(r->us), r->err_mm / kInputs, r->failures);
  std::printf("\nratios in this run: solvePnP(ITERATIVE) / Resect(no prior) = %.2fx, "
              "solvePnP(ITERATIVE, guess) / RefinePose = %.2fx\n",
              median(cv_iter.us) / median(whole.us), median(cv_guess.us) / median(refine.us));
  std::printf("goals: RefinePose <= 30 us, Resect <= 200 us, >= 3x faster than solvePnP(ITERATIVE)\n");
  return 0;
}
