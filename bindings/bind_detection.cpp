#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <mutex>
#include <string>

#include "common/check.h"
#include "common/units.h"
#include "detection/detector.h"
#include "registry.h"

namespace py = pybind11;
using namespace photopose;

namespace {

// Keyword options of photopose.detect / photopose.Detector; an unknown name is a TypeError.
DetectionOptions OptionsFrom(int bits, const py::kwargs& kw) {
  DetectionOptions o;
  o.bits = bits;
  for (const auto& item : kw) {
    const std::string key = py::str(item.first);
    const py::handle v = item.second;
    if (key == "decode") o.decode = v.cast<bool>();
    else if (key == "cell_px") o.cell_px = v.cast<int>();
    else if (key == "threshold_sigma") o.threshold_sigma = v.cast<double>();
    else if (key == "min_contrast") o.min_contrast = v.cast<double>();
    else if (key == "min_radius_px") o.min_radius_px = v.cast<double>();
    else if (key == "max_radius_px") o.max_radius_px = v.cast<double>();
    else if (key == "max_axis_ratio") o.max_axis_ratio = v.cast<double>();
    else if (key == "max_edge_rms") o.max_edge_rms = v.cast<double>();
    else if (key == "edge_rms_floor_px") o.edge_rms_floor_px = v.cast<double>();
    else if (key == "occluder_gap_px") o.occluder_gap_px = v.cast<double>();
    else if (key == "max_centre_shift_px") o.max_centre_shift_px = v.cast<double>();
    else if (key == "min_decode_radius_px") o.min_decode_radius_px = v.cast<double>();
    else if (key == "min_ring_contrast") o.min_ring_contrast = v.cast<double>();
    else if (key == "centre_method") o.centre_method = v.cast<std::string>();
    else if (key == "correct_perspective") o.correct_perspective = v.cast<bool>();
    else if (key == "known_codes") {
      o.known_codes.clear();
      if (!v.is_none())
        for (const auto code : v.cast<std::vector<std::int64_t>>()) {
          if (code < 0 || code >= (std::int64_t{1} << bits))
            throw py::value_error("known_codes: " + std::to_string(code) + " is not a " + std::to_string(bits) + "-bit code");
          o.known_codes.push_back(static_cast<std::uint32_t>(code));
        }
    }
    else throw py::type_error("detect() got an unexpected option '" + key + "'");
  }
  o.Check();
  return o;
}

struct Detections {
  py::array_t<std::int64_t> ids;
  py::array_t<double> xy, axes, angle_deg, area, peak, quality, background;
  py::array_t<bool> coded;
  DetectionSummary summary;
};

Detections ToPython(const DetectionResult& r) {
  const py::ssize_t n = static_cast<py::ssize_t>(r.targets.size());
  Detections d{py::array_t<std::int64_t>(n), py::array_t<double>({n, py::ssize_t(2)}),
               py::array_t<double>({n, py::ssize_t(2)}), py::array_t<double>(n), py::array_t<double>(n),
               py::array_t<double>(n), py::array_t<double>(n), py::array_t<double>(n), py::array_t<bool>(n),
               r.summary};
  auto ids = d.ids.mutable_unchecked<1>();
  auto xy = d.xy.mutable_unchecked<2>();
  auto axes = d.axes.mutable_unchecked<2>();
  auto ang = d.angle_deg.mutable_unchecked<1>();
  auto area = d.area.mutable_unchecked<1>();
  auto peak = d.peak.mutable_unchecked<1>();
  auto q = d.quality.mutable_unchecked<1>();
  auto bg = d.background.mutable_unchecked<1>();
  auto coded = d.coded.mutable_unchecked<1>();
  for (py::ssize_t i = 0; i < n; ++i) {
    const Target& t = r.targets[i];
    ids(i) = t.id;
    xy(i, 0) = t.x, xy(i, 1) = t.y;
    axes(i, 0) = t.a, axes(i, 1) = t.b;
    ang(i) = DegFromRad(t.angle_rad);
    area(i) = t.area, peak(i) = t.peak, q(i) = t.quality, bg(i) = t.background, coded(i) = t.coded;
  }
  return d;
}

// Checks the array without copying it: 2-D, C-contiguous, uint8 or uint16, not empty.
template <typename T>
ImageView<T> ViewOf(const py::array& a) {
  return ImageView<T>{static_cast<const T*>(a.data()), static_cast<int>(a.shape(1)), static_cast<int>(a.shape(0)),
                      static_cast<std::ptrdiff_t>(a.shape(1))};
}

void CheckImage(const py::array& a) {
  if (a.ndim() != 2) throw py::value_error("image must be a 2-D array (mono), got " + std::to_string(a.ndim()) + " dimensions");
  if (a.shape(0) == 0 || a.shape(1) == 0) throw py::value_error("image is empty");
  if (a.shape(0) > (1 << 20) || a.shape(1) > (1 << 20)) throw py::value_error("image is too large");
  if (!(a.flags() & py::array::c_style)) throw py::value_error("image must be C-contiguous (use numpy.ascontiguousarray)");
  if (!a.dtype().is(py::dtype::of<std::uint8_t>()) && !a.dtype().is(py::dtype::of<std::uint16_t>()))
    throw py::type_error("image must be uint8 or uint16, got " + std::string(py::str(a.dtype())));
}

class PyDetector {
 public:
  explicit PyDetector(const DetectionOptions& o) : det_(o) {}
  Detections Detect(const py::array& image) {
    CheckImage(image);
    const bool is8 = image.dtype().is(py::dtype::of<std::uint8_t>());
    DetectionResult r;
    {
      py::gil_scoped_release release;  // before the lock: a thread waiting on it holds no GIL
      std::lock_guard<std::mutex> lock(mutex_);
      r = is8 ? det_.Detect(ViewOf<std::uint8_t>(image)) : det_.Detect(ViewOf<std::uint16_t>(image));
    }
    return ToPython(r);
  }
  const DetectionOptions& options() const { return det_.options(); }

 private:
  Detector det_;
  std::mutex mutex_;
};

}  // namespace

PHOTOPOSE_BINDING(detection, 20) {
  py::class_<DetectionSummary>(m, "DetectionSummary")
      .def_readonly("components", &DetectionSummary::components)
      .def_readonly("rejected_size", &DetectionSummary::rejected_size)
      .def_readonly("rejected_edge", &DetectionSummary::rejected_edge)
      .def_readonly("rejected_shape", &DetectionSummary::rejected_shape)
      .def_readonly("rejected_context", &DetectionSummary::rejected_context)
      .def_readonly("ring_segments", &DetectionSummary::ring_segments)
      .def_readonly("rings_unread", &DetectionSummary::rings_unread)
      .def_readonly("codes_unlisted", &DetectionSummary::codes_unlisted)
      .def_readonly("targets", &DetectionSummary::targets)
      .def_readonly("coded", &DetectionSummary::coded)
      .def_readonly("noise_sigma", &DetectionSummary::noise_sigma)
      .def_readonly("background_median", &DetectionSummary::background_median)
      .def_readonly("sticker_ground_dn", &DetectionSummary::sticker_ground_dn,
                    "DN: the targets' own ground where their stickers are clearly darker than the background; NaN where not")
      .def_readonly("occluder_level_dn", &DetectionSummary::occluder_level_dn,
                    "DN: a read 0 sector darker than this is taken as hidden (median ring, at the background or the stickers' ground); NaN if no ring was read")
      .def("__repr__", [](const DetectionSummary& s) {
        return py::str("DetectionSummary(targets={}, coded={}, components={}, rejected_size={}, rejected_edge={}, "
                       "rejected_shape={}, rejected_context={}, ring_segments={}, rings_unread={}, noise_sigma={:.2f})")
            .format(s.targets, s.coded, s.components, s.rejected_size, s.rejected_edge, s.rejected_shape,
                    s.rejected_context, s.ring_segments, s.rings_unread, s.noise_sigma);
      });

  py::class_<Detections>(m, "Detections", "Targets found in one frame; row i of every array is target i.")
      .def_readonly("ids", &Detections::ids, "int64 code value, -1 for a plain dot or an unread ring")
      .def_readonly("xy", &Detections::xy, "Nx2 centres, px (centre of the top-left pixel is (0, 0))")
      .def_readonly("axes", &Detections::axes, "Nx2 semi-axes (a >= b) of the half-maximum ellipse, px")
      .def_readonly("angle_deg", &Detections::angle_deg, "direction of a from +x towards +y, degrees")
      .def_readonly("area", &Detections::area, "pixels above half maximum")
      .def_readonly("peak", &Detections::peak, "highest pixel value, DN")
      .def_readonly("quality", &Detections::quality, "0..1, 1 a perfect ellipse")
      .def_readonly("background", &Detections::background, "local background, DN")
      .def_readonly("coded", &Detections::coded, "a code ring was seen (read or not)")
      .def_readonly("summary", &Detections::summary)
      .def("__len__", [](const Detections& d) { return d.ids.size(); })
      .def("__repr__", [](const Detections& d) {
        return py::str("Detections({} targets, {} coded)").format(d.summary.targets, d.summary.coded);
      });

  py::class_<PyDetector>(m, "Detector",
                         "A reusable detector: keeps its buffers between frames (no allocation per frame in the core).")
      .def(py::init([](int bits, const py::kwargs& kw) { return new PyDetector(OptionsFrom(bits, kw)); }),
           py::arg("bits") = 14)
      .def("detect", &PyDetector::Detect, py::arg("image"), "Detections of a 2-D uint8/uint16 C-contiguous array.")
      .def_property_readonly("bits", [](const PyDetector& d) { return d.options().bits; });

  m.def(
      "detect",
      [](const py::array& image, int bits, const py::kwargs& kw) {
        PyDetector det(OptionsFrom(bits, kw));
        return det.Detect(image);
      },
      py::arg("image"), py::arg("bits") = 14,
      "Targets in a 2-D uint8/uint16 C-contiguous image (SPEC.md §2, §3); options as keywords (docs/detection.md).");

  m.def("valid_codes", &ValidCodes, py::arg("bits") = 14, "All valid code values for N bits, ascending (SPEC.md §3).");
}
