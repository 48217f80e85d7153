// Split-and-collapse: the operations, each stopping rule, the TF-change repair, stability
// (static and jittering PI) and the edge budgets, with the cut invariant checked every frame.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <random>
#include <set>
#include <string>
#include <utility>

#include <glm/geometric.hpp>

#include "tests/cut_test_trees.h"
#include "volume/cut_update.h"
#include "volume/error_metric.h"
#include "volume/optimal_cut.h"

namespace volroam {
namespace {

constexpr CutPriority kAll[] = {CutPriority::Naive, CutPriority::Improved, CutPriority::ImprovedNet,
                                CutPriority::ImprovedUpload, CutPriority::Ours, CutPriority::Lagrangian};
constexpr int kPriorities = 6;

CutUpdateOptions checked(CutPriority p = CutPriority::Improved, bool skip = false) {
  CutUpdateOptions o;
  o.priority = p;
  o.skip_unaffordable = skip;
  o.check_every_frame = true;
  return o;
}

// Root 0; A = 1, B = 2; A's children 3..10, B's children 11..18 (leaves, error 0).
CutTree twoGroups(double e_a, double e_b, bool a_resident = true) {
  std::vector<std::uint32_t> parent{kNoNode, 0, 0};
  for (int i = 0; i < 8; ++i) parent.push_back(1);
  for (int i = 0; i < 8; ++i) parent.push_back(2);
  std::vector<double> err(parent.size(), 0.0);
  err[0] = 10.0 * (e_a + e_b);
  err[1] = e_a;
  err[2] = e_b;
  std::vector<std::uint8_t> resident(parent.size(), 0);
  resident[0] = 1;
  resident[1] = a_resident ? 1 : 0;
  resident[2] = 1;
  for (int i = 3; i <= 10; ++i) resident[i] = 1;
  return CutTree::fromParents(parent, err, std::vector<std::uint64_t>(parent.size(), 1), resident);
}

const std::vector<std::uint32_t> kASplit{2, 3, 4, 5, 6, 7, 8, 9, 10};

std::vector<std::uint32_t> sorted(std::vector<std::uint32_t> v) {
  std::sort(v.begin(), v.end());
  return v;
}

// checkCut's cover test (every visible leaf under exactly one cut node, from the nodes above the
// cut, no per-node leaf counts): root 0; 1 and 2; 1's children 3 and 4, 2's children 5 and 6.
TEST(CutUpdate, CheckCutFindsGapsOverlapsAndEmptyCuts) {
  const std::vector<std::uint32_t> parent{kNoNode, 0, 0, 1, 1, 2, 2};
  CutTree tree = CutTree::fromParents(parent, std::vector<double>(7, 1.0), std::vector<std::uint64_t>(7, 1),
                                      std::vector<std::uint8_t>(7, 1));
  using Cut = std::vector<std::uint32_t>;
  auto check = [&](const Cut& cut) { return checkCut(tree, cut, 10, 10); };
  for (const Cut& ok : {Cut{0}, Cut{1, 2}, Cut{3, 4, 2}, Cut{3, 4, 5, 6}, Cut{2, 1}})
    EXPECT_TRUE(check(ok).ok()) << check(ok).error().message;
  const Status gap = check({3, 2});
  ASSERT_FALSE(gap.ok());
  EXPECT_NE(gap.error().message.find("visible node 4 uncovered"), std::string::npos) << gap.error().message;
  const Status deep_gap = check({3, 4});
  ASSERT_FALSE(deep_gap.ok());
  EXPECT_NE(deep_gap.error().message.find("visible node 2 uncovered"), std::string::npos) << deep_gap.error().message;
  const Status overlap = check({1, 3, 2});
  ASSERT_FALSE(overlap.ok());
  EXPECT_NE(overlap.error().message.find("overlap"), std::string::npos) << overlap.error().message;
  const Status empty = check({});
  ASSERT_FALSE(empty.ok());
  EXPECT_NE(empty.error().message.find("empty"), std::string::npos) << empty.error().message;
  EXPECT_EQ(tree.visibleLeaves(0), 4u);
  // 4 transparent: {3, 2} covers everything visible; 3 alone under 1 is the same cover as 1.
  tree.setDistortionAndTransparency(std::vector<double>(7, 1.0), {0, 0, 0, 0, 1, 0, 0});
  EXPECT_TRUE(check({3, 2}).ok()) << check({3, 2}).error().message;
  EXPECT_FALSE(check({4, 3, 2}).ok());  // a transparent node in the cut
  EXPECT_EQ(tree.visibleLeaves(0), 3u);
  EXPECT_EQ(tree.visibleLeaves(1), 1u);
  // Everything transparent: only the empty cut is a cut.
  tree.setDistortionAndTransparency(std::vector<double>(7, 1.0), std::vector<std::uint8_t>(7, 1));
  EXPECT_TRUE(check({}).ok()) << check({}).error().message;
  EXPECT_FALSE(check({0}).ok());
  EXPECT_EQ(tree.visibleLeaves(0), 0u);
}

TEST(CutUpdate, SplitAndCollapseKeepSCAndDlConsistent) {
  CutTree tree = twoGroups(4.0, 3.0, false);
  CutUpdater up(tree, checked());
  const CutBudgets big{100, 100};
  EXPECT_EQ(up.cut(), std::vector<std::uint32_t>{0});
  up.split(0);
  EXPECT_EQ(sorted(up.cut()), (std::vector<std::uint32_t>{1, 2}));
  EXPECT_TRUE(up.collapsible(0));
  EXPECT_EQ(up.downloadListSize(), 1u);  // A is not resident
  ASSERT_TRUE(up.checkInvariant(big).ok());
  up.split(1);
  EXPECT_FALSE(up.collapsible(0));  // A left S: the root no longer has all children in S
  EXPECT_TRUE(up.collapsible(1));
  EXPECT_EQ(up.downloadListSize(), 0u);  // A left DL; its children are resident
  ASSERT_TRUE(up.checkInvariant(big).ok());
  up.collapse(1);
  EXPECT_FALSE(up.collapsible(1));
  EXPECT_TRUE(up.collapsible(0));  // parent(A) has all children in S again
  EXPECT_EQ(up.downloadListSize(), 1u);
  up.collapse(0);
  EXPECT_EQ(up.cut(), std::vector<std::uint32_t>{0});
  EXPECT_EQ(up.collapsibleCount(), 0u);
  ASSERT_TRUE(up.checkInvariant(big).ok());
}

TEST(CutUpdate, ImprovedUploadPricesBricksByTheCheapestCollapse) {
  CutTree tree = twoGroups(4.0, 3.0);
  CutUpdater up(tree, checked(CutPriority::ImprovedUpload));
  ASSERT_TRUE(up.setCut(kASplit).ok());
  // C = {A}: increase per freed brick 4 / 7. Cut not full for N = 100: lambda = 0.
  EXPECT_DOUBLE_EQ(up.collapsePriority(1), 4.0 / 7);
  up.update({}, {100, 0});  // M = 0: nothing moves, but the frame sets lambda
  EXPECT_DOUBLE_EQ(up.splitPriority(2), 3.0 / (8 + 7.0 / 7));
  // Full cut (N = 9): each of B's 7 extra bricks is priced at lambda = 4 / 7.
  up.update({}, {9, 0});
  EXPECT_DOUBLE_EQ(up.splitPriority(2), (3.0 - 4.0) / (8 + 7.0 / 7));
}

TEST(CutUpdate, PrioritiesFollowTheDefinitions) {
  CutTree tree = twoGroups(4.0, 3.0);
  for (CutPriority p : {CutPriority::Naive, CutPriority::Improved, CutPriority::ImprovedNet}) {
    CutUpdater up(tree, checked(p));
    ASSERT_TRUE(up.setCut(kASplit).ok());
    const double gain_b = 3.0;  // B's children have zero error
    const double expect_split = p == CutPriority::Naive ? 3.0
                                : p == CutPriority::Improved ? gain_b / 8 : gain_b / 7;
    EXPECT_DOUBLE_EQ(up.splitPriority(2), expect_split) << priorityName(p);
    const double expect_collapse = p == CutPriority::Naive ? 4.0
                                   : p == CutPriority::Improved ? 4.0 / 8 : 4.0 / 7;
    EXPECT_DOUBLE_EQ(up.collapsePriority(1), expect_collapse) << priorityName(p);
  }
}

TEST(CutUpdate, StopRuleZeroError) {
  std::vector<std::uint32_t> parent{kNoNode, 0, 0};
  CutTree tree = CutTree::fromParents(parent, {0.0, 0.0, 0.0}, {2, 1, 1}, {1, 0, 0});
  for (CutPriority p : kAll) {
    CutUpdater up(tree, checked(p));
    up.update({}, {10, 10});
    EXPECT_EQ(up.lastStats().stop, StopRule::ZeroError);
    EXPECT_EQ(up.lastStats().splits, 0u);
  }
}

// A split may_split refuses counts as a miss (blocked_splits); it counts as affordable only when
// its uploads fit what the frame had left of M. B (8 bricks to upload) is the only split refused:
// with M = 8 the frame could have taken it, with M = 4 it could not.
TEST(CutUpdate, RefusedSplitsCountAsAffordableOnlyWhenTheirUploadsFit) {
  for (CutPriority p : kAll) {
    for (std::uint32_t m : {8u, 4u}) {
      CutTree tree = twoGroups(4.0, 3.0);
      CutUpdater up(tree, checked(p));
      up.setHooks({.may_split = [](std::uint32_t b) { return b != 2; }, .may_collapse = {}});
      up.update({}, {20, m});
      const CutFrameStats& st = up.lastStats();
      EXPECT_GE(st.blocked_splits, 1u) << priorityName(p) << " M = " << m;
      EXPECT_EQ(st.blocked_affordable, m == 8 ? st.blocked_splits : 0u) << priorityName(p) << " M = " << m;
      EXPECT_TRUE(up.inCut(2)) << priorityName(p);
    }
  }
}

TEST(CutUpdate, StopRuleUploadBudget) {
  CutTree tree = twoGroups(4.0, 3.0);
  tree.setResident(1, false);
  tree.setResident(2, false);
  for (CutPriority p : kAll) {
    CutTree copy = tree;
    CutUpdater up(copy, checked(p));
    const CutDelta d = up.update({}, {10, 1});  // splitting the root needs 2 uploads
    EXPECT_EQ(up.lastStats().stop, StopRule::UploadBudget);
    EXPECT_TRUE(d.entered.empty() && d.uploads.empty());
    EXPECT_EQ(up.cut(), std::vector<std::uint32_t>{0});
  }
}

TEST(CutUpdate, StopRuleCollapseCostAndTheExchange) {
  for (CutPriority p : kAll) {
    {  // A costs more to collapse than splitting B gains: stop, nothing changes.
      CutTree tree = twoGroups(4.0, 3.0);
      CutUpdater up(tree, checked(p));
      ASSERT_TRUE(up.setCut(kASplit).ok());
      const CutDelta d = up.update({}, {9, 8});
      // improved-upload prices B's 7 extra bricks at A's 4/7 per brick: B's key is negative, so
      // rule (1) ends the frame before rule (3) is asked (ours has no brick price in its keys;
      // lagrangian's plan weighs B past its key, with A's collapse, and names rule (3)).
      EXPECT_EQ(up.lastStats().stop,
                p == CutPriority::ImprovedUpload ? StopRule::ZeroError : StopRule::CollapseCost)
          << priorityName(p);
      EXPECT_TRUE(d.entered.empty());
    }
    {  // Cheap A, valuable B: collapse A, split B (8 uploads, M = 8).
      CutTree tree = twoGroups(1.0, 3.0);
      CutUpdater up(tree, checked(p));
      ASSERT_TRUE(up.setCut(kASplit).ok());
      const CutDelta d = up.update({}, {9, 8});
      EXPECT_EQ(up.lastStats().collapses, 1u);
      EXPECT_EQ(up.lastStats().splits, 1u);
      EXPECT_EQ(d.uploads.size(), 8u);
      EXPECT_EQ(sorted(up.cut()), (std::vector<std::uint32_t>{1, 11, 12, 13, 14, 15, 16, 17, 18}));
      EXPECT_NEAR(up.lastStats().output_error, 1.0 / 16, 1e-15);
    }
  }
}

TEST(CutUpdate, StopRuleCollapseWouldExceedUploads) {
  for (CutPriority p : kAll) {
    CutTree tree = twoGroups(1.0, 3.0, /*a_resident=*/false);
    CutUpdater up(tree, checked(p));
    ASSERT_TRUE(up.setCut(kASplit).ok());
    up.update({}, {9, 8});  // B's 8 children fill M; collapsing into A would be a 9th upload
    EXPECT_EQ(up.lastStats().stop, StopRule::CollapseUploads) << priorityName(p);
    EXPECT_EQ(sorted(up.cut()), sorted(kASplit));
  }
}

// Root 0; A = 1 (8 leaf children 4..11), B = 2 and C = 3 (4 leaf children each, 12..15, 16..19).
// The cut {A's children, B, C} is full at N = 10. Collapsing A costs 1.0 and frees 7 bricks;
// splitting B or C gains 0.7 each and needs 3. Neither split pays for the collapse alone, both
// together do (1.4 > 1.0): only a method that plans the frame as a whole finds it.
TEST(CutUpdate, OursAndLagrangianPairOneCollapseWithTwoSplits) {
  std::vector<std::uint32_t> parent{kNoNode, 0, 0, 0};
  for (int i = 0; i < 8; ++i) parent.push_back(1);
  for (int i = 0; i < 4; ++i) parent.push_back(2);
  for (int i = 0; i < 4; ++i) parent.push_back(3);
  std::vector<double> err(parent.size(), 0.0);
  err[0] = 30.0;
  err[1] = 1.0;
  err[2] = 0.7;
  err[3] = 0.7;
  std::vector<std::uint8_t> resident(parent.size(), 0);
  resident[2] = resident[3] = 1;
  for (int i = 4; i < 12; ++i) resident[i] = 1;
  const CutTree base = CutTree::fromParents(parent, err, std::vector<std::uint64_t>(parent.size(), 1), resident);
  std::vector<std::uint32_t> start{2, 3};
  for (std::uint32_t i = 4; i < 12; ++i) start.push_back(i);
  const CutBudgets budgets{10, 9};
  const auto opt = optimalCut(base, {}, budgets);
  ASSERT_TRUE(opt.ok());
  EXPECT_NEAR(opt->error, 1.0 / 16, 1e-15);
  for (int variant = 0; variant < 2 * kPriorities; ++variant) {
    const CutPriority p = kAll[variant % kPriorities];
    CutTree tree = base;
    CutUpdater up(tree, checked(p, variant >= kPriorities));
    ASSERT_TRUE(up.setCut(start).ok());
    const CutDelta d = up.update({}, budgets);
    EXPECT_LE(d.uploads.size(), budgets.max_uploads);
    if (p == CutPriority::Ours || p == CutPriority::Lagrangian) {
      EXPECT_EQ(up.lastStats().collapses, 1u);
      EXPECT_EQ(up.lastStats().splits, 2u);
      EXPECT_NEAR(up.lastStats().output_error, opt->error, 1e-15);
      EXPECT_EQ(sorted(up.cut()), (std::vector<std::uint32_t>{1, 12, 13, 14, 15, 16, 17, 18, 19}));
    } else {
      // One split at a time: each exchange alone raises E(S), so the literal rules refuse it.
      EXPECT_EQ(up.lastStats().splits, 0u) << priorityName(p);
      EXPECT_EQ(sorted(up.cut()), sorted(start)) << priorityName(p);
    }
  }
}

// Root 0; A = 1 (children 3, 4), B = 2 (children 5, 6); 3 and 4 each have one child (7, 8).
// With the cut {A, B} resident, N = 3 and M = 2 only one split fits. Splitting A gains 2 at once
// but 10 with its children's single-child steps, which cost no further upload or brick;
// splitting B gains 3. Lagrangian counts the chains when it ranks A and takes them.
TEST(CutUpdate, LagrangianCountsFreeSingleChildChains) {
  const std::vector<std::uint32_t> parent{kNoNode, 0, 0, 1, 1, 2, 2, 3, 4};
  const std::vector<double> err{100.0, 10.0, 3.0, 4.0, 4.0, 0.0, 0.0, 0.0, 0.0};
  std::vector<std::uint8_t> resident(parent.size(), 0);
  resident[1] = resident[2] = 1;
  const CutTree base = CutTree::fromParents(parent, err, std::vector<std::uint64_t>(parent.size(), 1), resident);
  const CutBudgets budgets{3, 2};
  const auto opt = optimalCut(base, {}, budgets);
  ASSERT_TRUE(opt.ok());
  EXPECT_EQ(sorted(opt->cut), (std::vector<std::uint32_t>{2, 7, 8}));
  for (CutPriority p : kAll) {
    CutTree tree = base;
    CutUpdater up(tree, checked(p));
    ASSERT_TRUE(up.setCut(std::vector<std::uint32_t>{1, 2}).ok());
    const CutDelta d = up.update({}, budgets);
    EXPECT_LE(d.uploads.size(), 2u);
    EXPECT_GE(up.lastStats().output_error, opt->error - 1e-15) << priorityName(p);
    if (p == CutPriority::Lagrangian) {
      EXPECT_EQ(sorted(up.cut()), sorted(opt->cut));
      EXPECT_EQ(up.lastStats().splits, 3u);  // A, then 3 and 4 down their chains
    }
  }
}

// Two collapses are needed: A and B (4 children each, error increase 1 each) free 3 bricks
// each; C (8 children) needs 7 more bricks (one is free) and 8 uploads and gains 5. One
// collapse frees too little, the pair costs 2 < 5. Lagrangian's plan takes k = 2 collapses; the one-split
// exchange of the other methods collapses the cheapest parents one at a time and reaches the
// same here, so this checks the plan against the optimum, not against them.
TEST(CutUpdate, LagrangianPlanTakesSeveralCollapsesForOneSplit) {
  std::vector<std::uint32_t> parent{kNoNode, 0, 0, 0};
  for (int i = 0; i < 4; ++i) parent.push_back(1);
  for (int i = 0; i < 4; ++i) parent.push_back(2);
  for (int i = 0; i < 8; ++i) parent.push_back(3);
  std::vector<double> err(parent.size(), 0.0);
  err[0] = 100.0, err[1] = 1.0, err[2] = 1.0, err[3] = 5.0;
  std::vector<std::uint8_t> resident(parent.size(), 1);
  resident[0] = resident[1] = resident[2] = 0;
  for (int i = 12; i < 20; ++i) resident[i] = 0;
  const CutTree base = CutTree::fromParents(parent, err, std::vector<std::uint64_t>(parent.size(), 1), resident);
  std::vector<std::uint32_t> start{3};
  for (std::uint32_t i = 4; i < 12; ++i) start.push_back(i);
  const CutBudgets budgets{10, 10};  // one brick free: 1 + 3 + 3 = C's 7
  const auto opt = optimalCut(base, {}, budgets);
  ASSERT_TRUE(opt.ok());
  CutTree tree = base;
  CutUpdater up(tree, checked(CutPriority::Lagrangian));
  ASSERT_TRUE(up.setCut(start).ok());
  up.update({}, budgets);
  EXPECT_EQ(up.lastStats().collapses, 2u);
  EXPECT_NEAR(up.lastStats().output_error, opt->error, 1e-15);
  EXPECT_EQ(sorted(up.cut()), sorted(opt->cut));
}

TEST(CutUpdate, SkipUnaffordableTriesTheNextSplit) {
  // Root with A (2 resident children, gain 1) and B (8 non-resident children, gain 3): with
  // M = 2 the literal rule (2) stops at B; skipping B lets the cheaper split of A use the budget.
  std::vector<std::uint32_t> parent{kNoNode, 0, 0, 1, 1};
  for (int i = 0; i < 8; ++i) parent.push_back(2);
  std::vector<double> err(parent.size(), 0.0);
  err[0] = 10.0, err[1] = 1.0, err[2] = 3.0;
  std::vector<std::uint8_t> resident(parent.size(), 0);
  resident[1] = resident[2] = 1;
  const CutTree base = CutTree::fromParents(parent, err, std::vector<std::uint64_t>(parent.size(), 1), resident);
  for (bool skip : {false, true}) {
    CutTree tree = base;
    CutUpdateOptions o = checked(CutPriority::Naive);
    o.skip_unaffordable = skip;
    CutUpdater up(tree, o);
    ASSERT_TRUE(up.setCut(std::vector<std::uint32_t>{1, 2}).ok());
    const CutDelta d = up.update({}, {20, 2});
    if (!skip) {
      EXPECT_EQ(up.lastStats().stop, StopRule::UploadBudget);
      EXPECT_TRUE(d.entered.empty());
    } else {
      EXPECT_EQ(sorted(up.cut()), (std::vector<std::uint32_t>{2, 3, 4}));
      EXPECT_EQ(d.uploads.size(), 2u);
      ASSERT_TRUE(up.checkInvariant({20, 2}).ok());
    }
  }
}

TEST(CutUpdate, OverBudgetWithNothingToCollapse) {
  CutTree tree = twoGroups(4.0, 3.0);
  CutUpdater up(tree, checked());
  up.update({}, {1, 10});  // N = 1: the root's split needs 2 bricks and C is empty
  EXPECT_EQ(up.lastStats().stop, StopRule::NoCollapsible);
  EXPECT_EQ(up.cut(), std::vector<std::uint32_t>{0});
}

TEST(CutUpdate, StartCutOverBudgetIsCollapsedBack) {
  CutTree tree = twoGroups(1.0, 3.0);
  CutUpdater up(tree, checked());
  ASSERT_TRUE(up.setCut(kASplit).ok());
  up.update({}, {4, 8});  // 9 bricks > N = 4: collapse A first
  EXPECT_LE(up.cut().size(), 4u);
  EXPECT_TRUE(checkCut(tree, up.cut(), 4, 0).ok());
}

// ---- on octrees with synthetic D ----------------------------------------------------------

struct Scene {
  OctreeLayout layout;
  CutTree tree;
};

Scene makeScene(std::uint32_t size, std::uint32_t brick, std::uint64_t seed, bool transparency = false) {
  auto layout = OctreeLayout::create(glm::u32vec3(size), brick);
  VR_CHECK(layout.ok(), "layout");
  SyntheticField f = syntheticField(*layout, seed, transparency);
  CutTree tree = CutTree::fromLayout(*layout, std::move(f.distortion), std::move(f.transparent));
  return {std::move(layout).value(), std::move(tree)};
}

std::size_t churn(const CutDelta& d) { return d.entered.size() + d.left.size(); }

// Frames with a fixed PI until nothing changes; returns the frame count (or cap + 1).
int framesToConverge(CutUpdater& up, const Importance& imp, const CutBudgets& budgets, int cap) {
  for (int frame = 1; frame <= cap; ++frame)
    if (churn(up.update(imp, budgets)) == 0) return frame;
  return cap + 1;
}

TEST(CutUpdate, StaticPiConvergesAndStopsChanging) {
  Scene s = makeScene(128, 16, 1);  // 10^3 leaves
  const Importance imp{{40.0, 70.0, 60.0}, 1.0};
  const CutBudgets budgets{256, 16};
  for (int variant = 0; variant < 2 * kPriorities; ++variant) {
    const CutPriority p = kAll[variant % kPriorities];
    CutTree tree = s.tree;
    CutUpdater up(tree, checked(p, variant >= kPriorities));
    const int frames = framesToConverge(up, imp, budgets, 400);
    EXPECT_LE(frames, 400) << priorityName(p);
    for (int i = 0; i < 30; ++i) EXPECT_EQ(churn(up.update(imp, budgets)), 0u) << priorityName(p);
    EXPECT_LE(up.cut().size(), budgets.max_bricks);
    // Converged to something close to the optimum for the same budgets (all resident now).
    const auto opt = optimalCut(tree, imp, budgets);
    ASSERT_TRUE(opt.ok());
    EXPECT_GE(up.lastStats().output_error, opt->error - 1e-12);
  }
}

TEST(CutUpdate, JitteringPiHasBoundedChurn) {
  Scene s = makeScene(128, 16, 2);
  const glm::dvec3 pi{64.0, 50.0, 70.0};
  const CutBudgets budgets{256, 16};
  for (int variant = 0; variant < 2 * kPriorities; ++variant) {
    const CutPriority p = kAll[variant % kPriorities];
    CutTree tree = s.tree;
    CutUpdater up(tree, checked(p, variant >= kPriorities));
    ASSERT_LE(framesToConverge(up, {pi, 1.0}, budgets, 400), 400);
    std::mt19937_64 rng(9);
    std::uniform_real_distribution<double> jitter(-2.0, 2.0);
    std::size_t total = 0;
    const int frames = 200;
    for (int f = 0; f < frames; ++f)
      total += churn(up.update({pi + glm::dvec3(jitter(rng), jitter(rng), jitter(rng)), 1.0}, budgets));
    // Hysteresis: on average well under one exchange (<= 16 nodes moved) every other frame.
    EXPECT_LT(static_cast<double>(total) / frames, 8.0) << priorityName(p);
  }
}

// Lagrangian's chain collapses. Q = 1 holds a split chain X = 3 -> Y = 6 (X has one visible
// child) beside 4 and 5; splitting R = 2 (gain 5, 8 uploads, 7 more bricks) needs one brick more
// than is free. Only collapsing Q with its chain frees bricks (X frees none, and Q is not in C
// while X is split): cost 1 < 5. Without chain collapses the plan finds nothing.
TEST(CutUpdate, LagrangianCollapsesSplitChains) {
  std::vector<std::uint32_t> parent{kNoNode, 0, 0, 1, 1, 1, 3};
  for (int i = 0; i < 8; ++i) parent.push_back(2);
  std::vector<double> err(parent.size(), 0.0);
  err[0] = 100.0, err[1] = 1.0, err[2] = 5.0;
  std::vector<std::uint8_t> resident(parent.size(), 1);
  resident[0] = resident[3] = 0;
  for (std::size_t i = 7; i < parent.size(); ++i) resident[i] = 0;
  const CutTree base = CutTree::fromParents(parent, err, std::vector<std::uint64_t>(parent.size(), 1), resident);
  const std::vector<std::uint32_t> start{6, 4, 5, 2};
  const CutBudgets budgets{10, 8};
  const auto opt = optimalCut(base, {}, budgets);
  ASSERT_TRUE(opt.ok());
  for (bool chains : {true, false}) {
    CutTree tree = base;
    CutUpdateOptions o = checked(CutPriority::Lagrangian);
    o.chain_collapses = chains;
    CutUpdater up(tree, o);
    ASSERT_TRUE(up.setCut(start).ok());
    ASSERT_TRUE(up.collapsible(3));
    ASSERT_FALSE(up.collapsible(1));
    const CutDelta d = up.update({}, budgets);
    if (chains) {
      EXPECT_EQ(up.lastStats().chain_collapses, 2u);  // X, then Q
      EXPECT_NEAR(up.lastStats().output_error, opt->error, 1e-15);
      EXPECT_EQ(sorted(up.cut()), sorted(opt->cut));
      EXPECT_EQ(d.uploads.size(), 8u);
    } else {
      EXPECT_EQ(churn(d), 0u);
      EXPECT_GT(up.lastStats().output_error, opt->error + 0.1);
    }
  }
}

// Cut nodes whose parent is in C with one visible child: the bottoms of split chains.
std::size_t chainBottoms(const CutUpdater& up) {
  std::size_t n = 0;
  for (std::uint32_t b : up.cut()) {
    const std::uint32_t p = up.tree().parent(b);
    n += p != kNoNode && up.collapsible(p) && up.tree().visibleChildren(p) == 1;
  }
  return n;
}

// Along a path the PI leaves regions behind. Lagrangian's free chain descents leave split chains
// there; without chain collapses their bricks stay (C ranks a chain node last: it frees no brick)
// and the path's mean E(S) is higher (here 4-5%, with N binding: at N = 192 the two are equal).
// Invariant checked every frame.
// A sparse scene like the angiography phantom's: every node transparent but those whose box
// comes within `radius` voxels of a few thin straight vessels, so many nodes have a single
// visible child; D(b) = the sum over its children plus the visible leaves below b times b's
// levels above the finest (0 at the finest level, block-monotone).
Scene vesselScene(std::uint32_t size, std::uint32_t brick, double radius) {
  auto layout = OctreeLayout::create(glm::u32vec3(size), brick);
  VR_CHECK(layout.ok(), "layout");
  const double e = size;
  const glm::dvec3 ends[][2] = {{{0.1 * e, 0.2 * e, 0.3 * e}, {0.9 * e, 0.7 * e, 0.6 * e}},
                                {{0.5 * e, 0.05 * e, 0.5 * e}, {0.45 * e, 0.95 * e, 0.55 * e}},
                                {{0.2 * e, 0.8 * e, 0.1 * e}, {0.7 * e, 0.3 * e, 0.9 * e}}};
  const std::size_t n = layout->nodeCount();
  std::vector<std::uint8_t> transparent(n, 1);
  std::vector<double> distortion(n, 0.0), leaves(n, 0.0);
  for (std::uint32_t id = static_cast<std::uint32_t>(n); id-- > 0;) {  // children before parents
    const OctreeNode& node = layout->node(id);
    if (!node.isLeaf()) {
      for (std::uint32_t c = node.first_child; c < node.first_child + node.child_count; ++c) {
        transparent[id] &= transparent[c];
        leaves[id] += leaves[c];
        distortion[id] += distortion[c];
      }
      distortion[id] += leaves[id] * (layout->finest() - node.level);
      continue;
    }
    const glm::dvec3 lo(node.voxel_lo), hi(node.voxel_hi);
    for (const auto& seg : ends)
      for (int k = 0; k <= 256 && transparent[id]; ++k) {
        const glm::dvec3 x = seg[0] + (seg[1] - seg[0]) * (k / 256.0);
        if (glm::length(glm::max(glm::max(lo - x, glm::dvec3(0.0)), x - hi)) <= radius) transparent[id] = 0;
      }
    leaves[id] = transparent[id] ? 0.0 : 1.0;
  }
  CutTree tree = CutTree::fromLayout(*layout, std::move(distortion), std::move(transparent));
  return {std::move(layout).value(), std::move(tree)};
}

TEST(CutUpdate, LagrangianChainCollapsesLowerThePathError) {
  Scene s = vesselScene(256, 8, 2.0);
  const CutBudgets budgets{96, 16};
  double mean[2] = {0.0, 0.0};
  std::size_t bottoms[2] = {0, 0}, chain_collapses[2] = {0, 0};
  const int frames = 240;
  for (int v = 0; v < 2; ++v) {
    CutTree tree = s.tree;
    CutUpdateOptions o = checked(CutPriority::Lagrangian);
    o.chain_collapses = v == 0;
    CutUpdater up(tree, o);
    for (int f = 0; f < frames; ++f) {
      const double t = 2.0 * 3.14159265358979 * f / 120.0;
      const glm::dvec3 pi{128.0 + 110.0 * std::sin(t), 128.0 + 90.0 * std::sin(2.0 * t), 128.0 + 60.0 * std::cos(t)};
      const CutDelta d = up.update({pi, 1.0}, budgets);
      ASSERT_LE(d.uploads.size(), budgets.max_uploads);
      ASSERT_LE(up.cut().size(), budgets.max_bricks);
      mean[v] += up.lastStats().output_error / frames;
      bottoms[v] = std::max(bottoms[v], chainBottoms(up));
      chain_collapses[v] += up.lastStats().chain_collapses;
    }
  }
  std::printf("path mean E(S): chain collapses %.6g, without %.6g; chain bottoms at most %zu and %zu\n", mean[0], mean[1],
              bottoms[0], bottoms[1]);
  EXPECT_LT(mean[0], mean[1]);
  EXPECT_LT(bottoms[0], bottoms[1]);
  EXPECT_GT(chain_collapses[0], 0u);
  EXPECT_EQ(chain_collapses[1], 0u);
}

TEST(CutUpdate, GreedyNeverBeatsOptimalFrameByFrame) {
  Scene s = makeScene(96, 16, 3);
  const CutBudgets budgets{96, 8};
  for (int variant = 0; variant < 2 * kPriorities; ++variant) {
    const CutPriority p = kAll[variant % kPriorities];
    CutTree tree = s.tree;
    CutUpdater up(tree, checked(p, variant >= kPriorities));
    for (int f = 0; f < 30; ++f) {
      const Importance imp{{3.0 * f, 40.0, 50.0}, 1.0};
      CutTree before = tree;  // residency = the previous cut
      const auto opt = optimalCut(before, imp, budgets);
      ASSERT_TRUE(opt.ok());
      const CutDelta d = up.update(imp, budgets);
      EXPECT_LE(d.uploads.size(), budgets.max_uploads);
      EXPECT_GE(up.lastStats().output_error, opt->error - 1e-12) << priorityName(p) << " frame " << f;
    }
  }
}

// CutTree's per-node data by id (NodeData) against the accessors, and octree children's boxes
// derived from their parent's box and octant against the children's own boxes, on layouts with
// clipped border nodes and missing octants; a general tree has no octree boxes.
TEST(CutTree, OctreeChildBoxesFollowFromTheParent) {
  const std::pair<glm::u32vec3, std::uint32_t> shapes[] = {
      {{256, 256, 256}, 16}, {{100, 37, 64}, 8}, {{300, 20, 5}, 4}, {{1, 1, 1}, 16}, {{129, 64, 200}, 32}};
  for (const auto& [dims, brick] : shapes) {
    auto layout = OctreeLayout::create(dims, brick);
    ASSERT_TRUE(layout.ok());
    SyntheticField f = syntheticField(*layout, 5, true);
    CutTree tree = CutTree::fromLayout(*layout, f.distortion, f.transparent);
    ASSERT_TRUE(tree.octreeBoxes()) << dims.x << "x" << dims.y << "x" << dims.z << " B=" << brick;
    std::uint64_t derived = 0;
    for (std::uint32_t b = 0; b < tree.size(); ++b) {
      const CutTree::NodeData& n = tree.data(b);
      ASSERT_EQ(n.distortion, tree.distortion(b));
      ASSERT_EQ(n.transparent(), tree.transparent(b));
      ASSERT_EQ(n.visible_children, tree.visibleChildren(b));
      tree.setResident(b, b % 3 == 0);
      ASSERT_EQ(tree.resident(b), b % 3 == 0);
      ASSERT_EQ(tree.data(b).transparent(), tree.transparent(b));  // the flags are independent
      if (tree.isLeaf(b)) continue;
      const glm::vec3 lo(tree.boxLo(b)), hi(tree.boxHi(b));
      const glm::vec3 mid = glm::min(lo + glm::vec3(tree.childHalf(b)), hi);
      std::uint32_t octants = 0;
      for (std::uint32_t c = tree.firstChild(b); c < tree.firstChild(b) + tree.childCount(b); ++c) {
        glm::vec3 clo, chi;
        CutTree::octantBox(lo, hi, mid, tree.data(c).octant(), clo, chi);
        ASSERT_EQ(glm::dvec3(clo), tree.boxLo(c)) << "node " << c;
        ASSERT_EQ(glm::dvec3(chi), tree.boxHi(c)) << "node " << c;
        ASSERT_EQ(octants & (1u << tree.data(c).octant()), 0u) << "two children in one octant";
        octants |= 1u << tree.data(c).octant();
        ++derived;
      }
    }
    EXPECT_EQ(derived, tree.size() - 1);
  }
  EXPECT_FALSE(twoGroups(1.0, 2.0).octreeBoxes());
}

// A residency view (BrickCache's tree) shares the tree's topology and NodeData and keeps its own
// residency; a TF change of either takes a private copy; a copy of a tree is a private copy.
TEST(CutTree, ResidencyViewSharesDataKeepsItsOwnResidencyAndCopiesOnATfChange) {
  auto layout = OctreeLayout::create(glm::u32vec3(64), 16);
  ASSERT_TRUE(layout.ok());
  SyntheticField f = syntheticField(*layout, 2, true);
  CutTree tree = CutTree::fromLayout(*layout, f.distortion, f.transparent);
  for (std::uint32_t b = 0; b < tree.size(); b += 2) tree.setResident(b, true);
  CutTree view = tree.residencyView();
  EXPECT_TRUE(view.isResidencyView());
  EXPECT_FALSE(tree.isResidencyView());
  EXPECT_TRUE(view.sharesTopology(tree));
  EXPECT_TRUE(view.sharesData(tree));
  for (std::uint32_t b = 0; b < tree.size(); ++b) {
    EXPECT_FALSE(view.resident(b)) << b;  // a view's residency starts false
    EXPECT_EQ(view.distortion(b), tree.distortion(b));
    EXPECT_EQ(view.transparent(b), tree.transparent(b));
    EXPECT_EQ(view.visibleChildren(b), tree.visibleChildren(b));
  }
  view.setResident(1, true);
  tree.setResident(3, true);
  EXPECT_TRUE(view.resident(1));
  EXPECT_FALSE(tree.resident(1));
  EXPECT_FALSE(view.resident(3));
  EXPECT_TRUE(tree.resident(3));
  EXPECT_EQ(tree.residencyView().memoryUse().view_residency, std::size_t(tree.size()));
  // Copies: of a view, another view on the same data; of the tree, a private copy.
  const CutTree view2 = view;
  EXPECT_TRUE(view2.sharesData(tree));
  EXPECT_TRUE(view2.resident(1));
  const CutTree copy = tree;
  EXPECT_FALSE(copy.sharesData(tree));
  EXPECT_TRUE(copy.sharesTopology(tree));
  EXPECT_TRUE(copy.resident(3));
  // A TF change of the tree: the view keeps the D and transparency it had.
  const std::vector<double> old = tree.distortions();
  std::vector<double> d(old.size());
  for (std::size_t b = 0; b < d.size(); ++b) d[b] = old[b] * 2.0 + 1.0;
  tree.setDistortionAndTransparency(d, std::vector<std::uint8_t>(d.size(), 0));
  EXPECT_FALSE(view.sharesData(tree));
  EXPECT_TRUE(view.sharesData(view2));
  for (std::uint32_t b = 0; b < tree.size(); ++b) {
    EXPECT_EQ(tree.distortion(b), d[b]);
    EXPECT_EQ(view.distortion(b), old[b]);
    EXPECT_FALSE(tree.transparent(b));
  }
  EXPECT_TRUE(tree.resident(3));  // residency survives the copy-on-write
}

// One frame of two updaters that must agree (one method run two ways): both step, after a TF
// change to `tf` when one is given, and must leave the same cut, uploads and E(S).
void stepBoth(CutTree& tree_a, CutUpdater& a, CutTree& tree_b, CutUpdater& b, const SyntheticField* tf,
              const Importance& imp, const CutBudgets& budgets, const std::string& what) {
  CutDelta da, db;
  if (tf) {
    tree_a.setDistortionAndTransparency(tf->distortion, tf->transparent);
    tree_b.setDistortionAndTransparency(tf->distortion, tf->transparent);
    da = a.updateAfterTfChange(imp, budgets);
    db = b.updateAfterTfChange(imp, budgets);
  } else {
    da = a.update(imp, budgets);
    db = b.update(imp, budgets);
  }
  ASSERT_EQ(sorted(a.cut()), sorted(b.cut())) << what;
  ASSERT_EQ(sorted(da.uploads), sorted(db.uploads)) << what;
  ASSERT_EQ(a.lastStats().output_error, b.lastStats().output_error) << what;
}

// The cut update with children's boxes derived from their parents' (octree boxes) against the
// same update reading every child's own box: the same cut, uploads, errors and work, frame by
// frame, for every method, with a TF edit and frusta (the general path of I(b)) in some frames.
TEST(CutUpdate, DerivedChildBoxesKeepTheMethodUnchanged) {
  Scene s = makeScene(256, 16, 8, true);
  const SyntheticField other = syntheticField(s.layout, 33, true);
  std::uint64_t refinements = 0;
  for (CutPriority p : kAll) {
    CutTree tree_a = s.tree, tree_b = s.tree;
    tree_b.dropOctreeBoxes();
    ASSERT_TRUE(tree_a.octreeBoxes());
    CutUpdater a(tree_a, checked(p)), b(tree_b, checked(p));
    std::mt19937_64 rng(7);
    std::uniform_real_distribution<double> step(-8.0, 8.0);
    glm::dvec3 pi{80.0, 140.0, 100.0};
    for (int f = 0; f < 60; ++f) {
      pi += glm::dvec3(step(rng), step(rng), step(rng));
      Importance imp{pi, f % 10 == 5 ? 2.0 : 1.0};
      if (f % 10 == 7) {  // a frustum that culls the upper half in x
        Frustum fr;
        fr.fill(glm::dvec4(0.0, 0.0, 0.0, 1.0));
        fr[0] = glm::dvec4(-1.0, 0.0, 0.0, 128.0);
        imp.frusta.push_back(fr);
      }
      const CutBudgets budgets{f < 30 ? 300u : 200u, 16u};
      stepBoth(tree_a, a, tree_b, b, f == 40 ? &other : nullptr, imp, budgets,
               std::string(priorityName(p)) + " frame " + std::to_string(f));
      if (HasFatalFailure()) return;
      EXPECT_EQ(a.lastStats().refinements, b.lastStats().refinements) << priorityName(p) << " frame " << f;
      EXPECT_EQ(a.lastStats().queued, b.lastStats().queued) << priorityName(p) << " frame " << f;
      EXPECT_EQ(a.lastStats().candidates, b.lastStats().candidates) << priorityName(p) << " frame " << f;
      refinements += a.lastStats().refinements;
    }
  }
  EXPECT_GT(refinements, 0u);  // the derived path ran
}

// The refresh's floor test run by each path (volume/floor_test.h: AVX2, SSE2, plain C++): the
// same cut, uploads, E(S), queue and refinements frame by frame, for the upload-priced methods
// (the ones that test the slots), along a walking and jumping PI with a budget change and a TF
// edit. tests/test_floor_test.cpp compares the paths' bits slot for slot.
TEST(CutUpdate, FloorTestPathsKeepTheMethodUnchanged) {
  Scene s = makeScene(256, 16, 6, true);
  const SyntheticField other = syntheticField(s.layout, 31, true);
  std::uint64_t kept = 0, left_out = 0;
  const std::pair<FloorTestPath, FloorTestPath> pairs[] = {{FloorTestPath::Avx2, FloorTestPath::Sse2},
                                                           {FloorTestPath::Sse2, FloorTestPath::Plain}};
  for (CutPriority p : {CutPriority::ImprovedUpload, CutPriority::Ours, CutPriority::Lagrangian})
    for (const auto& [path_a, path_b] : pairs) {
      CutTree tree_a = s.tree, tree_b = s.tree;
      CutUpdateOptions oa = checked(p), ob = oa;
      oa.floor_test = path_a;
      ob.floor_test = path_b;
      CutUpdater a(tree_a, oa), b(tree_b, ob);
      std::mt19937_64 rng(41);
      std::uniform_real_distribution<double> step(-6.0, 6.0), anywhere(-40.0, 300.0);
      glm::dvec3 pi{60.0, 120.0, 90.0};
      for (int f = 0; f < 80; ++f) {
        pi += glm::dvec3(step(rng), step(rng), step(rng));
        if (f % 25 == 24) pi = glm::dvec3(anywhere(rng), anywhere(rng), anywhere(rng));
        const CutBudgets budgets{f < 40 ? 300u : 200u, 16u};
        const std::string what = std::string(priorityName(p)) + " " + std::string(floorTestPathName(path_a)) +
                                 " against " + std::string(floorTestPathName(path_b)) + ", frame " + std::to_string(f);
        stepBoth(tree_a, a, tree_b, b, f == 55 ? &other : nullptr, {pi, 1.0}, budgets, what);
        if (HasFatalFailure()) return;
        EXPECT_EQ(a.lastStats().queued, b.lastStats().queued) << what;
        EXPECT_EQ(a.lastStats().retested, b.lastStats().retested) << what;
        EXPECT_EQ(a.lastStats().refinements, b.lastStats().refinements) << what;
        kept += a.lastStats().retested;
        left_out += a.lastStats().splittable - a.lastStats().retested;
      }
    }
  EXPECT_GT(kept, 0u);  // the test kept nodes for the second pass ...
  EXPECT_GT(left_out, 0u);  // ... and left others out
}

// The work counters the benchmark reports: the plan weighs at most 2M' + 8 splits of S (M' =
// uploads left; a fixed number, whatever the tree), and `splittable` is S's queue at the refresh.
TEST(CutUpdate, WorkCountersFollowTheCutAndTheCandidateCap) {
  Scene s = makeScene(128, 16, 4);
  const CutBudgets budgets{200, 8};
  for (CutPriority p : kAll) {
    CutTree tree = s.tree;
    CutUpdater up(tree, checked(p));
    for (int f = 0; f < 40; ++f) {
      std::uint32_t splittable = 0;
      for (std::uint32_t b : up.cut()) splittable += tree.splittable(b) ? 1 : 0;
      up.update({{2.0 * f, 60.0, 50.0}, 1.0}, budgets);
      const CutFrameStats& st = up.lastStats();
      EXPECT_EQ(st.splittable, splittable) << priorityName(p) << " frame " << f;
      if (p == CutPriority::Lagrangian) {
        EXPECT_LE(st.candidates, 2 * budgets.max_uploads + 8) << "frame " << f;
      } else if (p != CutPriority::Ours) {
        EXPECT_EQ(st.candidates, 0u) << priorityName(p);
      }
    }
  }
}

// S's queue with the threshold (only nodes whose key bound reaches the previous frame's depth
// are keyed in; the rest pulled in when a frame goes deeper) against every splittable node keyed
// every frame: the same cut, uploads and errors frame by frame, for every method, along a PI
// that walks, jumps and stands still, with budget changes and TF edits. With check_every_frame
// each frame also checks every key in the queue against the exact key (never below it) and
// every left-out node's bound against the floor (CutUpdater::checkSplitKeys).
TEST(CutUpdate, SplitThresholdKeepsTheMethodUnchanged) {
  Scene s = makeScene(256, 16, 6, true);
  const SyntheticField other = syntheticField(s.layout, 31, true);
  const SyntheticField first = syntheticField(s.layout, 6, true);
  std::uint32_t pulled_frames = 0, left_out = 0, left_out_early = 0, guess_missed = 0;
  for (int variant = 0; variant < 2 * kPriorities; ++variant) {
    const CutPriority p = kAll[variant % kPriorities];
    CutTree tree_a = s.tree, tree_b = s.tree;
    CutUpdateOptions oa = checked(p, variant >= kPriorities), ob = oa;
    ob.split_threshold = false;
    CutUpdater a(tree_a, oa), b(tree_b, ob);
    std::mt19937_64 rng(100 + variant);
    std::uniform_real_distribution<double> step(-6.0, 6.0), anywhere(-40.0, 300.0);
    glm::dvec3 pi{60.0, 120.0, 90.0};
    for (int f = 0; f < 120; ++f) {
      const int phase = (f / 20) % 3;  // walk, jump around, stand still
      if (phase == 0) pi += glm::dvec3(step(rng), step(rng), step(rng));
      if (phase == 1 && f % 4 == 0) pi = glm::dvec3(anywhere(rng), anywhere(rng), anywhere(rng));
      const CutBudgets budgets{f < 60 ? 300u : 180u, static_cast<std::uint32_t>(f % 7 == 3 ? 2 : 16)};
      const Importance imp{pi, 1.0};
      stepBoth(tree_a, a, tree_b, b, f == 70 ? &other : f == 95 ? &first : nullptr, imp, budgets,
               std::string(priorityName(p)) + " frame " + std::to_string(f));
      if (HasFatalFailure()) return;
      EXPECT_EQ(a.lastStats().splittable, b.lastStats().splittable);
      EXPECT_EQ(b.lastStats().queued, b.lastStats().splittable);  // without the threshold: all keyed
      EXPECT_EQ(b.lastStats().pulled, 0u);
      EXPECT_LE(a.lastStats().queued + a.lastStats().pulled, a.lastStats().splittable);
      pulled_frames += a.lastStats().pulled > 0 ? 1 : 0;
      left_out += a.lastStats().splittable - a.lastStats().queued;
      // Upload-priced keys: the refresh's first test (at a guess of lambda) leaves nodes out
      // early; the rest wait for lambda; a frame whose lambda fell under the guess tests all again.
      EXPECT_LE(a.lastStats().retested, a.lastStats().splittable);
      if (p == CutPriority::ImprovedUpload || p == CutPriority::Ours || p == CutPriority::Lagrangian) {
        left_out_early += a.lastStats().splittable - a.lastStats().retested;
        const bool all_again = a.lastStats().retested == a.lastStats().splittable &&
                               a.lastStats().queued < a.lastStats().splittable;
        guess_missed += all_again ? 1 : 0;
      } else {
        EXPECT_EQ(a.lastStats().retested, 0u);
      }
    }
  }
  // Every path ran: nodes were left out (some at the first test), some frames went below the
  // floor and pulled them in, and some frames' lambda fell under the guess.
  EXPECT_GT(left_out, 0u);
  EXPECT_GT(pulled_frames, 0u);
  EXPECT_GT(left_out_early, 0u);
  EXPECT_GT(guess_missed, 0u);
}

TEST(CutUpdate, TfEditLeavesAValidCut) {
  Scene s = makeScene(128, 16, 4, true);
  SyntheticField other = syntheticField(s.layout, 77, true);
  SyntheticField first = syntheticField(s.layout, 4, true);
  const CutBudgets budgets{200, 24};
  for (CutPriority p : kAll) {
    CutTree tree = s.tree;
    CutUpdater up(tree, checked(p));
    const Importance imp{{64.0, 64.0, 64.0}, 1.0};
    for (int f = 0; f < 10; ++f) up.update(imp, budgets);
    for (int edit = 0; edit < 12; ++edit) {
      const SyntheticField& next = edit % 2 == 0 ? other : first;
      tree.setDistortionAndTransparency(next.distortion, next.transparent);
      const CutDelta d = up.updateAfterTfChange(imp, budgets);
      EXPECT_LE(d.uploads.size(), budgets.max_uploads + up.lastStats().forced_uploads);
      EXPECT_TRUE(checkCut(tree, up.cut(), budgets.max_bricks, 0).ok());
      for (std::uint32_t b : up.cut()) EXPECT_FALSE(tree.transparent(b));
      up.update(imp, budgets);
    }
  }
}

TEST(CutUpdate, TfEditOnRandomTreesLeavesAValidCut) {
  std::mt19937_64 rng(21);
  for (int trial = 0; trial < 200; ++trial) {
    CutTree tree = test::randomTree(rng, {.max_nodes = 20, .resident_probability = 0.0});
    const auto start = test::randomCut(tree, rng, 0.6);
    for (std::uint32_t b : start) tree.setResident(b, true);
    CutUpdater up(tree, checked(kAll[trial % kPriorities], trial % 3 == 0));
    ASSERT_TRUE(up.setCut(start).ok());
    std::vector<std::uint8_t> t(tree.size(), 0);
    for (std::uint32_t b = 1; b < tree.size(); ++b) t[b] = rng() % 4 == 0 ? 1 : 0;
    tree.setDistortionAndTransparency(tree.distortions(), t);
    const CutBudgets budgets{static_cast<std::uint32_t>(1 + rng() % 12), static_cast<std::uint32_t>(rng() % 5)};
    const CutDelta d = up.updateAfterTfChange({}, budgets);
    EXPECT_TRUE(checkCut(tree, up.cut(), budgets.max_bricks, 0).ok()) << "trial " << trial;
    EXPECT_LE(d.uploads.size(), budgets.max_uploads + up.lastStats().forced_uploads);
  }
}

TEST(CutUpdate, EverythingTransparentThenEverythingOpaque) {
  Scene s = makeScene(96, 16, 5);
  CutTree& tree = s.tree;
  CutUpdater up(tree, checked());
  const Importance imp{{10.0, 10.0, 10.0}, 1.0};
  const CutBudgets budgets{128, 16};
  for (int f = 0; f < 10; ++f) up.update(imp, budgets);
  const std::vector<double> d = tree.distortions();
  const std::size_t before = up.cut().size();
  tree.setDistortionAndTransparency(d, std::vector<std::uint8_t>(tree.size(), 1));
  CutDelta delta = up.updateAfterTfChange(imp, budgets);
  EXPECT_TRUE(up.cut().empty());
  EXPECT_EQ(delta.left.size(), before);
  EXPECT_TRUE(delta.uploads.empty());
  tree.setDistortionAndTransparency(d, std::vector<std::uint8_t>(tree.size(), 0));
  delta = up.updateAfterTfChange(imp, {128, 0});  // M = 0: covering the volume forces 1 upload
  EXPECT_EQ(up.cut(), std::vector<std::uint32_t>{0});
  EXPECT_EQ(delta.uploads.size(), 1u);
  EXPECT_EQ(up.lastStats().forced_uploads, 1u);
  for (int f = 0; f < 10; ++f) up.update(imp, budgets);
  EXPECT_GT(up.cut().size(), 50u);
}

// nextSplits (the brick cache's lookahead): after a frame, the best splits of S by their queue
// keys, best first, positive keys only; with every splittable cut node queued (no threshold) and
// the improved priority, every node of positive split priority is listed, with a key at least its
// priority (an upper bound until refined); a smaller k cuts the same walk short; and reading the
// queue changes nothing the later frames do.
TEST(CutUpdate, NextSplitsListTheTopOfSsQueueAndChangeNothing) {
  Scene s = makeScene(96, 16, 7);
  for (CutPriority p : {CutPriority::Improved, CutPriority::Lagrangian}) {
    CutTree ta = s.tree, tb = s.tree;
    CutUpdateOptions o = checked(p);
    o.split_threshold = false;
    CutUpdater a(ta, o), b(tb, o);
    std::size_t listed = 0;
    for (int f = 0; f < 12; ++f) {
      const Importance imp{{8.0 * f, 40.0, 50.0}, 1.0};
      a.update(imp, {96, 8});
      b.update(imp, {96, 8});
      ASSERT_EQ(a.cut(), b.cut()) << "frame " << f;
      std::vector<std::uint32_t> all, few;
      std::vector<double> keys;
      a.nextSplits(std::size_t(1) << 20, all, &keys);
      ASSERT_EQ(all.size(), keys.size());
      listed += all.size();
      for (std::size_t i = 0; i < all.size(); ++i) {
        EXPECT_GT(keys[i], 0.0);
        if (i > 0) {
          EXPECT_LE(keys[i], keys[i - 1]) << "frame " << f << ": not best first at " << i;
        }
        EXPECT_TRUE(a.inCut(all[i]) && ta.splittable(all[i]));
      }
      EXPECT_EQ(std::set<std::uint32_t>(all.begin(), all.end()).size(), all.size()) << "a node listed twice";
      if (p == CutPriority::Improved)
        for (std::uint32_t c : a.cut()) {
          if (!ta.splittable(c) || !(a.splitPriority(c) > 0.0)) continue;
          const auto it = std::find(all.begin(), all.end(), c);
          ASSERT_NE(it, all.end()) << "frame " << f << ": splittable cut node " << c << " not listed";
          EXPECT_GE(keys[std::size_t(it - all.begin())], a.splitPriority(c) * (1.0 - 1e-9));
        }
      a.nextSplits(5, few);
      EXPECT_EQ(few, std::vector<std::uint32_t>(all.begin(), all.begin() + std::min<std::ptrdiff_t>(5, all.size())));
    }
    EXPECT_GT(listed, 0u) << priorityName(p);
  }
}

TEST(CutUpdate, ZeroUploadBudgetChangesNothing) {
  Scene s = makeScene(96, 16, 6);
  CutTree tree = s.tree;
  CutUpdater up(tree, checked());
  for (int f = 0; f < 5; ++f) up.update({{20.0, 20.0, 20.0}, 1.0}, {64, 8});
  const auto cut = sorted(up.cut());
  for (int f = 0; f < 5; ++f) {
    const CutDelta d = up.update({{80.0, 80.0, 80.0}, 1.0}, {64, 0});
    EXPECT_TRUE(d.uploads.empty());
  }
  // Collapses into evicted parents would be uploads too: the cut cannot change at all.
  EXPECT_EQ(sorted(up.cut()), cut);
}

TEST(CutUpdate, SingleBrickBudgetKeepsTheRoot) {
  Scene s = makeScene(96, 16, 7);
  for (CutPriority p : kAll) {
    CutTree tree = s.tree;
    CutUpdater up(tree, checked(p));
    for (int f = 0; f < 3; ++f) up.update({{20.0, 20.0, 20.0}, 1.0}, {1, 8});
    EXPECT_EQ(up.cut(), std::vector<std::uint32_t>{0});
  }
}

TEST(CutUpdate, BudgetsLargerThanTheTreeReachTheLeaves) {
  Scene s = makeScene(64, 16, 8);
  for (CutPriority p : kAll) {
    CutTree tree = s.tree;
    CutUpdater up(tree, checked(p));
    const CutBudgets huge{100000, 100000};
    up.update({{1.0, 2.0, 3.0}, 1.0}, huge);
    EXPECT_EQ(up.cut().size(), tree.visibleLeaves(0)) << priorityName(p);
    EXPECT_EQ(up.lastStats().output_error, 0.0);
    EXPECT_EQ(churn(up.update({{50.0, 2.0, 3.0}, 1.0}, huge)), 0u);
  }
}

TEST(CutUpdate, PiFarOutsideTheVolume) {
  Scene s = makeScene(128, 16, 9);
  for (CutPriority p : kAll) {
    CutTree tree = s.tree;
    CutUpdater up(tree, checked(p));
    const Importance far{{1e7, -1e7, 5e6}, 1.0};
    const CutBudgets budgets{256, 16};
    ASSERT_LE(framesToConverge(up, far, budgets, 400), 400);
    EXPECT_TRUE(std::isfinite(up.lastStats().output_error));
    EXPECT_GT(up.cut().size(), 1u);  // errors are tiny but still ordered
    EXPECT_LE(up.cut().size(), 256u);
  }
}

TEST(CutUpdate, ParsePriorityNames) {
  EXPECT_EQ(parsePriority("naive").value(), CutPriority::Naive);
  EXPECT_EQ(parsePriority("improved").value(), CutPriority::Improved);
  EXPECT_EQ(parsePriority("improved-net").value(), CutPriority::ImprovedNet);
  EXPECT_EQ(parsePriority("improved-upload").value(), CutPriority::ImprovedUpload);
  EXPECT_EQ(parsePriority("ours").value(), CutPriority::Ours);
  EXPECT_EQ(parsePriority("lagrangian").value(), CutPriority::Lagrangian);
  EXPECT_FALSE(parsePriority("optimal").ok());
}

}  // namespace
}  // namespace volroam

// Frusta (FRAME.md): nodes outside both eyes' view are never split, so every cut node's parent
// meets a frustum, and the cut is coarser behind the viewer than in front.
TEST(CutUpdateFrusta, NodesOutsideBothFrustaAreNeverSplit) {
  auto layout = volroam::OctreeLayout::create({240, 240, 240}, 32);
  ASSERT_TRUE(layout.ok());
  std::vector<double> d(layout->nodeCount());
  for (std::uint32_t b = 0; b < d.size(); ++b) d[b] = layout->node(b).isLeaf() ? 0.0 : double(layout->node(b).voxels());
  volroam::enforceBlockMonotonicity(*layout, d);
  volroam::CutTree tree = volroam::CutTree::fromLayout(*layout, d, std::vector<std::uint8_t>(d.size(), 0));
  volroam::CutUpdater updater(tree);
  // One frustum: the half-space x >= 130 (the other five planes always hold).
  volroam::Frustum half{glm::dvec4(1, 0, 0, -130), glm::dvec4(0, 0, 0, 1), glm::dvec4(0, 0, 0, 1),
                        glm::dvec4(0, 0, 0, 1), glm::dvec4(0, 0, 0, 1), glm::dvec4(0, 0, 0, 1)};
  volroam::Importance imp{{200, 120, 120}, 1.0, {half, half}};
  const volroam::CutBudgets budgets{.max_bricks = 400, .max_uploads = 64};
  for (int f = 0; f < 40; ++f) updater.update(imp, budgets);
  ASSERT_TRUE(updater.checkInvariant({budgets.max_bricks, 0}).ok());
  std::size_t in_front = 0, behind = 0;
  for (std::uint32_t b : updater.cut()) {
    const auto& n = layout->node(b);
    if (n.parent != volroam::kNoNode) {
      const auto& p = layout->node(n.parent);
      EXPECT_FALSE(volroam::boxOutsideFrustum(glm::dvec3(p.voxel_lo), glm::dvec3(p.voxel_hi), half))
          << "node " << b << " was split into although its parent is outside the view";
    }
    if (n.level != layout->finest()) continue;
    in_front += n.voxel_lo.x >= 130;
    behind += n.voxel_hi.x <= 130;
  }
  EXPECT_GT(in_front, 0u);
  EXPECT_EQ(behind, 0u);
}
