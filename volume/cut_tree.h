// The tree the cut problem runs on (ALGORITHMS.md sections 2-5): topology with contiguous
// children, per-node box, voxels, distortion D(b), transparency and GPU residency. Built from an
// OctreeLayout plus per-node D and transparency, or from the `cut-solve` JSON format (no boxes:
// there I(b) = 1 and the JSON `error` is E(b) directly).
#pragma once

#include <array>
#include <cmath>
#include <cstdint>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include <glm/common.hpp>
#include <glm/vec3.hpp>
#include <glm/vec4.hpp>
#include <nlohmann/json_fwd.hpp>

#include "volume/expected.h"
#include "volume/octree.h"

namespace volroam {

// A view frustum as planes (a, b, c, d) with a*x + b*y + c*z + d >= 0 inside, in finest-voxel
// coordinates.
using Frustum = std::array<glm::dvec4, 6>;

// True when the box [lo, hi] lies entirely outside one of the frustum's planes.
bool boxOutsideFrustum(glm::dvec3 lo, glm::dvec3 hi, const Frustum& frustum);

// Point of interest in finest-voxel coordinates and the importance exponent of section 2. With
// frusta (both eyes'), a node whose box is outside all of them has I(b) = 0: it is never split
// this frame and is the first to be collapsed (FRAME.md: one cut for both eyes).
struct Importance {
  glm::dvec3 pi{0.0};
  double exponent = 1.0;
  std::vector<Frustum> frusta;  // empty: no view restriction
};

class CutTree {
 public:
  CutTree() = default;
  // distortion[b] = D(b); transparent[b] != 0 for nodes the TF maps to zero opacity.
  static CutTree fromLayout(const OctreeLayout& layout, std::vector<double> distortion,
                            std::vector<std::uint8_t> transparent);
  // General tree: parent[0] == kNoNode, every other node's parent has a smaller id, and each
  // node's children are contiguous ids (breadth-first numbering). No boxes: I(b) = 1.
  static CutTree fromParents(const std::vector<std::uint32_t>& parent, std::vector<double> error,
                             std::vector<std::uint64_t> voxels, std::vector<std::uint8_t> resident);

  std::uint32_t size() const { return size_; }
  std::uint32_t root() const { return 0; }
  std::uint32_t parent(std::uint32_t b) const { return parent_[b]; }
  std::uint32_t firstChild(std::uint32_t b) const { return hot_[b].first_child; }
  std::uint32_t childCount(std::uint32_t b) const { return hot_[b].child_count; }
  bool isLeaf(std::uint32_t b) const { return hot_[b].child_count == 0; }
  std::uint64_t totalVoxels() const { return total_voxels_; }
  void setTotalVoxels(std::uint64_t n) { total_voxels_ = n; }

  // Transparency after normalisation: a node is transparent when flagged, when an ancestor is,
  // or when all its children are (it then covers no visible leaf).
  bool transparent(std::uint32_t b) const { return data_[b].transparent(); }
  // m(b): non-transparent children.
  std::uint32_t visibleChildren(std::uint32_t b) const { return data_[b].visible_children; }
  // Non-transparent leaves below (or equal to) b, counted: O(subtree) (not kept per node).
  std::uint64_t visibleLeaves(std::uint32_t b) const;
  // A node the split loop may split: visible, with at least one visible child.
  bool splittable(std::uint32_t b) const { return !transparent(b) && data_[b].visible_children > 0; }

  double distortion(std::uint32_t b) const { return data_[b].distortion; }
  std::vector<double> distortions() const;
  // A TF change: new D for every node and new transparency flags (O(K), outside the frame).
  void setDistortionAndTransparency(std::vector<double> distortion,
                                    std::vector<std::uint8_t> transparent);

  bool resident(std::uint32_t b) const { return residency_view_ ? view_resident_[b] != 0 : data_[b].resident != 0; }
  void setResident(std::uint32_t b, bool r) {
    if (residency_view_) view_resident_[b] = r ? 1 : 0;
    else data_[b].resident = r ? 1 : 0;
  }
  // A tree with this one's topology and per-node data (D, diag, transparency, octants: shared, not
  // copied) and residency of its own (1 byte per node instead of a 16-byte NodeData copy): BrickCache's
  // tree, whose residency is "in RAM" (docs/BENCHMARKS.md, Streaming, memory). This tree may go on
  // setting its own residency while the view is read on another thread (their bytes are distinct);
  // a D or transparency change (setDistortionAndTransparency) of either first takes a private copy
  // of the data, so the other keeps what it had. All residency starts false.
  CutTree residencyView() const;
  bool isResidencyView() const { return residency_view_; }
  bool sharesData(const CutTree& other) const { return data_.sameStore(other.data_); }

  bool hasBoxes() const { return has_boxes_; }
  // I(b) = (diag / (diag + dist(PI, box)))^exponent; 1 without boxes.
  double importance(std::uint32_t b, const Importance& imp) const;
  // E(b) = I(b) * D(b).
  double error(std::uint32_t b, const Importance& imp) const {
    const NodeData& n = data_[b];
    if (!has_boxes_) return n.distortion;
    const Hot& h = hot_[b];
    if (imp.frusta.empty() && imp.exponent == 1.0) return distanceImportance(h.lo, h.hi, n.diag, imp.pi) * n.distortion;
    return importanceOf(h.lo, h.hi, n.diag, imp) * n.distortion;
  }
  // What E(b) needs, as a copy: the updater keeps these in dense arrays indexed by cut position
  // (copied once when a node enters the cut), so its per-frame pass never touches tree-sized
  // arrays (flat time in the dataset size).
  struct ErrorTerms {
    glm::vec3 lo{0.0f}, hi{0.0f};
    float diag = 0.0f;
    double distortion = 0.0;
  };
  ErrorTerms errorTerms(std::uint32_t b) const {
    const Hot& h = hot_[b];
    const NodeData& n = data_[b];
    return {h.lo, h.hi, n.diag, n.distortion};
  }

  // What a node's parent reads of it (a split key made exact, the upload count and bound terms
  // of a node entering the cut), 16 bytes, in an array by node id: a sibling group (contiguous
  // ids) is 2-3 cache lines instead of the 6 of its full records (flat time in the tree size).
  struct NodeData {
    double distortion = 0.0;
    float diag = 0.0f;
    std::uint16_t visible_children = 0;  // m(b)
    // Residency of the tree that owns this array (read it through CutTree::resident: a residency
    // view keeps its own). A byte of its own, apart from the bits its views read.
    std::uint8_t resident = 0;
    std::uint8_t bits = 0;  // bits 0-2: which octant of its parent's box (octreeBoxes()); bit 3: transparent
    static constexpr std::uint8_t kTransparentBit = 8;
    unsigned octant() const { return bits & 7u; }
    bool transparent() const { return (bits & kTransparentBit) != 0; }
    void setTransparent(bool on) { bits = static_cast<std::uint8_t>(on ? bits | kTransparentBit : bits & ~kTransparentBit); }
    void setOctant(unsigned o) { bits = static_cast<std::uint8_t>((bits & ~7u) | (o & 7u)); }
  };
  static_assert(sizeof(NodeData) == 16);
  const NodeData& data(std::uint32_t b) const { return data_[b]; }
  // With octree boxes (fromLayout, checked when built: every child's box is its octant of the
  // parent's box, split at lo + childHalf(parent) and clipped to the parent), a child's box
  // follows from its parent's box and its octant, so a parent's children need not be read for
  // their boxes. 0 when the tree has no such boxes.
  bool octreeBoxes() const { return octree_boxes_; }
  float childHalf(std::uint32_t b) const { return octree_boxes_ ? child_half_[hot_[b].level] : 0.0f; }
  // Makes the cut update read every child's box from the child's own record, as without octree
  // boxes (tests compare the two paths).
  void dropOctreeBoxes() { octree_boxes_ = false; }
  // Child box from the parent's box [lo, hi], mid = min(lo + childHalf(parent), hi) and the
  // child's octant (bit 0 x, 1 y, 2 z: the upper half); equal to the child's own box when
  // octreeBoxes().
  static void octantBox(glm::vec3 lo, glm::vec3 hi, glm::vec3 mid, std::uint32_t octant, glm::vec3& clo,
                        glm::vec3& chi) {
    const bool x = (octant & 1u) != 0, y = (octant & 2u) != 0, z = (octant & 4u) != 0;
    clo = glm::vec3(x ? mid.x : lo.x, y ? mid.y : lo.y, z ? mid.z : lo.z);
    chi = glm::vec3(x ? hi.x : mid.x, y ? hi.y : mid.y, z ? hi.z : mid.z);
  }
  // E(b) from a copy of its terms; equal to error(b, imp) while D(b) is unchanged.
  double error(const ErrorTerms& t, const Importance& imp) const {
    if (!has_boxes_) return t.distortion;
    if (imp.frusta.empty() && imp.exponent == 1.0) return distanceImportance(t.lo, t.hi, t.diag, imp.pi) * t.distortion;
    return importanceOf(t.lo, t.hi, t.diag, imp) * t.distortion;
  }
  static double importanceOf(glm::vec3 lo, glm::vec3 hi, float diag, const Importance& imp);
  // diag / (diag + dist(pi, box)): I(b) with exponent 1 and no frusta, inline for the hot paths
  // (importanceOf computes it the same way).
  static double distanceImportance(glm::vec3 lo_f, glm::vec3 hi_f, float diag_f, glm::dvec3 pi) {
    const glm::dvec3 lo(lo_f), hi(hi_f);
    const glm::dvec3 d = glm::max(glm::max(lo - pi, glm::dvec3(0.0)), pi - hi);
    const double dist = std::sqrt(d.x * d.x + d.y * d.y + d.z * d.z);
    const double diag = static_cast<double>(diag_f);
    return diag / (diag + dist);
  }
  // Bytes of the per-node arrays (their capacities), by array: the memory benchmark's accounting.
  // hot and parent are the topology, shared by this tree's copies (sharesTopology).
  struct MemoryUse {
    std::size_t hot = 0, data = 0, parent = 0, view_residency = 0, other = 0;
    std::size_t topology() const { return hot + parent; }
    std::size_t total() const { return hot + data + parent + view_residency + other; }
  };
  MemoryUse memoryUse() const;
  bool sharesTopology(const CutTree& other) const { return topology_ && topology_ == other.topology_; }
  glm::dvec3 boxLo(std::uint32_t b) const { return glm::dvec3(hot_[b].lo); }
  glm::dvec3 boxHi(std::uint32_t b) const { return glm::dvec3(hot_[b].hi); }

 private:
  void finishTopology(const std::vector<std::uint8_t>& transparent);
  void normaliseTransparency();

  void checkOctreeBoxes();

  // The rest of a node's record (with NodeData: 48 bytes per node, as one record was before),
  // aligned so that one record is one cache line's half.
  struct alignas(32) Hot {
    glm::vec3 lo{0.0f}, hi{0.0f};
    std::uint32_t first_child = kNoNode;
    std::uint16_t child_count = 0;
    std::uint8_t level = 0;  // octree level (octreeBoxes())
  };
  static_assert(sizeof(Hot) == 32);

  // What never changes once the tree is built (boxes, topology), shared by the copies of a tree: BrickCache copies the GPU cut's tree for S+ (docs/BENCHMARKS.md, Streaming, memory); the
  // per-copy state is data_ (D, flags, residency, transparency).
  struct Topology {
    std::vector<Hot> hot;
    std::vector<std::uint32_t> parent;
  };
  void setTopology(std::shared_ptr<const Topology> topology);
  std::shared_ptr<const Topology> topology_;
  const Hot* hot_ = nullptr;  // topology_'s arrays
  const std::uint32_t* parent_ = nullptr;
  std::uint32_t size_ = 0;
  // The per-node data, by id: copying a tree copies it, a residency view shares it (alias()).
  class NodeDataArray {
   public:
    NodeDataArray() = default;
    explicit NodeDataArray(std::size_t n) : store_(std::make_shared<std::vector<NodeData>>(n)), ptr_(store_->data()) {}
    NodeDataArray(const NodeDataArray& o) { *this = o; }
    NodeDataArray& operator=(const NodeDataArray& o) {
      if (this == &o) return *this;
      alias_ = o.alias_;
      store_ = o.alias_ || !o.store_ ? o.store_ : std::make_shared<std::vector<NodeData>>(*o.store_);
      ptr_ = store_ ? store_->data() : nullptr;
      return *this;
    }
    NodeDataArray(NodeDataArray&&) noexcept = default;  // the vector stays where it is: ptr_ stays valid
    NodeDataArray& operator=(NodeDataArray&&) noexcept = default;
    NodeDataArray alias() const {
      NodeDataArray a;
      a.store_ = store_;
      a.ptr_ = ptr_;
      a.alias_ = true;
      return a;
    }
    // Before a write other trees must not see: a private copy when the store is shared.
    void makeUnique() {
      if (store_ && store_.use_count() > 1) {
        store_ = std::make_shared<std::vector<NodeData>>(*store_);
        ptr_ = store_->data();
      }
    }
    bool sameStore(const NodeDataArray& o) const { return store_ && store_ == o.store_; }
    std::size_t capacityBytes() const { return store_ ? store_->capacity() * sizeof(NodeData) : 0; }
    const NodeData& operator[](std::size_t i) const { return ptr_[i]; }
    NodeData& operator[](std::size_t i) { return ptr_[i]; }

   private:
    std::shared_ptr<std::vector<NodeData>> store_;
    NodeData* ptr_ = nullptr;
    bool alias_ = false;  // copies of an alias share the store too
  };
  NodeDataArray data_;
  bool residency_view_ = false;
  std::vector<std::uint8_t> view_resident_;  // a residency view's own residency (empty otherwise)
  std::vector<float> child_half_;  // per level: the voxel extent of a child (octreeBoxes())
  bool octree_boxes_ = false;
  bool has_boxes_ = false;
  std::uint64_t total_voxels_ = 0;
};

// Every non-transparent leaf region covered by exactly one node of `cut`, no transparent node in
// it, |cut| <= max_bricks and non-resident cut nodes <= max_uploads. O(|cut| * depth).
Status checkCut(const CutTree& tree, std::span<const std::uint32_t> cut, std::uint64_t max_bricks,
                std::uint64_t max_uploads);
// Sum of E(b) over the cut divided by the tree's total voxels.
double cutError(const CutTree& tree, std::span<const std::uint32_t> cut, const Importance& imp);
std::uint32_t cutUploads(const CutTree& tree, std::span<const std::uint32_t> cut);

// The `volroam cut-solve` input: tree, start cut and budgets, ids renumbered breadth-first.
struct CutProblem {
  CutTree tree;
  std::vector<std::uint32_t> start_cut;     // internal ids
  std::vector<std::int64_t> external_id;    // internal id -> JSON id
  std::uint32_t budget_bricks = 0;
  std::uint32_t budget_uploads = 0;
};
// Validates (cycles, several roots, unknown parents, negative errors, a start cut that is not a
// cut, budgets below what any cut needs) and returns one line saying what is wrong.
Expected<CutProblem> parseCutProblem(const nlohmann::json& j);
// Fewest uploads of any cut, ignoring the brick budget (O(K) tree DP).
std::uint32_t minimumUploads(const CutTree& tree);

// SYNTHETIC per-node D for virtual volumes (timing runs and tests, never reported as a real
// error): a few random Gaussian "structures" in an otherwise smooth field, D(b) = voxels(b) *
// detail at the box centre * a level factor * noise, D = 0 at the finest level, then block
// monotonicity. Nodes whose box lies outside every structure's 3-sigma ball are transparent
// when `with_transparency` is set.
struct SyntheticField {
  std::vector<double> distortion;
  std::vector<std::uint8_t> transparent;
};
SyntheticField syntheticField(const OctreeLayout& layout, std::uint64_t seed,
                              bool with_transparency = false);

}  // namespace volroam
