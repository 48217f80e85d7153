// The exact optimal cut against brute force on small random trees, with boxes and without.
#include <gtest/gtest.h>

#include <random>

#include "tests/cut_test_trees.h"
#include "volume/cut_update.h"
#include "volume/optimal_cut.h"

namespace volroam {
namespace {

void expectExact(const CutTree& tree, const Importance& imp, std::uint32_t n, std::uint32_t m) {
  const test::BruteForce brute = test::bruteForceOptimal(tree, imp, n, m);
  const auto opt = optimalCut(tree, imp, {n, m});
  ASSERT_EQ(brute.feasible, opt.ok()) << "N=" << n << " M=" << m;
  if (!opt.ok()) return;
  EXPECT_TRUE(checkCut(tree, opt->cut, n, m).ok()) << checkCut(tree, opt->cut, n, m).error().message;
  EXPECT_NEAR(opt->error, brute.error, 1e-12 * (1.0 + brute.error)) << "N=" << n << " M=" << m;
  EXPECT_NEAR(opt->error, cutError(tree, opt->cut, imp), 1e-12 * (1.0 + brute.error));
  EXPECT_EQ(opt->bricks, opt->cut.size());
  EXPECT_EQ(opt->uploads, cutUploads(tree, opt->cut));
}

TEST(OptimalCut, MatchesBruteForceOnRandomTrees) {
  std::mt19937_64 rng(7);
  for (int trial = 0; trial < 300; ++trial) {
    test::RandomTreeOptions o;
    o.max_nodes = 6 + trial % 15;
    o.monotone = trial % 3 != 0;
    o.resident_probability = 0.1 * (trial % 8);
    CutTree tree = test::randomTree(rng, o);
    std::uniform_int_distribution<std::uint32_t> nd(1, tree.size()), md(0, tree.size());
    for (int b = 0; b < 4; ++b) expectExact(tree, {}, nd(rng), md(rng));
  }
}

TEST(OptimalCut, MatchesBruteForceWithTransparency) {
  std::mt19937_64 rng(11);
  for (int trial = 0; trial < 150; ++trial) {
    CutTree tree = test::randomTree(rng, {.max_nodes = 20});
    std::vector<double> d = tree.distortions();
    std::vector<std::uint8_t> t(tree.size(), 0);
    for (std::uint32_t b = 1; b < tree.size(); ++b) t[b] = rng() % 5 == 0 ? 1 : 0;
    tree.setDistortionAndTransparency(d, t);
    std::uniform_int_distribution<std::uint32_t> nd(1, tree.size()), md(0, 6);
    for (int b = 0; b < 4; ++b) expectExact(tree, {}, nd(rng), md(rng));
  }
}

TEST(OptimalCut, MatchesBruteForceOnAnOctreeWithImportance) {
  // 8 x 4 x 4 voxels, B = 4 (2 interior samples): root, 2 nodes, 16 leaves.
  auto layout = OctreeLayout::create({8, 4, 4}, 4);
  ASSERT_TRUE(layout.ok());
  std::mt19937_64 rng(3);
  for (int trial = 0; trial < 40; ++trial) {
    SyntheticField f = syntheticField(*layout, 100 + trial);
    CutTree tree = CutTree::fromLayout(*layout, f.distortion, f.transparent);
    for (std::uint32_t b = 0; b < tree.size(); ++b) tree.setResident(b, rng() % 3 == 0);
    const Importance imp{{double(rng() % 12) - 2.0, double(rng() % 6), double(rng() % 6)}, 1.0};
    for (std::uint32_t n : {1u, 2u, 5u, 9u, 16u, 30u})
      for (std::uint32_t m : {0u, 1u, 3u, 8u, 20u}) expectExact(tree, imp, n, m);
  }
}

TEST(OptimalCut, GreedyIsValidAndNeverBetter) {
  std::mt19937_64 rng(5);
  int compared = 0;
  for (int trial = 0; trial < 300; ++trial) {
    CutTree tree = test::randomTree(rng, {.max_nodes = 20, .resident_probability = 0.0});
    const auto start = test::randomCut(tree, rng, 0.5);
    for (std::uint32_t b : start) tree.setResident(b, true);
    std::uniform_int_distribution<std::uint32_t> nd(1, tree.size()), md(0, 8);
    const CutBudgets budgets{std::max<std::uint32_t>(nd(rng), static_cast<std::uint32_t>(start.size())), md(rng)};
    const auto opt = optimalCut(tree, {}, budgets);
    ASSERT_TRUE(opt.ok());  // the start cut itself fits
    constexpr CutPriority kAll[] = {CutPriority::Naive, CutPriority::Improved, CutPriority::ImprovedNet,
                                    CutPriority::ImprovedUpload, CutPriority::Ours, CutPriority::Lagrangian};
    for (int variant = 0; variant < 12; ++variant) {
      const CutPriority p = kAll[variant % 6];
      CutTree copy = tree;
      CutUpdateOptions options;
      options.priority = p;
      options.skip_unaffordable = variant >= 6;
      options.check_every_frame = true;
      CutUpdater up(copy, options);
      ASSERT_TRUE(up.setCut(start).ok());
      const CutDelta delta = up.update({}, budgets);
      EXPECT_LE(delta.uploads.size(), budgets.max_uploads);
      EXPECT_LE(up.cut().size(), budgets.max_bricks);
      EXPECT_TRUE(checkCut(copy, up.cut(), budgets.max_bricks, std::uint64_t(-1)).ok());
      EXPECT_GE(up.lastStats().output_error, opt->error - 1e-12) << priorityName(p);
      EXPECT_LE(up.lastStats().output_error, up.lastStats().input_error + 1e-12) << priorityName(p);
      ++compared;
    }
  }
  EXPECT_EQ(compared, 3600);
}

TEST(OptimalCut, InfeasibleBudgetsAreAnError) {
  std::vector<std::uint32_t> parent{kNoNode, 0, 0};
  CutTree tree = CutTree::fromParents(parent, {3.0, 1.0, 1.0}, {2, 1, 1}, {0, 0, 0});
  EXPECT_FALSE(optimalCut(tree, {}, {4, 0}).ok());  // every cut needs an upload
  EXPECT_FALSE(optimalCut(tree, {}, {0, 4}).ok());
  const auto one = optimalCut(tree, {}, {1, 1});
  ASSERT_TRUE(one.ok());
  EXPECT_EQ(one->cut, std::vector<std::uint32_t>{0});
  const auto two = optimalCut(tree, {}, {2, 2});
  ASSERT_TRUE(two.ok());
  EXPECT_EQ(two->bricks, 2u);
  EXPECT_DOUBLE_EQ(two->error, 1.0);  // (1 + 1) / 2 voxels
}

TEST(OptimalCut, EverythingTransparentGivesTheEmptyCut) {
  std::vector<std::uint32_t> parent{kNoNode, 0, 0};
  CutTree tree = CutTree::fromParents(parent, {3.0, 1.0, 1.0}, {2, 1, 1}, {0, 0, 0});
  tree.setDistortionAndTransparency({3.0, 1.0, 1.0}, {0, 1, 1});
  EXPECT_TRUE(tree.transparent(0));  // all children transparent: the root covers nothing
  const auto opt = optimalCut(tree, {}, {4, 0});
  ASSERT_TRUE(opt.ok());
  EXPECT_TRUE(opt->cut.empty());
}

}  // namespace
}  // namespace volroam
