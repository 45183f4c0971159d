find_package(Ceres REQUIRED)
photopose_library(photopose_bundle
  SOURCES bundle.cc
  DEPS photopose_geometry Ceres::ceres)
photopose_test(bundle_test SOURCES bundle_test.cc DEPS photopose_bundle)
photopose_python_link(photopose_bundle)
