#include "renderer/mesh_pass.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <string>

#include <glm/geometric.hpp>
#include <glm/matrix.hpp>

#include "renderer/vk_check.h"
#include "shaders/gpu_shared.h"
#include "mesh.frag.spv.h"  // generated at build time: uint32_t mesh_frag_spv[]
#include "mesh.vert.spv.h"  // generated at build time: uint32_t mesh_vert_spv[]

namespace volroam {

namespace {
struct Vertex {
  float position[3];
  float normal[3];
  float uv[2];
};
static_assert(sizeof(Vertex) == 32);

struct Push {
  glm::mat4 clip_from_mesh;
  glm::mat4 eye_from_mesh;
};
static_assert(sizeof(Push) == 128);  // the smallest maxPushConstantsSize Vulkan guarantees

ImageViewOwner layerView(const Context& ctx, VkImage image, VkFormat format, VkImageAspectFlags aspect,
                         std::uint32_t layer, const std::string& name) {
  const VkImageViewCreateInfo info{.sType = VK_STRUCTURE_TYPE_IMAGE_VIEW_CREATE_INFO,
                                   .image = image,
                                   .viewType = VK_IMAGE_VIEW_TYPE_2D,
                                   .format = format,
                                   .subresourceRange = {aspect, 0, 1, layer, 1}};
  VkImageView view = VK_NULL_HANDLE;
  VK_CHECK(vkCreateImageView(ctx.device(), &info, nullptr, &view));
  ctx.name(view, VK_OBJECT_TYPE_IMAGE_VIEW, name);
  return ImageViewOwner(ctx.device(), view);
}

ShaderModuleOwner shaderModule(const Context& ctx, const std::uint32_t* code, std::size_t bytes,
                               const std::string& name) {
  const VkShaderModuleCreateInfo info{.sType = VK_STRUCTURE_TYPE_SHADER_MODULE_CREATE_INFO,
                                      .codeSize = bytes,
                                      .pCode = code};
  VkShaderModule module = VK_NULL_HANDLE;
  VK_CHECK(vkCreateShaderModule(ctx.device(), &info, nullptr, &module));
  ctx.name(module, VK_OBJECT_TYPE_SHADER_MODULE, name);
  return ShaderModuleOwner(ctx.device(), module);
}

constexpr VkFormat kColourFormat = VK_FORMAT_R32G32B32A32_SFLOAT;
constexpr VkFormat kCopyFormat = VK_FORMAT_R32_SFLOAT;
constexpr VkFormat kDepthFormat = VK_FORMAT_D32_SFLOAT;
constexpr VkFormat kTextureFormat = VK_FORMAT_R8G8B8A8_SRGB;  // glTF base colour is sRGB-encoded
constexpr std::uint32_t kLayers = 2 + gpu::kMeshBlendLayer;

VkFilter toVk(MeshSampler::Filter f) {
  return f == MeshSampler::Filter::Nearest ? VK_FILTER_NEAREST : VK_FILTER_LINEAR;
}

VkSamplerAddressMode toVk(MeshSampler::Wrap w) {
  switch (w) {
    case MeshSampler::Wrap::ClampToEdge: return VK_SAMPLER_ADDRESS_MODE_CLAMP_TO_EDGE;
    case MeshSampler::Wrap::MirroredRepeat: return VK_SAMPLER_ADDRESS_MODE_MIRRORED_REPEAT;
    case MeshSampler::Wrap::Repeat: break;
  }
  return VK_SAMPLER_ADDRESS_MODE_REPEAT;
}

// Mip levels for a texture: a full chain when its sampler minifies through mipmaps and the device
// can blit the format with linear filtering, else the base level only.
std::uint32_t mipLevels(const Context& ctx, const MeshTexture& t) {
  if (t.sampler.mip == MeshSampler::Mip::None) return 1;
  VkFormatProperties p;
  vkGetPhysicalDeviceFormatProperties(ctx.physicalDevice(), kTextureFormat, &p);
  const VkFormatFeatureFlags need = VK_FORMAT_FEATURE_BLIT_SRC_BIT | VK_FORMAT_FEATURE_BLIT_DST_BIT |
                                    VK_FORMAT_FEATURE_SAMPLED_IMAGE_FILTER_LINEAR_BIT;
  if ((p.optimalTilingFeatures & need) != need) return 1;
  return 1 + static_cast<std::uint32_t>(std::floor(std::log2(double(std::max(t.width, t.height)))));
}

}  // namespace

MeshPass::MeshPass(const Context& ctx, std::uint32_t width, std::uint32_t height, std::uint32_t slots)
    : ctx_(ctx), width_(width), height_(height) {
  try {
    createPipelines();
    createTargets(slots);
    const MeshTexture white{.name = "white", .width = 1, .height = 1, .rgba8 = {255, 255, 255, 255},
                            .sampler = {.mip = MeshSampler::Mip::None}};
    white_ = createTexture(white, "mesh/texture-white");
  } catch (...) {
    for (Target& t : targets_)
      for (VkFramebuffer fb : t.framebuffer)
        if (fb != VK_NULL_HANDLE) vkDestroyFramebuffer(ctx_.device(), fb, nullptr);
    if (render_pass_ != VK_NULL_HANDLE) vkDestroyRenderPass(ctx_.device(), render_pass_, nullptr);
    throw;
  }
}

MeshPass::~MeshPass() {
  for (Target& t : targets_)
    for (VkFramebuffer fb : t.framebuffer)
      if (fb != VK_NULL_HANDLE) vkDestroyFramebuffer(ctx_.device(), fb, nullptr);
  if (render_pass_ != VK_NULL_HANDLE) vkDestroyRenderPass(ctx_.device(), render_pass_, nullptr);
}

void MeshPass::createPipelines() {
  const VkDevice device = ctx_.device();
  const auto colour = [](VkFormat format) {
    return VkAttachmentDescription{.format = format, .samples = VK_SAMPLE_COUNT_1_BIT,
                                   .loadOp = VK_ATTACHMENT_LOAD_OP_CLEAR, .storeOp = VK_ATTACHMENT_STORE_OP_STORE,
                                   .stencilLoadOp = VK_ATTACHMENT_LOAD_OP_DONT_CARE,
                                   .stencilStoreOp = VK_ATTACHMENT_STORE_OP_DONT_CARE,
                                   .initialLayout = VK_IMAGE_LAYOUT_UNDEFINED, .finalLayout = VK_IMAGE_LAYOUT_GENERAL};
  };
  // 0, 1: opaque colour and depth copy; 2, 3: blended colour and depth copy; 4: the depth buffer.
  const VkAttachmentDescription attachments[5] = {
      colour(kColourFormat), colour(kCopyFormat), colour(kColourFormat), colour(kCopyFormat),
      {.format = kDepthFormat, .samples = VK_SAMPLE_COUNT_1_BIT, .loadOp = VK_ATTACHMENT_LOAD_OP_CLEAR,
       .storeOp = VK_ATTACHMENT_STORE_OP_DONT_CARE, .stencilLoadOp = VK_ATTACHMENT_LOAD_OP_DONT_CARE,
       .stencilStoreOp = VK_ATTACHMENT_STORE_OP_DONT_CARE, .initialLayout = VK_IMAGE_LAYOUT_UNDEFINED,
       .finalLayout = VK_IMAGE_LAYOUT_DEPTH_STENCIL_ATTACHMENT_OPTIMAL}};
  constexpr VkImageLayout kAttach = VK_IMAGE_LAYOUT_COLOR_ATTACHMENT_OPTIMAL;
  // Every subpass has two colour slots (shader outputs 0 colour, 1 depth); an UNUSED slot drops
  // that output, so one fragment shader and one blend state per pipeline serve all three.
  const VkAttachmentReference opaque_refs[2] = {{0, kAttach}, {1, kAttach}};
  const VkAttachmentReference blend_refs[2] = {{2, kAttach}, {VK_ATTACHMENT_UNUSED, kAttach}};
  const VkAttachmentReference blend_depth_refs[2] = {{VK_ATTACHMENT_UNUSED, kAttach}, {3, kAttach}};
  const VkAttachmentReference depth_ref{4, VK_IMAGE_LAYOUT_DEPTH_STENCIL_ATTACHMENT_OPTIMAL};
  const auto subpass = [&](const VkAttachmentReference* refs) {
    return VkSubpassDescription{.pipelineBindPoint = VK_PIPELINE_BIND_POINT_GRAPHICS, .colorAttachmentCount = 2,
                                .pColorAttachments = refs, .pDepthStencilAttachment = &depth_ref};
  };
  const VkSubpassDescription subpasses[3] = {subpass(opaque_refs), subpass(blend_refs), subpass(blend_depth_refs)};
  const VkPipelineStageFlags attachment_stages = VK_PIPELINE_STAGE_COLOR_ATTACHMENT_OUTPUT_BIT |
                                                 VK_PIPELINE_STAGE_EARLY_FRAGMENT_TESTS_BIT |
                                                 VK_PIPELINE_STAGE_LATE_FRAGMENT_TESTS_BIT;
  const VkAccessFlags attachment_access = VK_ACCESS_COLOR_ATTACHMENT_WRITE_BIT |
                                          VK_ACCESS_DEPTH_STENCIL_ATTACHMENT_WRITE_BIT |
                                          VK_ACCESS_DEPTH_STENCIL_ATTACHMENT_READ_BIT;
  const VkPipelineStageFlags depth_stages =
      VK_PIPELINE_STAGE_EARLY_FRAGMENT_TESTS_BIT | VK_PIPELINE_STAGE_LATE_FRAGMENT_TESTS_BIT;
  const VkAccessFlags depth_access =
      VK_ACCESS_DEPTH_STENCIL_ATTACHMENT_WRITE_BIT | VK_ACCESS_DEPTH_STENCIL_ATTACHMENT_READ_BIT;
  const VkSubpassDependency dependencies[4] = {
      // The previous eye's pass (shared depth buffer) and the previous frame's ray cast reads.
      {.srcSubpass = VK_SUBPASS_EXTERNAL, .dstSubpass = 0,
       .srcStageMask = attachment_stages | VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT,
       .dstStageMask = attachment_stages,
       .srcAccessMask = attachment_access,
       .dstAccessMask = attachment_access},
      // The blended subpasses test against the opaque depth, then overwrite it with their own.
      {.srcSubpass = 0, .dstSubpass = 1, .srcStageMask = depth_stages, .dstStageMask = depth_stages,
       .srcAccessMask = depth_access, .dstAccessMask = depth_access},
      {.srcSubpass = 1, .dstSubpass = 2, .srcStageMask = depth_stages, .dstStageMask = depth_stages,
       .srcAccessMask = depth_access, .dstAccessMask = depth_access},
      // The ray cast reads all four targets (written in subpasses 0, 1, 2).
      {.srcSubpass = 2, .dstSubpass = VK_SUBPASS_EXTERNAL,
       .srcStageMask = VK_PIPELINE_STAGE_COLOR_ATTACHMENT_OUTPUT_BIT,
       .dstStageMask = VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT,
       .srcAccessMask = VK_ACCESS_COLOR_ATTACHMENT_WRITE_BIT,
       .dstAccessMask = VK_ACCESS_SHADER_READ_BIT}};
  const VkRenderPassCreateInfo rp_info{.sType = VK_STRUCTURE_TYPE_RENDER_PASS_CREATE_INFO,
                                       .attachmentCount = 5,
                                       .pAttachments = attachments,
                                       .subpassCount = 3,
                                       .pSubpasses = subpasses,
                                       .dependencyCount = 4,
                                       .pDependencies = dependencies};
  VK_CHECK(vkCreateRenderPass(device, &rp_info, nullptr, &render_pass_));
  ctx_.name(render_pass_, VK_OBJECT_TYPE_RENDER_PASS, "mesh/render-pass");

  const VkDescriptorSetLayoutBinding bindings[2] = {
      {gpu::kBindingMeshBaseColour, VK_DESCRIPTOR_TYPE_COMBINED_IMAGE_SAMPLER, 1, VK_SHADER_STAGE_FRAGMENT_BIT,
       nullptr},
      {gpu::kBindingMeshMaterial, VK_DESCRIPTOR_TYPE_UNIFORM_BUFFER, 1, VK_SHADER_STAGE_FRAGMENT_BIT, nullptr}};
  const VkDescriptorSetLayoutCreateInfo set_info{.sType = VK_STRUCTURE_TYPE_DESCRIPTOR_SET_LAYOUT_CREATE_INFO,
                                                 .bindingCount = 2,
                                                 .pBindings = bindings};
  VkDescriptorSetLayout set_layout = VK_NULL_HANDLE;
  VK_CHECK(vkCreateDescriptorSetLayout(device, &set_info, nullptr, &set_layout));
  set_layout_ = DescriptorSetLayoutOwner(device, set_layout);
  ctx_.name(set_layout, VK_OBJECT_TYPE_DESCRIPTOR_SET_LAYOUT, "mesh/set-layout");

  const VkPushConstantRange push{VK_SHADER_STAGE_VERTEX_BIT, 0, sizeof(Push)};
  const VkPipelineLayoutCreateInfo layout_info{.sType = VK_STRUCTURE_TYPE_PIPELINE_LAYOUT_CREATE_INFO,
                                               .setLayoutCount = 1,
                                               .pSetLayouts = &set_layout,
                                               .pushConstantRangeCount = 1,
                                               .pPushConstantRanges = &push};
  VkPipelineLayout layout = VK_NULL_HANDLE;
  VK_CHECK(vkCreatePipelineLayout(device, &layout_info, nullptr, &layout));
  layout_ = PipelineLayoutOwner(device, layout);
  ctx_.name(layout, VK_OBJECT_TYPE_PIPELINE_LAYOUT, "mesh/pipeline-layout");

  const ShaderModuleOwner vert = shaderModule(ctx_, mesh_vert_spv, sizeof(mesh_vert_spv), "mesh/vert");
  const ShaderModuleOwner frag = shaderModule(ctx_, mesh_frag_spv, sizeof(mesh_frag_spv), "mesh/frag");
  static const char* const kKindNames[kKinds] = {"opaque", "mask", "blend-colour", "blend-depth"};
  for (int kind = 0; kind < kKinds; ++kind)
    for (int cull = 0; cull < 2; ++cull) {
      const VkPipeline pipeline = createPipeline(static_cast<Kind>(kind), cull != 0, vert.get(), frag.get());
      pipelines_[kind][cull] = PipelineOwner(device, pipeline);
      ctx_.name(pipeline, VK_OBJECT_TYPE_PIPELINE,
                std::string("mesh/pipeline-") + kKindNames[kind] + (cull ? "-cull-back" : "-double-sided"));
    }
}

// One variant: its subpass, alpha mode (a specialization constant), blending, depth writes and
// face culling follow from `kind` and `cull`.
VkPipeline MeshPass::createPipeline(Kind kind, bool cull, VkShaderModule vert, VkShaderModule frag) {
  const std::uint32_t alpha_mode = kind == kOpaque ? gpu::kMeshAlphaOpaque
                                   : kind == kMask ? gpu::kMeshAlphaMask
                                                   : gpu::kMeshAlphaBlend;
  const VkSpecializationMapEntry entry{gpu::kSpecMeshAlphaMode, 0, sizeof(std::uint32_t)};
  const VkSpecializationInfo spec{.mapEntryCount = 1, .pMapEntries = &entry,
                                  .dataSize = sizeof(alpha_mode), .pData = &alpha_mode};
  const VkPipelineShaderStageCreateInfo stages[2] = {
      {.sType = VK_STRUCTURE_TYPE_PIPELINE_SHADER_STAGE_CREATE_INFO, .stage = VK_SHADER_STAGE_VERTEX_BIT,
       .module = vert, .pName = "main"},
      {.sType = VK_STRUCTURE_TYPE_PIPELINE_SHADER_STAGE_CREATE_INFO, .stage = VK_SHADER_STAGE_FRAGMENT_BIT,
       .module = frag, .pName = "main", .pSpecializationInfo = &spec}};
  const VkVertexInputBindingDescription binding{0, sizeof(Vertex), VK_VERTEX_INPUT_RATE_VERTEX};
  const VkVertexInputAttributeDescription attributes[3] = {
      {0, 0, VK_FORMAT_R32G32B32_SFLOAT, offsetof(Vertex, position)},
      {1, 0, VK_FORMAT_R32G32B32_SFLOAT, offsetof(Vertex, normal)},
      {2, 0, VK_FORMAT_R32G32_SFLOAT, offsetof(Vertex, uv)}};
  const VkPipelineVertexInputStateCreateInfo vertex_input{
      .sType = VK_STRUCTURE_TYPE_PIPELINE_VERTEX_INPUT_STATE_CREATE_INFO,
      .vertexBindingDescriptionCount = 1, .pVertexBindingDescriptions = &binding,
      .vertexAttributeDescriptionCount = 3, .pVertexAttributeDescriptions = attributes};
  const VkPipelineInputAssemblyStateCreateInfo assembly{
      .sType = VK_STRUCTURE_TYPE_PIPELINE_INPUT_ASSEMBLY_STATE_CREATE_INFO,
      .topology = VK_PRIMITIVE_TOPOLOGY_TRIANGLE_LIST};
  const VkViewport viewport{0.0f, 0.0f, static_cast<float>(width_), static_cast<float>(height_), 0.0f, 1.0f};
  const VkRect2D scissor{{0, 0}, {width_, height_}};
  const VkPipelineViewportStateCreateInfo viewport_state{
      .sType = VK_STRUCTURE_TYPE_PIPELINE_VIEWPORT_STATE_CREATE_INFO,
      .viewportCount = 1, .pViewports = &viewport, .scissorCount = 1, .pScissors = &scissor};
  // clip_from_eye has y down (stereo_view.h) and so does Vulkan's framebuffer: the image is upright
  // and a face the glTF winds counter-clockwise towards the viewer has positive area, as Vulkan's
  // COUNTER_CLOCKWISE means (MeshPassTest.SingleSidedQuadIsCulledFromBehind checks it).
  const VkPipelineRasterizationStateCreateInfo raster{
      .sType = VK_STRUCTURE_TYPE_PIPELINE_RASTERIZATION_STATE_CREATE_INFO,
      .polygonMode = VK_POLYGON_MODE_FILL,
      .cullMode = static_cast<VkCullModeFlags>(cull ? VK_CULL_MODE_BACK_BIT : VK_CULL_MODE_NONE),
      .frontFace = VK_FRONT_FACE_COUNTER_CLOCKWISE, .lineWidth = 1.0f};
  const VkPipelineMultisampleStateCreateInfo multisample{
      .sType = VK_STRUCTURE_TYPE_PIPELINE_MULTISAMPLE_STATE_CREATE_INFO,
      .rasterizationSamples = VK_SAMPLE_COUNT_1_BIT};
  const VkPipelineDepthStencilStateCreateInfo depth{
      .sType = VK_STRUCTURE_TYPE_PIPELINE_DEPTH_STENCIL_STATE_CREATE_INFO,
      .depthTestEnable = VK_TRUE, .depthWriteEnable = kind == kBlendColour ? VK_FALSE : VK_TRUE,
      .depthCompareOp = VK_COMPARE_OP_LESS};
  // Premultiplied "over", back to front: dst = src + (1 - src.a) dst, for colour and alpha. The
  // two slots are identical (no independentBlend); the UNUSED one is ignored.
  VkPipelineColorBlendAttachmentState slot{.colorWriteMask = 0xf};
  if (kind == kBlendColour)
    slot = {.blendEnable = VK_TRUE, .srcColorBlendFactor = VK_BLEND_FACTOR_ONE,
            .dstColorBlendFactor = VK_BLEND_FACTOR_ONE_MINUS_SRC_ALPHA, .colorBlendOp = VK_BLEND_OP_ADD,
            .srcAlphaBlendFactor = VK_BLEND_FACTOR_ONE, .dstAlphaBlendFactor = VK_BLEND_FACTOR_ONE_MINUS_SRC_ALPHA,
            .alphaBlendOp = VK_BLEND_OP_ADD, .colorWriteMask = 0xf};
  const VkPipelineColorBlendAttachmentState blend[2] = {slot, slot};
  const VkPipelineColorBlendStateCreateInfo blend_state{
      .sType = VK_STRUCTURE_TYPE_PIPELINE_COLOR_BLEND_STATE_CREATE_INFO,
      .attachmentCount = 2, .pAttachments = blend};
  const std::uint32_t subpass = kind == kBlendColour ? 1u : kind == kBlendDepth ? 2u : 0u;
  const VkGraphicsPipelineCreateInfo info{.sType = VK_STRUCTURE_TYPE_GRAPHICS_PIPELINE_CREATE_INFO,
                                          .stageCount = 2,
                                          .pStages = stages,
                                          .pVertexInputState = &vertex_input,
                                          .pInputAssemblyState = &assembly,
                                          .pViewportState = &viewport_state,
                                          .pRasterizationState = &raster,
                                          .pMultisampleState = &multisample,
                                          .pDepthStencilState = &depth,
                                          .pColorBlendState = &blend_state,
                                          .layout = layout_.get(),
                                          .renderPass = render_pass_,
                                          .subpass = subpass};
  VkPipeline pipeline = VK_NULL_HANDLE;
  VK_CHECK(vkCreateGraphicsPipelines(ctx_.device(), VK_NULL_HANDLE, 1, &info, nullptr, &pipeline));
  return pipeline;
}

void MeshPass::createTargets(std::uint32_t slots) {
  const VkDevice device = ctx_.device();
  targets_.resize(slots);
  for (std::uint32_t i = 0; i < slots; ++i) {
    Target& t = targets_[i];
    const std::string prefix = "frame" + std::to_string(i) + "/mesh-";
    // Transfer source: the depth goes out to an XR runtime's depth swapchain (app/cmd_run.cpp).
    const VkImageUsageFlags usage =
        VK_IMAGE_USAGE_STORAGE_BIT | VK_IMAGE_USAGE_COLOR_ATTACHMENT_BIT | VK_IMAGE_USAGE_TRANSFER_SRC_BIT;
    t.colour = createImage(ctx_, {.type = VK_IMAGE_TYPE_2D, .view_type = VK_IMAGE_VIEW_TYPE_2D_ARRAY,
                                  .format = kColourFormat, .extent = {width_, height_, 1}, .layers = kLayers,
                                  .usage = usage},
                           prefix + "colour");
    t.depth_copy = createImage(ctx_, {.type = VK_IMAGE_TYPE_2D, .view_type = VK_IMAGE_VIEW_TYPE_2D_ARRAY,
                                      .format = kCopyFormat, .extent = {width_, height_, 1}, .layers = kLayers,
                                      .usage = usage},
                               prefix + "depth-copy");
    const VkImageCreateInfo depth_info{.sType = VK_STRUCTURE_TYPE_IMAGE_CREATE_INFO,
                                       .imageType = VK_IMAGE_TYPE_2D,
                                       .format = kDepthFormat,
                                       .extent = {width_, height_, 1},
                                       .mipLevels = 1,
                                       .arrayLayers = 1,
                                       .samples = VK_SAMPLE_COUNT_1_BIT,
                                       .tiling = VK_IMAGE_TILING_OPTIMAL,
                                       .usage = VK_IMAGE_USAGE_DEPTH_STENCIL_ATTACHMENT_BIT,
                                       .sharingMode = VK_SHARING_MODE_EXCLUSIVE,
                                       .initialLayout = VK_IMAGE_LAYOUT_UNDEFINED};
    VkImage depth = VK_NULL_HANDLE;
    VK_CHECK(vkCreateImage(device, &depth_info, nullptr, &depth));
    t.depth = ImageOwner(device, depth);
    ctx_.name(depth, VK_OBJECT_TYPE_IMAGE, prefix + "depth");
    VkMemoryRequirements req;
    vkGetImageMemoryRequirements(device, depth, &req);
    t.depth_memory = allocateMemory(ctx_, req, VK_MEMORY_PROPERTY_DEVICE_LOCAL_BIT, prefix + "depth");
    VK_CHECK(vkBindImageMemory(device, depth, t.depth_memory.get(), 0));
    t.depth_view = layerView(ctx_, depth, kDepthFormat, VK_IMAGE_ASPECT_DEPTH_BIT, 0, prefix + "depth/view");
    for (std::uint32_t layer = 0; layer < kLayers; ++layer) {
      const std::string name = (layer < 2 ? "/eye" : "/blended-eye") + std::to_string(layer % 2);
      t.colour_layer[layer] = layerView(ctx_, t.colour.get(), kColourFormat, VK_IMAGE_ASPECT_COLOR_BIT, layer,
                                        prefix + "colour" + name);
      t.copy_layer[layer] = layerView(ctx_, t.depth_copy.get(), kCopyFormat, VK_IMAGE_ASPECT_COLOR_BIT, layer,
                                      prefix + "depth-copy" + name);
    }
    for (std::uint32_t e = 0; e < 2; ++e) {
      const std::uint32_t b = e + gpu::kMeshBlendLayer;
      const VkImageView views[5] = {t.colour_layer[e].get(), t.copy_layer[e].get(), t.colour_layer[b].get(),
                                    t.copy_layer[b].get(), t.depth_view.get()};
      const VkFramebufferCreateInfo fb_info{.sType = VK_STRUCTURE_TYPE_FRAMEBUFFER_CREATE_INFO,
                                            .renderPass = render_pass_,
                                            .attachmentCount = 5,
                                            .pAttachments = views,
                                            .width = width_,
                                            .height = height_,
                                            .layers = 1};
      VK_CHECK(vkCreateFramebuffer(device, &fb_info, nullptr, &t.framebuffer[e]));
      ctx_.name(t.framebuffer[e], VK_OBJECT_TYPE_FRAMEBUFFER, prefix + "framebuffer/eye" + std::to_string(e));
    }
  }
}

// Device-local sRGB image with a full mip chain (blitted down from the base level) when the
// sampler uses mipmaps, left in SHADER_READ_ONLY for the fragment shader; and its sampler.
MeshPass::Texture MeshPass::createTexture(const MeshTexture& source, const std::string& name) const {
  const VkDevice device = ctx_.device();
  VR_CHECK(source.width > 0 && source.height > 0 &&
               source.rgba8.size() == std::size_t{source.width} * source.height * 4,
           "mesh texture: RGBA8 data matches its size");
  const std::uint32_t levels = mipLevels(ctx_, source);
  Texture t;
  t.image = createImage(ctx_, {.type = VK_IMAGE_TYPE_2D, .view_type = VK_IMAGE_VIEW_TYPE_2D, .format = kTextureFormat,
                               .extent = {source.width, source.height, 1},
                               .usage = VK_IMAGE_USAGE_SAMPLED_BIT | VK_IMAGE_USAGE_TRANSFER_DST_BIT |
                                        VK_IMAGE_USAGE_TRANSFER_SRC_BIT,
                               .mip_levels = levels},
                        name);
  const VkImage image = t.image.get();
  const Buffer staging = createBuffer(ctx_, source.rgba8.size(), VK_BUFFER_USAGE_TRANSFER_SRC_BIT,
                                      MemoryIntent::Upload, name + "/staging");
  std::memcpy(staging.mapped, source.rgba8.data(), source.rgba8.size());
  ctx_.submitAndWait([&](VkCommandBuffer cmd) {
    constexpr VkImageLayout kDst = VK_IMAGE_LAYOUT_TRANSFER_DST_OPTIMAL, kSrc = VK_IMAGE_LAYOUT_TRANSFER_SRC_OPTIMAL;
    constexpr VkPipelineStageFlags kTransfer = VK_PIPELINE_STAGE_TRANSFER_BIT;
    const auto mips = [](std::uint32_t first, std::uint32_t count) {
      return VkImageSubresourceRange{VK_IMAGE_ASPECT_COLOR_BIT, first, count, 0, 1};
    };
    imageBarrier(cmd, image, VK_PIPELINE_STAGE_TOP_OF_PIPE_BIT, 0, VK_IMAGE_LAYOUT_UNDEFINED, kTransfer,
                 VK_ACCESS_TRANSFER_WRITE_BIT, kDst, mips(0, levels));
    const VkBufferImageCopy region{.imageSubresource = {VK_IMAGE_ASPECT_COLOR_BIT, 0, 0, 1},
                                   .imageExtent = {source.width, source.height, 1}};
    vkCmdCopyBufferToImage(cmd, staging.get(), image, kDst, 1, &region);
    std::int32_t w = static_cast<std::int32_t>(source.width), h = static_cast<std::int32_t>(source.height);
    for (std::uint32_t level = 1; level < levels; ++level) {  // level - 1 becomes a blit source
      imageBarrier(cmd, image, kTransfer, VK_ACCESS_TRANSFER_WRITE_BIT, kDst, kTransfer, VK_ACCESS_TRANSFER_READ_BIT,
                   kSrc, mips(level - 1, 1));
      const std::int32_t nw = std::max(w / 2, 1), nh = std::max(h / 2, 1);
      const VkImageBlit blit{.srcSubresource = {VK_IMAGE_ASPECT_COLOR_BIT, level - 1, 0, 1},
                             .srcOffsets = {{0, 0, 0}, {w, h, 1}},
                             .dstSubresource = {VK_IMAGE_ASPECT_COLOR_BIT, level, 0, 1},
                             .dstOffsets = {{0, 0, 0}, {nw, nh, 1}}};
      vkCmdBlitImage(cmd, image, kSrc, image, kDst, 1, &blit, VK_FILTER_LINEAR);
      w = nw;
      h = nh;
    }
    if (levels > 1)
      imageBarrier(cmd, image, kTransfer, VK_ACCESS_TRANSFER_READ_BIT, kSrc, VK_PIPELINE_STAGE_FRAGMENT_SHADER_BIT,
                   VK_ACCESS_SHADER_READ_BIT, VK_IMAGE_LAYOUT_SHADER_READ_ONLY_OPTIMAL, mips(0, levels - 1));
    imageBarrier(cmd, image, kTransfer, VK_ACCESS_TRANSFER_WRITE_BIT, kDst, VK_PIPELINE_STAGE_FRAGMENT_SHADER_BIT,
                 VK_ACCESS_SHADER_READ_BIT, VK_IMAGE_LAYOUT_SHADER_READ_ONLY_OPTIMAL, mips(levels - 1, 1));
  });

  const MeshSampler& s = source.sampler;
  const VkSamplerCreateInfo sampler_info{
      .sType = VK_STRUCTURE_TYPE_SAMPLER_CREATE_INFO,
      .magFilter = toVk(s.mag_filter),
      .minFilter = toVk(s.min_filter),
      .mipmapMode = s.mip == MeshSampler::Mip::Linear ? VK_SAMPLER_MIPMAP_MODE_LINEAR : VK_SAMPLER_MIPMAP_MODE_NEAREST,
      .addressModeU = toVk(s.wrap_s),
      .addressModeV = toVk(s.wrap_t),
      .addressModeW = VK_SAMPLER_ADDRESS_MODE_REPEAT,
      .minLod = 0.0f,
      .maxLod = s.mip == MeshSampler::Mip::None ? 0.0f : static_cast<float>(levels - 1)};
  VkSampler sampler = VK_NULL_HANDLE;
  VK_CHECK(vkCreateSampler(device, &sampler_info, nullptr, &sampler));
  t.sampler = SamplerOwner(device, sampler);
  ctx_.name(sampler, VK_OBJECT_TYPE_SAMPLER, name + "/sampler");
  return t;
}

void MeshPass::setMeshes(std::span<const ContextMeshInstance> meshes) {
  draws_.clear();
  pool_ = DescriptorPoolOwner();
  materials_ = Buffer();
  textures_.clear();
  std::vector<gpu::MeshMaterial> materials;
  std::vector<int> draw_texture;  // index into textures_, -1: white_ (textures_ grows meanwhile)
  for (const ContextMeshInstance& m : meshes) {
    if (!m.model) continue;
    const std::size_t first_texture = textures_.size();
    for (std::size_t i = 0; i < m.model->textures.size(); ++i)
      textures_.push_back(createTexture(m.model->textures[i], "mesh/" + m.model->textures[i].name));
    for (const MeshPrimitive& p : m.model->primitives) {
      if (p.indices.empty() || p.positions.empty()) continue;
      VR_CHECK(p.base_colour_texture < static_cast<int>(m.model->textures.size()),
               "mesh primitive: base colour texture index in range");
      std::vector<Vertex> vertices(p.positions.size());
      glm::vec3 lo(std::numeric_limits<float>::max()), hi(-std::numeric_limits<float>::max());
      for (std::size_t v = 0; v < vertices.size(); ++v) {
        const glm::vec3 n = v < p.normals.size() ? p.normals[v] : glm::vec3(0, 0, 1);
        const glm::vec2 uv = v < p.uvs.size() ? p.uvs[v] : glm::vec2(0.0f);
        vertices[v] = {{p.positions[v].x, p.positions[v].y, p.positions[v].z}, {n.x, n.y, n.z}, {uv.x, uv.y}};
        lo = glm::min(lo, p.positions[v]);
        hi = glm::max(hi, p.positions[v]);
      }
      Draw d;
      d.world_from_mesh = m.world_from_model * glm::dmat4(p.world_from_mesh);
      d.centre = glm::dvec3(d.world_from_mesh * glm::dvec4(glm::dvec3(0.5f * (lo + hi)), 1.0));
      d.blend = p.alpha_mode == MeshPrimitive::AlphaMode::Blend;
      d.mask = p.alpha_mode == MeshPrimitive::AlphaMode::Mask;
      d.double_sided = p.double_sided;
      // A mirroring transform turns counter-clockwise into clockwise (glTF): flip the winding back.
      std::vector<std::uint32_t> indices = p.indices;
      if (glm::determinant(glm::dmat3(d.world_from_mesh)) < 0.0)
        for (std::size_t t = 0; t + 2 < indices.size(); t += 3) std::swap(indices[t + 1], indices[t + 2]);
      const std::string name = "mesh/" + p.name;
      d.vertices = createBuffer(ctx_, vertices.size() * sizeof(Vertex), VK_BUFFER_USAGE_VERTEX_BUFFER_BIT,
                                MemoryIntent::Upload, name + "/vertices");
      std::memcpy(d.vertices.mapped, vertices.data(), vertices.size() * sizeof(Vertex));
      d.indices = createBuffer(ctx_, indices.size() * sizeof(std::uint32_t), VK_BUFFER_USAGE_INDEX_BUFFER_BIT,
                               MemoryIntent::Upload, name + "/indices");
      std::memcpy(d.indices.mapped, indices.data(), indices.size() * sizeof(std::uint32_t));
      d.index_count = static_cast<std::uint32_t>(indices.size());
      materials.push_back({p.base_colour_factor, glm::vec4(p.alpha_cutoff, 0.0f, 0.0f, 0.0f)});
      draw_texture.push_back(p.base_colour_texture < 0 ? -1
                                                       : static_cast<int>(first_texture) + p.base_colour_texture);
      draws_.push_back(std::move(d));
    }
  }
  if (draws_.empty()) return;

  // One material block per draw, each at a UBO-aligned offset of one buffer; one set per draw.
  const VkDeviceSize align = std::max<VkDeviceSize>(ctx_.properties().limits.minUniformBufferOffsetAlignment, 1);
  const VkDeviceSize stride = (sizeof(gpu::MeshMaterial) + align - 1) / align * align;
  materials_ = createBuffer(ctx_, stride * draws_.size(), VK_BUFFER_USAGE_UNIFORM_BUFFER_BIT, MemoryIntent::Upload,
                            "mesh/materials");
  for (std::size_t i = 0; i < materials.size(); ++i)
    std::memcpy(static_cast<char*>(materials_.mapped) + i * stride, &materials[i], sizeof(gpu::MeshMaterial));
  const auto count = static_cast<std::uint32_t>(draws_.size());
  const VkDescriptorPoolSize sizes[2] = {{VK_DESCRIPTOR_TYPE_COMBINED_IMAGE_SAMPLER, count},
                                         {VK_DESCRIPTOR_TYPE_UNIFORM_BUFFER, count}};
  const VkDescriptorPoolCreateInfo pool_info{.sType = VK_STRUCTURE_TYPE_DESCRIPTOR_POOL_CREATE_INFO,
                                             .maxSets = count,
                                             .poolSizeCount = 2,
                                             .pPoolSizes = sizes};
  VkDescriptorPool pool = VK_NULL_HANDLE;
  VK_CHECK(vkCreateDescriptorPool(ctx_.device(), &pool_info, nullptr, &pool));
  pool_ = DescriptorPoolOwner(ctx_.device(), pool);
  ctx_.name(pool, VK_OBJECT_TYPE_DESCRIPTOR_POOL, "mesh/descriptor-pool");
  const std::vector<VkDescriptorSetLayout> layouts(draws_.size(), set_layout_.get());
  std::vector<VkDescriptorSet> sets(draws_.size());
  const VkDescriptorSetAllocateInfo alloc{.sType = VK_STRUCTURE_TYPE_DESCRIPTOR_SET_ALLOCATE_INFO,
                                          .descriptorPool = pool,
                                          .descriptorSetCount = count,
                                          .pSetLayouts = layouts.data()};
  VK_CHECK(vkAllocateDescriptorSets(ctx_.device(), &alloc, sets.data()));
  for (std::size_t i = 0; i < draws_.size(); ++i) {
    draws_[i].set = sets[i];
    const Texture& texture = draw_texture[i] < 0 ? white_ : textures_[draw_texture[i]];
    const VkDescriptorImageInfo image{texture.sampler.get(), texture.image.view.get(),
                                      VK_IMAGE_LAYOUT_SHADER_READ_ONLY_OPTIMAL};
    const VkDescriptorBufferInfo buffer{materials_.get(), i * stride, sizeof(gpu::MeshMaterial)};
    const VkWriteDescriptorSet writes[2] = {
        {.sType = VK_STRUCTURE_TYPE_WRITE_DESCRIPTOR_SET, .dstSet = sets[i], .dstBinding = gpu::kBindingMeshBaseColour,
         .descriptorCount = 1, .descriptorType = VK_DESCRIPTOR_TYPE_COMBINED_IMAGE_SAMPLER, .pImageInfo = &image},
        {.sType = VK_STRUCTURE_TYPE_WRITE_DESCRIPTOR_SET, .dstSet = sets[i], .dstBinding = gpu::kBindingMeshMaterial,
         .descriptorCount = 1, .descriptorType = VK_DESCRIPTOR_TYPE_UNIFORM_BUFFER, .pBufferInfo = &buffer}};
    vkUpdateDescriptorSets(ctx_.device(), 2, writes, 0, nullptr);
  }
}

// The draws of one kind for one eye; blended ones back to front by the distance of their centre.
void MeshPass::drawAll(VkCommandBuffer cmd, const EyeView& eye, Kind kind, bool blended) const {
  std::vector<std::size_t> order;
  for (std::size_t i = 0; i < draws_.size(); ++i)
    if (draws_[i].blend == blended && (blended || draws_[i].mask == (kind == kMask))) order.push_back(i);
  if (blended) {
    const glm::dvec3 eye_pos = glm::dvec3(glm::inverse(eye.eye_from_world) * glm::dvec4(0.0, 0.0, 0.0, 1.0));
    std::stable_sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) {
      return glm::length(draws_[a].centre - eye_pos) > glm::length(draws_[b].centre - eye_pos);
    });
  }
  VkPipeline bound = VK_NULL_HANDLE;
  for (std::size_t i : order) {
    const Draw& d = draws_[i];
    const VkPipeline pipeline = pipelines_[kind][d.double_sided ? 0 : 1].get();
    if (pipeline != bound) vkCmdBindPipeline(cmd, VK_PIPELINE_BIND_POINT_GRAPHICS, pipeline);
    bound = pipeline;
    const glm::dmat4 eye_from_mesh = eye.eye_from_world * d.world_from_mesh;
    const Push push{glm::mat4(eye.clip_from_eye * eye_from_mesh), glm::mat4(eye_from_mesh)};
    vkCmdPushConstants(cmd, layout_.get(), VK_SHADER_STAGE_VERTEX_BIT, 0, sizeof(Push), &push);
    vkCmdBindDescriptorSets(cmd, VK_PIPELINE_BIND_POINT_GRAPHICS, layout_.get(), 0, 1, &d.set, 0, nullptr);
    const VkBuffer vb = d.vertices.get();
    const VkDeviceSize offset = 0;
    vkCmdBindVertexBuffers(cmd, 0, 1, &vb, &offset);
    vkCmdBindIndexBuffer(cmd, d.indices.get(), 0, VK_INDEX_TYPE_UINT32);
    vkCmdDrawIndexed(cmd, d.index_count, 1, 0, 0, 0);
  }
}

void MeshPass::record(VkCommandBuffer cmd, std::uint32_t slot, const StereoView& view) const {
  const Target& t = targets_[slot];
  VkClearValue clears[5];
  clears[0].color = {{0.0f, 0.0f, 0.0f, 0.0f}};
  clears[1].color = {{1.0f, 0.0f, 0.0f, 0.0f}};
  clears[2] = clears[0];
  clears[3] = clears[1];
  clears[4].depthStencil = {1.0f, 0};
  for (int e = 0; e < 2; ++e) {
    const VkRenderPassBeginInfo begin{.sType = VK_STRUCTURE_TYPE_RENDER_PASS_BEGIN_INFO,
                                      .renderPass = render_pass_,
                                      .framebuffer = t.framebuffer[e],
                                      .renderArea = {{0, 0}, {width_, height_}},
                                      .clearValueCount = 5,
                                      .pClearValues = clears};
    vkCmdBeginRenderPass(cmd, &begin, VK_SUBPASS_CONTENTS_INLINE);
    drawAll(cmd, view.eye[e], kOpaque, false);
    drawAll(cmd, view.eye[e], kMask, false);
    vkCmdNextSubpass(cmd, VK_SUBPASS_CONTENTS_INLINE);
    drawAll(cmd, view.eye[e], kBlendColour, true);
    vkCmdNextSubpass(cmd, VK_SUBPASS_CONTENTS_INLINE);
    drawAll(cmd, view.eye[e], kBlendDepth, true);
    vkCmdEndRenderPass(cmd);
  }
}

}  // namespace volroam
