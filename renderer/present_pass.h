// Frames into images someone else owns (an OpenXR swapchain's, acquired for this frame), on the
// GPU in the frame's own command buffer: no readback, no CPU copy. The colour goes through a small
// compute pass (shaders/present.comp) into 8-bit texels as the target's format stores them, then an
// image copy; the frame's depth (R32F) through a buffer into the D32 target (a colour-to-depth image
// copy is not allowed). The targets are left in the layouts they are handed over in.
#pragma once

#include <array>
#include <cstdint>
#include <map>
#include <span>
#include <utility>
#include <vector>

#include "renderer/context.h"
#include "renderer/gpu_resources.h"

namespace volroam {

// This frame's target images, one per eye, on the renderer's device.
struct PresentTargets {
  std::array<VkImage, 2> colour{};
  VkFormat colour_format = VK_FORMAT_UNDEFINED;  // one isPresentFormat() accepts
  std::array<VkImage, 2> depth{};                // D32_SFLOAT; VK_NULL_HANDLE: no depth
  std::uint32_t width = 0, height = 0;           // the images' size; the overlap with the frame is written
  // The layouts the images are in when handed over and must be left in (OpenXR's for swapchain
  // images); their previous content is discarded.
  VkImageLayout colour_layout = VK_IMAGE_LAYOUT_COLOR_ATTACHMENT_OPTIMAL;
  VkImageLayout depth_layout = VK_IMAGE_LAYOUT_DEPTH_STENCIL_ATTACHMENT_OPTIMAL;
};

// R8G8B8A8 or B8G8R8A8, sRGB or UNORM: the formats the present pass writes.
bool isPresentFormat(VkFormat format);
bool isSrgbFormat(VkFormat format);

class PresentPass {
 public:
  // `colour_views`: the renderer's RGBA32F stereo colour of each frame slot (GENERAL layout).
  PresentPass(const Context& ctx, std::uint32_t width, std::uint32_t height, std::span<const VkImageView> colour_views);
  ~PresentPass();
  PresentPass(const PresentPass&) = delete;
  PresentPass& operator=(const PresentPass&) = delete;

  // Records the copies of slot `slot`'s colour and `depth` (R32F, 2 layers, GENERAL; both written
  // by the ray caster and made visible to compute and transfer reads) into `targets`.
  // `display_referred`: the colour is the display transform's sRGB-encoded output, not linear.
  void record(VkCommandBuffer cmd, std::uint32_t slot, VkImage depth, bool display_referred,
              const PresentTargets& targets);

 private:
  struct Slot {
    Image texels;  // R8G8B8A8_UNORM, 2 layers
    Buffer depth;  // both eyes' depth on its way into the D32 images
    VkDescriptorSet set = VK_NULL_HANDLE;
  };
  VkPipeline pipeline(std::uint32_t transfer, bool bgra);
  void recordColour(VkCommandBuffer cmd, const Slot& s, bool display_referred, const PresentTargets& t);
  void recordDepth(VkCommandBuffer cmd, const Slot& s, VkImage depth, const PresentTargets& t) const;

  const Context& ctx_;
  std::uint32_t width_, height_;
  DescriptorSetLayoutOwner set_layout_;
  PipelineLayoutOwner layout_;
  DescriptorPoolOwner pool_;
  ShaderModuleOwner shader_;
  std::map<std::pair<std::uint32_t, bool>, PipelineOwner> pipelines_;
  std::vector<Slot> slots_;
};

}  // namespace volroam
