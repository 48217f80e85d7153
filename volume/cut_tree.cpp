#include "volume/cut_tree.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>
#include <unordered_map>

#include <glm/common.hpp>
#include <glm/vector_relational.hpp>
#include <nlohmann/json.hpp>

namespace volroam {

CutTree CutTree::fromLayout(const OctreeLayout& layout, std::vector<double> distortion,
                            std::vector<std::uint8_t> transparent) {
  const std::size_t k = layout.nodeCount();
  VR_CHECK(distortion.size() == k && transparent.size() == k, "CutTree: per-node arrays of wrong size");
  CutTree t;
  auto topo = std::make_shared<Topology>();
  topo->hot.resize(k);
  t.data_ = NodeDataArray(k);
  topo->parent.resize(k);
  t.has_boxes_ = true;
  for (std::size_t b = 0; b < k; ++b) {
    const OctreeNode& n = layout.node(static_cast<std::uint32_t>(b));
    Hot& h = topo->hot[b];
    topo->parent[b] = n.parent;
    h.first_child = n.first_child;
    h.child_count = n.child_count;
    h.level = n.level;
    h.lo = glm::vec3(n.voxel_lo);
    h.hi = glm::vec3(n.voxel_hi);
    const glm::vec3 e = h.hi - h.lo;
    t.data_[b].diag = std::sqrt(e.x * e.x + e.y * e.y + e.z * e.z);
    t.data_[b].distortion = distortion[b];
  }
  t.setTopology(std::move(topo));
  for (int level = 0; level < layout.finest(); ++level)
    t.child_half_.push_back(static_cast<float>(std::uint64_t(layout.interior()) << (layout.finest() - level - 1)));
  t.child_half_.push_back(0.0f);
  t.total_voxels_ = layout.voxelCount();
  t.finishTopology(transparent);
  t.checkOctreeBoxes();
  return t;
}

// Every child's box is its octant of the parent's box (OctreeLayout: split at lo + the child
// extent, clipped to the volume, so to the parent): then octreeBoxes() and the octants are set,
// and the cut update derives children's boxes from their parent's instead of reading them.
void CutTree::checkOctreeBoxes() {
  octree_boxes_ = false;
  for (std::uint32_t b = 0; b < size(); ++b) {
    const Hot& h = hot_[b];
    if (h.child_count == 0) continue;
    if (h.level + 1u >= child_half_.size()) return;
    const float half = child_half_[h.level];
    const glm::vec3 mid = glm::min(h.lo + glm::vec3(half), h.hi);
    for (std::uint32_t c = h.first_child; c < h.first_child + h.child_count; ++c) {
      const Hot& ch = hot_[c];
      const glm::bvec3 upper = glm::greaterThan(ch.lo, h.lo);
      data_[c].setOctant((upper.x ? 1u : 0u) | (upper.y ? 2u : 0u) | (upper.z ? 4u : 0u));
      glm::vec3 lo, hi;
      octantBox(h.lo, h.hi, mid, data_[c].octant(), lo, hi);
      if (lo != ch.lo || hi != ch.hi || ch.level != h.level + 1) return;
    }
  }
  octree_boxes_ = true;
}

CutTree CutTree::fromParents(const std::vector<std::uint32_t>& parent, std::vector<double> error,
                             std::vector<std::uint64_t> voxels, std::vector<std::uint8_t> resident) {
  const std::size_t k = parent.size();
  VR_CHECK(k > 0 && parent[0] == kNoNode, "CutTree: node 0 must be the root");
  VR_CHECK(error.size() == k && voxels.size() == k && resident.size() == k,
           "CutTree: per-node arrays of wrong size");
  CutTree t;
  auto topo = std::make_shared<Topology>();
  topo->parent = parent;
  topo->hot.resize(k);
  t.data_ = NodeDataArray(k);
  for (std::uint32_t b = 1; b < k; ++b) {
    const std::uint32_t p = parent[b];
    VR_CHECK(p < b, "CutTree: parents must precede their children");
    Hot& h = topo->hot[p];
    if (h.child_count == 0) h.first_child = b;
    VR_CHECK(h.first_child + h.child_count == b, "CutTree: children must be contiguous");
    VR_CHECK(h.child_count < 0xffff, "CutTree: more than 65535 children");
    ++h.child_count;
  }
  t.setTopology(std::move(topo));
  t.total_voxels_ = 0;
  for (std::uint32_t b = 0; b < k; ++b) {
    if (t.hot_[b].child_count == 0) t.total_voxels_ += voxels[b];
    t.data_[b].distortion = error[b];
    t.data_[b].resident = resident[b] != 0 ? 1 : 0;
  }
  t.finishTopology(std::vector<std::uint8_t>(k, 0));
  return t;
}

void CutTree::finishTopology(const std::vector<std::uint8_t>& transparent) {
  for (std::uint32_t b = 0; b < size(); ++b) data_[b].setTransparent(transparent[b] != 0);
  normaliseTransparency();
}

void CutTree::setTopology(std::shared_ptr<const Topology> topology) {
  VR_CHECK(topology->parent.size() == topology->hot.size(), "CutTree: topology arrays of different sizes");
  topology_ = std::move(topology);
  hot_ = topology_->hot.data();
  parent_ = topology_->parent.data();
  size_ = static_cast<std::uint32_t>(topology_->hot.size());
}

CutTree CutTree::residencyView() const {
  CutTree v;
  v.topology_ = topology_;
  v.hot_ = hot_;
  v.parent_ = parent_;
  v.size_ = size_;
  v.data_ = data_.alias();
  v.child_half_ = child_half_;
  v.octree_boxes_ = octree_boxes_;
  v.has_boxes_ = has_boxes_;
  v.total_voxels_ = total_voxels_;
  v.residency_view_ = true;
  v.view_resident_.assign(size_, 0);
  return v;
}

std::uint64_t CutTree::visibleLeaves(std::uint32_t b) const {
  if (transparent(b)) return 0;
  if (isLeaf(b)) return 1;
  std::uint64_t n = 0;  // depth first (an explicit stack: trees are deep enough to matter)
  std::vector<std::uint32_t> stack{b};
  while (!stack.empty()) {
    const std::uint32_t x = stack.back();
    stack.pop_back();
    for (std::uint32_t c = firstChild(x); c < firstChild(x) + childCount(x); ++c) {
      if (transparent(c)) continue;
      if (isLeaf(c)) ++n;
      else stack.push_back(c);
    }
  }
  return n;
}

CutTree::MemoryUse CutTree::memoryUse() const {
  MemoryUse m;
  if (topology_) {
    m.hot = topology_->hot.capacity() * sizeof(Hot);
    m.parent = topology_->parent.capacity() * sizeof(std::uint32_t);
  }
  m.data = data_.capacityBytes();
  m.view_residency = view_resident_.capacity();
  m.other = child_half_.capacity() * sizeof(float);
  return m;
}

std::vector<double> CutTree::distortions() const {
  std::vector<double> d(size());
  for (std::uint32_t b = 0; b < size(); ++b) d[b] = data_[b].distortion;
  return d;
}

void CutTree::setDistortionAndTransparency(std::vector<double> distortion,
                                           std::vector<std::uint8_t> transparent) {
  VR_CHECK(distortion.size() == size() && transparent.size() == size(),
           "CutTree: per-node arrays of wrong size");
  data_.makeUnique();  // a residency view (or the tree it views) keeps the D it had
  for (std::uint32_t b = 0; b < size(); ++b) {
    data_[b].distortion = distortion[b];
    data_[b].setTransparent(transparent[b] != 0);
  }
  normaliseTransparency();
}

void CutTree::normaliseTransparency() {
  const std::uint32_t k = size();
  for (std::uint32_t b = 1; b < k; ++b)
    if (data_[parent_[b]].transparent()) data_[b].setTransparent(true);
  for (std::uint32_t b = k; b-- > 0;) {
    const Hot& h = hot_[b];
    NodeData& n = data_[b];
    std::uint32_t visible = 0;
    for (std::uint32_t i = 0; i < h.child_count; ++i)
      if (!data_[h.first_child + i].transparent()) ++visible;
    if (h.child_count > 0 && visible == 0) n.setTransparent(true);
    n.visible_children = static_cast<std::uint16_t>(n.transparent() ? 0 : visible);
  }
}

bool boxOutsideFrustum(glm::dvec3 lo, glm::dvec3 hi, const Frustum& frustum) {
  for (const glm::dvec4& p : frustum) {
    // The box corner farthest along the plane's normal: if even it is outside, all are.
    const glm::dvec3 far{p.x >= 0.0 ? hi.x : lo.x, p.y >= 0.0 ? hi.y : lo.y, p.z >= 0.0 ? hi.z : lo.z};
    if (p.x * far.x + p.y * far.y + p.z * far.z + p.w < 0.0) return true;
  }
  return false;
}

double CutTree::importance(std::uint32_t b, const Importance& imp) const {
  if (!has_boxes_) return 1.0;
  const Hot& h = hot_[b];
  return importanceOf(h.lo, h.hi, data_[b].diag, imp);
}

double CutTree::importanceOf(glm::vec3 lo_f, glm::vec3 hi_f, float diag_f, const Importance& imp) {
  const glm::dvec3 lo(lo_f), hi(hi_f);
  if (!imp.frusta.empty() &&
      std::all_of(imp.frusta.begin(), imp.frusta.end(),
                  [&](const Frustum& f) { return boxOutsideFrustum(lo, hi, f); }))
    return 0.0;
  const double i = distanceImportance(lo_f, hi_f, diag_f, imp.pi);
  return imp.exponent == 1.0 ? i : std::pow(i, imp.exponent);
}

namespace {

std::string nameOf(std::uint32_t b, std::span<const std::int64_t> names) {
  return std::to_string(names.empty() ? std::int64_t(b) : names[b]);
}

Status checkCutNamed(const CutTree& tree, std::span<const std::uint32_t> cut,
                     std::uint64_t max_bricks, std::uint64_t max_uploads,
                     std::span<const std::int64_t> names) {
  // Marks are kept in a hash set so the check costs O(|cut| * depth), not O(K).
  std::unordered_map<std::uint32_t, int> in_cut;
  in_cut.reserve(cut.size() * 2);
  std::uint64_t uploads = 0;
  for (std::uint32_t b : cut) {
    if (b >= tree.size()) return makeError("cut node " + std::to_string(b) + " is not in the tree");
    if (!in_cut.emplace(b, 1).second) return makeError("node " + nameOf(b, names) + " is in the cut twice");
    if (tree.transparent(b))
      return makeError("node " + nameOf(b, names) + " is transparent but in the cut");
    if (!tree.resident(b)) ++uploads;
  }
  // No overlap: no cut node below another. `above`: the strict ancestors of the cut nodes.
  std::unordered_map<std::uint32_t, int> above;
  above.reserve(cut.size() * 2);
  for (std::uint32_t b : cut)
    for (std::uint32_t a = tree.parent(b); a != kNoNode; a = tree.parent(a)) {
      if (in_cut.count(a))
        return makeError("cut nodes " + nameOf(a, names) + " and " + nameOf(b, names) +
                         " overlap (" + nameOf(b, names) + " is below " + nameOf(a, names) + ")");
      above.emplace(a, 1);
    }
  // Every visible leaf covered: the path from the root to a visible leaf has only visible nodes, so
  // it meets a cut node exactly when every visible child of a node above the cut is in the cut or
  // above it (the root itself in one of them unless nothing is visible).
  if (!tree.transparent(tree.root()) && !in_cut.count(tree.root()) && !above.count(tree.root()))
    return makeError("the cut is empty but the tree has visible leaves");
  for (const auto& [a, unused] : above) {
    const std::uint32_t first = tree.firstChild(a);
    for (std::uint32_t c = first; c < first + tree.childCount(a); ++c)
      if (!tree.transparent(c) && !in_cut.count(c) && !above.count(c))
        return makeError("the cut leaves the visible node " + nameOf(c, names) + " uncovered (below " +
                         nameOf(a, names) + ", above no cut node)");
  }
  if (cut.size() > max_bricks)
    return makeError("the cut has " + std::to_string(cut.size()) + " bricks, more than " +
                     std::to_string(max_bricks));
  if (uploads > max_uploads)
    return makeError("the cut needs " + std::to_string(uploads) + " uploads, more than " +
                     std::to_string(max_uploads));
  return Ok{};
}

}  // namespace

Status checkCut(const CutTree& tree, std::span<const std::uint32_t> cut, std::uint64_t max_bricks,
                std::uint64_t max_uploads) {
  return checkCutNamed(tree, cut, max_bricks, max_uploads, {});
}

double cutError(const CutTree& tree, std::span<const std::uint32_t> cut, const Importance& imp) {
  double sum = 0.0;
  for (std::uint32_t b : cut) sum += tree.error(b, imp);
  return tree.totalVoxels() > 0 ? sum / static_cast<double>(tree.totalVoxels()) : sum;
}

std::uint32_t cutUploads(const CutTree& tree, std::span<const std::uint32_t> cut) {
  std::uint32_t n = 0;
  for (std::uint32_t b : cut) n += tree.resident(b) ? 0 : 1;
  return n;
}

std::uint32_t minimumUploads(const CutTree& tree) {
  const std::uint32_t k = tree.size();
  std::vector<std::uint32_t> best(k, 0);
  for (std::uint32_t b = k; b-- > 0;) {
    if (tree.transparent(b)) continue;
    const std::uint32_t self = tree.resident(b) ? 0 : 1;
    if (tree.visibleChildren(b) == 0) {
      best[b] = self;
      continue;
    }
    std::uint32_t below = 0;
    for (std::uint32_t i = 0; i < tree.childCount(b); ++i) {
      const std::uint32_t c = tree.firstChild(b) + i;
      if (!tree.transparent(c)) below += best[c];
    }
    best[b] = std::min(self, below);
  }
  return tree.transparent(tree.root()) ? 0 : best[tree.root()];
}

namespace {

Expected<std::int64_t> intField(const nlohmann::json& j, const char* key, const std::string& where) {
  if (!j.contains(key)) return makeError(where + ": missing \"" + key + "\"");
  const auto& v = j.at(key);
  if (!v.is_number_integer()) return makeError(where + ": \"" + key + "\" must be an integer");
  return v.get<std::int64_t>();
}

}  // namespace

Expected<CutProblem> parseCutProblem(const nlohmann::json& j) {
  if (!j.is_object()) return makeError("tree: the top level must be a JSON object");
  if (!j.contains("nodes") || !j.at("nodes").is_array() || j.at("nodes").empty())
    return makeError("tree: \"nodes\" must be a non-empty array");
  const auto& nodes = j.at("nodes");
  const std::size_t k = nodes.size();
  std::vector<std::int64_t> id(k), parent(k);
  std::vector<double> error(k);
  std::vector<std::uint64_t> voxels(k, 0);
  std::vector<std::uint8_t> resident(k, 0);
  std::unordered_map<std::int64_t, std::size_t> index;
  for (std::size_t i = 0; i < k; ++i) {
    const auto& n = nodes[i];
    const std::string where = "tree: nodes[" + std::to_string(i) + "]";
    if (!n.is_object()) return makeError(where + " must be an object");
    VR_TRY(id[i], intField(n, "id", where));
    VR_TRY(parent[i], intField(n, "parent", where));
    const std::string node = "tree: node " + std::to_string(id[i]);
    if (!n.contains("error") || !n.at("error").is_number())
      return makeError(node + ": \"error\" must be a number");
    error[i] = n.at("error").get<double>();
    if (!std::isfinite(error[i])) return makeError(node + ": error is not finite");
    if (error[i] < 0.0) return makeError(node + ": negative error " + std::to_string(error[i]));
    if (n.contains("voxels")) {
      VR_TRY(const std::int64_t v, intField(n, "voxels", node));
      if (v < 0) return makeError(node + ": negative voxels");
      voxels[i] = static_cast<std::uint64_t>(v);
    }
    if (n.contains("resident")) {
      if (!n.at("resident").is_boolean()) return makeError(node + ": \"resident\" must be true or false");
      resident[i] = n.at("resident").get<bool>() ? 1 : 0;
    }
    if (!index.emplace(id[i], i).second)
      return makeError("tree: node id " + std::to_string(id[i]) + " appears twice");
  }
  std::size_t root = k;
  std::vector<std::vector<std::size_t>> children(k);
  for (std::size_t i = 0; i < k; ++i) {
    if (parent[i] == -1) {
      if (root != k)
        return makeError("tree: several roots: nodes " + std::to_string(id[root]) + " and " +
                         std::to_string(id[i]) + " both have parent -1");
      root = i;
      continue;
    }
    const auto it = index.find(parent[i]);
    if (it == index.end())
      return makeError("tree: node " + std::to_string(id[i]) + ": unknown parent " +
                       std::to_string(parent[i]));
    if (it->second == i) return makeError("tree: cycle: node " + std::to_string(id[i]) + " is its own parent");
    children[it->second].push_back(i);
  }
  if (root == k) return makeError("tree: no root (no node has parent -1): the parent links form a cycle");
  // Breadth-first renumbering: children become contiguous ids.
  std::vector<std::size_t> order{root};
  std::vector<std::uint32_t> new_id(k, kNoNode);
  new_id[root] = 0;
  for (std::size_t h = 0; h < order.size(); ++h)
    for (std::size_t c : children[order[h]]) {
      new_id[c] = static_cast<std::uint32_t>(order.size());
      order.push_back(c);
    }
  if (order.size() != k) {
    for (std::size_t i = 0; i < k; ++i)
      if (new_id[i] == kNoNode)
        return makeError("tree: cycle: node " + std::to_string(id[i]) +
                         " is not reachable from the root " + std::to_string(id[root]));
  }
  std::vector<std::uint32_t> p(k);
  std::vector<double> e(k);
  std::vector<std::uint64_t> v(k);
  std::vector<std::uint8_t> r(k);
  CutProblem prob;
  prob.external_id.resize(k);
  for (std::size_t n = 0; n < k; ++n) {
    const std::size_t i = order[n];
    p[n] = parent[i] == -1 ? kNoNode : new_id[index.at(parent[i])];
    e[n] = error[i];
    v[n] = voxels[i];
    r[n] = resident[i];
    prob.external_id[n] = id[i];
  }
  prob.tree = CutTree::fromParents(p, std::move(e), std::move(v), std::move(r));

  VR_TRY(const std::int64_t total, intField(j, "total_voxels", "tree"));
  if (total <= 0) return makeError("tree: \"total_voxels\" must be positive");
  prob.tree.setTotalVoxels(static_cast<std::uint64_t>(total));
  VR_TRY(const std::int64_t bricks, intField(j, "budget_bricks", "tree"));
  VR_TRY(const std::int64_t uploads, intField(j, "budget_uploads", "tree"));
  if (bricks < 0 || uploads < 0) return makeError("tree: budgets must not be negative");
  if (bricks > std::numeric_limits<std::uint32_t>::max() / 2 ||
      uploads > std::numeric_limits<std::uint32_t>::max() / 2)
    return makeError("tree: budgets are too large");
  prob.budget_bricks = static_cast<std::uint32_t>(bricks);
  prob.budget_uploads = static_cast<std::uint32_t>(uploads);

  if (!j.contains("cut") || !j.at("cut").is_array()) return makeError("tree: \"cut\" must be an array of node ids");
  for (const auto& c : j.at("cut")) {
    if (!c.is_number_integer()) return makeError("tree: \"cut\" must be an array of node ids");
    const auto it = index.find(c.get<std::int64_t>());
    if (it == index.end())
      return makeError("tree: start cut: unknown node " + std::to_string(c.get<std::int64_t>()));
    prob.start_cut.push_back(new_id[it->second]);
  }
  const Status cut_ok = checkCutNamed(prob.tree, prob.start_cut, std::uint64_t(-1),
                                      std::uint64_t(-1), prob.external_id);
  if (!cut_ok) return makeError("tree: the start cut is not a cut: " + cut_ok.error().message);
  if (prob.budget_bricks < 1)
    return makeError("tree: budget_bricks 0 is below the 1 brick any cut needs");
  const std::uint32_t min_up = minimumUploads(prob.tree);
  if (prob.budget_uploads < min_up)
    return makeError("tree: budget_uploads " + std::to_string(prob.budget_uploads) +
                     " is below the " + std::to_string(min_up) + " uploads any cut needs");
  return prob;
}

SyntheticField syntheticField(const OctreeLayout& layout, std::uint64_t seed, bool with_transparency) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  const glm::dvec3 dims(layout.dims());
  struct Blob {
    glm::dvec3 centre;
    double sigma, weight;
  };
  std::vector<Blob> blobs(12);
  const double size = std::max({dims.x, dims.y, dims.z});
  for (Blob& b : blobs) {
    b.centre = glm::dvec3(unit(rng), unit(rng), unit(rng)) * dims;
    b.sigma = size * (0.03 + 0.12 * unit(rng));
    b.weight = 0.5 + 2.0 * unit(rng);
  }
  const std::size_t k = layout.nodeCount();
  SyntheticField f;
  f.distortion.assign(k, 0.0);
  f.transparent.assign(k, 0);
  for (std::uint32_t id = 0; id < k; ++id) {
    const OctreeNode& n = layout.node(id);
    const glm::dvec3 lo(n.voxel_lo), hi(n.voxel_hi);
    const glm::dvec3 c = (lo + hi) * 0.5;
    double detail = 0.02;
    bool near_any = false;
    for (const Blob& b : blobs) {
      const glm::dvec3 d = glm::max(glm::max(lo - b.centre, glm::dvec3(0.0)), b.centre - hi);
      if (std::sqrt(d.x * d.x + d.y * d.y + d.z * d.z) < 3.0 * b.sigma) near_any = true;
      const glm::dvec3 e = c - b.centre;
      detail += b.weight * std::exp(-(e.x * e.x + e.y * e.y + e.z * e.z) / (2.0 * b.sigma * b.sigma));
    }
    if (with_transparency && !near_any) f.transparent[id] = 1;
    if (n.level == layout.finest() || f.transparent[id]) continue;
    const double coarseness = 1.0 - std::pow(0.5, layout.finest() - n.level);
    f.distortion[id] = static_cast<double>(n.voxels()) * detail * coarseness * (0.5 + unit(rng));
  }
  for (std::uint32_t id = static_cast<std::uint32_t>(k); id-- > 0;) {
    double sum = 0.0;
    const std::uint32_t first = layout.firstChild(id);
    for (std::uint32_t c = first; c < first + layout.childCount(id); ++c) sum += f.distortion[c];
    f.distortion[id] = std::max(f.distortion[id], sum);
  }
  return f;
}

}  // namespace volroam
