#pragma once
// Error policy: a broken precondition (bad argument, wrong sizes, an Options value out of
// range) throws std::invalid_argument, which pybind11 turns into ValueError. An expected
// failure of a measurement (a code that does not decode, a degenerate geometry found in
// the data) is returned in the result with a reason instead.

#include <sstream>
#include <stdexcept>
#include <string>

namespace photopose {

namespace internal {
template <typename... Args>
std::string Concat(const Args&... args) {
  std::ostringstream out;
  (out << ... << args);
  return out.str();
}
}  // namespace internal

// PHOTOPOSE_CHECK(cond, "message parts", value, ...): throws std::invalid_argument.
#define PHOTOPOSE_CHECK(cond, ...)                                                \
  do {                                                                            \
    if (!(cond)) throw std::invalid_argument(::photopose::internal::Concat(__VA_ARGS__)); \
  } while (0)

}  // namespace photopose
