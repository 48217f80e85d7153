// `volroam cut-solve`: the JSON formats in and out, and one clear line per malformed tree; and
// `volroam bench cut`'s part selection and work columns.
#include <gtest/gtest.h>

#include <algorithm>
#include <fstream>

#include <nlohmann/json.hpp>

#include "tests/test_support.h"

namespace volroam {
namespace {

using nlohmann::json;

json node(int id, int parent, double error, bool resident = false, int voxels = 1) {
  return {{"id", id}, {"parent", parent}, {"error", error}, {"voxels", voxels}, {"resident", resident}};
}

// Root 10 with children 20, 30; 20 has leaves 21, 22; 30 has leaves 31, 32 (ids need not be dense).
json validTree() {
  return {{"nodes", json::array({node(10, -1, 12.0, true, 4), node(20, 10, 5.0), node(30, 10, 3.0),
                                 node(21, 20, 0.0), node(22, 20, 1.0), node(31, 30, 0.0), node(32, 30, 0.0)})},
          {"cut", json::array({10})}, {"budget_bricks", 3}, {"budget_uploads", 3}, {"total_voxels", 4}};
}

test::CommandResult solve(const test::ScratchDir& dir, const json& tree, const std::string& method) {
  const auto path = dir / "tree.json";
  test::writeFile(path, tree.dump());
  return test::runVolroam("cut-solve " + path.string() + " --method " + method);
}

void expectError(const json& tree, const std::string& needle) {
  test::ScratchDir dir("cut-solve");
  for (const char* method : {"improved", "optimal"}) {
    const auto r = solve(dir, tree, method);
    EXPECT_NE(r.exit_code, 0) << r.output;
    EXPECT_NE(r.output.find(needle), std::string::npos) << "wanted '" << needle << "' in: " << r.output;
    EXPECT_EQ(std::count(r.output.begin(), r.output.end(), '\n'), 1) << r.output;  // one line
    EXPECT_EQ(r.output.find("internal error"), std::string::npos) << r.output;
  }
}

TEST(CutSolveCli, EachMethodPrintsTheOutputFormat) {
  test::ScratchDir dir("cut-solve");
  double optimal = 0.0;
  for (const char* method : {"optimal", "naive", "improved", "improved-net", "improved-upload", "ours", "lagrangian"}) {
    const auto r = solve(dir, validTree(), method);
    ASSERT_EQ(r.exit_code, 0) << r.output;
    const json out = json::parse(r.output);
    EXPECT_EQ(out.at("method"), method);
    const auto cut = out.at("cut").get<std::vector<int>>();
    EXPECT_EQ(out.at("bricks").get<std::size_t>(), cut.size());
    EXPECT_LE(cut.size(), 3u);
    EXPECT_LE(out.at("uploads").get<int>(), 3);
    const double e = out.at("error").get<double>();
    if (std::string(method) == "optimal") {
      optimal = e;
      // Best with 3 bricks: split 20 (0 + 1 + 3) rather than 30 (5 + 0 + 0), over 4 voxels.
      EXPECT_EQ(cut, (std::vector<int>{21, 22, 30}));
      EXPECT_DOUBLE_EQ(e, 4.0 / 4.0);
    }
    EXPECT_GE(e, optimal - 1e-12) << method;
  }
}

TEST(CutSolveCli, UploadBudgetBindsTheOptimum) {
  test::ScratchDir dir("cut-solve");
  json t = validTree();
  t["budget_uploads"] = 1;  // only one non-resident node: 20 or 30 cannot both enter
  t["nodes"][1]["resident"] = true;  // 20 resident: cut {20, 30} needs 1 upload
  const auto r = solve(dir, t, "optimal");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const json out = json::parse(r.output);
  EXPECT_EQ(out.at("cut").get<std::vector<int>>(), (std::vector<int>{20, 30}));
  EXPECT_EQ(out.at("uploads").get<int>(), 1);
}

TEST(CutSolveCli, Cycle) {
  json t = validTree();
  t["nodes"].push_back(node(40, 41, 1.0));
  t["nodes"].push_back(node(41, 40, 1.0));
  expectError(t, "cycle");
}

TEST(CutSolveCli, SelfParentIsACycle) {
  json t = validTree();
  t["nodes"].push_back(node(40, 40, 1.0));
  expectError(t, "cycle");
}

TEST(CutSolveCli, NoRootIsACycle) {
  json t = validTree();
  t["nodes"][0]["parent"] = 21;
  expectError(t, "cycle");
}

TEST(CutSolveCli, SeveralRoots) {
  json t = validTree();
  t["nodes"].push_back(node(50, -1, 1.0));
  expectError(t, "several roots");
}

TEST(CutSolveCli, UnknownParent) {
  json t = validTree();
  t["nodes"].push_back(node(60, 99, 1.0));
  expectError(t, "unknown parent 99");
}

TEST(CutSolveCli, NegativeError) {
  json t = validTree();
  t["nodes"][2]["error"] = -0.5;
  expectError(t, "negative error");
}

TEST(CutSolveCli, DuplicateId) {
  json t = validTree();
  t["nodes"].push_back(node(21, 20, 0.0));
  expectError(t, "appears twice");
}

TEST(CutSolveCli, StartCutOverlaps) {
  json t = validTree();
  t["cut"] = json::array({10, 21});
  expectError(t, "not a cut");
}

TEST(CutSolveCli, StartCutLeavesAGap) {
  json t = validTree();
  t["cut"] = json::array({21, 22});
  expectError(t, "not a cut");
}

TEST(CutSolveCli, StartCutNamesAnUnknownNode) {
  json t = validTree();
  t["cut"] = json::array({77});
  expectError(t, "unknown node 77");
}

TEST(CutSolveCli, BrickBudgetBelowAnyCut) {
  json t = validTree();
  t["budget_bricks"] = 0;
  expectError(t, "below the 1 brick");
}

TEST(CutSolveCli, UploadBudgetBelowAnyCut) {
  json t = validTree();
  t["nodes"][0]["resident"] = false;  // nothing resident: every cut needs an upload
  t["budget_uploads"] = 0;
  expectError(t, "below the 1 uploads");
}

TEST(CutSolveCli, NotJsonAndMissingFields) {
  test::ScratchDir dir("cut-solve");
  test::writeFile(dir / "bad.json", "{\"nodes\": [");
  auto r = test::runVolroam("cut-solve " + (dir / "bad.json").string());
  EXPECT_NE(r.exit_code, 0);
  EXPECT_NE(r.output.find("not valid JSON"), std::string::npos) << r.output;
  json t = validTree();
  t["nodes"][3].erase("error");
  expectError(t, "\"error\" must be a number");
  t = validTree();
  t.erase("budget_uploads");
  expectError(t, "missing \"budget_uploads\"");
  r = test::runVolroam("cut-solve " + (dir / "absent.json").string());
  EXPECT_NE(r.exit_code, 0);
  EXPECT_NE(r.output.find("cannot open"), std::string::npos) << r.output;
}

// Only the size table runs (no phantoms are built), for the methods and sizes asked, and every
// row carries the work per frame; the plan's candidates stay within 2M' + 8 (M = 64).
TEST(BenchCutCli, SizePartReportsTheWorkPerFrame) {
  test::ScratchDir dir("bench-cut");
  const auto out = dir / "cut.json";
  const auto r = test::runVolroam(
      "bench cut --quick --parts size --methods naive,lagrangian --sizes 64,128 --size-brick 8 --json " + out.string());
  ASSERT_EQ(r.exit_code, 0) << r.output;
  std::ifstream in(out);
  const json j = json::parse(in);
  EXPECT_FALSE(j.contains("table3"));
  EXPECT_FALSE(j.contains("time_vs_budgets"));
  ASSERT_EQ(j.at("time_vs_size").size(), 4u);
  for (const json& row : j.at("time_vs_size")) {
    EXPECT_GE(row.at("splittable_per_frame").get<double>(), 0.0);
    EXPECT_GE(row.at("refinements_per_frame").get<double>(), 0.0);
    EXPECT_LE(row.at("candidates_per_frame").get<double>(), 2.0 * 64 + 8);
    EXPECT_EQ(row.at("brick").get<std::uint32_t>(), 8u);
    // S's queue after the refresh plus what the frame pulled in is at most the splittable nodes.
    EXPECT_LE(row.at("queued_per_frame").get<double>() + row.at("pulled_per_frame").get<double>(),
              row.at("splittable_per_frame").get<double>() + 1e-9);
    if (row.at("method") == "naive") {
      EXPECT_EQ(row.at("candidates_per_frame").get<double>(), 0.0);
    }
  }
}

TEST(BenchCutCli, UnknownPartOrMethodFailsInOneLine) {
  for (const char* args : {"bench cut --parts table3,nonsense", "bench cut --methods lagrangian,nonsense"}) {
    const auto r = test::runVolroam(args);
    EXPECT_NE(r.exit_code, 0) << r.output;
    EXPECT_NE(r.output.find("nonsense"), std::string::npos) << r.output;
    EXPECT_EQ(std::count(r.output.begin(), r.output.end(), '\n'), 1) << r.output;
  }
}

}  // namespace
}  // namespace volroam
