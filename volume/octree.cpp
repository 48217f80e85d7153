#include "volume/octree.h"

#include <algorithm>
#include <string>

#include <glm/common.hpp>

namespace volroam {
namespace {

std::uint32_t ceilDiv(std::uint32_t a, std::uint32_t b) { return (a + b - 1) / b; }
glm::u32vec3 ceilDiv(glm::u32vec3 a, std::uint32_t b) {
  return {ceilDiv(a.x, b), ceilDiv(a.y, b), ceilDiv(a.z, b)};
}

}  // namespace

Expected<OctreeLayout> OctreeLayout::create(glm::u32vec3 dims, std::uint32_t brick_size) {
  if (brick_size < 4 || brick_size > 256)
    return makeError("brick size " + std::to_string(brick_size) + " is outside 4..256");
  if (dims.x == 0 || dims.y == 0 || dims.z == 0) return makeError("volume has an empty dimension");
  OctreeLayout t;
  t.dims_ = dims;
  t.brick_ = brick_size;
  const std::uint32_t c = brick_size - 2;
  const std::uint32_t longest = std::max({dims.x, dims.y, dims.z});
  int finest = 0;
  while (std::uint64_t(c) << finest < longest) ++finest;
  if (finest > 24) return makeError("volume too large for the octree");
  for (int level = 0; level <= finest; ++level) {
    const glm::u32vec3 ld = ceilDiv(dims, 1u << (finest - level));
    t.level_dims_.push_back(ld);
    t.level_bricks_.push_back(ceilDiv(ld, c));
  }
  // Breadth first; children of one node contiguous, in z-y-x order of their offset.
  std::size_t bricks = 0;
  for (int level = 0; level <= finest; ++level) {
    const glm::u32vec3 nb = t.level_bricks_[level];
    bricks += std::size_t(nb.x) * nb.y * nb.z;
  }
  if (bricks >= kNoNode) return makeError("volume too large for the octree: " + std::to_string(bricks) + " bricks");
  t.records_.reserve(bricks);  // every brick of every level is a node: no push_back growth (up to 2x)
  auto addNode = [&](int level, glm::u32vec3 coord, std::uint32_t parent) {
    Record n;
    n.parent = parent;
    n.level = static_cast<std::uint8_t>(level);
    n.coord = coord;
    t.records_.push_back(n);
  };
  t.level_begin_.push_back(0);
  addNode(0, {0, 0, 0}, kNoNode);
  for (int level = 0; level < finest; ++level) {
    const std::uint32_t begin = t.level_begin_.back();
    const auto end = static_cast<std::uint32_t>(t.records_.size());
    t.level_begin_.push_back(end);
    const glm::u32vec3 nb = t.level_bricks_[level + 1];
    for (std::uint32_t id = begin; id < end; ++id) {
      const glm::u32vec3 base = t.records_[id].coord * 2u;
      t.records_[id].first_child = static_cast<std::uint32_t>(t.records_.size());
      std::uint8_t count = 0;
      for (std::uint32_t dz = 0; dz < 2; ++dz)
        for (std::uint32_t dy = 0; dy < 2; ++dy)
          for (std::uint32_t dx = 0; dx < 2; ++dx) {
            const glm::u32vec3 cc = base + glm::u32vec3(dx, dy, dz);
            if (cc.x >= nb.x || cc.y >= nb.y || cc.z >= nb.z) continue;
            addNode(level + 1, cc, id);
            ++count;
          }
      t.records_[id].child_count = count;
      VR_CHECK(count > 0, "octree: inner node without children");
    }
  }
  t.level_begin_.push_back(static_cast<std::uint32_t>(t.records_.size()));
  return t;
}

std::uint32_t OctreeLayout::nodeId(int level, glm::u32vec3 coord) const {
  VR_CHECK(level >= 0 && level <= finest(), "nodeId: level out of range");
  const glm::u32vec3 nb = level_bricks_[level];
  VR_CHECK(coord.x < nb.x && coord.y < nb.y && coord.z < nb.z, "nodeId: coord out of range");
  // Down from the root: at level l the ancestor's coord is coord >> (level - l); its children are
  // in z-y-x order of their offset, those beyond the next level's bricks left out.
  std::uint32_t id = 0;
  for (int l = 0; l < level; ++l) {
    const int shift = level - l - 1;
    const glm::u32vec3 c = glm::u32vec3(coord.x >> shift, coord.y >> shift, coord.z >> shift);
    const glm::u32vec3 base = (c >> 1u) * 2u;
    const glm::u32vec3 n = level_bricks_[l + 1];
    const std::uint32_t wx = base.x + 1 < n.x ? 2 : 1, wy = base.y + 1 < n.y ? 2 : 1;
    const std::uint32_t off = ((c.z & 1u) * wy + (c.y & 1u)) * wx + (c.x & 1u);
    id = records_[id].first_child + off;
  }
  return id;
}

}  // namespace volroam
