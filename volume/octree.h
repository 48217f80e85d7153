// The brick octree's geometry: levels, bricks per level, node ids and the region of original
// voxels each node covers. Pure layout (no samples), computed from the volume dims and brick
// size alone, so the cut update and virtual-volume benchmarks can use it without any data.
//
// Conventions (ALGORITHMS.md section 1): level 0 is the root, level finest() holds the original
// voxels. Samples are cell-centred; level L is the 2x2x2 box down-sampling of level L+1. Each
// brick stores B^3 samples: an interior of C = B - 2 samples plus a one-sample apron copied from
// its neighbours (clamped at the volume border), so trilinear interpolation is seamless inside
// a level. Node ids are breadth-first with the children of a node contiguous.
#pragma once

#include <cstdint>
#include <vector>

#include <glm/common.hpp>
#include <glm/vec3.hpp>

#include "volume/expected.h"

namespace volroam {

inline constexpr std::uint32_t kNoNode = 0xffffffffu;
inline constexpr std::uint32_t kDefaultBrickSize = 32;

struct OctreeNode {
  std::uint32_t parent = kNoNode;
  std::uint32_t first_child = kNoNode;  // children are [first_child, first_child + child_count)
  std::uint8_t child_count = 0;
  std::uint8_t level = 0;
  glm::u32vec3 coord{0};     // brick coordinates inside its level
  glm::u32vec3 voxel_lo{0};  // covered original voxels [voxel_lo, voxel_hi), clipped to the volume
  glm::u32vec3 voxel_hi{0};

  bool isLeaf() const { return child_count == 0; }
  std::uint64_t voxels() const {
    const glm::u32vec3 e = voxel_hi - voxel_lo;
    return std::uint64_t(e.x) * e.y * e.z;
  }
};

class OctreeLayout {
 public:
  // brick_size B >= 4 (interior B - 2 >= 2); dims >= 1 on every axis.
  static Expected<OctreeLayout> create(glm::u32vec3 dims, std::uint32_t brick_size = kDefaultBrickSize);

  glm::u32vec3 dims() const { return dims_; }
  std::uint32_t brickSize() const { return brick_; }
  std::uint32_t interior() const { return brick_ - 2; }
  int levelCount() const { return static_cast<int>(level_dims_.size()); }
  int finest() const { return levelCount() - 1; }
  // Samples of level L (finest: the volume dims).
  glm::u32vec3 levelDims(int level) const { return level_dims_[level]; }
  glm::u32vec3 levelBricks(int level) const { return level_bricks_[level]; }
  // Original voxels per level-L sample along an axis: 2^(finest - L).
  std::uint32_t scale(int level) const { return 1u << (finest() - level); }

  std::size_t nodeCount() const { return records_.size(); }
  // The node's record, with its voxel region computed from its level and coord (not stored: a
  // layout keeps 24 bytes per node, docs/BENCHMARKS.md, Streaming, memory).
  OctreeNode node(std::uint32_t id) const {
    const Record& r = records_[id];
    OctreeNode n;
    n.parent = r.parent;
    n.first_child = r.first_child;
    n.child_count = r.child_count;
    n.level = r.level;
    n.coord = r.coord;
    const std::uint32_t extent = interior() << (finest() - r.level);
    n.voxel_lo = r.coord * extent;
    n.voxel_hi = glm::min((r.coord + 1u) * extent, dims_);
    return n;
  }
  // Children of id: [firstChild(id), firstChild(id) + childCount(id)).
  std::uint32_t firstChild(std::uint32_t id) const { return records_[id].first_child; }
  std::uint32_t childCount(std::uint32_t id) const { return records_[id].child_count; }
  // First node id of a level; the level's nodes are [levelBegin(L), levelBegin(L + 1)).
  std::uint32_t levelBegin(int level) const { return level_begin_[level]; }
  // The node at a level's brick coord: a descent from the root, O(level) (no id grid is kept).
  std::uint32_t nodeId(int level, glm::u32vec3 coord) const;
  std::uint64_t voxelCount() const { return std::uint64_t(dims_.x) * dims_.y * dims_.z; }
  // Bytes of the per-node records (their capacity): the memory benchmark's accounting.
  std::size_t memoryBytes() const { return records_.capacity() * sizeof(Record); }

 private:
  struct Record {
    std::uint32_t parent = kNoNode;
    std::uint32_t first_child = kNoNode;
    glm::u32vec3 coord{0};
    std::uint8_t child_count = 0;
    std::uint8_t level = 0;
  };
  static_assert(sizeof(Record) == 24);

  glm::u32vec3 dims_{0};
  std::uint32_t brick_ = kDefaultBrickSize;
  std::vector<glm::u32vec3> level_dims_, level_bricks_;
  std::vector<std::uint32_t> level_begin_;  // size levelCount() + 1
  std::vector<Record> records_;
};

}  // namespace volroam
