photopose_library(photopose_geometry
  SOURCES rotation.cc pose.cc datum.cc control_frame.cc
  DEPS photopose_common Eigen3::Eigen)
photopose_test(geometry_test SOURCES geometry_test.cc DEPS photopose_geometry)
photopose_python_link(photopose_geometry)
