#include "volume/cut_update.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <functional>
#include <limits>
#include <queue>
#include <unordered_set>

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
  }
  return "?";
}

Expected<CutPriority> parsePriority(std::string_view name) {
  if (name == "naive") return CutPriority::Naive;
  if (name == "improved") return CutPriority::Improved;
  if (name == "improved-net") return CutPriority::ImprovedNet;
  if (name == "improved-upload") return CutPriority::ImprovedUpload;
  return makeError("unknown cut priority \"" + std::string(name) +
                   "\" (expected naive, improved, improved-net or improved-upload)");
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

CutUpdater::CutUpdater(CutTree& tree, CutUpdateOptions options) : tree_(tree), opt_(options) {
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
  st_.assign(k, NodeState{});
  split_.resize(k);
  collapse_.resize(k);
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
      return m > 1 ? value / static_cast<double>(m - 1) : kInf;
  }
  return value;
}

double CutUpdater::childErrorSum(std::uint32_t b) const {
  double sum = 0.0;
  const std::uint32_t first = tree_.firstChild(b);
  for (std::uint32_t i = 0; i < tree_.childCount(b); ++i)
    if (!tree_.transparent(first + i)) sum += tree_.error(first + i, imp_);
  return sum;
}

double CutUpdater::cutChildErrorSum(std::uint32_t p) const {
  double sum = 0.0;
  const std::uint32_t first = tree_.firstChild(p);
  for (std::uint32_t i = 0; i < tree_.childCount(p); ++i)
    if (inCut(first + i)) sum += st_[first + i].err;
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
  const std::uint32_t uploads = inCut(b) ? st_[b].child_uploads : countChildUploads(b);
  const double extra = static_cast<double>(m - 1);
  const double cost = std::max(static_cast<double>(uploads) + extra / 7.0, 0.25);
  return (gain - lambda_ * extra) / cost;
}

double CutUpdater::splitPriority(std::uint32_t b) const {
  const double e = inCut(b) ? st_[b].err : tree_.error(b, imp_);
  if (opt_.priority == CutPriority::Naive) return e;
  if (opt_.priority == CutPriority::ImprovedUpload) return uploadPriced(b, e - childErrorSum(b));
  return perBrick(e - childErrorSum(b), tree_.visibleChildren(b), true);
}

double CutUpdater::splitBound(std::uint32_t b) const {
  // E(c) >= 0, so E(b) per brick bounds the exact reduction per brick from above.
  if (opt_.priority == CutPriority::ImprovedUpload) return uploadPriced(b, st_[b].err);
  return perBrick(st_[b].err, tree_.visibleChildren(b), true);
}

double CutUpdater::collapsePriority(std::uint32_t p) const {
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

void CutUpdater::updateCollapsible(std::uint32_t p) {
  const bool should = !inCut(p) && tree_.visibleChildren(p) > 0 &&
                      st_[p].children_in_cut == tree_.visibleChildren(p);
  if (should && !collapse_.contains(p)) collapse_.push(p, collapsePriority(p));
  else if (!should && collapse_.contains(p)) collapse_.remove(p);
}

void CutUpdater::addToCut(std::uint32_t b) {
  touch(b);
  st_[b].cut_pos = static_cast<std::uint32_t>(cut_.size());
  cut_.push_back(b);
  st_[b].err = tree_.error(b, imp_);
  if (tree_.splittable(b)) {
    if (opt_.priority == CutPriority::ImprovedUpload) st_[b].child_uploads = countChildUploads(b);
    const bool naive = opt_.priority == CutPriority::Naive;
    st_[b].exact = naive ? 1 : 0;
    split_.push(b, naive ? st_[b].err : splitBound(b));
  }
  if (!tree_.resident(b)) {
    st_[b].dl_pos = static_cast<std::uint32_t>(dl_.size());
    dl_.push_back(b);
  }
  const std::uint32_t p = tree_.parent(b);
  if (p != kNoNode) {
    ++st_[p].children_in_cut;
    updateCollapsible(p);
  }
}

void CutUpdater::removeFromCut(std::uint32_t b) {
  touch(b);
  const std::uint32_t i = st_[b].cut_pos;
  cut_[i] = cut_.back();
  st_[cut_[i]].cut_pos = i;
  cut_.pop_back();
  st_[b].cut_pos = kNoNode;
  if (split_.contains(b)) split_.remove(b);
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
  removeFromCut(b);
  const std::uint32_t first = tree_.firstChild(b);
  for (std::uint32_t i = 0; i < tree_.childCount(b); ++i)
    if (!tree_.transparent(first + i)) addToCut(first + i);
}

// Collapse(p): p's children leave S and DL, p enters S (DL if not resident) and leaves C;
// parent(p) joins C when all its children are now in S.
void CutUpdater::collapse(std::uint32_t p) {
  VR_CHECK(collapse_.contains(p), "collapse: node is not collapsible");
  const std::uint32_t first = tree_.firstChild(p);
  for (std::uint32_t i = 0; i < tree_.childCount(p); ++i)
    if (inCut(first + i)) removeFromCut(first + i);
  addToCut(p);
}

// ---- the frame ---------------------------------------------------------------------------

void CutUpdater::refreshErrors() {
  for (std::uint32_t b : cut_) st_[b].err = tree_.error(b, imp_);
  const bool naive = opt_.priority == CutPriority::Naive;
  collapse_.rekeyAll([&](std::uint32_t p) { return collapsePriority(p); });
  lambda_ = 0.0;
  if (opt_.priority == CutPriority::ImprovedUpload && !collapse_.empty() &&
      cut_.size() + 7 > frame_bricks_ && std::isfinite(collapse_.topKey()))
    lambda_ = collapse_.topKey();
  split_.rekeyAll([&](std::uint32_t b) {
    st_[b].exact = naive ? 1 : 0;
    return naive ? st_[b].err : splitBound(b);
  });
}

void CutUpdater::rebuildHeaps() {
  split_.clear();
  collapse_.clear();
  for (std::uint32_t b : cut_) {
    if (tree_.splittable(b)) split_.push(b, 0.0);
    if (opt_.priority == CutPriority::ImprovedUpload) st_[b].child_uploads = countChildUploads(b);
    const std::uint32_t p = tree_.parent(b);
    if (p != kNoNode) updateCollapsible(p);
  }
}

void CutUpdater::beginFrame() {
  stats_ = CutFrameStats{};
  for (std::uint32_t t : touched_list_) st_[t].touched = 0;
  touched_list_.clear();
}

static double sumErrors(const std::vector<std::uint32_t>& cut, const std::vector<CutUpdater::NodeState>& st,
                        std::uint64_t total) {
  double s = 0.0;
  for (std::uint32_t b : cut) s += st[b].err;
  return total > 0 ? s / static_cast<double>(total) : s;
}

CutDelta CutUpdater::update(const Importance& imp, const CutBudgets& budgets) {
  beginFrame();
  imp_ = imp;
  frame_bricks_ = std::max<std::uint32_t>(budgets.max_bricks, 1);
  refreshErrors();
  stats_.input_error = sumErrors(cut_, st_, tree_.totalVoxels());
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
  stats_.input_error = sumErrors(cut_, st_, tree_.totalVoxels());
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
  if (dl_.size() > allowance_) {
    using Item = std::pair<double, std::uint32_t>;
    std::priority_queue<Item, std::vector<Item>, std::greater<Item>> pq;
    auto offer = [&](std::uint32_t p) {
      if (p != kNoNode && collapse_.contains(p) && uploadChange(p) < 0) pq.push({collapse_.key(p), p});
    };
    for (std::uint32_t d : dl_) offer(tree_.parent(d));
    while (dl_.size() > allowance_ && !pq.empty()) {
      const std::uint32_t p = pq.top().second;
      pq.pop();
      if (!collapse_.contains(p) || uploadChange(p) >= 0) continue;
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
      const std::uint32_t p = collapse_.top();
      popped.push_back({collapse_.topKey(), p});
      collapse_.pop();
      if (tree_.visibleChildren(p) < 2) {
        if (frees_none == kNoNode) frees_none = p;
        continue;
      }
      if (static_cast<long>(dl_.size()) + uploadChange(p) <= static_cast<long>(allowance_)) {
        chosen = p;
        break;
      }
      if (over_allowance == kNoNode) over_allowance = p;
    }
    for (const auto& e : popped) collapse_.push(e.id, e.key);
    if (chosen == kNoNode) chosen = over_allowance != kNoNode ? over_allowance : frees_none;
    collapse(chosen);
    ++stats_.collapses;
    allowance_ = std::max<std::uint32_t>(allowance_, static_cast<std::uint32_t>(dl_.size()));
  }
  stats_.forced_uploads = allowance_ - budgets.max_uploads;
}

std::uint32_t CutUpdater::splitTop() {
  while (!split_.empty()) {
    const std::uint32_t b = split_.top();
    if (st_[b].exact) return b;
    st_[b].exact = 1;
    split_.update(b, splitPriority(b));
  }
  return kNoNode;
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
    const std::uint32_t p = collapse_.top();
    const double key = collapse_.topKey();
    popped.push_back({key, p});
    collapse_.pop();
    if (p == tree_.parent(b) || tree_.visibleChildren(p) < 2) continue;
    // improved-upload's keys are per upload vs per freed brick: only the true check below applies.
    if (opt_.priority != CutPriority::ImprovedUpload && !(key < split_key * keep)) {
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
    const double gain = st_[b].err - childErrorSum(b);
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

bool CutUpdater::setAside(std::uint32_t b, std::uint32_t& skips, std::uint32_t limit) {
  if (!opt_.skip_unaffordable || skips >= limit) return false;
  aside_.push_back({split_.key(b), b});
  split_.remove(b);
  ++skips;
  return true;
}

void CutUpdater::splitAndCollapse(const CutBudgets& budgets) {
  const std::size_t max_bricks = std::max<std::uint32_t>(budgets.max_bricks, 1);
  const std::uint64_t cap = std::uint64_t(opt_.operation_cap_factor) *
                            (std::uint64_t(budgets.max_bricks) + budgets.max_uploads + 16);
  const std::uint32_t skip_limit = 8 * budgets.max_uploads + 64;
  std::uint32_t skips = 0;
  aside_.clear();
  while (true) {
    if (std::uint64_t(stats_.splits) + stats_.collapses >= cap) {
      stats_.stop = StopRule::OperationCap;
      break;
    }
    const std::uint32_t b = splitTop();
    if (b == kNoNode || !(split_.topKey() > 0.0)) {
      stats_.stop = StopRule::ZeroError;
      break;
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
    if (exchange(b, uploads, budgets)) continue;
    if (!setAside(b, skips, skip_limit)) break;
  }
  // Set-aside nodes are still in S: their exact keys go back into its queue.
  for (const auto& e : aside_)
    if (inCut(e.id)) split_.push(e.id, e.key);
  aside_.clear();
}

CutDelta CutUpdater::finishFrame(const CutBudgets& budgets) {
  if (opt_.check_every_frame) {
    const Status s = checkInvariant(budgets);
    if (!s.ok()) {
      std::fprintf(stderr, "volroam: cut invariant: %s\n", s.error().message.c_str());
      VR_CHECK(false, "the cut invariant is broken after a frame");
    }
  }
  stats_.output_error = sumErrors(cut_, st_, tree_.totalVoxels());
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
  }
  dl_.clear();
  for (std::uint32_t l : delta.left) tree_.setResident(l, false);
  if (opt_.priority == CutPriority::ImprovedUpload)
    for (std::uint32_t l : delta.left) {
      const std::uint32_t p = tree_.parent(l);
      if (p != kNoNode && inCut(p) && tree_.splittable(p)) st_[p].child_uploads = countChildUploads(p);
    }
  return delta;
}

Status CutUpdater::checkInvariant(const CutBudgets& budgets) const {
  const std::uint32_t bricks = std::max<std::uint32_t>(budgets.max_bricks, 1);
  VR_TRY_STATUS(checkCut(tree_, cut_, bricks, std::max(budgets.max_uploads, allowance_)));
  std::size_t non_resident = 0, splittable = 0;
  std::unordered_set<std::uint32_t> parents;
  for (std::uint32_t b : cut_) {
    if (!tree_.resident(b)) {
      ++non_resident;
      if (st_[b].dl_pos == kNoNode) return makeError("node " + std::to_string(b) + " needs an upload but is not in DL");
    }
    if (tree_.splittable(b)) {
      ++splittable;
      if (!split_.contains(b)) return makeError("splittable cut node " + std::to_string(b) + " is not in S's queue");
      if (opt_.priority == CutPriority::ImprovedUpload && st_[b].child_uploads != countChildUploads(b))
        return makeError("cached child uploads of node " + std::to_string(b) + " are stale");
    }
    if (tree_.parent(b) != kNoNode) parents.insert(tree_.parent(b));
  }
  if (non_resident != dl_.size()) return makeError("DL holds nodes that are not in the cut");
  if (splittable != split_.size()) return makeError("S's queue holds nodes that are not in the cut");
  std::size_t collapsible = 0;
  for (std::uint32_t p : parents) {
    std::uint32_t actual = 0;
    for (std::uint32_t i = 0; i < tree_.childCount(p); ++i) actual += inCut(tree_.firstChild(p) + i) ? 1 : 0;
    if (actual != st_[p].children_in_cut) return makeError("children count of node " + std::to_string(p) + " is stale");
    const bool should = actual == tree_.visibleChildren(p);
    if (should != collapse_.contains(p))
      return makeError("node " + std::to_string(p) + (should ? " belongs in C but is not there" : " is in C but not collapsible"));
    collapsible += should ? 1 : 0;
  }
  if (collapsible != collapse_.size()) return makeError("C holds nodes that are not collapsible");
  return Ok{};
}

}  // namespace volroam
