photopose_library(photopose_resection
  SOURCES resection.cc
  DEPS photopose_camera photopose_geometry photopose_common Eigen3::Eigen)
photopose_test(resection_test SOURCES resection_test.cc DEPS photopose_resection)
photopose_python_link(photopose_resection)
