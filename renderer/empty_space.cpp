#include "renderer/empty_space.h"

#include <algorithm>
#include <array>
#include <utility>
#include <vector>

#include "shaders/gpu_shared.h"
#include "volume/check.h"

namespace volroam {

namespace {

using Cell = std::array<std::size_t, 3>;  // x, y, z; boxes are [lo, hi), half-open

// Sums of a per-cell value over any box of a region of the grid in O(1): the region's
// summed-volume table. Unsigned: wrap-around cancels in the inclusion-exclusion sums.
template <class T>
class BoxSums {
 public:
  // The region [o, o + m) (cells); value(x, y, z) takes grid coordinates.
  template <class Value>
  BoxSums(const Cell& o, const Cell& m, Value value) : o_(o), sx_(m[0] + 1), sy_(m[1] + 1) {
    sum_.assign(sx_ * sy_ * (m[2] + 1), T(0));
    // S(x+1, y+1, z+1) = row(x, y, z) + S(x+1, y, z+1) + S(x+1, y+1, z) - S(x+1, y, z), with row the
    // prefix sum along the row: three loads per cell.
    for (std::size_t z = 0; z < m[2]; ++z)
      for (std::size_t y = 0; y < m[1]; ++y) {
        T row = 0;
        T* s = &sum_[((z + 1) * sy_ + y + 1) * sx_ + 1];
        const T* below = s - sx_;            // y
        const T* behind = s - sx_ * sy_;      // z
        const T* both = behind - sx_;         // y and z
        for (std::size_t x = 0; x < m[0]; ++x) {
          row += value(o[0] + x, o[1] + y, o[2] + z);
          s[x] = row + below[x] + behind[x] - both[x];
        }
      }
  }
  // The sum over [lo, hi) (grid cells, inside the region).
  T in(const Cell& lo, const Cell& hi) const {
    const std::size_t x0 = lo[0] - o_[0], y0 = lo[1] - o_[1], z0 = lo[2] - o_[2];
    const std::size_t x1 = hi[0] - o_[0], y1 = hi[1] - o_[1], z1 = hi[2] - o_[2];
    return S(x1, y1, z1) - S(x0, y1, z1) - S(x1, y0, z1) - S(x1, y1, z0) + S(x0, y0, z1) + S(x0, y1, z0) +
           S(x1, y0, z0) - S(x0, y0, z0);
  }

 private:
  T S(std::size_t x, std::size_t y, std::size_t z) const { return sum_[(z * sy_ + y) * sx_ + x]; }
  Cell o_;
  std::size_t sx_, sy_;
  std::vector<T> sum_;
};

// Grows the empty box [lo, hi) around c face by face (-x, +x, -y, +y, -z, +z in turn) while
// empty(lo, hi) holds, up to kEmptyBoxMax cells from c on each side: one round of steps of 16, 8,
// 4, 2 cells each, then single cells until no face grows, so the box ends maximal. Large empty
// regions take a few tests per face rather than one per cell.
template <class Empty>
void grow(const Cell& c, Cell& lo, Cell& hi, const Cell& n, Empty empty, std::size_t first_step = 16) {
  for (std::size_t step = first_step; step >= 1; step /= 2)
    for (bool grew = true; grew;) {
      grew = false;
      for (int a = 0; a < 3; ++a) {
        const std::size_t down = std::min({step, lo[a], gpu::kEmptyBoxMax - (c[a] - lo[a])});
        if (down > 0) {
          lo[a] -= down;
          if (empty(lo, hi)) {
            grew = true;
          } else {
            lo[a] += down;
          }
        }
        const std::size_t up = std::min({step, n[a] - hi[a], gpu::kEmptyBoxMax - (hi[a] - 1 - c[a])});
        if (up > 0) {
          hi[a] += up;
          if (empty(lo, hi)) {
            grew = true;
          } else {
            hi[a] -= up;
          }
        }
      }
      if (step > 1) grew = false;  // one round per coarse step; single cells until stuck
    }
}

// The cube of radius r around c, clipped to the grid.
void cube(const Cell& c, std::size_t r, const Cell& n, Cell& lo, Cell& hi) {
  for (int a = 0; a < 3; ++a) {
    lo[a] = c[a] - std::min(r, c[a]);
    hi[a] = std::min(c[a] + r + 1, n[a]);
  }
}

std::uint32_t encode(const Cell& c, const Cell& lo, const Cell& hi) {
  std::uint32_t code = 0;
  for (int a = 0; a < 3; ++a)
    code |= std::uint32_t(c[a] - lo[a]) << (10 * a) | std::uint32_t(hi[a] - 1 - c[a]) << (10 * a + 5);
  return gpu::kEmptyCell | code;
}

void decode(std::uint32_t cell, const Cell& c, Cell& lo, Cell& hi) {
  const std::uint32_t box = cell - gpu::kEmptyCell;
  for (int a = 0; a < 3; ++a) {
    lo[a] = c[a] - (box >> (10 * a) & gpu::kEmptyBoxMax);
    hi[a] = c[a] + (box >> (10 * a + 5) & gpu::kEmptyBoxMax) + 1;
  }
}

}  // namespace

void writeEmptySpaceBoxes(std::span<std::uint32_t> cells, glm::u32vec3 grid) {
  const std::size_t nx = grid.x, ny = grid.y, nz = grid.z;
  VR_CHECK(cells.size() == nx * ny * nz, "writeEmptySpaceBoxes: the cells do not fill the grid");
  const auto at = [&](std::size_t x, std::size_t y, std::size_t z) { return (z * ny + y) * nx + x; };
  // 1. The chessboard distance to the nearest node cell: the shortest 26-connected path of unit
  // steps. Its steps commute, so some shortest path takes all its steps towards cells later in
  // raster order (z, then y, then x) first and the others after: a forward raster pass over the
  // 13 earlier neighbours, then a backward pass over the 13 later ones, is exact (Rosenfeld and
  // Pfaltz's two-pass chamfer with the unit 3x3x3 mask).
  // On a grid padded by one cell on every side (padding: as far as any distance, so it never
  // wins), so that no neighbour needs a bounds test.
  const std::uint32_t far = std::max({grid.x, grid.y, grid.z});
  const std::size_t px = nx + 2, py = ny + 2;
  std::vector<std::uint32_t> padded(px * py * (nz + 2), far);
  const auto pat = [&](std::size_t x, std::size_t y, std::size_t z) { return ((z + 1) * py + y + 1) * px + x + 1; };
  for (std::size_t z = 0; z < nz; ++z)
    for (std::size_t y = 0; y < ny; ++y)
      for (std::size_t x = 0; x < nx; ++x)
        if (cells[at(x, y, z)] < gpu::kEmptyCell) padded[pat(x, y, z)] = 0u;
  // The 13 neighbours before a cell in raster order: 9 in the previous slice, 3 in the previous
  // row, the previous cell (index offsets; the backward pass uses the same ones negated).
  std::array<std::ptrdiff_t, 13> before{};
  std::size_t m = 0;
  for (long dz = -1; dz <= 0; ++dz)
    for (long dy = -1; dy <= 1; ++dy)
      for (long dx = -1; dx <= 1; ++dx)
        if (dz < 0 || dy < 0 || (dy == 0 && dx < 0)) before[m++] = (dz * long(py) + dy) * long(px) + dx;
  const auto pass = [&](std::ptrdiff_t sign) {
    for (std::size_t k = 0; k < nz; ++k)
      for (std::size_t j = 0; j < ny; ++j)
        for (std::size_t i = 0; i < nx; ++i) {
          const std::size_t p = sign > 0 ? pat(i, j, k) : pat(nx - 1 - i, ny - 1 - j, nz - 1 - k);
          std::uint32_t d = padded[p];
          if (d == 0u) continue;
          for (std::ptrdiff_t o : before) d = std::min(d, padded[std::size_t(std::ptrdiff_t(p) + sign * o)] + 1u);
          padded[p] = d;
        }
  };
  pass(1);
  pass(-1);
  // 2. Node cells counted over any box in O(1).
  const Cell n = {nx, ny, nz};
  const BoxSums<std::uint32_t> nodes({0, 0, 0}, n, [&](std::size_t x, std::size_t y, std::size_t z) {
    return padded[pat(x, y, z)] == 0u ? 1u : 0u;
  });
  const auto empty = [&](const Cell& lo, const Cell& hi) { return nodes.in(lo, hi) == 0u; };
  // 3. Each empty cell's box: the empty cube of its chessboard radius, then grown.
  for (std::size_t z = 0; z < nz; ++z)
    for (std::size_t y = 0; y < ny; ++y)
      for (std::size_t x = 0; x < nx; ++x) {
        const std::uint32_t d = padded[pat(x, y, z)];
        if (d == 0u) continue;
        const Cell c = {x, y, z};
        Cell lo, hi;
        cube(c, std::min<std::size_t>(d - 1u, gpu::kEmptyBoxMax), n, lo, hi);
        grow(c, lo, hi, n, empty);
        cells[at(x, y, z)] = encode(c, lo, hi);
      }
}

EmptyBoxUpdate updateEmptySpaceBoxes(std::span<std::uint32_t> cells, glm::u32vec3 grid,
                                     std::span<const std::uint32_t> base, const EmptyBoxUpdateOptions& options) {
  const std::size_t nx = grid.x, ny = grid.y, nz = grid.z;
  VR_CHECK(cells.size() == nx * ny * nz, "updateEmptySpaceBoxes: the cells do not fill the grid");
  EmptyBoxUpdate u;
  const auto isEmpty = [](std::uint32_t cell) { return cell >= gpu::kEmptyCell; };
  if (base.size() != cells.size()) {
    for (std::uint32_t cell : cells) u.rebuilt += isEmpty(cell) ? 1u : 0u;
    u.changed = u.reach = cells.size();
    u.full = true;
    writeEmptySpaceBoxes(cells, grid);
    return u;
  }
  // 1. Cells empty in both grids take their base box for now; the changed cells' bounding box.
  const Cell n = {nx, ny, nz};
  Cell clo = n, chi = {0, 0, 0};  // inclusive
  std::size_t empties = 0;
  // The changed cells counted per block of kBlock^3 cells: cells that became node cells in the low
  // 32 bits, cells that became empty in the high 32 (each count below 2^32, so 64-bit sums hold
  // both exactly). A base box can only have gained node cells that became node cells, and most
  // boxes meet no block holding one: one lookup in a table that fits the cache settles them.
  constexpr std::uint64_t kCleared = std::uint64_t(1) << 32;
  constexpr std::size_t kBlock = 4;
  const Cell nb = {(nx + kBlock - 1) / kBlock, (ny + kBlock - 1) / kBlock, (nz + kBlock - 1) / kBlock};
  std::vector<std::uint64_t> blocks(nb[0] * nb[1] * nb[2], 0u);
  for (std::size_t z = 0, k = 0; z < nz; ++z)
    for (std::size_t y = 0; y < ny; ++y)
      for (std::size_t x = 0; x < nx; ++x, ++k) {
        const bool now = isEmpty(cells[k]), before = isEmpty(base[k]);
        empties += now ? 1u : 0u;
        if (now && before) {
          cells[k] = base[k];
        } else if (now != before) {
          ++u.changed;
          const Cell c = {x, y, z};
          for (int a = 0; a < 3; ++a) {
            clo[a] = std::min(clo[a], c[a]);
            chi[a] = std::max(chi[a], c[a]);
          }
          blocks[(z / kBlock * nb[1] + y / kBlock) * nb[0] + x / kBlock] += now ? kCleared : 1u;
        }
      }
  const std::size_t z0 = std::min<std::size_t>(options.refresh_z0, nz), z1 = std::min<std::size_t>(options.refresh_z1, nz);
  if (u.changed == 0 && z0 >= z1) {
    u.kept = empties;
    return u;
  }
  // 2. A box reaches kEmptyBoxMax cells from its cell, and whether it can grow depends on one cell
  // more: only cells within kEmptyBoxMax + 1 of the changed cells' box can see a change (the
  // reach). Their boxes, and the growth of their boxes, stay within as much again, and the
  // refreshed slices' boxes within kEmptyBoxMax of them: the table's region.
  const std::size_t w = gpu::kEmptyBoxMax + 1;
  Cell rlo = n, rhi = {0, 0, 0}, tlo = n, thi = {0, 0, 0};
  if (u.changed > 0)
    for (int a = 0; a < 3; ++a) {
      rlo[a] = clo[a] - std::min(clo[a], w);
      rhi[a] = std::min(chi[a] + w + 1, n[a]);
      tlo[a] = clo[a] - std::min(clo[a], 2 * w);
      thi[a] = std::min(chi[a] + 2 * w + 1, n[a]);
    }
  if (z0 < z1) {
    tlo = {0, 0, std::min(tlo[2], z0 - std::min(z0, w))};
    thi = {nx, ny, std::max(thi[2], std::min(z1 + w, nz))};
  }
  if (u.changed > 0) u.reach = (rhi[0] - rlo[0]) * (rhi[1] - rlo[1]) * (rhi[2] - rlo[2]);
  const BoxSums<std::uint64_t> changes({0, 0, 0}, nb, [&](std::size_t x, std::size_t y, std::size_t z) {
    return blocks[(z * nb[1] + y) * nb[0] + x];
  });
  const auto changesNear = [&](const Cell& lo, const Cell& hi) {  // over the blocks that [lo, hi) meets
    return changes.in({lo[0] / kBlock, lo[1] / kBlock, lo[2] / kBlock},
                      {(hi[0] + kBlock - 1) / kBlock, (hi[1] + kBlock - 1) / kBlock, (hi[2] + kBlock - 1) / kBlock});
  };
  // Node cells of `cells` in the low 32 bits, cells that became empty in the high 32.
  const auto at = [&](std::size_t x, std::size_t y, std::size_t z) { return (z * ny + y) * nx + x; };
  const Cell tm = {thi[0] - tlo[0], thi[1] - tlo[1], thi[2] - tlo[2]};
  const BoxSums<std::uint64_t> sums(tlo, tm, [&](std::size_t x, std::size_t y, std::size_t z) -> std::uint64_t {
    const std::size_t k = at(x, y, z);
    return !isEmpty(cells[k]) ? 1u : !isEmpty(base[k]) ? kCleared : 0u;
  });
  const auto empty = [&](const Cell& lo, const Cell& hi) { return std::uint32_t(sums.in(lo, hi)) == 0u; };
  // The largest empty clipped cube around c (emptiness is monotone in the radius, so bisection
  // finds the full build's cube: one less than the chessboard distance to a node cell).
  const auto largestCube = [&](const Cell& c, Cell& lo, Cell& hi) {
    std::size_t r0 = 0, r1 = gpu::kEmptyBoxMax;
    while (r0 < r1) {
      const std::size_t mid = (r0 + r1 + 1) / 2;
      cube(c, mid, n, lo, hi);
      if (empty(lo, hi)) {
        r0 = mid;
      } else {
        r1 = mid - 1;
      }
    }
    cube(c, r0, n, lo, hi);
  };
  // 3. The cells in reach.
  for (std::size_t z = rlo[2]; z < rhi[2]; ++z)
    for (std::size_t y = rlo[1]; y < rhi[1]; ++y)
      for (std::size_t x = rlo[0]; x < rhi[0]; ++x) {
        const std::size_t k = at(x, y, z);
        if (!isEmpty(cells[k])) continue;
        const Cell c = {x, y, z};
        Cell lo, hi;
        if (isEmpty(base[k])) {
          decode(base[k], c, lo, hi);
          ++u.checked;
          if (std::uint32_t(changesNear(lo, hi)) == 0u || empty(lo, hi)) {
            if (!options.maximal) continue;
            Cell wlo = lo, whi = hi;  // one cell wider, clipped
            for (int a = 0; a < 3; ++a) {
              wlo[a] -= lo[a] > 0 ? 1u : 0u;
              whi[a] += hi[a] < n[a] ? 1u : 0u;
            }
            // Still maximal if nothing that blocked it moved.
            if (changesNear(wlo, whi) >> 32 == 0u || sums.in(wlo, whi) >> 32 == 0u) continue;
            grow(c, lo, hi, n, empty, 1);  // it was maximal: single cells, often none
            cells[k] = encode(c, lo, hi);
            ++u.regrown;
            continue;
          }
          ++u.blocked;
          if (u.blocked > options.rebuild_budget) {  // the cube only: a handful of tests
            largestCube(c, lo, hi);
            cells[k] = encode(c, lo, hi);
            ++u.cut;
            continue;
          }
        }
        largestCube(c, lo, hi);
        grow(c, lo, hi, n, empty);
        cells[k] = encode(c, lo, hi);
        ++u.rebuilt;
      }
  // 4. The refreshed slices: every empty box grows on until maximal.
  for (std::size_t z = z0; z < z1; ++z)
    for (std::size_t y = 0; y < ny; ++y)
      for (std::size_t x = 0; x < nx; ++x) {
        const std::size_t k = at(x, y, z);
        if (!isEmpty(cells[k])) continue;
        const Cell c = {x, y, z};
        Cell lo, hi;
        decode(cells[k], c, lo, hi);
        grow(c, lo, hi, n, empty, 1);  // most are maximal (6 tests); the rest grew little
        cells[k] = encode(c, lo, hi);
        ++u.refreshed;
      }
  u.kept = empties - u.rebuilt - u.regrown - u.cut;
  return u;
}

EmptyBoxUpdate EmptyBoxUpdater::update(std::span<std::uint32_t> cells, glm::u32vec3 grid,
                                       std::span<const std::uint32_t> base) {
  if (cells.size() <= maximal_cells_) {
    left_ = 0;
    return updateEmptySpaceBoxes(cells, grid, base);
  }
  EmptyBoxUpdateOptions o{.maximal = false, .rebuild_budget = budget_};
  if (next_z_ >= grid.z) next_z_ = 0;  // another grid
  if (left_ > 0) {
    const std::uint32_t slices = slices_ > 0 ? slices_ : std::max(1u, grid.z / 32u);
    o.refresh_z0 = next_z_;
    o.refresh_z1 = std::min(next_z_ + slices, grid.z);
  }
  const EmptyBoxUpdate u = updateEmptySpaceBoxes(cells, grid, base, o);
  const std::uint32_t swept = o.refresh_z1 - o.refresh_z0;
  if (u.full) {
    left_ = 0;  // the full build's boxes are maximal
  } else if (u.changed > 0) {
    // A sweep of the whole grid from here on, this frame's slices (refreshed after the change) included.
    left_ = grid.z - swept;
  } else {
    left_ -= std::min(left_, swept);
  }
  if (swept > 0) next_z_ = o.refresh_z1 >= grid.z ? 0u : o.refresh_z1;
  return u;
}

EmptyBoxUpdate checkEmptySpaceBoxes(std::span<std::uint32_t> cells, glm::u32vec3 grid,
                                    std::span<const std::uint32_t> base) {
  const std::size_t nx = grid.x, ny = grid.y, nz = grid.z;
  VR_CHECK(cells.size() == nx * ny * nz, "checkEmptySpaceBoxes: the cells do not fill the grid");
  EmptyBoxUpdate u;
  const auto isEmpty = [](std::uint32_t cell) { return cell >= gpu::kEmptyCell; };
  if (base.size() != cells.size()) {  // every empty cell its own cell
    for (std::uint32_t& cell : cells)
      if (isEmpty(cell)) {
        cell = gpu::kEmptyCell;
        ++u.rebuilt;
      }
    u.changed = u.reach = cells.size();
    return u;
  }
  // 1. Cells empty in both grids take their base box for now; the cells that became node cells
  // counted per 4^3 block (a box can only have lost its emptiness to those), and their bounding box.
  const Cell n = {nx, ny, nz};
  Cell clo = n, chi = {0, 0, 0};  // inclusive, of the cells that became node cells
  constexpr std::size_t kBlock = 4;
  const Cell nb = {(nx + kBlock - 1) / kBlock, (ny + kBlock - 1) / kBlock, (nz + kBlock - 1) / kBlock};
  std::vector<std::uint32_t> blocks(nb[0] * nb[1] * nb[2], 0u);
  std::size_t empties = 0, filled = 0;
  for (std::size_t z = 0, k = 0; z < nz; ++z)
    for (std::size_t y = 0; y < ny; ++y)
      for (std::size_t x = 0; x < nx; ++x, ++k) {
        const bool now = isEmpty(cells[k]), before = isEmpty(base[k]);
        if (now) {
          ++empties;
          if (before) {
            cells[k] = base[k];
          } else {
            cells[k] = gpu::kEmptyCell;  // became empty: its own cell
            ++u.changed;
            ++u.rebuilt;
          }
        } else if (before) {
          ++u.changed;
          ++filled;
          clo = {std::min(clo[0], x), std::min(clo[1], y), std::min(clo[2], z)};
          chi = {std::max(chi[0], x), std::max(chi[1], y), std::max(chi[2], z)};
          ++blocks[(z / kBlock * nb[1] + y / kBlock) * nb[0] + x / kBlock];
        }
      }
  if (filled == 0) {
    u.kept = empties - u.rebuilt;
    return u;
  }
  // 2. Only boxes within kEmptyBoxMax of a cell that became a node cell can hold one: each such
  // box is tested against the blocks it meets and, if any holds one, shrunk to its cell.
  const std::size_t w = gpu::kEmptyBoxMax;
  Cell rlo, rhi;
  for (int a = 0; a < 3; ++a) {
    rlo[a] = clo[a] - std::min(clo[a], w);
    rhi[a] = std::min(chi[a] + w + 1, n[a]);
  }
  u.reach = (rhi[0] - rlo[0]) * (rhi[1] - rlo[1]) * (rhi[2] - rlo[2]);
  const BoxSums<std::uint32_t> changes({0, 0, 0}, nb, [&](std::size_t x, std::size_t y, std::size_t z) {
    return blocks[(z * nb[1] + y) * nb[0] + x];
  });
  const auto clear = [&](const Cell& lo, const Cell& hi) {  // no block that [lo, hi) meets holds one
    return changes.in({lo[0] / kBlock, lo[1] / kBlock, lo[2] / kBlock},
                      {(hi[0] + kBlock - 1) / kBlock, (hi[1] + kBlock - 1) / kBlock,
                       (hi[2] + kBlock - 1) / kBlock}) == 0u;
  };
  const auto clip = [](const Cell& c, std::size_t r, const Cell& lo, const Cell& hi, Cell& blo, Cell& bhi) {
    for (int a = 0; a < 3; ++a) {
      blo[a] = std::max(lo[a], c[a] - std::min(r, c[a]));
      bhi[a] = std::min(hi[a], c[a] + r + 1);
    }
  };
  for (std::size_t z = rlo[2]; z < rhi[2]; ++z)
    for (std::size_t y = rlo[1]; y < rhi[1]; ++y)
      for (std::size_t x = rlo[0], k = (z * ny + y) * nx + rlo[0]; x < rhi[0]; ++x, ++k) {
        if (cells[k] <= gpu::kEmptyCell) continue;  // a node cell or already its own cell
        const Cell c = {x, y, z};
        Cell lo, hi;
        decode(cells[k], c, lo, hi);
        ++u.checked;
        if (clear(lo, hi)) continue;
        // Blocked: the largest cube around c, clipped to the base box, that meets no such block
        // (inside the base box, so empty in `base`; clear of the new node cells; bisection, as
        // clearness is monotone in the radius).
        std::size_t r0 = 0, r1 = gpu::kEmptyBoxMax;
        Cell blo, bhi;
        while (r0 < r1) {
          const std::size_t mid = (r0 + r1 + 1) / 2;
          clip(c, mid, lo, hi, blo, bhi);
          if (clear(blo, bhi)) {
            r0 = mid;
          } else {
            r1 = mid - 1;
          }
        }
        clip(c, r0, lo, hi, blo, bhi);
        cells[k] = encode(c, blo, bhi);
        ++u.blocked;
      }
  u.kept = empties - u.rebuilt - u.blocked;
  return u;
}

EmptyBoxWorker::EmptyBoxWorker(std::size_t rebuild_budget)
    : updater_(0, rebuild_budget), thread_([this] { run(); }) {}

EmptyBoxWorker::~EmptyBoxWorker() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stop_ = true;
  }
  wake_.notify_all();
  thread_.join();
}

void EmptyBoxWorker::submit(std::span<const std::uint32_t> cells, glm::u32vec3 grid) {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    pending_.assign(cells.begin(), cells.end());
    pending_grid_ = grid;
    has_pending_ = true;
  }
  wake_.notify_one();
}

bool EmptyBoxWorker::take(std::vector<std::uint32_t>& boxes) {
  std::lock_guard<std::mutex> lock(mutex_);
  if (!has_result_) return false;
  boxes.swap(result_);
  has_result_ = false;
  return true;
}

void EmptyBoxWorker::waitIdle() {
  std::unique_lock<std::mutex> lock(mutex_);
  idle_.wait(lock, [&] { return stop_ || (!has_pending_ && !busy_ && !updater_.sweeping()); });
}

std::uint64_t EmptyBoxWorker::updates() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return updates_;
}

void EmptyBoxWorker::run() {
  std::vector<std::uint32_t> boxes, next, published;  // boxes: the last result, for `grid`
  glm::u32vec3 grid{0u};
  std::unique_lock<std::mutex> lock(mutex_);
  for (;;) {
    wake_.wait(lock, [&] { return stop_ || has_pending_ || updater_.sweeping(); });
    if (stop_) break;
    bool same = true;
    if (has_pending_) {
      next.swap(pending_);
      same = pending_grid_ == grid;
      grid = pending_grid_;
      has_pending_ = false;
    } else {
      next = boxes;  // a sweep frame: the same grid
    }
    busy_ = true;
    lock.unlock();
    updater_.update(next, grid, same ? std::span<const std::uint32_t>(boxes) : std::span<const std::uint32_t>());
    boxes.swap(next);
    published = boxes;  // copied outside the lock
    lock.lock();
    result_.swap(published);
    has_result_ = true;
    busy_ = false;
    ++updates_;
    if (!has_pending_ && !updater_.sweeping()) idle_.notify_all();
  }
  idle_.notify_all();
}

}  // namespace volroam
