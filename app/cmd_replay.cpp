// `volroam replay SCENE`: the headless main job. Plays the scene's head path frame by frame through
// the shared frame loop (app/frame_loop.h): head pose -> point of interest -> one split-and-collapse
// step of the shared cut under N and the governor's upload allowance -> one stereo ray-cast frame
// on the GPU (lavapipe here). Writes
// the frames (PNG, eyes side by side), stats.csv, summary.json and a chart into --out, built in a
// temporary folder and renamed into place when complete.
#include <algorithm>
#include <optional>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <unistd.h>

#include <glm/gtc/quaternion.hpp>
#include <nlohmann/json.hpp>

#include "app/bench_util.h"
#include "app/command.h"
#include "app/frame_loop.h"
#include "renderer/image_metric.h"
#include "renderer/vk_check.h"
#include "xr/head_path.h"

namespace volroam::app {
namespace {

struct ReplayOptions {
  std::string scene, path, size, out = "out/replay", display, view, pi;
  std::optional<std::int64_t> bricks, uploads;  // over the scene's budgets
  std::optional<double> frame_ms;
  std::uint32_t frames = 0;  // 0: the whole path
  std::uint32_t reference_every = 0;
  std::int64_t fixed_uploads = -1;
  bool validation = false, no_png = false;
  StreamFlags stream;
};

// Frames after each jump (the first frame, or a head move > 10 cm / 20 degrees) until a frame
// changes nothing in the cut; -1 when the path ended first.
std::vector<int> convergenceAfterJumps(const std::vector<FrameRow>& rows, const std::vector<xr::Pose>& poses) {
  std::vector<int> out;
  constexpr std::size_t kNone = ~std::size_t(0);
  std::size_t start = kNone;
  for (std::size_t i = 0; i < rows.size(); ++i) {
    bool jump = i == 0;
    if (i > 0) {
      const double moved = glm::length(poses[i].position - poses[i - 1].position);
      const double turned = 2.0 * std::acos(std::min(1.0, std::abs(glm::dot(poses[i].orientation, poses[i - 1].orientation))));
      jump = moved > 0.1 || turned > glm::radians(20.0);
    }
    if (jump) {
      if (start != kNone) out.push_back(-1);
      start = i;
    }
    if (start != kNone && i > start && rows[i].entered == 0 && rows[i].left == 0) {
      out.push_back(static_cast<int>(i - start));
      start = kNone;
    }
  }
  if (start != kNone) out.push_back(-1);
  return out;
}

void writeChart(const std::filesystem::path& dir, double budget_ms) {
  const std::string csv = (dir / "stats.csv").string(), png = (dir / "summary.png").string();
  runGnuplot("set datafile separator ','\nset terminal png size 900,420\nset output '" + png + "'\n"
             "set title 'volroam replay: GPU frame time and E(cut) per frame'\nset xlabel 'frame'\n"
             "set ylabel 'GPU ms'\nset y2label 'E(cut)'\nset y2tics\nset key outside bottom center horizontal\n"
             "plot '" + csv + "' every ::1 using 1:5 with lines title 'GPU frame ms', " +
             std::to_string(budget_ms) + " with lines dt 2 title 'budget', '" + csv +
             "' every ::1 using 1:12 axes x1y2 with lines title 'E(cut)'\n");
}

// Replaces `final_dir` by `temp_dir` (the old output, if any, is removed only after the swap).
Status publish(const std::filesystem::path& temp_dir, const std::filesystem::path& final_dir) {
  std::error_code ec;
  const std::filesystem::path old = final_dir.string() + ".old-" + std::to_string(::getpid());
  if (std::filesystem::exists(final_dir)) std::filesystem::rename(final_dir, old, ec);
  if (ec) return makeError(final_dir.string() + ": cannot move the previous output aside: " + ec.message());
  std::filesystem::rename(temp_dir, final_dir, ec);
  if (ec) return makeError(final_dir.string() + ": cannot rename the finished output into place: " + ec.message());
  std::filesystem::remove_all(old, ec);
  return Ok{};
}

class TempDir {
 public:
  explicit TempDir(std::filesystem::path p) : path_(std::move(p)) {}
  ~TempDir() {
    std::error_code ec;
    if (!kept_) std::filesystem::remove_all(path_, ec);
  }
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  const std::filesystem::path& path() const { return path_; }
  void keep() { kept_ = true; }

 private:
  std::filesystem::path path_;
  bool kept_ = false;
};

// Replay's sink: each frame as a PNG (eyes side by side) in the output folder.
class PngSink final : public FrameSink {
 public:
  PngSink(std::filesystem::path dir, bool enabled) : dir_(std::move(dir)), enabled_(enabled) {}
  bool needsImage() const override { return enabled_; }
  Status present(std::uint32_t frame, const xr::FrameViews&, const FrameResult& result) override {
    if (!enabled_) return Ok{};
    char name[32];
    std::snprintf(name, sizeof name, "frame_%04u.png", frame);
    return writeStereoPng(*result.image, dir_ / name);
  }

 private:
  std::filesystem::path dir_;
  bool enabled_;
};

int runReplay(const ReplayOptions& o) {
  std::optional<PiMode> pi;
  if (o.pi == "gaze")
    pi = PiMode::Gaze;
  else if (o.pi == "hit")
    pi = PiMode::Hit;
  else if (!o.pi.empty())
    return fail("--pi: '" + o.pi + "' is not hit or gaze");
  auto setup = openScene({.scene = o.scene, .size = o.size, .validation = o.validation,
                          .plain_volume = o.reference_every > 0, .display = o.display, .view = o.view,
                          .bricks = o.bricks, .uploads = o.uploads, .frame_ms = o.frame_ms, .pi = pi,
                          .stream = o.stream});
  if (!setup) return fail(setup.error().message);
  const Scene& scene = (*setup)->scene;
  const std::filesystem::path path_file = !o.path.empty() ? std::filesystem::path(o.path)
                                          : scene.head_path.value_or(std::filesystem::path{});
  if (path_file.empty()) return fail(o.scene + ": no head_path in the scene; give --path FILE");
  auto path = xr::loadHeadPath(path_file);
  if (!path) return fail(path.error().message);
  const std::uint32_t width = (*setup)->width, height = (*setup)->height;
  const SceneBudgets& budgets = scene.budgets;
  if (o.fixed_uploads > std::int64_t(budgets.uploads))
    return fail("--fixed-uploads " + std::to_string(o.fixed_uploads) + " exceeds M = " +
                std::to_string(budgets.uploads) + " (the per-frame upload limit)");
  const RayCastSettings& settings = (*setup)->settings;
  const bool preint = settings.classification == Classification::PreIntegrated;

  std::error_code ec;
  const std::filesystem::path out_dir(o.out);
  if (out_dir.has_parent_path()) std::filesystem::create_directories(out_dir.parent_path(), ec);
  TempDir temp(out_dir.string() + ".tmp-" + std::to_string(::getpid()));
  std::filesystem::create_directories(temp.path(), ec);
  if (ec) return fail(temp.path().string() + ": cannot create the output folder: " + ec.message());

  xr::ReplaySettings replay;
  replay.fov = fovFor(width, height);
  replay.projection.near_metres = kNearMetres;
  xr::ReplayPoseSource source(std::move(path).value(), replay);

  const DisplayLut& display = (*setup)->display;
  const OpaqueHitFinder* finder = (*setup)->pi_finder ? &*(*setup)->pi_finder : nullptr;
  std::printf("replay %s: %s, %ux%u per eye, N = %u, M = %u, budget %.1f ms, %s, %s, display %s / %s, PI %s\n",
              o.scene.c_str(), source.describe().c_str(), width, height, budgets.bricks, budgets.uploads,
              budgets.frame_ms, samplingModeName(settings.sampling), preint ? "pre-integrated" : "post-classified",
              display.display.c_str(), display.view.c_str(), piModeName(scene.render.pi));
  const std::size_t total = o.frames > 0 ? std::min<std::size_t>(o.frames, source.frameCount()) : source.frameCount();
  PngSink sink(temp.path(), !o.no_png);
  FrameLoopOptions loop{.max_frames = static_cast<std::uint32_t>(total), .reference_every = o.reference_every,
                        .progress_total = total, .progress_label = "replay"};
  if (o.fixed_uploads >= 0) loop.fixed_uploads = static_cast<std::uint32_t>(o.fixed_uploads);
  auto ran = runFrameLoop(**setup, source, sink, loop);
  if (!ran) return fail(ran.error().message);
  const std::vector<FrameRow>& rows = ran->rows;
  const std::vector<xr::Pose>& poses = ran->poses;
  const Context* ctx = (*setup)->ctx.get();
  if (rows.empty()) return fail(path_file.string() + ": the head path has no frames");
  if (auto s = writeStatsCsv(temp.path() / "stats.csv", rows); !s) return fail(s.error().message);

  std::vector<double> gpu, cpu, pi_ms, cut_error, de_mean, de_p95;
  std::vector<double> stall;
  std::size_t within = 0, hits = 0, miss_frames = 0;
  for (const FrameRow& r : rows) {
    stall.push_back(r.stall_ms);
    miss_frames += r.misses > 0;
    gpu.push_back(r.gpu_frame_ms);
    cpu.push_back(r.cpu_cut_ms);
    pi_ms.push_back(r.pi_cpu_ms);
    cut_error.push_back(r.cut_error);
    hits += r.pi_hit ? 1 : 0;
    within += r.gpu_frame_ms <= budgets.frame_ms;
    if (r.de_mean >= 0.0) de_mean.push_back(r.de_mean), de_p95.push_back(r.de_p95);
  }
  const auto convergence = convergenceAfterJumps(rows, poses);
  nlohmann::json summary = {
      {"scene", o.scene}, {"head_path", path_file.string()}, {"device", ctx->deviceDescription()},
      {"machine", machineDescription()}, {"command", commandLine()}, {"frames", rows.size()},
      {"size_per_eye", {width, height}}, {"budget_bricks", budgets.bricks}, {"budget_uploads", budgets.uploads},
      {"budget_frame_ms", budgets.frame_ms}, {"ocio_config", (*setup)->ocio_config},
      {"display", display.display}, {"view", display.view}, {"gpu_frame_ms_mean", mean(gpu)},
      {"gpu_frame_ms_p50", percentile(gpu, 0.5)}, {"gpu_frame_ms_p95", percentile(gpu, 0.95)},
      {"cpu_cut_update_ms_p50", percentile(cpu, 0.5)}, {"cpu_cut_update_ms_max", percentile(cpu, 1.0)},
      {"share_within_budget", double(within) / double(rows.size())},
      {"convergence_frames_after_jumps", convergence},
      {"final_cut_bricks", rows.back().cut_size}, {"final_cut_error", rows.back().cut_error},
      {"cut_error_mean", mean(cut_error)}, {"cut_error_p95", percentile(cut_error, 0.95)},
      {"pi", piModeName(scene.render.pi)}, {"pi_cpu_ms_p50", percentile(pi_ms, 0.5)},
      {"pi_cpu_ms_max", percentile(pi_ms, 1.0)}, {"pi_hit_share", double(hits) / double(rows.size())},
      {"pi_build_ms", (*setup)->pi_build_ms}, {"reference_frames", de_mean.size()},
      {"de_mean_over_references", mean(de_mean)}, {"de_p95_over_references", mean(de_p95)}};
  if (finder) summary["pi_level"] = finder->level();
  summary["stream"] = o.stream.mode;
  if (BrickCache* cache = (*setup)->cache.get()) {
    // The loader may still be in the last frame's step (reading, or logging a brick that failed):
    // let it finish, so that the totals count every fault the log shows.
    cache->waitIdle();
    const CacheTotals t = cache->totals();
    summary["stream_ram_bricks"] = cache->capacity();
    summary["stream_miss_frame_share"] = double(miss_frames) / double(rows.size());
    summary["stream_bricks_read"] = t.bricks_read;
    summary["stream_startup"] = o.stream.startup;  // --stream-startup
    summary["stream_startup_bricks"] = t.startup_bricks;  // read before the first frame (the root included)
    summary["stream_startup_ms"] = 1e3 * t.startup_seconds;
    summary["stream_faults"] = t.faults;
    summary["stream_stall_ms_max"] = percentile(stall, 1.0);
    summary["stream_read_budget"] = o.stream.reads;
    summary["stream_read_budget_mean"] = t.loader_steps ? double(t.read_budget_sum) / double(t.loader_steps) : 0.0;
  }
  if (auto s = writeJsonAtomically((temp.path() / "summary.json").string(), summary); !s) return fail(s.error().message);
  writeChart(temp.path(), budgets.frame_ms);
  if (ctx->validationErrors() > 0)
    return fail(std::to_string(ctx->validationErrors()) + " Vulkan validation errors (see above)");
  if (auto s = publish(temp.path(), out_dir); !s) return fail(s.error().message);
  temp.keep();

  std::string conv;
  for (int c : convergence) conv += (conv.empty() ? "" : " ") + (c < 0 ? std::string("not converged") : std::to_string(c));
  std::printf("frames %zu; GPU frame ms p50 %.2f p95 %.2f (budget %.1f, %.0f%% within); cut update CPU ms p50 %.3f max %.3f\n",
              rows.size(), percentile(gpu, 0.5), percentile(gpu, 0.95), budgets.frame_ms,
              100.0 * double(within) / double(rows.size()), percentile(cpu, 0.5), percentile(cpu, 1.0));
  std::printf("cut: %u bricks, E(cut) %.6g at the end, mean %.6g, p95 %.6g; frames to converge after each jump: %s\n",
              rows.back().cut_size, rows.back().cut_error, mean(cut_error), percentile(cut_error, 0.95), conv.c_str());
  if (finder)
    std::printf("PI hit: level %d (%ux%ux%u samples) built in %.1f ms; per frame CPU ms p50 %.4f max %.4f; "
                "a hit on %.0f%% of frames (else the gaze PI)\n",
                finder->level(), finder->sampleDims().x, finder->sampleDims().y, finder->sampleDims().z,
                (*setup)->pi_build_ms, percentile(pi_ms, 0.5), percentile(pi_ms, 1.0),
                100.0 * double(hits) / double(rows.size()));
  else
    std::printf("PI gaze: per frame CPU ms p50 %.4f max %.4f\n", percentile(pi_ms, 0.5), percentile(pi_ms, 1.0));
  if (!de_mean.empty())
    std::printf("dE against the reference over %zu frames: mean of means %.3f, mean of p95s %.3f\n", de_mean.size(),
                mean(de_mean), mean(de_p95));
  std::printf("wrote %s (%sstats.csv, summary.json, summary.png)\n", out_dir.c_str(), o.no_png ? "" : "frame_*.png, ");
  return 0;
}

const CommandRegistrar reg("replay", [](CLI::App& root, int& exit_code) {
  auto o = std::make_shared<ReplayOptions>();
  CLI::App* cmd = root.add_subcommand("replay", "Replay a scene's head path headless: frames, stats.csv, summary");
  cmd->add_option("scene", o->scene, "Scene JSON (docs/SCENES.md)")->required();
  cmd->add_option("--path", o->path, "Head path to replay instead of the scene's (docs/HEAD_PATH.md)");
  cmd->add_option("--frames", o->frames, "Replay at most this many frames (0: all)")->capture_default_str();
  cmd->add_option("--size", o->size, "Pixels per eye WxH (default: the scene's render.size)");
  cmd->add_option("--out", o->out, "Output folder (replaced when the replay completes)")->capture_default_str();
  cmd->add_option("--reference-every", o->reference_every, "Also render the reference every K frames and report dE")->capture_default_str();
  cmd->add_option("--pi", o->pi, "Point of interest: hit (first opaque point along the gaze) or gaze (default: the scene's render.pi)");
  cmd->add_option("--budget", o->bricks, "N: bricks in the cut (default: the scene's budgets.bricks)");
  cmd->add_option("--uploads", o->uploads, "M: brick uploads per frame at most (default: the scene's budgets.uploads)");
  cmd->add_option("--frame-ms", o->frame_ms, "Frame-time budget in ms (default: the scene's budgets.frame_ms)");
  cmd->add_option("--display", o->display, "OpenColorIO display (default: the scene's colour.display, else the config's default)");
  cmd->add_option("--view", o->view, "OpenColorIO view of that display (default: the scene's colour.view, else the display's default)");
  cmd->add_option("--fixed-uploads", o->fixed_uploads, "Constant upload allowance instead of the governor (deterministic runs)");
  cmd->add_flag("--no-png", o->no_png, "Do not write frame PNGs");
  addStreamFlags(*cmd, o->stream);
  cmd->add_flag("--validation", o->validation, "Enable the Vulkan validation layer (errors fail the command)");
  cmd->callback([o, &exit_code] {
    try {
      exit_code = runReplay(*o);
    } catch (const VulkanError& e) {
      exit_code = fail(std::string("Vulkan: ") + e.what());
    }
  });
});

}  // namespace
}  // namespace volroam::app
