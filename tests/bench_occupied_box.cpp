// The occupied box's CPU cost per staged brick (renderer/ray_caster.h, occupiedBox: the brick
// atlas computes it on the render thread for every brick it uploads, up to M a frame). Synthetic
// bricks of b^3 16-bit samples like a vessel tree's: a background with noise and a few tubes of
// contrast through it, under a TF of 4096 texels opaque only over the tubes' value band (as the
// angiogram's). Each iteration computes the box of one brick (cycling over 64 of them).
// Run: build-test/tests/bench_occupied_box [--benchmark_format=json]
#include <benchmark/benchmark.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <random>
#include <vector>

#include <glm/vec2.hpp>
#include <glm/vec3.hpp>

#include "renderer/ray_caster.h"
#include "shaders/gpu_shared.h"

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

}  // namespace

BENCHMARK_MAIN();
