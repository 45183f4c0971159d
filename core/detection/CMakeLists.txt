photopose_library(photopose_detection
  SOURCES detector.cc
  DEPS photopose_common Eigen3::Eigen)
photopose_test(detection_test SOURCES detection_test.cc DEPS photopose_detection)
photopose_python_link(photopose_detection)

# Fuzz test: the detector's sources compiled again with AddressSanitizer and UBSan.
if(PHOTOPOSE_BUILD_TESTS)
  add_executable(detection_fuzz detection_fuzz.cc detector.cc)
  target_link_libraries(detection_fuzz PRIVATE photopose_common Eigen3::Eigen)
  target_compile_options(detection_fuzz PRIVATE ${PHOTOPOSE_WARNINGS} -O1 -g -fsanitize=address,undefined
                         -fno-sanitize-recover=all -fno-omit-frame-pointer)
  target_link_options(detection_fuzz PRIVATE -fsanitize=address,undefined)
  add_test(NAME detection_fuzz COMMAND detection_fuzz 4)
endif()
