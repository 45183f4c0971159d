#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include "common/check.h"
#include "common/units.h"
#include "geometry/control_frame.h"
#include "geometry/datum.h"
#include "geometry/pose.h"
#include "geometry/rotation.h"
#include "registry.h"

namespace py = pybind11;
using namespace photopose;

namespace {

using Vector6 = Eigen::Matrix<double, 6, 1>;

// (x, y, z, ω, φ, κ) with angles in degrees, as at every interface (SPEC.md §1).
Vector6 DegreesFromCore(Vector6 v) {
  for (int i = 3; i < 6; ++i) v[i] = DegFromRad(v[i]);
  return v;
}
Vector6 CoreFromDegrees(Vector6 v) {
  for (int i = 3; i < 6; ++i) v[i] = RadFromDeg(v[i]);
  return v;
}

}  // namespace

PHOTOPOSE_BINDING(geometry, 0) {
  py::class_<Pose>(m, "Pose", R"doc(Rigid pose B_from_A: p_B = R @ p_A + t (mm). `a @ b` is a after b.)doc")
      .def(py::init<>())
      .def(py::init([](const Eigen::Matrix3d& R, const Eigen::Vector3d& t) {
             PHOTOPOSE_CHECK(IsRotation(R, 1e-9), "R is not a rotation (orthonormal, det +1)");
             return Pose(R, t);
           }),
           py::arg("R"), py::arg("t"))
      .def_static("from_matrix", &Pose::FromMatrix, py::arg("m"), py::arg("orthonormalize") = false,
                  py::arg("tol") = 1e-9, "From a 3x4 or 4x4 matrix [R | t].")
      .def_static(
          "from_opk",
          [](double x, double y, double z, double omega_deg, double phi_deg, double kappa_deg) {
            return Pose::FromOpk(CoreFromDegrees((Vector6() << x, y, z, omega_deg, phi_deg, kappa_deg).finished()));
          },
          py::arg("x"), py::arg("y"), py::arg("z"), py::arg("omega"), py::arg("phi"), py::arg("kappa"),
          "From position (mm) and omega, phi, kappa (degrees), R = Rx(omega) Ry(phi) Rz(kappa).")
      .def_readonly("R", &Pose::R)
      .def_readonly("t", &Pose::t)
      .def_property_readonly("matrix", &Pose::Matrix, "4x4 homogeneous matrix.")
      .def("opk", [](const Pose& p) { return DegreesFromCore(p.Opk()); },
           "The 6-vector (x, y, z, omega, phi, kappa) in mm and degrees.")
      .def("inverse", &Pose::Inverse)
      .def("__matmul__", [](const Pose& a, const Pose& b) { return a * b; }, py::is_operator())
      .def(
          "apply",
          [](const Pose& p, const py::array_t<double, py::array::forcecast>& points) -> py::object {
            if (points.ndim() == 1) {
              PHOTOPOSE_CHECK(points.shape(0) == 3, "a point must have 3 coordinates");
              return py::cast(Eigen::Vector3d(p * Eigen::Vector3d(points.at(0), points.at(1), points.at(2))));
            }
            return py::cast(p.Apply(points.cast<Points3>()));
          },
          py::arg("points"), "Maps a point (3,) or an Nx3 array of points of A into B.")
      .def("__repr__",
           [](const Pose& p) {
             const Vector6 v = DegreesFromCore(p.Opk());
             return py::str("Pose(x={:.4f}, y={:.4f}, z={:.4f}, omega={:.6f}, phi={:.6f}, kappa={:.6f})")
                 .format(v[0], v[1], v[2], v[3], v[4], v[5])
                 .cast<std::string>();
           })
      .def(py::pickle([](const Pose& p) { return py::make_tuple(p.R, p.t); },
                      [](const py::tuple& s) { return Pose(s[0].cast<Eigen::Matrix3d>(), s[1].cast<Eigen::Vector3d>()); }));

  m.def("rotation_from_opk",
        [](double o, double p, double k) { return RotationFromOpk(RadFromDeg(o), RadFromDeg(p), RadFromDeg(k)); },
        py::arg("omega"), py::arg("phi"), py::arg("kappa"), "R = Rx(omega) Ry(phi) Rz(kappa), angles in degrees.");
  m.def(
      "opk_from_rotation",
      [](const Eigen::Matrix3d& R) {
        PHOTOPOSE_CHECK(IsRotation(R, 1e-6), "matrix is not a rotation");
        const Eigen::Vector3d opk = OpkFromRotation(R);
        return Eigen::Vector3d(DegFromRad(opk[0]), DegFromRad(opk[1]), DegFromRad(opk[2]));
      },
      py::arg("R"), "(omega, phi, kappa) in degrees; near gimbal lock only omega+-kappa is defined.");

  py::class_<DatumResult>(m, "DatumResult")
      .def_readonly("pose", &DatumResult::dst_from_src, "dst_from_src")
      .def_readonly("scale", &DatumResult::scale)
      .def_readonly("residuals", &DatumResult::residuals_mm, "dst - (s R src + t), Nx3 mm")
      .def_property_readonly("rms", [](const DatumResult& r) { return r.summary.rms_mm; }, "RMS residual, mm")
      .def_property_readonly("max", [](const DatumResult& r) { return r.summary.max_mm; }, "largest residual, mm")
      .def_property_readonly("spread_ratio", [](const DatumResult& r) { return r.summary.spread_ratio; });

  m.def(
      "datum_transform",
      [](const Eigen::Ref<const Points3>& src, const Eigen::Ref<const Points3>& dst, bool scale,
         std::optional<Eigen::VectorXd> weights) {
        DatumOptions opts;
        opts.estimate_scale = scale;
        return DatumTransform(src, dst, opts, weights.value_or(Eigen::VectorXd()));
      },
      py::arg("src"), py::arg("dst"), py::arg("scale") = false, py::arg("weights") = py::none(),
      py::call_guard<py::gil_scoped_release>(),
      "dst ~ s R src + t by SVD; returns DatumResult (pose = dst_from_src, never a reflection).");

  m.def("control_frame", &WorldFromControlFrame, py::arg("cp1"), py::arg("cp2"), py::arg("cp3"),
        "W_from_M from CP1 (origin), CP2 (x axis) and CP3 (xy plane, +y), SPEC.md section 5.");
  m.def(
      "control_frame_fit",
      [](const Eigen::Ref<const Points3>& nominal, const Eigen::Ref<const Points3>& measured,
         std::optional<Eigen::VectorXd> weights) {
        return WorldFromControlFrameFit(nominal, measured, weights.value_or(Eigen::VectorXd()));
      },
      py::arg("nominal"), py::arg("measured"), py::arg("weights") = py::none(),
      py::call_guard<py::gil_scoped_release>(),
      "W_from_M fitted to N points: nominal coordinates in M (tool definition), measured in W.");
}
