# renderer: the Vulkan ray caster over the cut (context, brick atlas, page table, stereo ray
# casting, reference renderer and image metric). Depends on volume only.
find_program(GLSLANG_VALIDATOR glslangValidator REQUIRED)

# Shaders compile at build time into headers holding uint32_t arrays; --depfile lists the
# #includes, so editing shaders/gpu_shared.h rebuilds the SPIR-V and the C++ that embeds it.
set(SHADER_DIR ${PROJECT_SOURCE_DIR}/shaders)
set(SHADER_OUT ${CMAKE_CURRENT_BINARY_DIR}/shaders)
file(MAKE_DIRECTORY ${SHADER_OUT})
set(SHADER_HEADERS)
foreach(shader raycast.comp present.comp mesh.vert mesh.frag)
  string(REPLACE "." "_" symbol ${shader})
  string(REPLACE "_comp" "" symbol ${symbol})  # raycast_spv, present_spv; mesh_vert_spv, mesh_frag_spv
  set(out ${SHADER_OUT}/${shader}.spv.h)
  add_custom_command(
    OUTPUT ${out}
    COMMAND ${GLSLANG_VALIDATOR} -V --target-env vulkan1.2 -I${SHADER_DIR} --vn ${symbol}_spv
            --depfile ${out}.d -o ${out} ${SHADER_DIR}/${shader}
    MAIN_DEPENDENCY ${SHADER_DIR}/${shader}
    DEPFILE ${out}.d
    COMMENT "glslang ${shader}"
    VERBATIM)
  list(APPEND SHADER_HEADERS ${out})
endforeach()

file(GLOB RENDERER_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(renderer STATIC ${RENDERER_SOURCES} ${SHADER_HEADERS})
target_include_directories(renderer PRIVATE ${SHADER_OUT})
target_link_libraries(renderer PUBLIC volume Vulkan::Vulkan PRIVATE PNG::PNG volroam_warnings)
# Vulkan create-info structs are written with designated initializers that name only what
# differs from zero (STYLE.md); GCC's -Wextra would flag every omitted member.
target_compile_options(renderer PRIVATE -Wno-missing-field-initializers)

# Context geometry: tinygltf is compiled once, in gltf_loader.cpp (TINYGLTF_IMPLEMENTATION), rather
# than linked from Debian's libtinygltf.so; its implementation includes <stb_image.h> from
# /usr/include/stb and <nlohmann/json.hpp>. SYSTEM so their warnings do not fail -Werror builds.
find_path(TINYGLTF_INCLUDE_DIR tiny_gltf.h REQUIRED)
find_path(STB_INCLUDE_DIR stb_image.h PATH_SUFFIXES stb REQUIRED)
target_include_directories(renderer SYSTEM PRIVATE ${TINYGLTF_INCLUDE_DIR} ${STB_INCLUDE_DIR})
target_link_libraries(renderer PRIVATE nlohmann_json::nlohmann_json)
# OpenColorIO 2.1's CMake config points at a non-existent /include: use pkg-config.
pkg_check_modules(OCIO REQUIRED IMPORTED_TARGET OpenColorIO)
target_link_libraries(renderer PRIVATE PkgConfig::OCIO)
