find_package(PkgConfig REQUIRED)
pkg_check_modules(LIBMODBUS REQUIRED IMPORTED_TARGET libmodbus>=3.1)
photopose_library(photopose_modbus
  SOURCES link.cc
  DEPS photopose_common PkgConfig::LIBMODBUS Threads::Threads)
photopose_test(modbus_test SOURCES modbus_test.cc DEPS photopose_modbus)
photopose_python_link(photopose_modbus)
