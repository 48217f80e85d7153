# app: the `volroam` command. Wires volume (and later renderer, xr) together.
file(GLOB APP_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_executable(volroam ${APP_SOURCES})
target_link_libraries(volroam PRIVATE volume renderer xr CLI11::CLI11 volroam_warnings)
target_compile_definitions(volroam PRIVATE VOLROAM_SCENES_DIR="${PROJECT_SOURCE_DIR}/scenes")
