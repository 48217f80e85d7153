// The empty-space boxes' update across cut changes (renderer/empty_space.h) against brute force:
// CPU only, no Vulkan. The full build's own test is EmptySpaceBoxes.AreEmptyMaximalAndHoldTheChessboardCube
// (test_render.cpp); the frames drawn with updated boxes are tested in test_render.cpp as well.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdint>
#include <random>
#include <string>
#include <vector>

#include <glm/vec3.hpp>

#include "renderer/empty_space.h"
#include "shaders/gpu_shared.h"

namespace volroam::test {
namespace {

// A grid of node indices (0, 1, ...) and kEmptyCell: no boxes yet.
struct Grid {
  glm::u32vec3 n;
  std::vector<std::uint32_t> cells;
  std::size_t at(int x, int y, int z) const { return (std::size_t(z) * n.y + std::size_t(y)) * n.x + std::size_t(x); }
};

Grid randomGrid(glm::u32vec3 n, double density, std::mt19937& rng) {
  Grid g{n, std::vector<std::uint32_t>(std::size_t(n.x) * n.y * n.z, gpu::kEmptyCell)};
  std::bernoulli_distribution node(density);
  std::uint32_t nodes = 0;
  for (std::uint32_t& c : g.cells)
    if (node(rng)) c = nodes++;
  return g;
}

// What a cut change does to the grid: a split or collapse turns an aligned block of cells (one
// node's cells, 1, 2 or 4 per axis) into node cells or empty cells (its transparent children).
void changeBlocks(Grid& g, int count, std::mt19937& rng) {
  for (int i = 0; i < count; ++i) {
    const int size = 1 << std::uniform_int_distribution<int>(0, 2)(rng);
    const bool fill = std::bernoulli_distribution(0.5)(rng);
    glm::ivec3 lo;
    for (int a = 0; a < 3; ++a) lo[a] = std::uniform_int_distribution<int>(0, int(g.n[a]) - 1)(rng) / size * size;
    for (int z = lo.z; z < std::min(lo.z + size, int(g.n.z)); ++z)
      for (int y = lo.y; y < std::min(lo.y + size, int(g.n.y)); ++y)
        for (int x = lo.x; x < std::min(lo.x + size, int(g.n.x)); ++x)
          g.cells[g.at(x, y, z)] = fill ? std::uint32_t(g.at(x, y, z)) : gpu::kEmptyCell;
  }
}

// Every node cell unchanged, every empty cell's box inside the grid, around the cell, free of
// node cells and (if `maximal`) maximal (each side at the grid's edge, at kEmptyBoxMax, or blocked by a node cell
// one step further): the ray caster's contract. Brute force over the box and its faces.
void expectValidBoxes(const Grid& g, const std::vector<std::uint32_t>& boxes, const std::string& where,
                      bool maximal = true) {
  ASSERT_EQ(boxes.size(), g.cells.size()) << where;
  const glm::ivec3 n(g.n);
  const auto nodeIn = [&](glm::ivec3 lo, glm::ivec3 hi) {  // inclusive
    for (int z = lo.z; z <= hi.z; ++z)
      for (int y = lo.y; y <= hi.y; ++y)
        for (int x = lo.x; x <= hi.x; ++x)
          if (g.cells[g.at(x, y, z)] != gpu::kEmptyCell) return true;
    return false;
  };
  const int cap = static_cast<int>(gpu::kEmptyBoxMax);
  for (int z = 0; z < n.z; ++z)
    for (int y = 0; y < n.y; ++y)
      for (int x = 0; x < n.x; ++x) {
        const std::size_t k = g.at(x, y, z);
        const std::string what = where + ", cell " + std::to_string(x) + "," + std::to_string(y) + "," + std::to_string(z);
        if (g.cells[k] != gpu::kEmptyCell) {
          ASSERT_EQ(boxes[k], g.cells[k]) << what;
          continue;
        }
        ASSERT_GE(boxes[k], gpu::kEmptyCell) << what;
        const std::uint32_t box = boxes[k] - gpu::kEmptyCell;
        ASSERT_LT(box, 1u << 30) << what;
        const glm::ivec3 c(x, y, z);
        glm::ivec3 lo, hi;
        for (int a = 0; a < 3; ++a) {
          lo[a] = c[a] - int(box >> (10 * a) & 31u);
          hi[a] = c[a] + int(box >> (10 * a + 5) & 31u);
        }
        ASSERT_TRUE(glm::all(glm::greaterThanEqual(lo, glm::ivec3(0))) && glm::all(glm::lessThan(hi, n))) << what;
        ASSERT_FALSE(nodeIn(lo, hi)) << what << ": the box holds a node cell";
        for (int a = 0; a < 3 && maximal; ++a) {
          glm::ivec3 lo2 = lo, hi2 = hi;
          --lo2[a];
          ++hi2[a];
          const bool lo_stuck = lo[a] == 0 || c[a] - lo[a] == cap || nodeIn(lo2, hi);
          const bool hi_stuck = hi[a] == n[a] - 1 || hi[a] - c[a] == cap || nodeIn(lo, hi2);
          EXPECT_TRUE(lo_stuck && hi_stuck) << what << ": the box could grow along axis " << a;
        }
      }
}

std::vector<std::uint32_t> fullBuild(const Grid& g) {
  std::vector<std::uint32_t> boxes = g.cells;
  writeEmptySpaceBoxes(boxes, g.n);
  return boxes;
}

// Chains of cut changes, each grid's boxes updated from the previous grid's updated boxes (so
// that whatever an update leaves behind is the next one's base): every box empty and maximal
// after every change, on grids of several shapes (one longer than kEmptyBoxMax + 1 on two axes,
// so some changes are out of reach of some cells) and densities, with few and many changes.
TEST(EmptySpaceUpdate, BoxesStayEmptyAndMaximalAcrossRandomCutChanges) {
  std::mt19937 rng(7);
  const glm::u32vec3 shapes[] = {{1, 1, 1}, {6, 1, 3}, {9, 4, 6}, {12, 12, 12}, {70, 5, 40}};
  std::size_t regrown = 0, blocked = 0, newly_empty = 0, kept_in_reach = 0, out_of_reach = 0;
  for (const glm::u32vec3 shape : shapes)
    for (double density : {0.0, 0.05, 0.3})
      for (int changes : {1, 8}) {
        Grid g = randomGrid(shape, density, rng);
        std::vector<std::uint32_t> boxes = fullBuild(g);
        for (int step = 0; step < 6; ++step) {
          changeBlocks(g, changes, rng);
          std::vector<std::uint32_t> next = g.cells;
          const EmptyBoxUpdate u = updateEmptySpaceBoxes(next, g.n, boxes);
          const std::string where = std::to_string(shape.x) + "x" + std::to_string(shape.y) + "x" +
                                    std::to_string(shape.z) + ", density " + std::to_string(density) + ", " +
                                    std::to_string(changes) + " changes, step " + std::to_string(step);
          EXPECT_FALSE(u.full) << where;
          expectValidBoxes(g, next, where);
          if (HasFatalFailure()) return;
          const std::size_t empties = std::size_t(std::count(g.cells.begin(), g.cells.end(), gpu::kEmptyCell));
          EXPECT_EQ(u.kept + u.regrown + u.rebuilt, empties) << where;
          EXPECT_LE(u.reach, g.cells.size()) << where;
          EXPECT_LE(u.regrown + u.blocked, u.checked) << where;
          EXPECT_LE(u.blocked, u.rebuilt) << where;
          regrown += u.regrown;
          blocked += u.blocked;
          newly_empty += u.rebuilt - u.blocked;
          kept_in_reach += u.checked - u.regrown - u.blocked;
          out_of_reach += g.cells.size() - u.reach;
          boxes = std::move(next);
        }
      }
  // Each path of the update ran (else this test would not test it).
  EXPECT_GT(regrown, 0u);
  EXPECT_GT(blocked, 0u);
  EXPECT_GT(newly_empty, 0u);
  EXPECT_GT(kept_in_reach, 0u);
  EXPECT_GT(out_of_reach, 0u);
}

// What the renderer runs: updates that leave boxes beside new empty cells as they were and cut
// blocked boxes beyond a small rebuild budget down to cubes (not maximal), a few slices a frame
// grown back. Every box empty after every change; once the sweep that follows the last change
// has passed, every box maximal again, within one sweep of the grid (slices / frame).
TEST(EmptySpaceUpdate, TheUpdaterKeepsBoxesEmptyAndSweepsThemBackToMaximal) {
  std::mt19937 rng(13);
  std::size_t cut = 0, refreshed = 0;
  for (const glm::u32vec3 shape : {glm::u32vec3{9, 4, 6}, glm::u32vec3{14, 12, 13}, glm::u32vec3{50, 6, 41}})
    for (double density : {0.02, 0.2}) {
      const std::string where = std::to_string(shape.x) + "x" + std::to_string(shape.y) + "x" +
                                std::to_string(shape.z) + ", density " + std::to_string(density);
      Grid g = randomGrid(shape, density, rng);
      EmptyBoxUpdater updater(2, 3);
      std::vector<std::uint32_t> boxes = g.cells;
      EXPECT_TRUE(updater.update(boxes, g.n, {}).full) << where;
      EXPECT_FALSE(updater.sweeping()) << where;
      for (int step = 0; step < 6; ++step) {
        changeBlocks(g, 6, rng);
        std::vector<std::uint32_t> next = g.cells;
        const EmptyBoxUpdate u = updater.update(next, g.n, boxes);
        expectValidBoxes(g, next, where + ", change " + std::to_string(step), /*maximal=*/false);
        if (HasFatalFailure()) return;
        EXPECT_LE(u.blocked - u.cut, 3u) << where << ": the rebuild budget";
        cut += u.cut;
        refreshed += u.refreshed;
        boxes = std::move(next);
      }
      // One sweep of two slices a frame (one at the grid's end), the last change's frame included.
      const std::uint32_t frames = shape.z / 2 + 1;
      EXPECT_TRUE(updater.sweeping()) << where;
      for (std::uint32_t f = 0; f < frames && updater.sweeping(); ++f) {
        std::vector<std::uint32_t> next = g.cells;
        const EmptyBoxUpdate u = updater.update(next, g.n, boxes);
        EXPECT_EQ(u.changed, 0u) << where;
        refreshed += u.refreshed;
        boxes = std::move(next);
      }
      EXPECT_FALSE(updater.sweeping()) << where;
      expectValidBoxes(g, boxes, where + ", after the sweep");
      // Up to the maximal update's grid size: maximal at once, no sweep.
      EmptyBoxUpdater small(2, 3, g.cells.size());
      changeBlocks(g, 6, rng);
      std::vector<std::uint32_t> next = g.cells;
      small.update(next, g.n, boxes);
      EXPECT_FALSE(small.sweeping()) << where;
      expectValidBoxes(g, next, where + ", maximal update");
    }
  EXPECT_GT(cut, 0u) << "no box was cut to a cube: the budget was not tested";
  EXPECT_GT(refreshed, 0u);
}

// Where the update cannot reuse anything it is the full build, box for box: from a base whose
// cells are all node cells every empty cell is built anew (the bisected cube is the full build's
// chessboard cube), and without a base (another size) it runs the full build. With no change it
// returns the base's boxes.
TEST(EmptySpaceUpdate, IsTheFullBuildWithoutABaseAndTheBaseWithoutAChange) {
  std::mt19937 rng(11);
  for (const glm::u32vec3 shape : {glm::u32vec3{1, 1, 1}, glm::u32vec3{9, 4, 6}, glm::u32vec3{40, 3, 35}})
    for (double density : {0.0, 0.02, 0.2}) {
      const Grid g = randomGrid(shape, density, rng);
      const std::string where = std::to_string(shape.x) + "x" + std::to_string(shape.y) + "x" +
                                std::to_string(shape.z) + ", density " + std::to_string(density);
      const std::vector<std::uint32_t> full = fullBuild(g);
      std::vector<std::uint32_t> all_nodes(g.cells.size());
      for (std::size_t k = 0; k < all_nodes.size(); ++k) all_nodes[k] = std::uint32_t(k);
      std::vector<std::uint32_t> from_nodes = g.cells;
      const EmptyBoxUpdate u = updateEmptySpaceBoxes(from_nodes, g.n, all_nodes);
      EXPECT_EQ(from_nodes, full) << where;
      EXPECT_EQ(u.kept, 0u) << where;
      std::vector<std::uint32_t> no_base = g.cells;
      EXPECT_TRUE(updateEmptySpaceBoxes(no_base, g.n, {}).full) << where;
      EXPECT_EQ(no_base, full) << where;
      std::vector<std::uint32_t> same = g.cells;
      const EmptyBoxUpdate s = updateEmptySpaceBoxes(same, g.n, full);
      EXPECT_EQ(same, full) << where;
      EXPECT_EQ(s.changed, 0u) << where;
    }
}

// A change touches only the boxes within reach (kEmptyBoxMax + 1 cells on every axis): on a grid
// longer than that, one cell made a node cell at one end leaves every box at the other end as it
// was, and the boxes it blocks are built anew around it.
TEST(EmptySpaceUpdate, ChangesReachOnlyNearbyBoxes) {
  const glm::u32vec3 n{80, 3, 3};
  Grid g{n, std::vector<std::uint32_t>(std::size_t(n.x) * n.y * n.z, gpu::kEmptyCell)};
  const std::vector<std::uint32_t> base = fullBuild(g);
  g.cells[g.at(2, 1, 1)] = 0;
  std::vector<std::uint32_t> next = g.cells;
  const EmptyBoxUpdate u = updateEmptySpaceBoxes(next, n, base);
  expectValidBoxes(g, next, "one node cell");
  const int reach = 2 + int(gpu::kEmptyBoxMax) + 1;
  for (int z = 0; z < 3; ++z)
    for (int y = 0; y < 3; ++y)
      for (int x = reach + 1; x < int(n.x); ++x) EXPECT_EQ(next[g.at(x, y, z)], base[g.at(x, y, z)]) << x;
  EXPECT_EQ(u.changed, 1u);
  EXPECT_EQ(u.reach, std::size_t(reach + 1) * 9);
  EXPECT_GT(u.rebuilt, 0u);
}

// Empty cells of `g` whose box in `boxes` (written for another grid) holds a node cell of `g`:
// what a stale result would get wrong if it were used as it is. Brute force.
std::size_t staleBoxes(const Grid& g, const std::vector<std::uint32_t>& boxes) {
  std::size_t stale = 0;
  for (int z = 0; z < int(g.n.z); ++z)
    for (int y = 0; y < int(g.n.y); ++y)
      for (int x = 0; x < int(g.n.x); ++x) {
        const std::uint32_t b = boxes[g.at(x, y, z)];
        if (g.cells[g.at(x, y, z)] != gpu::kEmptyCell || b < gpu::kEmptyCell) continue;
        const std::uint32_t box = b - gpu::kEmptyCell;
        bool hit = false;
        for (int k = z - int(box >> 20 & 31u); k <= z + int(box >> 25 & 31u) && !hit; ++k)
          for (int j = y - int(box >> 10 & 31u); j <= y + int(box >> 15 & 31u) && !hit; ++j)
            for (int i = x - int(box & 31u); i <= x + int(box >> 5 & 31u) && !hit; ++i)
              hit = g.cells[g.at(i, j, k)] != gpu::kEmptyCell;
        stale += hit ? 1u : 0u;
      }
  return stale;
}

// The render thread's check (checkEmptySpaceBoxes) against bases up to 5 grids old, as a worker's
// late result is: every box empty after every change, on grids of several shapes (one longer than
// kEmptyBoxMax + 1 on two axes) and densities. The bases hold boxes that the new grid's node cells
// block (counted by brute force, so the check had something to reject), and the check keeps boxes too.
TEST(EmptySpaceCheck, BoxesStayEmptyAgainstStaleBases) {
  std::mt19937 rng(17);
  std::size_t stale = 0, shrunk = 0, kept = 0, newly_empty = 0;
  for (const glm::u32vec3 shape : {glm::u32vec3{1, 1, 1}, glm::u32vec3{9, 4, 6}, glm::u32vec3{14, 12, 13},
                                   glm::u32vec3{70, 5, 40}})
    for (double density : {0.0, 0.05, 0.3})
      for (int changes : {1, 8}) {
        Grid g = randomGrid(shape, density, rng);
        std::vector<std::vector<std::uint32_t>> history = {fullBuild(g)};  // each grid's full build
        std::vector<std::uint32_t> last = history.back();                  // the last frame's checked boxes
        for (int step = 0; step < 8; ++step) {
          changeBlocks(g, changes, rng);
          const std::string where = std::to_string(shape.x) + "x" + std::to_string(shape.y) + "x" +
                                    std::to_string(shape.z) + ", density " + std::to_string(density) + ", " +
                                    std::to_string(changes) + " changes, step " + std::to_string(step);
          // Odd steps: the last frame's checked boxes; even ones: a result 1-5 grids old.
          const std::size_t age = std::min<std::size_t>(history.size(), 1 + std::size_t(step) % 5);
          const std::vector<std::uint32_t>& base = step % 2 ? last : history[history.size() - age];
          stale += staleBoxes(g, base);
          std::vector<std::uint32_t> next = g.cells;
          const EmptyBoxUpdate u = checkEmptySpaceBoxes(next, g.n, base);
          expectValidBoxes(g, next, where, /*maximal=*/false);
          if (HasFatalFailure()) return;
          const std::size_t empties = std::size_t(std::count(g.cells.begin(), g.cells.end(), gpu::kEmptyCell));
          EXPECT_EQ(u.kept + u.blocked + u.rebuilt, empties) << where;
          shrunk += u.blocked;
          newly_empty += u.rebuilt;
          kept += u.kept;
          last = std::move(next);
          history.push_back(fullBuild(g));
        }
      }
  EXPECT_GT(stale, 0u) << "no base box was blocked: the check was not tested";
  EXPECT_GT(shrunk, 0u);
  EXPECT_GT(newly_empty, 0u);
  EXPECT_GT(kept, 0u);
  // Another size or no base: every empty cell its own cell.
  Grid g = randomGrid({5, 6, 7}, 0.1, rng);
  std::vector<std::uint32_t> next = g.cells;
  checkEmptySpaceBoxes(next, g.n, {});
  EXPECT_EQ(next, g.cells);
}

// The worker path as the renderer would run it: each frame takes the worker's newest boxes (for
// whichever older grid it finished last), checks them against the frame's grid and hands the
// grid over, not waiting for it (every 8th frame waits for the worker, so that results come).
// Every frame's boxes empty; results arrive late (some frames
// take none, and some taken are for an older grid than the frame's, with boxes that grid's node
// cells block); once the worker is idle (its sweep done), its boxes for the last grid are maximal.
TEST(EmptySpaceCheck, TheWorkersLateBoxesAreCheckedAndEndMaximal) {
  std::mt19937 rng(19);
  for (const glm::u32vec3 shape : {glm::u32vec3{14, 12, 13}, glm::u32vec3{50, 6, 41}})
    for (double density : {0.02, 0.2}) {
      const std::string where = std::to_string(shape.x) + "x" + std::to_string(shape.y) + "x" +
                                std::to_string(shape.z) + ", density " + std::to_string(density);
      Grid g = randomGrid(shape, density, rng);
      EmptyBoxWorker worker(3);
      std::vector<std::uint32_t> boxes, taken;  // the last frame's boxes
      std::size_t results = 0, stale = 0;
      for (int step = 0; step < 40; ++step) {
        if (step % 8 == 7) worker.waitIdle();  // some results for sure, one frame late
        changeBlocks(g, 4, rng);
        if (worker.take(taken)) {
          ++results;
          stale += staleBoxes(g, taken);
          boxes.swap(taken);
        }
        std::vector<std::uint32_t> next = g.cells;
        checkEmptySpaceBoxes(next, g.n, boxes);
        expectValidBoxes(g, next, where + ", frame " + std::to_string(step), /*maximal=*/false);
        if (HasFatalFailure()) return;
        worker.submit(g.cells, g.n);
        boxes = std::move(next);
      }
      worker.waitIdle();
      ASSERT_TRUE(worker.take(taken)) << where;
      expectValidBoxes(g, taken, where + ", the worker idle");
      std::vector<std::uint32_t> next = g.cells;
      const EmptyBoxUpdate u = checkEmptySpaceBoxes(next, g.n, taken);
      EXPECT_EQ(next, taken) << where << ": the same grid";
      EXPECT_EQ(u.changed, 0u) << where;
      EXPECT_GT(worker.updates(), 0u) << where;
      EXPECT_GT(stale, 0u) << where << ": no late result was blocked by a newer grid";
      EXPECT_GE(results, 5u) << where;
    }
}

}  // namespace
}  // namespace volroam::test
