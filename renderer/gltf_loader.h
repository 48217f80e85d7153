// Context geometry (a patient table, a catheter) from glTF 2.0 files, .gltf or .glb, in the
// project's own types. Only gltf_loader.cpp sees tinygltf; it also validates what tinygltf accepts.
#pragma once

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include <glm/mat4x4.hpp>
#include <glm/vec2.hpp>
#include <glm/vec3.hpp>
#include <glm/vec4.hpp>

#include "volume/expected.h"

namespace volroam {

// A decoded image, 8-bit RGBA rows top to bottom; glTF base colour textures are sRGB-encoded.
struct MeshTexture {
  std::uint32_t width = 0, height = 0;
  std::vector<std::uint8_t> rgba8;  // width * height * 4
};

// One triangle list, already placed in the world: the renderer draws it with world_from_mesh.
struct MeshPrimitive {
  std::string name;  // "mesh 'table' primitive 0 (node 'legs')", for debug names
  std::vector<glm::vec3> positions;
  std::vector<glm::vec3> normals;      // per vertex; computed flat (glTF rule) when the file has none
  std::vector<glm::vec2> uvs;          // the base colour texture's set; empty without a texture
  std::vector<std::uint32_t> indices;  // triangles, every value < positions.size()
  glm::vec4 base_colour_factor{1.0f};  // linear, multiplies the texture
  int base_colour_texture = -1;        // index into ContextModel::textures, -1 for none
  enum class AlphaMode { Opaque, Mask, Blend } alpha_mode = AlphaMode::Opaque;
  float alpha_cutoff = 0.5f;        // for Mask
  bool double_sided = false;        // false: cull back faces
  glm::mat4 world_from_mesh{1.0f};  // the node hierarchy's product, root first
};

struct ContextModel {
  // One entry per (node, primitive) drawn by the scene: a mesh used by two nodes appears twice.
  std::vector<MeshPrimitive> primitives;
  std::vector<MeshTexture> textures;
  // Features the file uses that are not drawn (skins, animations, morph targets, cameras,
  // optional extensions, non-triangle primitives): one line each, "<file>: <what>".
  std::vector<std::string> warnings;
};

// Loads and validates a .gltf (JSON, external or data-URI buffers) or .glb file. Failures are one
// line, "<file>: <problem>"; a required extension gives "<file>: unsupported required extension X".
Expected<ContextModel> loadGltf(const std::filesystem::path& path);

}  // namespace volroam
