# tests: one GoogleTest executable per test_*.cpp, discovered by CTest.
find_package(GTest REQUIRED)
include(GoogleTest)
file(GLOB TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/test_*.cpp)
add_library(volroam_test_support STATIC test_support.cpp)
target_link_libraries(volroam_test_support PUBLIC volume GTest::gtest PRIVATE volroam_warnings)
target_compile_definitions(volroam_test_support PRIVATE
  VOLROAM_SOURCE_DIR="${PROJECT_SOURCE_DIR}" VOLROAM_BINARY="$<TARGET_FILE:volroam>")
add_library(volroam_gpu_test_support STATIC gpu_test_support.cpp)  # the GPU suites' context and fixture
target_link_libraries(volroam_gpu_test_support PUBLIC renderer GTest::gtest PRIVATE volroam_warnings)
foreach(src ${TEST_SOURCES})
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src})
  target_link_libraries(${name} PRIVATE volroam_test_support xr GTest::gtest_main volroam_warnings)
  if(name MATCHES "^test_render|^test_gltf|^test_colour_management|^test_scene|^test_governor|^test_mesh_pass")
    target_link_libraries(${name} PRIVATE renderer volroam_gpu_test_support)  # issue 5's Vulkan tests; issue 6's glTF, OCIO
  endif()
  if(name MATCHES "^test_frame_loop|^test_xr_run")
    target_link_libraries(${name} PRIVATE volroam_loop)  # issue 8: the frame loop with stand-ins
  endif()
  if(name STREQUAL "test_mesh_pass" OR name STREQUAL "test_render_cli")
    target_link_libraries(${name} PRIVATE PNG::PNG)  # PNG textures written, frames read back
  endif()
  target_compile_definitions(${name} PRIVATE
    VOLROAM_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
    VOLROAM_BINARY="$<TARGET_FILE:volroam>")
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 600)
endforeach()

# Google Benchmark programs (not tests), built when libbenchmark-dev is installed (docs/BENCHMARKS.md,
# Table 4): bench_empty_space times the empty-space boxes' build and update on the CPU,
# bench_occupied_box the occupied box the brick atlas computes per staged brick, and the render
# thread's CPU time per frame with it computed at staging or on the atlas's worker.
find_package(benchmark CONFIG QUIET)
if(benchmark_FOUND)
  foreach(name bench_empty_space bench_occupied_box)
    add_executable(${name} ${name}.cpp)
    target_link_libraries(${name} PRIVATE renderer benchmark::benchmark volroam_warnings)
    target_compile_definitions(${name} PRIVATE VOLROAM_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  endforeach()
else()
  message(STATUS "Google Benchmark not found (libbenchmark-dev): bench_empty_space and bench_occupied_box are not built")
endif()
