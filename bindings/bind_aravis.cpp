// photopose._core: the GigE Vision camera driver (drivers/aravis). Frames come out as numpy
// arrays viewing the driver's buffer; the buffer returns to the stream when the array dies.
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <array>
#include <cmath>
#include <optional>

#include "aravis/camera.h"
#include "registry.h"

namespace py = pybind11;
using namespace photopose::aravis;

namespace {

py::dict StatsDict(const Stats& s) {
  py::dict d;
  d["completed"] = s.completed, d["failures"] = s.failures, d["timeouts"] = s.timeouts;
  d["aborted"] = s.aborted, d["underruns"] = s.underruns, d["missing_packets"] = s.missing_packets;
  d["resent_packets"] = s.resent_packets, d["missing_frames"] = s.missing_frames;
  d["size_mismatch"] = s.size_mismatch, d["transferred_bytes"] = s.transferred_bytes;
  d["delivered"] = s.delivered, d["grab_timeouts"] = s.grab_timeouts, d["incomplete"] = s.incomplete;
  d["stale_dropped"] = s.stale_dropped, d["lost"] = s.lost, d["reconnects"] = s.reconnects;
  return d;
}

py::dict InfoDict(const Info& i) {
  py::dict d;
  d["address"] = i.address, d["vendor"] = i.vendor, d["model"] = i.model, d["serial"] = i.serial, d["pixel_format"] = i.pixel_format;
  d["trigger"] = i.trigger, d["trigger_selector"] = i.trigger_selector, d["trigger_edge"] = i.trigger_edge, d["heartbeat_timeout_ms"] = i.heartbeat_timeout_ms;
  d["has_control"] = i.has_control;
  d["width"] = i.width, d["height"] = i.height, d["x"] = i.x, d["y"] = i.y;
  d["packet_size"] = i.packet_size, d["exposure_us"] = i.exposure_us, d["gain"] = i.gain;
  d["frame_rate_hz"] = i.frame_rate_hz, d["payload_bytes"] = i.payload_bytes;
  return d;
}

// The image of a good frame, viewing the buffer; the capsule keeps the buffer lent.
py::object Image(const Frame& f) {
  if (!f.buffer) return py::none();
  auto* keep = new std::shared_ptr<Buffer>(f.buffer);
  py::capsule owner(keep, [](void* p) { delete static_cast<std::shared_ptr<Buffer>*>(p); });
  void* data = const_cast<void*>(f.buffer->data());
  if (f.bytes_per_pixel == 2)
    return py::array_t<uint16_t>({f.height, f.width}, static_cast<uint16_t*>(data), owner);
  return py::array_t<uint8_t>({f.height, f.width}, static_cast<uint8_t*>(data), owner);
}

// NaN in Options means "keep the camera's value"; Python says None.
double OptionalNumber(const py::object& value) { return value.is_none() ? NAN : value.cast<double>(); }
py::object OptionalNumber(double value) { return std::isnan(value) ? py::none() : py::cast(value); }

// Options' defaults by setting name: the defaults of photopose.drivers.aravis.AravisSource.
py::dict DefaultsDict() {
  const Options o;
  py::dict d;
  d["address"] = o.address, d["serial"] = o.serial, d["discovery_addresses"] = o.discovery_addresses;
  d["discovery_interface"] = o.discovery_interface, d["discovery_timeout_s"] = o.discovery_timeout_s;
  d["interface_address"] = o.interface_address, d["pixel_format"] = o.pixel_format;
  d["exposure_us"] = OptionalNumber(o.exposure_us), d["gain"] = OptionalNumber(o.gain);
  d["frame_rate_hz"] = OptionalNumber(o.frame_rate_hz);
  d["roi"] = o.roi.IsSet() ? py::cast(std::array<int, 4>{o.roi.x, o.roi.y, o.roi.width, o.roi.height}) : py::none();
  d["packet_size"] = o.packet_size, d["trigger"] = ToString(o.trigger), d["trigger_line"] = o.trigger_line;
  d["trigger_edge"] = ToString(o.trigger_edge), d["n_buffers"] = o.n_buffers;
  d["reconnect_min_s"] = o.reconnect_min_s, d["reconnect_max_s"] = o.reconnect_max_s;
  d["link_timeout_s"] = o.link_timeout_s, d["heartbeat_timeout_ms"] = o.heartbeat_timeout_ms;
  return d;
}

}  // namespace

PHOTOPOSE_BINDING(aravis, 60) {
  py::register_exception<LinkError>(m, "AravisLinkError", PyExc_RuntimeError);

  py::class_<Frame>(m, "AravisFrame", "One grab of the aravis driver; `image` only when status is 'ok'.")
      .def_property_readonly("status", [](const Frame& f) { return ToString(f.status); })
      .def_readonly("frame_id", &Frame::frame_id)
      .def_readonly("timestamp_ns", &Frame::timestamp_ns)
      .def_readonly("device_timestamp_ns", &Frame::device_timestamp_ns)
      .def_readonly("handed_ns", &Frame::handed_ns)
      .def_property_readonly("image", &Image, "uint8/uint16 array viewing the buffer (no copy), or None");

  // Every setting is required here: AravisSource passes them all, its defaults being `defaults`.
  py::class_<Camera> camera(m, "AravisCamera", "GigE Vision camera opened by IP address, or by serial number in an explicit discovery scope.");
  camera.attr("defaults") = DefaultsDict();
  camera
      .def(py::init([](const std::string& address, const std::string& serial,
                       const std::vector<std::string>& discovery_addresses, const std::string& discovery_interface,
                       double discovery_timeout_s, const std::string& interface_address,
                       const std::string& pixel_format, const py::object& exposure_us, const py::object& gain,
                       const py::object& frame_rate_hz, const std::optional<std::array<int, 4>>& roi, int packet_size,
                       const std::string& trigger, const std::string& trigger_line, const std::string& trigger_edge,
                       int n_buffers, double reconnect_min_s, double reconnect_max_s, double link_timeout_s,
                       int heartbeat_timeout_ms) {
             Options o;
             o.address = address, o.serial = serial, o.interface_address = interface_address;
             o.discovery_addresses = discovery_addresses, o.discovery_interface = discovery_interface;
             o.discovery_timeout_s = discovery_timeout_s;
             o.link_timeout_s = link_timeout_s, o.heartbeat_timeout_ms = heartbeat_timeout_ms;
             o.pixel_format = pixel_format;
             o.exposure_us = OptionalNumber(exposure_us), o.gain = OptionalNumber(gain);
             o.frame_rate_hz = OptionalNumber(frame_rate_hz);
             if (roi) o.roi = {(*roi)[0], (*roi)[1], (*roi)[2], (*roi)[3]};
             o.packet_size = packet_size;
             o.trigger = ParseTriggerMode(trigger), o.trigger_line = trigger_line;
             o.trigger_edge = ParseTriggerEdge(trigger_edge);
             o.n_buffers = n_buffers, o.reconnect_min_s = reconnect_min_s, o.reconnect_max_s = reconnect_max_s;
             return std::make_unique<Camera>(o);
           }),
           py::kw_only(), py::arg("address"), py::arg("serial"), py::arg("discovery_addresses"),
           py::arg("discovery_interface"), py::arg("discovery_timeout_s"), py::arg("interface_address"),
           py::arg("pixel_format"), py::arg("exposure_us").none(true), py::arg("gain").none(true),
           py::arg("frame_rate_hz").none(true), py::arg("roi").none(true), py::arg("packet_size"), py::arg("trigger"),
           py::arg("trigger_line"), py::arg("trigger_edge"), py::arg("n_buffers"), py::arg("reconnect_min_s"),
           py::arg("reconnect_max_s"), py::arg("link_timeout_s"), py::arg("heartbeat_timeout_ms"))
      .def("open", &Camera::Open, py::call_guard<py::gil_scoped_release>())
      .def("close", &Camera::Close, py::call_guard<py::gil_scoped_release>())
      .def("grab", &Camera::Grab, py::arg("timeout_s"), py::call_guard<py::gil_scoped_release>(),
           "Waits (GIL released) for the next frame; raises AravisLinkError when the camera is lost.")
      .def("stats", [](const Camera& c) { return StatsDict(c.ReadStats()); })
      .def("info", [](Camera& c) {
        Info info;
        {
          py::gil_scoped_release release;
          info = c.ReadInfo();
        }
        return InfoDict(info);
      })
      .def_property_readonly("connected", &Camera::connected)
      .def_property_readonly("address", &Camera::address, "the address in use (found by discovery when opened by serial)");
}
