# GigE Vision camera driver on libaravis-0.8 (see camera.h); options.h is the pure layer.
find_package(PkgConfig REQUIRED)
pkg_check_modules(ARAVIS REQUIRED IMPORTED_TARGET aravis-0.8)

photopose_library(photopose_aravis
  SOURCES options.cc gvcp.cc camera.cc
  DEPS photopose_common PkgConfig::ARAVIS Threads::Threads)
photopose_test(aravis_test SOURCES aravis_test.cc DEPS photopose_aravis)
photopose_python_link(photopose_aravis)
