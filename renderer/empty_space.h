// The page table's empty-space boxes (shaders/gpu_shared.h, kEmptyCell): the box of empty cells the
// ray caster crosses in one entry pass from any empty cell. Pure CPU code (no Vulkan): a full build,
// and an update from the boxes of another set of empty cells that rebuilds only the boxes a
// changed cell can reach, so that a cut change costs the render thread little more than the grid.
#pragma once

#include <condition_variable>
#include <cstddef>
#include <cstdint>
#include <mutex>
#include <span>
#include <thread>
#include <vector>

#include <glm/vec3.hpp>

namespace volroam {

// `cells` is the finest-brick grid (x fastest, `grid` cells per axis), each cell a cut node's index
// or kEmptyCell. Every empty cell becomes kEmptyCell | its box: a box of cells around it that holds
// no node cell, given by its extent on each side in cells (at most kEmptyBoxMax). The box starts
// as the cube of the cell's chessboard (L-infinity) radius (one less than its distance to the
// nearest node cell: two raster passes) and grows face by face while it stays empty, in steps of
// 16, 8, 4, 2 cells and then single cells until no face can grow (a summed-volume table tests each
// step). O(cells) with a large constant: 89-110 ms at 74^3 cells on this machine
// (tests/bench_empty_space; docs/BENCHMARKS.md, Table 4).
void writeEmptySpaceBoxes(std::span<std::uint32_t> cells, glm::u32vec3 grid);

// What updateEmptySpaceBoxes did, cells counted.
struct EmptyBoxUpdate {
  std::size_t changed = 0;    // empty in one grid and a node cell in the other
  std::size_t reach = 0;      // cells within reach of a changed cell (the rest copy their base box)
  std::size_t kept = 0;       // empty cells with their base box as it was (in reach or not)
  std::size_t checked = 0;    // base boxes in reach tested against the new node cells
  std::size_t regrown = 0;    // of those, still empty beside a cell that became empty: grown on
  std::size_t blocked = 0;    // of those, holding a new node cell: built anew (maximal) or cut to a cube
  std::size_t rebuilt = 0;    // built anew and grown: cells that became empty, blocked boxes
  std::size_t cut = 0;        // blocked boxes beyond the rebuild budget: the largest empty cube only
  std::size_t refreshed = 0;  // boxes of the refreshed slices grown on
  bool full = false;          // no usable base (another grid size): writeEmptySpaceBoxes ran instead
};

struct EmptyBoxUpdateOptions {
  // On: every box ends maximal (no face can grow by a cell), the full build's contract: boxes
  // beside cells that became empty grow on. Off: they stay as they were (empty, maybe not
  // maximal), a few tests per box in reach less.
  bool maximal = true;
  // At most this many blocked boxes (base boxes holding a new node cell) are built anew with the
  // full build's growth; the rest become the largest empty cube around their cell (bisection: a
  // handful of tests), not maximal. In large empty regions one changed cell lies in the boxes of
  // thousands of cells, so without a budget an update can cost as much as the full build.
  std::size_t rebuild_budget = SIZE_MAX;
  // Slices [refresh_z0, refresh_z1) of the grid: every empty box there grows on until maximal, so
  // that a caller sweeping a few slices a frame restores what the options above gave up.
  std::uint32_t refresh_z0 = 0, refresh_z1 = 0;
};

// The same contract as writeEmptySpaceBoxes for `cells`, given `base`: a grid of the same size
// that writeEmptySpaceBoxes or this function wrote for another set of empty cells (an empty span
// or another size: a full build). Only cells within kEmptyBoxMax + 1 of a changed cell (on every
// axis: the bounding box of the changed cells, widened) look at their base box: kept if it holds
// no node cell of `cells`, else cut down or built anew (see EmptyBoxUpdateOptions); cells that
// became empty get the full build's box (the chessboard cube found by bisection with the
// summed-volume table, then the same growth). Every box is empty, and with `maximal` maximal; a
// kept box may differ from the full build's (it need not hold the new chessboard cube), which
// costs entry passes, not correctness. One O(cells) comparison with the base, a summed-volume
// table over the changes' region, O(1) tests per cell in reach, growth for the boxes rebuilt (at
// 74^3 cells a change anywhere in the middle reaches the whole grid: docs/BENCHMARKS.md, Table 4).
EmptyBoxUpdate updateEmptySpaceBoxes(std::span<std::uint32_t> cells, glm::u32vec3 grid,
                                     std::span<const std::uint32_t> base,
                                     const EmptyBoxUpdateOptions& options = {});

// A grid's boxes kept up to date frame by frame at a bounded cost: each frame's update from the
// last frame's boxes without `maximal` and with a rebuild budget, plus `slices` grid slices a
// frame grown back to maximal, swept in turn until a whole sweep has passed since the last change
// (so boxes are maximal again that many frames after the cut stops changing). Its state goes with
// the grid it wrote (the renderer copies it from frame slot to frame slot with the grid).
class EmptyBoxUpdater {
 public:
  // `slices` a frame, 0: 1/32 of the grid's (at least one). Grids of at most `maximal_cells`
  // cells get the maximal update without a budget instead (no sweep: the same empty cells then
  // keep the same boxes frame after frame), where that costs little.
  EmptyBoxUpdater(std::uint32_t slices, std::size_t rebuild_budget, std::size_t maximal_cells = 0)
      : slices_(slices), budget_(rebuild_budget), maximal_cells_(maximal_cells) {}
  EmptyBoxUpdate update(std::span<std::uint32_t> cells, glm::u32vec3 grid, std::span<const std::uint32_t> base);
  bool sweeping() const { return left_ > 0; }  // some boxes may not be maximal

 private:
  std::uint32_t slices_;
  std::size_t budget_, maximal_cells_;
  std::uint32_t next_z_ = 0, left_ = 0;
};

// The render thread's part when the exact update runs elsewhere (EmptyBoxWorker): `base` is any
// grid of the same size with valid boxes for its own empty cells (a worker's result for an older
// grid, or the last frame's). Cells empty in both take their base box if no 4^3 block the box
// meets holds a cell that is empty in `base` and a node cell in `cells` (a "new node cell");
// else the largest cube around the cell, clipped to the base box, that meets no such block (its
// own cell at worst); cells that became empty get their own cell as their box. So every box is
// empty, none maximal for sure. One O(cells) comparison, a summed-volume table of the blocks (it
// fits the cache), one O(1) lookup per box within kEmptyBoxMax of a new node cell, a bisection
// per box shrunk: no growth, no table of the cells. `u.blocked`: boxes shrunk; `u.rebuilt`: cells
// that became empty. Another size or no base: every empty cell its own cell.
EmptyBoxUpdate checkEmptySpaceBoxes(std::span<std::uint32_t> cells, glm::u32vec3 grid,
                                    std::span<const std::uint32_t> base);

// EmptyBoxUpdater on a thread of its own: `submit` hands it a copy of a grid (node cells and
// kEmptyCell), the worker updates its last result to it (EmptyBoxUpdater: the rebuild budget and
// the sweep, the sweep going on by itself while no grid comes) and publishes the boxes; `take`
// gives the newest published boxes to the render thread, which applies them with
// checkEmptySpaceBoxes (a result for an older grid is checked against the grid of the frame, never
// used as it is). A grid submitted while another waits replaces it.
class EmptyBoxWorker {
 public:
  explicit EmptyBoxWorker(std::size_t rebuild_budget);
  ~EmptyBoxWorker();  // stops the worker (the update under way finishes first)
  EmptyBoxWorker(const EmptyBoxWorker&) = delete;
  EmptyBoxWorker& operator=(const EmptyBoxWorker&) = delete;

  void submit(std::span<const std::uint32_t> cells, glm::u32vec3 grid);
  // The newest result if it is newer than the one last taken: swapped into `boxes` (true).
  bool take(std::vector<std::uint32_t>& boxes);
  // Blocks until the worker has nothing left to do (no grid waiting, no sweep): tests and benchmarks.
  void waitIdle();
  std::uint64_t updates() const;  // updates run so far (sweep frames included)

 private:
  void run();
  mutable std::mutex mutex_;
  std::condition_variable wake_, idle_;
  EmptyBoxUpdater updater_;              // the worker's own (no lock needed: only it touches it)
  std::vector<std::uint32_t> pending_;   // the grid waiting, if has_pending_
  glm::u32vec3 pending_grid_{0u};
  std::vector<std::uint32_t> result_;    // the newest published boxes, if has_result_
  bool has_pending_ = false, has_result_ = false, busy_ = false, stop_ = false;
  std::uint64_t updates_ = 0;
  std::thread thread_;                   // last: started once the rest is built
};

}  // namespace volroam
