// The one frame loop every mode runs (FRAME.md): PoseSource -> point of interest -> one
// split-and-collapse step of the shared cut under N and the governor's upload allowance -> one
// stereo frame on the GPU -> FrameSink (PNG files, XR swapchains, a window) + a stats row.
// `replay` and `run` differ only in the pose source and the sink they pass in.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "renderer/context.h"
#include "renderer/cut_session.h"
#include "renderer/gltf_loader.h"
#include "renderer/ray_caster.h"
#include "renderer/scene.h"
#include "app/stream_flags.h"
#include "xr/head_path.h"
#include "xr/pose_source.h"

namespace volroam::app {

// One frame's stats (a row of stats.csv).
struct FrameRow {
  std::uint32_t frame = 0;
  double time = 0, gpu_upload_ms = 0, gpu_raycast_ms = 0, gpu_frame_ms = 0, cpu_cut_ms = 0;
  std::uint32_t uploads = 0, allowance = 0, cut_size = 0, entered = 0, left = 0;
  double cut_error = 0;
  double de_mean = -1, de_p95 = -1, de_max = -1;  // -1: no reference this frame
  double budget_ms = 0;     // this frame's budget: the runtime's display period, else the scene's
  bool pose_valid = true;   // false: tracking lost, the last valid pose was used
  double pi_cpu_ms = 0;     // CPU time to find this frame's point of interest
  bool pi_hit = false;      // true: the PI is the first opaque hit along the gaze (render.pi "hit")
  std::uint32_t misses = 0, bricks_read = 0;  // streaming: splits refused (child not in RAM), loader reads
  double stall_ms = 0;                        // streaming: the frame blocked on the cache (0 unless lockstep)
  std::uint32_t read_budget = 0;              // streaming: the loader's read budget as of this frame (not in stats.csv)
  double render_cpu_ms = 0;        // the render thread's CPU time in Renderer::submit (FrameStats::submit_cpu_ms)
  std::uint32_t boxes_pending = 0;  // cut bricks drawn with the whole brick's box, theirs still on the atlas's worker
  std::uint32_t boxes_applied = 0;  // occupied boxes that arrived from the worker at this frame's page table
};

// Where each rendered frame goes. needsImage(): the loop reads the frame back for present().
// acquireTargets(): images the renderer copies the frame into on the GPU (an XR swapchain's),
// asked for before the frame is rendered; none by default.
class FrameSink {
 public:
  virtual ~FrameSink() = default;
  virtual bool needsImage() const = 0;
  virtual Expected<std::optional<PresentTargets>> acquireTargets(std::uint32_t /*frame*/) {
    return std::optional<PresentTargets>{};
  }
  // An error stops the loop and is reported; a sink that wants to end the loop cleanly (the
  // window was closed) returns Ok and answers true from finished().
  virtual Status present(std::uint32_t frame, const xr::FrameViews& views, const FrameResult& result) = 0;
  virtual bool finished() const { return false; }
};

// Everything a scene needs on the GPU, opened once: store, Vulkan context, renderer with the
// scene's context geometry.
struct SceneSetup {
  Scene scene;
  std::unique_ptr<BrickStore> store;
  std::unique_ptr<Context> ctx;
  std::unique_ptr<BrickCache> cache;    // streaming (--stream): the atlas uploads from it; null: off
  // With a cache: the tree it copied, moved into the first runFrameLoop's CutSession (then empty),
  // so the GPU cut's tree and the cache's share one topology (CutTree) and D is computed once; a
  // later runFrameLoop builds its session's tree from the TF again (the same D).
  std::optional<CutTree> cut_tree;
  std::unique_ptr<Renderer> renderer;
  std::vector<ContextModel> context_models;  // kept alive for the renderer's instances
  RayCastSettings settings;
  std::uint32_t width = 0, height = 0;  // pixels per eye
  // Colour: scene.tf holds the TF converted to scene-linear by OCIO; the renderer applies `display`.
  std::string ocio_config;
  DisplayLut display;
  // render.pi "hit": the coarse copy of the volume the PI's ray march reads, and its build time.
  std::optional<OpaqueHitFinder> pi_finder;
  double pi_build_ms = 0.0;
};

struct SceneSetupOptions {
  std::string scene;
  std::string size;  // "WxH", empty: the scene's render.size
  bool validation = false;
  bool plain_volume = false;   // the reference renderer's texture (replay --reference-every)
  bool print_device = true;
  VulkanCreationHooks vulkan;  // OpenXR: the runtime creates the instance and the device
  // Over the scene's settings (command-line flags; each checked and named in its errors).
  std::string display, view;                     // --display, --view
  std::optional<std::int64_t> bricks, uploads;   // --budget, --uploads
  std::optional<double> frame_ms;                // --frame-ms
  std::optional<PiMode> pi;                      // --pi
  StreamFlags stream;  // --stream; mode "off": bricks are read from the store when uploaded
};

// Scene warnings go to stderr; errors name the file (or the flag) and the problem: a budget that
// cannot work (renderer/scene.h checkBudgets, and checkBudgetsFit against this device), a bad
// OpenColorIO config or an unknown display or view.
Expected<std::unique_ptr<SceneSetup>> openScene(const SceneSetupOptions& options);

struct FrameLoopOptions {
  std::uint32_t max_frames = 0;         // 0: until the source ends (or the sink finishes)
  std::uint32_t reference_every = 0;    // also render the reference every K frames (dE columns)
  std::optional<std::uint32_t> fixed_uploads;  // constant allowance instead of the governor
  xr::HeadPathWriter* record = nullptr; // every frame's head and eyes appended as it goes
  std::size_t progress_total = 0;       // > 0: a progress line on a terminal
  std::string progress_label = "frames";
  // Called after each frame's cut step (tests compare cut sequences).
  std::function<void(std::uint32_t frame, const CutSession&)> on_cut;
};

struct FrameLoopResult {
  std::vector<FrameRow> rows;
  std::vector<xr::Pose> poses;  // head pose per frame (world)
};

// Runs until the source ends, max_frames frames were drawn or the sink finishes. An error from
// the source, the renderer, the sink or the recorder stops the loop.
Expected<FrameLoopResult> runFrameLoop(SceneSetup& setup, xr::PoseSource& source, FrameSink& sink,
                                       const FrameLoopOptions& options);

// stats.csv: one row per frame (the columns of FrameRow, docs/BENCHMARKS.md).
Status writeStatsCsv(const std::filesystem::path& file, const std::vector<FrameRow>& rows);

// A head pose in the scene's world in volume space (the volume's box centred at the origin with
// its longest side 1: the renderer's and the cut's world), by volume_from_world.
Pose toVolumeSpace(const xr::Pose& head, const glm::dmat4& volume_from_world);

// A frame's two eye views as the cut and the renderer take them, the scene's world taken as volume
// space (the benchmarks' replays; the frame loop applies the scene's world_from_volume).
StereoView toStereoView(const xr::FrameViews& v);

// The view of a `width` x `height` image: 90 degrees vertically, the horizontal from the aspect.
xr::Fov fovFor(std::uint32_t width, std::uint32_t height);

}  // namespace volroam::app
