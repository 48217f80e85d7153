// `volroam render`: one stereo frame of a brick store (or of a volume, preprocessed into a cached
// store first, or of a scene file, opened as `replay` opens it: volume, placement, TF, budgets,
// render settings and context geometry) with the cut converged for the pose by split-and-collapse
// under N and M, eyes side by side in a PNG; with --compare-reference, the CIELUV dE against the
// reference renderer.
#include <cctype>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <string>

#include "app/colour_setup.h"
#include "app/command.h"
#include "app/frame_loop.h"
#include "app/volume_input.h"
#include "renderer/cut_session.h"
#include "renderer/image_metric.h"
#include "renderer/ray_caster.h"
#include "renderer/scene.h"
#include "renderer/vk_check.h"
#include "volume/brick_builder.h"

namespace volroam::app {
namespace {

struct RenderOptions {
  std::string input, tf, pose = "0,0,1.2,0,0,0,1", size = "256x256", out;
  std::string sampling = "constant", classification = "post", cache = "out", heatmap, display, view;
  std::uint32_t budget = 256, uploads = 64, max_frames = 200;
  std::string transition = lodTransitionName(RayCastSettings{}.lod_transition);
  float step = 0.5f, h_max = 2.0f, ert = 0.99f, zone = RayCastSettings{}.transition_zone;
  bool compare = false, validation = false;
  RawFlags raw;
  std::vector<std::string> given;  // the flags given on the command line ("--budget", ...)
  bool isGiven(const std::string& flag) const { return std::find(given.begin(), given.end(), flag) != given.end(); }
};

bool isSceneFile(const std::string& input) {
  std::string ext = std::filesystem::path(input).extension().string();
  for (char& c : ext) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return ext == ".json";
}

Expected<SamplingMode> parseSampling(const std::string& s) {
  if (s == "constant") return SamplingMode::Constant;
  if (s == "lod") return SamplingMode::Lod;
  if (s == "opacity") return SamplingMode::Opacity;
  if (s == "lod-opacity") return SamplingMode::LodOpacity;
  return makeError("--sampling: '" + s + "' is not constant, lod, opacity or lod-opacity");
}

// A brick store as given, or the input preprocessed once into the cache folder.
Expected<std::unique_ptr<BrickStore>> openOrBuildStore(const RenderOptions& o) {
  if (isBrickStore(o.input)) return BrickStore::open(o.input);
  std::string leaf = std::filesystem::path(o.input).filename().string();
  for (char& c : leaf)
    if (c == ':' || c == '/') c = '-';
  const std::filesystem::path path = std::filesystem::path(o.cache) / ("render-" + leaf + ".vrs");
  return openCachedStore(o.input, o.raw, path);
}

// Store, context and renderer from the flags (a store or volume input), in the shape a scene
// gives them, so the rest of the command does not care which it was.
Expected<std::unique_ptr<SceneSetup>> openFromFlags(const RenderOptions& o) {
  auto s = std::make_unique<SceneSetup>();
  if (o.tf.empty()) return makeError("--tf is required unless the input is a scene file");
  VR_TRY(auto size, parsePixelSize(o.size));
  std::tie(s->width, s->height) = size;
  VR_TRY(const SamplingMode sampling, parseSampling(o.sampling));
  auto transition = parseLodTransition(o.transition);
  if (!transition) return makeError("--lod-transition: " + transition.error().message);
  if (o.classification != "post" && o.classification != "preint")
    return makeError("--classification: '" + o.classification + "' is not post or preint");
  s->scene.budgets = {.bricks = o.budget, .uploads = o.uploads};
  const BudgetOrigins origins{.bricks = "--budget", .uploads = "--uploads", .frame_ms = ""};  // no frame budget here
  std::vector<std::string> warnings;
  VR_TRY_STATUS(checkBudgets(s->scene.budgets, origins, warnings));
  VR_TRY(const TransferFunction declared_tf, TransferFunction::load(o.tf));
  VR_TRY(ColourSetup colour, setUpColour(declared_tf, {.display = o.display, .view = o.view}));
  s->scene.tf = std::move(colour.tf);
  s->ocio_config = colour.config;
  s->display = std::move(colour.lut);
  VR_TRY(s->store, openOrBuildStore(o));
  VR_TRY(s->ctx, Context::create({.validation = o.validation}));
  {
    const OctreeLayout& layout = s->store->layout();
    const AtlasDeviceLimit device = atlasDeviceLimit(*s->ctx, layout.brickSize());
    const AtlasLimits limits{device.max_slots, device.limit, layout.brickSize(),
                             layout.levelBegin(layout.finest() + 1) - layout.levelBegin(layout.finest())};
    VR_TRY_STATUS(checkBudgetsFit(s->scene.budgets, origins, limits, warnings));
  }
  for (const std::string& w : warnings) std::fprintf(stderr, "volroam: warning: %s\n", w.c_str());
  const bool preint = o.classification == "preint";
  VR_TRY(s->renderer, Renderer::create(*s->ctx, *s->store, s->scene.tf,
                                       {.width = s->width, .height = s->height,
                                        .atlas = {.max_bricks = o.budget, .max_uploads = o.uploads},
                                        .plain_volume = o.compare, .preintegration = preint,
                                        .display_lut = &s->display}));
  s->settings = {.sampling = sampling,
                 .classification = preint ? Classification::PreIntegrated : Classification::PostClassified,
                 .base_step = o.step, .h_min = o.step, .h_max = std::max(o.h_max, o.step),
                 .ert_threshold = o.ert, .lod_transition = *transition, .transition_zone = o.zone};
  return s;
}

// A scene opened as replay opens it (frame_loop.h, with --budget, --uploads, --display and --view
// over the scene's values as replay takes them), the step controls overridden by the flags given;
// what else the scene decides (TF, classification, store) is refused.
Expected<std::unique_ptr<SceneSetup>> openFromScene(const RenderOptions& o) {
  for (const char* flag : {"--tf", "--classification", "--cache"})
    if (o.isGiven(flag))
      return makeError(std::string(flag) + ": the scene " + o.input + " sets this; edit the scene instead");
  SceneSetupOptions options{.scene = o.input, .size = o.isGiven("--size") ? o.size : "", .validation = o.validation,
                            .plain_volume = o.compare, .display = o.display, .view = o.view};
  if (o.isGiven("--budget")) options.bricks = o.budget;
  if (o.isGiven("--uploads")) options.uploads = o.uploads;
  VR_TRY(auto s, openScene(options));
  if (o.isGiven("--sampling")) {
    VR_TRY(s->settings.sampling, parseSampling(o.sampling));
  }
  if (o.isGiven("--step")) s->settings.base_step = s->settings.h_min = o.step;
  if (o.isGiven("--h-max")) s->settings.h_max = o.h_max;
  s->settings.h_max = std::max(s->settings.h_max, s->settings.base_step);
  if (o.isGiven("--ert")) s->settings.ert_threshold = o.ert;
  if (o.isGiven("--lod-transition")) {
    auto transition = parseLodTransition(o.transition);
    if (!transition) return makeError("--lod-transition: " + transition.error().message);
    s->settings.lod_transition = *transition;
  }
  if (o.isGiven("--transition-zone")) s->settings.transition_zone = o.zone;
  return s;
}

int runRender(const RenderOptions& o) {
  auto pose = parsePose(o.pose);
  if (!pose) return fail(pose.error().message);
  const bool from_scene = isSceneFile(o.input);
  auto opened = from_scene ? openFromScene(o) : openFromFlags(o);
  if (!opened) return fail(opened.error().message);
  SceneSetup& s = **opened;
  const auto width = s.width, height = s.height;
  const TransferFunction& tf = s.scene.tf;
  const SceneBudgets& budgets = s.scene.budgets;
  const RayCastSettings& settings = s.settings;
  const bool preint = settings.classification == Classification::PreIntegrated;
  // The pose is in the scene's world (the store's own frame without a scene); the cut and the
  // renderer work in volume space.
  const glm::dmat4 world_from_volume = s.scene.volume.world_from_volume;
  StereoView view = stereoView(*pose, double(width) / height);
  for (EyeView& eye : view.eye) eye.eye_from_world = eye.eye_from_world * world_from_volume;
  const Pose volume_pose = toVolumeSpace({pose->position, pose->orientation}, glm::inverse(world_from_volume));

  // Converge the cut: one split-and-collapse frame and one rendered frame at a time (at most M
  // uploads each), pipelined two deep, until a frame changes nothing.
  CutSession session(*s.store, tf, {.max_bricks = budgets.bricks, .max_uploads = budgets.uploads});
  std::uint32_t frames = 0;
  for (; frames < o.max_frames; ++frames) {
    const CutDelta delta = session.step(volume_pose);
    if (frames > 0 && delta.entered.empty() && delta.left.empty()) break;
    auto f = s.renderer->submit({.cut = session.cut(), .view = view, .settings = settings});
    if (!f) return fail(f.error().message);
  }
  auto final_frame = s.renderer->render({.cut = session.cut(), .view = view, .settings = settings, .readback = true});
  if (!final_frame) return fail(final_frame.error().message);
  const FrameStats& st = final_frame->stats;
  const Status written = writeStereoPng(*final_frame->image, o.out);
  if (!written) return fail(written.error().message);
  std::printf("device: %s\n", s.ctx->deviceDescription().c_str());
  std::printf("cut: %zu bricks (N = %u, M = %u) after %u frames, cut error %.6g\n", session.cut().size(),
              budgets.bricks, budgets.uploads, frames, session.updater().lastStats().output_error);
  std::printf("frame: %ux%u per eye, %s, %s, ERT %.3g; GPU upload %.3f ms, ray cast %.3f ms, frame %.3f ms; %llu samples, "
              "%.0f%% of the SIMD lanes busy\n",
              width, height, samplingModeName(settings.sampling), preint ? "pre-integrated" : "post-classified",
              static_cast<double>(settings.ert_threshold), st.upload_ms, st.raycast_ms, st.frame_ms,
              static_cast<unsigned long long>(st.samples),
              st.simd_passes ? 100.0 * double(st.lane_passes) / (double(st.simd_passes) * st.subgroup_size) : 0.0);
  std::printf("colour: OpenColorIO %s, display %s / %s\n", s.ocio_config.c_str(), s.display.display.c_str(),
              s.display.view.c_str());
  if (from_scene) {
    std::size_t primitives = 0;
    for (const ContextModel& m : s.context_models) primitives += m.primitives.size();
    std::printf("scene %s: %zu context glTF file(s), %zu primitive(s) drawn\n", o.input.c_str(), s.context_models.size(),
                primitives);
  }
  std::printf("wrote %s\n", o.out.c_str());
  if (o.compare) {
    auto ref = s.renderer->render({.cut = {}, .view = view, .settings = referenceSettings(), .plain = true, .readback = true});
    if (!ref) return fail(ref.error().message);
    const ImageDifference d = compareImages(*final_frame->image, *ref->image);
    std::printf("dE vs reference (finest level, step %.3g, no ERT): mean %.4f  p95 %.4f  max %.4f\n",
                static_cast<double>(referenceSettings().base_step), d.mean, d.p95, d.max);
    const BorderDifference b =
        compareAtBorder(*final_frame->image, *ref->image, lodBorderMask(*s.store, session.cut(), view, width, height));
    if (b.pixels > 0)
      std::printf("near the LOD borders (%zu pixels, LOD transition %s): dE mean %.4f  p95 %.4f  seam %.4f dE/pixel\n",
                  b.pixels, lodTransitionName(settings.lod_transition), b.de_mean, b.de_p95, b.seam);
    else
      std::printf("near the LOD borders: none in view\n");
    if (!o.heatmap.empty()) {
      const Status h = writeHeatMapPng(d, width, height, 20.0, o.heatmap);
      if (!h) return fail(h.error().message);
      std::printf("wrote %s (dE heat map, white at dE 20)\n", o.heatmap.c_str());
    }
  }
  if (s.ctx->validationErrors() > 0)
    return fail(std::to_string(s.ctx->validationErrors()) + " Vulkan validation errors (see above)");
  return 0;
}

const CommandRegistrar reg("render", [](CLI::App& root, int& exit_code) {
  auto o = std::make_shared<RenderOptions>();
  CLI::App* cmd = root.add_subcommand("render", "Render one stereo frame (eyes side by side) with the cut converged for a pose");
  cmd->add_option("input", o->input, "Brick store, a volume to preprocess first (file or generator, e.g. head:128), or a scene .json (docs/SCENES.md: its volume, placement, TF, budgets, render settings and context geometry, as replay uses them)")->required();
  cmd->add_option("--tf", o->tf, "Transfer function JSON (required unless INPUT is a scene)");
  cmd->add_option("--pose", o->pose, "Head pose x,y,z,qx,qy,qz,qw (metres; looks down -z; store centred, longest side 1 m; with a scene, in the scene's world)")->capture_default_str();
  cmd->add_option("--size", o->size, "Pixels per eye, WxH")->capture_default_str();
  cmd->add_option("--budget", o->budget, "N: bricks the GPU holds")->capture_default_str();
  cmd->add_option("--uploads", o->uploads, "M: bricks uploaded per frame")->capture_default_str();
  cmd->add_option("--out", o->out, "PNG to write (temporary name, then renamed)")->required();
  cmd->add_option("--sampling", o->sampling, "constant | lod | opacity | lod-opacity")->capture_default_str();
  cmd->add_option("--classification", o->classification, "post | preint")->capture_default_str();
  cmd->add_option("--step", o->step, "Base step (and h_min) in finest voxels")->capture_default_str()->check(CLI::Range(0.01f, 64.0f));
  cmd->add_option("--h-max", o->h_max, "Opacity-adaptive h_max in finest voxels")->capture_default_str()->check(CLI::Range(0.01f, 64.0f));
  cmd->add_option("--ert", o->ert, "Early ray termination threshold (above 1: off)")->capture_default_str()->check(CLI::Range(0.0f, 2.0f));
  cmd->add_option("--max-frames", o->max_frames, "Frames allowed for the cut to converge")->capture_default_str();
  cmd->add_option("--lod-transition", o->transition,
                  "Finer bricks next to coarser ones: none | narrow (blend within half a coarse sample) | "
                  "zone (blend towards the coarser level across --transition-zone bricks; "
                  "C0 at a one-level border)")->capture_default_str();
  cmd->add_option("--transition-zone", o->zone, "Width of the LOD transition zone in bricks of the finer level")
      ->capture_default_str()->check(CLI::Range(0.01f, 1.0f));
  cmd->add_flag("--compare-reference", o->compare, "Print dE against the reference renderer");
  cmd->add_option("--heatmap", o->heatmap, "With --compare-reference: write the dE heat map PNG here");
  cmd->add_option("--display", o->display, "OpenColorIO display (default: the config's default display)");
  cmd->add_option("--view", o->view, "OpenColorIO view of that display (default: the display's default view)");
  cmd->add_flag("--validation", o->validation, "Enable the Vulkan validation layer (errors fail the command)");
  cmd->add_option("--cache", o->cache, "Folder for stores preprocessed from a volume input")->capture_default_str();
  addRawFlags(*cmd, o->raw);
  cmd->callback([o, cmd, &exit_code] {
    for (const CLI::Option* opt : cmd->get_options())
      if (opt->count() > 0) o->given.push_back(opt->get_name());
    try {
      exit_code = runRender(*o);
    } catch (const VulkanError& e) {
      exit_code = fail(std::string("Vulkan: ") + e.what());
    }
  });
});

}  // namespace
}  // namespace volroam::app
