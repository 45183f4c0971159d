// photopose._core.ModbusLink / ModbusServerCore: thin bindings of drivers/modbus. The GIL is
// released around every call that waits on the network. A LinkError becomes
// ModbusLinkError(errno, message), an OSError subclass; photopose.drivers.modbus wraps both.
#include <pybind11/stl.h>

#include "modbus/link.h"
#include "registry.h"

namespace py = pybind11;
using namespace photopose::modbus;

PHOTOPOSE_BINDING(modbus, 70) {
  PYBIND11_CONSTINIT static py::gil_safe_call_once_and_store<py::object> link_error;
  link_error.call_once_and_store_result(
      [&]() { return py::object(py::exception<LinkError>(m, "ModbusLinkError", PyExc_OSError)); });
  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const LinkError& e) {
      py::tuple args = py::make_tuple(e.errnum(), e.what());
      PyErr_SetObject(link_error.get_stored().ptr(), args.ptr());
    }
  });

  using release = py::call_guard<py::gil_scoped_release>;
  py::class_<Client>(m, "ModbusLink", "Modbus TCP client on libmodbus: raw holding registers.")
      .def(py::init([](const std::string& host, int port, int unit, double timeout_s) {
             return std::make_unique<Client>(ClientOptions{host, port, unit, timeout_s});
           }),
           py::arg("host"), py::arg("port") = 502, py::arg("unit") = 1, py::arg("timeout_s") = 1.0)
      .def("connect", &Client::Connect, release())
      .def("close", &Client::Close, release())
      .def_property_readonly("connected", &Client::connected)
      .def("read_holding", &Client::ReadHolding, py::arg("address"), py::arg("count"), release())
      .def("write_holding", &Client::WriteHolding, py::arg("address"), py::arg("values"), release());

  py::class_<Server>(m, "ModbusServerCore", "Modbus TCP server on libmodbus serving holding registers from a thread.")
      .def(py::init([](const std::string& host, int port, int registers, int max_clients) {
             return std::make_unique<Server>(ServerOptions{host, port, registers, max_clients});
           }),
           py::arg("host") = "127.0.0.1", py::arg("port") = 502, py::arg("registers") = 1000,
           py::arg("max_clients") = 4)
      .def("start", &Server::Start, release())
      .def("stop", &Server::Stop, release())
      .def_property_readonly("running", &Server::running)
      .def_property_readonly("port", &Server::port)
      .def_property_readonly("requests", &Server::requests)
      .def_property_readonly("clients", &Server::clients)
      .def("read", &Server::Read, py::arg("address"), py::arg("count"), release())
      .def("write", &Server::Write, py::arg("address"), py::arg("values"), release());

  m.def("modbus_error_text", &ErrorText, py::arg("errnum"), "libmodbus's message for an errno or EMBX* code.");
  m.def("modbus_is_exception_reply", [](int errnum) { return LinkError(errnum, "").is_exception_reply(); },
        py::arg("errnum"), "True for a Modbus exception reply (the link itself is fine).");
  m.attr("MODBUS_MAX_READ") = kMaxReadRegisters;
  m.attr("MODBUS_MAX_WRITE") = kMaxWriteRegisters;
}
