#include "volume/cut_update.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <functional>
#include <limits>
#include <queue>
#include <unordered_set>

#include <glm/common.hpp>

namespace volroam {
namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();
// improved-net: a split into a single visible child uses no extra brick, so its gain per extra
// brick is unbounded; this factor ranks such splits above the others while keeping their order.
constexpr double kSingleChildBoost = 1e6;

}  // namespace

std::string_view priorityName(CutPriority p) {
  switch (p) {
    case CutPriority::Naive: return "naive";
    case CutPriority::Improved: return "improved";
    case CutPriority::ImprovedNet: return "improved-net";
    case CutPriority::ImprovedUpload: return "improved-upload";
    case CutPriority::Ours: return "ours";
    case CutPriority::Lagrangian: return "lagrangian";
  }
  return "?";
}

Expected<CutPriority> parsePriority(std::string_view name) {
  if (name == "naive") return CutPriority::Naive;
  if (name == "improved") return CutPriority::Improved;
  if (name == "improved-net") return CutPriority::ImprovedNet;
  if (name == "improved-upload") return CutPriority::ImprovedUpload;
  if (name == "ours") return CutPriority::Ours;
  if (name == "lagrangian") return CutPriority::Lagrangian;
  return makeError("unknown cut priority \"" + std::string(name) +
                   "\" (expected naive, improved, improved-net, improved-upload, ours or lagrangian)");
}

std::string_view stopRuleName(StopRule r) {
  switch (r) {
    case StopRule::ZeroError: return "zero-error";
    case StopRule::UploadBudget: return "upload-budget";
    case StopRule::CollapseCost: return "collapse-cost";
    case StopRule::CollapseUploads: return "collapse-uploads";
    case StopRule::NoCollapsible: return "no-collapsible";
    case StopRule::OperationCap: return "operation-cap";
  }
  return "?";
}

CutUpdater::CutUpdater(CutTree& tree, CutUpdateOptions options)
    : tree_(tree), opt_(options), floor_path_(resolveFloorTestPath(options.floor_test)) {
  resetToRoot();
}

void CutUpdater::resetToRoot() {
  const bool visible = tree_.size() > 0 && !tree_.transparent(tree_.root());
  const std::uint32_t root = tree_.root();
  VR_CHECK(setCut(visible ? std::span<const std::uint32_t>(&root, 1)
                          : std::span<const std::uint32_t>()).ok(),
           "CutUpdater: the root is not a cut");
}

Status CutUpdater::setCut(std::span<const std::uint32_t> cut) {
  VR_TRY_STATUS(checkCut(tree_, cut, std::uint64_t(-1), std::uint64_t(-1)));
  const std::uint32_t k = tree_.size();
  cut_.clear();
  cut_rec_.clear();
  split_cold_.clear();
  split_slot_.clear();
  split_terms_ = SplitTermArrays{};
  coll_.clear();
  coll_rec_.clear();
  st_.reset(k);
  // Handles are cut positions and C slots, so the queues' handle arrays grow with |S|, not the tree.
  split_.reset(static_cast<std::uint32_t>(cut.size()));
  collapse_.reset(static_cast<std::uint32_t>(cut.size()));
  dl_.clear();
  touched_list_.clear();
  for (std::uint32_t b : cut) addToCut(b);
  for (std::uint32_t t : touched_list_) st_[t].touched = 0;
  touched_list_.clear();
  rebuildHeaps();
  refreshErrors();
  return Ok{};
}

// ---- bookkeeping -------------------------------------------------------------------------

void CutUpdater::touch(std::uint32_t b) {
  if (st_[b].touched) return;
  st_[b].touched = 1;
  st_[b].was_in_cut = inCut(b) ? 1 : 0;
  touched_list_.push_back(b);
}

double CutUpdater::perBrick(double value, std::uint32_t m, bool for_split) const {
  switch (opt_.priority) {
    case CutPriority::Naive: return value;
    case CutPriority::Improved: return value / static_cast<double>(std::max<std::uint32_t>(m, 1));
    case CutPriority::ImprovedNet:
      if (m > 1) return value / static_cast<double>(m - 1);
      return for_split ? value * kSingleChildBoost : kInf;
    case CutPriority::ImprovedUpload:  // splits go through uploadPriced()
    case CutPriority::Ours:
    case CutPriority::Lagrangian:
      return m > 1 ? value / static_cast<double>(m - 1) : kInf;
  }
  return value;
}

double CutUpdater::nodeError(std::uint32_t b) const {
  if (inCut(b)) return cut_rec_[st_[b].cut_pos].err;
  if (st_[b].c_pos != kNoNode) return coll_rec_[st_[b].c_pos].err;
  return tree_.error(b, imp_);
}

double CutUpdater::childErrorSum(std::uint32_t b) const {
  double sum = 0.0;
  const std::uint32_t first = tree_.firstChild(b);
  for (std::uint32_t i = 0; i < tree_.childCount(b); ++i)
    if (!tree_.transparent(first + i)) sum += tree_.error(first + i, imp_);
  return sum;
}

double CutUpdater::cutChildErrorSum(std::uint32_t p) const {
  if (st_[p].c_pos != kNoNode) return coll_rec_[st_[p].c_pos].child_sum;
  double sum = 0.0;
  const std::uint32_t first = tree_.firstChild(p);
  for (std::uint32_t i = 0; i < tree_.childCount(p); ++i)
    if (inCut(first + i)) sum += cut_rec_[st_[first + i].cut_pos].err;
  return sum;
}

std::uint32_t CutUpdater::countChildUploads(std::uint32_t b) const {
  std::uint32_t uploads = 0;
  const std::uint32_t first = tree_.firstChild(b);
  for (std::uint32_t i = 0; i < tree_.childCount(b); ++i)
    if (!tree_.transparent(first + i) && !tree_.resident(first + i)) ++uploads;
  return uploads;
}

// The count is cached while b is in S (residency of its children changes only at the end of a
// frame, where finishFrame refreshes it), so the O(N) refresh does not touch the children.
double CutUpdater::uploadPriced(std::uint32_t b, double gain) const {
  const std::uint32_t m = tree_.visibleChildren(b);
  const std::uint32_t uploads = inCut(b) ? cut_rec_[st_[b].cut_pos].child_uploads : countChildUploads(b);
  const double extra = static_cast<double>(m - 1);
  const double cost = std::max(static_cast<double>(uploads) + extra * kappa_, 0.25);
  return (gain - lambda_ * extra) / cost;
}

double CutUpdater::splitPriority(std::uint32_t b) const {
  const double e = nodeError(b);
  if (opt_.priority == CutPriority::Naive) return e;
  if (uploadKeys()) return uploadPriced(b, e - childErrorSum(b));
  return perBrick(e - childErrorSum(b), tree_.visibleChildren(b), true);
}

// The children's terms the lower bound of their errors needs, copied when b enters S. The reach:
// the largest distance from a point of box(b) to a visible child's box (a maximum over b's
// corners, the distance to a box being convex), so dist(PI, child) <= dist(PI, b) + reach for
// every child; half of b's diagonal for octree children, which all touch b's centre.
void CutUpdater::copyChildTerms(CutRec& r) const {
  r.child_distortion = 0.0;
  r.child_diag = std::numeric_limits<float>::max();
  double reach = 0.0;
  const glm::dvec3 lo(r.terms.lo), hi(r.terms.hi);
  if (tree_.octreeBoxes()) {  // the same per-axis terms, for the two halves of each axis
    const glm::dvec3 mid(childMid(r));
    double sq[3][2];
    for (int a = 0; a < 3; ++a)
      for (int u = 0; u < 2; ++u) {
        const double clo = u ? mid[a] : lo[a], chi = u ? hi[a] : mid[a];
        const double dlo = std::max(std::max(clo - lo[a], 0.0), lo[a] - chi);
        const double dhi = std::max(std::max(clo - hi[a], 0.0), hi[a] - chi);
        const double d = std::max(dlo, dhi);
        sq[a][u] = d * d;
      }
    for (std::uint32_t c = r.first_child; c < r.first_child + r.child_count; ++c) {
      const CutTree::NodeData& n = tree_.data(c);
      if (n.transparent()) continue;
      r.child_distortion += n.distortion;
      r.child_diag = std::min(r.child_diag, n.diag);
      const unsigned o = n.octant();
      reach = std::max(reach, std::sqrt(sq[0][o & 1u] + sq[1][(o >> 1) & 1u] + sq[2][(o >> 2) & 1u]));
    }
  } else {
    for (std::uint32_t c = r.first_child; c < r.first_child + r.child_count; ++c) {
      if (tree_.transparent(c)) continue;
      const CutTree::ErrorTerms t = tree_.errorTerms(c);
      r.child_distortion += t.distortion;
      r.child_diag = std::min(r.child_diag, t.diag);
      // The farthest corner of box(b) from the child's box, axis by axis: the squared distance is
      // a sum over the axes and each axis picks lo or hi on its own, so the corner of the largest
      // per-axis terms is the farthest (the same value, bit for bit, as the maximum over all
      // eight corners: float addition and sqrt are monotone).
      const glm::dvec3 clo(t.lo), chi(t.hi);
      const glm::dvec3 dlo = glm::max(glm::max(clo - lo, glm::dvec3(0.0)), lo - chi);
      const glm::dvec3 dhi = glm::max(glm::max(clo - hi, glm::dvec3(0.0)), hi - chi);
      const glm::dvec3 d = glm::max(dlo, dhi);
      reach = std::max(reach, std::sqrt(d.x * d.x + d.y * d.y + d.z * d.z));
    }
  }
  // Rounded up (a float copy), and never more than b's diagonal (the bound used before).
  r.child_reach = std::min(static_cast<float>(reach * (1.0 + 1e-6) + 1e-6), r.terms.diag);
}

// The key's per-node constants (CutRec::key_price etc.), after m(b), u(b) or the children's
// terms changed: the same expressions splitKey and pricedBelowFloor evaluate, so bit-identical.
void CutUpdater::setKeyTerms(CutRec& r) const {
  r.key_price = static_cast<double>(r.visible_children - 1);
  r.key_cost = std::max(static_cast<double>(r.child_uploads) + r.key_price * kappa_, 0.25);
  r.child_coef = (1.0 - 1e-6) * static_cast<double>(r.child_diag) * r.child_distortion;
}

// A lower bound of sum E(c) over b's visible children from b's record alone: dist(PI, child) <=
// dist(PI, b) + reach (copyChildTerms) and I(c) >= d / (d + that), d = the smallest child
// diagonal. Exact without boxes (I = 1); 0 with frusta (a child may be culled).
double CutUpdater::childErrorLowerBound(const CutRec& r) const {
  if (!tree_.hasBoxes()) return r.child_distortion;
  if (!imp_.frusta.empty()) return 0.0;
  const double far = r.dist + static_cast<double>(r.child_reach);
  const double cd = static_cast<double>(r.child_diag);
  double i = cd / (cd + far);
  if (imp_.exponent != 1.0) i = std::pow(i, imp_.exponent);
  return (1.0 - 1e-6) * i * r.child_distortion;  // margin for float boxes
}

// E(b) and dist(PI, box(b)) from b's record, one box distance per node and frame (the refresh's
// inner loop); E(b) is computed as CutTree::error computes it, so it is bit-identical.
void CutUpdater::refreshRecord(CutRec& r) const {
  if (!tree_.hasBoxes()) {
    r.err = r.terms.distortion;
    return;
  }
  const glm::dvec3 lo(r.terms.lo), hi(r.terms.hi);
  if (!imp_.frusta.empty()) {  // the children's bound is 0 with frusta: no distance needed
    r.err = tree_.error(r.terms, imp_);
    return;
  }
  const glm::dvec3 d = glm::max(glm::max(lo - imp_.pi, glm::dvec3(0.0)), imp_.pi - hi);
  r.dist = std::sqrt(d.x * d.x + d.y * d.y + d.z * d.z);
  const double diag = static_cast<double>(r.terms.diag);
  const double i = diag / (diag + r.dist);
  r.err = (imp_.exponent == 1.0 ? i : std::pow(i, imp_.exponent)) * r.terms.distortion;
}

// An upper bound of the exact split key from b's record alone (E(b) minus a lower bound of its
// children's errors), so the per-frame rekey of S's queue never touches tree-sized arrays; the
// top is made exact lazily (splitTop).
double CutUpdater::splitBound(const CutRec& r) const {
  if (opt_.priority == CutPriority::Naive) return r.err;
  return splitKey(r.err - childErrorLowerBound(r), r.visible_children, r.child_uploads);
}

// splitPriority(b) for a cut node from its record (bit-identical: the same sums in the same
// order), so a refinement reads only b's children from the tree.
double CutUpdater::exactSplitKey(const CutRec& r) const {
  if (opt_.priority == CutPriority::Naive) return r.err;
  double sum = 0.0;
  if (simpleOctree()) {
    const ChildAxes axes = childAxes(r);
    for (std::uint32_t c = r.first_child; c < r.first_child + r.child_count; ++c) {
      const CutTree::NodeData& n = tree_.data(c);
      if (!n.transparent()) sum += childError(axes, n);
    }
  } else {
    const glm::vec3 mid = childMid(r);
    for (std::uint32_t c = r.first_child; c < r.first_child + r.child_count; ++c)
      if (!tree_.transparent(c)) sum += childError(r, mid, c);
  }
  return splitKey(r.err - sum, r.visible_children, r.child_uploads);
}

// The per-axis squared distances from the PI to the lower and upper halves of r's box (split at
// childMid): the distance to an octree child's box is then three picks and a sum, the same terms
// in the same order as CutTree::distanceImportance on the child's own box (bit-identical).
CutUpdater::ChildAxes CutUpdater::childAxes(const CutRec& r) const {
  const glm::dvec3 lo(r.terms.lo), hi(r.terms.hi), mid(childMid(r));
  ChildAxes axes;
  for (int a = 0; a < 3; ++a) {
    const double p = imp_.pi[a];
    const double dl = std::max(std::max(lo[a] - p, 0.0), p - mid[a]);
    const double du = std::max(std::max(mid[a] - p, 0.0), p - hi[a]);
    axes.sq[a][0] = dl * dl;
    axes.sq[a][1] = du * du;
  }
  return axes;
}

// Where b's children's boxes split b's (CutTree::octantBox), for childError.
glm::vec3 CutUpdater::childMid(const CutRec& r) const {
  return glm::min(r.terms.lo + glm::vec3(r.child_half), r.terms.hi);
}

// E(c) for a child c of the cut node of record r, equal to tree_.error(c, imp_) bit for bit: with
// octree boxes c's box comes from r's box and c's octant, so only c's 16-byte NodeData is read.
double CutUpdater::childError(const CutRec& r, glm::vec3 mid, std::uint32_t c) const {
  if (!tree_.hasBoxes() || !tree_.octreeBoxes()) return tree_.error(c, imp_);
  const CutTree::NodeData& n = tree_.data(c);
  glm::vec3 lo, hi;
  CutTree::octantBox(r.terms.lo, r.terms.hi, mid, n.octant(), lo, hi);
  if (imp_.frusta.empty() && imp_.exponent == 1.0)
    return CutTree::distanceImportance(lo, hi, n.diag, imp_.pi) * n.distortion;
  return CutTree::importanceOf(lo, hi, n.diag, imp_) * n.distortion;
}

// A split key from its gain (exact or a bound), m(b) and b's non-resident visible children.
double CutUpdater::splitKey(double gain, std::uint32_t visible_children, std::uint32_t child_uploads) const {
  if (opt_.priority == CutPriority::Naive) return gain;
  if (uploadKeys()) {
    const double extra = static_cast<double>(visible_children - 1);
    const double cost = std::max(static_cast<double>(child_uploads) + extra * kappa_, 0.25);
    return (gain - lambda_ * extra) / cost;
  }
  return perBrick(gain, visible_children, true);
}

double CutUpdater::collapseKey(const CollRec& r) const {
  if (opt_.priority == CutPriority::Naive) return r.err;
  return perBrick(r.err - r.child_sum, r.visible_children, false);
}

double CutUpdater::collapsePriority(std::uint32_t p) const {
  if (st_[p].c_pos != kNoNode) return collapseKey(coll_rec_[st_[p].c_pos]);
  const double e = tree_.error(p, imp_);
  if (opt_.priority == CutPriority::Naive) return e;
  return perBrick(e - cutChildErrorSum(p), tree_.visibleChildren(p), false);
}

int CutUpdater::uploadChange(std::uint32_t p) const {
  int change = tree_.resident(p) ? 0 : 1;
  const std::uint32_t first = tree_.firstChild(p);
  for (std::uint32_t i = 0; i < tree_.childCount(p); ++i)
    if (st_[first + i].dl_pos != kNoNode) --change;
  return change;
}

std::uint32_t CutUpdater::splitUploads(std::uint32_t b) const {
  std::uint32_t n = static_cast<std::uint32_t>(dl_.size()) - (st_[b].dl_pos != kNoNode ? 1 : 0);
  const std::uint32_t first = tree_.firstChild(b);
  for (std::uint32_t i = 0; i < tree_.childCount(b); ++i)
    if (!tree_.transparent(first + i) && !tree_.resident(first + i)) ++n;
  return n;
}

void CutUpdater::countBlocked(std::uint32_t b) {
  ++stats_.blocked_splits;
  if (splitUploads(b) <= allowance_) ++stats_.blocked_affordable;
}

// p joins C: its record copies E(p)'s terms, and its children's records point at it so the
// per-frame refresh can sum their errors without looking them up in the tree.
void CutUpdater::addToC(std::uint32_t p) {
  const auto slot = static_cast<std::uint32_t>(coll_.size());
  st_[p].c_pos = slot;
  coll_.push_back(p);
  CollRec r;
  r.terms = tree_.errorTerms(p);
  r.err = tree_.error(r.terms, imp_);
  r.id = p;
  r.visible_children = tree_.visibleChildren(p);
  const std::uint32_t first = tree_.firstChild(p);
  for (std::uint32_t i = 0; i < tree_.childCount(p); ++i)
    if (inCut(first + i)) {
      CutRec& c = cut_rec_[st_[first + i].cut_pos];
      c.parent_slot = slot;
      r.child_sum += c.err;
    }
  coll_rec_.push_back(r);
  collapse_.push(slot, collapseKey(r));
}

void CutUpdater::removeFromC(std::uint32_t p) {
  const std::uint32_t slot = st_[p].c_pos;
  auto repoint = [&](std::uint32_t q, std::uint32_t to) {
    const std::uint32_t first = tree_.firstChild(q);
    for (std::uint32_t i = 0; i < tree_.childCount(q); ++i)
      if (inCut(first + i)) cut_rec_[st_[first + i].cut_pos].parent_slot = to;
  };
  repoint(p, kNoNode);
  if (collapse_.contains(slot)) collapse_.remove(slot);
  const auto last = static_cast<std::uint32_t>(coll_.size() - 1);
  if (slot != last) {
    const std::uint32_t moved = coll_[last];
    coll_[slot] = moved;
    coll_rec_[slot] = coll_rec_[last];
    st_[moved].c_pos = slot;
    if (collapse_.contains(last)) collapse_.rename(last, slot);
    repoint(moved, slot);
  }
  coll_.pop_back();
  coll_rec_.pop_back();
  st_[p].c_pos = kNoNode;
}

void CutUpdater::updateCollapsible(std::uint32_t p) {
  const bool should = !inCut(p) && tree_.visibleChildren(p) > 0 &&
                      st_[p].children_in_cut == tree_.visibleChildren(p);
  const bool is = st_[p].c_pos != kNoNode;
  if (should && !is) addToC(p);
  else if (!should && is) removeFromC(p);
}

void CutUpdater::addToCut(std::uint32_t b) {
  touch(b);
  const auto pos = static_cast<std::uint32_t>(cut_.size());
  st_[b].cut_pos = pos;
  cut_.push_back(b);
  CutRec r;
  r.terms = tree_.errorTerms(b);
  refreshRecord(r);
  r.id = b;
  r.first_child = tree_.firstChild(b);
  r.child_count = tree_.childCount(b);
  r.in_dl = tree_.resident(b) ? 0 : 1;
  r.visible_children = tree_.visibleChildren(b);
  r.splittable = tree_.splittable(b) ? 1 : 0;
  const std::uint32_t p = tree_.parent(b);
  r.parent_slot = p != kNoNode ? st_[p].c_pos : kNoNode;
  if (r.splittable) {
    if (uploadKeys()) r.child_uploads = countChildUploads(b);
    r.child_half = tree_.childHalf(b);
    copyChildTerms(r);
    setKeyTerms(r);
    r.exact = opt_.priority == CutPriority::Naive ? 1 : 0;
  }
  cut_rec_.push_back(r);
  split_cold_.push_back(0);
  split_slot_.push_back(kNoNode);
  if (r.splittable) {
    addSplitSlot(pos);
    split_.push(pos, splitBound(r));
  }
  if (!tree_.resident(b)) {
    st_[b].dl_pos = static_cast<std::uint32_t>(dl_.size());
    dl_.push_back(b);
  }
  if (p != kNoNode) {
    ++st_[p].children_in_cut;
    updateCollapsible(p);
  }
}

void CutUpdater::removeFromCut(std::uint32_t b) {
  touch(b);
  const std::uint32_t i = st_[b].cut_pos;
  if (split_.contains(i)) split_.remove(i);
  if (split_slot_[i] != kNoNode) removeSplitSlot(i);
  const auto last = static_cast<std::uint32_t>(cut_.size() - 1);
  if (i != last) {
    cut_[i] = cut_[last];
    cut_rec_[i] = cut_rec_[last];
    split_cold_[i] = split_cold_[last];
    split_slot_[i] = split_slot_[last];
    if (split_slot_[i] != kNoNode) split_terms_.pos[split_slot_[i]] = i;
    st_[cut_[i]].cut_pos = i;
    if (split_.contains(last)) split_.rename(last, i);
  }
  cut_.pop_back();
  cut_rec_.pop_back();
  split_cold_.pop_back();
  split_slot_.pop_back();
  st_[b].cut_pos = kNoNode;
  if (st_[b].dl_pos != kNoNode) {
    const std::uint32_t j = st_[b].dl_pos;
    dl_[j] = dl_.back();
    st_[dl_[j]].dl_pos = j;
    dl_.pop_back();
    st_[b].dl_pos = kNoNode;
  }
  const std::uint32_t p = tree_.parent(b);
  if (p != kNoNode) {
    --st_[p].children_in_cut;
    updateCollapsible(p);
  }
}

// Split(b): b leaves S (and DL), its visible children enter S (the non-resident ones DL); C loses
// parent(b) (it no longer has all children in S) and gains b.
void CutUpdater::split(std::uint32_t b) {
  VR_CHECK(inCut(b) && tree_.splittable(b), "split: node is not a splittable cut node");
  const std::uint32_t first = tree_.firstChild(b);
  removeFromCut(b);
  for (std::uint32_t i = 0; i < tree_.childCount(b); ++i)
    if (!tree_.transparent(first + i)) addToCut(first + i);
}

// Collapse(p): p's children leave S and DL, p enters S (DL if not resident) and leaves C;
// parent(p) joins C when all its children are now in S.
void CutUpdater::collapse(std::uint32_t p) {
  VR_CHECK(collapsible(p), "collapse: node is not collapsible");
  const std::uint32_t first = tree_.firstChild(p);
  for (std::uint32_t i = 0; i < tree_.childCount(p); ++i)
    if (inCut(first + i)) removeFromCut(first + i);
  addToCut(p);
}

// ---- the floor test's arrays (split_terms_) ----------------------------------------------

// The splittable cut node at pos gets a slot at the end of split_terms_.
void CutUpdater::addSplitSlot(std::uint32_t pos) {
  SplitTermArrays& a = split_terms_;
  split_slot_[pos] = a.size();
  a.pos.push_back(pos);
  for (std::vector<double>* v : {&a.err, &a.dist, &a.price, &a.cost, &a.coef, &a.cdiag, &a.creach}) v->push_back(0.0);
  syncSplitSlot(pos);
}

// The slot of the cut node at pos is freed: the last slot moves into it.
void CutUpdater::removeSplitSlot(std::uint32_t pos) {
  SplitTermArrays& a = split_terms_;
  const std::uint32_t s = split_slot_[pos], last = a.size() - 1;
  if (s != last) {
    a.pos[s] = a.pos[last];
    for (std::vector<double>* v : {&a.err, &a.dist, &a.price, &a.cost, &a.coef, &a.cdiag, &a.creach}) (*v)[s] = (*v)[last];
    split_slot_[a.pos[s]] = s;
  }
  a.pos.pop_back();
  for (std::vector<double>* v : {&a.err, &a.dist, &a.price, &a.cost, &a.coef, &a.cdiag, &a.creach}) v->pop_back();
  split_slot_[pos] = kNoNode;
}

// The slot's key terms from the cut record (after setKeyTerms or copyChildTerms).
void CutUpdater::syncSplitSlot(std::uint32_t pos) {
  const CutRec& r = cut_rec_[pos];
  SplitTermArrays& a = split_terms_;
  const std::uint32_t s = split_slot_[pos];
  a.err[s] = r.err;
  a.dist[s] = r.dist;
  a.price[s] = r.key_price;
  a.cost[s] = r.key_cost;
  a.coef[s] = r.child_coef;
  a.cdiag[s] = static_cast<double>(r.child_diag);
  a.creach[s] = static_cast<double>(r.child_reach);
}

// Every splittable cut node a slot again, in cut order (rebuildHeaps).
void CutUpdater::rebuildSplitSlots() {
  split_terms_ = SplitTermArrays{};
  split_slot_.assign(cut_rec_.size(), kNoNode);
  for (std::uint32_t pos = 0; pos < cut_rec_.size(); ++pos)
    if (cut_rec_[pos].splittable) addSplitSlot(pos);
}

// The arrays against the records: one slot per splittable cut node and its terms bit for bit.
Status CutUpdater::checkSplitSlots() const {
  const SplitTermArrays& a = split_terms_;
  if (split_slot_.size() != cut_rec_.size()) return makeError("split slots out of step with the cut");
  for (const std::vector<double>* v : {&a.err, &a.dist, &a.price, &a.cost, &a.coef, &a.cdiag, &a.creach})
    if (v->size() != a.pos.size()) return makeError("floor test arrays of different lengths");
  std::uint32_t splittable = 0;
  for (std::uint32_t pos = 0; pos < cut_rec_.size(); ++pos) {
    const CutRec& r = cut_rec_[pos];
    const std::uint32_t s = split_slot_[pos];
    if (!r.splittable) {
      if (s != kNoNode) return makeError("cut node " + std::to_string(r.id) + " has a split slot but is not splittable");
      continue;
    }
    ++splittable;
    if (s == kNoNode || s >= a.size() || a.pos[s] != pos)
      return makeError("splittable cut node " + std::to_string(r.id) + " has no valid split slot");
    if (a.price[s] != r.key_price || a.cost[s] != r.key_cost || a.coef[s] != r.child_coef ||
        a.cdiag[s] != static_cast<double>(r.child_diag) || a.creach[s] != static_cast<double>(r.child_reach))
      return makeError("floor test terms of node " + std::to_string(r.id) + " are stale");
  }
  if (splittable != a.size()) return makeError("floor test arrays hold slots that are not in the cut");
  return Ok{};
}

// ---- the frame ---------------------------------------------------------------------------

// The terms of b's key bound (see SplitKeyTerms), from its cut record.
inline CutUpdater::SplitKeyTerms CutUpdater::splitKeyTerms(const CutRec& r, bool simple) const {
  SplitKeyTerms t{r.err, 1.0, 0.0, 1.0, 0.0, r.key_price, r.key_cost};
  if (simple) {
    t.child_diag = static_cast<double>(r.child_diag);
    t.denom = t.child_diag + (r.dist + static_cast<double>(r.child_reach));
    t.child_distortion = r.child_distortion;
    t.child = r.child_coef;
  } else {
    t.child_diag = childErrorLowerBound(r);
    t.child = (1.0 - 1e-6) * t.child_diag * t.child_distortion;
  }
  return t;
}

// The upload-priced bound (err - (1 - 1e-6) cd / denom * D_c - lambda (m - 1)) / cost (cost > 0)
// clearly below split_floor_, tested without its two divisions (a relative margin for the
// rounding of the terms). Monotone in lambda: true at some lambda, true at every larger one (the
// left side falls by denom * (m - 1) per unit of lambda, the margin grows by at most 1e-9 of it).
inline bool CutUpdater::pricedBelowFloor(const SplitKeyTerms& t, double lambda, double floor_key) {
  return volroam::pricedBelowFloor(t.err, t.denom, t.child, t.price, t.cost, lambda, floor_key);
}

// pricedBelowFloor for every slot of split_terms_ at `lambda`, without branches (floorTestKeepBits:
// AVX2 or SSE2, the same bits as the scalar test). The refresh has set every splittable node's
// left-out flag; the nodes that reach the floor (a bit per slot in split_keep_, then per cut
// position in split_hot_) get it cleared and are written to split_pos_ in cut order (S's queue is
// built from them in that order, as before). Returns their count.
std::uint32_t CutUpdater::floorTestSlots(double lambda) {
  const SplitTermArrays& a = split_terms_;
  const std::uint32_t n = a.size();
  split_keep_.assign((n + 63) / 64, 0);
  std::uint64_t* const keep = split_keep_.data();
  const FloorTestSlots slots{.err = a.err.data(), .dist = a.dist.data(), .price = a.price.data(),
                             .cost = a.cost.data(), .coef = a.coef.data(), .cdiag = a.cdiag.data(),
                             .creach = a.creach.data(), .size = n};
  floorTestKeepBits(floor_path_, slots, lambda, split_floor_, keep);
  split_hot_.assign((cut_rec_.size() + 63) / 64, 0);
  std::uint64_t* const hot = split_hot_.data();
  std::uint8_t* const cold = split_cold_.data();
  const std::uint32_t* const pos = a.pos.data();
  const auto keep_words = static_cast<std::uint32_t>(split_keep_.size());
  for (std::uint32_t w = 0; w < keep_words; ++w)
    for (std::uint64_t bits = keep[w]; bits != 0; bits &= bits - 1) {
      const std::uint32_t p = pos[w * 64 + static_cast<std::uint32_t>(__builtin_ctzll(bits))];
      cold[p] = 0;
      hot[p >> 6] |= std::uint64_t{1} << (p & 63u);
    }
  std::uint32_t* const out = split_pos_.data();
  std::uint32_t k = 0;
  const auto words = static_cast<std::uint32_t>(split_hot_.size());
  for (std::uint32_t w = 0; w < words; ++w)
    for (std::uint64_t bits = hot[w]; bits != 0; bits &= bits - 1)
      out[k++] = w * 64 + static_cast<std::uint32_t>(__builtin_ctzll(bits));
  return k;
}

// refreshErrors' pass over the cut when every splittable node's floor test runs over the slots
// (simple boxes, upload-priced keys, a floor): E(b), dist(PI, b) and C's sums as in the general
// pass (the same expressions in the same order), and each splittable node's err and dist stored
// in its slot, its left-out flag set (floorTestSlots clears it where the node reaches the floor).
// One loop without the general pass's per-node tests of the method and the path.
void CutUpdater::refreshSlotsPass() {
  CutRec* const recs = cut_rec_.data();
  CollRec* const colls = coll_rec_.data();
  std::uint8_t* const cold = split_cold_.data();
  const std::uint32_t* const slots = split_slot_.data();
  double* const slot_err = split_terms_.err.data();
  double* const slot_dist = split_terms_.dist.data();
  const auto n_cut = static_cast<std::uint32_t>(cut_rec_.size());
  const glm::dvec3 pi = imp_.pi;
  for (std::uint32_t pos = 0; pos < n_cut; ++pos) {
    CutRec& r = recs[pos];
    const glm::dvec3 lo(r.terms.lo), hi(r.terms.hi);
    const glm::dvec3 d = glm::max(glm::max(lo - pi, glm::dvec3(0.0)), pi - hi);
    const double dist = std::sqrt(d.x * d.x + d.y * d.y + d.z * d.z);
    const double diag = static_cast<double>(r.terms.diag);
    const double err = diag / (diag + dist) * r.terms.distortion;
    r.dist = dist;
    r.err = err;
    if (r.parent_slot != kNoNode) colls[r.parent_slot].child_sum += err;
    const std::uint32_t s = slots[pos];
    if (s == kNoNode) continue;  // not splittable
    slot_err[s] = err;
    slot_dist[s] = dist;
    cold[pos] = 1;
  }
}

// The O(N) part of a frame: only the dense cut and C records are read and written, in one pass
// over the cut records (no random access) plus, for the upload-priced keys, a short pass over
// the few splittable nodes the first pass could not leave out. S's queue holds only the nodes
// whose key bound reaches split_floor_ (see CutUpdateOptions::split_threshold): the others cost
// one bound and one comparison, about what a leaf costs.
void CutUpdater::refreshErrors() {
  const bool naive = opt_.priority == CutPriority::Naive;
  const bool priced = uploadKeys();  // keys need this frame's lambda: a second pass after C's refresh
  const bool simple = tree_.hasBoxes() && imp_.frusta.empty() && imp_.exponent == 1.0;
  // The floor: the lowest key the previous frame took from the top, lowered by half its
  // magnitude and by a quarter of the spread of the keys taken (PI and lambda move between
  // frames). When this frame goes deeper, pullBelowThreshold() keys the rest in: a floor too
  // high costs time, never the result.
  if (!opt_.split_threshold || !std::isfinite(frame_depth_)) {
    split_floor_ = -kInf;
  } else {
    split_floor_ = frame_depth_ - 0.5 * std::abs(frame_depth_) - 0.25 * std::abs(frame_top_ - frame_depth_);
  }
  frame_depth_ = kInf;
  frame_top_ = -kInf;
  split_items_.clear();
  split_pos_.clear();
  split_cold_.assign(cut_.size(), 0);
  kappa_ = 1.0 / 7.0;
  stats_.splittable = 0;
  for (CollRec& c : coll_rec_) c.child_sum = 0.0;
  // The upload-priced keys need this frame's lambda, known only after C's refresh (below). The
  // floor test is monotone in lambda (a node below the floor at some lambda is below it at every
  // larger lambda), so the pass over the cut tests it at a guess a little under the previous
  // frame's lambda; the nodes that pass go through the test again with the true lambda, and a
  // frame whose lambda falls under the guess tests every splittable node again. Either way a
  // node is left out exactly when the test at the true lambda says so.
  const double lambda_guess = lambda_ - 0.05 * std::abs(lambda_);
  const bool test_early = priced && split_floor_ > -kInf;
  split_pos_.resize(cut_rec_.size());
  std::uint32_t n_pos = 0;
  const double floor_key = split_floor_;
  const auto below = [floor_key](const SplitKeyTerms& t, double lambda) { return pricedBelowFloor(t, lambda, floor_key); };
  // One pass over every cut node: E(b) and dist(PI, b), C's sums of its children's errors (in cut
  // order, as before), and the split keys (or, priced, the floor test at the guess).
  // (Plain pointers and local counts: the stores through the records would otherwise make the
  // compiler reload the vectors' data and the stats on every node.)
  CutRec* const recs = cut_rec_.data();
  CollRec* const colls = coll_rec_.data();
  std::uint8_t* const cold = split_cold_.data();
  std::uint32_t* const positions = split_pos_.data();
  const auto n_cut = static_cast<std::uint32_t>(cut_rec_.size());
  const glm::dvec3 pi = imp_.pi;
  std::uint32_t splittable = 0;
  // Simple priced frames with a floor (the renderer's lagrangian): refreshSlotsPass() stores each
  // splittable node's err and dist in its slot of split_terms_, and floorTestSlots() then tests
  // every slot at the guess; the loop below is the pass of every other case.
  const bool test_arrays = test_early && simple;
  // Improved and improved-net keys are gain / m(b) and gain / (m(b) - 1) (perBrick): a node whose
  // key is clearly below the floor is found by pricedBelowFloor at brick price 0 with that
  // divisor as the cost, without the key's two divisions; the rest get their key as before, so
  // the same nodes are left out (checkSplitKeys checks every left-out node's bound every frame).
  const bool net = opt_.priority == CutPriority::ImprovedNet;
  const bool per_brick_early = (opt_.priority == CutPriority::Improved || net) && split_floor_ > -kInf;
  if (test_arrays) {
    refreshSlotsPass();
    splittable = split_terms_.size();  // one slot per splittable cut node (checkSplitSlots)
  }
  for (std::uint32_t pos = test_arrays ? n_cut : 0; pos < n_cut; ++pos) {
    CutRec& r = recs[pos];
    if (simple) {  // refreshRecord inline: this loop runs over every cut node
      const glm::dvec3 lo(r.terms.lo), hi(r.terms.hi);
      const glm::dvec3 d = glm::max(glm::max(lo - pi, glm::dvec3(0.0)), pi - hi);
      r.dist = std::sqrt(d.x * d.x + d.y * d.y + d.z * d.z);
      const double diag = static_cast<double>(r.terms.diag);
      r.err = diag / (diag + r.dist) * r.terms.distortion;
    } else {
      refreshRecord(r);
    }
    if (r.parent_slot != kNoNode) colls[r.parent_slot].child_sum += r.err;
    if (!r.splittable) continue;
    ++splittable;
    if (priced) {  // r.exact is cleared where r is keyed into the queue (below, pullBelowThreshold)
      if (test_early && below(splitKeyTerms(r, simple), lambda_guess)) {
        cold[pos] = 1;
      } else {
        positions[n_pos++] = pos;
      }
      continue;
    }
    r.exact = naive ? 1 : 0;
    if (naive) {  // the key is E(b), exact
      if (r.err >= split_floor_) split_items_.push_back({r.err, pos});
      else cold[pos] = 1;
      continue;
    }
    const SplitKeyTerms t = splitKeyTerms(r, simple);
    if (per_brick_early) {  // improved (-net): the key's two divisions only where it may reach the floor
      const std::uint32_t m = r.visible_children;
      const std::uint32_t divisor = net ? m - 1 : std::max<std::uint32_t>(m, 1);
      if (!net || m > 1) {
        SplitKeyTerms q = t;
        q.price = 0.0;
        q.cost = static_cast<double>(divisor);
        if (pricedBelowFloor(q, 0.0, floor_key)) {
          cold[pos] = 1;
          continue;
        }
      }
    }
    const double key = splitKey(t.err - (1.0 - 1e-6) * (t.child_diag / t.denom) * t.child_distortion,
                                r.visible_children, r.child_uploads);
    if (key >= split_floor_) split_items_.push_back({key, pos});
    else cold[pos] = 1;
  }
  stats_.splittable = splittable;
  if (test_arrays) n_pos = floorTestSlots(lambda_guess);
  for (CollRec& c : coll_rec_) c.err = tree_.error(c.terms, imp_);
  collapse_.rekeyAll([&](std::uint32_t slot) { return collapseKey(coll_rec_[slot]); });
  lambda_ = 0.0;
  if (uploadKeys() && !collapse_.empty() &&
      cut_.size() + 7 > frame_bricks_ && std::isfinite(collapse_.topKey()))
    lambda_ = collapse_.topKey();
  // Ours ranks S by reduction per upload without a brick price: its planner prices bricks itself
  // (a price in the queue hid splits that only pay off together, sharing one collapse).
  if (opt_.priority == CutPriority::Ours) lambda_ = 0.0;
  if (test_early && lambda_ < lambda_guess) {  // the guess was too high: every splittable node again
    n_pos = 0;
    for (std::uint32_t pos = 0; pos < cut_rec_.size(); ++pos)
      if (cut_rec_[pos].splittable) {
        split_cold_[pos] = 0;
        split_pos_[n_pos++] = pos;
      }
  }
  stats_.retested = n_pos;
  for (std::uint32_t i = 0; i < n_pos; ++i) {
    const std::uint32_t pos = split_pos_[i];
    CutRec& r = cut_rec_[pos];
    const SplitKeyTerms t = splitKeyTerms(r, simple);
    if (split_floor_ > -kInf && below(t, lambda_)) {
      split_cold_[pos] = 1;
      continue;
    }
    const double gain = t.err - (1.0 - 1e-6) * (t.child_diag / t.denom) * t.child_distortion;
    const double key = (gain - lambda_ * t.price) / t.cost;  // splitKey's upload-priced key, bit for bit
    if (key >= split_floor_) {
      split_items_.push_back({key, pos});
      r.exact = 0;
    } else {
      split_cold_[pos] = 1;
    }
  }
  split_.assign(split_items_);
  stats_.queued = static_cast<std::uint32_t>(split_.size());
}

// Keys every splittable cut node that is not in S's queue into it: the frame needs keys below
// the floor. O(N), at most once per frame.
void CutUpdater::pullBelowThreshold() {
  split_items_.clear();
  const std::uint8_t exact = opt_.priority == CutPriority::Naive ? 1 : 0;
  for (std::uint32_t pos = 0; pos < cut_rec_.size(); ++pos)
    if (split_cold_[pos]) {
      split_items_.push_back({splitBound(cut_rec_[pos]), pos});
      cut_rec_[pos].exact = exact;
      split_cold_[pos] = 0;
    }
  split_.pushAll(split_items_);
  stats_.pulled += static_cast<std::uint32_t>(split_items_.size());
  split_floor_ = -kInf;
}

// After a TF change or a new start cut: the records' copies of D, m(b) and transparency are
// taken again from the tree, and S's queue and C rebuilt (O(N), not a per-frame cost).
void CutUpdater::rebuildHeaps() {
  split_.clear();
  split_cold_.assign(cut_.size(), 0);
  frame_depth_ = kInf;  // a new start or TF: the previous frame's depth says nothing
  while (!coll_.empty()) removeFromC(coll_.back());
  for (std::uint32_t pos = 0; pos < cut_.size(); ++pos) {
    const std::uint32_t b = cut_[pos];
    CutRec& r = cut_rec_[pos];
    r.terms = tree_.errorTerms(b);
    r.visible_children = tree_.visibleChildren(b);
    r.splittable = tree_.splittable(b) ? 1 : 0;
    r.parent_slot = kNoNode;
    r.child_uploads = r.splittable && uploadKeys() ? countChildUploads(b) : 0;
    if (r.splittable) {
      r.child_half = tree_.childHalf(b);
      copyChildTerms(r);
      setKeyTerms(r);
      split_.push(pos, 0.0);
    }
  }
  rebuildSplitSlots();
  for (std::uint32_t pos = 0; pos < cut_.size(); ++pos) {
    const std::uint32_t p = tree_.parent(cut_[pos]);
    if (p != kNoNode) updateCollapsible(p);
  }
}

void CutUpdater::beginFrame() {
  stats_ = CutFrameStats{};
  for (std::uint32_t t : touched_list_) {
    st_[t].touched = 0;
    st_[t].was_in_cut = 0;  // read only while touched; cleared so that idle pages are T{} again
  }
  touched_list_.clear();
  st_.sweep();  // frees pages whose nodes all left S, C and DL
}

static double sumErrors(const std::vector<CutUpdater::CutRec>& cut, std::uint64_t total) {
  double s = 0.0;
  for (const CutUpdater::CutRec& r : cut) s += r.err;
  return total > 0 ? s / static_cast<double>(total) : s;
}

CutDelta CutUpdater::update(const Importance& imp, const CutBudgets& budgets) {
  beginFrame();
  imp_ = imp;
  frame_bricks_ = std::max<std::uint32_t>(budgets.max_bricks, 1);
  refreshErrors();
  stats_.input_error = sumErrors(cut_rec_, tree_.totalVoxels());
  restoreBudgets(budgets);
  splitAndCollapse(budgets);
  return finishFrame(budgets);
}

CutDelta CutUpdater::updateAfterTfChange(const Importance& imp, const CutBudgets& budgets) {
  beginFrame();
  imp_ = imp;
  frame_bricks_ = std::max<std::uint32_t>(budgets.max_bricks, 1);
  recoverVisible();
  rebuildHeaps();
  refreshErrors();
  stats_.input_error = sumErrors(cut_rec_, tree_.totalVoxels());
  restoreBudgets(budgets);
  splitAndCollapse(budgets);
  return finishFrame(budgets);
}

// Drop transparent nodes; bottom-up, mark every ancestor of the cut; top-down, insert every
// visible child of a marked node that is neither marked nor in S (a newly visible region).
void CutUpdater::recoverVisible() {
  const std::vector<std::uint32_t> old = cut_;
  for (std::uint32_t b : old)
    if (tree_.transparent(b)) removeFromCut(b);
  std::vector<std::uint32_t> above;
  for (std::uint32_t b : cut_)
    for (std::uint32_t a = tree_.parent(b); a != kNoNode && !st_[a].mark; a = tree_.parent(a)) {
      st_[a].mark = 1;
      above.push_back(a);
    }
  std::sort(above.begin(), above.end());  // breadth-first ids: top-down
  for (std::uint32_t a : above) {
    const std::uint32_t first = tree_.firstChild(a);
    for (std::uint32_t i = 0; i < tree_.childCount(a); ++i) {
      const std::uint32_t c = first + i;
      if (!tree_.transparent(c) && !st_[c].mark && !inCut(c)) addToCut(c);
    }
  }
  if (cut_.empty() && tree_.size() > 0 && !tree_.transparent(tree_.root())) addToCut(tree_.root());
  for (std::uint32_t a : above) st_[a].mark = 0;
}

// Bring the cut back under N and M (after a TF change, a budget change or a start cut over
// budget). Uploads first, by collapses that shrink DL; then bricks, by the cheapest collapses
// that keep DL within the allowance. N is GPU memory and always wins: when only collapses that
// need uploads remain, the allowance is raised and the excess reported as forced uploads.
void CutUpdater::restoreBudgets(const CutBudgets& budgets) {
  const std::size_t max_bricks = std::max<std::uint32_t>(budgets.max_bricks, 1);
  allowance_ = budgets.max_uploads;
  vetoed_floor_ = 0;
  if (dl_.size() > allowance_) {
    using Item = std::pair<double, std::uint32_t>;
    std::priority_queue<Item, std::vector<Item>, std::greater<Item>> pq;
    auto offer = [&](std::uint32_t p) {
      if (p != kNoNode && collapsible(p) && uploadChange(p) < 0) pq.push({collapse_.key(st_[p].c_pos), p});
    };
    for (std::uint32_t d : dl_) offer(tree_.parent(d));
    while (dl_.size() > allowance_ && !pq.empty()) {
      const std::uint32_t p = pq.top().second;
      pq.pop();
      if (!collapsible(p) || uploadChange(p) >= 0 || !mayCollapse(p)) continue;
      collapse(p);
      ++stats_.collapses;
      offer(tree_.parent(p));
    }
  }
  allowance_ = std::max<std::uint32_t>(allowance_, static_cast<std::uint32_t>(dl_.size()));
  std::vector<IndexedHeap<false>::Entry> popped;
  while (cut_.size() > max_bricks && !collapse_.empty()) {
    std::uint32_t chosen = kNoNode, over_allowance = kNoNode, frees_none = kNoNode;
    popped.clear();
    while (!collapse_.empty()) {
      const std::uint32_t p = topCollapsible();
      popped.push_back({collapse_.topKey(), collapse_.top()});
      collapse_.pop();
      if (tree_.visibleChildren(p) < 2) {
        if (frees_none == kNoNode && mayCollapse(p)) frees_none = p;
        continue;
      }
      if (!mayCollapse(p)) continue;
      if (static_cast<long>(dl_.size()) + uploadChange(p) <= static_cast<long>(allowance_)) {
        chosen = p;
        break;
      }
      if (over_allowance == kNoNode) over_allowance = p;
    }
    for (const auto& e : popped) collapse_.push(e.id, e.key);
    if (chosen == kNoNode) chosen = over_allowance != kNoNode ? over_allowance : frees_none;
    if (chosen == kNoNode) {  // every candidate vetoed by CutHooks::may_collapse: over N this frame
      vetoed_floor_ = static_cast<std::uint32_t>(cut_.size());
      break;
    }
    collapse(chosen);
    ++stats_.collapses;
    allowance_ = std::max<std::uint32_t>(allowance_, static_cast<std::uint32_t>(dl_.size()));
  }
  stats_.forced_uploads = allowance_ - budgets.max_uploads;
}

// The top of S's queue with an exact key: upper bounds on top are made exact until an exact key
// stays there. Nodes left out at the refresh have bounds below split_floor_, so a top at or
// above it is the top of all of S; below it they are pulled in first.
std::uint32_t CutUpdater::splitTop() {
  while (true) {
    if (split_floor_ > -kInf && (split_.empty() || split_.topKey() < split_floor_)) pullBelowThreshold();
    if (split_.empty()) return kNoNode;
    const std::uint32_t pos = split_.top();
    CutRec& r = cut_rec_[pos];
    if (r.exact) {
      frame_depth_ = std::min(frame_depth_, split_.topKey());
      frame_top_ = std::max(frame_top_, split_.topKey());
      return r.id;
    }
    r.exact = 1;
    ++stats_.refinements;
    split_.update(pos, exactSplitKey(r));
  }
}

void CutUpdater::nextSplits(std::size_t k, std::vector<std::uint32_t>& out, std::vector<double>* keys) const {
  const auto& heap = split_.entries();
  // Frontier of heap indices by key: a node's key is at least its heap children's, so the k best
  // come out of the frontier in order.
  std::vector<std::pair<double, std::size_t>> frontier;
  auto less = [](const auto& x, const auto& y) { return x.first < y.first; };
  if (!heap.empty()) frontier.push_back({heap[0].key, 0});
  for (std::size_t n = 0; n < k && !frontier.empty(); ++n) {
    std::pop_heap(frontier.begin(), frontier.end(), less);
    const auto [key, i] = frontier.back();
    frontier.pop_back();
    if (!(key > 0.0)) break;
    out.push_back(cut_[heap[i].id]);
    if (keys) keys->push_back(key);
    for (std::size_t c = 2 * i + 1; c <= 2 * i + 2 && c < heap.size(); ++c) {
      frontier.push_back({heap[c].key, c});
      std::push_heap(frontier.begin(), frontier.end(), less);
    }
  }
}

// Rule (3): make room for splitting b by collapsing the cheapest parents of C. The collapses are
// planned first and done only if the whole exchange passes, so a refused exchange changes nothing.
bool CutUpdater::exchange(std::uint32_t b, std::uint32_t uploads_after_split,
                          const CutBudgets& budgets) {
  const std::size_t max_bricks = std::max<std::uint32_t>(budgets.max_bricks, 1);
  const std::size_t needed = cut_.size() + tree_.visibleChildren(b) - 1 - max_bricks;
  const double split_key = split_.topKey();
  const double keep = 1.0 - opt_.hysteresis;
  std::vector<IndexedHeap<false>::Entry> popped;
  std::vector<std::uint32_t> plan;
  std::size_t freed = 0;
  long uploads = uploads_after_split;
  double cost = 0.0;
  bool ok = true;
  while (freed < needed) {
    if (collapse_.empty()) {
      stats_.stop = StopRule::NoCollapsible;
      ok = false;
      break;
    }
    const std::uint32_t p = topCollapsible();
    const double key = collapse_.topKey();
    popped.push_back({key, collapse_.top()});
    collapse_.pop();
    if (p == tree_.parent(b) || tree_.visibleChildren(p) < 2 || !mayCollapse(p)) continue;
    // improved-upload's keys are per upload vs per freed brick: only the true check below applies.
    if (!uploadKeys() && !(key < split_key * keep)) {
      stats_.stop = StopRule::CollapseCost;
      ok = false;
      break;
    }
    const int du = uploadChange(p);
    if (uploads + du > static_cast<long>(allowance_)) {
      stats_.stop = StopRule::CollapseUploads;
      ok = false;
      break;
    }
    uploads += du;
    freed += tree_.visibleChildren(p) - 1;
    cost += tree_.error(p, imp_) - cutChildErrorSum(p);
    plan.push_back(p);
  }
  if (ok && opt_.exchange_check) {
    const double gain = nodeError(b) - childErrorSum(b);
    if (!(cost < gain * keep)) {
      stats_.stop = StopRule::CollapseCost;
      ok = false;
    }
  }
  for (const auto& e : popped) collapse_.push(e.id, e.key);
  if (!ok) return false;
  for (std::uint32_t p : plan) collapse(p);
  stats_.collapses += static_cast<std::uint32_t>(plan.size());
  split(b);
  ++stats_.splits;
  return true;
}

// Ours: the collapses that pay for splitting b are chosen among the W cheapest parents of C (by
// error increase per freed brick) by error plus upload cost per freed brick, an upload priced at
// the split's own value per upload; a collapse that does not fit the allowance is passed over,
// not the end of the exchange. Planned first, done only if the collapses' true error increase is
// below (1 - h) x the split's true reduction.
bool CutUpdater::exchangeOurs(std::uint32_t b, std::uint32_t uploads_after_split,
                              const CutBudgets& budgets) {
  const std::size_t max_bricks = std::max<std::uint32_t>(budgets.max_bricks, 1);
  const std::size_t needed = cut_.size() + tree_.visibleChildren(b) - 1 - max_bricks;
  const double mu = std::max(split_.topKey(), 0.0);
  const double gain = nodeError(b) - childErrorSum(b);
  const double budget = opt_.exchange_check ? gain * (1.0 - opt_.hysteresis) : kInf;
  const std::size_t window = 8;
  struct Cand {
    std::uint32_t p;
    double cost;
    std::uint32_t freed;
    int du;
  };
  std::vector<IndexedHeap<false>::Entry> popped;
  std::vector<Cand> pool;
  std::vector<std::uint32_t> plan;
  std::size_t freed = 0;
  long uploads = uploads_after_split;
  double cost = 0.0;
  while (freed < needed) {
    while (pool.size() < window && !collapse_.empty()) {
      const std::uint32_t p = topCollapsible();
      popped.push_back({collapse_.topKey(), collapse_.top()});
      collapse_.pop();
      if (p == tree_.parent(b) || tree_.visibleChildren(p) < 2 || !mayCollapse(p)) continue;
      pool.push_back({p, nodeError(p) - cutChildErrorSum(p), tree_.visibleChildren(p) - 1, uploadChange(p)});
    }
    std::size_t best = pool.size();
    double best_score = kInf;
    for (std::size_t i = 0; i < pool.size(); ++i) {
      if (uploads + pool[i].du > static_cast<long>(allowance_)) continue;
      const double score = (pool[i].cost + mu * pool[i].du) / pool[i].freed;
      if (score < best_score) {
        best_score = score;
        best = i;
      }
    }
    if (best == pool.size()) {
      stats_.stop = collapse_.empty() && pool.empty() ? StopRule::NoCollapsible : StopRule::CollapseUploads;
      break;
    }
    const Cand c = pool[best];
    pool.erase(pool.begin() + static_cast<std::ptrdiff_t>(best));
    uploads += c.du;
    freed += c.freed;
    cost += c.cost;
    plan.push_back(c.p);
    if (!(cost < budget)) break;
  }
  for (const auto& e : popped) collapse_.push(e.id, e.key);
  if (freed < needed) return false;
  if (!(cost < budget)) {
    stats_.stop = StopRule::CollapseCost;
    return false;
  }
  for (std::uint32_t p : plan) collapse(p);
  stats_.collapses += static_cast<std::uint32_t>(plan.size());
  split(b);
  ++stats_.splits;
  return true;
}

// Ours, first step of a frame: the frame's split-and-collapse as a small two-resource knapsack
// solved exactly per brick price. Candidates: the K best splits of S (each with the option of
// also splitting its best children: a two-level split) and the K cheapest collapses of C. For a
// price lambda per brick, a group knapsack over the uploads left (dynamic programming, one
// option per split group, collapses as items) maximises sum(gain) - sum(cost) - lambda *
// (extra bricks); lambda is bisected to the smallest price whose selection fits the free
// bricks. The plan is taken only when its collapses cost less than (1 - h) x its splits' gain,
// so every changing frame lowers E(S) by a margin (no ping-pong at a static PI). Budgets are
// checked again before every operation.
void CutUpdater::planFrame(const CutBudgets& budgets) {
  const long max_bricks = std::max<std::uint32_t>(budgets.max_bricks, 1);
  if (static_cast<long>(dl_.size()) >= static_cast<long>(allowance_)) return;
  const auto upload_room = static_cast<std::uint32_t>(allowance_ - dl_.size());
  const long free_bricks = max_bricks - static_cast<long>(cut_.size());
  const std::size_t k_split = 2 * std::size_t(upload_room) + 8;
  const std::size_t k_coll = std::size_t(upload_room) + 4;

  struct Child {
    std::uint32_t id;
    double gain;
    std::uint32_t uploads, extra;
  };
  struct Group {
    std::uint32_t b;
    double gain;
    std::uint32_t uploads, extra;
    std::vector<Child> children;  // splittable children with a positive gain
  };
  struct Item {
    std::uint32_t p;
    double cost;
    std::uint32_t uploads, freed;
  };
  std::vector<Group> groups;
  std::vector<IndexedHeap<true>::Entry> popped_s;
  while (groups.size() < k_split) {
    const std::uint32_t b = splitTop();
    if (b == kNoNode || !(split_.topKey() > 0.0)) break;
    popped_s.push_back({split_.topKey(), b});
    split_.pop();
    const std::uint32_t up = splitUploads(b) - static_cast<std::uint32_t>(dl_.size());
    Group g{b, nodeError(b) - childErrorSum(b), up, tree_.visibleChildren(b) - 1, {}};
    {
      const std::uint32_t first = tree_.firstChild(b);
      for (std::uint32_t i = 0; i < tree_.childCount(b); ++i) {
        const std::uint32_t c = first + i;
        if (!tree_.splittable(c)) continue;
        const double gain = tree_.error(c, imp_) - childErrorSum(c);
        if (!(gain > 0.0)) continue;
        const std::uint32_t cu = countChildUploads(c);
        const std::uint32_t own = tree_.resident(c) ? 0u : 1u;  // c's own upload is not needed then
        g.children.push_back({c, gain, cu >= own ? cu - own : 0u, tree_.visibleChildren(c) - 1});
      }
    }
    groups.push_back(std::move(g));
  }
  for (const auto& e : popped_s) split_.push(st_[e.id].cut_pos, e.key);
  stats_.candidates += static_cast<std::uint32_t>(groups.size());
  if (groups.empty()) return;

  std::vector<Item> items;
  std::vector<IndexedHeap<false>::Entry> popped_c;
  while (items.size() < k_coll && !collapse_.empty()) {
    const std::uint32_t p = topCollapsible();
    popped_c.push_back({collapse_.topKey(), collapse_.top()});
    collapse_.pop();
    if (tree_.visibleChildren(p) < 2) continue;
    bool parent_of_candidate = false;
    for (const Group& g : groups) parent_of_candidate |= tree_.parent(g.b) == p;
    if (parent_of_candidate) continue;
    const int du = uploadChange(p);
    items.push_back({p, nodeError(p) - cutChildErrorSum(p), static_cast<std::uint32_t>(std::max(du, 0)),
                     tree_.visibleChildren(p) - 1});
  }
  for (const auto& e : popped_c) collapse_.push(e.id, e.key);

  // Options of each group for a price: 0 = none, 1 = split b, 1 + j = split b and its j best
  // children (by priced gain per upload).
  const std::uint32_t W = upload_room;
  struct Solution {
    double priced = 0.0, gain = 0.0, cost = 0.0;
    long extra = 0;
    std::vector<std::uint8_t> group_option;
    std::vector<std::uint8_t> item_taken;
  };
  std::vector<std::vector<Child>> order(groups.size());
  auto solve = [&](double lambda) {
    // dp over uploads; choice[k][w] = option of unit k at capacity w
    const std::size_t units = groups.size() + items.size();
    std::vector<double> best(W + 1, 0.0), next(W + 1);
    std::vector<std::uint8_t> choice(units * (W + 1), 0);
    struct Opt {
      double priced;
      std::uint32_t w;
    };
    std::vector<std::vector<Opt>> opts(groups.size());
    for (std::size_t k = 0; k < groups.size(); ++k) {
      const Group& g = groups[k];
      order[k] = g.children;
      std::sort(order[k].begin(), order[k].end(), [&](const Child& x, const Child& y) {
        return (x.gain - lambda * x.extra) / std::max<double>(x.uploads, 0.5) >
               (y.gain - lambda * y.extra) / std::max<double>(y.uploads, 0.5);
      });
      double v = g.gain - lambda * g.extra;
      std::uint32_t w = g.uploads;
      opts[k].push_back({v, w});
      for (const Child& c : order[k]) {
        const double cv = c.gain - lambda * c.extra;
        if (!(cv > 0.0)) break;
        v += cv;
        w += c.uploads;
        opts[k].push_back({v, w});
      }
    }
    for (std::size_t k = 0; k < units; ++k) {
      next = best;
      std::uint8_t* ch = &choice[k * (W + 1)];
      if (k < groups.size()) {
        for (std::size_t o = 0; o < opts[k].size(); ++o) {
          const Opt& op = opts[k][o];
          if (!(op.priced > 0.0) || op.w > W) continue;
          for (std::uint32_t w = op.w; w <= W; ++w) {
            const double v = best[w - op.w] + op.priced;
            if (v > next[w]) {
              next[w] = v;
              ch[w] = static_cast<std::uint8_t>(o + 1);
            }
          }
        }
      } else {
        const Item& it = items[k - groups.size()];
        const double v0 = lambda * it.freed - it.cost;
        if (v0 > 0.0 && it.uploads <= W)
          for (std::uint32_t w = it.uploads; w <= W; ++w) {
            const double v = best[w - it.uploads] + v0;
            if (v > next[w]) {
              next[w] = v;
              ch[w] = 1;
            }
          }
      }
      best.swap(next);
    }
    Solution sol;
    sol.group_option.assign(groups.size(), 0);
    sol.item_taken.assign(items.size(), 0);
    sol.priced = best[W];
    std::uint32_t w = W;
    for (std::size_t k = units; k-- > 0;) {
      const std::uint8_t c = choice[k * (W + 1) + w];
      if (c == 0) continue;
      if (k < groups.size()) {
        const Opt& op = opts[k][c - 1];
        sol.group_option[k] = c;
        w -= op.w;
        const Group& g = groups[k];
        sol.gain += g.gain;
        sol.extra += g.extra;
        for (std::size_t j = 0; j + 1 < c; ++j) {
          sol.gain += order[k][j].gain;
          sol.extra += order[k][j].extra;
        }
      } else {
        const Item& it = items[k - groups.size()];
        sol.item_taken[k - groups.size()] = 1;
        w -= it.uploads;
        sol.cost += it.cost;
        sol.extra -= it.freed;
      }
    }
    return sol;
  };
  std::vector<std::vector<Child>> chosen_order;
  Solution sol = solve(0.0);
  chosen_order = order;
  if (sol.extra > free_bricks) {
    double lo = 0.0, hi = 0.0;
    for (const Group& g : groups)
      if (g.extra > 0) hi = std::max(hi, g.gain / g.extra);
    for (const Group& g : groups)
      for (const Child& c : g.children)
        if (c.extra > 0) hi = std::max(hi, c.gain / c.extra);
    hi = hi * 1.01 + 1e-300;
    Solution feasible = solve(hi);
    std::vector<std::vector<Child>> feasible_order = order;
    for (int it = 0; it < 12; ++it) {
      const double mid = 0.5 * (lo + hi);
      Solution s2 = solve(mid);
      if (s2.extra > free_bricks) {
        lo = mid;
      } else {
        hi = mid;
        feasible = std::move(s2);
        feasible_order = order;
      }
    }
    // The Lagrangian selection can overshoot (collapses priced as "profitable" that no split
    // needs): drop the dearest collapses the free bricks do not need. The infeasible selection
    // at the lower price, repaired by dropping its least valuable splits, is the other candidate.
    auto prune = [&](Solution& x, const std::vector<std::vector<Child>>& ord) {
      std::vector<std::size_t> taken;
      for (std::size_t i = 0; i < items.size(); ++i)
        if (x.item_taken[i]) taken.push_back(i);
      std::sort(taken.begin(), taken.end(), [&](std::size_t a, std::size_t b) {
        return items[a].cost / items[a].freed > items[b].cost / items[b].freed;
      });
      for (std::size_t i : taken)
        if (free_bricks - x.extra >= static_cast<long>(items[i].freed)) {
          x.item_taken[i] = 0;
          x.extra += items[i].freed;
          x.cost -= items[i].cost;
        }
      // Over the free bricks: drop whole groups, the least gain per extra brick first.
      std::vector<std::size_t> gs;
      for (std::size_t k = 0; k < groups.size(); ++k)
        if (x.group_option[k]) gs.push_back(k);
      auto group_gain = [&](std::size_t k, long& extra) {
        double g = groups[k].gain;
        extra = groups[k].extra;
        for (std::size_t j = 0; j + 1 < x.group_option[k]; ++j) {
          g += ord[k][j].gain;
          extra += ord[k][j].extra;
        }
        return g;
      };
      std::sort(gs.begin(), gs.end(), [&](std::size_t a, std::size_t b) {
        long ea = 0, eb = 0;
        const double ga = group_gain(a, ea), gb = group_gain(b, eb);
        return ga * static_cast<double>(std::max(eb, 1L)) < gb * static_cast<double>(std::max(ea, 1L));
      });
      for (std::size_t k : gs) {
        if (x.extra <= free_bricks) break;
        long e = 0;
        const double g = group_gain(k, e);
        if (e <= 0) continue;
        x.group_option[k] = 0;
        x.gain -= g;
        x.extra -= e;
      }
    };
    prune(feasible, feasible_order);
    Solution low = solve(lo);
    std::vector<std::vector<Child>> low_order = order;
    prune(low, low_order);
    if (low.extra <= free_bricks && low.gain - low.cost > feasible.gain - feasible.cost) {
      feasible = std::move(low);
      feasible_order = std::move(low_order);
    }
    sol = std::move(feasible);
    chosen_order = std::move(feasible_order);
    if (sol.extra > free_bricks) return;
  }
  if (!(sol.gain > 0.0)) return;
  if (!(sol.cost < (1.0 - opt_.hysteresis) * sol.gain)) return;
  // Execute: collapses first (they make the room), then the splits, each checked again.
  for (std::size_t i = 0; i < items.size(); ++i)
    if (sol.item_taken[i] && collapsible(items[i].p) && mayCollapse(items[i].p) &&
        static_cast<long>(dl_.size()) + uploadChange(items[i].p) <= static_cast<long>(allowance_)) {
      collapse(items[i].p);
      ++stats_.collapses;
    }
  auto try_split = [&](std::uint32_t b) {
    if (!inCut(b) || !tree_.splittable(b)) return false;
    if (hooks_.may_split && !hooks_.may_split(b)) {
      countBlocked(b);
      return false;
    }
    if (static_cast<long>(cut_.size() + tree_.visibleChildren(b) - 1) > max_bricks) return false;
    if (splitUploads(b) > allowance_) return false;
    split(b);
    ++stats_.splits;
    return true;
  };
  for (std::size_t k = 0; k < groups.size(); ++k) {
    const std::uint8_t o = sol.group_option[k];
    if (o == 0 || !try_split(groups[k].b)) continue;
    for (std::size_t j = 0; j + 1 < o; ++j) try_split(chosen_order[k][j].id);
  }
}

// The single visible child of c when stepping down to it is free and does not raise E: c is not
// resident (the upload moves one level down, no brick is added) and E(child) <= E(c) (always
// on octrees with block-monotone D, as I shrinks towards the leaves). kNoNode otherwise.
std::uint32_t CutUpdater::chainChild(std::uint32_t c) const {
  if (tree_.resident(c) || !tree_.splittable(c) || tree_.visibleChildren(c) != 1) return kNoNode;
  std::uint32_t next = tree_.firstChild(c);
  while (tree_.transparent(next)) ++next;
  return tree_.error(next, imp_) <= tree_.error(c, imp_) ? next : kNoNode;
}

// Lagrangian: split b, then each new node down its chain of free single-child steps. Returns
// the splits done.
std::uint32_t CutUpdater::splitChain(std::uint32_t b) {
  split(b);
  std::uint32_t splits = 1;
  const std::uint32_t first = tree_.firstChild(b);
  for (std::uint32_t i = 0; i < tree_.childCount(b); ++i) {
    std::uint32_t c = first + i;
    if (tree_.transparent(c)) continue;
    for (std::uint32_t next = chainChild(c); next != kNoNode; next = chainChild(c)) {
      if (hooks_.may_split && !hooks_.may_split(c)) break;
      split(c);
      ++splits;
      c = next;
    }
  }
  return splits;
}

// The node of S that covers x when x is in S or heads a split chain (every node from x down has
// one visible child, and the chain ends in S); kNoNode otherwise.
std::uint32_t CutUpdater::chainBottom(std::uint32_t x) const {
  while (!inCut(x)) {
    if (!tree_.splittable(x) || tree_.visibleChildren(x) != 1) return kNoNode;
    x = tree_.firstChild(x);
    while (tree_.transparent(x)) ++x;
  }
  return x;
}

// Collapsing q with its split chains (collapseChains): possible when q has two or more visible
// children, each in S or heading a split chain (chainBottom), none of those nodes of S in
// `excluded` (sorted; the plan's split candidates) and may_collapse allowing q and every chain
// node. Then `cost` = E(q) - sum of E over those nodes of S, `freed` = their count - 1 and
// `uploads` = the DL growth (q's upload, less those nodes' own).
bool CutUpdater::chainCollapseTerms(std::uint32_t q, std::span<const std::uint32_t> excluded, double& cost,
                                    std::uint32_t& uploads, std::uint32_t& freed) const {
  if (inCut(q) || collapsible(q) || !mayCollapse(q)) return false;
  double below = 0.0;
  std::uint32_t covered = 0, in_dl = 0;
  const std::uint32_t first = tree_.firstChild(q);
  for (std::uint32_t i = 0; i < tree_.childCount(q); ++i) {
    const std::uint32_t x = first + i;
    if (tree_.transparent(x)) continue;
    const std::uint32_t c = chainBottom(x);
    if (c == kNoNode || std::binary_search(excluded.begin(), excluded.end(), c)) return false;
    for (std::uint32_t y = tree_.parent(c); y != q; y = tree_.parent(y))
      if (!mayCollapse(y)) return false;
    below += cut_rec_[st_[c].cut_pos].err;
    in_dl += st_[c].dl_pos != kNoNode ? 1 : 0;
    ++covered;
  }
  if (covered < 2) return false;
  cost = nodeError(q) - below;
  const int du = (tree_.resident(q) ? 0 : 1) - static_cast<int>(in_dl);
  uploads = static_cast<std::uint32_t>(std::max(du, 0));
  freed = covered - 1;
  return true;
}

// Collapse q's split chains bottom-up (each chain node is in C once the one below it is in S),
// then q. Only for a q whose visible children all have a chainBottom (planPriced checked).
// Returns the collapses done.
std::uint32_t CutUpdater::collapseChains(std::uint32_t q) {
  std::uint32_t done = 0;
  std::vector<std::uint32_t> chain;
  const std::uint32_t first = tree_.firstChild(q);
  for (std::uint32_t i = 0; i < tree_.childCount(q); ++i) {
    chain.clear();
    for (std::uint32_t x = first + i; !tree_.transparent(x) && !inCut(x);) {
      chain.push_back(x);
      x = tree_.firstChild(x);
      while (tree_.transparent(x)) ++x;
    }
    for (auto it = chain.rbegin(); it != chain.rend(); ++it) {
      collapse(*it);
      ++done;
    }
  }
  collapse(q);
  return done + 1;
}

namespace {

// One expansion of the Lagrangian plan: split a cut node (and its single-child chains).
struct PlanSplit {
  std::uint32_t b;
  double gain;          // E(b) - sum of E over the nodes that replace it
  std::uint32_t uploads;  // DL growth
  std::uint32_t extra;  // bricks added
};
struct PlanCollapse {
  std::uint32_t p;
  double cost;          // E(p) - sum of E(c) over its children
  std::uint32_t uploads;
  std::uint32_t freed;
  bool chains = false;  // p is not in C: its split chains are collapsed first (collapseChains)
};
struct Plan {
  double gain = 0.0, cost = 0.0;
  std::vector<std::uint32_t> splits, collapses;  // indices into the candidates
  double objective() const { return gain - cost; }
};

// Splits in order of priced gain per upload (the bricks they add priced at lambda).
void priceOrder(double lambda, const std::vector<PlanSplit>& splits,
                std::vector<std::pair<double, std::uint32_t>>& order) {
  order.clear();
  for (std::uint32_t i = 0; i < splits.size(); ++i) {
    const PlanSplit& s = splits[i];
    const double priced = s.gain - lambda * s.extra;
    if (!(priced > 0.0)) continue;
    order.push_back({priced / std::max(static_cast<double>(s.uploads), 0.25), i});
  }
  std::sort(order.begin(), order.end(), [](const auto& x, const auto& y) { return x.first > y.first; });
}

// With the resources fixed (uploads and bricks left after the chosen collapses), take the
// splits in the given order that still fit both.
Plan fill(const std::vector<std::pair<double, std::uint32_t>>& order, const std::vector<PlanSplit>& splits,
          std::uint32_t uploads, long bricks) {
  Plan plan;
  std::uint32_t used = 0;
  long added = 0;
  for (const auto& [score, i] : order) {
    const PlanSplit& s = splits[i];
    if (used + s.uploads > uploads || added + static_cast<long>(s.extra) > bricks) continue;
    used += s.uploads;
    added += s.extra;
    plan.gain += s.gain;
    plan.splits.push_back(i);
  }
  return plan;
}

// Why no plan was found, named by the rules of section 4 for the best split of S (the first
// candidate): it alone exceeds the uploads (2), the collapses that would make room exceed them
// (3), C cannot free enough bricks, or the collapses cost more than the split gains (3).
StopRule whyNoPlan(const PlanSplit& s, const std::vector<PlanCollapse>& colls, std::uint32_t room,
                   long free_bricks) {
  if (s.uploads > room) return StopRule::UploadBudget;
  std::uint32_t uploads = s.uploads;
  long bricks = free_bricks;
  for (const PlanCollapse& c : colls) {
    if (bricks >= static_cast<long>(s.extra)) break;
    uploads += c.uploads;
    if (uploads > room) return StopRule::CollapseUploads;
    bricks += c.freed;
  }
  return bricks >= static_cast<long>(s.extra) ? StopRule::CollapseCost : StopRule::NoCollapsible;
}

}  // namespace

// Lagrangian, the first step of a frame. The frame's problem is a knapsack with two resources
// (N bricks, M uploads) over the splits of S and the collapses of C. Candidates: the 2M' + 8
// best splits of S by upload-priced key (M' = uploads left), each descending its single-child
// chains (free in uploads and bricks), and the cheapest collapses of C by increase per freed
// brick, enough to free 2M' + 16 bricks. For each brick price lambda at the collapses'
// breakpoints (0, each candidate's cost per freed brick, no collapses at all), priceAt() builds
// a plan; the plan of largest true reduction (gain - cost) is executed if its collapses cost
// less than (1 - h) x its splits' gain. O(M log M) on top of the heap operations.
bool CutUpdater::planPriced(const CutBudgets& budgets) {
  const long max_bricks = std::max<std::uint32_t>(budgets.max_bricks, 1);
  const auto room = dl_.size() < allowance_ ? static_cast<std::uint32_t>(allowance_ - dl_.size()) : 0u;
  const long free_bricks = std::max(0L, max_bricks - static_cast<long>(cut_.size()));

  std::vector<PlanSplit> splits;
  std::vector<IndexedHeap<true>::Entry> popped_s;  // id = cut position
  coll_mark_.assign(coll_.size(), 0);
  const std::size_t k_split = 2 * std::size_t(room) + 8;
  while (splits.size() < k_split && popped_s.size() < 4 * k_split) {
    // In key order (reduction per upload at the queue's brick price), but past keys <= 0: a
    // split whose bricks look too dear at that price may pay at a lower one (free bricks, or
    // bricks a collapse frees anyway).
    // The node's own data from its cut record (first child, DL membership, parent's C slot):
    // only its children's group is read from the tree.
    const std::uint32_t b = splitTop();
    if (b == kNoNode) break;
    const std::uint32_t pos = split_.top();
    popped_s.push_back({split_.topKey(), pos});
    split_.pop();
    if (hooks_.may_split && !hooks_.may_split(b)) continue;  // the loop below counts the veto
    const CutRec& rec = cut_rec_[pos];
    PlanSplit s{b, rec.err, 0, 0};
    std::uint32_t count = 0;
    const std::uint32_t first = rec.first_child;
    const bool fast = simpleOctree();
    const ChildAxes axes = fast ? childAxes(rec) : ChildAxes{};
    const glm::vec3 mid = childMid(rec);
    for (std::uint32_t i = 0; i < rec.child_count; ++i) {
      std::uint32_t c = first + i;
      if (tree_.transparent(c)) continue;
      for (std::uint32_t next = chainChild(c); next != kNoNode; next = chainChild(c)) c = next;
      s.gain -= c != first + i ? tree_.error(c, imp_) : fast ? childError(axes, tree_.data(c)) : childError(rec, mid, c);
      s.uploads += tree_.resident(c) ? 0 : 1;
      ++count;
    }
    if (rec.in_dl && s.uploads > 0) --s.uploads;  // b itself leaves DL
    s.extra = count - 1;
    if (!(s.gain > 0.0)) continue;
    splits.push_back(s);
    if (rec.parent_slot != kNoNode) coll_mark_[rec.parent_slot] = 1;  // its parent is no collapse candidate
  }
  for (const auto& e : popped_s) split_.push(e.id, e.key);  // positions: the cut did not change
  stats_.candidates += static_cast<std::uint32_t>(splits.size());
  if (splits.empty()) {
    stats_.stop = StopRule::ZeroError;
    return false;
  }

  std::vector<PlanCollapse> colls;
  std::vector<IndexedHeap<false>::Entry> popped_c;
  std::uint64_t freed = 0;
  const std::size_t pop_limit = 4 * std::size_t(room) + 32;
  while (colls.size() < room && freed < 2 * std::uint64_t(room) + 16 && !collapse_.empty() &&
         popped_c.size() < pop_limit) {
    const std::uint32_t slot = collapse_.top(), p = coll_[slot];
    popped_c.push_back({collapse_.topKey(), slot});
    collapse_.pop();
    const CollRec& r = coll_rec_[slot];
    if (r.visible_children < 2 || coll_mark_[slot] || !mayCollapse(p)) continue;
    const int du = uploadChange(p);
    colls.push_back({p, r.err - r.child_sum, static_cast<std::uint32_t>(std::max(du, 0)), r.visible_children - 1});
    freed += r.visible_children - 1;
  }
  for (const auto& e : popped_c) collapse_.push(e.id, e.key);
  if (opt_.chain_collapses) {
    // C's single-child parents are the bottoms of split chains: the parent q of each chain's
    // top is a collapse candidate when its chains and its children in S cover all of it. One
    // pass over C (O(N)); the candidates then join C's cheapest in order of cost per freed brick.
    std::vector<std::uint32_t> excluded, tops;
    for (const PlanSplit& sp : splits) excluded.push_back(sp.b);
    std::sort(excluded.begin(), excluded.end());
    for (std::uint32_t slot = 0; slot < coll_.size(); ++slot) {
      if (coll_rec_[slot].visible_children != 1) continue;
      std::uint32_t x = coll_[slot];
      for (std::uint32_t up = tree_.parent(x); up != kNoNode && tree_.visibleChildren(up) == 1; up = tree_.parent(x)) x = up;
      if (tree_.parent(x) != kNoNode) tops.push_back(tree_.parent(x));
    }
    std::sort(tops.begin(), tops.end());
    tops.erase(std::unique(tops.begin(), tops.end()), tops.end());
    for (std::uint32_t q : tops) {
      PlanCollapse c{q, 0.0, 0, 0, true};
      if (chainCollapseTerms(q, excluded, c.cost, c.uploads, c.freed)) colls.push_back(c);
    }
    std::stable_sort(colls.begin(), colls.end(), [](const PlanCollapse& x, const PlanCollapse& y) {
      return x.cost / static_cast<double>(x.freed) < y.cost / static_cast<double>(y.freed);
    });
  }

  // The collapses: the k cheapest per freed brick (k <= kMaxCollapses, a constant), leaving
  // room - uploads(k) uploads and free + freed(k) bricks. The splits for those resources: a
  // greedy fill by gain per upload with the bricks priced at lambda, for lambda in a fixed set
  // of multiples of the collapses' price per brick (the Lagrangian multiplier of the brick
  // budget; 0 = bricks free). The (k, lambda) of largest true reduction wins.
  constexpr std::size_t kMaxCollapses = 16;
  constexpr double kPriceFactors[] = {0.0, 0.25, 0.5, 1.0, 2.0, 4.0};
  double ref_price = 0.0;
  for (std::size_t k = 0; k < colls.size() && k < 4; ++k)
    ref_price = std::max(ref_price, colls[k].cost / static_cast<double>(colls[k].freed));
  if (!(ref_price > 0.0)) {
    for (const PlanSplit& sp : splits)
      if (sp.extra > 0) ref_price = std::max(ref_price, sp.gain / sp.extra);
  }
  const std::size_t kmax = std::min(colls.size(), kMaxCollapses);
  std::vector<std::pair<double, std::uint32_t>> order;
  const double keep = 1.0 - opt_.hysteresis;
  Plan best;
  for (double factor : kPriceFactors) {
    priceOrder(factor * ref_price, splits, order);
    std::uint32_t cu = 0;
    long cf = 0;
    double cc = 0.0;
    for (std::size_t k = 0; k <= kmax; ++k) {
      if (k > 0) {
        cu += colls[k - 1].uploads;
        cf += colls[k - 1].freed;
        cc += colls[k - 1].cost;
      }
      if (cu > room) break;
      Plan p = fill(order, splits, room - cu, free_bricks + cf);
      p.cost = cc;
      for (std::size_t j = 0; j < k; ++j) p.collapses.push_back(static_cast<std::uint32_t>(j));
      if (p.objective() > best.objective() && (k == 0 || p.cost < keep * p.gain)) best = std::move(p);
    }
  }
  if (!(best.gain > 0.0)) {  // no plan lowers E(S) within both budgets
    stats_.stop = whyNoPlan(splits.front(), colls, room, free_bricks);
    return false;
  }

  // Execute: collapses first (they make the room), then the splits, each checked again.
  for (std::uint32_t j : best.collapses) {
    const std::uint32_t p = colls[j].p;
    if (colls[j].chains) {
      double cost = 0.0;
      std::uint32_t uploads = 0, frees = 0;
      if (chainCollapseTerms(p, {}, cost, uploads, frees) &&
          static_cast<long>(dl_.size() + uploads) <= static_cast<long>(allowance_)) {
        const std::uint32_t n = collapseChains(p);
        stats_.collapses += n;
        stats_.chain_collapses += n;
      }
      continue;
    }
    if (collapsible(p) && mayCollapse(p) &&
        static_cast<long>(dl_.size()) + uploadChange(p) <= static_cast<long>(allowance_)) {
      collapse(p);
      ++stats_.collapses;
    }
  }
  for (std::uint32_t i : best.splits) {
    const PlanSplit& s = splits[i];
    if (!inCut(s.b) || !tree_.splittable(s.b)) continue;
    if (static_cast<long>(cut_.size() + s.extra) > max_bricks) continue;
    if (dl_.size() + s.uploads > allowance_) continue;
    if (hooks_.may_split && !hooks_.may_split(s.b)) {
      countBlocked(s.b);
      continue;
    }
    stats_.splits += splitChain(s.b);
  }
  return true;
}

bool CutUpdater::setAside(std::uint32_t b, std::uint32_t& skips, std::uint32_t limit) {
  if ((!opt_.skip_unaffordable && opt_.priority != CutPriority::Ours &&
       opt_.priority != CutPriority::Lagrangian) || skips >= limit)
    return false;
  aside_.push_back({split_.key(st_[b].cut_pos), b});
  split_.remove(st_[b].cut_pos);
  ++skips;
  return true;
}

void CutUpdater::splitAndCollapse(const CutBudgets& budgets) {
  // Ours: plan, then plan again on the new state while a round changes the cut and uploads are
  // left (a round's Lagrangian selection may leave uploads that the next one can use).
  if (opt_.priority == CutPriority::Ours)
    for (int round = 0; round < 4; ++round) {
      const std::uint32_t ops = stats_.splits + stats_.collapses;
      planFrame(budgets);
      if (stats_.splits + stats_.collapses == ops || dl_.size() >= allowance_) break;
    }
  if (opt_.priority == CutPriority::Lagrangian) {
    // The loop below only follows up a plan that changed the cut (the new nodes' splits) while
    // uploads are left: when the plan, which weighed the 2M' + 8 best splits of S (including
    // any into resident children) with up to 16 collapses each, found nothing, neither would
    // the loop's one-split exchanges.
    if (!planPriced(budgets)) return;
    if (dl_.size() >= allowance_) {
      stats_.stop = StopRule::UploadBudget;
      return;
    }
  }
  const std::size_t max_bricks = std::max<std::uint32_t>(budgets.max_bricks, 1);
  const std::uint64_t cap = std::uint64_t(opt_.operation_cap_factor) *
                            (std::uint64_t(budgets.max_bricks) + budgets.max_uploads + 16);
  // Lagrangian: its plan has already weighed the 2M' + 8 best splits; fewer set-asides after it.
  const std::uint32_t skip_limit = opt_.priority == CutPriority::Lagrangian ? 2 * budgets.max_uploads + 8
                                                                             : 8 * budgets.max_uploads + 64;
  std::uint32_t skips = 0;
  aside_.clear();
  while (true) {
    if (std::uint64_t(stats_.splits) + stats_.collapses >= cap) {
      stats_.stop = StopRule::OperationCap;
      break;
    }
    const std::uint32_t b = splitTop();
    if (b == kNoNode || !(split_.topKey() > 0.0)) {
      // After set-asides the frame ended because the better splits did not fit: keep that reason.
      if (skips == 0) stats_.stop = StopRule::ZeroError;
      break;
    }
    if (hooks_.may_split && !hooks_.may_split(b)) {
      countBlocked(b);
      aside_.push_back({split_.key(st_[b].cut_pos), b});
      split_.remove(st_[b].cut_pos);
      continue;
    }
    const std::uint32_t uploads = splitUploads(b);
    if (uploads > allowance_) {
      stats_.stop = StopRule::UploadBudget;
      if (setAside(b, skips, skip_limit)) continue;
      break;
    }
    if (cut_.size() + tree_.visibleChildren(b) - 1 <= max_bricks) {
      split(b);
      ++stats_.splits;
      continue;
    }
    if (opt_.priority == CutPriority::Ours ? exchangeOurs(b, uploads, budgets) : exchange(b, uploads, budgets))
      continue;
    if (!setAside(b, skips, skip_limit)) break;
  }
  // Set-aside nodes are still in S: their exact keys go back into its queue.
  for (const auto& e : aside_)
    if (inCut(e.id)) split_.push(st_[e.id].cut_pos, e.key);
  aside_.clear();
}

CutDelta CutUpdater::finishFrame(const CutBudgets& budgets) {
  if (opt_.check_every_frame) {
    Status s = checkInvariant(budgets);
    if (s.ok()) s = checkSplitKeys();
    if (!s.ok()) {
      std::fprintf(stderr, "volroam: cut invariant: %s\n", s.error().message.c_str());
      VR_CHECK(false, "the cut invariant is broken after a frame");
    }
  }
  stats_.output_error = sumErrors(cut_rec_, tree_.totalVoxels());
  CutDelta delta;
  for (std::uint32_t t : touched_list_) {
    const bool now = inCut(t);
    if (now && !st_[t].was_in_cut) delta.entered.push_back(t);
    if (!now && st_[t].was_in_cut) delta.left.push_back(t);
  }
  delta.uploads = dl_;
  for (std::uint32_t u : dl_) {
    tree_.setResident(u, true);
    st_[u].dl_pos = kNoNode;
    cut_rec_[st_[u].cut_pos].in_dl = 0;
  }
  dl_.clear();
  for (std::uint32_t l : delta.left) tree_.setResident(l, false);
  if (uploadKeys())
    for (std::uint32_t l : delta.left) {
      const std::uint32_t p = tree_.parent(l);
      if (p != kNoNode && inCut(p) && tree_.splittable(p)) {
        CutRec& r = cut_rec_[st_[p].cut_pos];
        r.child_uploads = countChildUploads(p);
        setKeyTerms(r);
        syncSplitSlot(st_[p].cut_pos);
      }
    }
  return delta;
}

// Every key in S's queue is at least the node's exact key (an upper bound, or exact), and every
// splittable cut node left out of it has a bound below the floor: the top of the queue is the top
// of S. Valid within the frame (the cached child uploads change at its end).
Status CutUpdater::checkSplitKeys() const {
  for (const auto& e : split_.entries()) {
    const double exact = splitPriority(cut_[e.id]);
    if (e.key < exact)
      return makeError("split key of node " + std::to_string(cut_[e.id]) + " is below its exact key (" +
                       std::to_string(e.key) + " < " + std::to_string(exact) + ")");
  }
  for (std::uint32_t pos = 0; pos < cut_.size(); ++pos) {
    if (!split_cold_[pos]) continue;
    const double bound = splitBound(cut_rec_[pos]);
    if (!(bound < split_floor_) || bound < splitPriority(cut_[pos]))
      return makeError("node " + std::to_string(cut_[pos]) + " is left out of S's queue with a bound that may reach the top");
  }
  return Ok{};
}

Status CutUpdater::checkInvariant(const CutBudgets& budgets) const {
  const std::uint32_t bricks = std::max({budgets.max_bricks, 1u, vetoed_floor_});
  VR_TRY_STATUS(checkCut(tree_, cut_, bricks, std::max(budgets.max_uploads, allowance_)));
  std::size_t non_resident = 0, splittable = 0, cold = 0;
  std::unordered_set<std::uint32_t> parents;
  if (cut_rec_.size() != cut_.size()) return makeError("cut records out of step with the cut");
  for (std::uint32_t pos = 0; pos < cut_.size(); ++pos) {
    const std::uint32_t b = cut_[pos];
    const CutRec& r = cut_rec_[pos];
    if (st_[b].cut_pos != pos || r.id != b) return makeError("cut position of node " + std::to_string(b) + " is stale");
    if (r.terms.distortion != tree_.distortion(b) || r.visible_children != tree_.visibleChildren(b))
      return makeError("cut record of node " + std::to_string(b) + " is stale");
    const std::uint32_t p = tree_.parent(b);
    if (r.parent_slot != (p != kNoNode ? st_[p].c_pos : kNoNode))
      return makeError("cut record of node " + std::to_string(b) + " points at the wrong C slot");
    if (r.in_dl != (st_[b].dl_pos != kNoNode ? 1 : 0) || r.first_child != tree_.firstChild(b) ||
        r.child_count != tree_.childCount(b))
      return makeError("cut record of node " + std::to_string(b) + " is stale (DL flag or children)");
    if (!tree_.resident(b)) {
      ++non_resident;
      if (st_[b].dl_pos == kNoNode) return makeError("node " + std::to_string(b) + " needs an upload but is not in DL");
    }
    if (tree_.splittable(b)) {
      ++splittable;
      if (split_.contains(pos) == (split_cold_[pos] != 0))
        return makeError("splittable cut node " + std::to_string(b) + (split_cold_[pos] ? " is both in S's queue and left out" : " is not in S's queue"));
      if (split_cold_[pos]) ++cold;
      if (uploadKeys() && r.child_uploads != countChildUploads(b))
        return makeError("cached child uploads of node " + std::to_string(b) + " are stale");
      if (r.child_half != tree_.childHalf(b))
        return makeError("cut record of node " + std::to_string(b) + " has a stale child split");
      CutRec fresh = r;
      setKeyTerms(fresh);
      if (fresh.key_price != r.key_price || fresh.key_cost != r.key_cost || fresh.child_coef != r.child_coef)
        return makeError("cached key terms of node " + std::to_string(b) + " are stale");
    }
    if (p != kNoNode) parents.insert(p);
  }
  if (non_resident != dl_.size()) return makeError("DL holds nodes that are not in the cut");
  if (splittable != split_.size() + cold) return makeError("S's queue holds nodes that are not in the cut");
  if (split_cold_.size() != cut_.size()) return makeError("S's left-out flags out of step with the cut");
  VR_TRY_STATUS(checkSplitSlots());
  std::size_t collapsible = 0;
  for (std::uint32_t p : parents) {
    std::uint32_t actual = 0;
    for (std::uint32_t i = 0; i < tree_.childCount(p); ++i) actual += inCut(tree_.firstChild(p) + i) ? 1 : 0;
    if (actual != st_[p].children_in_cut) return makeError("children count of node " + std::to_string(p) + " is stale");
    const bool should = actual == tree_.visibleChildren(p);
    const bool is = st_[p].c_pos != kNoNode;
    if (should != is || is != (is && collapse_.contains(st_[p].c_pos)))
      return makeError("node " + std::to_string(p) + (should ? " belongs in C but is not there" : " is in C but not collapsible"));
    if (is && (coll_[st_[p].c_pos] != p || coll_rec_[st_[p].c_pos].terms.distortion != tree_.distortion(p)))
      return makeError("C record of node " + std::to_string(p) + " is stale");
    collapsible += should ? 1 : 0;
  }
  if (collapsible != coll_.size() || collapsible != collapse_.size())
    return makeError("C holds nodes that are not collapsible");
  return Ok{};
}

}  // namespace volroam
