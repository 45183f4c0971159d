photopose_library(photopose_detection
  SOURCES detector.cc
  DEPS photopose_common Eigen3::Eigen)
photopose_test(detection_test SOURCES detection_test.cc DEPS photopose_detection)
photopose_python_link(photopose_detection)
