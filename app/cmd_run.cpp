// `volroam run SCENE`: the live modes. `xr` runs on a headset through OpenXR (frames into the
// runtime's swapchains, the left eye or both mirrored in a window when there is a display);
// `desktop` opens a window with mouse/keyboard navigation; `auto` tries OpenXR, then a window,
// then says what it found and replays the scene's head path headless. Every mode runs the same
// frame loop as `replay` (app/frame_loop.h); --record writes the head path as it goes.
#include <algorithm>
#include <atomic>
#include <chrono>
#include <csignal>
#include <cmath>
#include <cstdio>
#include <ctime>

#include "app/bench_util.h"
#include "app/command.h"
#include "app/frame_loop.h"
#include "app/volume_input.h"
#include "renderer/vk_check.h"
#include "xr/desktop_window.h"
#include "xr/head_path.h"
#include "xr/openxr_session.h"

namespace volroam::app {
namespace {

// Ctrl-C ends a live run like closing the window: the loop stops, the XR session is ended with
// the runtime, the recording is closed.
std::atomic<bool> g_interrupted{false};
extern "C" void onInterrupt(int) { g_interrupted.store(true); }

struct RunOptions {
  std::string scene, mode = "auto", record, size, mirror = "left", stats, swapchain = "srgb";
  std::uint32_t frames = 0;
  bool validation = false;
  StreamFlags stream;  // --stream: the live modes stream through the RAM cache as replay does
};

double srgbEncode(double v) {
  v = std::clamp(v, 0.0, 1.0);
  return v <= 0.0031308 ? 12.92 * v : 1.055 * std::pow(v, 1.0 / 2.4) - 0.055;
}

// 8-bit sRGB of the renderer's colour (premultiplied over black: shown opaque), one byte table
// lookup per channel. `bgra` swaps red and blue for B8G8R8A8 swapchains. A display-referred image
// (the OCIO display transform ran on the GPU) is already sRGB-encoded and is only quantised: never
// encoded twice.
class SrgbEncoder {
 public:
  SrgbEncoder() {
    for (std::size_t i = 0; i < table_.size(); ++i)
      table_[i] = static_cast<std::uint8_t>(std::lround(255.0 * srgbEncode(double(i) / double(table_.size() - 1))));
  }
  void encode(const float* rgba, std::size_t pixels, std::uint8_t* out, bool bgra, bool display_referred) const {
    const auto byte = [&](float v) {
      return display_referred ? static_cast<std::uint8_t>(std::lround(std::clamp(v, 0.0f, 1.0f) * 255.0f)) : lookup(v);
    };
    for (std::size_t p = 0; p < pixels; ++p, rgba += 4, out += 4) {
      const std::uint8_t r = byte(rgba[0]), g = byte(rgba[1]), b = byte(rgba[2]);
      out[0] = bgra ? b : r;
      out[1] = g;
      out[2] = bgra ? r : b;
      out[3] = 255;
    }
  }

 private:
  std::uint8_t lookup(float v) const {
    const float c = std::clamp(v, 0.0f, 1.0f) * float(table_.size() - 1);
    return table_[static_cast<std::size_t>(c + 0.5f)];
  }
  std::array<std::uint8_t, 4096> table_{};
};

// The mirror's image: the left eye, or both side by side.
std::vector<std::uint8_t> mirrorImage(const StereoImage& image, bool both, const SrgbEncoder& srgb) {
  const std::size_t w = image.width, h = image.height, out_w = both ? 2 * w : w;
  std::vector<std::uint8_t> out(out_w * h * 4);
  for (int e = 0; e < (both ? 2 : 1); ++e)
    for (std::size_t y = 0; y < h; ++y)
      srgb.encode(&image.rgba[((std::size_t(e) * h + y) * w) * 4], w, &out[(y * out_w + std::size_t(e) * w) * 4], false,
                  image.display_referred);
  return out;
}

// XR's sink: when the runtime will show the frame, its swapchain images are acquired before the
// frame is rendered and the renderer copies colour and depth into them on the GPU (no readback);
// then xrEndFrame. The mirror window, if any, shows the same image, read back for it.
class XrSink final : public FrameSink {
 public:
  XrSink(xr::OpenXrSession& session, SceneSetup& setup, xr::DesktopWindow* mirror, bool both)
      : session_(session), setup_(setup), mirror_(mirror), both_(both) {}
  bool needsImage() const override { return mirror_ != nullptr; }
  Expected<std::optional<PresentTargets>> acquireTargets(std::uint32_t) override {
    if (!session_.shouldRender()) return std::optional<PresentTargets>{};
    auto t = session_.acquire();
    if (!t) return t.error();
    return std::optional<PresentTargets>(PresentTargets{.colour = t->colour, .colour_format = t->colour_format,
                                                        .depth = t->depth, .width = t->width, .height = t->height});
  }
  Status present(std::uint32_t, const xr::FrameViews&, const FrameResult& result) override {
    if (auto s = session_.endFrame(); !s) return s;
    if (mirror_ && result.image) {
      mirror_->poll();
      if (!mirror_->closed()) {
        const auto pixels = mirrorImage(*result.image, both_, srgb_);
        mirror_->show(pixels.data(), both_ ? 2 * setup_.width : setup_.width, setup_.height);
      }
    }
    return Ok{};
  }
  bool finished() const override { return g_interrupted.load() || (mirror_ && mirror_->closed()); }

 private:
  xr::OpenXrSession& session_;
  SceneSetup& setup_;
  xr::DesktopWindow* mirror_;
  bool both_;
  SrgbEncoder srgb_;
};

// Desktop mode's sink: the frame in the window.
class WindowSink final : public FrameSink {
 public:
  WindowSink(xr::DesktopWindow& window, std::uint32_t width, std::uint32_t height, bool both)
      : window_(window), w_(width), h_(height), both_(both) {}
  bool needsImage() const override { return true; }
  Status present(std::uint32_t, const xr::FrameViews&, const FrameResult& result) override {
    const auto pixels = mirrorImage(*result.image, both_, srgb_);
    window_.show(pixels.data(), both_ ? 2 * w_ : w_, h_);
    return Ok{};
  }
  bool finished() const override { return g_interrupted.load() || window_.closed(); }

 private:
  xr::DesktopWindow& window_;
  std::uint32_t w_, h_;
  bool both_;
  SrgbEncoder srgb_;
};

class StatsOnlySink final : public FrameSink {
 public:
  bool needsImage() const override { return false; }
  Status present(std::uint32_t, const xr::FrameViews&, const FrameResult&) override { return Ok{}; }
  bool finished() const override { return g_interrupted.load(); }
};

// Where a live session starts in the scene's world: the scene's head path's first pose, else
// 1.2 m in front of the volume (+z), looking at it.
xr::Pose startPose(const Scene& scene) {
  if (scene.head_path)
    if (auto path = xr::loadHeadPath(*scene.head_path); path && !path->frames.empty()) return path->frames[0].head;
  xr::Pose p;
  p.position = glm::dvec3(scene.volume.world_from_volume * glm::dvec4(0.0, 0.0, 1.2, 1.0));
  return p;
}

std::string timestamp() {
  const std::time_t now = std::time(nullptr);
  char text[32];
  std::strftime(text, sizeof text, "%Y-%m-%dT%H:%M:%SZ", std::gmtime(&now));
  return text;
}

struct Recorder {
  std::optional<xr::HeadPathWriter> writer;
  Status open(const RunOptions& o, const std::string& mode) {
    if (o.record.empty()) return Ok{};
    auto w = xr::HeadPathWriter::create(o.record, {.comment = "volroam run " + o.scene + " --mode " + mode + ", " +
                                                              machineDescription() + ", " + timestamp()});
    if (!w) return w.error();
    writer = std::move(w).value();
    return Ok{};
  }
  xr::HeadPathWriter* get() { return writer ? &*writer : nullptr; }
};

double meanOf(const std::vector<FrameRow>& rows, double (*field)(const FrameRow&)) {
  double s = 0.0;
  for (const FrameRow& r : rows) s += field(r);
  return rows.empty() ? 0.0 : s / double(rows.size());
}

double p95Of(const std::vector<FrameRow>& rows, double (*field)(const FrameRow&)) {
  std::vector<double> v;
  for (const FrameRow& r : rows) v.push_back(field(r));
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, static_cast<std::size_t>(0.95 * double(v.size() - 1) + 0.5))];
}

// The summary every mode prints: frames, cut updates per frame, GPU ms; stats.csv on request.
int report(const RunOptions& o, const std::string& mode, const FrameLoopResult& r, double seconds, Recorder& rec,
           const BrickCache* cache) {
  const auto& rows = r.rows;
  std::size_t changed = 0, invalid = 0;
  for (const FrameRow& row : rows) {
    changed += row.entered + row.left > 0;
    invalid += !row.pose_valid;
  }
  std::printf("%s: %zu frames in %.1f s (%.1f per second); cut updates per frame: %.2f bricks entered + %.2f left, "
              "%.2f uploads, cut changed in %zu frames; GPU ms per frame mean %.2f p95 %.2f; %zu frames without a "
              "valid pose\n",
              mode.c_str(), rows.size(), seconds, seconds > 0 ? double(rows.size()) / seconds : 0.0,
              meanOf(rows, [](const FrameRow& x) { return double(x.entered); }),
              meanOf(rows, [](const FrameRow& x) { return double(x.left); }),
              meanOf(rows, [](const FrameRow& x) { return double(x.uploads); }), changed,
              meanOf(rows, [](const FrameRow& x) { return x.gpu_frame_ms; }),
              p95Of(rows, [](const FrameRow& x) { return x.gpu_frame_ms; }), invalid);
  if (o.stream.mode != "off") {
    std::size_t read = 0, miss_frames = 0;
    double stall = 0.0, budget = 0.0;
    for (const FrameRow& row : rows) {
      read += row.bricks_read;
      miss_frames += row.misses > 0;
      stall = std::max(stall, row.stall_ms);
      budget += row.read_budget;
    }
    const CacheTotals t = cache ? cache->totals() : CacheTotals{};
    std::printf("%s: stream %s: %llu bricks read before the first frame (--stream-startup %s) in %.0f ms, %zu bricks "
                "read by the loader (read budget %s: %.1f bricks per frame on average), a split refused (child not in "
                "RAM) in %zu of %zu frames, longest stall on the cache %.3f ms\n",
                mode.c_str(), o.stream.mode.c_str(), static_cast<unsigned long long>(t.startup_bricks),
                o.stream.startup.c_str(), 1e3 * t.startup_seconds, read, o.stream.reads.c_str(),
                rows.empty() ? 0.0 : budget / double(rows.size()), miss_frames, rows.size(), stall);
  }
  if (g_interrupted.load()) std::printf("%s: interrupted, stopped cleanly\n", mode.c_str());
  if (rec.get()) {
    if (auto s = rec.get()->close(); !s) return fail(s.error().message);
    std::printf("recorded %zu frames to %s\n", rec.get()->framesWritten(), o.record.c_str());
  }
  if (!o.stats.empty())
    if (auto s = writeStatsCsv(o.stats, rows); !s) return fail(s.error().message);
  return 0;
}

using Clock = std::chrono::steady_clock;
double secondsSince(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

std::optional<std::unique_ptr<xr::DesktopWindow>> openMirror(const RunOptions& o, std::uint32_t w, std::uint32_t h) {
  if (o.mirror == "none") return std::nullopt;
  const bool both = o.mirror == "both";
  auto window = xr::DesktopWindow::create("volroam mirror", both ? 2 * w : w, h);
  if (!window) {
    std::fprintf(stderr, "volroam: mirror: %s; running without a mirror window\n", window.error().message.c_str());
    return std::nullopt;
  }
  return std::move(window).value();
}

// OpenXR; `unavailable` is set when the runtime, the headset or the session could not be had (so
// auto may fall back), as opposed to a failure while running.
int runXr(const RunOptions& o, bool& unavailable) {
  unavailable = true;
  xr::ProjectionSettings projection;
  projection.near_metres = kNearMetres;
  // Declared before the session so the session (and its swapchains) goes before the device does.
  std::unique_ptr<SceneSetup> setup;
  auto scene = loadScene(o.scene);
  if (!scene) return fail(scene.error().message);
  xr::OpenXrOptions xr_options{.projection = projection, .world_from_space = startPose(*scene)};
  if (o.swapchain == "unorm") xr_options.colour_formats = {VK_FORMAT_R8G8B8A8_UNORM, VK_FORMAT_B8G8R8A8_UNORM};
  auto session = xr::OpenXrSession::create(xr_options);
  if (!session) return fail("OpenXR: " + session.error().message);
  xr::OpenXrSession& xr = **session;
  VulkanCreationHooks hooks{
      .create_instance = [&xr](const VkInstanceCreateInfo& i) { return xr.createVulkanInstance(i); },
      .physical_device = [&xr](VkInstance i) { return xr.vulkanPhysicalDevice(i); },
      .create_device = [&xr](VkPhysicalDevice p, const VkDeviceCreateInfo& i) { return xr.createVulkanDevice(p, i); }};
  auto opened = openScene({.scene = o.scene, .size = o.size, .validation = o.validation, .vulkan = hooks, .stream = o.stream});
  if (!opened) return fail(opened.error().message);
  setup = std::move(opened).value();
  const Context& ctx = *setup->ctx;
  if (auto s = xr.start(ctx.instance(), ctx.physicalDevice(), ctx.device(), ctx.queueFamily(), setup->width,
                        setup->height);
      !s)
    return fail("OpenXR: " + s.error().message);
  unavailable = false;
  Recorder rec;
  if (auto s = rec.open(o, "xr"); !s) return fail(s.error().message);
  auto mirror = openMirror(o, setup->width, setup->height);
  XrSink sink(xr, *setup, mirror ? mirror->get() : nullptr, o.mirror == "both");
  xr::XrPoseSource source(xr);
  std::printf("run %s: %s, %ux%u per eye\n", o.scene.c_str(), source.describe().c_str(), setup->width, setup->height);
  const auto t0 = Clock::now();
  auto ran = runFrameLoop(*setup, source, sink, {.max_frames = o.frames, .record = rec.get()});
  const double seconds = secondsSince(t0);
  xr.finish();
  if (!ran) return fail(ran.error().message);
  const xr::OpenXrStats& st = xr.stats();
  std::printf("xr: %llu frames submitted, %llu ended without layers, %llu dropped (display periods missed), "
              "display period %.2f ms%s\n",
              static_cast<unsigned long long>(st.frames_submitted), static_cast<unsigned long long>(st.frames_skipped),
              static_cast<unsigned long long>(st.frames_dropped), st.display_period_ms,
              xr.lost() ? "; the session was lost" : "");
  if (ctx.validationErrors() > 0) return fail(std::to_string(ctx.validationErrors()) + " Vulkan validation errors");
  return report(o, "xr", *ran, seconds, rec, setup->cache.get());
}

int runDesktop(const RunOptions& o, bool& unavailable) {
  unavailable = true;
  auto scene = loadScene(o.scene);
  if (!scene) return fail(scene.error().message);
  std::uint32_t w0 = scene->render.width, h0 = scene->render.height;
  if (!o.size.empty()) {
    auto size = parsePixelSize(o.size);
    if (!size) return fail(size.error().message);
    std::tie(w0, h0) = *size;
  }
  auto window = xr::DesktopWindow::create("volroam " + o.scene, o.mirror == "both" ? 2 * w0 : w0, h0);
  if (!window) return fail("desktop: " + window.error().message);
  unavailable = false;
  auto setup = openScene({.scene = o.scene, .size = o.size, .validation = o.validation, .stream = o.stream});
  if (!setup) return fail(setup.error().message);
  Recorder rec;
  if (auto s = rec.open(o, "desktop"); !s) return fail(s.error().message);
  xr::ProjectionSettings projection;
  projection.near_metres = kNearMetres;
  const std::uint32_t w = (*setup)->width, h = (*setup)->height;
  xr::DesktopPoseSource source(**window, startPose((*setup)->scene), fovFor(w, h), projection);
  WindowSink sink(**window, w, h, o.mirror == "both");
  std::printf("run %s: %s, %ux%u per eye\n", o.scene.c_str(), source.describe().c_str(), w, h);
  const auto t0 = Clock::now();
  auto ran = runFrameLoop(**setup, source, sink, {.max_frames = o.frames, .record = rec.get()});
  if (!ran) return fail(ran.error().message);
  std::printf("desktop: window resized %u times%s\n", (*window)->resizes(),
              (*window)->closed() ? ", closed" : "");
  return report(o, "desktop", *ran, secondsSince(t0), rec, (*setup)->cache.get());
}

int runHeadless(const RunOptions& o) {
  auto setup = openScene({.scene = o.scene, .size = o.size, .validation = o.validation, .stream = o.stream});
  if (!setup) return fail(setup.error().message);
  const Scene& scene = (*setup)->scene;
  if (!scene.head_path) return fail(o.scene + ": no head_path in the scene to replay headless");
  auto path = xr::loadHeadPath(*scene.head_path);
  if (!path) return fail(path.error().message);
  xr::ReplaySettings replay;
  replay.fov = fovFor((*setup)->width, (*setup)->height);
  replay.projection.near_metres = kNearMetres;
  xr::ReplayPoseSource source(std::move(path).value(), replay);
  StatsOnlySink sink;
  Recorder rec;  // a replay records nothing new
  std::printf("run %s: %s, headless\n", o.scene.c_str(), source.describe().c_str());
  const auto t0 = Clock::now();
  auto ran = runFrameLoop(**setup, source, sink, {.max_frames = o.frames});
  if (!ran) return fail(ran.error().message);
  return report(o, "headless replay", *ran, secondsSince(t0), rec, (*setup)->cache.get());
}

int runAuto(const RunOptions& o) {
  bool unavailable = false;
  const int xr = runXr(o, unavailable);
  if (!unavailable) return xr;
  std::fprintf(stderr, "volroam: auto: no OpenXR session (above); trying a desktop window\n");
  const int desktop = runDesktop(o, unavailable);
  if (!unavailable) return desktop;
  std::fprintf(stderr, "volroam: auto: found no headset and no display; replaying the scene's head path headless\n");
  return runHeadless(o);
}

int runRun(const RunOptions& o) {
  std::signal(SIGINT, onInterrupt);
  std::signal(SIGTERM, onInterrupt);
  bool unavailable = false;
  if (o.mode == "xr") return runXr(o, unavailable);
  if (o.mode == "desktop") return runDesktop(o, unavailable);
  return runAuto(o);
}

const CommandRegistrar reg("run", [](CLI::App& root, int& exit_code) {
  auto o = std::make_shared<RunOptions>();
  CLI::App* cmd = root.add_subcommand("run", "Run a scene live: OpenXR headset, desktop window, or headless replay");
  cmd->add_option("scene", o->scene, "Scene JSON (docs/SCENES.md)")->required();
  cmd->add_option("--mode", o->mode, "auto: OpenXR, else a desktop window, else a headless replay")
      ->check(CLI::IsMember({"auto", "xr", "desktop"}))
      ->capture_default_str();
  cmd->add_option("--frames", o->frames, "Stop after this many frames (0: until the session or window ends)")
      ->capture_default_str();
  cmd->add_option("--record", o->record, "Write the head path to FILE as it goes (docs/HEAD_PATH.md)");
  cmd->add_option("--size", o->size, "Pixels per eye WxH (default: the scene's render.size)");
  cmd->add_option("--mirror", o->mirror, "Window content: the left eye or both eyes; none: no mirror window (xr mode: "
                  "the frame then goes to the headset on the GPU only, with no readback)")
      ->check(CLI::IsMember({"left", "both", "none"}))
      ->capture_default_str();
  cmd->add_option("--swapchain", o->swapchain,
                  "XR colour swapchain format: srgb (8-bit sRGB, else UNORM if that is all the runtime offers) "
                  "or unorm (8-bit UNORM only, which the compositor takes as linear)")
      ->check(CLI::IsMember({"srgb", "unorm"}))
      ->capture_default_str();
  cmd->add_option("--stats", o->stats, "Write one stats row per frame to this CSV file");
  addStreamFlags(*cmd, o->stream);
  cmd->add_flag("--validation", o->validation, "Enable the Vulkan validation layer (errors fail the command)");
  cmd->callback([o, &exit_code] {
    try {
      exit_code = runRun(*o);
    } catch (const VulkanError& e) {
      exit_code = fail(std::string("Vulkan: ") + e.what());
    }
  });
});

}  // namespace
}  // namespace volroam::app
