// PagedArray (volume/paged_array.h) and the cut updater's per-node state kept in it: pages are
// held only where nodes are in S, C or DL, and freed again when the cut moves away (issue 7:
// memory bounded by the cut, not the tree).
#include <gtest/gtest.h>

#include <algorithm>
#include <set>

#include "volume/cut_tree.h"
#include "volume/cut_update.h"
#include "volume/octree.h"
#include "volume/paged_array.h"

namespace volroam {
namespace {

struct Entry {
  std::uint32_t a = 0;
  std::uint8_t b = 0;
  bool operator==(const Entry&) const = default;
};

TEST(PagedArray, ReadsNeverAllocateWritesDoAndSweepsFreeIdlePagesOnly) {
  PagedArray<Entry, 4> p;  // 16 entries a page
  p.reset(100);            // 7 pages
  const PagedArray<Entry, 4>& c = p;
  EXPECT_EQ(c[37], Entry{});
  EXPECT_EQ(p.pagesHeld(), 0u);
  p[37].a = 5;  // page 2
  p[99].b = 1;  // page 6
  p[40].a = 7;  // page 2 again
  EXPECT_EQ(p.pagesHeld(), 2u);
  EXPECT_EQ(c[37].a, 5u);
  EXPECT_EQ(c[40].a, 7u);
  EXPECT_EQ(c[36], Entry{});
  EXPECT_EQ(c[98], Entry{});
  // Busy pages are never freed, whatever the number of sweeps.
  for (int i = 0; i < 9; ++i) EXPECT_EQ(p.sweep(), 0u);
  EXPECT_EQ(p.pagesHeld(), 2u);
  p[37] = Entry{};
  for (int i = 0; i < 4; ++i) EXPECT_EQ(p.sweep(), 0u);  // 40 still holds page 2
  p[40].a = 0;
  for (int i = 0; i < 4; ++i) p.sweep();  // with nothing allocated, every fourth call looks at two pages
  EXPECT_EQ(p.pagesHeld(), 1u);
  EXPECT_EQ(c[40], Entry{});
  EXPECT_EQ(c[99].b, 1u);
  p[99].b = 0;
  for (int i = 0; i < 4; ++i) p.sweep();
  EXPECT_EQ(p.pagesHeld(), 0u);
  // A sweep visits more pages the more were allocated since the last one: 7 idle pages written
  // and cleared are all freed by one sweep (2 + 2 * 7 visits).
  for (std::size_t i = 0; i < 100; i += 16) p[i].a = 1;
  EXPECT_EQ(p.pagesHeld(), 7u);
  for (std::size_t i = 0; i < 100; i += 16) p[i].a = 0;
  EXPECT_EQ(p.sweep(), 7u);
  EXPECT_EQ(p.pagesHeld(), 0u);
  const std::size_t table = p.memoryBytes();
  p[0].a = 1;
  EXPECT_GE(p.memoryBytes(), table + 16 * sizeof(Entry));
}

// The pages holding a node of the cut or a parent of one (children_in_cut > 0): what the updater's
// state must hold once the cut is still (no touches, DL empty after the frame).
std::set<std::size_t> pagesInUse(const CutTree& tree, const std::vector<std::uint32_t>& cut) {
  std::set<std::size_t> pages;
  for (std::uint32_t b : cut) {
    pages.insert(b / PagedArray<CutUpdater::NodeState>::kPageSize);
    if (tree.parent(b) != kNoNode) pages.insert(tree.parent(b) / PagedArray<CutUpdater::NodeState>::kPageSize);
  }
  return pages;
}

TEST(PagedArray, CutUpdaterStateFollowsTheCutAndFreesWhatItLeaves) {
  auto layout = OctreeLayout::create(glm::u32vec3(512), 16);  // 37^3 leaves, 58,786 nodes
  ASSERT_TRUE(layout.ok());
  SyntheticField f = syntheticField(*layout, 3);
  CutTree tree = CutTree::fromLayout(*layout, std::move(f.distortion), std::move(f.transparent));
  const std::size_t total_pages =
      (tree.size() + PagedArray<CutUpdater::NodeState>::kPageSize - 1) / PagedArray<CutUpdater::NodeState>::kPageSize;
  CutUpdateOptions o;
  o.check_every_frame = true;  // the invariant (S, C, DL against the state) after every frame
  CutUpdater up(tree, o);
  const CutBudgets budgets{2048, 64};
  // Importance exponent 4: the cut follows the PI (with 1 and this D it hardly moves).
  const glm::dvec3 a(20.0, 30.0, 480.0), b(490.0, 480.0, 40.0);
  auto settle = [&](glm::dvec3 pi) {
    for (int frame = 0; frame < 400; ++frame) up.update(Importance{pi, 4.0, {}}, budgets);
  };
  settle(a);
  const std::set<std::size_t> at_a = pagesInUse(tree, up.cut());
  EXPECT_EQ(up.memoryUse().node_state_pages, at_a.size()) << "of " << total_pages << " pages";
  // Roam to the other corner: the cut refines near the PI and coarsens behind it.
  std::size_t most = 0;
  for (int frame = 0; frame <= 200; ++frame) {
    up.update(Importance{a + (b - a) * (frame / 200.0), 4.0, {}}, budgets);
    most = std::max(most, up.memoryUse().node_state_pages);
  }
  settle(b);
  const std::set<std::size_t> at_b = pagesInUse(tree, up.cut());
  EXPECT_EQ(up.memoryUse().node_state_pages, at_b.size()) << "of " << total_pages << " pages";
  std::size_t left = 0;  // pages in use at a and not at b: held once, freed since
  for (std::size_t page : at_a) left += at_b.count(page) == 0 ? 1 : 0;
  EXPECT_GE(left, at_a.size() / 4) << "the cut hardly moved: the test shows nothing";
  EXPECT_LT(at_a.size() + at_b.size(), total_pages / 2) << "the cut touches most pages: the test shows nothing";
  EXPECT_LT(most, total_pages / 2);
  // Its bytes: the pages held, plus a page table of one pointer per page and the list of held pages.
  const CutUpdater::MemoryUse m = up.memoryUse();
  EXPECT_GE(m.node_state, m.node_state_pages * m.node_state_page_bytes);
  EXPECT_LE(m.node_state, m.node_state_pages * m.node_state_page_bytes + total_pages * (sizeof(void*) + 2 * 4));
}

}  // namespace
}  // namespace volroam
