# Mock GigE Vision camera: Aravis's own fake GV camera serving given image files over
# real GVCP/GVSP on a loopback address. Used by tests/test_camera_driver*.py and the bench.
find_package(PkgConfig REQUIRED)
pkg_check_modules(ARAVIS REQUIRED IMPORTED_TARGET aravis-0.8)
pkg_check_modules(LIBPNG REQUIRED IMPORTED_TARGET libpng)

add_executable(photopose-mock-gige main.c images.c)
target_compile_options(photopose-mock-gige PRIVATE -Wall -Wextra -Wno-unused-parameter)
target_link_libraries(photopose-mock-gige PRIVATE PkgConfig::ARAVIS PkgConfig::LIBPNG)
# Installed into the venv's bin/ (scikit-build-core's scripts dir), beside `photopose`.
if(DEFINED SKBUILD_SCRIPTS_DIR)
  install(TARGETS photopose-mock-gige RUNTIME DESTINATION ${SKBUILD_SCRIPTS_DIR})
endif()
