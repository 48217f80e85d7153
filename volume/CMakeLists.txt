# volume: the CPU core (volumes in, brick octree, brick store, TF-aware error, cut update,
# pre-integration, streaming). Links no Vulkan and no OpenXR, so all of it tests anywhere.
file(GLOB VOLUME_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(volume STATIC ${VOLUME_SOURCES})
target_include_directories(volume PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(volume
  PUBLIC glm::glm nlohmann_json::nlohmann_json Threads::Threads
  PRIVATE volroam_warnings teem::teem nifti::nifti2 ZLIB::ZLIB)
