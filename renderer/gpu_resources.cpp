#include "renderer/gpu_resources.h"

#include <cstring>

#include "renderer/vk_check.h"

namespace volroam {

MemoryOwner allocateMemory(const Context& ctx, const VkMemoryRequirements& req, VkMemoryPropertyFlags flags,
                           const std::string& name) {
  const VkMemoryAllocateInfo alloc{.sType = VK_STRUCTURE_TYPE_MEMORY_ALLOCATE_INFO,
                                   .allocationSize = req.size,
                                   .memoryTypeIndex = ctx.memoryType(req.memoryTypeBits, flags)};
  VkDeviceMemory memory = VK_NULL_HANDLE;
  VK_CHECK(vkAllocateMemory(ctx.device(), &alloc, nullptr, &memory));
  ctx.name(memory, VK_OBJECT_TYPE_DEVICE_MEMORY, name + "/memory");
  return MemoryOwner(ctx.device(), memory);
}

Buffer createBuffer(const Context& ctx, VkDeviceSize size, VkBufferUsageFlags usage,
                    MemoryIntent intent, const std::string& name) {
  const VkDevice device = ctx.device();
  const VkBufferCreateInfo info{.sType = VK_STRUCTURE_TYPE_BUFFER_CREATE_INFO,
                                .size = size,
                                .usage = usage,
                                .sharingMode = VK_SHARING_MODE_EXCLUSIVE};
  VkBuffer handle = VK_NULL_HANDLE;
  VK_CHECK(vkCreateBuffer(device, &info, nullptr, &handle));
  Buffer b;
  b.buffer = BufferOwner(device, handle);
  b.size = size;
  ctx.name(handle, VK_OBJECT_TYPE_BUFFER, name);
  VkMemoryRequirements req;
  vkGetBufferMemoryRequirements(device, handle, &req);
  VkMemoryPropertyFlags flags = VK_MEMORY_PROPERTY_DEVICE_LOCAL_BIT;
  if (intent != MemoryIntent::DeviceLocal)
    flags = VK_MEMORY_PROPERTY_HOST_VISIBLE_BIT | VK_MEMORY_PROPERTY_HOST_COHERENT_BIT;
  b.memory = allocateMemory(ctx, req, flags, name);
  VK_CHECK(vkBindBufferMemory(device, handle, b.memory.get(), 0));
  if (intent != MemoryIntent::DeviceLocal) VK_CHECK(vkMapMemory(device, b.memory.get(), 0, size, 0, &b.mapped));
  return b;
}

Image createImage(const Context& ctx, const ImageDesc& desc, const std::string& name) {
  const VkDevice device = ctx.device();
  const VkImageCreateInfo info{.sType = VK_STRUCTURE_TYPE_IMAGE_CREATE_INFO,
                               .imageType = desc.type,
                               .format = desc.format,
                               .extent = desc.extent,
                               .mipLevels = desc.mip_levels,
                               .arrayLayers = desc.layers,
                               .samples = VK_SAMPLE_COUNT_1_BIT,
                               .tiling = VK_IMAGE_TILING_OPTIMAL,
                               .usage = desc.usage,
                               .sharingMode = VK_SHARING_MODE_EXCLUSIVE,
                               .initialLayout = VK_IMAGE_LAYOUT_UNDEFINED};
  VkImage handle = VK_NULL_HANDLE;
  VK_CHECK(vkCreateImage(device, &info, nullptr, &handle));
  Image img;
  img.image = ImageOwner(device, handle);
  img.desc = desc;
  ctx.name(handle, VK_OBJECT_TYPE_IMAGE, name);
  VkMemoryRequirements req;
  vkGetImageMemoryRequirements(device, handle, &req);
  img.memory = allocateMemory(ctx, req, VK_MEMORY_PROPERTY_DEVICE_LOCAL_BIT, name);
  VK_CHECK(vkBindImageMemory(device, handle, img.memory.get(), 0));
  const VkImageViewCreateInfo view_info{
      .sType = VK_STRUCTURE_TYPE_IMAGE_VIEW_CREATE_INFO,
      .image = handle,
      .viewType = desc.view_type,
      .format = desc.format,
      .subresourceRange = {VK_IMAGE_ASPECT_COLOR_BIT, 0, desc.mip_levels, 0, desc.layers}};
  VkImageView view = VK_NULL_HANDLE;
  VK_CHECK(vkCreateImageView(device, &view_info, nullptr, &view));
  img.view = ImageViewOwner(device, view);
  ctx.name(view, VK_OBJECT_TYPE_IMAGE_VIEW, name + "/view");
  return img;
}

Image createImageWithData(const Context& ctx, const ImageDesc& desc, const void* bytes,
                          VkDeviceSize byte_count, VkImageLayout final_layout,
                          const std::string& name) {
  Image img = createImage(ctx, desc, name);
  const Buffer staging = createBuffer(ctx, byte_count, VK_BUFFER_USAGE_TRANSFER_SRC_BIT,
                                      MemoryIntent::Upload, name + "/staging");
  std::memcpy(staging.mapped, bytes, byte_count);
  ctx.submitAndWait([&](VkCommandBuffer cmd) {
    imageBarrier(cmd, img.get(), VK_PIPELINE_STAGE_TOP_OF_PIPE_BIT, 0, VK_IMAGE_LAYOUT_UNDEFINED,
                 VK_PIPELINE_STAGE_TRANSFER_BIT, VK_ACCESS_TRANSFER_WRITE_BIT,
                 VK_IMAGE_LAYOUT_TRANSFER_DST_OPTIMAL);
    const VkBufferImageCopy region{.imageSubresource = {VK_IMAGE_ASPECT_COLOR_BIT, 0, 0, desc.layers},
                                   .imageExtent = desc.extent};
    vkCmdCopyBufferToImage(cmd, staging.get(), img.get(), VK_IMAGE_LAYOUT_TRANSFER_DST_OPTIMAL, 1,
                           &region);
    imageBarrier(cmd, img.get(), VK_PIPELINE_STAGE_TRANSFER_BIT, VK_ACCESS_TRANSFER_WRITE_BIT,
                 VK_IMAGE_LAYOUT_TRANSFER_DST_OPTIMAL, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT,
                 VK_ACCESS_SHADER_READ_BIT, final_layout);
  });
  return img;
}

void imageBarrier(VkCommandBuffer cmd, VkImage image, VkPipelineStageFlags src_stage,
                  VkAccessFlags src_access, VkImageLayout old_layout, VkPipelineStageFlags dst_stage,
                  VkAccessFlags dst_access, VkImageLayout new_layout, const VkImageSubresourceRange& range) {
  const VkImageMemoryBarrier barrier{
      .sType = VK_STRUCTURE_TYPE_IMAGE_MEMORY_BARRIER,
      .srcAccessMask = src_access,
      .dstAccessMask = dst_access,
      .oldLayout = old_layout,
      .newLayout = new_layout,
      .srcQueueFamilyIndex = VK_QUEUE_FAMILY_IGNORED,
      .dstQueueFamilyIndex = VK_QUEUE_FAMILY_IGNORED,
      .image = image,
      .subresourceRange = range};
  vkCmdPipelineBarrier(cmd, src_stage, dst_stage, 0, 0, nullptr, 0, nullptr, 1, &barrier);
}

void bufferBarrier(VkCommandBuffer cmd, VkBuffer buffer, VkPipelineStageFlags src_stage, VkAccessFlags src_access,
                   VkPipelineStageFlags dst_stage, VkAccessFlags dst_access) {
  const VkBufferMemoryBarrier barrier{.sType = VK_STRUCTURE_TYPE_BUFFER_MEMORY_BARRIER,
                                      .srcAccessMask = src_access,
                                      .dstAccessMask = dst_access,
                                      .srcQueueFamilyIndex = VK_QUEUE_FAMILY_IGNORED,
                                      .dstQueueFamilyIndex = VK_QUEUE_FAMILY_IGNORED,
                                      .buffer = buffer,
                                      .size = VK_WHOLE_SIZE};
  vkCmdPipelineBarrier(cmd, src_stage, dst_stage, 0, 0, nullptr, 1, &barrier, 0, nullptr);
}

bool supportsLinearSampling(const Context& ctx, VkFormat format) {
  VkFormatProperties p;
  vkGetPhysicalDeviceFormatProperties(ctx.physicalDevice(), format, &p);
  return (p.optimalTilingFeatures & VK_FORMAT_FEATURE_SAMPLED_IMAGE_FILTER_LINEAR_BIT) != 0;
}

}  // namespace volroam
