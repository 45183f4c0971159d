#include <algorithm>
#include <string>
#include <vector>

#include "registry.h"

namespace photopose::bindings {
namespace {
struct Entry {
  const char* name;
  int order;
  BindFn fn;
};
std::vector<Entry>& Entries() {
  static std::vector<Entry> entries;
  return entries;
}
}  // namespace

bool Register(const char* name, int order, BindFn fn) {
  Entries().push_back({name, order, fn});
  return true;
}

void BindAll(pybind11::module_& m) {
  auto entries = Entries();
  std::stable_sort(entries.begin(), entries.end(),
                   [](const Entry& a, const Entry& b) { return a.order < b.order || (a.order == b.order && std::string(a.name) < b.name); });
  for (const Entry& e : entries) e.fn(m);
}

}  // namespace photopose::bindings

PYBIND11_MODULE(_core, m) {
  m.doc() = "photopose C++ core (geometry, detection, cameras, resection, bundle adjustment, drivers)";
  photopose::bindings::BindAll(m);
}
