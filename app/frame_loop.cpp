#include "app/frame_loop.h"

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <tuple>
#include <cmath>
#include <cstdio>
#include <fstream>

#include <glm/gtc/quaternion.hpp>

#include "app/colour_setup.h"
#include "app/volume_input.h"
#include "renderer/governor.h"
#include "renderer/image_metric.h"

namespace volroam::app {

Pose toVolumeSpace(const xr::Pose& head, const glm::dmat4& volume_from_world) {
  Pose p;
  p.position = glm::dvec3(volume_from_world * glm::dvec4(head.position, 1.0));
  glm::dmat3 r(volume_from_world);
  for (int c = 0; c < 3; ++c) r[c] = glm::normalize(r[c]);
  p.orientation = glm::normalize(glm::quat_cast(r) * head.orientation);
  return p;
}

StereoView toStereoView(const xr::FrameViews& v) {
  StereoView s;
  for (int e = 0; e < 2; ++e) {
    s.eye[e].eye_from_world = v.eyes[e].eye_from_world;
    s.eye[e].clip_from_eye = v.eyes[e].clip_from_eye;
  }
  return s;
}

namespace {

StereoView toStereoView(const xr::FrameViews& v, const glm::dmat4& world_from_volume) {
  StereoView s = app::toStereoView(v);  // qualified: this overload hides it here
  for (EyeView& eye : s.eye) eye.eye_from_world = eye.eye_from_world * world_from_volume;
  return s;
}

RayCastSettings toSettings(const SceneRender& r) {
  RayCastSettings s;
  s.sampling = r.sampling == SceneSampling::Lod ? SamplingMode::Lod
             : r.sampling == SceneSampling::Opacity ? SamplingMode::Opacity : SamplingMode::Constant;
  s.classification = r.classification == SceneClassification::PreIntegrated ? Classification::PreIntegrated
                                                                           : Classification::PostClassified;
  s.base_step = static_cast<float>(r.step);
  s.h_min = static_cast<float>(r.step);
  s.h_max = static_cast<float>(std::max(4.0 * r.step, r.step));
  s.ert_threshold = static_cast<float>(r.ert_threshold);
  return s;
}

// The recorded line of a frame: the head and both eyes with their fields of view, so a replay
// rebuilds the same views.
xr::HeadPathFrame recordedFrame(const xr::FrameViews& v) {
  xr::HeadPathFrame f{.time = v.time, .head = v.head};
  std::array<xr::EyeSample, 2> eyes;
  for (int e = 0; e < 2; ++e) eyes[e] = {{v.eyes[e].position, v.eyes[e].orientation}, v.eyes[e].fov};
  f.eyes = eyes;
  return f;
}

Status loadContextGeometry(SceneSetup& s) {
  s.context_models.reserve(s.scene.context.size());
  for (const SceneMesh& mesh : s.scene.context) {
    auto model = loadGltf(mesh.gltf);
    if (!model) return model.error();
    for (const std::string& w : model->warnings) std::fprintf(stderr, "volroam: warning: %s\n", w.c_str());
    s.context_models.push_back(std::move(model).value());
  }
  if (s.context_models.empty()) return Ok{};
  // Each glTF placed by volume_from_world * world_from_model in the renderer's world (the volume
  // frame the StereoView is built in).
  const glm::dmat4 volume_from_scene_world = glm::inverse(s.scene.volume.world_from_volume);
  std::vector<ContextMeshInstance> instances;
  for (std::size_t i = 0; i < s.context_models.size(); ++i)
    instances.push_back({&s.context_models[i], volume_from_scene_world * s.scene.context[i].world_from_model});
  return s.renderer->setContextMeshes(instances);
}

}  // namespace

xr::Fov fovFor(std::uint32_t width, std::uint32_t height) {
  const double half_v = glm::radians(kDefaultFovDegrees / 2.0);
  const double half_h = std::atan(std::tan(half_v) * double(width) / double(height));
  return {-half_h, half_h, half_v, -half_v};
}

Status writeStatsCsv(const std::filesystem::path& file, const std::vector<FrameRow>& rows) {
  std::ofstream out(file);
  out << "frame,time_s,gpu_upload_ms,gpu_raycast_ms,gpu_frame_ms,cpu_cut_ms,uploads,allowance,cut_bricks,"
         "entered,left,cut_error,de_mean,de_p95,de_max,budget_ms,pose_valid,pi_cpu_ms,pi_hit,misses,bricks_read,"
         "stall_ms,render_cpu_ms,boxes_pending,boxes_applied\n";
  char line[512];
  for (const FrameRow& r : rows) {
    std::snprintf(line, sizeof line, "%u,%.6f,%.4f,%.4f,%.4f,%.4f,%u,%u,%u,%u,%u,%.8g,%.4f,%.4f,%.4f,%.4f,%d,%.4f,%d,%u,%u,%.4f,%.4f,%u,%u\n",
                  r.frame, r.time, r.gpu_upload_ms, r.gpu_raycast_ms, r.gpu_frame_ms, r.cpu_cut_ms, r.uploads,
                  r.allowance, r.cut_size, r.entered, r.left, r.cut_error, r.de_mean, r.de_p95, r.de_max, r.budget_ms,
                  r.pose_valid ? 1 : 0, r.pi_cpu_ms, r.pi_hit ? 1 : 0, r.misses, r.bricks_read, r.stall_ms,
                  r.render_cpu_ms, r.boxes_pending, r.boxes_applied);
    out << line;
  }
  if (!out) return makeError(file.string() + ": cannot write");
  return Ok{};
}

Expected<std::unique_ptr<SceneSetup>> openScene(const SceneSetupOptions& o) {
  auto s = std::make_unique<SceneSetup>();
  auto scene = loadScene(o.scene);
  if (!scene) return scene.error();
  s->scene = std::move(scene).value();
  for (const std::string& w : s->scene.warnings) std::fprintf(stderr, "volroam: warning: %s\n", w.c_str());
  // Budgets: flags over the scene's (the scene's own were checked by the parse).
  SceneBudgets& budgets = s->scene.budgets;
  BudgetOrigins origins{o.scene + ": budgets.bricks", o.scene + ": budgets.uploads", o.scene + ": budgets.frame_ms"};
  for (auto [value, name, field] : {std::tuple{o.bricks, "--budget", &budgets.bricks},
                                    std::tuple{o.uploads, "--uploads", &budgets.uploads}}) {
    if (!value) continue;
    if (*value < 0 || *value > std::int64_t(UINT32_MAX))
      return makeError(std::string(name) + ": " + std::to_string(*value) + ": expected a positive integer");
    *field = static_cast<std::uint32_t>(*value);
    (field == &budgets.bricks ? origins.bricks : origins.uploads) = name;
  }
  if (o.frame_ms) budgets.frame_ms = *o.frame_ms, origins.frame_ms = "--frame-ms";
  if (o.bricks || o.uploads || o.frame_ms) {
    std::vector<std::string> warnings;
    VR_TRY_STATUS(checkBudgets(budgets, origins, warnings));
    for (const std::string& w : warnings)
      if (std::find(s->scene.warnings.begin(), s->scene.warnings.end(), w) == s->scene.warnings.end())
        std::fprintf(stderr, "volroam: warning: %s\n", w.c_str());
  }
  if (o.pi) s->scene.render.pi = *o.pi;
  // Colour: the TF to scene-linear and the display transform (flags over the scene's "colour").
  DisplayRequest display{s->scene.colour.display, s->scene.colour.view, o.scene + ": colour.display",
                         o.scene + ": colour.view"};
  if (!o.display.empty()) display.display = o.display, display.display_where = "--display";
  if (!o.view.empty()) display.view = o.view, display.view_where = "--view";
  VR_TRY(ColourSetup colour, setUpColour(s->scene.tf, display));
  s->scene.tf = std::move(colour.tf);
  s->display = std::move(colour.lut);
  s->ocio_config = colour.config;
  s->width = s->scene.render.width;
  s->height = s->scene.render.height;
  if (!o.size.empty()) {
    auto size = parsePixelSize(o.size);
    if (!size) return size.error();
    std::tie(s->width, s->height) = *size;
  }
  auto store = s->scene.volume.kind == SceneVolume::Kind::Store
                   ? BrickStore::open(s->scene.volume.store)
                   : openCachedStore(s->scene.volume.input, {}, s->scene.volume.cache);
  if (!store) return store.error();
  s->store = std::move(store).value();
  auto ctx = Context::create({.validation = o.validation, .print_device = o.print_device, .hooks = o.vulkan});
  if (!ctx) return ctx.error();
  s->ctx = std::move(ctx).value();
  {
    const OctreeLayout& layout = s->store->layout();
    const AtlasDeviceLimit device = atlasDeviceLimit(*s->ctx, layout.brickSize());
    const AtlasLimits limits{device.max_slots, device.limit, layout.brickSize(),
                             layout.levelBegin(layout.finest() + 1) - layout.levelBegin(layout.finest())};
    std::vector<std::string> warnings;
    VR_TRY_STATUS(checkBudgetsFit(budgets, origins, limits, warnings));
    for (const std::string& w : warnings) std::fprintf(stderr, "volroam: warning: %s\n", w.c_str());
  }
  if (s->scene.render.pi == PiMode::Hit) {
    const auto t_build = std::chrono::steady_clock::now();
    VR_TRY(OpaqueHitFinder finder, OpaqueHitFinder::build(*s->store, s->scene.tf));
    s->pi_finder.emplace(std::move(finder));
    s->pi_build_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t_build).count();
  }
  s->settings = toSettings(s->scene.render);
  if (o.stream.mode != "off") {  // the cache's tree: the same D and transparency the session's cut uses
    s->cut_tree = CutTree::fromLayout(s->store->layout(), s->store->distortions(s->scene.tf),
                                      s->store->transparency(s->scene.tf));
    auto cache = makeStreamCache(o.stream, *s->store, *s->cut_tree, budgets.bricks, budgets.uploads);
    if (!cache) return cache.error();
    s->cache = std::move(cache).value();
  }
  auto renderer = Renderer::create(*s->ctx, *s->store, s->scene.tf,
                                   {.width = s->width, .height = s->height,
                                    .atlas = {.max_bricks = budgets.bricks, .max_uploads = budgets.uploads,
                                              .source = s->cache.get()},
                                    .plain_volume = o.plain_volume,
                                    .preintegration = s->settings.classification == Classification::PreIntegrated,
                                    .display_lut = &s->display});
  if (!renderer) return renderer.error();
  s->renderer = std::move(renderer).value();
  if (auto st = loadContextGeometry(*s); !st) return st.error();
  return s;
}

Expected<FrameLoopResult> runFrameLoop(SceneSetup& setup, xr::PoseSource& source, FrameSink& sink,
                                       const FrameLoopOptions& o) {
  const SceneBudgets& budgets = setup.scene.budgets;
  GovernorSettings gs;
  gs.budget_ms = budgets.frame_ms;
  gs.max_uploads = budgets.uploads;
  gs.fixed = o.fixed_uploads;
  UploadGovernor governor(gs);
  const CutBudgets cut_budgets{.max_bricks = budgets.bricks, .max_uploads = budgets.uploads};
  CutSession session = setup.cut_tree ? CutSession(*setup.store, std::move(*setup.cut_tree), cut_budgets)
                                      : CutSession(*setup.store, setup.scene.tf, cut_budgets);
  setup.cut_tree.reset();  // its per-copy state would be a third copy for the whole session
  // D is computed for the session's TF: the packed histograms are not needed again (a later
  // distortions() reads them from the file once more).
  setup.store->releaseHistograms();
  BrickCache* cache = setup.cache.get();
  if (cache) session.attachCache(cache);
  std::uint64_t bricks_read = cache ? cache->totals().bricks_read : 0;
  const glm::dmat4 world_from_volume = setup.scene.volume.world_from_volume;
  const glm::dmat4 volume_from_world = glm::inverse(world_from_volume);
  Renderer& renderer = *setup.renderer;

  FrameLoopResult result;
  ProgressLine progress(o.progress_label);
  for (std::uint32_t i = 0; o.max_frames == 0 || i < o.max_frames; ++i) {
    if (sink.finished()) break;
    auto views = source.next();
    if (!views) return views.error();
    if (!*views) break;
    const xr::FrameViews& v = **views;
    if (o.record)
      if (auto s = o.record->append(recordedFrame(v)); !s) return s.error();
    FrameRow row;
    row.frame = i;
    row.time = v.time;
    row.pose_valid = v.pose_valid;
    row.budget_ms = v.frame_budget_ms.value_or(budgets.frame_ms);
    governor.setBudgetMs(row.budget_ms);
    row.allowance = governor.allowance();
    session.setUploadAllowance(row.allowance);
    const StereoView view = toStereoView(v, world_from_volume);
    const Pose head = toVolumeSpace(v.head, volume_from_world);
    const auto t_pi = std::chrono::steady_clock::now();
    const glm::dvec3 pi = setup.pi_finder ? setup.pi_finder->pointOfInterest(head, &row.pi_hit)
                                          : pointOfInterest(head, setup.store->info());
    const auto t0 = std::chrono::steady_clock::now();
    row.pi_cpu_ms = std::chrono::duration<double, std::milli>(t0 - t_pi).count();
    const CutDelta delta = session.stepAt(pi, view);
    row.cpu_cut_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    if (o.on_cut) o.on_cut(i, session);
    row.entered = static_cast<std::uint32_t>(delta.entered.size());
    row.left = static_cast<std::uint32_t>(delta.left.size());
    row.cut_size = static_cast<std::uint32_t>(session.cut().size());
    row.cut_error = session.updater().lastStats().output_error;
    if (cache) {
      if (auto fatal = cache->fatalError()) return makeError(fatal->message + " (stopped at frame " + std::to_string(i) + ")");
      const std::uint64_t read = cache->totals().bricks_read;
      row.bricks_read = static_cast<std::uint32_t>(read - bricks_read);
      bricks_read = read;
      row.misses = session.lastCacheStats().misses;
      row.stall_ms = session.lastCacheStats().stall_ms;
      row.read_budget = session.lastCacheStats().read_budget;
    }
    const bool reference = o.reference_every > 0 && i % o.reference_every == 0;
    auto targets = sink.acquireTargets(i);
    if (!targets) return targets.error();
    auto frame = renderer.render({.cut = session.cut(), .view = view, .settings = setup.settings,
                                  .readback = sink.needsImage() || reference,
                                  .present = *targets ? &**targets : nullptr});
    if (!frame) return frame.error();
    const FrameStats& st = frame->stats;
    row.gpu_upload_ms = st.upload_ms;
    row.gpu_raycast_ms = st.raycast_ms;
    row.gpu_frame_ms = st.frame_ms;
    row.uploads = st.uploads;
    row.render_cpu_ms = st.submit_cpu_ms;
    row.boxes_pending = st.boxes_pending;
    row.boxes_applied = st.boxes_applied;
    governor.observe(st.frame_ms, st.upload_ms, st.uploads);
    if (auto s = sink.present(i, v, *frame); !s) return s.error();
    if (reference) {
      auto ref = renderer.render({.cut = {}, .view = view, .settings = referenceSettings(), .plain = true, .readback = true});
      if (!ref) return ref.error();
      const ImageDifference d = compareImages(*frame->image, *ref->image);
      row.de_mean = d.mean;
      row.de_p95 = d.p95;
      row.de_max = d.max;
    }
    result.rows.push_back(row);
    result.poses.push_back(v.head);
    if (o.progress_total > 0) progress.update(double(i + 1) / double(o.progress_total), "frames");
  }
  if (o.record)
    if (auto s = o.record->flush(); !s) return s.error();
  return result;
}

}  // namespace volroam::app
