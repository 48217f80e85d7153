// Buffers and images with their memory, each a move-only owner, created with an intent
// (device-local, CPU upload, CPU readback) rather than raw memory flags, and always named.
#pragma once

#include <cstdint>
#include <string>

#include "renderer/context.h"
#include "renderer/vk_owner.h"

namespace volroam {

enum class MemoryIntent {
  DeviceLocal,  // GPU only
  Upload,       // written by the CPU (host visible, coherent, persistently mapped)
  Readback,     // read by the CPU (host visible, coherent, cached when available)
};

// Memory for `req` of a type with `flags`, named `name + "/memory"` (the caller binds it).
MemoryOwner allocateMemory(const Context& ctx, const VkMemoryRequirements& req, VkMemoryPropertyFlags flags,
                           const std::string& name);

struct Buffer {
  BufferOwner buffer;
  MemoryOwner memory;
  void* mapped = nullptr;  // host-visible intents only
  VkDeviceSize size = 0;
  VkBuffer get() const { return buffer.get(); }
};

Buffer createBuffer(const Context& ctx, VkDeviceSize size, VkBufferUsageFlags usage,
                    MemoryIntent intent, const std::string& name);

struct ImageDesc {
  VkImageType type = VK_IMAGE_TYPE_3D;
  VkImageViewType view_type = VK_IMAGE_VIEW_TYPE_3D;
  VkFormat format = VK_FORMAT_R16_UNORM;
  VkExtent3D extent{1, 1, 1};
  std::uint32_t layers = 1;
  VkImageUsageFlags usage = VK_IMAGE_USAGE_SAMPLED_BIT | VK_IMAGE_USAGE_TRANSFER_DST_BIT;
  std::uint32_t mip_levels = 1;  // the view covers all of them
};

struct Image {
  ImageOwner image;
  MemoryOwner memory;
  ImageViewOwner view;
  ImageDesc desc;
  VkImage get() const { return image.get(); }
};

Image createImage(const Context& ctx, const ImageDesc& desc, const std::string& name);

// Device-local image filled from `bytes` (tightly packed) and left in `final_layout` (setup only:
// waits for the copy).
Image createImageWithData(const Context& ctx, const ImageDesc& desc, const void* bytes,
                          VkDeviceSize byte_count, VkImageLayout final_layout,
                          const std::string& name);

// A one-image barrier between two (stage, access, layout) states, the whole colour image unless
// `range` names part of it (some mip levels).
inline constexpr VkImageSubresourceRange kWholeColourImage{VK_IMAGE_ASPECT_COLOR_BIT, 0, VK_REMAINING_MIP_LEVELS, 0,
                                                           VK_REMAINING_ARRAY_LAYERS};
void imageBarrier(VkCommandBuffer cmd, VkImage image, VkPipelineStageFlags src_stage,
                  VkAccessFlags src_access, VkImageLayout old_layout, VkPipelineStageFlags dst_stage,
                  VkAccessFlags dst_access, VkImageLayout new_layout,
                  const VkImageSubresourceRange& range = kWholeColourImage);

// A whole-buffer barrier between two (stage, access) states.
void bufferBarrier(VkCommandBuffer cmd, VkBuffer buffer, VkPipelineStageFlags src_stage, VkAccessFlags src_access,
                   VkPipelineStageFlags dst_stage, VkAccessFlags dst_access);

// True when `format` can be sampled with linear filtering from optimal-tiling images.
bool supportsLinearSampling(const Context& ctx, VkFormat format);

}  // namespace volroam
