#include "renderer/present_pass.h"

#include <algorithm>
#include <string>

#include "renderer/vk_check.h"
#include "shaders/gpu_shared.h"
#include "present.comp.spv.h"  // generated at build time: uint32_t present_spv[]

namespace volroam {

bool isPresentFormat(VkFormat format) {
  return format == VK_FORMAT_R8G8B8A8_SRGB || format == VK_FORMAT_B8G8R8A8_SRGB ||
         format == VK_FORMAT_R8G8B8A8_UNORM || format == VK_FORMAT_B8G8R8A8_UNORM;
}

bool isSrgbFormat(VkFormat format) { return format == VK_FORMAT_R8G8B8A8_SRGB || format == VK_FORMAT_B8G8R8A8_SRGB; }

namespace {

bool isBgra(VkFormat format) { return format == VK_FORMAT_B8G8R8A8_SRGB || format == VK_FORMAT_B8G8R8A8_UNORM; }

// A target image handed over in `layout`: its old content discarded on the way to a copy, and back.
void toTransferDst(VkCommandBuffer cmd, VkImage image, VkImageAspectFlags aspect) {
  imageBarrier(cmd, image, VK_PIPELINE_STAGE_ALL_COMMANDS_BIT, 0, VK_IMAGE_LAYOUT_UNDEFINED,
               VK_PIPELINE_STAGE_TRANSFER_BIT, VK_ACCESS_TRANSFER_WRITE_BIT, VK_IMAGE_LAYOUT_TRANSFER_DST_OPTIMAL,
               {aspect, 0, 1, 0, 1});
}

void toHandOver(VkCommandBuffer cmd, VkImage image, VkImageAspectFlags aspect, VkImageLayout layout) {
  imageBarrier(cmd, image, VK_PIPELINE_STAGE_TRANSFER_BIT, VK_ACCESS_TRANSFER_WRITE_BIT,
               VK_IMAGE_LAYOUT_TRANSFER_DST_OPTIMAL, VK_PIPELINE_STAGE_ALL_COMMANDS_BIT,
               VK_ACCESS_MEMORY_READ_BIT | VK_ACCESS_MEMORY_WRITE_BIT, layout, {aspect, 0, 1, 0, 1});
}

}  // namespace

PresentPass::PresentPass(const Context& ctx, std::uint32_t width, std::uint32_t height,
                         std::span<const VkImageView> colour_views)
    : ctx_(ctx), width_(width), height_(height) {
  const VkDevice device = ctx.device();
  const VkDescriptorSetLayoutBinding bindings[2] = {
      {.binding = gpu::kPresentBindingColour, .descriptorType = VK_DESCRIPTOR_TYPE_STORAGE_IMAGE,
       .descriptorCount = 1, .stageFlags = VK_SHADER_STAGE_COMPUTE_BIT},
      {.binding = gpu::kPresentBindingOut, .descriptorType = VK_DESCRIPTOR_TYPE_STORAGE_IMAGE,
       .descriptorCount = 1, .stageFlags = VK_SHADER_STAGE_COMPUTE_BIT}};
  const VkDescriptorSetLayoutCreateInfo set_info{.sType = VK_STRUCTURE_TYPE_DESCRIPTOR_SET_LAYOUT_CREATE_INFO,
                                                 .bindingCount = 2, .pBindings = bindings};
  VkDescriptorSetLayout set_layout = VK_NULL_HANDLE;
  VK_CHECK(vkCreateDescriptorSetLayout(device, &set_info, nullptr, &set_layout));
  set_layout_ = DescriptorSetLayoutOwner(device, set_layout);
  ctx.name(set_layout, VK_OBJECT_TYPE_DESCRIPTOR_SET_LAYOUT, "present/set-layout");
  const VkPipelineLayoutCreateInfo layout_info{.sType = VK_STRUCTURE_TYPE_PIPELINE_LAYOUT_CREATE_INFO,
                                               .setLayoutCount = 1, .pSetLayouts = &set_layout};
  VkPipelineLayout layout = VK_NULL_HANDLE;
  VK_CHECK(vkCreatePipelineLayout(device, &layout_info, nullptr, &layout));
  layout_ = PipelineLayoutOwner(device, layout);
  ctx.name(layout, VK_OBJECT_TYPE_PIPELINE_LAYOUT, "present/pipeline-layout");
  const VkShaderModuleCreateInfo module_info{.sType = VK_STRUCTURE_TYPE_SHADER_MODULE_CREATE_INFO,
                                             .codeSize = sizeof(present_spv), .pCode = present_spv};
  VkShaderModule module = VK_NULL_HANDLE;
  VK_CHECK(vkCreateShaderModule(device, &module_info, nullptr, &module));
  shader_ = ShaderModuleOwner(device, module);
  ctx.name(module, VK_OBJECT_TYPE_SHADER_MODULE, "present/shader");

  const auto slots = static_cast<std::uint32_t>(colour_views.size());
  const VkDescriptorPoolSize size{VK_DESCRIPTOR_TYPE_STORAGE_IMAGE, 2 * slots};
  const VkDescriptorPoolCreateInfo pool_info{.sType = VK_STRUCTURE_TYPE_DESCRIPTOR_POOL_CREATE_INFO,
                                             .maxSets = slots, .poolSizeCount = 1, .pPoolSizes = &size};
  VkDescriptorPool pool = VK_NULL_HANDLE;
  VK_CHECK(vkCreateDescriptorPool(device, &pool_info, nullptr, &pool));
  pool_ = DescriptorPoolOwner(device, pool);
  ctx.name(pool, VK_OBJECT_TYPE_DESCRIPTOR_POOL, "present/descriptor-pool");

  for (std::uint32_t i = 0; i < slots; ++i) {
    const std::string prefix = "frame" + std::to_string(i) + "/present/";
    Slot s;
    s.texels = createImage(ctx, {.type = VK_IMAGE_TYPE_2D, .view_type = VK_IMAGE_VIEW_TYPE_2D_ARRAY,
                                 .format = VK_FORMAT_R8G8B8A8_UNORM, .extent = {width, height, 1}, .layers = 2,
                                 .usage = VK_IMAGE_USAGE_STORAGE_BIT | VK_IMAGE_USAGE_TRANSFER_SRC_BIT},
                           prefix + "texels");
    s.depth = createBuffer(ctx, VkDeviceSize(width) * height * 2 * sizeof(float),
                           VK_BUFFER_USAGE_TRANSFER_SRC_BIT | VK_BUFFER_USAGE_TRANSFER_DST_BIT,
                           MemoryIntent::DeviceLocal, prefix + "depth");
    ctx.submitAndWait([&](VkCommandBuffer cmd) {
      imageBarrier(cmd, s.texels.get(), VK_PIPELINE_STAGE_TOP_OF_PIPE_BIT, 0, VK_IMAGE_LAYOUT_UNDEFINED,
                   VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, VK_ACCESS_SHADER_WRITE_BIT, VK_IMAGE_LAYOUT_GENERAL);
    });
    const VkDescriptorSetAllocateInfo alloc{.sType = VK_STRUCTURE_TYPE_DESCRIPTOR_SET_ALLOCATE_INFO,
                                            .descriptorPool = pool, .descriptorSetCount = 1,
                                            .pSetLayouts = &set_layout};
    VK_CHECK(vkAllocateDescriptorSets(device, &alloc, &s.set));
    ctx.name(s.set, VK_OBJECT_TYPE_DESCRIPTOR_SET, prefix + "descriptors");
    const VkDescriptorImageInfo in{VK_NULL_HANDLE, colour_views[i], VK_IMAGE_LAYOUT_GENERAL};
    const VkDescriptorImageInfo out{VK_NULL_HANDLE, s.texels.view.get(), VK_IMAGE_LAYOUT_GENERAL};
    const VkWriteDescriptorSet writes[2] = {
        {.sType = VK_STRUCTURE_TYPE_WRITE_DESCRIPTOR_SET, .dstSet = s.set, .dstBinding = gpu::kPresentBindingColour,
         .descriptorCount = 1, .descriptorType = VK_DESCRIPTOR_TYPE_STORAGE_IMAGE, .pImageInfo = &in},
        {.sType = VK_STRUCTURE_TYPE_WRITE_DESCRIPTOR_SET, .dstSet = s.set, .dstBinding = gpu::kPresentBindingOut,
         .descriptorCount = 1, .descriptorType = VK_DESCRIPTOR_TYPE_STORAGE_IMAGE, .pImageInfo = &out}};
    vkUpdateDescriptorSets(device, 2, writes, 0, nullptr);
    slots_.push_back(std::move(s));
  }
}

PresentPass::~PresentPass() = default;

VkPipeline PresentPass::pipeline(std::uint32_t transfer, bool bgra) {
  const auto key = std::make_pair(transfer, bgra);
  if (auto it = pipelines_.find(key); it != pipelines_.end()) return it->second.get();
  const std::uint32_t values[2] = {transfer, bgra ? 1u : 0u};
  const VkSpecializationMapEntry entries[2] = {{gpu::kSpecPresentTransfer, 0, 4}, {gpu::kSpecPresentBgra, 4, 4}};
  const VkSpecializationInfo spec{.mapEntryCount = 2, .pMapEntries = entries, .dataSize = sizeof(values),
                                  .pData = values};
  const VkComputePipelineCreateInfo info{
      .sType = VK_STRUCTURE_TYPE_COMPUTE_PIPELINE_CREATE_INFO,
      .stage = {.sType = VK_STRUCTURE_TYPE_PIPELINE_SHADER_STAGE_CREATE_INFO, .stage = VK_SHADER_STAGE_COMPUTE_BIT,
                .module = shader_.get(), .pName = "main", .pSpecializationInfo = &spec},
      .layout = layout_.get()};
  VkPipeline handle = VK_NULL_HANDLE;
  VK_CHECK(vkCreateComputePipelines(ctx_.device(), VK_NULL_HANDLE, 1, &info, nullptr, &handle));
  ctx_.name(handle, VK_OBJECT_TYPE_PIPELINE,
            "present/transfer-" + std::to_string(transfer) + (bgra ? "-bgra" : "-rgba"));
  return pipelines_.emplace(key, PipelineOwner(ctx_.device(), handle)).first->second.get();
}

void PresentPass::record(VkCommandBuffer cmd, std::uint32_t slot, VkImage depth, bool display_referred,
                         const PresentTargets& targets) {
  VR_CHECK(slot < slots_.size(), "present pass: frame slot out of range");
  VR_CHECK(isPresentFormat(targets.colour_format), "present pass: unsupported target colour format");
  recordColour(cmd, slots_[slot], display_referred, targets);
  if (targets.depth[0] != VK_NULL_HANDLE && targets.depth[1] != VK_NULL_HANDLE)
    recordDepth(cmd, slots_[slot], depth, targets);
}

void PresentPass::recordColour(VkCommandBuffer cmd, const Slot& s, bool display_referred, const PresentTargets& t) {
  // Nothing is encoded twice: sRGB targets store encoded values, UNORM targets linear ones.
  const bool srgb = isSrgbFormat(t.colour_format);
  const std::uint32_t transfer = srgb == display_referred ? gpu::kPresentRaw
                                 : srgb                   ? gpu::kPresentEncodeSrgb
                                                          : gpu::kPresentDecodeSrgb;
  // The previous frame's copies out of this slot's texels are done before they are overwritten.
  imageBarrier(cmd, s.texels.get(), VK_PIPELINE_STAGE_TRANSFER_BIT, 0, VK_IMAGE_LAYOUT_GENERAL,
               VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, VK_ACCESS_SHADER_WRITE_BIT, VK_IMAGE_LAYOUT_GENERAL);
  vkCmdBindPipeline(cmd, VK_PIPELINE_BIND_POINT_COMPUTE, pipeline(transfer, isBgra(t.colour_format)));
  vkCmdBindDescriptorSets(cmd, VK_PIPELINE_BIND_POINT_COMPUTE, layout_.get(), 0, 1, &s.set, 0, nullptr);
  const std::uint32_t local = gpu::kLocalSize;
  vkCmdDispatch(cmd, (width_ + local - 1) / local, (height_ + local - 1) / local, 2);
  imageBarrier(cmd, s.texels.get(), VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, VK_ACCESS_SHADER_WRITE_BIT,
               VK_IMAGE_LAYOUT_GENERAL, VK_PIPELINE_STAGE_TRANSFER_BIT, VK_ACCESS_TRANSFER_READ_BIT,
               VK_IMAGE_LAYOUT_GENERAL);
  const VkExtent3D extent{std::min(width_, t.width), std::min(height_, t.height), 1};
  for (std::uint32_t e = 0; e < 2; ++e) {
    toTransferDst(cmd, t.colour[e], VK_IMAGE_ASPECT_COLOR_BIT);
    const VkImageCopy region{.srcSubresource = {VK_IMAGE_ASPECT_COLOR_BIT, 0, e, 1},
                             .dstSubresource = {VK_IMAGE_ASPECT_COLOR_BIT, 0, 0, 1},
                             .extent = extent};
    vkCmdCopyImage(cmd, s.texels.get(), VK_IMAGE_LAYOUT_GENERAL, t.colour[e], VK_IMAGE_LAYOUT_TRANSFER_DST_OPTIMAL, 1,
                   &region);
    toHandOver(cmd, t.colour[e], VK_IMAGE_ASPECT_COLOR_BIT, t.colour_layout);
  }
}

// R32F image -> buffer -> D32 image.
void PresentPass::recordDepth(VkCommandBuffer cmd, const Slot& s, VkImage depth, const PresentTargets& t) const {
  const VkDeviceSize eye_bytes = VkDeviceSize(width_) * height_ * sizeof(float);
  // The previous frame's copy out of the buffer is done before this frame's copy into it.
  bufferBarrier(cmd, s.depth.get(), VK_PIPELINE_STAGE_TRANSFER_BIT, VK_ACCESS_TRANSFER_READ_BIT,
                VK_PIPELINE_STAGE_TRANSFER_BIT, VK_ACCESS_TRANSFER_WRITE_BIT);
  const VkBufferImageCopy from{.imageSubresource = {VK_IMAGE_ASPECT_COLOR_BIT, 0, 0, 2},
                               .imageExtent = {width_, height_, 1}};
  vkCmdCopyImageToBuffer(cmd, depth, VK_IMAGE_LAYOUT_GENERAL, s.depth.get(), 1, &from);
  bufferBarrier(cmd, s.depth.get(), VK_PIPELINE_STAGE_TRANSFER_BIT, VK_ACCESS_TRANSFER_WRITE_BIT,
                VK_PIPELINE_STAGE_TRANSFER_BIT, VK_ACCESS_TRANSFER_READ_BIT);
  const VkExtent3D extent{std::min(width_, t.width), std::min(height_, t.height), 1};
  for (std::uint32_t e = 0; e < 2; ++e) {
    toTransferDst(cmd, t.depth[e], VK_IMAGE_ASPECT_DEPTH_BIT);
    const VkBufferImageCopy to{.bufferOffset = e * eye_bytes,
                               .bufferRowLength = width_,
                               .bufferImageHeight = height_,
                               .imageSubresource = {VK_IMAGE_ASPECT_DEPTH_BIT, 0, 0, 1},
                               .imageExtent = extent};
    vkCmdCopyBufferToImage(cmd, s.depth.get(), t.depth[e], VK_IMAGE_LAYOUT_TRANSFER_DST_OPTIMAL, 1, &to);
    toHandOver(cmd, t.depth[e], VK_IMAGE_ASPECT_DEPTH_BIT, t.depth_layout);
  }
}

}  // namespace volroam
