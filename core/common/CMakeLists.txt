add_library(photopose_common INTERFACE)
target_include_directories(photopose_common INTERFACE ${PROJECT_SOURCE_DIR}/core)
target_link_libraries(photopose_common INTERFACE Eigen3::Eigen)
