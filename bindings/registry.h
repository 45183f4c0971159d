#pragma once
// Each bind_<module>.cpp registers a function that adds its classes and functions to
// photopose._core. Registration order is by `order` (geometry types first, since later
// modules use them in signatures and defaults).
//
//   PHOTOPOSE_BINDING(detection, 20) { m.def(...); }

#include <pybind11/pybind11.h>

#include <functional>

namespace photopose::bindings {

using BindFn = void (*)(pybind11::module_&);
bool Register(const char* name, int order, BindFn fn);
void BindAll(pybind11::module_& m);

}  // namespace photopose::bindings

#define PHOTOPOSE_BINDING(name, order)                                                     \
  static void photopose_bind_##name(pybind11::module_& m);                                 \
  [[maybe_unused]] static const bool photopose_registered_##name =                         \
      ::photopose::bindings::Register(#name, order, &photopose_bind_##name);               \
  static void photopose_bind_##name(pybind11::module_& m)
