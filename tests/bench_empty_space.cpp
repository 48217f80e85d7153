// The empty-space boxes' CPU cost on the render thread (renderer/empty_space.h), old against new
// side by side: the full build (writeEmptySpaceBoxes, what every change of the empty cells cost
// before) and the update from the last frame's boxes (updateEmptySpaceBoxes), after the same cut
// changes, on synthetic grids like the ones in docs/BENCHMARKS.md (Table 4): cubic grids of G^3
// finest-brick cells, node cells drawn with probability p in the central half of x and y, the
// rest empty. A frame's cut change is M block changes (a split or collapse turns an aligned
// block of 1, 2 or 4 cells per axis into node cells or empty cells): half of them undo the last
// frame's changes, half change new blocks, so the grid stays near its density. "spread" draws the
// blocks anywhere in the central half, "local" within a 16^3 region (as when the viewer moves).
// Counters: the update's work (changed cells, cells in reach, boxes built anew and grown on) and
// the skip's efficiency, entry passes per ray of a CPU march over the grid (one pass per node
// cell, one per empty box crossed), with the chain of updated boxes against the full build's
// boxes for the same grid. Run: build-test/tests/bench_empty_space [--benchmark_format=json]
#include <benchmark/benchmark.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <chrono>
#include <random>
#include <thread>
#include <vector>

#include <glm/vec3.hpp>

#include "renderer/empty_space.h"
#include "shaders/gpu_shared.h"

namespace {

using volroam::EmptyBoxUpdate;
using volroam::gpu::kEmptyCell;

struct Block {
  int x, y, z, size;
};

class CutChanges {
 public:
  CutChanges(int g, double p, int m, bool local) : g_(g), m_(m), local_(local), rng_(std::uint32_t(g * 1000 + m)) {
    initial_.assign(std::size_t(g) * g * g, kEmptyCell);
    std::bernoulli_distribution node(p);
    for (int z = 0; z < g; ++z)
      for (int y = g / 4; y < g - g / 4; ++y)
        for (int x = g / 4; x < g - g / 4; ++x)
          if (node(rng_)) initial_[at(x, y, z)] = std::uint32_t(at(x, y, z));
    cells_ = initial_;
  }
  const std::vector<std::uint32_t>& cells() const { return cells_; }
  glm::u32vec3 grid() const { return glm::u32vec3(std::uint32_t(g_)); }

  // The next frame's grid: the last frame's blocks back as they were, M / 2 new blocks changed.
  void next() {
    for (const Block& b : changed_) set(b, false);
    changed_.clear();
    const int half = std::max(1, m_ / 2);
    int lo[3] = {g_ / 4, g_ / 4, 0}, hi[3] = {g_ - g_ / 4, g_ - g_ / 4, g_};
    if (local_) {
      for (int a = 0; a < 3; ++a) {
        const int c = std::uniform_int_distribution<int>(lo[a], hi[a] - 1)(rng_);
        lo[a] = std::max(lo[a], c - 8);
        hi[a] = std::min(hi[a], c + 8);
      }
    }
    for (int i = 0; i < half; ++i) {
      const int size = 1 << std::uniform_int_distribution<int>(0, 2)(rng_);
      Block b{0, 0, 0, size};
      int* p[3] = {&b.x, &b.y, &b.z};
      for (int a = 0; a < 3; ++a) *p[a] = std::uniform_int_distribution<int>(lo[a], hi[a] - 1)(rng_) / size * size;
      set(b, true);
      changed_.push_back(b);
    }
  }

 private:
  std::size_t at(int x, int y, int z) const { return (std::size_t(z) * g_ + std::size_t(y)) * g_ + std::size_t(x); }
  // Changed: the block all node cells if its first cell is empty in the initial grid, else all
  // empty; not changed: the initial grid's cells.
  void set(const Block& b, bool change) {
    const bool fill = initial_[at(b.x, b.y, b.z)] == kEmptyCell;
    for (int z = b.z; z < std::min(b.z + b.size, g_); ++z)
      for (int y = b.y; y < std::min(b.y + b.size, g_); ++y)
        for (int x = b.x; x < std::min(b.x + b.size, g_); ++x) {
          const std::size_t k = at(x, y, z);
          cells_[k] = !change ? initial_[k] : fill ? std::uint32_t(k) : kEmptyCell;
        }
  }
  int g_, m_;
  bool local_;
  std::mt19937 rng_;
  std::vector<std::uint32_t> initial_, cells_;
  std::vector<Block> changed_;
};

// Entry passes per ray of a march through the grid: a node cell is one pass, an empty cell's
// box is crossed in one pass (as the ray caster does, gpu_shared.h kEmptyCell). Rays from random
// points inside the grid in random directions, the same rays for every table.
double passesPerRay(const std::vector<std::uint32_t>& table, int g) {
  std::mt19937 rng(99);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  std::normal_distribution<double> dir(0.0, 1.0);
  const int rays = 2000;
  std::uint64_t passes = 0;
  for (int r = 0; r < rays; ++r) {
    std::array<double, 3> p{}, d{};
    for (int a = 0; a < 3; ++a) {
      p[a] = u(rng) * g;
      d[a] = dir(rng);
    }
    const double len = std::sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
    for (double& v : d) v /= len;
    for (;;) {
      std::array<int, 3> c{};
      for (int a = 0; a < 3; ++a) c[a] = static_cast<int>(std::floor(p[a]));
      if (c[0] < 0 || c[1] < 0 || c[2] < 0 || c[0] >= g || c[1] >= g || c[2] >= g) break;
      const std::uint32_t cell = table[(std::size_t(c[2]) * g + std::size_t(c[1])) * g + std::size_t(c[0])];
      std::array<double, 3> lo{}, hi{};
      for (int a = 0; a < 3; ++a) {
        lo[a] = c[a];
        hi[a] = c[a] + 1;
        if (cell >= kEmptyCell) {
          const std::uint32_t box = cell - kEmptyCell;
          lo[a] -= double(box >> (10 * a) & 31u);
          hi[a] += double(box >> (10 * a + 5) & 31u);
        }
      }
      double t = 1e30;
      for (int a = 0; a < 3; ++a) {
        if (d[a] > 1e-12) t = std::min(t, (hi[a] - p[a]) / d[a]);
        if (d[a] < -1e-12) t = std::min(t, (lo[a] - p[a]) / d[a]);
      }
      for (int a = 0; a < 3; ++a) p[a] += d[a] * (t + 1e-6);
      ++passes;
    }
  }
  return double(passes) / rays;
}

// Args: G, p in percent, M, local; the updater's also its rebuild budget (0: none).
void shapes(benchmark::internal::Benchmark* b, std::vector<std::int64_t> budgets) {
  for (std::int64_t budget : budgets) {
    for (int g : {19, 37, 74})
      for (int p : {1, 5, 20})
        for (int m : {8, 64}) b->Args({g, p, m, 0, budget});
    for (int g : {19, 37, 74}) b->Args({g, 5, 64, 1, budget});
  }
  b->ArgNames({"G", "p%", "M", "local", "budget"});
  b->Unit(benchmark::kMillisecond);
}
void args(benchmark::internal::Benchmark* b) { shapes(b, {0}); }
void updaterArgs(benchmark::internal::Benchmark* b) { shapes(b, {0, 4096}); }  // 4096: the renderer's

void BM_FullBuild(benchmark::State& state) {
  CutChanges changes(int(state.range(0)), double(state.range(1)) / 100.0, int(state.range(2)), state.range(3) != 0);
  std::vector<std::uint32_t> table;
  for (auto _ : state) {
    state.PauseTiming();
    changes.next();
    table = changes.cells();
    state.ResumeTiming();
    volroam::writeEmptySpaceBoxes(table, changes.grid());
    benchmark::DoNotOptimize(table.data());
  }
  state.counters["passes/ray"] = passesPerRay(table, int(state.range(0)));
}

void BM_Update(benchmark::State& state) {
  const int g = int(state.range(0));
  CutChanges changes(g, double(state.range(1)) / 100.0, int(state.range(2)), state.range(3) != 0);
  std::vector<std::uint32_t> base = changes.cells(), table;
  volroam::writeEmptySpaceBoxes(base, changes.grid());
  double changed = 0, reach = 0, rebuilt = 0, regrown = 0;
  for (auto _ : state) {
    state.PauseTiming();
    changes.next();
    table = changes.cells();
    state.ResumeTiming();
    const EmptyBoxUpdate u = volroam::updateEmptySpaceBoxes(table, changes.grid(), base);
    benchmark::DoNotOptimize(table.data());
    state.PauseTiming();
    changed += double(u.changed);
    reach += double(u.reach);
    rebuilt += double(u.rebuilt);
    regrown += double(u.regrown);
    std::swap(base, table);
    state.ResumeTiming();
  }
  const double frames = double(state.iterations());
  state.counters["changed"] = changed / frames;
  state.counters["reach%"] = 100.0 * reach / frames / double(std::size_t(g) * g * g);
  state.counters["rebuilt"] = rebuilt / frames;
  state.counters["regrown"] = regrown / frames;
  // The skip's efficiency after this chain of updates, against a full build of the same grid.
  std::vector<std::uint32_t> full = changes.cells();
  volroam::writeEmptySpaceBoxes(full, changes.grid());
  const double mine = passesPerRay(base, g), theirs = passesPerRay(full, g);
  state.counters["passes/ray"] = mine;
  state.counters["vs_full"] = mine / theirs;
}

// What the renderer runs (EmptyBoxUpdater): the update without `maximal`, with a rebuild budget
// or none, and G / 32 slices (at least one) a frame grown back to maximal; the boxes at the end
// compared with the full build's.
void BM_Updater(benchmark::State& state) {
  const int g = int(state.range(0));
  CutChanges changes(g, double(state.range(1)) / 100.0, int(state.range(2)), state.range(3) != 0);
  std::vector<std::uint32_t> base = changes.cells(), table;
  volroam::writeEmptySpaceBoxes(base, changes.grid());
  const std::size_t budget = state.range(4) > 0 ? std::size_t(state.range(4)) : SIZE_MAX;
  volroam::EmptyBoxUpdater updater(0, budget);  // as the renderer: G / 32 slices a frame
  double changed = 0, reach = 0, blocked = 0, cut = 0, refreshed = 0;
  for (auto _ : state) {
    state.PauseTiming();
    changes.next();
    table = changes.cells();
    state.ResumeTiming();
    const EmptyBoxUpdate u = updater.update(table, changes.grid(), base);
    benchmark::DoNotOptimize(table.data());
    state.PauseTiming();
    changed += double(u.changed);
    reach += double(u.reach);
    blocked += double(u.blocked);
    cut += double(u.cut);
    refreshed += double(u.refreshed);
    std::swap(base, table);
    state.ResumeTiming();
  }
  const double frames = double(state.iterations());
  state.counters["changed"] = changed / frames;
  state.counters["reach%"] = 100.0 * reach / frames / double(std::size_t(g) * g * g);
  state.counters["blocked"] = blocked / frames;
  state.counters["cut"] = cut / frames;
  state.counters["refreshed"] = refreshed / frames;
  std::vector<std::uint32_t> full = changes.cells();
  volroam::writeEmptySpaceBoxes(full, changes.grid());
  const double mine = passesPerRay(base, g), theirs = passesPerRay(full, g);
  state.counters["passes/ray"] = mine;
  state.counters["vs_full"] = mine / theirs;
}

// The render thread's share per changing frame, the two ways side by side (arg "worker"): 0, the
// renderer's EmptyBoxUpdater (budget 4096) on the render thread; 1, checkEmptySpaceBoxes on the
// render thread against the newest boxes of an EmptyBoxWorker (budget 4096) on its own thread,
// the frame's grid handed to it. The CPU column is the benchmark thread's own CPU time (the
// worker's is not in it). Frames are paced at 90 Hz (the rest of each 11.1 ms frame sleeps,
// untimed) so that the worker lags by what its update costs, as it would in the VR loop. The
// passes per ray against the full build's boxes of the same grid are averaged over every 4th
// frame while the cut changes; "quiet_vs_full" (worker only): after the changes stop and the
// worker's sweep is done, one more frame's boxes.
void BM_RenderThread(benchmark::State& state) {
  const int g = int(state.range(0));
  CutChanges changes(g, double(state.range(1)) / 100.0, int(state.range(2)), state.range(3) != 0);
  const bool worker = state.range(4) != 0;
  std::vector<std::uint32_t> base = changes.cells(), table, taken;
  volroam::writeEmptySpaceBoxes(base, changes.grid());
  volroam::EmptyBoxUpdater updater(0, 4096);
  volroam::EmptyBoxWorker boxes(4096);
  boxes.submit(changes.cells(), changes.grid());
  boxes.waitIdle();
  double shrunk = 0, results = 0, ratio = 0, samples = 0;
  std::uint64_t frame = 0;
  const auto period = std::chrono::microseconds(11111);
  auto start = std::chrono::steady_clock::now();
  for (auto _ : state) {
    state.PauseTiming();
    std::this_thread::sleep_until(start + period);
    start = std::chrono::steady_clock::now();
    changes.next();
    table = changes.cells();
    state.ResumeTiming();
    if (worker) {
      if (boxes.take(taken)) {
        base.swap(taken);
        results += 1;
      }
      const EmptyBoxUpdate u = volroam::checkEmptySpaceBoxes(table, changes.grid(), base);
      boxes.submit(changes.cells(), changes.grid());
      shrunk += double(u.blocked + u.rebuilt);
    } else {
      updater.update(table, changes.grid(), base);
    }
    benchmark::DoNotOptimize(table.data());
    state.PauseTiming();
    std::swap(base, table);
    if (frame++ % 4 == 0) {
      std::vector<std::uint32_t> full = changes.cells();
      volroam::writeEmptySpaceBoxes(full, changes.grid());
      ratio += passesPerRay(base, g) / passesPerRay(full, g);
      samples += 1;
    }
    state.ResumeTiming();
  }
  const double frames = double(state.iterations());
  state.counters["vs_full"] = ratio / std::max(samples, 1.0);
  if (worker) {
    state.counters["shrunk"] = shrunk / frames;
    state.counters["results/frame"] = results / frames;
    boxes.waitIdle();
    if (boxes.take(taken)) base.swap(taken);
    table = changes.cells();
    volroam::checkEmptySpaceBoxes(table, changes.grid(), base);
    std::vector<std::uint32_t> full = changes.cells();
    volroam::writeEmptySpaceBoxes(full, changes.grid());
    state.counters["quiet_vs_full"] = passesPerRay(table, g) / passesPerRay(full, g);
  }
}
void renderThreadArgs(benchmark::internal::Benchmark* b) {
  for (int g : {37, 74})
    for (int p : {1, 5, 20})
      for (int local : {0, 1})
        for (int worker : {0, 1}) b->Args({g, p, 64, local, worker});
  b->ArgNames({"G", "p%", "M", "local", "worker"});
  b->Unit(benchmark::kMillisecond);
}

BENCHMARK(BM_FullBuild)->Apply(args);
BENCHMARK(BM_Update)->Apply(args);
BENCHMARK(BM_Updater)->Apply(updaterArgs);
BENCHMARK(BM_RenderThread)->Apply(renderThreadArgs);

}  // namespace

BENCHMARK_MAIN();
