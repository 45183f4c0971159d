find_package(Python 3.9 REQUIRED COMPONENTS Interpreter Development.Module)
find_package(pybind11 CONFIG REQUIRED)

# Every bind_*.cpp registers itself (see registry.h), so a new core module adds one file here
# and nothing else.
# No link-time optimisation: the hot code is in the core's static libraries, which are not
# built for LTO, and the LTO link of the module costs minutes on a 2-core machine.
set(CMAKE_INTERPROCEDURAL_OPTIMIZATION OFF)
file(GLOB BIND_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/bind_*.cpp)
pybind11_add_module(_core module.cpp ${BIND_SOURCES})
target_include_directories(_core PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
target_compile_options(_core PRIVATE ${PHOTOPOSE_WARNINGS})
# Each area's library appends itself to this property (photopose_python_link).
get_property(PY_LIBS GLOBAL PROPERTY PHOTOPOSE_PYTHON_LIBS)
target_link_libraries(_core PRIVATE ${PY_LIBS})
install(TARGETS _core LIBRARY DESTINATION photopose)
