// The occupied box's CPU cost per staged brick (renderer/ray_caster.h, occupiedBox), and what it
// costs the render thread per frame.
// occupiedBoxPerBrick: synthetic bricks of b^3 16-bit samples like a vessel tree's: a background
// with noise and a few tubes of contrast through it, under a TF of 4096 texels opaque only over
// the tubes' value band (as the angiogram's). Each iteration computes the box of one brick
// (cycling over 64 of them).
// renderThreadPerFrame/worker:0|1 (needs a Vulkan device, lavapipe will do): a Renderer over the
// angiogram at 256^3 in bricks of 32^3 (store built once under the temp dir) with the angio TF,
// N = 256, and a cut of finest bricks that moves by M = 32 bricks a frame, so every frame uploads
// 32 bricks of 32^3; frames pipelined two deep as the app runs them, 64 x 64 pixels per eye. The
// boxes computed as bricks are staged (worker:0, as the renderer did before the atlas's worker)
// or on the atlas's worker thread (worker:1). CPU time is the benchmark thread's (the render
// thread's: Google Benchmark's default clock), per frame; counters from FrameStats: the render
// thread's CPU time in submit() and in the atlas's part of it, the boxes pending per frame (and of
// them those waiting for room in the worker's queue), the frames until a box arrived (mean, most),
// and the boxes computed at staging.
// Run: build-test/tests/bench_occupied_box [--benchmark_format=json]; side by side:
//   --benchmark_filter=renderThread --benchmark_repetitions=5 --benchmark_enable_random_interleaving=true
#include <benchmark/benchmark.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <optional>
#include <random>
#include <string>
#include <vector>

#include <glm/vec2.hpp>
#include <glm/vec3.hpp>

#include "renderer/context.h"
#include "renderer/ray_caster.h"
#include "shaders/gpu_shared.h"
#include "volume/brick_builder.h"
#include "volume/brick_store.h"
#include "volume/transfer_function.h"
#include "volume/volume_source.h"

namespace {

using volroam::Scalar;

std::vector<std::vector<Scalar>> makeBricks(std::uint32_t b, int count) {
  std::mt19937 rng(b);
  std::normal_distribution<float> noise(0.0f, 0.02f);
  std::uniform_real_distribution<float> coord(0.0f, float(b));
  std::vector<std::vector<Scalar>> bricks;
  for (int k = 0; k < count; ++k) {
    // A tube along a random direction through a random point, radius 1.5-4 samples.
    const glm::vec3 p(coord(rng), coord(rng), coord(rng));
    const glm::vec3 d = glm::normalize(glm::vec3(coord(rng), coord(rng), coord(rng)) - glm::vec3(float(b) / 2.0f));
    const float radius = 1.5f + 2.5f * coord(rng) / float(b);
    std::vector<Scalar> s(std::size_t(b) * b * b);
    for (std::uint32_t z = 0; z < b; ++z)
      for (std::uint32_t y = 0; y < b; ++y)
        for (std::uint32_t x = 0; x < b; ++x) {
          const glm::vec3 q = glm::vec3(x, y, z) - p;
          const float dist = glm::length(q - glm::dot(q, d) * d);
          const float v = 0.2f + noise(rng) + (k % 4 == 3 ? 0.0f : 0.6f * std::exp(-dist * dist / (radius * radius)));
          s[(std::size_t(z) * b + y) * b + x] = Scalar(std::clamp(v, 0.0f, 1.0f) * 65535.0f);
        }
    bricks.push_back(std::move(s));
  }
  return bricks;
}

void occupiedBoxPerBrick(benchmark::State& state) {
  const auto b = static_cast<std::uint32_t>(state.range(0));
  const auto bricks = makeBricks(b, 64);
  // 4096 texels over [0, 1], opaque from 0.45 up (the tubes' values; every fourth brick has none).
  const std::uint32_t n = 4096;
  std::vector<std::uint32_t> prefix(n + 1, 0);
  for (std::uint32_t i = 0; i < n; ++i) prefix[i + 1] = prefix[i] + (i >= n * 45 / 100 ? 1 : 0);
  std::size_t k = 0, occupied = 0;
  for (auto _ : state) {
    const std::uint64_t box = volroam::occupiedBox(bricks[k % bricks.size()].data(), b, prefix, glm::vec2(0.0f, 1.0f));
    benchmark::DoNotOptimize(box);
    occupied += box != volroam::gpu::kOccupiedNone;
    ++k;
  }
  state.counters["occupied share"] = double(occupied) / double(k);
  state.counters["samples/s"] = benchmark::Counter(double(k) * b * b * b, benchmark::Counter::kIsRate);
}
BENCHMARK(occupiedBoxPerBrick)->Arg(16)->Arg(32)->Unit(benchmark::kMicrosecond);

// What the render-thread benchmark draws: made once, on first use.
struct GpuScene {
  std::unique_ptr<volroam::Context> ctx;
  std::unique_ptr<volroam::BrickStore> store;
  std::optional<volroam::TransferFunction> tf;
  std::vector<std::uint32_t> finest;  // the finest level's node ids
  std::string error;
};

// An empty string, or what is missing.
std::string loadGpuScene(GpuScene& g) {
  auto ctx = volroam::Context::create({.validation = false});
  if (!ctx) return "no Vulkan device: " + ctx.error().message;
  g.ctx = std::move(ctx).value();
  const auto file = std::filesystem::temp_directory_path() / "volroam-bench-occupied-box-angio-256-b32.vrs";
  if (!std::filesystem::exists(file) || !volroam::BrickStore::open(file)) {
    auto source = volroam::openVolume("angio:256");
    if (!source) return source.error().message;
    auto built = volroam::buildBrickStore(**source, file, {.brick_size = 32});
    if (!built) return built.error().message;
  }
  auto store = volroam::BrickStore::open(file);
  if (!store) return store.error().message;
  g.store = std::move(store).value();
  auto tf = volroam::TransferFunction::load(std::string(VOLROAM_SOURCE_DIR) + "/scenes/tf/angio.json");
  if (!tf) return tf.error().message;
  g.tf = std::move(tf).value();
  const volroam::OctreeLayout& layout = g.store->layout();
  for (std::uint32_t id = layout.levelBegin(layout.finest()); id < layout.levelBegin(layout.finest() + 1); ++id)
    g.finest.push_back(id);
  return {};
}

const GpuScene& gpuScene() {
  static GpuScene scene;
  static const bool loaded = [] {
    scene.error = loadGpuScene(scene);
    return true;
  }();
  (void)loaded;
  return scene;
}

void renderThreadPerFrame(benchmark::State& state) {
  const GpuScene& g = gpuScene();
  if (!g.error.empty()) return state.SkipWithError(g.error.c_str());
  const std::uint32_t n = 256, m = 32;
  if (g.finest.size() < n + m) return state.SkipWithError("the store has too few finest bricks");
  auto created = volroam::Renderer::create(
      *g.ctx, *g.store, *g.tf,
      {.width = 64, .height = 64, .atlas = {.max_bricks = n, .max_uploads = m, .summary_worker = state.range(0) != 0}});
  if (!created) return state.SkipWithError(created.error().message.c_str());
  volroam::Renderer& r = **created;
  const glm::dquat tilt = glm::angleAxis(0.15, glm::normalize(glm::dvec3(1.0, 1.0, 0.0)));
  const volroam::StereoView view = volroam::stereoView({tilt * glm::dvec3(0.0, 0.0, 1.3), tilt}, 1.0);
  std::vector<std::uint32_t> cut;
  // Frame f's cut: the n finest bricks from f * m on (cyclic), each frame m new ones; the first
  // n / m frames fill the atlas m bricks a frame (not timed).
  const auto submit = [&](std::uint64_t f, std::uint32_t size) {
    cut.resize(size);
    for (std::uint32_t i = 0; i < size; ++i) cut[i] = g.finest[(f * m + i) % g.finest.size()];
    return r.submit({.cut = cut, .view = view, .settings = {.base_step = 0.5f}});
  };
  for (std::uint32_t size = m; size <= n; size += m) {
    auto frame = submit(0, size);
    if (!frame) return state.SkipWithError(frame.error().message.c_str());
    (void)r.wait(*frame);
  }
  double submit_ms = 0, atlas_ms = 0, pending = 0, uploads = 0;
  double deferred = 0;
  std::uint64_t frames = 0, applied = 0, box_frames = 0, inline_boxes = 0;
  std::uint32_t box_frames_max = 0;
  const auto count = [&](const volroam::FrameStats& st) {
    ++frames;
    submit_ms += st.submit_cpu_ms;
    atlas_ms += st.atlas_cpu_ms;
    pending += st.boxes_pending;
    uploads += st.uploads;
    applied += st.boxes_applied;
    box_frames += st.box_frames_sum;
    box_frames_max = std::max(box_frames_max, st.box_frames_max);
    inline_boxes += st.boxes_inline;
    deferred += st.boxes_deferred;
  };
  std::optional<std::uint64_t> previous;
  std::uint64_t f = 1;
  for (auto _ : state) {
    auto frame = submit(f++, n);
    if (!frame) return state.SkipWithError(frame.error().message.c_str());
    if (previous) count(r.wait(*previous).stats);
    previous = *frame;
  }
  if (previous) count(r.wait(*previous).stats);
  const double k = double(std::max<std::uint64_t>(frames, 1));
  state.counters["submit CPU ms"] = submit_ms / k;
  state.counters["atlas CPU ms"] = atlas_ms / k;
  state.counters["uploads"] = uploads / k;
  state.counters["pending"] = pending / k;
  state.counters["box frames"] = applied ? double(box_frames) / double(applied) : 0.0;
  state.counters["box frames max"] = box_frames_max;
  state.counters["inline"] = double(inline_boxes) / k;
  state.counters["deferred"] = deferred / k;
}
BENCHMARK(renderThreadPerFrame)->ArgName("worker")->Arg(0)->Arg(1)->Iterations(200)->Unit(benchmark::kMillisecond);

}  // namespace

BENCHMARK_MAIN();
