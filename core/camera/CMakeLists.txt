photopose_library(photopose_camera
  SOURCES camera.cc
  DEPS photopose_common Eigen3::Eigen)
photopose_test(camera_test SOURCES camera_test.cc DEPS photopose_camera)
photopose_python_link(photopose_camera)
