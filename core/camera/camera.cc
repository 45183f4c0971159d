#include "camera/camera.h"

#include <Eigen/Cholesky>

#include <algorithm>
#include <cmath>
#include <vector>

#include "common/check.h"

namespace photopose {

const char* CameraModelName(CameraModel model) { return model == CameraModel::kOpenCv ? "opencv" : "australis"; }

CameraModel CameraModelFromName(const std::string& name) {
  if (name == "opencv") return CameraModel::kOpenCv;
  if (name == "australis") return CameraModel::kAustralis;
  PHOTOPOSE_CHECK(false, "unknown camera model '", name, "' (expected \"opencv\" or \"australis\")");
  return CameraModel::kOpenCv;
}

const std::vector<std::string>& Camera::ParameterNames(CameraModel model) {
  static const std::vector<std::string> opencv = {"fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"};
  static const std::vector<std::string> australis = {"c",  "xp", "yp", "K1", "K2", "K3",
                                                     "P1", "P2", "B1", "B2", "pixel_size_mm"};
  return model == CameraModel::kOpenCv ? opencv : australis;
}

namespace {

// A root of g in [lo, hi] with g(lo) > 0 >= g(hi), to relative 1e-15.
template <typename G>
double Bisect(const G& g, double lo, double hi) {
  for (int i = 0; i < 200 && hi - lo > 1e-15 * hi; ++i) {
    const double mid = 0.5 * (lo + hi);
    (g(mid) > 0 ? lo : hi) = mid;
  }
  return lo;
}

// Smallest s > 0 with 1 + 3a s + 5b s² + 7c s³ = 0 (s = r² of the fold), +inf if none. The
// critical points of the cubic split (0, ∞) into monotonic pieces; the first piece whose end
// is not positive holds the root, found by bisection.
double FoldRadiusSquared(double a, double b, double c) {
  auto g = [&](double s) { return 1 + s * (3 * a + s * (5 * b + s * 7 * c)); };
  std::vector<double> ends;
  // g'(s) = 3a + 10b s + 21c s².
  if (c != 0) {
    const double disc = 100 * b * b - 4 * 21 * c * 3 * a;
    if (disc >= 0) {
      for (double sign : {-1.0, 1.0}) ends.push_back((-10 * b + sign * std::sqrt(disc)) / (42 * c));
    }
  } else if (b != 0) {
    ends.push_back(-3 * a / (10 * b));
  }
  std::sort(ends.begin(), ends.end());
  double lo = 0;
  for (double e : ends) {
    if (e <= lo) continue;
    if (g(e) <= 0) return Bisect(g, lo, e);
    lo = e;
  }
  // Beyond the last critical point g is monotonic: it has a root there only if it falls.
  const double top = 7 * c != 0 ? 7 * c : (5 * b != 0 ? 5 * b : 3 * a);
  if (!(top < 0)) return HUGE_VAL;
  double hi = std::max(1.0, 2 * lo);
  while (g(hi) > 0 && hi < 1e300) hi *= 2;
  return Bisect(g, lo, hi);
}

}  // namespace

Camera::Camera(CameraModel model, int width, int height, const std::vector<double>& params)
    : model_(model), width_(width), height_(height) {
  PHOTOPOSE_CHECK(static_cast<int>(params.size()) == num_params(), CameraModelName(model), " camera needs ",
                  num_params(), " parameters, got ", params.size());
  for (size_t i = 0; i < params.size(); ++i) p_[i] = params[i];
  Check();
  fold_r2_ = model == CameraModel::kOpenCv ? FoldRadiusSquared(p_[kK1], p_[kK2], p_[kK3])
                                           : FoldRadiusSquared(p_[kAK1], p_[kAK2], p_[kAK3]);
}

void Camera::Check() const {
  PHOTOPOSE_CHECK(width_ > 0 && height_ > 0, "camera width and height must be > 0, got ", width_, "x", height_);
  const auto& names = ParameterNames(model_);
  for (int i = 0; i < num_params(); ++i) PHOTOPOSE_CHECK(std::isfinite(p_[i]), "camera parameter ", names[i], " is not finite");
  if (model_ == CameraModel::kOpenCv) {
    PHOTOPOSE_CHECK(p_[kFx] > 0 && p_[kFy] > 0, "focal lengths fx, fy must be > 0");
  } else {
    PHOTOPOSE_CHECK(p_[kC] > 0, "principal distance c must be > 0");
    PHOTOPOSE_CHECK(p_[kPixelSize] > 0, "pixel_size_mm must be > 0");
    PHOTOPOSE_CHECK(p_[kB1] > -0.5, "affinity B1 must be > -0.5");
  }
}

double Camera::FocalPx() const {
  if (model_ == CameraModel::kOpenCv) return 0.5 * (p_[kFx] + p_[kFy]);
  return p_[kC] / p_[kPixelSize];
}

bool Camera::Project(const Eigen::Vector3d& X, Eigen::Vector2d* px, Eigen::Matrix<double, 2, 3>* d_point,
                     IntrinsicsJacobian* d_intrinsics) const {
  if (!(X.z() > 0)) return false;
  const double iz = 1.0 / X.z();
  const Eigen::Vector2d xn(X.x() * iz, X.y() * iz);
  Eigen::Matrix2d d_xn;
  if (!PixelFromNormalized(xn, px, d_point ? &d_xn : nullptr, d_intrinsics)) return false;
  if (d_point) {
    // ∂(x, y)/∂X = [1/Z 0 −x/Z; 0 1/Z −y/Z]
    Eigen::Matrix<double, 2, 3> dn;
    dn << iz, 0, -xn.x() * iz, 0, iz, -xn.y() * iz;
    *d_point = d_xn * dn;
  }
  return true;
}

void Camera::OpenCvIntrinsicsJacobian(double x, double y, double xd, double yd, IntrinsicsJacobian* d_in) const {
  const double fx = p_[kFx], fy = p_[kFy];
  const double r2 = x * x + y * y, r4 = r2 * r2, r6 = r4 * r2;
  d_in->setZero(2, 9);
  d_in->col(kFx) << xd, 0;
  d_in->col(kFy) << 0, yd;
  d_in->col(kCx) << 1, 0;
  d_in->col(kCy) << 0, 1;
  d_in->col(kK1) << fx * x * r2, fy * y * r2;
  d_in->col(kK2) << fx * x * r4, fy * y * r4;
  d_in->col(kK3) << fx * x * r6, fy * y * r6;
  d_in->col(kP1) << fx * 2 * x * y, fy * (r2 + 2 * y * y);
  d_in->col(kP2) << fx * (r2 + 2 * x * x), fy * 2 * x * y;
}

Eigen::Vector2d Camera::AustralisCorrection(const Eigen::Vector2d& m, Eigen::Matrix2d* d_m) const {
  const double x = m.x(), y = m.y();
  const double K1 = p_[kAK1], K2 = p_[kAK2], K3 = p_[kAK3], P1 = p_[kAP1], P2 = p_[kAP2], B1 = p_[kB1], B2 = p_[kB2];
  const double r2 = x * x + y * y, r4 = r2 * r2;
  const double k = K1 * r2 + K2 * r4 + K3 * r4 * r2;
  if (d_m) {
    const double dk = K1 + 2 * K2 * r2 + 3 * K3 * r4;  // ∂k/∂r²
    *d_m << k + 2 * x * x * dk + 6 * P1 * x + 2 * P2 * y + B1, 2 * x * y * dk + 2 * P1 * y + 2 * P2 * x + B2,
        2 * x * y * dk + 2 * P1 * y + 2 * P2 * x, k + 2 * y * y * dk + 2 * P1 * x + 6 * P2 * y;
  }
  return {x * k + P1 * (r2 + 2 * x * x) + 2 * P2 * x * y + B1 * x + B2 * y,
          y * k + 2 * P1 * x * y + P2 * (r2 + 2 * y * y)};
}

bool Camera::AustralisPixel(const Eigen::Vector2d& xn, Eigen::Vector2d* px, Eigen::Matrix2d* d_xn,
                            IntrinsicsJacobian* d_in) const {
  const double c = p_[kC], s = p_[kPixelSize];
  const Eigen::Vector2d ideal(c * xn.x(), -c * xn.y());
  // Newton on F(m) = m + Δ(m) − ideal = 0, starting from the ideal point (Δ is small).
  Eigen::Vector2d m = ideal;
  Eigen::Matrix2d dF;
  bool converged = false;
  for (int it = 0; it < 30; ++it) {
    Eigen::Matrix2d d_delta;
    const Eigen::Vector2d F = m + AustralisCorrection(m, &d_delta) - ideal;
    dF = Eigen::Matrix2d::Identity() + d_delta;
    if (!(dF.determinant() > 0)) return false;  // the correction folds the image here
    const Eigen::Vector2d step = dF.inverse() * F;
    m -= step;
    if (step.norm() < 1e-12 * (1 + c)) {
      converged = true;
      break;
    }
  }
  if (!converged || !m.allFinite() || !(m.squaredNorm() < fold_r2_)) return false;
  Eigen::Matrix2d d_delta;
  AustralisCorrection(m, &d_delta);
  dF = Eigen::Matrix2d::Identity() + d_delta;
  const Eigen::Matrix2d dF_inv = dF.inverse();
  const double half_w = 0.5 * (width_ - 1), half_h = 0.5 * (height_ - 1);
  *px = Eigen::Vector2d((m.x() + p_[kXp]) / s + half_w, -(m.y() + p_[kYp]) / s + half_h);
  // Pixel from measured mm: du = dx/s, dv = −dy/s.
  const Eigen::Matrix2d pix_from_mm = (Eigen::Matrix2d() << 1 / s, 0, 0, -1 / s).finished();
  if (d_xn) {
    // Implicit function: dm = dF⁻¹ · d ideal, d ideal = diag(c, −c) dxn.
    *d_xn = pix_from_mm * dF_inv * (Eigen::Matrix2d() << c, 0, 0, -c).finished();
  }
  if (d_in) {
    // dm = dF⁻¹ (∂ideal/∂θ − ∂Δ/∂θ) dθ; the principal point shifts the measured point directly.
    const double x = m.x(), y = m.y(), r2 = x * x + y * y, r4 = r2 * r2, r6 = r4 * r2;
    Eigen::Matrix<double, 2, 10> rhs;
    rhs.setZero();
    rhs.col(kC) << xn.x(), -xn.y();
    rhs.col(kAK1) << -x * r2, -y * r2;
    rhs.col(kAK2) << -x * r4, -y * r4;
    rhs.col(kAK3) << -x * r6, -y * r6;
    rhs.col(kAP1) << -(r2 + 2 * x * x), -2 * x * y;
    rhs.col(kAP2) << -2 * x * y, -(r2 + 2 * y * y);
    rhs.col(kB1) << -x, 0;
    rhs.col(kB2) << -y, 0;
    Eigen::Matrix<double, 2, 10> dm = dF_inv * rhs;
    dm.col(kXp) << 1, 0;
    dm.col(kYp) << 0, 1;
    *d_in = pix_from_mm * dm;
  }
  return true;
}

bool Camera::NormalizedFromPixel(const Eigen::Vector2d& px, Eigen::Vector2d* xn) const {
  if (model_ == CameraModel::kAustralis) {
    const double s = p_[kPixelSize], c = p_[kC];
    const Eigen::Vector2d m((px.x() - 0.5 * (width_ - 1)) * s - p_[kXp], -(px.y() - 0.5 * (height_ - 1)) * s - p_[kYp]);
    if (!(m.squaredNorm() < fold_r2_)) return false;
    const Eigen::Vector2d ideal = m + AustralisCorrection(m, nullptr);
    *xn = Eigen::Vector2d(ideal.x() / c, -ideal.y() / c);
    return xn->allFinite();
  }
  // Newton on D(x) = x_d in normalised distorted coordinates, to |D(x) − x_d| < 1e-14.
  const Eigen::Vector2d xd((px.x() - p_[kCx]) / p_[kFx], (px.y() - p_[kCy]) / p_[kFy]);
  const Eigen::Vector2d f_inv(1 / p_[kFx], 1 / p_[kFy]);
  // Start from one fixed-point step of the radial part, x = x_d / a(|x_d|²): a step of Newton saved.
  const double s2 = xd.squaredNorm(), a0 = 1 + s2 * (p_[kK1] + s2 * (p_[kK2] + s2 * p_[kK3]));
  Eigen::Vector2d x = a0 > 0.1 ? Eigen::Vector2d(xd / a0) : xd;
  for (int it = 0; it < 30; ++it) {
    Eigen::Vector2d p;
    Eigen::Matrix2d d;
    OpenCvPixel(x, &p, &d, nullptr);
    const Eigen::Vector2d F = f_inv.cwiseProduct(p - px);
    const Eigen::Matrix2d dn = f_inv.asDiagonal() * d;
    const double det = dn.determinant();
    if (!(det > 0)) return false;  // the distortion folds here: no unique ray
    if (F.norm() < 1e-14 * (1 + x.norm())) {
      if (!(x.squaredNorm() < fold_r2_)) return false;  // a ray beyond the fold: not this pixel's
      *xn = x;
      return true;
    }
    // x ← x − dn⁻¹ F with the 2×2 inverse written out.
    x -= Eigen::Vector2d(dn(1, 1) * F.x() - dn(0, 1) * F.y(), -dn(1, 0) * F.x() + dn(0, 0) * F.y()) / det;
    if (!x.allFinite()) return false;
  }
  return false;
}

// ---- conversion ----

void CameraConversionOptions::Check() const {
  PHOTOPOSE_CHECK(grid_x >= 5 && grid_y >= 5, "conversion grid must be at least 5x5");
  PHOTOPOSE_CHECK(pixel_size_mm > 0 && std::isfinite(pixel_size_mm), "pixel_size_mm must be > 0");
  PHOTOPOSE_CHECK(max_iterations > 0, "max_iterations must be > 0");
}

namespace {

// The target model's parameters that reproduce the source's pinhole part exactly.
std::vector<double> PinholeStart(const Camera& src, CameraModel to, double pixel_size_mm) {
  const double half_w = 0.5 * (src.width() - 1), half_h = 0.5 * (src.height() - 1);
  if (to == CameraModel::kAustralis) {
    const double fx = src.param(Camera::kFx), fy = src.param(Camera::kFy), s = pixel_size_mm;
    return {fy * s, (src.param(Camera::kCx) - half_w) * s, -(src.param(Camera::kCy) - half_h) * s, 0, 0, 0, 0, 0, fy / fx - 1, 0, s};
  }
  const double c = src.param(Camera::kC), s = src.param(Camera::kPixelSize), B1 = src.param(Camera::kB1);
  return {c / ((1 + B1) * s), c / s, src.param(Camera::kXp) / s + half_w, -src.param(Camera::kYp) / s + half_h, 0, 0, 0, 0, 0};
}

}  // namespace

CameraConversion ConvertCamera(const Camera& source, CameraModel to, const CameraConversionOptions& options) {
  options.Check();
  source.Check();
  CameraConversion out;
  if (source.model() == to) {
    out.camera = source;
    out.summary.exact = true;
    return out;
  }
  // Samples: pixel and its ray through the source camera.
  std::vector<Eigen::Vector2d> pixels, rays;
  for (int j = 0; j < options.grid_y; ++j) {
    for (int i = 0; i < options.grid_x; ++i) {
      const Eigen::Vector2d px(i * (source.width() - 1.0) / (options.grid_x - 1), j * (source.height() - 1.0) / (options.grid_y - 1));
      Eigen::Vector2d xn;
      if (source.NormalizedFromPixel(px, &xn)) {
        pixels.push_back(px);
        rays.push_back(xn);
      }
    }
  }
  out.summary.n_samples = static_cast<int>(pixels.size());
  PHOTOPOSE_CHECK(out.summary.n_samples >= 20, "camera cannot be converted: its undistortion fails over the image");

  std::vector<double> params = PinholeStart(source, to, options.pixel_size_mm);
  const int k = Camera::NumIntrinsics(to);
  auto cost_of = [&](const Camera& cam, Eigen::MatrixXd* JtJ, Eigen::VectorXd* Jtr, double* max_px) {
    double cost = 0, worst = 0;
    if (JtJ) JtJ->setZero(k, k), Jtr->setZero(k);
    for (size_t n = 0; n < rays.size(); ++n) {
      Eigen::Vector2d p;
      Camera::IntrinsicsJacobian J;
      if (!cam.PixelFromNormalized(rays[n], &p, nullptr, JtJ ? &J : nullptr)) return HUGE_VAL;
      const Eigen::Vector2d r = p - pixels[n];
      cost += r.squaredNorm();
      worst = std::max(worst, r.norm());
      if (JtJ) {
        JtJ->noalias() += J.transpose() * J;
        Jtr->noalias() += J.transpose() * r;
      }
    }
    if (max_px) *max_px = worst;
    return cost;
  };
  // Levenberg–Marquardt with Jacobi scaling (the parameters differ by many orders of magnitude).
  Camera cam(to, source.width(), source.height(), params);
  double lambda = 1e-3;
  Eigen::MatrixXd JtJ;
  Eigen::VectorXd Jtr;
  double cost = cost_of(cam, &JtJ, &Jtr, nullptr);
  int it = 0;
  bool done = false;
  for (; it < options.max_iterations && !done && cost > 1e-24 * rays.size(); ++it) {
    const Eigen::VectorXd scale = JtJ.diagonal().cwiseMax(1e-300).cwiseSqrt().cwiseInverse();
    const Eigen::MatrixXd A = scale.asDiagonal() * JtJ * scale.asDiagonal();
    bool improved = false;
    for (int attempt = 0; attempt < 12 && !improved; ++attempt) {
      Eigen::MatrixXd Ad = A;
      Ad.diagonal().array() += lambda;
      const Eigen::VectorXd step = scale.asDiagonal() * Ad.ldlt().solve(scale.asDiagonal() * Jtr);
      std::vector<double> trial = params;
      for (int i = 0; i < k; ++i) trial[i] -= step[i];
      try {
        Camera trial_cam(to, source.width(), source.height(), trial);
        const double trial_cost = cost_of(trial_cam, nullptr, nullptr, nullptr);
        if (trial_cost < cost) {
          done = cost - trial_cost < 1e-12 * cost;
          params = trial, cam = trial_cam, cost = trial_cost, improved = true;
          lambda = std::max(lambda * 0.2, 1e-12);
        }
      } catch (const std::invalid_argument&) {
        // A trial outside the model's domain (e.g. c <= 0): treat as a failed step.
      }
      if (!improved) lambda *= 10;
    }
    if (!improved) break;
    cost_of(cam, &JtJ, &Jtr, nullptr);
  }
  out.summary.iterations = it;
  out.camera = cam;
  out.rms_px = std::sqrt(cost_of(cam, nullptr, nullptr, &out.max_px) / rays.size());
  out.summary.exact = out.rms_px < 1e-6;
  return out;
}

}  // namespace photopose
