# Speed of the resection against OpenCV's solvePnP on the same input (printed table).
photopose_bench(bench_resection SOURCES bench_resection.cc DEPS photopose_resection OPENCV core calib3d)
