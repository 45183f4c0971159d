#pragma once
// Camera models of SPEC.md §2. Points are given in the camera frame P (OpenCV's: x right,
// y down, z forward); pixels have x right, y down and the centre of the top-left pixel at
// (0, 0). Both models map a point of P to a pixel; see docs/camera-models.md.
//
// "opencv": with x = X/Z, y = Y/Z, r² = x² + y², a = 1 + k1 r² + k2 r⁴ + k3 r⁶,
//   x_d = a x + 2 p1 x y + p2 (r² + 2x²),   y_d = a y + p1 (r² + 2y²) + 2 p2 x y,
//   u = fx x_d + cx,   v = fy y_d + cy.
//
// "australis" (Brown/Fraser as in Australis): image coordinates (x, y) in mm with the origin
// at the image centre, x right, y up:  x = (u − (W−1)/2)·s,  y = −(v − (H−1)/2)·s  (s =
// pixel_size_mm). With x̄ = x − xp, ȳ = y − yp, r² = x̄² + ȳ², k = K1 r² + K2 r⁴ + K3 r⁶, the
// corrections are functions of the MEASURED coordinates,
//   Δx = x̄ k + P1 (r² + 2x̄²) + 2 P2 x̄ ȳ + B1 x̄ + B2 ȳ,
//   Δy = ȳ k + 2 P1 x̄ ȳ + P2 (r² + 2ȳ²),
// and are ADDED to them to give the ideal (collinear) image point:
//   x̄ + Δx = c X/Z,   ȳ + Δy = −c Y/Z
// (the photogrammetric camera frame is (X, −Y, −Z) of P). So undistortion is closed-form
// and projection solves the equation above by Newton's method.
//
// Distortion fold: the radial polynomial ρ(r) = r·(1 + k1 r² + k2 r⁴ + k3 r⁶) (opencv: r of
// the ideal normalised point; australis: r of the measured point in mm, K1..K3) is monotonic
// only up to its first turning point, dρ/dr = 1 + 3k1 r² + 5k2 r⁴ + 7k3 r⁶ = 0. Beyond it
// the polynomial folds back and maps rays onto pixels that belong to other rays: such a
// point is no valid image point, and Project / PixelFromNormalized / NormalizedFromPixel fail.

#include <Eigen/Core>
#include <Eigen/LU>

#include <array>
#include <cmath>
#include <string>
#include <vector>

namespace photopose {

enum class CameraModel { kOpenCv, kAustralis };

const char* CameraModelName(CameraModel model);
// Throws std::invalid_argument for a name other than "opencv" or "australis".
CameraModel CameraModelFromName(const std::string& name);

class Camera {
 public:
  static constexpr int kMaxParams = 11;
  using Params = std::array<double, kMaxParams>;
  using IntrinsicsJacobian = Eigen::Matrix<double, 2, Eigen::Dynamic, 0, 2, kMaxParams>;

  // Parameter indices (the order of ParameterNames).
  enum OpenCvIndex { kFx, kFy, kCx, kCy, kK1, kK2, kP1, kP2, kK3 };
  enum AustralisIndex { kC, kXp, kYp, kAK1, kAK2, kAK3, kAP1, kAP2, kB1, kB2, kPixelSize };

  Camera() = default;
  // params in the order of ParameterNames(model); throws std::invalid_argument (Check()).
  Camera(CameraModel model, int width, int height, const std::vector<double>& params);

  // opencv: fx fy cx cy k1 k2 p1 p2 k3. australis: c xp yp K1 K2 K3 P1 P2 B1 B2 pixel_size_mm.
  static const std::vector<std::string>& ParameterNames(CameraModel model);
  // How many leading parameters are intrinsics that a fit may adjust (all but pixel_size_mm).
  static int NumIntrinsics(CameraModel model) { return model == CameraModel::kOpenCv ? 9 : 10; }

  // Finite values, width and height > 0, focal length / principal distance and pixel size > 0.
  void Check() const;

  CameraModel model() const { return model_; }
  int width() const { return width_; }
  int height() const { return height_; }
  int num_params() const { return static_cast<int>(ParameterNames(model_).size()); }
  int num_intrinsics() const { return NumIntrinsics(model_); }
  std::vector<double> params() const { return {p_.begin(), p_.begin() + num_params()}; }
  double param(int i) const { return p_[i]; }
  // Mean focal length in pixels (for thresholds expressed in pixels).
  double FocalPx() const;
  // r² of the distortion fold (see above; opencv: normalised units, australis: mm²);
  // +inf when the radial polynomial never turns.
  double fold_r2() const { return fold_r2_; }

  // Pixel of a point in P. False (and *px untouched) if Z <= 0, the point lies beyond the
  // distortion fold, or the australis Newton iteration does not converge. Optional analytic Jacobians: w.r.t. the point (2×3) and
  // w.r.t. the first num_intrinsics() parameters (2×k).
  bool Project(const Eigen::Vector3d& point_P, Eigen::Vector2d* px, Eigen::Matrix<double, 2, 3>* d_point = nullptr,
               IntrinsicsJacobian* d_intrinsics = nullptr) const;

  // The same from normalised coordinates (X/Z, Y/Z) of P (inline: the resection's inner loop).
  bool PixelFromNormalized(const Eigen::Vector2d& xn, Eigen::Vector2d* px, Eigen::Matrix2d* d_xn = nullptr,
                           IntrinsicsJacobian* d_intrinsics = nullptr) const {
    if (model_ == CameraModel::kAustralis) return AustralisPixel(xn, px, d_xn, d_intrinsics);
    if (!(xn.squaredNorm() < fold_r2_)) return false;
    OpenCvPixel(xn, px, d_xn, d_intrinsics);
    return true;
  }

  // Undistortion: normalised coordinates of the ray through a pixel. opencv iterates Newton's
  // method to 1e-14 (normalised units) and returns false if that is not reached in 30 steps
  // or the distortion folds there (Jacobian determinant <= 0, or the ray beyond the fold);
  // australis is closed-form (false beyond the fold).
  bool NormalizedFromPixel(const Eigen::Vector2d& px, Eigen::Vector2d* xn) const;

 private:

  // The opencv polynomial without the fold test (Newton's iterates may step beyond it).
  void OpenCvPixel(const Eigen::Vector2d& xn, Eigen::Vector2d* px, Eigen::Matrix2d* d_xn, IntrinsicsJacobian* d_in) const {
    const double x = xn.x(), y = xn.y();
    const double k1 = p_[kK1], k2 = p_[kK2], k3 = p_[kK3], p1 = p_[kP1], p2 = p_[kP2];
    const double r2 = x * x + y * y, r4 = r2 * r2, r6 = r4 * r2;
    const double a = 1 + k1 * r2 + k2 * r4 + k3 * r6;
    const double xd = a * x + 2 * p1 * x * y + p2 * (r2 + 2 * x * x);
    const double yd = a * y + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y;
    *px = Eigen::Vector2d(p_[kFx] * xd + p_[kCx], p_[kFy] * yd + p_[kCy]);
    if (d_xn) {
      const double da = k1 + 2 * k2 * r2 + 3 * k3 * r4;  // ∂a/∂r²
      const double dxx = a + 2 * x * x * da + 2 * p1 * y + 6 * p2 * x;
      const double dxy = 2 * x * y * da + 2 * p1 * x + 2 * p2 * y;
      const double dyy = a + 2 * y * y * da + 6 * p1 * y + 2 * p2 * x;
      *d_xn << p_[kFx] * dxx, p_[kFx] * dxy, p_[kFy] * dxy, p_[kFy] * dyy;
    }
    if (d_in) OpenCvIntrinsicsJacobian(x, y, xd, yd, d_in);
  }
  void OpenCvIntrinsicsJacobian(double x, double y, double xd, double yd, IntrinsicsJacobian* d_in) const;
  bool AustralisPixel(const Eigen::Vector2d& xn, Eigen::Vector2d* px, Eigen::Matrix2d* d_xn, IntrinsicsJacobian* d_in) const;
  // Australis corrections Δ at measured (x̄, ȳ) and their 2×2 Jacobian w.r.t. (x̄, ȳ).
  Eigen::Vector2d AustralisCorrection(const Eigen::Vector2d& m, Eigen::Matrix2d* d_m) const;

  CameraModel model_ = CameraModel::kOpenCv;
  int width_ = 0, height_ = 0;
  Params p_{};
  double fold_r2_ = HUGE_VAL;
};

// ---- conversion between models ----

struct CameraConversionOptions {
  int grid_x = 49;             // fit samples across the image (dense grid, corners included)
  int grid_y = 41;
  double pixel_size_mm = 0.00345;  // used when converting opencv -> australis (sets the mm scale only)
  int max_iterations = 100;
  void Check() const;
};

struct CameraConversionSummary {
  int n_samples = 0;
  int iterations = 0;
  bool exact = false;  // rms below 1e-6 px: the target model represents the source exactly
};

struct CameraConversion {
  Camera camera;
  double rms_px = 0;   // over the grid: |target(ray) − source pixel|
  double max_px = 0;
  CameraConversionSummary summary;
};

// Fits `to` to `source` by least squares over a grid of pixels: each pixel's ray (source
// undistortion) must project back to that pixel through the fitted camera. Starts from the
// exact pinhole relations (fx = c/((1+B1)s), fy = c/s, principal point) and reports the
// remaining residual. Same model: a copy with zero residual.
CameraConversion ConvertCamera(const Camera& source, CameraModel to, const CameraConversionOptions& options = {});

}  // namespace photopose
