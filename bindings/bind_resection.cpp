#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include "common/units.h"
#include "registry.h"
#include "resection/resection.h"

namespace py = pybind11;
using namespace photopose;

namespace {
using IdVector = Eigen::Matrix<int64_t, Eigen::Dynamic, 1>;
}

PHOTOPOSE_BINDING(resection, 30) {
  py::class_<ResectionOptions> opts(m, "ResectionOptions", "Options of photopose.resect (see docs/resection.md).");
  opts.def(py::init<>()).def("check", &ResectionOptions::Check);
#define PHOTOPOSE_OPTION(name) opts.def_readwrite(#name, &ResectionOptions::name)
  PHOTOPOSE_OPTION(min_points);
  PHOTOPOSE_OPTION(max_rms_px);
  PHOTOPOSE_OPTION(outlier_threshold_px);
  PHOTOPOSE_OPTION(min_inlier_fraction);
  PHOTOPOSE_OPTION(ransac_max_iterations);
  PHOTOPOSE_OPTION(ransac_confidence);
  PHOTOPOSE_OPTION(ransac_seed);
  PHOTOPOSE_OPTION(match_plain);
  PHOTOPOSE_OPTION(min_coded_with_prior);
  PHOTOPOSE_OPTION(plain_gate_px);
  PHOTOPOSE_OPTION(plain_ambiguity_ratio);
  PHOTOPOSE_OPTION(ambiguity_rms_ratio);
  PHOTOPOSE_OPTION(max_condition);
  PHOTOPOSE_OPTION(min_line_ratio);
  PHOTOPOSE_OPTION(min_coverage);
  PHOTOPOSE_OPTION(max_sigma_mm);
  PHOTOPOSE_OPTION(max_sigma_deg);
  PHOTOPOSE_OPTION(min_sigma_px);
  PHOTOPOSE_OPTION(max_iterations);
#undef PHOTOPOSE_OPTION

  py::class_<ResectionSummary>(m, "ResectionSummary")
      .def_readonly("init", &ResectionSummary::init, "\"prior\", \"ransac\" or \"\"")
      .def_readonly("n_id_matches", &ResectionSummary::n_id_matches)
      .def_readonly("n_plain_matches", &ResectionSummary::n_plain_matches)
      .def_readonly("n_unknown_ids", &ResectionSummary::n_unknown_ids)
      .def_readonly("n_beyond_fold", &ResectionSummary::n_beyond_fold,
                    "rejected matches that lie beyond the lens distortion's fold at the solution")
      .def_readonly("duplicate_ids", &ResectionSummary::duplicate_ids)
      .def_readonly("ransac_iterations", &ResectionSummary::ransac_iterations)
      .def_readonly("lm_iterations", &ResectionSummary::lm_iterations)
      .def_readonly("condition", &ResectionSummary::condition)
      .def_readonly("line_ratio", &ResectionSummary::line_ratio)
      .def_readonly("coverage", &ResectionSummary::coverage)
      .def_readonly("second_minimum_rms_px", &ResectionSummary::second_minimum_rms_px);

  py::class_<ResectionResult>(m, "Resection", "Result of photopose.resect: a pose that passed every gate, or none.")
      .def_readonly("ok", &ResectionResult::ok)
      .def_readonly("reason", &ResectionResult::reason, "why there is no pose; empty if ok")
      .def_property_readonly(
          "pose", [](const ResectionResult& r) -> py::object { return r.ok ? py::cast(r.world_from_camera) : py::none(); },
          "W_from_P, or None when the pose was refused")
      .def_readonly("estimate", &ResectionResult::world_from_camera,
                    "the solver's last W_from_P even when refused (diagnostics only, never a measurement)")
      .def_readonly("rms_px", &ResectionResult::rms_px)
      .def_readonly("n_points", &ResectionResult::n_points)
      .def_readonly("used_ids", &ResectionResult::used_ids)
      .def_readonly("outliers", &ResectionResult::outlier_ids, "field ids matched but rejected")
      .def_readonly("residuals_px", &ResectionResult::residuals_px, "measured - projected, Nx2, order of used_ids")
      .def_readonly("covariance", &ResectionResult::covariance, "6x6 of (x, y, z, omega, phi, kappa): mm, radians")
      .def_property_readonly(
          "sigma",
          [](const ResectionResult& r) {
            Vector6d s = r.sigma;
            for (int i = 3; i < 6; ++i) s[i] = DegFromRad(s[i]);
            return s;
          },
          "1-sigma of (x, y, z, omega, phi, kappa): mm and degrees")
      .def_readonly("summary", &ResectionResult::summary)
      .def("__bool__", [](const ResectionResult& r) { return r.ok; })
      .def("__repr__", [](const ResectionResult& r) {
        return r.ok ? "Resection(ok, n_points=" + std::to_string(r.n_points) + ", rms_px=" + std::to_string(r.rms_px) + ")"
                    : "Resection(refused: " + r.reason + ")";
      });

  m.def(
      "_resect",
      [](const Eigen::Ref<const IdVector>& ids, const Eigen::Ref<const ImagePoints>& xy, const Camera& camera,
         const Eigen::Ref<const IdVector>& field_ids, const Eigen::Ref<const FieldPoints>& field_xyz,
         std::optional<Pose> prior, const ResectionOptions& options) {
        return Resect(ids, xy, camera, field_ids, field_xyz, prior, options);
      },
      py::arg("ids"), py::arg("xy"), py::arg("camera"), py::arg("field_ids"), py::arg("field_xyz"), py::arg("prior"),
      py::arg("options"), py::call_guard<py::gil_scoped_release>(), "Core of photopose.resect (use that).");

  m.def(
      "refine_pose",
      [](const Camera& camera, const FieldPoints& world, const ImagePoints& xy, const Pose& start, int max_iterations) {
        RefineResult r;
        {
          py::gil_scoped_release release;
          r = RefinePose(camera, world, xy, start, max_iterations);
        }
        return py::make_tuple(r.world_from_camera, r.cost, r.iterations, r.converged);
      },
      py::arg("camera"), py::arg("world"), py::arg("xy"), py::arg("start"), py::arg("max_iterations") = 50,
      "Levenberg-Marquardt on the collinearity equations only: (W_from_P, cost_px2, iterations, converged).");
}
