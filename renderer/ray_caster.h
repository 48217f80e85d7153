// The stereo ray caster: one compute dispatch draws both eyes (a two-layer image, z = eye) over
// the cut's bricks in the atlas, or over one plain 3D texture of the finest level (the baseline
// and the reference renderer). Frames are pipelined two deep: submit() waits only for the fence
// of the frame slot it reuses, and wait() collects a frame's GPU timestamps and image.
// Expected failures (budgets, reads, missing tables) come back as errors; a failing Vulkan call
// (device lost, out of memory) throws VulkanError from VK_CHECK, which commands print as one line.
// LOD borders (RayCastSettings::lod_transition, ALGORITHMS.md section 7): a finer brick next to a
// coarser one (face, edge or corner) blends towards it, either only within half a coarse sample
// (as far as the coarse brick's apron reaches) or across a transition zone of up to one brick
// towards the next coarser level rebuilt from the finer brick's own samples (gpu_shared.h,
// kTransitionZone), which needs no second level resident. The page table flags, per node, which
// of its 26 neighbour regions a coarser node holds, so bricks without one pay nothing.
// Context geometry (setContextMeshes, mesh_pass.h) is drawn per eye before the dispatch; rays stop
// at its depth and the volume composites front to back over its colour.
// Depth: every frame also has a window depth per eye (what an XR depth layer carries): where the
// ray's accumulated opacity first reaches RayCastSettings::depth_opacity, else the opaque context
// geometry's depth, the nearer of the two; 1 (the far plane) where neither.
// FrameRequest::present puts the frame into someone else's images (OpenXR swapchains) on the GPU,
// in the frame's own command buffer (present_pass.h).
// Colour: everything is composited in scene-linear Rec.709. With RendererOptions::display_lut the
// final write applies the OCIO display transform (a 3D LUT, colour_management.h) on the GPU, so the
// returned image is display-referred; without it the image stays scene-linear.
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <tuple>
#include <vector>

#include <glm/vec2.hpp>
#include <glm/vec3.hpp>
#include <glm/vec4.hpp>

#include "renderer/brick_atlas.h"
#include "renderer/colour_management.h"
#include "renderer/context.h"
#include "renderer/gpu_resources.h"
#include "renderer/mesh_pass.h"
#include "renderer/present_pass.h"
#include "renderer/stereo_view.h"
#include "volume/brick_store.h"
#include "volume/transfer_function.h"

namespace volroam {

enum class SamplingMode : std::uint32_t { Constant = 0, Lod = 1, Opacity = 2, LodOpacity = 3 };
enum class Classification { PostClassified, PreIntegrated };
// How a finer brick meets a coarser neighbour (values are gpu_shared.h's kTransition*).
enum class LodTransition : std::uint32_t { None = 0, Narrow = 1, Zone = 2 };
const char* samplingModeName(SamplingMode mode);
const char* lodTransitionName(LodTransition transition);
Expected<LodTransition> parseLodTransition(std::string_view name);

struct RayCastSettings {
  SamplingMode sampling = SamplingMode::Constant;
  Classification classification = Classification::PostClassified;
  float base_step = 0.5f;  // finest voxels (constant and LOD modes)
  float h_min = 0.5f;      // opacity mode: h = h_min + (h_max - h_min) * alpha^p
  float h_max = 2.0f;
  float opacity_exponent = 1.0f;
  // Early ray termination once accumulated opacity reaches it; above 1 it never triggers.
  float ert_threshold = 0.99f;
  // LOD borders: none, the narrow blend within half a coarse sample, or the transition zone of
  // `transition_zone` bricks (in (0, 1]) of the finer level (gpu_shared.h, kTransition*).
  LodTransition lod_transition = LodTransition::None;
  float transition_zone = 1.0f;
  // The frame's depth is taken where the accumulated opacity first reaches this (above 1: the
  // volume writes no depth). 0.5: for an opaque ray, the median of where its colour comes from, so a
  // compositor that reprojects with depth moves each pixel with most of what it shows; a ray that
  // stays more transparent shows mostly what is behind it and keeps that depth. It is also the
  // opacity the point of interest's first hit uses (OpaqueHitFinder). With an early termination
  // threshold below it, rays stop before they reach it (no volume depth).
  float depth_opacity = 0.5f;
  // Empty-space skip: a ray crosses a cube of empty page-table cells (no cut node covers them:
  // transparent under the TF) in one entry pass (empty_space.h); off, one cell per pass.
  // The same image either way (tests/test_render.cpp, EmptySpace*); off is for measuring it.
  bool empty_space_skip = true;
  // Occupied-box clip: constant and LOD-adaptive post-classified sampling without an LOD
  // transition takes no samples of a brick outside its occupied box (the cells where the TF
  // texture can give opacity: occupiedBox), so a ray that misses it goes on to the next box in
  // the same entry pass. The samples it keeps are where they were: the same image (tests/
  // test_render.cpp, OccupiedBox*); off is for measuring it. The boxes come from the atlas's
  // worker thread, so a brick's first frames may clip with the whole brick (wholeBrickBox).
  bool occupied_box_clip = true;
};
inline constexpr float kNoEarlyTermination = 2.0f;

// The occupied box of a brick of b^3 samples (apron included) under a TF texture whose first i
// texels hold tf_opaque_prefix[i] of non-zero opacity, over the normalised internal domain
// tf_domain: of its (b - 1)^3 cells between sample centres, those whose values (between their
// 8 samples' smallest and largest) can make a linear TF fetch return opacity, as the cell index
// range [lo, hi) per axis, 8 bits each, lo in bits 0..23 and hi in bits 32..55 (gpu_shared.h,
// GpuNode::transition.zw); gpu::kOccupiedNone when no cell is.
std::uint64_t occupiedBox(const Scalar* samples, std::uint32_t b, std::span<const std::uint32_t> tf_opaque_prefix,
                          glm::vec2 tf_domain);
// The box of all (b - 1)^3 cells, with which the clip keeps every step: what a brick is drawn with
// until its occupied box arrives. The renderer's atlas computes the boxes on its worker thread
// (BrickAtlas::setBrickSummary, AtlasOptions::summary_worker), so the frame that uploads a brick
// pays nothing for its box; a later frame's page table gets it (FrameStats::boxes_*).
std::uint64_t wholeBrickBox(std::uint32_t b);

// The reference renderer's settings: finest level everywhere (a plain texture), a small constant
// step, post-classification, no early ray termination.
RayCastSettings referenceSettings(float step = 0.125f);

struct RendererOptions {
  std::uint32_t width = 256;  // pixels per eye
  std::uint32_t height = 256;
  AtlasOptions atlas;
  bool plain_volume = false;    // also build the plain finest-level texture (reference, baseline)
  bool preintegration = false;  // build the 3D pre-integration table (volume/preintegration.h)
  int preint_n = 256;
  float preint_h0 = 0.125f;     // first slice; slices double up to h0 * 2^(k-1)
  int preint_slices = 9;
  std::uint32_t tf_texels = 4096;
  // Finest-level grids of more cells than this update their empty-space boxes on a worker thread
  // (EmptyBoxWorker; the render thread checks the worker's newest boxes against each frame's
  // grid), smaller ones on the render thread. 0: always on the worker (tests drive that path on
  // small grids).
  std::size_t empty_box_worker_cells = 48 * 48 * 48;
  // The display transform applied at the final colour write (uploaded at create(), so the LUT
  // need not outlive the call); null: the image stays scene-linear.
  const DisplayLut* display_lut = nullptr;
};

struct FrameRequest {
  std::span<const std::uint32_t> cut;  // ignored for plain frames
  StereoView view;
  RayCastSettings settings;
  bool plain = false;     // the plain finest-level texture instead of the cut's bricks
  bool readback = false;  // copy the image (and the depth) back for wait()
  // Also copy the frame into these images on the GPU (valid until submit() returns).
  const PresentTargets* present = nullptr;
};

struct StereoImage {
  std::uint32_t width = 0, height = 0;  // per eye
  // [eye][row][column][4]: colour over black (premultiplied) and coverage alpha. The colour is
  // scene-linear Rec.709, or, when display_referred, the display transform's output (display-
  // encoded, e.g. sRGB-encoded for the sRGB display), which PNGs store as is.
  std::vector<float> rgba;
  // [eye][row][column]: the frame's window depth (0 near, 1 far / nothing), see the file comment.
  std::vector<float> depth;
  bool display_referred = false;
  glm::vec4 at(int eye, std::uint32_t x, std::uint32_t y) const {
    const float* p = &rgba[((std::size_t(eye) * height + y) * width + x) * 4];
    return {p[0], p[1], p[2], p[3]};
  }
  float depthAt(int eye, std::uint32_t x, std::uint32_t y) const {
    return depth[(std::size_t(eye) * height + y) * width + x];
  }
};

struct FrameStats {
  std::uint64_t frame = 0;
  std::uint32_t uploads = 0;
  std::uint64_t samples = 0;   // volume samples taken by the ray caster
  // The march loops' passes (a sample, a brick entry or an empty grid cell skipped): lane_passes
  // those each ray did work in, summed over rays; simd_passes those each subgroup ran (its lanes
  // run in lock-step, and all wait while any enters a brick), summed over subgroups, so
  // simd_passes * subgroup_size lane-passes are paid for lane_passes of work.
  std::uint64_t lane_passes = 0, simd_passes = 0;
  // The brick entry passes among simd_passes (each subgroup's largest count of its rays').
  std::uint64_t simd_entry_passes = 0;
  std::uint32_t subgroup_size = 0;
  bool timestamps = false;     // false when the queue has no timestamps
  // GPU time; raycast_ms includes the context geometry pass.
  double upload_ms = 0.0, raycast_ms = 0.0, frame_ms = 0.0;
  // CPU time of the thread that called submit() (its own clock, so other threads' work is not in
  // it): submit_cpu_ms from after the wait for the frame slot up to the queue submission (atlas,
  // page table with its empty-space boxes, uniforms, command recording); atlas_cpu_ms the atlas's
  // part (brick reads and staging, and the occupied boxes when computed at staging).
  double submit_cpu_ms = 0.0, atlas_cpu_ms = 0.0;
  // The occupied boxes at this frame's page table (SummaryStats): cut bricks drawn with the whole
  // brick's box as theirs is still being computed, boxes that arrived from the atlas's worker, the
  // most frames one of those took and their sum (frames drawn without it), boxes computed at
  // staging (AtlasOptions::summary_worker off), and of the pending ones those still waiting for
  // room in the worker's queue (kSummaryQueueFrames).
  std::uint32_t boxes_pending = 0, boxes_applied = 0, box_frames_max = 0, box_frames_sum = 0, boxes_inline = 0,
                boxes_deferred = 0;
};

struct FrameResult {
  FrameStats stats;
  std::optional<StereoImage> image;
};

class Renderer {
 public:
  static Expected<std::unique_ptr<Renderer>> create(const Context& ctx, const BrickStore& store,
                                                    const TransferFunction& tf,
                                                    const RendererOptions& options);
  ~Renderer();
  Renderer(const Renderer&) = delete;
  Renderer& operator=(const Renderer&) = delete;

  // Records and submits one frame; an error when the cut breaks the atlas budgets, a brick read
  // fails, or the request needs a table or texture the options did not build.
  Expected<std::uint64_t> submit(const FrameRequest& request);
  // Waits for frame `frame` (one of the last two submitted) and returns its stats and image.
  FrameResult wait(std::uint64_t frame);
  // submit + wait.
  Expected<FrameResult> render(const FrameRequest& request);

  // Context geometry drawn before the ray cast of every later frame, each mesh placed by its
  // renderer-world transform; rays stop at it and the volume composites over it. Waits for the
  // frames in flight. An empty span removes the geometry (output as without it).
  Status setContextMeshes(std::span<const ContextMeshInstance> meshes);


  const BrickAtlas& atlas() const { return *atlas_; }
  const RendererOptions& options() const { return options_; }

 private:
  struct FrameSlot;
  struct Tables;
  Renderer(const Context& ctx, const BrickStore& store, const RendererOptions& options);
  void createTables(const TransferFunction& tf);
  void createPipelineLayout();
  void createFrameSlots();
  // One per variant (specialization constants, gpu_shared.h); `meshes`: context geometry is set.
  VkPipeline pipeline(bool bricked, SamplingMode sampling, bool preint, LodTransition transition, bool meshes);
  void collect(FrameSlot& slot);
  void writeUniforms(FrameSlot& slot, const FrameRequest& request) const;
  void writePageTable(FrameSlot& slot, std::span<const std::uint32_t> cut) const;
  void writeDescriptors(FrameSlot& slot, bool plain) const;
  void record(FrameSlot& slot, const FrameRequest& request);

  const Context& ctx_;
  const BrickStore& store_;
  RendererOptions options_;
  std::unique_ptr<BrickAtlas> atlas_;
  std::unique_ptr<Tables> tables_;
  std::unique_ptr<MeshPass> meshes_;
  std::unique_ptr<PresentPass> present_;  // made at the first frame with present targets
  SamplerOwner sampler_;
  DescriptorSetLayoutOwner set_layout_;
  PipelineLayoutOwner pipeline_layout_;
  DescriptorPoolOwner descriptor_pool_;
  ShaderModuleOwner shader_;
  QueryPoolOwner queries_;
  std::map<std::tuple<bool, SamplingMode, bool, LodTransition, bool>, PipelineOwner> pipelines_;
  std::vector<std::unique_ptr<FrameSlot>> slots_;
  std::uint64_t next_frame_ = 0;
  std::uint32_t subgroup_size_ = 0;
};

}  // namespace volroam
