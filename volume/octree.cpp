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
std::size_t linear(glm::u32vec3 c, glm::u32vec3 n) {
  return (std::size_t(c.z) * n.y + c.y) * n.x + c.x;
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
  t.id_by_coord_.resize(finest + 1);
  std::size_t bricks = 0;
  for (int level = 0; level <= finest; ++level) {
    const glm::u32vec3 nb = t.level_bricks_[level];
    t.id_by_coord_[level].assign(std::size_t(nb.x) * nb.y * nb.z, kNoNode);
    bricks += t.id_by_coord_[level].size();
  }
  t.nodes_.reserve(bricks);  // every brick of every level is a node: no push_back growth (up to 2x)
  auto addNode = [&](int level, glm::u32vec3 coord, std::uint32_t parent) {
    OctreeNode n;
    n.parent = parent;
    n.level = static_cast<std::uint8_t>(level);
    n.coord = coord;
    const std::uint32_t extent = c << (finest - level);
    n.voxel_lo = coord * extent;
    n.voxel_hi = glm::min((coord + 1u) * extent, dims);
    const auto id = static_cast<std::uint32_t>(t.nodes_.size());
    t.id_by_coord_[level][linear(coord, t.level_bricks_[level])] = id;
    t.nodes_.push_back(n);
  };
  t.level_begin_.push_back(0);
  addNode(0, {0, 0, 0}, kNoNode);
  for (int level = 0; level < finest; ++level) {
    const std::uint32_t begin = t.level_begin_.back();
    const auto end = static_cast<std::uint32_t>(t.nodes_.size());
    t.level_begin_.push_back(end);
    const glm::u32vec3 nb = t.level_bricks_[level + 1];
    for (std::uint32_t id = begin; id < end; ++id) {
      const glm::u32vec3 base = t.nodes_[id].coord * 2u;
      t.nodes_[id].first_child = static_cast<std::uint32_t>(t.nodes_.size());
      std::uint8_t count = 0;
      for (std::uint32_t dz = 0; dz < 2; ++dz)
        for (std::uint32_t dy = 0; dy < 2; ++dy)
          for (std::uint32_t dx = 0; dx < 2; ++dx) {
            const glm::u32vec3 cc = base + glm::u32vec3(dx, dy, dz);
            if (cc.x >= nb.x || cc.y >= nb.y || cc.z >= nb.z) continue;
            addNode(level + 1, cc, id);
            ++count;
          }
      t.nodes_[id].child_count = count;
      VR_CHECK(count > 0, "octree: inner node without children");
    }
  }
  t.level_begin_.push_back(static_cast<std::uint32_t>(t.nodes_.size()));
  return t;
}

std::span<const OctreeNode> OctreeLayout::children(std::uint32_t id) const {
  const OctreeNode& n = nodes_[id];
  if (n.child_count == 0) return {};
  return {nodes_.data() + n.first_child, n.child_count};
}

std::uint32_t OctreeLayout::nodeId(int level, glm::u32vec3 coord) const {
  VR_CHECK(level >= 0 && level <= finest(), "nodeId: level out of range");
  const glm::u32vec3 nb = level_bricks_[level];
  VR_CHECK(coord.x < nb.x && coord.y < nb.y && coord.z < nb.z, "nodeId: coord out of range");
  return id_by_coord_[level][linear(coord, nb)];
}

}  // namespace volroam
