#include "resection/resection.h"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>

#include "common/check.h"
#include "common/units.h"
#include "geometry/rotation.h"

namespace photopose {

void ResectionOptions::Check() const {
  PHOTOPOSE_CHECK(min_points >= 4, "min_points must be >= 4, got ", min_points);
  PHOTOPOSE_CHECK(max_rms_px > 0, "max_rms_px must be > 0");
  PHOTOPOSE_CHECK(outlier_threshold_px > 0, "outlier_threshold_px must be > 0");
  PHOTOPOSE_CHECK(min_inlier_fraction > 0 && min_inlier_fraction <= 1, "min_inlier_fraction must be in (0, 1]");
  PHOTOPOSE_CHECK(ransac_max_iterations >= 1, "ransac_max_iterations must be >= 1");
  PHOTOPOSE_CHECK(ransac_confidence > 0 && ransac_confidence < 1, "ransac_confidence must be in (0, 1)");
  PHOTOPOSE_CHECK(plain_gate_px > 0, "plain_gate_px must be > 0");
  PHOTOPOSE_CHECK(plain_ambiguity_ratio >= 1, "plain_ambiguity_ratio must be >= 1");
  PHOTOPOSE_CHECK(ambiguity_rms_ratio >= 1, "ambiguity_rms_ratio must be >= 1");
  PHOTOPOSE_CHECK(max_condition > 1, "max_condition must be > 1");
  PHOTOPOSE_CHECK(min_line_ratio >= 0 && min_line_ratio < 1, "min_line_ratio must be in [0, 1)");
  PHOTOPOSE_CHECK(min_coverage >= 0 && min_coverage < 1, "min_coverage must be in [0, 1)");
  PHOTOPOSE_CHECK(max_sigma_mm > 0 && max_sigma_deg > 0, "max_sigma_mm and max_sigma_deg must be > 0");
  PHOTOPOSE_CHECK(min_sigma_px >= 0, "min_sigma_px must be >= 0");
  PHOTOPOSE_CHECK(max_iterations >= 1, "max_iterations must be >= 1");
  PHOTOPOSE_CHECK(min_coded_with_prior >= 3 && min_coded_with_prior <= min_points,
                  "min_coded_with_prior must be in [3, min_points]");
}

namespace {

using Matrix26 = Eigen::Matrix<double, 2, 6>;
using Normalized = Eigen::Matrix<double, Eigen::Dynamic, 2>;

// A point in front of the camera at a pose that does not project (beyond the distortion fold).
bool BeyondFold(const Camera& camera, const Eigen::Vector3d& X_W, const Eigen::Matrix3d& R, const Eigen::Vector3d& C) {
  const Eigen::Vector3d X = R.transpose() * (X_W - C);
  Eigen::Vector2d p;
  return X.z() > 0 && !camera.Project(X, &p);
}

// The opencv model's residual and Jacobian (w.r.t. (C, δθ_W)) of a point, written out with
// scalars for T = double, or for two points at once with T = Eigen::Array2d (SIMD): the same
// equations as Camera::Project and ProjectWorldPoint, which the tests compare them with.
struct OpenCvConstants {
  double fx, fy, cx, cy, k1, k2, k3, p1, p2, fold;
  double r00, r10, r20, r01, r11, r21, r02, r12, r22;  // R (R_W_from_P) by element
};

inline bool All(bool b) { return b; }
inline bool All(const Eigen::Array<bool, 2, 1>& b) { return b.all(); }
inline double Total(double x) { return x; }
inline double Total(const Eigen::Array2d& x) { return x.sum(); }

template <typename T>
bool OpenCvResidual(const OpenCvConstants& k, const T& dx, const T& dy, const T& dz, const T& mu, const T& mv, bool jacobian,
                    T* e0, T* e1, T J[2][6]) {
  // X_P = Rᵀ d with d = X_W − C.
  const T X = k.r00 * dx + k.r10 * dy + k.r20 * dz, Y = k.r01 * dx + k.r11 * dy + k.r21 * dz,
          Z = k.r02 * dx + k.r12 * dy + k.r22 * dz;
  if (!All(Z > 0)) return false;
  const T iz = 1.0 / Z, x = X * iz, y = Y * iz;
  const T r2 = x * x + y * y;
  if (!All(r2 < k.fold)) return false;
  const T a = 1.0 + r2 * (k.k1 + r2 * (k.k2 + r2 * k.k3));
  const T xy = x * y;
  *e0 = k.fx * (a * x + 2 * k.p1 * xy + k.p2 * (r2 + 2 * x * x)) + k.cx - mu;
  *e1 = k.fy * (a * y + k.p1 * (r2 + 2 * y * y) + 2 * k.p2 * xy) + k.cy - mv;
  if (!jacobian) return true;
  const T da = k.k1 + r2 * (2 * k.k2 + 3 * k.k3 * r2);  // ∂a/∂r²
  const T sxy = 2 * xy * da + 2 * k.p1 * x + 2 * k.p2 * y;
  const T dxx = k.fx * (a + 2 * x * x * da + 2 * k.p1 * y + 6 * k.p2 * x), dxy = k.fx * sxy;
  const T dyx = k.fy * sxy, dyy = k.fy * (a + 2 * y * y * da + 6 * k.p1 * y + 2 * k.p2 * x);
  // ∂xn/∂X_W = [Rᵀ row 0 − x·Rᵀ row 2; Rᵀ row 1 − y·Rᵀ row 2] / Z; G = ∂px/∂xn · that.
  const T a00 = iz * (k.r00 - x * k.r02), a01 = iz * (k.r10 - x * k.r12), a02 = iz * (k.r20 - x * k.r22);
  const T a10 = iz * (k.r01 - y * k.r02), a11 = iz * (k.r11 - y * k.r12), a12 = iz * (k.r21 - y * k.r22);
  const T g00 = dxx * a00 + dxy * a10, g01 = dxx * a01 + dxy * a11, g02 = dxx * a02 + dxy * a12;
  const T g10 = dyx * a00 + dyy * a10, g11 = dyx * a01 + dyy * a11, g12 = dyx * a02 + dyy * a12;
  // ∂px/∂C = −G; ∂px/∂δθ = G·[d]× = (g × d)ᵀ per row.
  J[0][0] = -g00, J[0][1] = -g01, J[0][2] = -g02;
  J[1][0] = -g10, J[1][1] = -g11, J[1][2] = -g12;
  J[0][3] = g01 * dz - g02 * dy, J[0][4] = g02 * dx - g00 * dz, J[0][5] = g00 * dy - g01 * dx;
  J[1][3] = g11 * dz - g12 * dy, J[1][4] = g12 * dx - g10 * dz, J[1][5] = g10 * dy - g11 * dx;
  return true;
}

// Adds a point's (or two points') terms to the upper triangle of JᵀJ (row-major 6×6) and Jᵀr.
template <typename T>
inline void Accumulate(const T J[2][6], const T& e0, const T& e1, T* h, T* g) {
#pragma GCC unroll 6
  for (int a = 0; a < 6; ++a) {
#pragma GCC unroll 6
    for (int b = a; b < 6; ++b) h[a * 6 + b] += J[0][a] * J[0][b] + J[1][a] * J[1][b];
    g[a] += J[0][a] * e0 + J[1][a] * e1;
  }
}

// Σ|r|² of the collinearity residuals at W_from_P = (R, C), with the normal equations when
// asked. False if a point does not project (behind the camera, beyond the distortion fold).
// This loop is most of the resection's time: the opencv model runs two points at a time.
bool Evaluate(const Camera& camera, const FieldPoints& world, const ImagePoints& image_px, const Eigen::Matrix3d& R,
              const Eigen::Vector3d& C, double* cost, Matrix6d* JtJ, Vector6d* Jtr) {
  const Eigen::Index n = world.rows();
  const bool jacobian = JtJ != nullptr;
  double sum = 0, h[36] = {}, g[6] = {};
  if (camera.model() == CameraModel::kOpenCv) {
    const OpenCvConstants k{camera.param(Camera::kFx), camera.param(Camera::kFy), camera.param(Camera::kCx),
                            camera.param(Camera::kCy), camera.param(Camera::kK1), camera.param(Camera::kK2),
                            camera.param(Camera::kK3), camera.param(Camera::kP1), camera.param(Camera::kP2),
                            camera.fold_r2(),          R(0, 0), R(1, 0), R(2, 0), R(0, 1), R(1, 1), R(2, 1), R(0, 2),
                            R(1, 2), R(2, 2)};
    using A2 = Eigen::Array2d;
    A2 sum2 = A2::Zero(), h2[36], g2[6], J2[2][6];
    if (jacobian) {
      for (A2& v : h2) v.setZero();
      for (A2& v : g2) v.setZero();
    }
    Eigen::Index i = 0;
    for (; i + 1 < n; i += 2) {
      const A2 dx(world(i, 0) - C.x(), world(i + 1, 0) - C.x()), dy(world(i, 1) - C.y(), world(i + 1, 1) - C.y()),
          dz(world(i, 2) - C.z(), world(i + 1, 2) - C.z());
      A2 e0, e1;
      if (!OpenCvResidual(k, dx, dy, dz, A2(image_px(i, 0), image_px(i + 1, 0)), A2(image_px(i, 1), image_px(i + 1, 1)),
                          jacobian, &e0, &e1, J2))
        return false;
      sum2 += e0 * e0 + e1 * e1;
      if (jacobian) Accumulate(J2, e0, e1, h2, g2);
    }
    sum = Total(sum2);
    if (jacobian) {
      for (int m = 0; m < 36; ++m) h[m] = Total(h2[m]);
      for (int m = 0; m < 6; ++m) g[m] = Total(g2[m]);
    }
    if (i < n) {
      double e0, e1, J[2][6];
      if (!OpenCvResidual(k, world(i, 0) - C.x(), world(i, 1) - C.y(), world(i, 2) - C.z(), image_px(i, 0), image_px(i, 1),
                          jacobian, &e0, &e1, J))
        return false;
      sum += e0 * e0 + e1 * e1;
      if (jacobian) Accumulate(J, e0, e1, h, g);
    }
  } else {
    for (Eigen::Index i = 0; i < n; ++i) {
      Eigen::Vector2d p;
      Matrix26 Jp;
      if (!ProjectWorldPoint(camera, world.row(i).transpose(), R, C, &p, jacobian ? &Jp : nullptr)) return false;
      const double e0 = p.x() - image_px(i, 0), e1 = p.y() - image_px(i, 1);
      sum += e0 * e0 + e1 * e1;
      if (!jacobian) continue;
      double J[2][6];
      for (int a = 0; a < 6; ++a) J[0][a] = Jp(0, a), J[1][a] = Jp(1, a);
      Accumulate(J, e0, e1, h, g);
    }
  }
  if (jacobian) {
    for (int a = 0; a < 6; ++a) {
      (*Jtr)[a] = g[a];
      for (int b = a; b < 6; ++b) (*JtJ)(a, b) = (*JtJ)(b, a) = h[a * 6 + b];
    }
  }
  *cost = sum;
  return true;
}

// Every ⌊n/m⌋-th index of n (about m of them, all if n < 2m).
std::vector<int> Spread(int n, int m) {
  const int stride = std::max(1, n / std::max(1, m));
  std::vector<int> idx;
  for (int k = 0; k < n; k += stride) idx.push_back(k);
  return idx;
}

// Rows of `m` listed in `idx`.
template <typename M>
M Rows(const M& m, const std::vector<int>& idx) {
  M out(idx.size(), m.cols());
  for (size_t k = 0; k < idx.size(); ++k) out.row(k) = m.row(idx[k]);
  return out;
}

// Homography H (3×3) with q ~ H·[p; 1] from ≥ 4 point pairs: normalised DLT with h₂₂ = 1 (safe
// after normalisation, where the plane's centroid maps to a finite image point).
bool Homography(const Eigen::Matrix<double, Eigen::Dynamic, 2>& p, const Normalized& q, Eigen::Matrix3d* H) {
  const Eigen::Index n = p.rows();
  auto normalizer = [](const Eigen::Matrix<double, Eigen::Dynamic, 2>& x) {
    const Eigen::RowVector2d mean = x.colwise().mean();
    const double spread = std::sqrt((x.rowwise() - mean).rowwise().squaredNorm().mean() / 2);
    Eigen::Matrix3d T = Eigen::Matrix3d::Identity();
    if (!(spread > 0)) return T;
    T(0, 0) = T(1, 1) = 1 / spread;
    T(0, 2) = -mean.x() / spread;
    T(1, 2) = -mean.y() / spread;
    return T;
  };
  const Eigen::Matrix3d Tp = normalizer(p), Tq = normalizer(q);
  // u = (h0 a + h1 b + h2) / (h6 a + h7 b + 1), likewise v: linear in h, with rows
  //   r1 = [a 1, 0 0 0, −u a],  r2 = [0 0 0, a 1, −v a]   (a = (a_x, a_y), q = (u, v)).
  // So AᵀA has two equal 3×3 blocks Σ [a 1]ᵀ[a 1], the corner Σ |q|² aᵀa, and the
  // couplings −Σ u [a 1]ᵀa and −Σ v [a 1]ᵀa: sums of a few monomials.
  double s_xx = 0, s_xy = 0, s_yy = 0, s_x = 0, s_y = 0;      // a_x², a_x a_y, a_y², a_x, a_y
  double w_xx = 0, w_xy = 0, w_yy = 0;                        // |q|² × the first three
  double u_xx = 0, u_xy = 0, u_yy = 0, u_x = 0, u_y = 0, u_1 = 0;  // u × a_x², …, u
  double v_xx = 0, v_xy = 0, v_yy = 0, v_x = 0, v_y = 0, v_1 = 0;
  double q_x = 0, q_y = 0;                                    // |q|² a_x, |q|² a_y
  for (Eigen::Index i = 0; i < n; ++i) {
    const double ax = Tp(0, 0) * p(i, 0) + Tp(0, 2), ay = Tp(1, 1) * p(i, 1) + Tp(1, 2);
    const double u = Tq(0, 0) * q(i, 0) + Tq(0, 2), v = Tq(1, 1) * q(i, 1) + Tq(1, 2);
    const double xx = ax * ax, xy = ax * ay, yy = ay * ay, qq = u * u + v * v;
    s_xx += xx, s_xy += xy, s_yy += yy, s_x += ax, s_y += ay;
    w_xx += qq * xx, w_xy += qq * xy, w_yy += qq * yy, q_x += qq * ax, q_y += qq * ay;
    u_xx += u * xx, u_xy += u * xy, u_yy += u * yy, u_x += u * ax, u_y += u * ay, u_1 += u;
    v_xx += v * xx, v_xy += v * xy, v_yy += v * yy, v_x += v * ax, v_y += v * ay, v_1 += v;
  }
  Eigen::Matrix<double, 8, 8> AtA = Eigen::Matrix<double, 8, 8>::Zero();
  const Eigen::Matrix3d S = (Eigen::Matrix3d() << s_xx, s_xy, s_x, s_xy, s_yy, s_y, s_x, s_y, double(n)).finished();
  AtA.block<3, 3>(0, 0) = S;
  AtA.block<3, 3>(3, 3) = S;
  AtA.block<2, 2>(6, 6) << w_xx, w_xy, w_xy, w_yy;
  AtA.block<2, 3>(6, 0) << -u_xx, -u_xy, -u_x, -u_xy, -u_yy, -u_y;
  AtA.block<2, 3>(6, 3) << -v_xx, -v_xy, -v_x, -v_xy, -v_yy, -v_y;
  Eigen::Matrix<double, 8, 1> Atb;
  Atb << u_x, u_y, u_1, v_x, v_y, v_1, -q_x, -q_y;
  const Eigen::LDLT<Eigen::Matrix<double, 8, 8>, Eigen::Lower> ldlt(AtA);
  if (ldlt.info() != Eigen::Success || !(ldlt.vectorD().minCoeff() > 1e-12 * ldlt.vectorD().maxCoeff())) return false;
  const Eigen::Matrix<double, 8, 1> h = ldlt.solve(Atb);
  Eigen::Matrix3d Hn;
  Hn << h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], 1;
  *H = Tq.inverse() * Hn * Tp;
  return H->allFinite();
}

// Translation that best fits normalised observations q of points X_P' = R·X (without t):
// (X' + t)_{x,y} − q·(X' + t)_z = 0, linear in t.
Eigen::Vector3d FitTranslation(const Eigen::Matrix3d& R, const Eigen::Matrix<double, Eigen::Dynamic, 3>& X, const Normalized& q) {
  // Normal equations of the rows M = [1 0 −q_x; 0 1 −q_y] with right-hand sides −(x' − q x'_z).
  double sx = 0, sy = 0, sqq = 0, b0 = 0, b1 = 0, b2 = 0;
  for (Eigen::Index i = 0; i < X.rows(); ++i) {
    const Eigen::Vector3d x = R * X.row(i).transpose();
    const double qx = q(i, 0), qy = q(i, 1);
    const double r0 = q(i, 0) * x.z() - x.x(), r1 = q(i, 1) * x.z() - x.y();
    sx += qx, sy += qy, sqq += qx * qx + qy * qy;
    b0 += r0, b1 += r1, b2 -= qx * r0 + qy * r1;
  }
  const double n = static_cast<double>(X.rows());
  const Eigen::Matrix3d A = (Eigen::Matrix3d() << n, 0, -sx, 0, n, -sy, -sx, -sy, sqq).finished();
  return A.ldlt().solve(Eigen::Vector3d(b0, b1, b2));
}

// Plane frame of points: origin at the centroid, z along the normal (smallest spread).
struct PlaneFrame {
  Eigen::Vector3d origin;
  Eigen::Matrix3d axes;  // columns: in-plane x, in-plane y, normal (det +1)
  Eigen::Vector3d spread;  // σ along the axes, descending
};

PlaneFrame FitPlane(const FieldPoints& X) {
  PlaneFrame f;
  f.origin = X.colwise().mean().transpose();
  Eigen::Matrix3d scatter = Eigen::Matrix3d::Zero();
  for (Eigen::Index i = 0; i < X.rows(); ++i) {
    const Eigen::Vector3d c = X.row(i).transpose() - f.origin;
    scatter.noalias() += c * c.transpose();
  }
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig;
  eig.computeDirect(scatter / std::max<Eigen::Index>(1, X.rows()));  // closed form for 3×3
  // Eigenvalues ascending: columns 2, 1 are the in-plane axes, 0 the normal.
  f.axes.col(0) = eig.eigenvectors().col(2);
  f.axes.col(1) = eig.eigenvectors().col(1);
  f.axes.col(2) = f.axes.col(0).cross(f.axes.col(1));
  const Eigen::Vector3d ev = eig.eigenvalues().cwiseMax(0);
  f.spread = Eigen::Vector3d(std::sqrt(ev[2]), std::sqrt(ev[1]), std::sqrt(ev[0]));
  return f;
}

// The two IPPE rotations (Collins & Bartoli 2014) from the Jacobian J of the homography at a
// plane point whose image is v = (p, q): R = R_v · [r̃₁ r̃₂ r̃₁×r̃₂] with the 2×2 block of
// A = B⁻¹J / γ completed to unit columns by ±b.
bool IppeRotations(const Eigen::Matrix2d& J, const Eigen::Vector2d& v, Eigen::Matrix3d* R1, Eigen::Matrix3d* R2) {
  const Eigen::Vector3d s = Eigen::Vector3d(v.x(), v.y(), 1).normalized();
  // R_v: a rotation taking the z axis to s.
  Eigen::Matrix3d Rv = Eigen::Quaterniond::FromTwoVectors(Eigen::Vector3d::UnitZ(), s).toRotationMatrix();
  Eigen::Matrix2d B;
  B << Rv(0, 0) - v.x() * Rv(2, 0), Rv(0, 1) - v.x() * Rv(2, 1), Rv(1, 0) - v.y() * Rv(2, 0), Rv(1, 1) - v.y() * Rv(2, 1);
  if (!(std::abs(B.determinant()) > 1e-300)) return false;
  const Eigen::Matrix2d A = B.inverse() * J;
  const Eigen::Matrix2d AtA = A * A.transpose();
  const double gamma2 = 0.5 * (AtA(0, 0) + AtA(1, 1) +
                               std::sqrt((AtA(0, 0) - AtA(1, 1)) * (AtA(0, 0) - AtA(1, 1)) + 4 * AtA(0, 1) * AtA(0, 1)));
  if (!(gamma2 > 1e-30)) return false;
  const Eigen::Matrix2d Rt = A / std::sqrt(gamma2);
  const double b0 = std::sqrt(std::max(0.0, 1 - Rt(0, 0) * Rt(0, 0) - Rt(1, 0) * Rt(1, 0)));
  double b1 = std::sqrt(std::max(0.0, 1 - Rt(0, 1) * Rt(0, 1) - Rt(1, 1) * Rt(1, 1)));
  if (-Rt(0, 0) * Rt(0, 1) - Rt(1, 0) * Rt(1, 1) < 0) b1 = -b1;
  for (int sign : {1, -1}) {
    const Eigen::Vector3d c0(Rt(0, 0), Rt(1, 0), sign * b0), c1(Rt(0, 1), Rt(1, 1), sign * b1);
    Eigen::Matrix3d M;
    M << c0, c1, c0.cross(c1);
    *(sign > 0 ? R1 : R2) = NearestRotation(Rv * M);
  }
  return true;
}

// Pose from a 3D DLT (≥ 6 points, not coplanar), normalised coordinates.
bool DltPose(const FieldPoints& X, const Normalized& q, Pose* world_from_camera) {
  const Eigen::Index n = X.rows();
  if (n < 6) return false;
  const Eigen::Vector3d mean = X.colwise().mean().transpose();
  const double spread = std::sqrt((X.rowwise() - mean.transpose()).rowwise().squaredNorm().mean() / 3);
  if (!(spread > 0)) return false;
  Eigen::Matrix<double, 12, 12> AtA = Eigen::Matrix<double, 12, 12>::Zero();
  for (Eigen::Index i = 0; i < n; ++i) {
    Eigen::Vector4d a;
    a << (X.row(i).transpose() - mean) / spread, 1;
    Eigen::Matrix<double, 12, 1> r1, r2;
    r1 << a, Eigen::Vector4d::Zero(), -q(i, 0) * a;
    r2 << Eigen::Vector4d::Zero(), a, -q(i, 1) * a;
    AtA.noalias() += r1 * r1.transpose() + r2 * r2.transpose();
  }
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 12, 12>> eig(AtA);
  if (eig.info() != Eigen::Success || !(eig.eigenvalues()[1] > 1e-10 * eig.eigenvalues()[11])) return false;
  const Eigen::Matrix<double, 12, 1> h = eig.eigenvectors().col(0);
  Eigen::Matrix<double, 3, 4> P;
  P << h.segment<4>(0).transpose(), h.segment<4>(4).transpose(), h.segment<4>(8).transpose();
  // Undo the normalisation X̃ = (X − mean)/spread:  P_W = [M/spread | p₄ − M·mean/spread].
  Eigen::Matrix3d M = P.leftCols<3>() / spread;
  Eigen::Vector3d p4 = P.col(3) - M * mean;
  if (M.determinant() < 0) M = -M, p4 = -p4;
  const double scale = std::cbrt(M.determinant());
  if (!(scale > 0)) return false;
  const Eigen::Matrix3d R_PW = NearestRotation(M / scale);
  const Eigen::Vector3d t_PW = p4 / scale;
  *world_from_camera = Pose(R_PW, t_PW).Inverse();
  return world_from_camera->t.allFinite();
}

// Per-point squared residuals (px²) at a pose; +inf for points that do not project.
void SquaredResiduals(const Camera& camera, const FieldPoints& world, const ImagePoints& image_px, const Pose& W_from_P,
                      Eigen::VectorXd* r2) {
  const Eigen::Matrix3d Rt = W_from_P.R.transpose();
  r2->resize(world.rows());
  for (Eigen::Index i = 0; i < world.rows(); ++i) {
    Eigen::Vector2d p;
    (*r2)[i] = camera.Project(Rt * (world.row(i).transpose() - W_from_P.t), &p)
                   ? (p - image_px.row(i).transpose()).squaredNorm()
                   : HUGE_VAL;
  }
}

// The covariance of (x, y, z, ω, φ, κ) from the normal matrix in (C, δθ_W):
// δθ_W = A·d(ω, φ, κ) with A = [e_x, Rx(ω)e_y, Rx(ω)Ry(φ)e_z].
Matrix6d OpkCovariance(const Matrix6d& cov_C_theta, const Eigen::Matrix3d& R) {
  const Eigen::Vector3d opk = OpkFromRotation(R);
  const Eigen::Matrix3d Rx = Eigen::AngleAxisd(opk[0], Eigen::Vector3d::UnitX()).toRotationMatrix();
  const Eigen::Matrix3d Ry = Eigen::AngleAxisd(opk[1], Eigen::Vector3d::UnitY()).toRotationMatrix();
  Eigen::Matrix3d A;
  A << Eigen::Vector3d::UnitX(), Rx * Eigen::Vector3d::UnitY(), Rx * Ry * Eigen::Vector3d::UnitZ();
  Matrix6d T = Matrix6d::Identity();
  T.bottomRightCorner<3, 3>() = A.inverse();
  return T * cov_C_theta * T.transpose();
}

double RotationAngle(const Eigen::Matrix3d& a, const Eigen::Matrix3d& b) {
  return RotationVectorFromRotation(a.transpose() * b).norm();
}

// Matches in order: the code IDs first, then plain dots added by projection.
struct Correspondences {
  std::vector<int> detection;  // index into the detections
  std::vector<int> field;      // index into the field
};

}  // namespace

// ---- Levenberg–Marquardt ----

bool ProjectWorldPoint(const Camera& camera, const Eigen::Vector3d& X_W, const Eigen::Matrix3d& R, const Eigen::Vector3d& C,
                       Eigen::Vector2d* px, Eigen::Matrix<double, 2, 6>* d_pose) {
  const Eigen::Vector3d d = X_W - C;
  const Eigen::Vector3d X = R.transpose() * d;
  if (!(X.z() > 0)) return false;
  const double iz = 1.0 / X.z();
  const Eigen::Vector2d xn(X.x() * iz, X.y() * iz);
  Eigen::Matrix2d d_xn;
  if (!camera.PixelFromNormalized(xn, px, d_pose ? &d_xn : nullptr)) return false;
  if (d_pose) {
    // X_P = Rᵀ(X_W − C), xn = (X/Z, Y/Z):  ∂xn/∂C = −[1 0 −x; 0 1 −y]·Rᵀ/Z, and with
    // R ← exp(δθ)·R, ∂X_P/∂δθ = Rᵀ[d]×, so each row g of G = ∂px/∂X_W gives g·[d]× = (g × d)ᵀ.
    Eigen::Matrix<double, 2, 3> A;
    A.row(0) = iz * (R.col(0) - xn.x() * R.col(2)).transpose();
    A.row(1) = iz * (R.col(1) - xn.y() * R.col(2)).transpose();
    const Eigen::Matrix<double, 2, 3> G = d_xn * A;
    d_pose->leftCols<3>() = -G;
    d_pose->block<1, 3>(0, 3) = G.row(0).cross(d.transpose());
    d_pose->block<1, 3>(1, 3) = G.row(1).cross(d.transpose());
  }
  return true;
}

namespace {

bool Near(const Pose& a, const Pose& b, double tolerance, double scale) {
  return (a.t - b.t).norm() <= tolerance * scale && RotationVectorFromRotation(a.R.transpose() * b.R).norm() <= tolerance;
}

// Levenberg–Marquardt from `start` until a (nearly undamped) step is below `tolerance` of the
// distance and `tolerance` rad, or it comes within `same_tolerance` of a known solution.
RefineResult Levenberg(const Camera& camera, const FieldPoints& world, const ImagePoints& image_px, const Pose& start,
                       int max_iterations, double tolerance, const std::vector<RefineResult>* known, double same_tolerance,
                       double lambda = 1e-4) {
  RefineResult out;
  out.world_from_camera = start;
  Eigen::Matrix3d R = start.R;
  Eigen::Vector3d C = start.t;
  double cost;
  Matrix6d JtJ;
  Vector6d Jtr;
  if (!Evaluate(camera, world, image_px, R, C, &cost, &JtJ, &Jtr)) {
    out.in_front = false;
    for (Eigen::Index i = 0; i < world.rows() && !out.beyond_fold; ++i)
      out.beyond_fold = BeyondFold(camera, world.row(i).transpose(), R, C);
    out.cost = HUGE_VAL;
    return out;
  }
  const double scale = std::max(1.0, (world.colwise().mean().transpose() - C).norm());
  while (out.iterations < max_iterations) {
    Matrix6d A = JtJ;
    A.diagonal() += lambda * JtJ.diagonal().cwiseMax(1e-12);
    // Damped, A is positive definite unless JᵀJ is degenerate: Cholesky, else LDLT.
    const Eigen::LLT<Matrix6d> llt(A);
    const Vector6d step = llt.info() == Eigen::Success ? Vector6d(-llt.solve(Jtr)) : Vector6d(-A.ldlt().solve(Jtr));
    if (!step.allFinite()) break;
    // A (nearly undamped) step this small (1e-9: 1 nm at 1 m) is far below any σ: converged
    // here, without spending an evaluation on it.
    if (lambda < 1e-2 && step.head<3>().norm() < tolerance * scale && step.tail<3>().norm() < tolerance) {
      out.converged = true;
      break;
    }
    const Eigen::Vector3d C_try = C + step.head<3>();
    const Eigen::Matrix3d R_try = RotationFromRotationVector(step.tail<3>()) * R;
    double cost_try;
    Matrix6d JtJ_try;
    Vector6d Jtr_try;
    if (Evaluate(camera, world, image_px, R_try, C_try, &cost_try, &JtJ_try, &Jtr_try) && cost_try <= cost) {
      const bool small_gain = cost - cost_try <= 1e-14 * cost;
      R = R_try, C = C_try, cost = cost_try, JtJ = JtJ_try, Jtr = Jtr_try;
      lambda = std::max(lambda / 10, 1e-12);
      ++out.iterations;
      if (small_gain || cost < 1e-30) {
        out.converged = true;
        break;
      }
      if (known) {
        for (size_t k = 0; k < known->size() && out.same_as < 0; ++k)
          if (Near((*known)[k].world_from_camera, Pose(R, C), same_tolerance, scale)) out.same_as = static_cast<int>(k);
        if (out.same_as >= 0) break;
      }
    } else if ((lambda *= 10) > 1e12) {
      // No decrease possible from here: a minimum to numerical precision if the gradient vanishes.
      out.converged = Jtr.norm() <= 1e-9 * std::max(1.0, std::sqrt(cost)) * std::sqrt(JtJ.diagonal().maxCoeff());
      break;
    }
  }
  out.world_from_camera = Pose(R, C);
  out.cost = cost;
  out.normal = JtJ;
  return out;
}

}  // namespace

void RefineOptions::Check() const {
  PHOTOPOSE_CHECK(max_iterations >= 1, "max_iterations must be >= 1");
  PHOTOPOSE_CHECK(coarse_points == 0 || coarse_points >= 6, "coarse_points must be 0 or >= 6");
  PHOTOPOSE_CHECK(same_tolerance >= 0, "same_tolerance must be >= 0");
}

constexpr double kFinalTolerance = 1e-9, kCoarseTolerance = 1e-5;

RefineResult RefinePose(const Camera& camera, const FieldPoints& world, const ImagePoints& image_px, const Pose& start,
                        const RefineOptions& opt) {
  opt.Check();
  Pose from = start;
  int coarse_iterations = 0;
  const Eigen::Index n = world.rows();
  if (opt.coarse_points > 0 && n >= 2 * opt.coarse_points) {
    // Far from the solution the step hardly depends on how many points there are: iterate on
    // an evenly spread subset to 1e-5 (about σ of such a subset), then finish on all points.
    const std::vector<int> subset = Spread(static_cast<int>(n), opt.coarse_points);
    const FieldPoints w = Rows(world, subset);
    const ImagePoints p = Rows(image_px, subset);
    // The same minimum of the same subset leads to the same solution: no need to go on.
    std::vector<RefineResult> coarse_known;
    std::vector<int> coarse_index;
    for (size_t k = 0; opt.known && k < opt.known->size(); ++k) {
      if (!(*opt.known)[k].has_coarse) continue;
      coarse_known.emplace_back().world_from_camera = (*opt.known)[k].coarse_pose;
      coarse_index.push_back(static_cast<int>(k));
    }
    RefineResult coarse = Levenberg(camera, w, p, start, opt.max_iterations, kCoarseTolerance,
                                    coarse_known.empty() ? nullptr : &coarse_known, 10 * opt.same_tolerance);
    if (coarse.same_as >= 0) {
      coarse.same_as = coarse_index[coarse.same_as];
      return coarse;
    }
    if (coarse.in_front && coarse.converged) from = coarse.world_from_camera, coarse_iterations = coarse.iterations;
  }
  // From the subset's minimum the remaining step is small and nearly Gauss–Newton: hardly
  // damped (the damping would slow the weakly determined directions), raised if it fails.
  RefineResult r = Levenberg(camera, world, image_px, from, opt.max_iterations, kFinalTolerance, opt.known,
                             opt.same_tolerance, coarse_iterations > 0 ? 1e-8 : 1e-4);
  if (!r.in_front && coarse_iterations > 0) {  // the subset's pose puts other points behind: start over
    r = Levenberg(camera, world, image_px, start, opt.max_iterations, kFinalTolerance, opt.known, opt.same_tolerance);
  } else if (coarse_iterations > 0) {
    r.iterations += coarse_iterations;
    r.has_coarse = true, r.coarse_pose = from;
  }
  return r;
}

RefineResult RefinePose(const Camera& camera, const FieldPoints& world, const ImagePoints& image_px, const Pose& start,
                        int max_iterations) {
  RefineOptions opt;
  opt.max_iterations = max_iterations;
  return RefinePose(camera, world, image_px, start, opt);
}

// ---- initial values ----

namespace {

std::vector<Pose> PlanarPosesIn(const PlaneFrame& plane, const FieldPoints& world, const Normalized& q) {
  std::vector<Pose> poses;
  if (world.rows() < 4) return poses;
  const Eigen::Matrix<double, Eigen::Dynamic, 3> local =
      (world.rowwise() - plane.origin.transpose()) * plane.axes;  // plane coordinates
  Eigen::Matrix<double, Eigen::Dynamic, 2> xy = local.leftCols<2>();
  Eigen::Matrix3d H;
  if (!Homography(xy, q, &H)) return poses;
  // Image of the plane origin and the homography's Jacobian there.
  if (!(std::abs(H(2, 2)) > 1e-300)) return poses;
  const Eigen::Vector2d v(H(0, 2) / H(2, 2), H(1, 2) / H(2, 2));
  Eigen::Matrix2d J;
  J << H(0, 0) - H(2, 0) * v.x(), H(0, 1) - H(2, 1) * v.x(), H(1, 0) - H(2, 0) * v.y(), H(1, 1) - H(2, 1) * v.y();
  J /= H(2, 2);
  Eigen::Matrix3d R1, R2;
  if (!IppeRotations(J, v, &R1, &R2)) return poses;
  Eigen::Matrix<double, Eigen::Dynamic, 3> flat = local;
  flat.col(2).setZero();
  for (const Eigen::Matrix3d& R_P_plane : {R1, R2}) {
    const Eigen::Vector3d t = FitTranslation(R_P_plane, flat, q);
    // X_P = R (Eᵀ(X_W − o)) + t.
    const Eigen::Matrix3d R_PW = R_P_plane * plane.axes.transpose();
    const Pose camera_from_world(R_PW, t - R_PW * plane.origin);
    if (camera_from_world.t.allFinite()) poses.push_back(camera_from_world.Inverse());
  }
  return poses;
}

}  // namespace

std::vector<Pose> PlanarPoses(const FieldPoints& world, const Eigen::Matrix<double, Eigen::Dynamic, 2>& q) {
  return world.rows() < 4 ? std::vector<Pose>() : PlanarPosesIn(FitPlane(world), world, q);
}

// ---- the solver ----

namespace {

// Coarse start for the refinements inside Resect (RefineOptions::coarse_points).
constexpr int kCoarsePoints = 15;

struct Solver {
  const Camera& camera;
  const ResectionOptions& opt;
  FieldPoints world;   // matched field points
  ImagePoints px;      // their detections
  Normalized xn;       // undistorted detections (NaN where undistortion fails), see Normalize
  std::vector<int64_t> ids;
  bool planar_minimal = true;  // IPPE-4 samples (near-planar) or DLT-6

  // Undistorts the detections that have none yet (only the initial values need them).
  void Normalize() {
    const Eigen::Index done = xn.rows();
    xn.conservativeResize(px.rows(), 2);
    for (Eigen::Index k = done; k < px.rows(); ++k) {
      Eigen::Vector2d q;
      if (!camera.NormalizedFromPixel(px.row(k).transpose(), &q)) q.setConstant(NAN);
      xn.row(k) = q.transpose();
    }
  }

  RefineResult Refine(const FieldPoints& w, const ImagePoints& p, const Pose& start,
                      const std::vector<RefineResult>* known = nullptr) const {
    RefineOptions o;
    o.max_iterations = opt.max_iterations;
    o.coarse_points = kCoarsePoints;
    o.known = known;
    return RefinePose(camera, w, p, start, o);
  }

  // MSAC score of a pose over all matches; inliers listed.
  double Score(const Pose& pose, std::vector<int>* inliers) const {
    Eigen::VectorXd r2;
    SquaredResiduals(camera, world, px, pose, &r2);
    const double t2 = opt.outlier_threshold_px * opt.outlier_threshold_px;
    double score = 0;
    inliers->clear();
    for (Eigen::Index i = 0; i < r2.size(); ++i) {
      if (r2[i] < t2) inliers->push_back(static_cast<int>(i));
      score += std::min(r2[i], t2);
    }
    return score;
  }

  // Poses from a sample, each polished on the sample by a few Gauss–Newton steps.
  std::vector<Pose> Hypotheses(const std::vector<int>& sample) const {
    const FieldPoints w = Rows(world, sample);
    const ImagePoints p = Rows(px, sample);
    const Normalized q = Rows(xn, sample);
    std::vector<Pose> starts;
    if (!q.allFinite()) return starts;
    if (planar_minimal) {
      starts = PlanarPoses(w, q);
    } else {
      Pose pose;
      if (DltPose(w, q, &pose)) starts.push_back(pose);
    }
    std::vector<Pose> out;
    for (const Pose& s : starts) {
      const RefineResult r = RefinePose(camera, w, p, s, 6);
      if (r.in_front && std::isfinite(r.cost)) out.push_back(r.world_from_camera);
    }
    return out;
  }

  // RANSAC over minimal samples with adaptive termination; the best pose and its inliers.
  bool Ransac(Pose* best_pose, std::vector<int>* best_inliers, int* iterations) const {
    const int n = static_cast<int>(world.rows());
    const int s = planar_minimal ? 4 : 6;
    if (n < s) return false;
    std::mt19937 rng(opt.ransac_seed);
    double best_score = HUGE_VAL;
    int needed = opt.ransac_max_iterations;
    std::vector<int> sample(s), inliers;
    int it = 0;
    for (; it < std::min(needed, opt.ransac_max_iterations); ++it) {
      for (int k = 0; k < s; ++k) {  // distinct indices
        int j;
        do {
          j = std::uniform_int_distribution<int>(0, n - 1)(rng);
        } while (std::find(sample.begin(), sample.begin() + k, j) != sample.begin() + k);
        sample[k] = j;
      }
      for (const Pose& pose : Hypotheses(sample)) {
        const double score = Score(pose, &inliers);
        if (score < best_score && static_cast<int>(inliers.size()) >= s) {
          best_score = score, *best_pose = pose, *best_inliers = inliers;
          const double w = static_cast<double>(inliers.size()) / n;
          const double miss = 1 - std::pow(w, s);
          needed = miss <= 1e-12 ? 1 : static_cast<int>(std::ceil(std::log(1 - opt.ransac_confidence) / std::log(miss)));
        }
      }
    }
    *iterations = it;
    return std::isfinite(best_score);
  }

  // Alternates LM on the inliers with re-classifying every match at the threshold, until the
  // inlier set is stable (at most 6 rounds). Returns the refinement on the final inliers.
  RefineResult Consolidate(const Pose& start, std::vector<int>* inliers, int* lm_iterations) const {
    RefineResult r;
    r.world_from_camera = start;
    auto refine = [&] {
      if (static_cast<Eigen::Index>(inliers->size()) == world.rows())
        r = Refine(world, px, r.world_from_camera);
      else
        r = Refine(Rows(world, *inliers), Rows(px, *inliers), r.world_from_camera);
      *lm_iterations += r.iterations;
    };
    for (int round = 0; round < 6; ++round) {
      if (static_cast<int>(inliers->size()) < 4) return r;
      refine();
      if (!r.in_front) return r;
      std::vector<int> next;
      Score(r.world_from_camera, &next);
      if (next == *inliers) return r;
      *inliers = std::move(next);
    }
    if (static_cast<int>(inliers->size()) >= 4) refine();
    return r;
  }
};

// Sorted (id, index) pairs and a lookup in them: -1 if absent.
using IdIndex = std::vector<std::pair<int64_t, int>>;
int Find(const IdIndex& index, int64_t id) {
  auto it = std::lower_bound(index.begin(), index.end(), std::make_pair(id, std::numeric_limits<int>::min()));
  return it != index.end() && it->first == id ? it->second : -1;
}

}  // namespace

ResectionResult Resect(const Eigen::Ref<const Eigen::Matrix<int64_t, Eigen::Dynamic, 1>>& ids,
                       const Eigen::Ref<const ImagePoints>& image_px, const Camera& camera,
                       const Eigen::Ref<const Eigen::Matrix<int64_t, Eigen::Dynamic, 1>>& field_ids,
                       const Eigen::Ref<const FieldPoints>& field_xyz, const std::optional<Pose>& prior,
                       const ResectionOptions& opt) {
  opt.Check();
  camera.Check();
  PHOTOPOSE_CHECK(ids.size() == image_px.rows(), "ids and image points differ in length: ", ids.size(), " vs ",
                  image_px.rows());
  PHOTOPOSE_CHECK(field_ids.size() == field_xyz.rows(), "field ids and points differ in length");
  PHOTOPOSE_CHECK(image_px.allFinite() && field_xyz.allFinite(), "image or field points are not finite");
  ResectionResult res;
  ResectionSummary& sum = res.summary;

  IdIndex field_index(field_ids.size());
  for (Eigen::Index i = 0; i < field_ids.size(); ++i) field_index[i] = {field_ids[i], static_cast<int>(i)};
  std::sort(field_index.begin(), field_index.end());
  for (size_t i = 1; i < field_index.size(); ++i)
    PHOTOPOSE_CHECK(field_index[i].first != field_index[i - 1].first, "duplicate field id ", field_index[i].first);
  // Correspondences by code ID, in the order of the detections; an ID seen twice in the image
  // is not trusted at all.
  std::vector<int64_t> seen;
  for (Eigen::Index i = 0; i < ids.size(); ++i)
    if (ids[i] >= 0) seen.push_back(ids[i]);
  std::sort(seen.begin(), seen.end());
  Correspondences corr;
  std::vector<bool> field_used(field_ids.size(), false);
  int n_plain_detections = 0;
  for (Eigen::Index i = 0; i < ids.size(); ++i) {
    if (ids[i] < 0) {
      ++n_plain_detections;
      continue;
    }
    const int f = Find(field_index, ids[i]);
    const auto run = std::equal_range(seen.begin(), seen.end(), ids[i]);
    if (f < 0) {
      ++sum.n_unknown_ids;
    } else if (run.second - run.first > 1) {
      if (std::find(sum.duplicate_ids.begin(), sum.duplicate_ids.end(), ids[i]) == sum.duplicate_ids.end())
        sum.duplicate_ids.push_back(ids[i]);
    } else {
      corr.detection.push_back(static_cast<int>(i));
      corr.field.push_back(f);
      field_used[f] = true;
    }
  }
  sum.n_id_matches = static_cast<int>(corr.detection.size());

  auto refuse = [&](std::string reason) {
    res.ok = false;
    res.reason = std::move(reason);
    return res;
  };

  Solver solver{camera, opt, {}, {}, Normalized(0, 2), {}};
  // Appends the correspondences not in the solver yet.
  auto extend = [&]() {
    const Eigen::Index old = solver.world.rows(), n = static_cast<Eigen::Index>(corr.detection.size());
    solver.world.conservativeResize(n, 3);
    solver.px.conservativeResize(n, 2);
    for (Eigen::Index k = old; k < n; ++k) {
      solver.world.row(k) = field_xyz.row(corr.field[k]);
      solver.px.row(k) = image_px.row(corr.detection[k]);
      solver.ids.push_back(field_ids[corr.field[k]]);
    }
  };
  extend();

  // Fewer codes than min_points: only plain dots matched at a prior can make up the rest.
  const bool plain_at_prior = sum.n_id_matches < opt.min_points && prior && opt.match_plain && n_plain_detections > 0;
  if (sum.n_id_matches < opt.min_points && !plain_at_prior)
    return refuse(internal::Concat("too few targets: ", sum.n_id_matches, " detected code(s) in the field, need ",
                                   opt.min_points,
                                   n_plain_detections > 0 && opt.match_plain ? " (plain dots are matched only from a prior pose)" : ""));
  if (plain_at_prior && sum.n_id_matches < opt.min_coded_with_prior)
    return refuse(internal::Concat("too few targets: ", sum.n_id_matches, " detected code(s) in the field; plain dots are "
                                   "matched at a prior only with at least ", opt.min_coded_with_prior));
  const PlaneFrame plane = FitPlane(solver.world);
  solver.planar_minimal = plane.spread[2] < 0.1 * plane.spread[0];

  // Plain dots: project the field's unused targets at a pose and accept unique, mutual nearest
  // matches. Returns how many were added.
  std::vector<bool> detection_used(ids.size(), false);  // plain dots matched by an earlier call
  auto match_plain = [&](const Pose& pose) {
    const Eigen::Matrix3d Rt = pose.R.transpose();
    std::vector<int> cand_field;
    std::vector<Eigen::Vector2d> cand_px;
    for (Eigen::Index f = 0; f < field_ids.size(); ++f) {
      if (field_used[f]) continue;
      Eigen::Vector2d p;
      if (camera.Project(Rt * (field_xyz.row(f).transpose() - pose.t), &p) && p.x() > -10 && p.y() > -10 &&
          p.x() < camera.width() + 10 && p.y() < camera.height() + 10) {
        cand_field.push_back(static_cast<int>(f));
        cand_px.push_back(p);
      }
    }
    std::vector<int> plain_det;
    for (Eigen::Index i = 0; i < ids.size(); ++i)
      if (ids[i] < 0 && !detection_used[i]) plain_det.push_back(static_cast<int>(i));
    const double gate = opt.plain_gate_px, far = opt.plain_gate_px * opt.plain_ambiguity_ratio;
    // Nearest and second-nearest in both directions.
    const int nc = static_cast<int>(cand_px.size()), nd = static_cast<int>(plain_det.size());
    std::vector<int> best_for_cand(nc, -1);
    std::vector<double> d1c(nc, HUGE_VAL), d2c(nc, HUGE_VAL);
    std::vector<int> best_for_det(nd, -1);
    std::vector<double> d1d(nd, HUGE_VAL), d2d(nd, HUGE_VAL);
    for (int a = 0; a < nd; ++a) {
      const Eigen::Vector2d m = image_px.row(plain_det[a]).transpose();
      for (int b = 0; b < nc; ++b) {
        const double d = (cand_px[b] - m).norm();
        if (d < d1d[a]) d2d[a] = d1d[a], d1d[a] = d, best_for_det[a] = b;
        else if (d < d2d[a]) d2d[a] = d;
        if (d < d1c[b]) d2c[b] = d1c[b], d1c[b] = d, best_for_cand[b] = a;
        else if (d < d2c[b]) d2c[b] = d;
      }
    }
    int added = 0;
    for (int a = 0; a < nd; ++a) {
      const int b = best_for_det[a];
      if (b < 0 || best_for_cand[b] != a || d1d[a] > gate || d2d[a] < far || d2c[b] < far) continue;
      corr.detection.push_back(plain_det[a]);
      corr.field.push_back(cand_field[b]);
      detection_used[plain_det[a]] = field_used[cand_field[b]] = true;
      ++added;
    }
    sum.n_plain_matches += added;
    if (added > 0) extend();
    return added;
  };

  // A first pose and its inliers: from the prior if it leads to a consistent solution; else
  // directly from all matches (IPPE or DLT, refined) if every match agrees; else by RANSAC.
  // Other local minima found on the way are kept for the ambiguity check below.
  std::vector<int> inliers, all(sum.n_id_matches);
  for (int k = 0; k < sum.n_id_matches; ++k) all[k] = k;
  RefineResult refined;
  std::vector<RefineResult> other_minima;  // refined on all ID matches (direct start)
  auto consistent = [&](const RefineResult& r, const std::vector<int>& in) {
    return r.in_front && r.converged && static_cast<int>(in.size()) >= opt.min_points &&
           in.size() >= opt.min_inlier_fraction * sum.n_id_matches;
  };
  bool have = false, direct = false;
  if (plain_at_prior) {
    // The codes alone cannot give a pose: refine the prior on them (if they agree with it, a
    // better place to project the plain dots from), match the plain dots, refine on all and
    // match again from there. The gates below decide.
    inliers = all;
    RefineResult on_codes = solver.Consolidate(*prior, &inliers, &sum.lm_iterations);
    const Pose from = on_codes.in_front && on_codes.converged && inliers == all ? on_codes.world_from_camera : *prior;
    refined.world_from_camera = from;
    inliers = all;
    for (int round = 0; round < 2; ++round) {
      const int before = static_cast<int>(corr.detection.size());
      if (match_plain(refined.world_from_camera) == 0) break;
      for (int k = before; k < static_cast<int>(corr.detection.size()); ++k) inliers.push_back(k);
      refined = solver.Consolidate(refined.world_from_camera, &inliers, &sum.lm_iterations);
      if (!refined.in_front) break;
    }
    sum.init = "prior";
    have = true;
  } else if (prior) {
    inliers = all;
    refined = solver.Consolidate(*prior, &inliers, &sum.lm_iterations);
    have = consistent(refined, inliers);
    if (have) sum.init = "prior";
  }
  if (!have) {
    solver.Normalize();
    // Such points fail scoring anyway; zero keeps the linear solvers finite.
    Normalized xn0 = solver.xn;
    for (Eigen::Index k = 0; k < xn0.rows(); ++k)
      if (!xn0.row(k).allFinite()) xn0.row(k).setZero();
    std::vector<std::pair<Pose, const char*>> starts;
    Pose dlt;
    if (!solver.planar_minimal && DltPose(solver.world, xn0, &dlt)) starts.push_back({dlt, "dlt"});
    for (const Pose& start : PlanarPosesIn(plane, solver.world, xn0)) starts.push_back({start, "ippe"});
    // The start that fits best first (judged on every few points); later ones stop when they
    // run into a minimum found.
    const std::vector<int> probe = Spread(static_cast<int>(solver.world.rows()), kCoarsePoints);
    const FieldPoints probe_world = Rows(solver.world, probe);
    const ImagePoints probe_px = Rows(solver.px, probe);
    std::vector<double> start_cost(starts.size(), HUGE_VAL);
    for (size_t k = 0; k < starts.size(); ++k)
      Evaluate(camera, probe_world, probe_px, starts[k].first.R, starts[k].first.t, &start_cost[k], nullptr, nullptr);
    std::vector<size_t> order(starts.size());
    for (size_t k = 0; k < order.size(); ++k) order[k] = k;
    std::sort(order.begin(), order.end(), [&](size_t a, size_t b) { return start_cost[a] < start_cost[b]; });
    std::vector<RefineResult> minima;
    std::vector<const char*> from;
    for (size_t k : order) {
      const RefineResult r = solver.Refine(solver.world, solver.px, starts[k].first, &minima);
      sum.lm_iterations += r.iterations;
      if (r.same_as >= 0 || !r.in_front || !r.converged) continue;
      minima.push_back(r), from.push_back(starts[k].second);
    }
    size_t best = 0;
    for (size_t k = 1; k < minima.size(); ++k)
      if (minima[k].cost < minima[best].cost) best = k;
    std::vector<int> agree;
    if (!minima.empty() && (solver.Score(minima[best].world_from_camera, &agree), agree.size() == all.size())) {
      have = direct = true, refined = minima[best], inliers = all, sum.init = from[best];
      for (size_t k = 0; k < minima.size(); ++k)
        if (k != best) other_minima.push_back(minima[k]);
    }
  }
  if (!have) {
    Pose start;
    if (!solver.Ransac(&start, &inliers, &sum.ransac_iterations))
      return refuse("no initial pose: no sample of the matched targets gives a pose in front of the camera");
    refined = solver.Consolidate(start, &inliers, &sum.lm_iterations);
    sum.init = "ransac";
  }

  // Plain dots at the first pose (with enough codes for it).
  if (!plain_at_prior && opt.match_plain && refined.in_front && static_cast<int>(inliers.size()) >= opt.min_points &&
      n_plain_detections > 0 && match_plain(refined.world_from_camera) > 0) {
    for (int k = sum.n_id_matches; k < static_cast<int>(corr.detection.size()); ++k) inliers.push_back(k);
    refined = solver.Consolidate(refined.world_from_camera, &inliers, &sum.lm_iterations);
  }

  // The result as measured, then the gates.
  const int n = static_cast<int>(inliers.size());
  int id_inliers = 0;
  for (int k : inliers) id_inliers += k < sum.n_id_matches;
  res.world_from_camera = refined.world_from_camera;
  res.n_points = n;
  std::vector<bool> is_inlier(corr.detection.size(), false);
  for (int k : inliers) is_inlier[k] = true;
  for (size_t k = 0; k < corr.detection.size(); ++k) {
    (is_inlier[k] ? res.used_ids : res.outlier_ids).push_back(solver.ids[k]);
    if (!is_inlier[k])
      sum.n_beyond_fold += BeyondFold(camera, solver.world.row(k).transpose(), refined.world_from_camera.R,
                                      refined.world_from_camera.t);
  }
  const std::string fold_note =
      sum.n_beyond_fold > 0 ? internal::Concat("; ", sum.n_beyond_fold, " matched target(s) lie beyond the lens "
                                               "distortion's fold there (no valid image point)")
                            : std::string();
  const bool all_used = n == static_cast<int>(corr.detection.size());
  const FieldPoints w = all_used ? solver.world : Rows(solver.world, inliers);
  const ImagePoints p = all_used ? solver.px : Rows(solver.px, inliers);
  res.residuals_px.resize(n, 2);
  if (refined.in_front) {
    const Eigen::Matrix3d Rt = refined.world_from_camera.R.transpose();
    for (int k = 0; k < n; ++k) {
      Eigen::Vector2d q;
      camera.Project(Rt * (w.row(k).transpose() - refined.world_from_camera.t), &q);
      res.residuals_px.row(k) = p.row(k) - q.transpose();
    }
    res.rms_px = n > 0 ? std::sqrt(refined.cost / n) : 0;
  }

  if (n < opt.min_points)
    return refuse(internal::Concat("too few targets: ", n, " consistent, need ", opt.min_points,
                                   plain_at_prior ? internal::Concat(" (", sum.n_id_matches, " code(s) and ",
                                                                     sum.n_plain_matches, " plain dot(s) matched at the prior)")
                                                  : std::string(),
                                   fold_note));
  if (refined.beyond_fold) return refuse("the solution puts targets beyond the lens distortion's fold (no valid image point)");
  if (!refined.in_front) return refuse("the solution puts targets behind the camera");
  if (!refined.converged) return refuse("the pose refinement did not converge");
  if (id_inliers < opt.min_inlier_fraction * sum.n_id_matches || (plain_at_prior && id_inliers < opt.min_coded_with_prior))
    return refuse(internal::Concat("only ", id_inliers, " of ", sum.n_id_matches,
                                   " ID-matched targets agree on one pose (wrong field, wrong IDs or a wrong prior?)"));

  // Geometry of the used image points: a line, or a small patch of the image.
  {
    const Eigen::RowVector2d mean = p.colwise().mean();
    const ImagePoints c = p.rowwise() - mean;
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> eig;
    eig.computeDirect(c.transpose() * c, Eigen::EigenvaluesOnly);
    sum.line_ratio = std::sqrt(std::max(0.0, eig.eigenvalues()[0]) / std::max(1e-300, eig.eigenvalues()[1]));
    const Eigen::RowVector2d lo = p.colwise().minCoeff(), hi = p.colwise().maxCoeff();
    sum.coverage = (hi - lo).prod() / (static_cast<double>(camera.width()) * camera.height());
  }
  // Covariance: s² (JᵀJ)⁻¹ in (C, δθ_W), then in (x, y, z, ω, φ, κ).
  const double dof = 2.0 * n - 6;
  const double s2 = std::max(refined.cost / dof, opt.min_sigma_px * opt.min_sigma_px);
  const Vector6d d = refined.normal.diagonal().cwiseMax(1e-300).cwiseSqrt().cwiseInverse();
  const Matrix6d corr_normal = d.asDiagonal() * refined.normal * d.asDiagonal();
  Eigen::SelfAdjointEigenSolver<Matrix6d> eig(corr_normal, Eigen::EigenvaluesOnly);
  sum.condition = eig.eigenvalues()[0] > 0 ? eig.eigenvalues()[5] / eig.eigenvalues()[0] : HUGE_VAL;
  Matrix6d cov_C_theta = Matrix6d::Zero();
  if (std::isfinite(sum.condition)) {
    cov_C_theta = s2 * d.asDiagonal() * corr_normal.inverse() * d.asDiagonal();
    res.covariance = OpkCovariance(cov_C_theta, refined.world_from_camera.R);
    res.sigma = res.covariance.diagonal().cwiseMax(0).cwiseSqrt();
  }

  // A second minimum: other local minima, or both planar (IPPE) solutions from the used points,
  // refined on the used points; a distinct one that fits nearly as well means the data cannot
  // tell the (mirror) poses apart. The IPPE start nearest the solution (< 2°) is its own
  // basin and is skipped; a refinement that runs into the solution is not distinct either.
  {
    // Minima of the direct start are still minima for the used points if those did not change.
    std::vector<RefineResult> alternatives;
    std::vector<Pose> starts;
    for (const RefineResult& m : other_minima) {
      if (sum.n_plain_matches == 0 && n == sum.n_id_matches) alternatives.push_back(m);
      else starts.push_back(m.world_from_camera);
    }
    if (!direct) {
      solver.Normalize();
      const Normalized q = Rows(solver.xn, inliers);
      std::vector<Pose> ippe = q.allFinite() ? PlanarPoses(w, q) : std::vector<Pose>();
      auto angle_to_best = [&](const Pose& a) { return RotationAngle(a.R, refined.world_from_camera.R); };
      std::sort(ippe.begin(), ippe.end(), [&](const Pose& a, const Pose& b) { return angle_to_best(a) < angle_to_best(b); });
      if (!ippe.empty() && angle_to_best(ippe[0]) < RadFromDeg(2)) ippe.erase(ippe.begin());
      starts.insert(starts.end(), ippe.begin(), ippe.end());
    }
    // `refined` came from the same points, in the same order (Consolidate, or all matches).
    const std::vector<RefineResult> solution = {refined};
    for (const Pose& start : starts) {
      const RefineResult a = solver.Refine(w, p, start, &solution);
      if (a.same_as < 0) alternatives.push_back(a);
    }
    const double dist = std::max(1.0, (w.colwise().mean().transpose() - refined.world_from_camera.t).norm());
    for (const RefineResult& a : alternatives) {
      const bool distinct = (a.world_from_camera.t - refined.world_from_camera.t).norm() > 1e-5 * dist ||
                            RotationAngle(a.world_from_camera.R, refined.world_from_camera.R) > 1e-5;
      if (!a.in_front || !std::isfinite(a.cost) || !distinct) continue;
      const double rms = std::sqrt(a.cost / n);
      if (sum.second_minimum_rms_px == 0 || rms < sum.second_minimum_rms_px) sum.second_minimum_rms_px = rms;
      if (a.cost < refined.cost) {
        // The minimum found is not the global one: refuse rather than pick silently.
        return refuse(internal::Concat("ambiguous pose: a different solution fits better (rms ", rms, " px vs ",
                                       res.rms_px, " px)"));
      }
    }
    if (sum.second_minimum_rms_px > 0 && sum.second_minimum_rms_px < opt.ambiguity_rms_ratio * std::max(res.rms_px, 1e-9))
      return refuse(internal::Concat("ambiguous pose: the mirror solution fits almost as well (rms ",
                                     sum.second_minimum_rms_px, " px vs ", res.rms_px, " px)"));
  }

  if (res.rms_px > opt.max_rms_px)
    return refuse(internal::Concat("RMS ", res.rms_px, " px above the limit ", opt.max_rms_px, " px"));
  if (sum.line_ratio < opt.min_line_ratio)
    return refuse(internal::Concat("poor geometry: the targets lie on a line in the image (ratio ", sum.line_ratio, ")"));
  if (sum.coverage < opt.min_coverage)
    return refuse(internal::Concat("poor geometry: the targets cover ", 100 * sum.coverage, " % of the image"));
  if (!(sum.condition <= opt.max_condition))
    return refuse(internal::Concat("poor geometry: condition number ", sum.condition, " above ", opt.max_condition));
  const double sigma_pos = cov_C_theta.diagonal().head<3>().cwiseSqrt().maxCoeff();
  const double sigma_rot = cov_C_theta.diagonal().tail<3>().cwiseSqrt().maxCoeff();
  if (sigma_pos > opt.max_sigma_mm)
    return refuse(internal::Concat("poorly determined: position sigma ", sigma_pos, " mm above ", opt.max_sigma_mm, " mm"));
  if (DegFromRad(sigma_rot) > opt.max_sigma_deg)
    return refuse(internal::Concat("poorly determined: attitude sigma ", DegFromRad(sigma_rot), " deg above ",
                                   opt.max_sigma_deg, " deg"));
  res.ok = true;
  return res;
}

}  // namespace photopose
