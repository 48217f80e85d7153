#include "renderer/ray_caster.h"

#include <algorithm>
#include <array>
#include <bit>
#include <cmath>
#include <cstring>
#include <ctime>

#include "renderer/empty_space.h"
#include "renderer/vk_check.h"
#include "shaders/gpu_shared.h"
#include "volume/preintegration.h"
#include "raycast.comp.spv.h"  // generated at build time: uint32_t raycast_spv[]

namespace volroam {

namespace {
constexpr std::uint32_t kQueriesPerFrame = 4;  // begin, after uploads, after ray cast, end
constexpr std::uint32_t kBindingCount = 12;
// Blocked empty-space boxes grown anew per frame (EmptyBoxUpdateOptions::rebuild_budget); the
// rest are cut to cubes until the updater's sweep (1/32 of the grid's slices a frame) grows them.
// Grids up to 32^3 cells get the maximal update on the render thread (under a millisecond at 19^3:
// docs/BENCHMARKS.md); grids above 48^3 cells (the default of RendererOptions::
// empty_box_worker_cells) the updater on a worker (EmptyBoxWorker), the render thread only checking the worker's newest boxes against the frame's grid (checkEmptySpaceBoxes:
// at 74^3 1.2-2.1x less render-thread CPU and no more entry passes; at 37^3 it saved too little
// for 1.1-1.2x the passes, so grids in between keep the updater on the render thread).
constexpr std::size_t kEmptyBoxRebuildBudget = 4096;
constexpr std::size_t kEmptyBoxMaximalCells = 32 * 32 * 32;

// This thread's CPU time in ms.
double threadCpuMs() {
  timespec ts{};
  ::clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return double(ts.tv_sec) * 1e3 + double(ts.tv_nsec) * 1e-6;
}
}  // namespace

const char* samplingModeName(SamplingMode mode) {
  switch (mode) {
    case SamplingMode::Constant: return "constant";
    case SamplingMode::Lod: return "adaptive-lod";
    case SamplingMode::Opacity: return "adaptive-opacity";
    case SamplingMode::LodOpacity: return "adaptive-lod-opacity";
  }
  return "?";
}

const char* lodTransitionName(LodTransition transition) {
  switch (transition) {
    case LodTransition::None: return "none";
    case LodTransition::Narrow: return "narrow";
    case LodTransition::Zone: return "zone";
  }
  return "?";
}

Expected<LodTransition> parseLodTransition(std::string_view name) {
  for (LodTransition t : {LodTransition::None, LodTransition::Narrow, LodTransition::Zone})
    if (name == lodTransitionName(t)) return t;
  return makeError("LOD transition '" + std::string(name) + "': expected none, narrow or zone");
}

RayCastSettings referenceSettings(float step) {
  return {.sampling = SamplingMode::Constant,
          .classification = Classification::PostClassified,
          .base_step = step,
          .ert_threshold = kNoEarlyTermination};
}

struct Renderer::Tables {
  Image tf;
  Image preint;        // a 1x1x1 stand-in when pre-integration is off
  Image plain;         // the finest level as one texture (1x1x1 stand-in when off)
  Image display;       // the display LUT (1x1x1 stand-in when off)
  glm::vec4 display_params{0.0f};  // FrameUniforms::display
  glm::vec2 tf_domain{0.0f, 1.0f};  // normalised internal values of the TF's first/last point
  float opacity_reference = 1.0f;  // finest voxels: the TF's alpha is the opacity of this slab
  float preint_h0 = 1.0f;
  int preint_slices = 1, preint_n = 1;
  bool has_preint = false, has_plain = false;
  // Of the TF texture's first i texels, how many have non-zero opacity (occupiedBox).
  std::vector<std::uint32_t> tf_opaque_prefix;
};

struct Renderer::FrameSlot {
  VkCommandBuffer cmd = VK_NULL_HANDLE;
  FenceOwner fence;
  VkDescriptorSet set = VK_NULL_HANDLE;
  Buffer uniforms, grid, nodes, counter, readback;
  Image output, depth;  // stereo colour (RGBA32F) and window depth (R32F), layer = eye
  std::uint32_t index = 0;
  std::uint64_t frame = 0;
  bool in_flight = false, wants_readback = false;
  std::uint32_t uploads = 0;
  SummaryStats occupied;  // the occupied boxes (the atlas's summaries) at this frame's prepare
  double submit_cpu_ms = 0.0, atlas_cpu_ms = 0.0;
  FrameResult result;
  // The page table's grid as last written into `grid` (writePageTable): the next cut's empty
  // boxes are updated from it (empty_space.h), with the updater that wrote it.
  std::vector<std::uint32_t> cells;
  EmptyBoxUpdater boxes{0, kEmptyBoxRebuildBudget, kEmptyBoxMaximalCells};
  // Grids above RendererOptions::empty_box_worker_cells: the worker that updates the boxes, one
  // for all slots.
  std::shared_ptr<EmptyBoxWorker> box_worker;
  std::vector<std::uint32_t> box_taken;  // the worker's boxes last taken (swapped in and out)
};

Renderer::Renderer(const Context& ctx, const BrickStore& store, const RendererOptions& options)
    : ctx_(ctx), store_(store), options_(options) {}

Renderer::~Renderer() {
  // Every frame slot's fence, not vkDeviceWaitIdle: only our own work must finish.
  for (auto& slot : slots_)
    if (slot->in_flight) {
      VkFence f = slot->fence.get();
      vkWaitForFences(ctx_.device(), 1, &f, VK_TRUE, UINT64_MAX);
    }
  if (!slots_.empty()) {
    std::vector<VkCommandBuffer> cmds;
    for (auto& slot : slots_) cmds.push_back(slot->cmd);
    vkFreeCommandBuffers(ctx_.device(), ctx_.commandPool(), static_cast<std::uint32_t>(cmds.size()), cmds.data());
  }
}

std::uint64_t occupiedBox(const Scalar* samples, std::uint32_t b, std::span<const std::uint32_t> tf_opaque_prefix,
                          glm::vec2 tf_domain) {
  // A sample's TF texel (the lower one of the two a linear fetch at its value reads, in float as the
  // shader maps it) does not decrease with its value, so a cell's smallest and largest texel are
  // those of its smallest and largest sample. Those are taken on the samples themselves: the min and
  // max over two neighbours along x, y and z in turn (lower index first), then mapped once per cell.
  const auto n = static_cast<std::int64_t>(tf_opaque_prefix.size()) - 1;
  const double lo = tf_domain.x, span = std::max(double(tf_domain.y) - lo, 1e-30);
  const auto scale = static_cast<float>(double(n - 1) / (kInternalMax * span));
  const auto offset = static_cast<float>(-lo / span * double(n - 1));
  const auto top = static_cast<float>(n - 1);
  const auto texel = [&](Scalar v) {
    return static_cast<std::int64_t>(std::clamp(static_cast<float>(v) * scale + offset, 0.0f, top));
  };
  const std::size_t count = std::size_t(b) * b * b;
  // Scratch kept between calls (a brick's worth each; the atlas stages bricks one by one).
  thread_local std::vector<Scalar> vmin, vmax, next_min, next_max;
  vmin.assign(samples, samples + count);
  vmax.assign(samples, samples + count);
  next_min.resize(count);
  next_max.resize(count);
  for (const std::size_t stride : {std::size_t(1), std::size_t(b), std::size_t(b) * b}) {
    const Scalar* from_min = vmin.data();
    const Scalar* from_max = vmax.data();
    Scalar* to_min = next_min.data();
    Scalar* to_max = next_max.data();
    const std::size_t m = count - stride;
    for (std::size_t i = 0; i < m; ++i) {
      to_min[i] = std::min(from_min[i], from_min[i + stride]);
      to_max[i] = std::max(from_max[i], from_max[i + stride]);
    }
    std::copy(from_min + m, from_min + count, to_min + m);
    std::copy(from_max + m, from_max + count, to_max + m);
    vmin.swap(next_min);
    vmax.swap(next_max);
  }
  // A cell's values lie between its samples' smallest and largest; its fetches read the TF texels
  // from the lower texel of the smallest to the upper one of the largest, and one more on each side
  // for rounding (the shader's interpolation and domain mapping, and this one, run in float).
  glm::ivec3 first(255), last(-1);
  for (std::uint32_t z = 0; z + 1 < b; ++z)
    for (std::uint32_t y = 0; y + 1 < b; ++y)
      for (std::uint32_t x = 0; x + 1 < b; ++x) {
        const std::size_t i = (std::size_t(z) * b + y) * b + x;
        const std::int64_t from = std::max<std::int64_t>(texel(vmin[i]) - 1, 0);
        const std::int64_t to = std::min<std::int64_t>(texel(vmax[i]) + 3, n);
        if (!(from < to && tf_opaque_prefix[std::size_t(to)] > tf_opaque_prefix[std::size_t(from)])) continue;
        first = glm::min(first, glm::ivec3(int(x), int(y), int(z)));
        last = glm::max(last, glm::ivec3(int(x), int(y), int(z)));
      }
  if (last.x < 0) return gpu::kOccupiedNone;
  const glm::uvec3 l(first), h(last + 1);
  return std::uint64_t(l.x | l.y << 8 | l.z << 16) | std::uint64_t(h.x | h.y << 8 | h.z << 16) << 32;
}

std::uint64_t wholeBrickBox(std::uint32_t b) {
  const std::uint64_t h = b - 1;
  return (h | h << 8 | h << 16) << 32;
}

Expected<std::unique_ptr<Renderer>> Renderer::create(const Context& ctx, const BrickStore& store,
                                                     const TransferFunction& tf,
                                                     const RendererOptions& options) {
  if (options.width == 0 || options.height == 0 || options.width > 8192 || options.height > 8192)
    return makeError("renderer: image size " + std::to_string(options.width) + "x" +
                     std::to_string(options.height) + " is outside 1..8192");
  for (VkFormat f : {VK_FORMAT_R16_UNORM, VK_FORMAT_R32G32B32A32_SFLOAT})
    if (!supportsLinearSampling(ctx, f))
      return makeError("renderer: the device cannot filter format " + std::to_string(f) + " linearly");
  {  // context geometry is drawn on the same queue
    std::uint32_t count = 0;
    vkGetPhysicalDeviceQueueFamilyProperties(ctx.physicalDevice(), &count, nullptr);
    std::vector<VkQueueFamilyProperties> families(count);
    vkGetPhysicalDeviceQueueFamilyProperties(ctx.physicalDevice(), &count, families.data());
    if (ctx.queueFamily() >= count || !(families[ctx.queueFamily()].queueFlags & VK_QUEUE_GRAPHICS_BIT))
      return makeError("renderer: the compute queue has no graphics support (context geometry needs it)");
  }
  {  // the shader sums its counters per subgroup
    VkPhysicalDeviceSubgroupProperties subgroup{.sType = VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_SUBGROUP_PROPERTIES};
    VkPhysicalDeviceProperties2 props{.sType = VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_PROPERTIES_2, .pNext = &subgroup};
    vkGetPhysicalDeviceProperties2(ctx.physicalDevice(), &props);
    const VkSubgroupFeatureFlags needed =
        VK_SUBGROUP_FEATURE_BASIC_BIT | VK_SUBGROUP_FEATURE_ARITHMETIC_BIT;
    if (!(subgroup.supportedStages & VK_SHADER_STAGE_COMPUTE_BIT) || (subgroup.supportedOperations & needed) != needed)
      return makeError("renderer: the device has no subgroup arithmetic in compute shaders (the ray caster needs it)");
  }
  std::unique_ptr<Renderer> r(new Renderer(ctx, store, options));
  try {
    r->atlas_ = std::make_unique<BrickAtlas>(ctx, store, options.atlas);
    r->createTables(tf);
    // Runs on the atlas's worker thread: it owns copies of the TF tables it reads (the Renderer
    // and its tables may go first), and the TF is fixed per Renderer, so a box never goes stale.
    const std::uint32_t b = store.layout().brickSize();
    r->atlas_->setBrickSummary([prefix = r->tables_->tf_opaque_prefix, domain = r->tables_->tf_domain,
                                b](const Scalar* samples) { return occupiedBox(samples, b, prefix, domain); },
                               wholeBrickBox(b));
    r->createPipelineLayout();
    r->meshes_ = std::make_unique<MeshPass>(ctx, options.width, options.height, kFramesInFlight);
    r->createFrameSlots();
    VkPhysicalDeviceSubgroupProperties subgroup{.sType = VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_SUBGROUP_PROPERTIES};
    VkPhysicalDeviceProperties2 props{.sType = VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_PROPERTIES_2, .pNext = &subgroup};
    vkGetPhysicalDeviceProperties2(ctx.physicalDevice(), &props);
    r->subgroup_size_ = subgroup.subgroupSize;
  } catch (const VulkanError& e) {
    return makeError(std::string("renderer: ") + e.what());
  }
  return r;
}

void Renderer::createTables(const TransferFunction& tf) {
  tables_ = std::make_unique<Tables>();
  Tables& t = *tables_;
  const ValueMapping& mapping = store_.info().mapping;
  const double lo = tf.points().front().value, hi = std::max(tf.points().back().value, lo + 1e-6);
  t.opacity_reference = static_cast<float>(tf.opacityReferenceVoxels());
  t.tf_domain = {static_cast<float>(mapping.toInternal(lo) / kInternalMax),
                 static_cast<float>(mapping.toInternal(hi) / kInternalMax)};
  // Premultiplied linear RGBA at node-centred points over the TF's domain.
  const std::uint32_t n = std::max<std::uint32_t>(options_.tf_texels, 2);
  std::vector<float> texels(std::size_t(n) * 4);
  for (std::uint32_t i = 0; i < n; ++i) {
    const glm::dvec4 c = tf.evaluate(lo + (hi - lo) * i / (n - 1));
    for (int k = 0; k < 3; ++k) texels[i * 4 + k] = static_cast<float>(c[k] * c.a);
    texels[i * 4 + 3] = static_cast<float>(c.a);
  }
  t.tf_opaque_prefix.assign(n + 1, 0);
  for (std::uint32_t i = 0; i < n; ++i) t.tf_opaque_prefix[i + 1] = t.tf_opaque_prefix[i] + (texels[i * 4 + 3] > 0.0f ? 1 : 0);
  t.tf = createImageWithData(ctx_, {.type = VK_IMAGE_TYPE_1D, .view_type = VK_IMAGE_VIEW_TYPE_1D,
                                    .format = VK_FORMAT_R32G32B32A32_SFLOAT, .extent = {n, 1, 1}},
                             texels.data(), texels.size() * sizeof(float),
                             VK_IMAGE_LAYOUT_SHADER_READ_ONLY_OPTIMAL, "classification/tf");

  const ImageDesc rgba3d{.format = VK_FORMAT_R32G32B32A32_SFLOAT};
  const float zero4[4] = {0, 0, 0, 0};
  if (options_.preintegration) {
    PreintSpec spec{.n = options_.preint_n, .s_min = lo, .s_max = hi,
                    .layout = PreintLayout::Exponential, .k = options_.preint_slices,
                    .h0 = options_.preint_h0};
    auto table = buildPreintegration(tf, spec);
    if (!table) throw VulkanError("pre-integration: " + table.error().message, VK_ERROR_INITIALIZATION_FAILED);
    ImageDesc desc = rgba3d;
    const auto un = static_cast<std::uint32_t>(table->n());
    desc.extent = {un, un, static_cast<std::uint32_t>(table->slices())};
    t.preint = createImageWithData(ctx_, desc, table->data().data(), table->data().size() * sizeof(float),
                                   VK_IMAGE_LAYOUT_SHADER_READ_ONLY_OPTIMAL, "classification/preint-3d");
    t.preint_h0 = options_.preint_h0;
    t.preint_slices = table->slices();
    t.preint_n = table->n();
    t.has_preint = true;
  } else {
    t.preint = createImageWithData(ctx_, rgba3d, zero4, sizeof(zero4),
                                   VK_IMAGE_LAYOUT_SHADER_READ_ONLY_OPTIMAL, "classification/preint-unused");
  }

  if (options_.plain_volume) {
    // The finest level's bricks, interiors only, put back into one volume.
    const OctreeLayout& layout = store_.layout();
    const glm::u32vec3 dims = layout.dims();
    const std::uint32_t b = layout.brickSize(), c = layout.interior();
    std::vector<Scalar> volume(std::size_t(dims.x) * dims.y * dims.z);
    std::vector<Scalar> brick(store_.brickSamples());
    for (std::uint32_t id = layout.levelBegin(layout.finest()); id < layout.levelBegin(layout.finest() + 1); ++id) {
      const Status s = store_.readBrick(id, brick.data());
      if (!s) throw VulkanError("plain volume: " + s.error().message, VK_ERROR_INITIALIZATION_FAILED);
      const OctreeNode& node = layout.node(id);
      for (std::uint32_t z = node.voxel_lo.z; z < node.voxel_hi.z; ++z)
        for (std::uint32_t y = node.voxel_lo.y; y < node.voxel_hi.y; ++y) {
          const std::uint32_t bz = z - node.voxel_lo.z + 1, by = y - node.voxel_lo.y + 1;
          const Scalar* src = &brick[(std::size_t(bz) * b + by) * b + 1];
          std::copy(src, src + (node.voxel_hi.x - node.voxel_lo.x),
                    &volume[(std::size_t(z) * dims.y + y) * dims.x + node.voxel_lo.x]);
        }
      (void)c;
    }
    t.plain = createImageWithData(ctx_, {.format = VK_FORMAT_R16_UNORM, .extent = {dims.x, dims.y, dims.z}},
                                  volume.data(), volume.size() * sizeof(Scalar),
                                  VK_IMAGE_LAYOUT_SHADER_READ_ONLY_OPTIMAL, "volume/plain-finest");
    t.has_plain = true;
  } else {
    const Scalar zero = 0;
    t.plain = createImageWithData(ctx_, {.format = VK_FORMAT_R16_UNORM}, &zero, sizeof(zero),
                                  VK_IMAGE_LAYOUT_SHADER_READ_ONLY_OPTIMAL, "volume/plain-unused");
  }

  if (const DisplayLut* lut = options_.display_lut) {
    VR_CHECK(lut->size >= 2 && lut->rgba.size() == 4u * lut->size * lut->size * lut->size,
             "display LUT is not size^3 RGBA");
    const auto edge = static_cast<std::uint32_t>(lut->size);
    t.display = createImageWithData(ctx_, {.format = VK_FORMAT_R32G32B32A32_SFLOAT, .extent = {edge, edge, edge}},
                                    lut->rgba.data(), lut->rgba.size() * sizeof(float),
                                    VK_IMAGE_LAYOUT_SHADER_READ_ONLY_OPTIMAL, "colour/display-lut");
    const LutShaper& sh = lut->shaper;
    t.display_params = {sh.knee, sh.max_linear, 1.0f / std::log2(1.0f + sh.max_linear / sh.knee),
                        static_cast<float>(edge)};
  } else {
    t.display = createImageWithData(ctx_, rgba3d, zero4, sizeof(zero4), VK_IMAGE_LAYOUT_SHADER_READ_ONLY_OPTIMAL,
                                    "colour/display-unused");
  }

  const VkSamplerCreateInfo sampler_info{.sType = VK_STRUCTURE_TYPE_SAMPLER_CREATE_INFO,
                                         .magFilter = VK_FILTER_LINEAR,
                                         .minFilter = VK_FILTER_LINEAR,
                                         .mipmapMode = VK_SAMPLER_MIPMAP_MODE_NEAREST,
                                         .addressModeU = VK_SAMPLER_ADDRESS_MODE_CLAMP_TO_EDGE,
                                         .addressModeV = VK_SAMPLER_ADDRESS_MODE_CLAMP_TO_EDGE,
                                         .addressModeW = VK_SAMPLER_ADDRESS_MODE_CLAMP_TO_EDGE,
                                         .maxLod = 0.0f};
  VkSampler sampler = VK_NULL_HANDLE;
  VK_CHECK(vkCreateSampler(ctx_.device(), &sampler_info, nullptr, &sampler));
  sampler_ = SamplerOwner(ctx_.device(), sampler);
  ctx_.name(sampler, VK_OBJECT_TYPE_SAMPLER, "raycast/linear-clamp");
}

void Renderer::createPipelineLayout() {
  const VkDevice device = ctx_.device();
  const VkDescriptorType types[kBindingCount] = {
      VK_DESCRIPTOR_TYPE_UNIFORM_BUFFER,         VK_DESCRIPTOR_TYPE_COMBINED_IMAGE_SAMPLER,
      VK_DESCRIPTOR_TYPE_COMBINED_IMAGE_SAMPLER, VK_DESCRIPTOR_TYPE_COMBINED_IMAGE_SAMPLER,
      VK_DESCRIPTOR_TYPE_STORAGE_BUFFER,         VK_DESCRIPTOR_TYPE_STORAGE_BUFFER,
      VK_DESCRIPTOR_TYPE_STORAGE_IMAGE,          VK_DESCRIPTOR_TYPE_STORAGE_BUFFER,
      VK_DESCRIPTOR_TYPE_STORAGE_IMAGE,          VK_DESCRIPTOR_TYPE_STORAGE_IMAGE,
      VK_DESCRIPTOR_TYPE_COMBINED_IMAGE_SAMPLER, VK_DESCRIPTOR_TYPE_STORAGE_IMAGE};
  static_assert(gpu::kBindingDepth + 1 == kBindingCount);
  VkDescriptorSetLayoutBinding bindings[kBindingCount];
  for (std::uint32_t i = 0; i < kBindingCount; ++i)
    bindings[i] = {.binding = i, .descriptorType = types[i], .descriptorCount = 1,
                   .stageFlags = VK_SHADER_STAGE_COMPUTE_BIT};
  const VkDescriptorSetLayoutCreateInfo set_info{.sType = VK_STRUCTURE_TYPE_DESCRIPTOR_SET_LAYOUT_CREATE_INFO,
                                                 .bindingCount = kBindingCount,
                                                 .pBindings = bindings};
  VkDescriptorSetLayout set_layout = VK_NULL_HANDLE;
  VK_CHECK(vkCreateDescriptorSetLayout(device, &set_info, nullptr, &set_layout));
  set_layout_ = DescriptorSetLayoutOwner(device, set_layout);
  ctx_.name(set_layout, VK_OBJECT_TYPE_DESCRIPTOR_SET_LAYOUT, "raycast/set-layout");
  const VkPipelineLayoutCreateInfo layout_info{.sType = VK_STRUCTURE_TYPE_PIPELINE_LAYOUT_CREATE_INFO,
                                               .setLayoutCount = 1,
                                               .pSetLayouts = &set_layout};
  VkPipelineLayout layout = VK_NULL_HANDLE;
  VK_CHECK(vkCreatePipelineLayout(device, &layout_info, nullptr, &layout));
  pipeline_layout_ = PipelineLayoutOwner(device, layout);
  ctx_.name(layout, VK_OBJECT_TYPE_PIPELINE_LAYOUT, "raycast/pipeline-layout");

  const VkShaderModuleCreateInfo module_info{.sType = VK_STRUCTURE_TYPE_SHADER_MODULE_CREATE_INFO,
                                             .codeSize = sizeof(raycast_spv),
                                             .pCode = raycast_spv};
  VkShaderModule module = VK_NULL_HANDLE;
  VK_CHECK(vkCreateShaderModule(device, &module_info, nullptr, &module));
  shader_ = ShaderModuleOwner(device, module);
  ctx_.name(module, VK_OBJECT_TYPE_SHADER_MODULE, "raycast/shader");

  VkDescriptorPoolSize sizes[4] = {{VK_DESCRIPTOR_TYPE_UNIFORM_BUFFER, kFramesInFlight},
                                   {VK_DESCRIPTOR_TYPE_COMBINED_IMAGE_SAMPLER, 4 * kFramesInFlight},
                                   {VK_DESCRIPTOR_TYPE_STORAGE_BUFFER, 3 * kFramesInFlight},
                                   {VK_DESCRIPTOR_TYPE_STORAGE_IMAGE, 4 * kFramesInFlight}};
  const VkDescriptorPoolCreateInfo pool_info{.sType = VK_STRUCTURE_TYPE_DESCRIPTOR_POOL_CREATE_INFO,
                                             .maxSets = kFramesInFlight,
                                             .poolSizeCount = 4,
                                             .pPoolSizes = sizes};
  VkDescriptorPool pool = VK_NULL_HANDLE;
  VK_CHECK(vkCreateDescriptorPool(device, &pool_info, nullptr, &pool));
  descriptor_pool_ = DescriptorPoolOwner(device, pool);
  ctx_.name(pool, VK_OBJECT_TYPE_DESCRIPTOR_POOL, "raycast/descriptor-pool");

  const VkQueryPoolCreateInfo query_info{.sType = VK_STRUCTURE_TYPE_QUERY_POOL_CREATE_INFO,
                                         .queryType = VK_QUERY_TYPE_TIMESTAMP,
                                         .queryCount = kQueriesPerFrame * kFramesInFlight};
  VkQueryPool queries = VK_NULL_HANDLE;
  VK_CHECK(vkCreateQueryPool(device, &query_info, nullptr, &queries));
  queries_ = QueryPoolOwner(device, queries);
  ctx_.name(queries, VK_OBJECT_TYPE_QUERY_POOL, "frame/timestamps");
}

void Renderer::createFrameSlots() {
  const VkDevice device = ctx_.device();
  const glm::u32vec3 grid = store_.layout().levelBricks(store_.layout().finest());
  const VkDeviceSize cells = VkDeviceSize(grid.x) * grid.y * grid.z;
  const VkDeviceSize pixels = VkDeviceSize(options_.width) * options_.height * 2;
  const auto box_worker =
      cells > options_.empty_box_worker_cells ? std::make_shared<EmptyBoxWorker>(kEmptyBoxRebuildBudget) : nullptr;
  for (std::uint32_t i = 0; i < kFramesInFlight; ++i) {
    auto slot = std::make_unique<FrameSlot>();
    slot->index = i;
    slot->box_worker = box_worker;
    const std::string prefix = "frame" + std::to_string(i) + "/";
    const VkCommandBufferAllocateInfo alloc{.sType = VK_STRUCTURE_TYPE_COMMAND_BUFFER_ALLOCATE_INFO,
                                            .commandPool = ctx_.commandPool(),
                                            .level = VK_COMMAND_BUFFER_LEVEL_PRIMARY,
                                            .commandBufferCount = 1};
    VK_CHECK(vkAllocateCommandBuffers(device, &alloc, &slot->cmd));
    ctx_.name(slot->cmd, VK_OBJECT_TYPE_COMMAND_BUFFER, prefix + "commands");
    const VkFenceCreateInfo fence_info{.sType = VK_STRUCTURE_TYPE_FENCE_CREATE_INFO,
                                       .flags = VK_FENCE_CREATE_SIGNALED_BIT};
    VkFence fence = VK_NULL_HANDLE;
    VK_CHECK(vkCreateFence(device, &fence_info, nullptr, &fence));
    slot->fence = FenceOwner(device, fence);
    ctx_.name(fence, VK_OBJECT_TYPE_FENCE, prefix + "fence");
    slot->uniforms = createBuffer(ctx_, sizeof(gpu::FrameUniforms), VK_BUFFER_USAGE_UNIFORM_BUFFER_BIT,
                                  MemoryIntent::Upload, prefix + "uniforms");
    slot->grid = createBuffer(ctx_, cells * sizeof(std::uint32_t), VK_BUFFER_USAGE_STORAGE_BUFFER_BIT,
                              MemoryIntent::Upload, prefix + "page-table/grid");
    slot->nodes = createBuffer(ctx_, std::max<VkDeviceSize>(options_.atlas.max_bricks, 1) * sizeof(gpu::GpuNode),
                               VK_BUFFER_USAGE_STORAGE_BUFFER_BIT, MemoryIntent::Upload, prefix + "page-table/nodes");
    slot->counter = createBuffer(ctx_, sizeof(gpu::GpuCounters), VK_BUFFER_USAGE_STORAGE_BUFFER_BIT,
                                 MemoryIntent::Readback, prefix + "sample-counter");
    slot->readback = createBuffer(ctx_, pixels * (16 + 4), VK_BUFFER_USAGE_TRANSFER_DST_BIT, MemoryIntent::Readback,
                                  prefix + "readback");
    slot->output = createImage(ctx_, {.type = VK_IMAGE_TYPE_2D, .view_type = VK_IMAGE_VIEW_TYPE_2D_ARRAY,
                                      .format = VK_FORMAT_R32G32B32A32_SFLOAT,
                                      .extent = {options_.width, options_.height, 1}, .layers = 2,
                                      .usage = VK_IMAGE_USAGE_STORAGE_BIT | VK_IMAGE_USAGE_TRANSFER_SRC_BIT},
                               prefix + "stereo-colour");
    slot->depth = createImage(ctx_, {.type = VK_IMAGE_TYPE_2D, .view_type = VK_IMAGE_VIEW_TYPE_2D_ARRAY,
                                     .format = VK_FORMAT_R32_SFLOAT,
                                     .extent = {options_.width, options_.height, 1}, .layers = 2,
                                     .usage = VK_IMAGE_USAGE_STORAGE_BIT | VK_IMAGE_USAGE_TRANSFER_SRC_BIT},
                              prefix + "stereo-depth");
    ctx_.submitAndWait([&](VkCommandBuffer cmd) {
      for (VkImage image : {slot->output.get(), slot->depth.get()})
        imageBarrier(cmd, image, VK_PIPELINE_STAGE_TOP_OF_PIPE_BIT, 0, VK_IMAGE_LAYOUT_UNDEFINED,
                     VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, VK_ACCESS_SHADER_WRITE_BIT, VK_IMAGE_LAYOUT_GENERAL);
      vkCmdResetQueryPool(cmd, queries_.get(), i * kQueriesPerFrame, kQueriesPerFrame);
    });
    const VkDescriptorSetLayout layout = set_layout_.get();
    const VkDescriptorSetAllocateInfo set_alloc{.sType = VK_STRUCTURE_TYPE_DESCRIPTOR_SET_ALLOCATE_INFO,
                                                .descriptorPool = descriptor_pool_.get(),
                                                .descriptorSetCount = 1,
                                                .pSetLayouts = &layout};
    VK_CHECK(vkAllocateDescriptorSets(device, &set_alloc, &slot->set));
    ctx_.name(slot->set, VK_OBJECT_TYPE_DESCRIPTOR_SET, prefix + "descriptors");
    slots_.push_back(std::move(slot));
  }
}

VkPipeline Renderer::pipeline(bool bricked, SamplingMode sampling, bool preint, LodTransition transition,
                              bool meshes) {
  const auto key = std::make_tuple(bricked, sampling, preint, transition, meshes);
  auto it = pipelines_.find(key);
  if (it != pipelines_.end()) return it->second.get();
  const bool display = options_.display_lut != nullptr;
  const std::uint32_t values[6] = {bricked ? 1u : 0u, static_cast<std::uint32_t>(sampling), preint ? 1u : 0u,
                                   static_cast<std::uint32_t>(transition), display ? 1u : 0u, meshes ? 1u : 0u};
  const VkSpecializationMapEntry entries[6] = {{gpu::kSpecBricked, 0, 4},    {gpu::kSpecSampling, 4, 4},
                                               {gpu::kSpecPreint, 8, 4},     {gpu::kSpecTransition, 12, 4},
                                               {gpu::kSpecDisplay, 16, 4},   {gpu::kSpecMeshes, 20, 4}};
  const VkSpecializationInfo spec{.mapEntryCount = 6, .pMapEntries = entries, .dataSize = sizeof(values),
                                  .pData = values};
  const VkComputePipelineCreateInfo info{
      .sType = VK_STRUCTURE_TYPE_COMPUTE_PIPELINE_CREATE_INFO,
      .stage = {.sType = VK_STRUCTURE_TYPE_PIPELINE_SHADER_STAGE_CREATE_INFO,
                .stage = VK_SHADER_STAGE_COMPUTE_BIT,
                .module = shader_.get(),
                .pName = "main",
                .pSpecializationInfo = &spec},
      .layout = pipeline_layout_.get()};
  VkPipeline handle = VK_NULL_HANDLE;
  VK_CHECK(vkCreateComputePipelines(ctx_.device(), VK_NULL_HANDLE, 1, &info, nullptr, &handle));
  ctx_.name(handle, VK_OBJECT_TYPE_PIPELINE,
            std::string("raycast/") + (bricked ? "bricked-" : "plain-") + samplingModeName(sampling) +
                (preint ? "-preint" : "-post") + "-transition-" + lodTransitionName(transition) +
                (meshes ? "-meshes" : ""));
  return pipelines_.emplace(key, PipelineOwner(ctx_.device(), handle)).first->second.get();
}

void Renderer::writeUniforms(FrameSlot& slot, const FrameRequest& request) const {
  const OctreeLayout& layout = store_.layout();
  const VolumeInfo& info = store_.info();
  const glm::dmat4 world_from_voxel = worldFromVoxel(info);
  gpu::FrameUniforms u{};
  for (int e = 0; e < 2; ++e) {
    const EyeView& eye = request.view.eye[e];
    const glm::dmat4 clip_from_voxel = eye.clip_from_eye * eye.eye_from_world * world_from_voxel;
    u.eye[e].voxel_from_clip = glm::mat4(glm::inverse(clip_from_voxel));
    u.eye[e].clip_from_voxel = glm::mat4(clip_from_voxel);
    const glm::dvec4 origin = glm::inverse(eye.eye_from_world * world_from_voxel) * glm::dvec4(0, 0, 0, 1);
    u.eye[e].origin_voxel = glm::vec4(glm::dvec3(origin) / origin.w, 1.0);
  }
  const RayCastSettings& s = request.settings;
  u.volume_dims = glm::vec4(glm::vec3(layout.dims()), tables_->opacity_reference);
  u.step = {s.base_step, s.h_min, s.h_max, s.opacity_exponent};
  u.tf_range = {tables_->tf_domain.x, tables_->tf_domain.y, s.ert_threshold, static_cast<float>(tables_->tf.desc.extent.width)};
  const glm::uvec3 atlas = request.plain ? layout.dims() : atlas_->texels();
  u.atlas_dims = glm::vec4(glm::vec3(atlas), static_cast<float>(layout.brickSize()));
  u.preint = {tables_->preint_h0, static_cast<float>(tables_->preint_slices), static_cast<float>(tables_->preint_n), 0.0f};
  u.grid_dims = glm::ivec4(glm::ivec3(layout.levelBricks(layout.finest())), static_cast<int>(layout.interior()));
  u.image = {static_cast<int>(options_.width), static_cast<int>(options_.height), layout.finest(),
             s.empty_space_skip ? 1 : 0};
  u.lod = {s.transition_zone, s.occupied_box_clip ? 1.0f : 0.0f, 0.0f, 0.0f};
  u.display = tables_->display_params;
  u.depth = {s.depth_opacity, 0.0f, 0.0f, 0.0f};
  std::memcpy(slot.uniforms.mapped, &u, sizeof(u));
}

// The page table: GpuNode per cut node (slot, level, box) and the finest-brick grid, each cell
// naming the cut node that covers it. A level-L node covers an aligned block of 2^(finest-L)
// finest bricks per axis (all levels share the interior C), so the grid is exact; the empty cells
// get their empty boxes (empty_space.h: updated from the last grid). Then each node's coarser neighbours: nodes are aligned to
// their own size, so a coarser node that reaches into one of the 26 regions beside a box (each as
// large as the box) holds all of it, and one grid lookup just outside the box finds it.
void Renderer::writePageTable(FrameSlot& slot, std::span<const std::uint32_t> cut) const {
  const OctreeLayout& layout = store_.layout();
  const glm::u32vec3 grid = layout.levelBricks(layout.finest());
  const std::uint32_t c = layout.interior();
  std::vector<std::uint32_t> cells(std::size_t(grid.x) * grid.y * grid.z, gpu::kEmptyCell);
  for (std::uint32_t i = 0; i < cut.size(); ++i) {
    const OctreeNode& n = layout.node(cut[i]);
    const glm::u32vec3 lo = n.voxel_lo / c, hi = (n.voxel_hi + c - 1u) / c;
    for (std::uint32_t z = lo.z; z < hi.z; ++z)
      for (std::uint32_t y = lo.y; y < hi.y; ++y)
        for (std::uint32_t x = lo.x; x < hi.x; ++x) {
          std::uint32_t& cell = cells[(std::size_t(z) * grid.y + y) * grid.x + x];
          VR_CHECK(cell == gpu::kEmptyCell, "two cut nodes cover one finest brick: not a cut");
          cell = i;
        }
  }
  // The empty boxes depend only on which cells are empty: updated from the latest grid written
  // (any slot's grid is a valid base for its own empty cells; a comparison when they did not
  // change), the updater's sweep carried along with it. With a worker: the worker's newest boxes
  // (for an older grid) or else the latest grid written, checked against this grid, which goes to
  // the worker if it changed.
  const FrameSlot* base = nullptr;
  for (const auto& other : slots_)
    if (other->cells.size() == cells.size() && (!base || other->frame > base->frame)) base = other.get();
  std::span<const std::uint32_t> from = base ? std::span<const std::uint32_t>(base->cells) : std::span<const std::uint32_t>();
  if (slot.box_worker) {
    if (slot.box_worker->take(slot.box_taken) && slot.box_taken.size() == cells.size()) from = slot.box_taken;
    if (checkEmptySpaceBoxes(cells, grid, from).changed > 0) slot.box_worker->submit(cells, grid);
  } else {
    if (base) slot.boxes = base->boxes;
    slot.boxes.update(cells, grid, from);
  }
  std::memcpy(slot.grid.mapped, cells.data(), cells.size() * sizeof(std::uint32_t));
  slot.cells = std::move(cells);
  const std::vector<std::uint32_t>& table = slot.cells;
  auto* nodes = static_cast<gpu::GpuNode*>(slot.nodes.mapped);
  for (std::uint32_t i = 0; i < cut.size(); ++i) {
    const OctreeNode& n = layout.node(cut[i]);
    const float scale = static_cast<float>(layout.scale(n.level));
    const glm::vec3 texel = glm::vec3(atlas_->slotTexel(atlas_->slotOf(cut[i]))) + 1.0f;
    const std::uint64_t occupied = atlas_->summaryOfSlot(atlas_->slotOf(cut[i]));
    nodes[i] = {.slot_origin = glm::vec4(texel, 1.0f / scale),
                .box_lo = glm::vec4(glm::vec3(n.voxel_lo), static_cast<float>(n.level)),
                .box_hi = glm::vec4(glm::vec3(n.voxel_hi), scale),
                .transition = glm::uvec4(0u, 0u, std::uint32_t(occupied), std::uint32_t(occupied >> 32))};
  }
  const glm::dvec3 dims(layout.dims());
  for (std::uint32_t i = 0; i < cut.size(); ++i) {
    const OctreeNode& n = layout.node(cut[i]);
    std::uint32_t mask = 0;
    float narrow = 0.0f;
    for (std::uint32_t r = 0; r < gpu::kNeighbourRegions; ++r) {
      const glm::ivec3 dir = glm::ivec3(int(r % 3), int(r / 3 % 3), int(r / 9)) - 1;
      if (dir == glm::ivec3(0)) continue;
      glm::dvec3 q;
      for (int a = 0; a < 3; ++a)
        q[a] = dir[a] < 0 ? n.voxel_lo[a] - 0.5 : dir[a] > 0 ? n.voxel_hi[a] + 0.5 : 0.5 * (n.voxel_lo[a] + n.voxel_hi[a]);
      if (glm::any(glm::lessThan(q, glm::dvec3(0.0))) || glm::any(glm::greaterThanEqual(q, dims))) continue;
      const glm::u32vec3 g = glm::min(glm::u32vec3(q / double(c)), grid - 1u);
      const std::uint32_t j = table[(std::size_t(g.z) * grid.y + g.y) * grid.x + g.x];
      if (j >= gpu::kEmptyCell || layout.node(cut[j]).level >= n.level) continue;
      mask |= 1u << r;
      narrow = std::max(narrow, 0.5f * static_cast<float>(layout.scale(layout.node(cut[j]).level)));
    }
    nodes[i].transition.x = mask;
    nodes[i].transition.y = std::bit_cast<std::uint32_t>(narrow);
  }
}

void Renderer::writeDescriptors(FrameSlot& slot, bool plain) const {
  const VkDescriptorBufferInfo uniforms{slot.uniforms.get(), 0, VK_WHOLE_SIZE};
  const VkDescriptorBufferInfo grid{slot.grid.get(), 0, VK_WHOLE_SIZE};
  const VkDescriptorBufferInfo nodes{slot.nodes.get(), 0, VK_WHOLE_SIZE};
  const VkDescriptorBufferInfo counter{slot.counter.get(), 0, VK_WHOLE_SIZE};
  const VkDescriptorImageInfo volume{sampler_.get(), plain ? tables_->plain.view.get() : atlas_->view(),
                                     plain ? VK_IMAGE_LAYOUT_SHADER_READ_ONLY_OPTIMAL : VK_IMAGE_LAYOUT_GENERAL};
  const VkDescriptorImageInfo tf{sampler_.get(), tables_->tf.view.get(), VK_IMAGE_LAYOUT_SHADER_READ_ONLY_OPTIMAL};
  const VkDescriptorImageInfo preint{sampler_.get(), tables_->preint.view.get(), VK_IMAGE_LAYOUT_SHADER_READ_ONLY_OPTIMAL};
  const VkDescriptorImageInfo output{VK_NULL_HANDLE, slot.output.view.get(), VK_IMAGE_LAYOUT_GENERAL};
  const VkDescriptorImageInfo depth{VK_NULL_HANDLE, slot.depth.view.get(), VK_IMAGE_LAYOUT_GENERAL};
  const VkDescriptorImageInfo mesh_colour{VK_NULL_HANDLE, meshes_->colourView(slot.index), VK_IMAGE_LAYOUT_GENERAL};
  const VkDescriptorImageInfo mesh_depth{VK_NULL_HANDLE, meshes_->depthView(slot.index), VK_IMAGE_LAYOUT_GENERAL};
  const VkDescriptorImageInfo display{sampler_.get(), tables_->display.view.get(), VK_IMAGE_LAYOUT_SHADER_READ_ONLY_OPTIMAL};
  const auto write = [&](std::uint32_t binding, VkDescriptorType type, const VkDescriptorBufferInfo* b,
                         const VkDescriptorImageInfo* i) {
    return VkWriteDescriptorSet{.sType = VK_STRUCTURE_TYPE_WRITE_DESCRIPTOR_SET, .dstSet = slot.set,
                                .dstBinding = binding, .descriptorCount = 1, .descriptorType = type,
                                .pImageInfo = i, .pBufferInfo = b};
  };
  const VkWriteDescriptorSet writes[kBindingCount] = {
      write(gpu::kBindingFrame, VK_DESCRIPTOR_TYPE_UNIFORM_BUFFER, &uniforms, nullptr),
      write(gpu::kBindingVolume, VK_DESCRIPTOR_TYPE_COMBINED_IMAGE_SAMPLER, nullptr, &volume),
      write(gpu::kBindingTf, VK_DESCRIPTOR_TYPE_COMBINED_IMAGE_SAMPLER, nullptr, &tf),
      write(gpu::kBindingPreint, VK_DESCRIPTOR_TYPE_COMBINED_IMAGE_SAMPLER, nullptr, &preint),
      write(gpu::kBindingGrid, VK_DESCRIPTOR_TYPE_STORAGE_BUFFER, &grid, nullptr),
      write(gpu::kBindingNodes, VK_DESCRIPTOR_TYPE_STORAGE_BUFFER, &nodes, nullptr),
      write(gpu::kBindingOutput, VK_DESCRIPTOR_TYPE_STORAGE_IMAGE, nullptr, &output),
      write(gpu::kBindingCounters, VK_DESCRIPTOR_TYPE_STORAGE_BUFFER, &counter, nullptr),
      write(gpu::kBindingMeshColour, VK_DESCRIPTOR_TYPE_STORAGE_IMAGE, nullptr, &mesh_colour),
      write(gpu::kBindingMeshDepth, VK_DESCRIPTOR_TYPE_STORAGE_IMAGE, nullptr, &mesh_depth),
      write(gpu::kBindingDisplayLut, VK_DESCRIPTOR_TYPE_COMBINED_IMAGE_SAMPLER, nullptr, &display),
      write(gpu::kBindingDepth, VK_DESCRIPTOR_TYPE_STORAGE_IMAGE, nullptr, &depth)};
  vkUpdateDescriptorSets(ctx_.device(), kBindingCount, writes, 0, nullptr);
}

void Renderer::record(FrameSlot& slot, const FrameRequest& request) {
  const VkCommandBuffer cmd = slot.cmd;
  const std::uint32_t q = slot.index * kQueriesPerFrame;
  const VkQueryPool queries = queries_.get();
  VK_CHECK(vkResetCommandBuffer(cmd, 0));
  const VkCommandBufferBeginInfo begin{.sType = VK_STRUCTURE_TYPE_COMMAND_BUFFER_BEGIN_INFO,
                                       .flags = VK_COMMAND_BUFFER_USAGE_ONE_TIME_SUBMIT_BIT};
  VK_CHECK(vkBeginCommandBuffer(cmd, &begin));
  vkCmdResetQueryPool(cmd, queries, q, kQueriesPerFrame);
  vkCmdWriteTimestamp(cmd, VK_PIPELINE_STAGE_TOP_OF_PIPE_BIT, queries, q + 0);
  if (!request.plain) atlas_->recordUploads(cmd, slot.index);
  vkCmdWriteTimestamp(cmd, VK_PIPELINE_STAGE_TRANSFER_BIT, queries, q + 1);
  meshes_->record(cmd, slot.index, request.view);  // context geometry (cleared targets when none)
  // The last frame of this slot read them (readback copies, the present pass).
  for (VkImage image : {slot.output.get(), slot.depth.get()})
    imageBarrier(cmd, image, VK_PIPELINE_STAGE_TRANSFER_BIT | VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, 0,
                 VK_IMAGE_LAYOUT_GENERAL, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, VK_ACCESS_SHADER_WRITE_BIT,
                 VK_IMAGE_LAYOUT_GENERAL);
  const bool preint = request.settings.classification == Classification::PreIntegrated;
  vkCmdBindPipeline(cmd, VK_PIPELINE_BIND_POINT_COMPUTE,
                    pipeline(!request.plain, request.settings.sampling, preint, request.settings.lod_transition,
                             !meshes_->empty()));
  vkCmdBindDescriptorSets(cmd, VK_PIPELINE_BIND_POINT_COMPUTE, pipeline_layout_.get(), 0, 1, &slot.set, 0, nullptr);
  const std::uint32_t local = gpu::kLocalSize;
  vkCmdDispatch(cmd, (options_.width + local - 1) / local, (options_.height + local - 1) / local, 2);
  vkCmdWriteTimestamp(cmd, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, queries, q + 2);
  for (VkImage image : {slot.output.get(), slot.depth.get()})
    imageBarrier(cmd, image, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, VK_ACCESS_SHADER_WRITE_BIT, VK_IMAGE_LAYOUT_GENERAL,
                 VK_PIPELINE_STAGE_TRANSFER_BIT | VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT,
                 VK_ACCESS_TRANSFER_READ_BIT | VK_ACCESS_SHADER_READ_BIT, VK_IMAGE_LAYOUT_GENERAL);
  if (request.readback) {
    const VkBufferImageCopy region{.imageSubresource = {VK_IMAGE_ASPECT_COLOR_BIT, 0, 0, 2},
                                   .imageExtent = {options_.width, options_.height, 1}};
    vkCmdCopyImageToBuffer(cmd, slot.output.get(), VK_IMAGE_LAYOUT_GENERAL, slot.readback.get(), 1, &region);
    const VkBufferImageCopy depth{.bufferOffset = VkDeviceSize(options_.width) * options_.height * 2 * 16,
                                  .imageSubresource = {VK_IMAGE_ASPECT_COLOR_BIT, 0, 0, 2},
                                  .imageExtent = {options_.width, options_.height, 1}};
    vkCmdCopyImageToBuffer(cmd, slot.depth.get(), VK_IMAGE_LAYOUT_GENERAL, slot.readback.get(), 1, &depth);
  }
  if (request.present)
    present_->record(cmd, slot.index, slot.depth.get(), options_.display_lut != nullptr, *request.present);
  const VkMemoryBarrier to_host{.sType = VK_STRUCTURE_TYPE_MEMORY_BARRIER,
                                .srcAccessMask = VK_ACCESS_SHADER_WRITE_BIT | VK_ACCESS_TRANSFER_WRITE_BIT,
                                .dstAccessMask = VK_ACCESS_HOST_READ_BIT};
  vkCmdPipelineBarrier(cmd, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT | VK_PIPELINE_STAGE_TRANSFER_BIT,
                       VK_PIPELINE_STAGE_HOST_BIT, 0, 1, &to_host, 0, nullptr, 0, nullptr);
  vkCmdWriteTimestamp(cmd, VK_PIPELINE_STAGE_BOTTOM_OF_PIPE_BIT, queries, q + 3);
  VK_CHECK(vkEndCommandBuffer(cmd));
}

void Renderer::collect(FrameSlot& slot) {
  if (!slot.in_flight) return;
  VkFence fence = slot.fence.get();
  VK_CHECK(vkWaitForFences(ctx_.device(), 1, &fence, VK_TRUE, UINT64_MAX));
  slot.in_flight = false;
  FrameStats& st = slot.result.stats;
  st = FrameStats{};
  st.frame = slot.frame;
  st.uploads = slot.uploads;
  gpu::GpuCounters counters;
  std::memcpy(&counters, slot.counter.mapped, sizeof(counters));
  st.samples = counters.samples_taken;
  st.lane_passes = counters.lane_passes;
  st.simd_passes = counters.simd_passes;
  st.simd_entry_passes = counters.simd_entry_passes;
  st.subgroup_size = subgroup_size_;
  st.submit_cpu_ms = slot.submit_cpu_ms;
  st.atlas_cpu_ms = slot.atlas_cpu_ms;
  st.boxes_pending = slot.occupied.pending;
  st.boxes_applied = slot.occupied.applied;
  st.box_frames_max = slot.occupied.max_frames;
  st.box_frames_sum = slot.occupied.frames_sum;
  st.boxes_inline = slot.occupied.computed_inline;
  st.boxes_deferred = slot.occupied.deferred;
  if (ctx_.timestampPeriodNs() > 0.0) {
    std::uint64_t ticks[kQueriesPerFrame];
    VK_CHECK(vkGetQueryPoolResults(ctx_.device(), queries_.get(), slot.index * kQueriesPerFrame,
                                   kQueriesPerFrame, sizeof(ticks), ticks, sizeof(std::uint64_t),
                                   VK_QUERY_RESULT_64_BIT | VK_QUERY_RESULT_WAIT_BIT));
    const double ms = ctx_.timestampPeriodNs() * 1e-6;
    st.timestamps = true;
    st.upload_ms = static_cast<double>(ticks[1] - ticks[0]) * ms;
    st.raycast_ms = static_cast<double>(ticks[2] - ticks[1]) * ms;
    st.frame_ms = static_cast<double>(ticks[3] - ticks[0]) * ms;
  }
  slot.result.image.reset();
  if (slot.wants_readback) {
    StereoImage img;
    img.width = options_.width;
    img.height = options_.height;
    const auto* src = static_cast<const float*>(slot.readback.mapped);
    const std::size_t pixels = std::size_t(img.width) * img.height * 2;
    img.rgba.assign(src, src + pixels * 4);
    img.depth.assign(src + pixels * 4, src + pixels * 5);
    img.display_referred = options_.display_lut != nullptr;
    slot.result.image = std::move(img);
  }
}

Expected<std::uint64_t> Renderer::submit(const FrameRequest& request) {
  if (request.plain && !tables_->has_plain)
    return makeError("renderer: a plain-volume frame needs RendererOptions.plain_volume");
  if (request.settings.classification == Classification::PreIntegrated && !tables_->has_preint)
    return makeError("renderer: a pre-integrated frame needs RendererOptions.preintegration");
  const RayCastSettings& s = request.settings;
  if (!(s.base_step > 0.0f && s.h_min > 0.0f && s.h_max >= s.h_min && s.opacity_exponent > 0.0f))
    return makeError("renderer: steps must be positive with h_max >= h_min");
  if (!(s.transition_zone > 0.0f && s.transition_zone <= 1.0f))
    return makeError("renderer: the LOD transition zone must be in (0, 1] bricks");
  if (!(s.depth_opacity > 0.0f))
    return makeError("renderer: the depth opacity threshold must be positive (above 1: no volume depth)");
  if (request.present) {
    const PresentTargets& t = *request.present;
    if (!isPresentFormat(t.colour_format))
      return makeError("renderer: present targets of format " + std::to_string(t.colour_format) +
                       ": expected R8G8B8A8 or B8G8R8A8, sRGB or UNORM");
    if (t.colour[0] == VK_NULL_HANDLE || t.colour[1] == VK_NULL_HANDLE || t.width == 0 || t.height == 0)
      return makeError("renderer: present targets without both eyes' colour images");
    if (!present_) {
      std::vector<VkImageView> views;
      for (auto& slot : slots_) views.push_back(slot->output.view.get());
      present_ = std::make_unique<PresentPass>(ctx_, options_.width, options_.height, views);
    }
  }
  const std::uint64_t frame = next_frame_;
  FrameSlot& slot = *slots_[frame % kFramesInFlight];
  collect(slot);  // the frame that used this slot two frames ago
  const double cpu_start = threadCpuMs();
  atlas_->beginFrame(slot.index);
  slot.uploads = 0;
  slot.occupied = {};
  slot.atlas_cpu_ms = 0.0;
  if (!request.plain) {
    auto uploads = atlas_->prepare(request.cut, slot.index);
    if (!uploads) return uploads.error();
    slot.uploads = *uploads;
    slot.occupied = atlas_->summaryStats();
    slot.atlas_cpu_ms = threadCpuMs() - cpu_start;
    writePageTable(slot, request.cut);
  }
  writeUniforms(slot, request);
  const gpu::GpuCounters zero{};
  std::memcpy(slot.counter.mapped, &zero, sizeof(zero));
  writeDescriptors(slot, request.plain);
  record(slot, request);
  slot.submit_cpu_ms = threadCpuMs() - cpu_start;
  VkFence fence = slot.fence.get();
  VK_CHECK(vkResetFences(ctx_.device(), 1, &fence));
  const VkSubmitInfo submit_info{.sType = VK_STRUCTURE_TYPE_SUBMIT_INFO,
                                 .commandBufferCount = 1,
                                 .pCommandBuffers = &slot.cmd};
  VK_CHECK(vkQueueSubmit(ctx_.queue(), 1, &submit_info, fence));
  slot.frame = frame;
  slot.in_flight = true;
  slot.wants_readback = request.readback;
  ++next_frame_;
  return frame;
}

FrameResult Renderer::wait(std::uint64_t frame) {
  VR_CHECK(frame < next_frame_ && frame + kFramesInFlight >= next_frame_,
           "Renderer::wait: frame is not one of the last two submitted");
  FrameSlot& slot = *slots_[frame % kFramesInFlight];
  collect(slot);
  return slot.result;
}

Status Renderer::setContextMeshes(std::span<const ContextMeshInstance> meshes) {
  for (auto& slot : slots_) collect(*slot);  // no frame may still read the old buffers
  try {
    meshes_->setMeshes(meshes);
  } catch (const VulkanError& e) {
    return makeError(std::string("renderer: context meshes: ") + e.what());
  }
  return Ok{};
}

Expected<FrameResult> Renderer::render(const FrameRequest& request) {
  auto frame = submit(request);
  if (!frame) return frame.error();
  return wait(*frame);
}

}  // namespace volroam
