# Shared helpers so each area's CMakeLists.txt stays a few lines long.

set(PHOTOPOSE_WARNINGS -Wall -Wextra -Wno-unused-parameter)

# photopose_library(NAME SOURCES a.cc b.cc DEPS dep1 dep2)
# One static library per core area; its headers are included as "area/header.h".
function(photopose_library name)
  cmake_parse_arguments(ARG "" "" "SOURCES;DEPS" ${ARGN})
  add_library(${name} STATIC ${ARG_SOURCES})
  target_include_directories(${name} PUBLIC ${PROJECT_SOURCE_DIR}/core ${PROJECT_SOURCE_DIR}/drivers)
  target_compile_options(${name} PRIVATE ${PHOTOPOSE_WARNINGS})
  target_link_libraries(${name} PUBLIC ${ARG_DEPS})
endfunction()

# photopose_test(NAME SOURCES x_test.cc DEPS lib)
# A GoogleTest executable registered with ctest, built next to what it tests.
function(photopose_test name)
  if(NOT PHOTOPOSE_BUILD_TESTS)
    return()
  endif()
  cmake_parse_arguments(ARG "" "" "SOURCES;DEPS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  target_compile_options(${name} PRIVATE ${PHOTOPOSE_WARNINGS})
  target_link_libraries(${name} PRIVATE ${ARG_DEPS} GTest::gtest GTest::gtest_main)
  add_test(NAME ${name} COMMAND ${name})
endfunction()

# Adds every immediate subdirectory of the current source dir that has a CMakeLists.txt,
# so a new area is picked up without editing a shared list. Targets may reference each
# other in any order: CMake resolves target names at generate time.
function(photopose_add_subdirectories)
  file(GLOB children LIST_DIRECTORIES true RELATIVE ${CMAKE_CURRENT_SOURCE_DIR} ${CMAKE_CURRENT_SOURCE_DIR}/*)
  list(SORT children)
  foreach(child ${children})
    if(IS_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR}/${child} AND EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${child}/CMakeLists.txt)
      add_subdirectory(${child})
    endif()
  endforeach()
endfunction()

# photopose_python_link(lib ...): link these libraries into the Python module photopose._core.
function(photopose_python_link)
  set_property(GLOBAL APPEND PROPERTY PHOTOPOSE_PYTHON_LIBS ${ARGN})
endfunction()

# photopose_bench(NAME SOURCES b.cc DEPS lib OPENCV core imgproc ...)
# A C++ benchmark timed side by side with OpenCV; skipped (with a message) without OpenCV.
function(photopose_bench name)
  cmake_parse_arguments(ARG "" "" "SOURCES;DEPS;OPENCV" ${ARGN})
  find_package(OpenCV QUIET COMPONENTS ${ARG_OPENCV})
  if(NOT OpenCV_FOUND)
    message(STATUS "${name}: OpenCV not found, not built")
    return()
  endif()
  add_executable(${name} ${ARG_SOURCES})
  target_compile_options(${name} PRIVATE ${PHOTOPOSE_WARNINGS})
  target_include_directories(${name} PRIVATE ${OpenCV_INCLUDE_DIRS})
  target_link_libraries(${name} PRIVATE ${ARG_DEPS} ${OpenCV_LIBS})
endfunction()
