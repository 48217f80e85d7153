// `volroam bench stream --parts memory`: a streaming session's memory per volume (issue 7: RSS
// about N+ bricks plus a constant). Runs it on a tiny store and two tiny virtual volumes and checks
// that its numbers add up; never its sizes' absolute values beyond what the code fixes.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <set>

#include <nlohmann/json.hpp>

#include "tests/test_support.h"
#include "volume/brick_store.h"
#include "volume/octree.h"

namespace volroam {
namespace {

TEST(BenchStreamMemory, StructuresAddUpToTheTotalsAndTheMeasuredRss) {
  test::ScratchDir dir("bench-stream-memory");
  const auto json_path = dir / "bench.json";
  const auto r = test::runVolroam("bench stream --parts memory --generator angio:48 --memory-gib 0.01,0.08 "
                                  "--memory-frames 20 --ram-bricks 96 --bricks 32 --uploads 8 --cost-reads 8 --store " +
                                  (dir / "s.vrs").string() + " --out-dir " + (dir / "out").string() +
                                  " --chart '' --read-chart '' --json " + json_path.string());
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("bytes per node by structure"), std::string::npos) << r.output;
  std::ifstream in(json_path);
  const nlohmann::json j = nlohmann::json::parse(in);
  const nlohmann::json& mem = j.at("memory");
  ASSERT_EQ(mem.size(), 3u) << mem.dump(1);
  EXPECT_EQ(mem[0].at("volume"), "store");
  const double store_nodes = mem[0].at("nodes").get<double>();
  double store_hist_per_node = -1;
  for (std::size_t v = 0; v < mem.size(); ++v) {
    const nlohmann::json& m = mem[v];
    const double nodes = m.at("nodes").get<double>();
    ASSERT_GT(nodes, 0.0);
    if (v > 0) {  // a virtual volume: the node count of its layout
      const auto edge = static_cast<std::uint32_t>(std::cbrt(m.at("volume_gib").get<double>() * double(1ull << 30) / 2.0));
      auto layout = OctreeLayout::create({edge, edge, edge}, kDefaultBrickSize);
      ASSERT_TRUE(layout.ok());
      EXPECT_EQ(nodes, double(layout->nodeCount()));
    }
    if (v == 0) {
      EXPECT_GT(m.at("histogram_bytes_at_open").get<double>(), 0.0) << "held from open to the release";
    }
    double sum = 0, held = m.at("brick_pool_bytes").get<double>();
    std::set<std::string> names;
    for (const nlohmann::json& s : m.at("structures")) {
      const double bytes = s.at("bytes").get<double>();
      const std::string name = s.at("name"), source = s.at("source");
      names.insert(name);
      EXPECT_GE(bytes, 0.0) << name;
      EXPECT_NEAR(s.at("bytes_per_node").get<double>(), bytes / nodes, 1e-9 * bytes) << name;
      sum += bytes;
      if (source.rfind("capacity", 0) == 0 || source.rfind("measured", 0) == 0) held += bytes;
      // The layout keeps 24-byte records (its voxel regions and ids by coord are computed).
      if (name == "octree layout (node records)") {
        EXPECT_NEAR(bytes / nodes, 24.0, 1e-9) << name;
      }
      // The queues' handles are cut positions and C slots: at most twice |S| each (grown by doubling
      // from the start cut), never one per node of the tree (--bricks 32, --ram-bricks 96).
      if (name == "GPU cut updater: queue handles") {
        EXPECT_LE(bytes, 2.0 * 2 * 2 * 32 * 4) << name;
      }
      if (name == "S+ updater: queue handles") {
        EXPECT_LE(bytes, 2.0 * 2 * 2 * 96 * 4) << name;
      }
      if (name == "store node table (in RAM)") {
        EXPECT_NEAR(s.at("bytes_per_node").get<double>(), double(sizeof(StoreNodeRanges)), 1e-6) << name;
      }
      if (name.rfind("store histograms", 0) == 0) {
        EXPECT_EQ(bytes, 0.0) << "the session releases the histograms once D is computed";
        if (v == 0) store_hist_per_node = bytes / nodes;
        else EXPECT_NEAR(bytes / nodes, store_hist_per_node, 1.0 / nodes + 1e-9) << "extrapolated at the store's per node";
      }
    }
    for (const char* n : {"octree layout (node records)", "GPU cut tree: boxes and topology (Hot)",
                          "GPU cut updater: NodeState", "GPU cut updater: queue handles", "cache's tree (residency view): residency",
                          "S+ updater: NodeState", "S+ updater: queue handles",
                          "brick cache per-node arrays", "store node table (in RAM)"})
      EXPECT_TRUE(names.count(n)) << n << " missing in " << m.dump(1);
    EXPECT_NEAR(m.at("per_node_total_bytes").get<double>(), sum, 1e-6 * sum);
    EXPECT_NEAR(m.at("bytes_per_node").get<double>(), sum / nodes, 1e-9 * sum);
    EXPECT_NEAR(m.at("accounted_held_bytes").get<double>(), held, 1e-6 * held);
    const nlohmann::json& rss = m.at("rss_kib");
    const double start = rss.at("start").get<double>(), end = rss.at("after_replay").get<double>();
    EXPECT_NEAR(m.at("measured_growth_bytes").get<double>(), (end - start) * 1024.0, 1e-6);
    EXPECT_NEAR(m.at("constant_bytes").get<double>(), (end - start) * 1024.0 - held, 1e-3);
    // What the child holds by capacity is resident (the arrays are written when made), so its RSS
    // grew at least by that much, up to page rounding and allocator reuse.
    EXPECT_LE(held, (end - start) * 1024.0 + 1.5 * (1 << 20)) << m.dump(1);
    // The peak: at least the RSS after the replay (VmHWM read then) and ru_maxrss from wait4.
    EXPECT_GE(m.at("peak_rss_kib").get<double>(), end);
    EXPECT_GE(m.at("peak_rss_kib").get<double>(), m.at("ru_maxrss_kib").get<double>());
    const double not_held = m.at("not_held_bytes").get<double>();
    EXPECT_NEAR(m.at("session_rss_bytes_projected").get<double>(), end * 1024.0 + not_held, 1e-3);
    if (v == 0) {
      EXPECT_NEAR(not_held, 0.0, 1e-6) << "the store's session holds everything it accounts";
    } else {
      EXPECT_GT(not_held, 0.0) << "a virtual volume holds no store tables";
    }
  }
  EXPECT_GT(store_nodes, 0.0);
  EXPECT_GE(store_hist_per_node, 0.0);
}

}  // namespace
}  // namespace volroam
