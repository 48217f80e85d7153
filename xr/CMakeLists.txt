# xr: pose sources (the recorded head path now; OpenXR and the desktop camera later) and the
# head-path file format. Depends on volume only; knows nothing of the renderer's passes.
file(GLOB XR_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(xr STATIC ${XR_SOURCES})
target_link_libraries(xr PUBLIC volume glm::glm PRIVATE volroam_warnings)
