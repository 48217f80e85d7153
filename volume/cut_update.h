// Split-and-collapse (ALGORITHMS.md section 4): the per-frame, error-controlled update of the cut
// S under N bricks resident and M uploads this frame, with the collapsible set C and download
// list DL, naive / improved / improved-net priorities, and the TF-change repair. Per frame it
// touches only the cut, its collapsible parents and the nodes it splits or collapses:
// O(N + M log M), independent of the tree size.
#pragma once

#include <cstdint>
#include <functional>
#include <limits>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "volume/cut_tree.h"
#include "volume/floor_test.h"
#include "volume/indexed_heap.h"
#include "volume/paged_array.h"

namespace volroam {

enum class CutPriority {
  Naive,        // split the largest E(b), collapse the smallest E(p)
  Improved,     // (E(b) - sum_c E(c)) / m(b), the same quotient for collapses
  ImprovedNet,  // (E(b) - sum_c E(c)) / (m(b) - 1): per extra brick
  // Ours, for when both budgets bind: reduction per upload with the extra bricks priced by the
  // cheapest collapse, (E(b) - sum_c E(c) - lambda (m(b) - 1)) / (u(b) + (m(b) - 1) / 7), lambda =
  // the smallest error increase per freed brick in C when the cut is full (0 otherwise), u(b) =
  // b's non-resident visible children. Collapses by increase per freed brick.
  ImprovedUpload,
  // Ours (measured in docs/BENCHMARKS.md; not the renderer's default: it is slower): each frame
  // first solves a small two-resource knapsack over the best splits of S (with two-level
  // options) and the cheapest collapses of C, a dynamic programme over the uploads per bisected
  // brick price (planFrame); then the greedy loop with reduction-per-upload keys, exchanges
  // whose collapses are chosen by error plus upload cost per freed brick, going on past refused
  // splits. See docs/ARCHITECTURE.md, "Cut update".
  Ours,
  // Lagrangian (the renderer's default, volume/cut_update.cpp "planPriced"): each frame first a
  // plan over O(M) candidates (the best splits of S, each descending chains of single-child
  // nodes, which cost no upload, and the cheapest collapses of C), for brick prices lambda at
  // the collapse breakpoints (the Lagrangian multiplier of N): splits taken by priced gain per
  // upload, bundled with the collapses that pay for their bricks; the plan of largest true
  // E(S) reduction is executed; then the improved-upload loop with set-asides. O(N + M log M).
  Lagrangian,
};
std::string_view priorityName(CutPriority p);
Expected<CutPriority> parsePriority(std::string_view name);  // naive | improved | improved-net | improved-upload | ours | lagrangian

struct CutBudgets {
  std::uint32_t max_bricks = 0;   // N
  std::uint32_t max_uploads = 0;  // M, this frame's allowance
};

struct CutUpdateOptions {
  CutPriority priority = CutPriority::Improved;
  // Stability (section 4 leaves it open): an exchange (collapses that make room for a split) is
  // taken only when the collapse priority is below (1 - hysteresis) * the split priority, and
  // with `exchange_check` when the collapses' true error increase is below (1 - hysteresis) * the
  // split's true error reduction, so every exchange lowers E(S) by a margin: with a static PI
  // the cut converges, and a jittering PI cannot flip an exchange back and forth.
  double hysteresis = 0.05;
  bool exchange_check = true;
  // Rules (2) and (3) end the frame as section 4 states them (false). With `skip_unaffordable`
  // a split that does not fit this frame's M (or whose exchange is refused) is set aside for the
  // frame and the loop goes on with the next node of S, at most 8M + 64 times per frame, so a
  // cheaper split can still use the uploads left (our variant, measured against the literal one).
  bool skip_unaffordable = false;
  // Safety cap on operations per frame (splits + collapses), as a multiple of N + M + 16. Only
  // the unstabilised settings (hysteresis 0, no exchange check) ever reach it.
  std::uint32_t operation_cap_factor = 4;
  // S's queue holds, after the per-frame refresh, only the splittable cut nodes whose key bound
  // reaches a threshold (the lowest key the previous frame took from the top, lowered by a
  // margin); the others stay out of it, and are pulled in (one O(N) pass) only when the frame
  // goes below the threshold, so the top is always the true top and the method is unchanged.
  // false: every splittable cut node is keyed into the queue every frame (as before; for tests
  // that compare the two).
  bool split_threshold = true;
  // Lagrangian: the plan also weighs collapsing the parent q of single-child chains (nodes with
  // one visible child, split, whose chain ends in S) together with those chains, which frees the
  // bricks below q. Without it (false, the old plan: a control) a split chain can never be
  // collapsed again (its nodes free no brick, so C ranks them last and the plan skips them), and
  // along a head path the bricks left behind pile up there (docs/BENCHMARKS.md, "The GPU cut's
  // path quality").
  bool chain_collapses = true;
  // Run checkInvariant() after every frame: on in debug builds and with VOLROAM_DEBUG_CHECKS.
#if !defined(NDEBUG) || (defined(VOLROAM_DEBUG_CHECKS) && VOLROAM_DEBUG_CHECKS)
  bool check_every_frame = true;
#else
  bool check_every_frame = false;
#endif
  // The refresh's floor test over the splittable nodes' slots (volume/floor_test.h): the fastest
  // path this CPU runs (AVX2, else SSE2) or a given one (tests compare them: the same bits).
  FloorTestPath floor_test = FloorTestPath::Fastest;
};

// Why the split loop of a frame ended (the three rules of section 4, plus the two ways a tree
// runs out of work).
enum class StopRule {
  ZeroError,        // (1) the top of S has zero priority (or nothing is splittable)
  UploadBudget,     // (2) the split would exceed this frame's M
  CollapseCost,     // (3) over N, and the next collapse costs at least what the split gains
  CollapseUploads,  // (3) over N, and the collapse would itself exceed M
  NoCollapsible,    // over N and no parent of C can make room
  OperationCap,     // the per-frame operation cap (an oscillation guard) was reached
};
std::string_view stopRuleName(StopRule r);

// What the renderer applies after a frame (FRAME.md): bricks to upload (<= the allowance),
// slots to free, and the full entered/left lists for the page table.
struct CutDelta {
  std::vector<std::uint32_t> entered;
  std::vector<std::uint32_t> left;
  std::vector<std::uint32_t> uploads;  // entered nodes not resident on the GPU
};

// Optional vetoes on single operations (volume/brick_cache.h uses them; empty: everything allowed).
// may_split(b) is asked before b is split: the GPU cut only splits into bricks the RAM cache
// holds. A refused node is set aside for the frame (counted in blocked_splits) and the loop goes
// on with the next node of S. may_collapse(p) is asked before p is planned for a collapse: the
// cache's extended cut never collapses a parent whose children the GPU cut uses. A hook may
// return true for an operation the frame then does not take (an exchange refused later).
struct CutHooks {
  std::function<bool(std::uint32_t)> may_split;
  std::function<bool(std::uint32_t)> may_collapse;
};

struct CutFrameStats {
  double input_error = 0.0;   // the previous cut scored with this frame's PI / TF, E(S)/n_total
  double output_error = 0.0;  // after this frame's update
  std::uint32_t splits = 0, collapses = 0;
  std::uint32_t forced_uploads = 0;  // uploads over M a TF change needed to cover new regions
  std::uint32_t refinements = 0;     // split keys made exact (each reads the node's children)
  std::uint32_t candidates = 0;      // splits of S the plan weighed (ours, lagrangian)
  std::uint32_t splittable = 0;      // splittable nodes of S at the frame's refresh
  std::uint32_t queued = 0;          // of those, keyed into S's queue at the refresh (threshold)
  std::uint32_t pulled = 0;          // nodes pulled into the queue later (the frame went below it)
  std::uint32_t retested = 0;        // upload-priced keys: splittable nodes whose floor test waited for lambda
  std::uint32_t blocked_splits = 0;  // splits CutHooks::may_split refused this frame
  // Of those, the splits whose uploads fitted what the frame had left of M when refused: splits
  // the frame could have taken. The rest it would have set aside or stopped at anyway.
  std::uint32_t blocked_affordable = 0;
  std::uint32_t chain_collapses = 0; // of the collapses, those of split chains and their parents
  StopRule stop = StopRule::ZeroError;
};

class CutUpdater {
 public:
  // The tree is referenced, not copied: the caller updates D and transparency on TF changes and
  // the updater keeps the tree's resident flags equal to what the GPU holds.
  CutUpdater(CutTree& tree, CutUpdateOptions options = {});

  void setHooks(CutHooks hooks) { hooks_ = std::move(hooks); }

  // Start from the root (or nothing when everything is transparent).
  void resetToRoot();
  // Start from a given cut (validated: an error when it is not a cut).
  Status setCut(std::span<const std::uint32_t> cut);

  // One frame with a new PI.
  CutDelta update(const Importance& imp, const CutBudgets& budgets);
  // One frame after the caller changed D and transparency (tree.setDistortionAndTransparency):
  // drop transparent nodes, re-cover newly visible regions, restore N and M, then split and
  // collapse with the upload budget left.
  CutDelta updateAfterTfChange(const Importance& imp, const CutBudgets& budgets);

  const std::vector<std::uint32_t>& cut() const { return cut_; }
  const CutFrameStats& lastStats() const { return stats_; }
  const CutTree& tree() const { return tree_; }
  std::size_t collapsibleCount() const { return coll_.size(); }
  bool inCut(std::uint32_t b) const { return st_[b].cut_pos != kNoNode; }
  bool collapsible(std::uint32_t b) const { return st_[b].c_pos != kNoNode; }

  // The cut invariant and the updater's own bookkeeping (heaps, C, DL) against the tree.
  // Uploads are the cut nodes not yet resident, so call it before the frame's delta is applied
  // (update() does, with check_every_frame) or pass allowance 0 afterwards.
  Status checkInvariant(const CutBudgets& budgets) const;
  // S's queue against the exact keys (debug; run with checkInvariant at the end of every frame
  // with check_every_frame): no key below the node's exact key, no node left out whose bound
  // reaches the floor.
  Status checkSplitKeys() const;

  // One Split or Collapse exactly as section 4 defines them (unit tests; BrickCache splits S+ nodes
  // between two updates: the next update counts the new nodes of DL against its upload budget).
  void split(std::uint32_t b);
  void collapse(std::uint32_t p);
  // Error-reduction priority of splitting b / error-increase priority of collapsing p.
  double splitPriority(std::uint32_t b) const;
  double collapsePriority(std::uint32_t p) const;
  std::uint32_t downloadListSize() const { return static_cast<std::uint32_t>(dl_.size()); }
  // Bytes of the per-node state (NodeState pages held, their table) and of the two queues'
  // handle arrays (cut positions and C slots: O(|S|)), by capacity: the memory benchmark's accounting.
  struct MemoryUse {
    std::size_t node_state = 0, queue_handles = 0;
    std::size_t node_state_pages = 0, node_state_page_bytes = sizeof(NodeState) * PagedArray<NodeState>::kPageSize;
  };
  MemoryUse memoryUse() const {
    return {st_.memoryBytes(), (split_.handleCapacity() + collapse_.handleCapacity()) * sizeof(std::uint32_t),
            st_.pagesHeld()};
  }
  // The (at most) k best splits of S by their queue keys after the last update (upper bounds where
  // not refined yet), best first, positive keys only, appended to `out`; the queue is only read
  // (a best-first walk of the heap array, O(k log k)). The next frame's plan and loop start there:
  // BrickCache reads their children before the GPU cut asks for them (its lookahead). `keys`: their
  // queue keys beside them (tests).
  void nextSplits(std::size_t k, std::vector<std::uint32_t>& out, std::vector<double>* keys = nullptr) const;

 public:
  // Per node, touched only by operations (O(M log M) per frame), never by the O(N) refresh.
  struct NodeState {
    std::uint32_t cut_pos = kNoNode;     // index in cut_ / cut_rec_, kNoNode when not in S
    std::uint32_t dl_pos = kNoNode;      // index in dl_
    std::uint32_t c_pos = kNoNode;       // index in coll_ / coll_rec_, kNoNode when not in C
    std::uint32_t children_in_cut = 0;
    std::uint8_t touched = 0, was_in_cut = 0, mark = 0;
    bool operator==(const NodeState&) const = default;
  };
  // Per cut position (dense, parallel to cut_): what the per-frame refresh and S's queue need,
  // copied from the tree when the node enters S.
  struct CutRec {
    CutTree::ErrorTerms terms;
    double err = 0.0;                    // E(b) this frame
    double dist = 0.0;                   // dist(PI, box(b)) this frame (for the children's bound)
    std::uint32_t id = kNoNode;
    std::uint32_t first_child = kNoNode; // b's children: first_child .. + child_count (topology)
    std::uint32_t child_count = 0;
    std::uint32_t parent_slot = kNoNode; // the parent's index in coll_ while the parent is in C
    std::uint32_t visible_children = 0;  // m(b)
    std::uint32_t child_uploads = 0;     // non-resident visible children (kept while in S)
    double child_distortion = 0.0;       // sum of D(c) over the visible children
    float child_diag = 0.0f;             // the smallest visible child's diagonal
    float child_reach = 0.0f;            // max distance from box(b) to a visible child's box
    // The upload-priced key's per-node constants (setKeyTerms; fixed while b is in S, child_uploads
    // aside, which finishFrame refreshes): m(b) - 1, the cost max(u(b) + (m(b) - 1) kappa, 0.25),
    // and (1 - 1e-6) child_diag * child_distortion, so the refresh's floor test of a splittable
    // node costs a few flops (the same values, bit for bit, as computing them each frame).
    double key_price = 0.0;
    double key_cost = 1.0;
    double child_coef = 0.0;
    std::uint8_t splittable = 0;
    std::uint8_t exact = 0;              // the queue key is exact (else an upper bound, refined lazily)
    std::uint8_t in_dl = 0;              // b is in DL (not resident on the GPU)
    float child_half = 0.0f;             // CutTree::childHalf(b): b's children's boxes from b's
  };
  static_assert(sizeof(CutRec) == 128);
  // Per collapsible parent (dense, parallel to coll_).
  struct CollRec {
    CutTree::ErrorTerms terms;
    double err = 0.0;        // E(p) this frame
    double child_sum = 0.0;  // sum of E(c) over p's children (all in S)
    std::uint32_t id = kNoNode;
    std::uint32_t visible_children = 0;
  };

 private:
  void beginFrame();
  CutDelta finishFrame(const CutBudgets& budgets);
  void refreshErrors();
  void rebuildHeaps();
  void splitAndCollapse(const CutBudgets& budgets);
  void restoreBudgets(const CutBudgets& budgets);
  void recoverVisible();
  bool exchange(std::uint32_t b, std::uint32_t uploads_after_split, const CutBudgets& budgets);
  void planFrame(const CutBudgets& budgets);
  bool exchangeOurs(std::uint32_t b, std::uint32_t uploads_after_split, const CutBudgets& budgets);
  bool planPriced(const CutBudgets& budgets);  // true when it changed the cut
  std::uint32_t splitChain(std::uint32_t b);
  std::uint32_t chainChild(std::uint32_t c) const;
  std::uint32_t chainBottom(std::uint32_t x) const;
  bool chainCollapseTerms(std::uint32_t q, std::span<const std::uint32_t> excluded, double& cost,
                          std::uint32_t& uploads, std::uint32_t& freed) const;
  std::uint32_t collapseChains(std::uint32_t q);
  std::uint32_t splitTop();
  void pullBelowThreshold();
  bool setAside(std::uint32_t b, std::uint32_t& skips, std::uint32_t limit);
  bool mayCollapse(std::uint32_t p) const { return !hooks_.may_collapse || hooks_.may_collapse(p); }

  void addToCut(std::uint32_t b);
  void removeFromCut(std::uint32_t b);
  void addToC(std::uint32_t p);
  void removeFromC(std::uint32_t p);
  void updateCollapsible(std::uint32_t p);
  void touch(std::uint32_t b);
  double nodeError(std::uint32_t b) const;          // E(b): cached for S and C, else from the tree
  double childErrorSum(std::uint32_t b) const;      // children not in S: fresh E(c)
  double cutChildErrorSum(std::uint32_t p) const;   // children in S: cached E(c)
  double splitBound(const CutRec& r) const;
  double exactSplitKey(const CutRec& r) const;
  glm::vec3 childMid(const CutRec& r) const;
  double childError(const CutRec& r, glm::vec3 mid, std::uint32_t c) const;
  // Children's errors from their parent's cut record and their NodeData alone (octree boxes, I(b)
  // with exponent 1 and no frusta): see childAxes.
  struct ChildAxes {
    double sq[3][2];  // per axis: squared distance term of the lower / upper half
  };
  bool simpleOctree() const {
    return tree_.octreeBoxes() && tree_.hasBoxes() && imp_.frusta.empty() && imp_.exponent == 1.0;
  }
  ChildAxes childAxes(const CutRec& r) const;
  static double childError(const ChildAxes& axes, const CutTree::NodeData& n) {
    const unsigned o = n.octant();
    const double dist = std::sqrt(axes.sq[0][o & 1u] + axes.sq[1][(o >> 1) & 1u] + axes.sq[2][(o >> 2) & 1u]);
    const double diag = static_cast<double>(n.diag);
    return diag / (diag + dist) * n.distortion;
  }
  double splitKey(double gain, std::uint32_t visible_children, std::uint32_t child_uploads) const;
  double childErrorLowerBound(const CutRec& r) const;
  void refreshRecord(CutRec& r) const;
  void copyChildTerms(CutRec& r) const;
  void setKeyTerms(CutRec& r) const;
  double collapseKey(const CollRec& r) const;
  double uploadPriced(std::uint32_t b, double gain) const;
  std::uint32_t countChildUploads(std::uint32_t b) const;
  double perBrick(double value, std::uint32_t m, bool for_split) const;
  int uploadChange(std::uint32_t p) const;  // DL change if p were collapsed
  std::uint32_t splitUploads(std::uint32_t b) const;  // DL size after splitting b
  void countBlocked(std::uint32_t b);  // may_split refused b: blocked_splits, blocked_affordable
  bool uploadKeys() const {
    return opt_.priority == CutPriority::ImprovedUpload || opt_.priority == CutPriority::Ours ||
           opt_.priority == CutPriority::Lagrangian;
  }
  bool inSplitQueue(std::uint32_t b) const { return inCut(b) && split_.contains(st_[b].cut_pos); }
  std::uint32_t topCollapsible() const { return coll_[collapse_.top()]; }

  CutTree& tree_;
  CutUpdateOptions opt_;
  CutHooks hooks_;
  Importance imp_;
  std::vector<std::uint32_t> cut_;
  std::vector<CutRec> cut_rec_;
  std::vector<std::uint32_t> coll_;  // C, dense
  std::vector<CollRec> coll_rec_;
  // Per node, in pages held only where a node is in S, C or DL or marked (PagedArray: O(pages near
  // the cut), swept each frame).
  PagedArray<NodeState> st_;
  IndexedHeap<true> split_;       // splittable nodes of S by split priority; handle = cut position
  IndexedHeap<false> collapse_;   // C by collapse priority; handle = index in coll_
  std::vector<std::uint32_t> dl_;
  std::vector<std::uint32_t> touched_list_;
  std::vector<IndexedHeap<true>::Entry> aside_;  // splits set aside this frame (id = node id)
  // The terms of a split key's bound, from the node's cut record: (err - (1 - 1e-6) * child_diag /
  // denom * child_distortion) is the gain's bound (without boxes or with frusta child_diag holds
  // childErrorLowerBound and denom = D_c = 1); child = (1 - 1e-6) child_diag child_distortion,
  // price = m(b) - 1 and cost = the upload-priced key's divisor (CutRec::key_price, key_cost).
  struct SplitKeyTerms {
    double err, denom, child_diag, child_distortion, child, price, cost;
  };
  SplitKeyTerms splitKeyTerms(const CutRec& r, bool simple) const;
  static bool pricedBelowFloor(const SplitKeyTerms& t, double lambda, double floor_key);
  // The refresh's splittable cut positions, in cut order, whose upload-priced keys need this
  // frame's lambda (known only after C's refresh): keyed in a second, short pass (the first
  // n entries, n counted by the refresh; sized to the cut, never shrunk).
  std::vector<std::uint32_t> split_pos_;
  std::vector<IndexedHeap<true>::Entry> split_items_;
  std::vector<std::uint8_t> split_cold_;  // per cut position: splittable, left out of S's queue
  // The floor test's terms of the splittable cut nodes only, structure-of-arrays by slot (one slot
  // per splittable cut node, in no particular order; kept as nodes enter and leave the cut and as
  // their key terms change): the refresh stores err and dist, then tests every slot in one
  // branch-free loop (AVX2 or SSE2, four or two nodes a step). price, cost, coef are
  // CutRec::key_price, key_cost, child_coef; cdiag, creach CutRec::child_diag, child_reach as
  // doubles; pos the cut position.
  struct SplitTermArrays {
    std::vector<std::uint32_t> pos;
    std::vector<double> err, dist, price, cost, coef, cdiag, creach;
    std::uint32_t size() const { return static_cast<std::uint32_t>(pos.size()); }
  };
  SplitTermArrays split_terms_;
  std::vector<std::uint32_t> split_slot_;  // per cut position: its slot in split_terms_, or kNoNode
  std::vector<std::uint64_t> split_keep_;  // the refresh: bits by slot, kept by the floor test
  std::vector<std::uint64_t> split_hot_;   // the same bits by cut position
  std::uint32_t floorTestSlots(double lambda);
  void refreshSlotsPass();
  void addSplitSlot(std::uint32_t pos);
  void removeSplitSlot(std::uint32_t pos);
  void syncSplitSlot(std::uint32_t pos);
  void rebuildSplitSlots();
  Status checkSplitSlots() const;
  std::vector<std::uint8_t> coll_mark_;   // per C slot: parent of a plan candidate (planPriced)
  // Splittable cut nodes outside S's queue have a key bound below split_floor_ (-inf: none).
  double split_floor_ = -std::numeric_limits<double>::infinity();
  double frame_depth_ = std::numeric_limits<double>::infinity();  // lowest key splitTop returned
  double frame_top_ = -std::numeric_limits<double>::infinity();   // highest key splitTop returned
  CutFrameStats stats_;
  std::uint32_t allowance_ = 0;     // this frame's effective upload allowance (M or forced)
  std::uint32_t frame_bricks_ = 0;  // this frame's N
  std::uint32_t vetoed_floor_ = 0;  // cut size left over N when may_collapse vetoed every collapse
  double lambda_ = 0.0;             // ImprovedUpload / Ours: price of one brick this frame
  double kappa_ = 1.0 / 7.0;        // ImprovedUpload / Ours: uploads per extra brick of a split
  FloorTestPath floor_path_;        // opt_.floor_test resolved for this CPU
};

}  // namespace volroam
