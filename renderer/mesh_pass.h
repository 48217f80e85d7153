// Context geometry (glTF meshes: a table, a catheter) drawn per eye before the ray cast, in the
// same command buffer: one render pass per eye into premultiplied RGBA32F colour and R32F copies
// of the window depth (a D32 depth buffer does the depth test), read by the ray caster
// (gpu_shared.h, kBindingMeshColour / kBindingMeshDepth). Three subpasses:
//   0. OPAQUE and MASK primitives (MASK discards alpha < cutoff: no colour, no depth), into the
//      opaque layers (eye). Rays stop at this depth; the volume composites over this colour.
//   1. BLEND primitives, sorted back to front per eye by the distance of their bounds' centre,
//      blended premultiplied ("over") into the blended layers (eye + kMeshBlendLayer), depth
//      tested against the opaque geometry, writing no depth.
//   2. BLEND primitives again, depth only: the nearest blended depth, into the blended layer.
// The ray caster composites front to back: volume up to the nearest blended surface, the blended
// layer, volume from there to the opaque depth, the opaque layer. Exact for one blended surface
// per pixel; where blended surfaces overlap, the volume between them is composited in front of
// all of them (the blended layer is one layer at the nearest depth), and triangles inside one
// primitive are drawn in file order, not sorted.
// Back faces are culled unless the material is doubleSided (glTF: counter-clockwise is front; a
// transform with a negative determinant flips the winding, as the spec says).
#pragma once

#include <cstdint>
#include <span>
#include <vector>

#include <glm/mat4x4.hpp>

#include "renderer/context.h"
#include "renderer/gltf_loader.h"
#include "renderer/gpu_resources.h"
#include "renderer/stereo_view.h"

namespace volroam {

// One placed model: its primitives (already placed by their own world_from_mesh) and the
// renderer-world transform (renderer world = the volume box centred at the origin).
struct ContextMeshInstance {
  const ContextModel* model = nullptr;
  glm::dmat4 world_from_model{1.0};
};

class MeshPass {
 public:
  // Targets for `slots` frame slots of width x height pixels per eye (colour and depth copies
  // with 4 layers: opaque eye 0, 1, blended eye 0, 1).
  MeshPass(const Context& ctx, std::uint32_t width, std::uint32_t height, std::uint32_t slots);
  ~MeshPass();
  MeshPass(const MeshPass&) = delete;
  MeshPass& operator=(const MeshPass&) = delete;

  // Uploads the meshes and their base colour textures (replacing any earlier ones). The caller
  // makes sure no frame using the old resources is in flight.
  void setMeshes(std::span<const ContextMeshInstance> meshes);
  bool empty() const { return draws_.empty(); }

  // Clears all layers of `slot` (colour 0, depth 1) and draws every mesh per eye; leaves the
  // targets in GENERAL, visible to compute shader reads.
  void record(VkCommandBuffer cmd, std::uint32_t slot, const StereoView& view) const;

  VkImageView colourView(std::uint32_t slot) const { return targets_[slot].colour.view.get(); }
  VkImageView depthView(std::uint32_t slot) const { return targets_[slot].depth_copy.view.get(); }

 private:
  struct Target {
    Image colour, depth_copy;             // 4 layers each, storage + colour attachment
    ImageOwner depth;                     // D32, one layer, reused by both eyes
    MemoryOwner depth_memory;
    ImageViewOwner depth_view;
    ImageViewOwner colour_layer[4], copy_layer[4];
    VkFramebuffer framebuffer[2] = {VK_NULL_HANDLE, VK_NULL_HANDLE};
  };
  struct Texture {                        // a sampled base colour texture (or the 1x1 white one)
    Image image;                          // with its mip chain and a view of all of it
    SamplerOwner sampler;
  };
  enum Kind { kOpaque, kMask, kBlendColour, kBlendDepth, kKinds };
  struct Draw {
    Buffer vertices, indices;
    std::uint32_t index_count = 0;
    glm::dmat4 world_from_mesh{1.0};
    glm::dvec3 centre{0.0};               // of the bounds, in the renderer's world (blend sorting)
    bool blend = false, mask = false, double_sided = false;
    VkDescriptorSet set = VK_NULL_HANDLE;  // base colour texture + material
  };
  void createPipelines();
  VkPipeline createPipeline(Kind kind, bool cull, VkShaderModule vert, VkShaderModule frag);
  void createTargets(std::uint32_t slots);
  Texture createTexture(const MeshTexture& texture, const std::string& name) const;
  void drawAll(VkCommandBuffer cmd, const EyeView& eye, Kind kind, bool blended) const;

  const Context& ctx_;
  std::uint32_t width_, height_;
  VkRenderPass render_pass_ = VK_NULL_HANDLE;
  DescriptorSetLayoutOwner set_layout_;
  PipelineLayoutOwner layout_;
  PipelineOwner pipelines_[kKinds][2];    // [kind][cull back faces]
  std::vector<Target> targets_;
  Texture white_;                         // for untextured primitives
  std::vector<Texture> textures_;
  Buffer materials_;                      // one gpu::MeshMaterial per draw, UBO-aligned
  DescriptorPoolOwner pool_;
  std::vector<Draw> draws_;
};

}  // namespace volroam
