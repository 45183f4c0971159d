# C++ timing of the detector side by side with OpenCV (libopencv-dev): `make bench`.
photopose_bench(bench_detection SOURCES bench_detection.cc DEPS photopose_detection
  OPENCV core imgproc imgcodecs features2d)
if(TARGET bench_detection)
  target_compile_definitions(bench_detection PRIVATE PHOTOPOSE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
endif()
