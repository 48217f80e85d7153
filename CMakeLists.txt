# VolRoam: out-of-core, error-controlled multi-resolution volume rendering for VR.
# Targets mirror the folders; the dependency graph is a DAG the build enforces:
#   volume (CPU core, no Vulkan/OpenXR) <- renderer <- app;  xr <- app.
cmake_minimum_required(VERSION 3.25)
project(VolRoam VERSION 0.1.0 LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE RelWithDebInfo CACHE STRING "Build type" FORCE)
endif()

option(VOLROAM_WERROR "Treat warnings as errors (CI builds)" OFF)
option(VOLROAM_TESTS "Build the tests" ON)
# Expensive invariant checks (the cut invariant after every frame, ...) in addition to the
# always-on VR_CHECKs. On in the test build; test with `#if VOLROAM_DEBUG_CHECKS`.
option(VOLROAM_DEBUG_CHECKS "Run the expensive per-frame invariant checks" OFF)

# Warnings for the project's own code only (third-party headers are SYSTEM).
add_library(volroam_warnings INTERFACE)
target_compile_options(volroam_warnings INTERFACE -Wall -Wextra -Wpedantic -Wshadow
  -Wnon-virtual-dtor -Wcast-align -Wunused -Woverloaded-virtual -Wdouble-promotion
  # Create-info style structs are filled with designated initializers naming only what differs
  # from the defaults (STYLE.md); -Wextra would flag every omitted member.
  -Wno-missing-field-initializers
  -Wformat=2 -Wimplicit-fallthrough)
target_compile_definitions(volroam_warnings INTERFACE VOLROAM_DEBUG_CHECKS=$<BOOL:${VOLROAM_DEBUG_CHECKS}>)
if(VOLROAM_WERROR)
  target_compile_options(volroam_warnings INTERFACE -Werror)
endif()

# ---- Dependencies (Debian 12 packages; see docs/ARCHITECTURE.md for the traps) ----
find_package(Threads REQUIRED)
find_package(ZLIB REQUIRED)
find_package(glm CONFIG REQUIRED)
find_package(nlohmann_json CONFIG REQUIRED)
find_package(CLI11 CONFIG REQUIRED)
find_package(PkgConfig REQUIRED)
find_package(Vulkan REQUIRED)
find_package(PNG REQUIRED)

# Teem ships no CMake config.
find_library(TEEM_LIBRARY teem REQUIRED)
find_path(TEEM_INCLUDE_DIR teem/nrrd.h REQUIRED)
add_library(teem::teem UNKNOWN IMPORTED)
set_target_properties(teem::teem PROPERTIES IMPORTED_LOCATION ${TEEM_LIBRARY}
  INTERFACE_INCLUDE_DIRECTORIES ${TEEM_INCLUDE_DIR})

# nifti2's CMake config points at a non-existent libznz path: find the libraries directly.
find_library(NIFTI2_LIBRARY nifti2 REQUIRED)
find_library(ZNZ_LIBRARY znz REQUIRED)
find_path(NIFTI_INCLUDE_DIR nifti2_io.h PATH_SUFFIXES nifti REQUIRED)
add_library(nifti::nifti2 UNKNOWN IMPORTED)
set_target_properties(nifti::nifti2 PROPERTIES IMPORTED_LOCATION ${NIFTI2_LIBRARY}
  INTERFACE_INCLUDE_DIRECTORIES ${NIFTI_INCLUDE_DIR}
  INTERFACE_LINK_LIBRARIES "${ZNZ_LIBRARY};ZLIB::ZLIB;m")

enable_testing()

add_subdirectory(volume)
add_subdirectory(renderer)
add_subdirectory(xr)
add_subdirectory(app)
if(VOLROAM_TESTS)
  add_subdirectory(tests)
endif()
