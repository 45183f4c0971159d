#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include "bundle/bundle.h"
#include "common/check.h"
#include "registry.h"

namespace py = pybind11;
using namespace photopose;

namespace {

using Points3 = Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>;
using Points2 = Eigen::Matrix<double, Eigen::Dynamic, 2, Eigen::RowMajor>;

const char* LossName(RobustLoss l) {
  return l == RobustLoss::kHuber ? "huber" : l == RobustLoss::kCauchy ? "cauchy" : "none";
}
RobustLoss LossFromName(const std::string& s) {
  if (s == "huber") return RobustLoss::kHuber;
  if (s == "cauchy") return RobustLoss::kCauchy;
  PHOTOPOSE_CHECK(s == "none", "bundle: loss must be 'huber', 'cauchy' or 'none', got '", s, "'");
  return RobustLoss::kNone;
}
const char* SolverName(BundleSolver s) {
  return s == BundleSolver::kSparseSchur ? "sparse_schur" : s == BundleSolver::kIterativeSchur ? "iterative_schur" : "dense_schur";
}
BundleSolver SolverFromName(const std::string& s) {
  if (s == "sparse_schur") return BundleSolver::kSparseSchur;
  if (s == "iterative_schur") return BundleSolver::kIterativeSchur;
  PHOTOPOSE_CHECK(s == "dense_schur", "bundle: solver must be 'sparse_schur', 'iterative_schur' or 'dense_schur', got '",
                  s, "'");
  return BundleSolver::kDenseSchur;
}

// BundleOptions from keyword arguments; an unknown name is an error, never ignored.
BundleOptions OptionsFromKwargs(const py::kwargs& kw) {
  py::object obj = py::cast(BundleOptions{});
  for (const auto& item : kw) {
    const std::string key = py::str(item.first);
    PHOTOPOSE_CHECK(key.rfind("_", 0) != 0 && py::hasattr(obj, key.c_str()), "bundle: unknown option '", key, "'");
    py::setattr(obj, key.c_str(), item.second);
  }
  BundleOptions o = obj.cast<BundleOptions>();
  o.Check();
  return o;
}

}  // namespace

PHOTOPOSE_BINDING(bundle, 40) {
  py::class_<BundleOptions>(m, "BundleOptions", "Options of bundle_adjust (see core/bundle/bundle.h).")
      .def(py::init([](const py::kwargs& kw) { return OptionsFromKwargs(kw); }))
      .def_readwrite("sigma_px", &BundleOptions::sigma_px)
      .def_property(
          "loss", [](const BundleOptions& o) { return LossName(o.loss); },
          [](BundleOptions& o, const std::string& s) { o.loss = LossFromName(s); })
      .def_readwrite("loss_scale_px", &BundleOptions::loss_scale_px)
      .def_readwrite("self_calibrate", &BundleOptions::self_calibrate)
      .def_readwrite("calibrate_focal", &BundleOptions::calibrate_focal)
      .def_readwrite("calibrate_principal_point", &BundleOptions::calibrate_principal_point)
      .def_readwrite("calibrate_radial", &BundleOptions::calibrate_radial)
      .def_readwrite("calibrate_decentring", &BundleOptions::calibrate_decentring)
      .def_readwrite("equal_focal", &BundleOptions::equal_focal)
      .def_readwrite("reject_k", &BundleOptions::reject_k)
      .def_readwrite("reject_min_px", &BundleOptions::reject_min_px)
      .def_readwrite("max_reject_rounds", &BundleOptions::max_reject_rounds)
      .def_readwrite("min_rays_per_point", &BundleOptions::min_rays_per_point)
      .def_property(
          "solver", [](const BundleOptions& o) { return SolverName(o.solver); },
          [](BundleOptions& o, const std::string& s) { o.solver = SolverFromName(s); })
      .def_readwrite("max_iterations", &BundleOptions::max_iterations)
      .def_readwrite("function_tolerance", &BundleOptions::function_tolerance)
      .def_readwrite("parameter_tolerance", &BundleOptions::parameter_tolerance)
      .def_readwrite("num_threads", &BundleOptions::num_threads)
      .def_readwrite("compute_covariance", &BundleOptions::compute_covariance)
      .def_readwrite("max_covariance_unknowns", &BundleOptions::max_covariance_unknowns)
      .def_readwrite("max_intrinsic_effect", &BundleOptions::max_intrinsic_effect)
      .def("check", &BundleOptions::Check);

  py::class_<BundleSummary>(m, "BundleSummary")
      .def_readonly("converged", &BundleSummary::converged)
      .def_readonly("message", &BundleSummary::message)
      .def_readonly("n_images", &BundleSummary::num_images)
      .def_readonly("n_points", &BundleSummary::num_points)
      .def_readonly("n_observations", &BundleSummary::num_observations)
      .def_readonly("n_rejected", &BundleSummary::num_rejected)
      .def_readonly("n_rounds", &BundleSummary::num_rounds)
      .def_readonly("n_iterations", &BundleSummary::num_iterations)
      .def_readonly("rms_px", &BundleSummary::rms_px)
      .def_readonly("sigma0_px", &BundleSummary::sigma0_px)
      .def_readonly("initial_rms_px", &BundleSummary::initial_rms_px)
      .def_readonly("time_s", &BundleSummary::time_s)
      .def_readonly("free_network", &BundleSummary::free_network)
      .def_readonly("max_correlation_with_pose", &BundleSummary::max_correlation_with_pose)
      .def_readonly("intrinsic_effect", &BundleSummary::intrinsic_effect)
      .def_readonly("warnings", &BundleSummary::warnings);

  py::class_<BundleResult>(m, "BundleResult")
      .def_readonly("world_from_camera", &BundleResult::world_from_camera, "C_from_P per image")
      .def_readonly("points", &BundleResult::points_mm, "Nx3 mm in C")
      .def_readonly("point_sigma", &BundleResult::point_sigma_mm, "Nx3 1-sigma mm (NaN when not computed)")
      .def_property_readonly(
          "point_covariance",
          [](const BundleResult& r) {
            py::array_t<double> a({static_cast<py::ssize_t>(r.point_covariance.rows()), py::ssize_t(3), py::ssize_t(3)});
            std::copy(r.point_covariance.data(), r.point_covariance.data() + r.point_covariance.size(), a.mutable_data());
            return a;
          },
          "Nx3x3 mm^2")
      .def_readonly("intrinsics", &BundleResult::intrinsics, "fx fy cx cy k1 k2 p1 p2 k3")
      .def_readonly("intrinsic_sigma", &BundleResult::intrinsic_sigma)
      .def_readonly("intrinsic_correlation", &BundleResult::intrinsic_correlation)
      .def_readonly("residuals", &BundleResult::residuals_px, "projected - observed, px, per observation")
      .def_readonly("inlier", &BundleResult::inlier)
      .def_readonly("image_rms", &BundleResult::image_rms_px)
      .def_readonly("point_rays", &BundleResult::point_rays)
      .def_readonly("point_valid", &BundleResult::point_valid)
      .def_readonly("control_residuals", &BundleResult::control_residuals_mm, "measured - adjusted, mm")
      .def_readonly("summary", &BundleResult::summary);

  m.def(
      "bundle_adjust",
      [](const std::vector<Pose>& world_from_camera, const Eigen::Ref<const Points3>& points,
         const Eigen::Matrix<double, 9, 1>& intrinsics, const Eigen::Ref<const Eigen::VectorXi>& obs_image,
         const Eigen::Ref<const Eigen::VectorXi>& obs_point, const Eigen::Ref<const Points2>& obs_xy,
         std::optional<Eigen::VectorXi> control_point, std::optional<Points3> control_xyz,
         std::optional<Points3> control_sigma, const py::kwargs& kw) {
        const BundleOptions options = OptionsFromKwargs(kw);
        PHOTOPOSE_CHECK(obs_image.size() == obs_point.size() && obs_image.size() == obs_xy.rows(),
                        "bundle: obs_image, obs_point and obs_xy must have the same length");
        std::vector<BundleObservation> obs(obs_image.size());
        for (Eigen::Index k = 0; k < obs_image.size(); ++k) obs[k] = {obs_image[k], obs_point[k], obs_xy.row(k).transpose()};
        std::vector<BundleControl> controls;
        if (control_point) {
          PHOTOPOSE_CHECK(control_xyz && control_sigma && control_xyz->rows() == control_point->size() &&
                              control_sigma->rows() == control_point->size(),
                          "bundle: control_point, control_xyz and control_sigma must be given together, same length");
          for (Eigen::Index c = 0; c < control_point->size(); ++c)
            controls.push_back({(*control_point)[c], control_xyz->row(c).transpose(), control_sigma->row(c).transpose()});
        } else {
          PHOTOPOSE_CHECK(!control_xyz && !control_sigma, "bundle: control_xyz/control_sigma need control_point");
        }
        py::gil_scoped_release release;
        return BundleAdjust(world_from_camera, points, intrinsics, obs, controls, options);
      },
      py::arg("world_from_camera"), py::arg("points"), py::arg("intrinsics"), py::arg("obs_image"), py::arg("obs_point"),
      py::arg("obs_xy"), py::arg("control_point") = py::none(), py::arg("control_xyz") = py::none(),
      py::arg("control_sigma") = py::none(),
      "Bundle adjustment (Ceres, Schur): start poses C_from_P, points Nx3 (mm), intrinsics\n"
      "(fx fy cx cy k1 k2 p1 p2 k3), observations (image, point, xy px), optional weighted control\n"
      "points; keyword options as in BundleOptions. Returns BundleResult.");

  m.def("bundle_project", &ProjectPoints, py::arg("intrinsics"), py::arg("world_from_camera"), py::arg("points"),
        py::call_guard<py::gil_scoped_release>(),
        "Projects Nx3 points of C into the image of a camera at C_from_P with the opencv model, Nx2 px.");
}
