#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <cmath>
#include <map>

#include "camera/camera.h"
#include "common/check.h"
#include "registry.h"

namespace py = pybind11;
using namespace photopose;

namespace {

using Points3 = Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>;
using Points2 = Eigen::Matrix<double, Eigen::Dynamic, 2, Eigen::RowMajor>;

// Named parameters in the model's order; every name required, no other name accepted.
Camera CameraFromParams(const std::string& model_name, int width, int height, const std::map<std::string, double>& named) {
  const CameraModel model = CameraModelFromName(model_name);
  const auto& names = Camera::ParameterNames(model);
  std::vector<double> params;
  for (const std::string& n : names) {
    auto it = named.find(n);
    PHOTOPOSE_CHECK(it != named.end(), "missing camera parameter '", n, "' for model ", model_name);
    params.push_back(it->second);
  }
  for (const auto& kv : named)
    PHOTOPOSE_CHECK(std::find(names.begin(), names.end(), kv.first) != names.end(), "unknown camera parameter '",
                    kv.first, "' for model ", model_name);
  return Camera(model, width, height, params);
}

std::map<std::string, double> NamedParams(const Camera& c) {
  std::map<std::string, double> out;
  const auto& names = Camera::ParameterNames(c.model());
  for (int i = 0; i < c.num_params(); ++i) out[names[i]] = c.param(i);
  return out;
}

}  // namespace

PHOTOPOSE_BINDING(camera, 10) {
  py::class_<CameraConversion>(m, "CameraConversion", "A camera fitted to another model over a dense pixel grid.")
      .def_readonly("camera", &CameraConversion::camera)
      .def_readonly("rms_px", &CameraConversion::rms_px, "RMS reprojection difference over the grid, px")
      .def_readonly("max_px", &CameraConversion::max_px, "largest difference over the grid, px")
      .def_property_readonly("n_samples", [](const CameraConversion& c) { return c.summary.n_samples; })
      .def_property_readonly("iterations", [](const CameraConversion& c) { return c.summary.iterations; })
      .def_property_readonly("exact", [](const CameraConversion& c) { return c.summary.exact; });

  py::class_<Camera>(m, "Camera", R"doc(Camera model of SPEC.md section 2 ("opencv" or "australis").

Points are in the camera frame P (x right, y down, z forward), pixels have the centre of the
top-left pixel at (0, 0). See docs/camera-models.md for the australis conventions.)doc")
      .def(py::init(&CameraFromParams), py::arg("model"), py::arg("width"), py::arg("height"), py::arg("params"),
           "Camera(model, width, height, {name: value}) with exactly the model's parameter names.")
      .def_property_readonly("model", [](const Camera& c) { return std::string(CameraModelName(c.model())); })
      .def_property_readonly("width", &Camera::width)
      .def_property_readonly("height", &Camera::height)
      .def_property_readonly("params", &NamedParams, "{name: value} of the model's parameters")
      .def_property_readonly("parameter_names", [](const Camera& c) { return Camera::ParameterNames(c.model()); })
      .def_property_readonly("intrinsic_names",
                             [](const Camera& c) {
                               const auto& n = Camera::ParameterNames(c.model());
                               return std::vector<std::string>(n.begin(), n.begin() + c.num_intrinsics());
                             },
                             "parameters that d_intrinsics of project_jacobian refers to (all but pixel_size_mm)")
      .def_property_readonly("focal_px", &Camera::FocalPx, "mean focal length in pixels")
      .def_property_readonly("fold_r2", &Camera::fold_r2,
                             "r^2 where the radial distortion folds back (opencv: normalised, australis: mm^2); inf if never")
      .def(
          "project",
          [](const Camera& c, const Eigen::Ref<const Points3>& points) {
            Points2 out(points.rows(), 2);
            for (Eigen::Index i = 0; i < points.rows(); ++i) {
              Eigen::Vector2d p;
              if (c.Project(points.row(i).transpose(), &p)) out.row(i) = p.transpose();
              else out.row(i).setConstant(NAN);
            }
            return out;
          },
          py::arg("points_P"), py::call_guard<py::gil_scoped_release>(),
          "Pixels (Nx2) of points in P (Nx3); NaN for points not in front of the camera.")
      .def(
          "project_jacobian",
          [](const Camera& c, const Eigen::Vector3d& X) -> py::object {
            Eigen::Vector2d p;
            Eigen::Matrix<double, 2, 3> dX;
            Camera::IntrinsicsJacobian dk;
            if (!c.Project(X, &p, &dX, &dk)) return py::none();
            return py::make_tuple(p, dX, Eigen::MatrixXd(dk));
          },
          py::arg("point_P"),
          "(pixel, d pixel/d point (2x3), d pixel/d intrinsics (2xk)) or None if the point does not project.")
      .def(
          "distort",
          [](const Camera& c, const Eigen::Ref<const Points2>& xn) {
            Points2 out(xn.rows(), 2);
            for (Eigen::Index i = 0; i < xn.rows(); ++i) {
              Eigen::Vector2d p;
              if (c.PixelFromNormalized(xn.row(i).transpose(), &p)) out.row(i) = p.transpose();
              else out.row(i).setConstant(NAN);
            }
            return out;
          },
          py::arg("normalized"), py::call_guard<py::gil_scoped_release>(),
          "Pixels of normalised coordinates (X/Z, Y/Z), Nx2.")
      .def(
          "undistort",
          [](const Camera& c, const Eigen::Ref<const Points2>& px) {
            Points2 out(px.rows(), 2);
            for (Eigen::Index i = 0; i < px.rows(); ++i) {
              Eigen::Vector2d q;
              if (c.NormalizedFromPixel(px.row(i).transpose(), &q)) out.row(i) = q.transpose();
              else out.row(i).setConstant(NAN);
            }
            return out;
          },
          py::arg("pixels"), py::call_guard<py::gil_scoped_release>(),
          "Normalised coordinates (X/Z, Y/Z) of the rays through pixels (Nx2); NaN where the iteration fails.")
      .def(
          "convert",
          [](const Camera& c, const std::string& model, double pixel_size_mm, int grid_x, int grid_y) {
            CameraConversionOptions o;
            o.pixel_size_mm = pixel_size_mm, o.grid_x = grid_x, o.grid_y = grid_y;
            return ConvertCamera(c, CameraModelFromName(model), o);
          },
          py::arg("model"), py::arg("pixel_size_mm") = 0.00345, py::arg("grid_x") = 49, py::arg("grid_y") = 41,
          py::call_guard<py::gil_scoped_release>(),
          "Least-squares fit of the other model over a pixel grid; returns CameraConversion with the residual.")
      .def("__eq__", [](const Camera& a, const Camera& b) {
        return a.model() == b.model() && a.width() == b.width() && a.height() == b.height() && a.params() == b.params();
      })
      .def("__repr__",
           [](const Camera& c) {
             std::string s = std::string("Camera(") + CameraModelName(c.model()) + ", " + std::to_string(c.width()) + "x" +
                             std::to_string(c.height());
             for (const auto& kv : NamedParams(c)) s += ", " + kv.first + "=" + py::repr(py::float_(kv.second)).cast<std::string>();
             return s + ")";
           })
      .def(py::pickle(
          [](const Camera& c) { return py::make_tuple(std::string(CameraModelName(c.model())), c.width(), c.height(), NamedParams(c)); },
          [](const py::tuple& s) {
            return CameraFromParams(s[0].cast<std::string>(), s[1].cast<int>(), s[2].cast<int>(),
                                    s[3].cast<std::map<std::string, double>>());
          }));
}
