// `volroam replay` end to end on lavapipe with a tiny scene: frame count, stats sane, the governor
// holding a tight budget, deterministic cuts with a fixed allowance, and scene errors that leave
// no output behind.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdlib>
#include <fstream>
#include <set>
#include <tuple>
#include <sstream>

#include <nlohmann/json.hpp>

#include "tests/test_support.h"

namespace volroam {
namespace {

using test::runVolroam;
using test::ScratchDir;

std::string slurp(const std::filesystem::path& p) {
  std::ifstream in(p);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

std::vector<std::vector<std::string>> readCsv(const std::filesystem::path& p) {
  std::vector<std::vector<std::string>> rows;
  std::ifstream in(p);
  for (std::string line; std::getline(in, line);) {
    std::vector<std::string> cells;
    std::stringstream ss(line);
    for (std::string c; std::getline(ss, c, ',');) cells.push_back(c);
    rows.push_back(cells);
  }
  return rows;
}

// A scene of a 64^3 head phantom looking at it from 1.2 m, moving sideways over 12 frames.
void writeScene(const ScratchDir& dir, double frame_ms, std::uint32_t bricks = 20, std::uint32_t uploads = 8) {
  std::ofstream path(dir / "p.path");
  path << "volroam-head-path 1\n";
  for (int i = 0; i < 12; ++i) path << i / 30.0 << " " << 0.02 * i << " 0 1.2 0 0 0 1\n";
  nlohmann::json scene = {
      {"volume", {{"input", "head:64"}, {"cache", (dir / "head.vrs").string()}}},
      {"tf", std::string(VOLROAM_SOURCE_DIR) + "/scenes/tf/head.json"},
      {"budgets", {{"bricks", bricks}, {"uploads", uploads}, {"frame_ms", frame_ms}}},
      {"render", {{"size", "32x32"}, {"sampling", "constant"}, {"classification", "post"}}},
      {"head_path", "p.path"}};
  std::ofstream(dir / "s.json") << scene.dump(2);
}

TEST(ReplayCli, WritesFramesStatsAndSummary) {
  ScratchDir dir("replay");
  writeScene(dir, 1000.0);
  const auto out = dir / "out";
  const auto r = runVolroam("replay " + (dir / "s.json").string() + " --out " + out.string() + " --reference-every 5 --validation");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const auto rows = readCsv(out / "stats.csv");
  ASSERT_EQ(rows.size(), 13u) << "header + 12 frames";
  EXPECT_TRUE(std::filesystem::exists(out / "frame_0011.png"));
  EXPECT_FALSE(std::filesystem::exists(out / "frame_0012.png"));
  for (std::size_t i = 1; i < rows.size(); ++i) {
    EXPECT_LE(std::stoul(rows[i][8]), 20u) << "cut over N";
    EXPECT_LE(std::stoul(rows[i][6]), std::stoul(rows[i][7])) << "uploads over the allowance";
    EXPECT_GT(std::stod(rows[i][4]), 0.0) << "no GPU time";
  }
  EXPECT_GE(std::stod(rows[1][12]), 0.0) << "dE at frame 0";
  EXPECT_LT(std::stod(rows[2][12]), 0.0) << "no reference at frame 1";
  auto summary = nlohmann::json::parse(slurp(out / "summary.json"));
  EXPECT_EQ(summary["frames"], 12);
  EXPECT_DOUBLE_EQ(summary["share_within_budget"].get<double>(), 1.0);
  // The cut error falls from the first frame to the last as the cut refines.
  EXPECT_LT(std::stod(rows.back()[11]), std::stod(rows[1][11]));
}

TEST(ReplayCli, GovernorThrottlesUploadsUnderATightBudget) {
  ScratchDir dir("replay-tight");
  writeScene(dir, 0.001, 20, 32);  // no frame can make it: the allowance falls to one sibling group
  const auto r = runVolroam("replay " + (dir / "s.json").string() + " --out " + (dir / "out").string() + " --no-png");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const auto rows = readCsv(dir / "out" / "stats.csv");
  ASSERT_EQ(rows.size(), 13u);
  EXPECT_EQ(rows[1][7], "32") << "first frame: M, nothing measured yet";
  for (std::size_t i = 3; i < rows.size(); ++i) EXPECT_EQ(rows[i][7], "8") << "frame " << i - 1;
}

TEST(ReplayCli, FixedAllowanceGivesTheSameCutSequence) {
  ScratchDir dir("replay-det");
  writeScene(dir, 50.0);
  std::vector<std::string> cuts;
  for (int run = 0; run < 2; ++run) {
    const auto out = dir / ("out" + std::to_string(run));
    const auto r = runVolroam("replay " + (dir / "s.json").string() + " --out " + out.string() + " --no-png --fixed-uploads 2");
    ASSERT_EQ(r.exit_code, 0) << r.output;
    std::string seq;
    for (const auto& row : readCsv(out / "stats.csv")) seq += row[8] + "/" + row[9] + "/" + row[10] + "/" + row[11] + ";";
    cuts.push_back(seq);
  }
  EXPECT_EQ(cuts[0], cuts[1]);
}

TEST(ReplayCli, BadInputIsOneLineAndLeavesNoOutput) {
  ScratchDir dir("replay-bad");
  writeScene(dir, 50.0);
  const auto out = dir / "out";
  auto expectFail = [&](const std::string& args, const std::string& needle) {
    const auto r = runVolroam("replay " + args + " --out " + out.string());
    EXPECT_NE(r.exit_code, 0) << args;
    EXPECT_NE(r.output.find(needle), std::string::npos) << r.output;
    EXPECT_FALSE(std::filesystem::exists(out)) << args;
    for (const auto& e : std::filesystem::directory_iterator(dir.path()))
      EXPECT_EQ(e.path().filename().string().find("out.tmp-"), std::string::npos) << "temporary left behind";
  };
  expectFail((dir / "missing.json").string(), "missing.json");
  std::ofstream(dir / "bad.path") << "volroam-head-path 1\n0 0 0 1 0 0 0 1\n1 0 0 x 0 0 0 1\n";
  expectFail((dir / "s.json").string() + " --path " + (dir / "bad.path").string(), "bad.path:3");
  expectFail((dir / "s.json").string() + " --size 3x3", "--size");
  expectFail((dir / "s.json").string() + " --fixed-uploads 9", "exceeds");
  expectFail((dir / "s.json").string() + " --budget 0", "--budget: N = 0: the cut could hold no brick");
  expectFail((dir / "s.json").string() + " --uploads 0", "--uploads: M = 0: no brick is resident");
  expectFail((dir / "s.json").string() + " --frame-ms -1", "--frame-ms: -1 ms: expected a positive number");
  expectFail((dir / "s.json").string() + " --budget 100000000", "--budget: N = 100000000 does not fit this device");
  expectFail((dir / "s.json").string() + " --pi centre", "--pi: 'centre' is not hit or gaze");
  expectFail((dir / "s.json").string() + " --view Nope",
             "--view: " + std::string(VOLROAM_SOURCE_DIR) +
                 "/scenes/ocio/config.ocio: OpenColorIO config has no view 'Nope' on display 'sRGB' (views: ");
}

// Output lines of a failed command: exactly one, "volroam: ...".
void expectOneLine(const test::CommandResult& r, const std::string& needle) {
  EXPECT_NE(r.exit_code, 0);
  EXPECT_EQ(r.output.rfind("volroam: ", 0), 0u) << r.output;
  EXPECT_EQ(std::count(r.output.begin(), r.output.end(), '\n'), 1) << r.output;
  EXPECT_NE(r.output.find(needle), std::string::npos) << r.output;
}

// Colour errors: $OCIO naming a missing or broken config, a scene naming an unknown display or
// view: one line each, no output folder.
TEST(ReplayCli, ColourErrorsAreOneLine) {
  ScratchDir dir("replay-colour");
  writeScene(dir, 50.0);
  const auto out = dir / "out";
  const std::string args = "replay " + (dir / "s.json").string() + " --no-png --out " + out.string();
  const char* old = std::getenv("OCIO");
  const std::string saved = old ? old : "";
  setenv("OCIO", (dir / "none.ocio").c_str(), 1);
  expectOneLine(runVolroam(args), (dir / "none.ocio").string() + ": OpenColorIO config: no such file (named by $OCIO)");
  test::writeFile(dir / "broken.ocio", "ocio_profile_version: 2\nroles: [\n  not: yaml: at all\n");
  setenv("OCIO", (dir / "broken.ocio").c_str(), 1);
  expectOneLine(runVolroam(args), (dir / "broken.ocio").string() + ": OpenColorIO config: ");
  if (old)
    setenv("OCIO", saved.c_str(), 1);
  else
    unsetenv("OCIO");
  EXPECT_FALSE(std::filesystem::exists(out));
  if (old) GTEST_SKIP() << "$OCIO is set: the scene checks below need the project config";
  for (const auto& [key, name, needle] :
       {std::tuple{"display", "Cinema", ": colour.display: "}, std::tuple{"view", "Filmic", ": colour.view: "}}) {
    auto scene = nlohmann::json::parse(slurp(dir / "s.json"));
    scene["colour"] = {{key, name}};
    std::ofstream(dir / "c.json") << scene.dump(2);
    const auto r = runVolroam("replay " + (dir / "c.json").string() + " --no-png --out " + out.string());
    expectOneLine(r, (dir / "c.json").string() + needle);
    EXPECT_NE(r.output.find(std::string("'") + name + "'"), std::string::npos) << r.output;
    EXPECT_FALSE(std::filesystem::exists(out));
  }
}

// Both PI modes run; the hit PI reports its cost per frame and the share of frames with a hit
// (the test path looks straight at the head phantom, so every frame has one).
TEST(ReplayCli, PiModes) {
  ScratchDir dir("replay-pi");
  writeScene(dir, 1000.0);
  for (const char* mode : {"gaze", "hit"}) {
    const auto out = dir / mode;
    const auto r = runVolroam("replay " + (dir / "s.json").string() + " --no-png --pi " + mode + " --out " + out.string());
    ASSERT_EQ(r.exit_code, 0) << r.output;
    auto summary = nlohmann::json::parse(slurp(out / "summary.json"));
    EXPECT_EQ(summary["pi"], mode);
    const auto rows = readCsv(out / "stats.csv");
    ASSERT_EQ(rows.size(), 13u);
    ASSERT_EQ(rows[0][18], "pi_hit");
    for (std::size_t i = 1; i < rows.size(); ++i) EXPECT_EQ(rows[i][18], std::string(mode) == "hit" ? "1" : "0");
    if (std::string(mode) == "hit") {
      EXPECT_DOUBLE_EQ(summary["pi_hit_share"].get<double>(), 1.0);
      EXPECT_GE(summary["pi_level"].get<int>(), 0);
    }
  }
}

// Streaming through the RAM cache (--stream): the stats carry misses, reads and stalls; bricks
// damaged on disk are logged once each when the loader reads them mid-replay, their parents keep
// rendering, and the replay finishes.
TEST(ReplayCli, StreamsThroughTheRamCacheAndSurvivesCorruptedBricks) {
  ScratchDir dir("replay-stream");
  writeScene(dir, 50.0);
  auto r = runVolroam("replay " + (dir / "s.json").string() + " --out " + (dir / "plain").string() + " --no-png");
  ASSERT_EQ(r.exit_code, 0) << r.output;  // builds the store
  // head:64 with B = 32: node 0 is the root, 1..8 level 1, 9..35 the finest level (16 visible).
  // N+ = 32: the start-up read holds levels 0 and 1 (at most N+ / 2 = 16 bricks, whole levels),
  // the loader reads the finest level mid-replay: damage the first half of it.
  {
    std::fstream f(dir / "head.vrs", std::ios::in | std::ios::out | std::ios::binary);
    for (int id = 9; id < 22; ++id) {
      f.seekp(4096 + id * 65536 + 100);
      f.write("\x5a\x17\x3c", 3);
    }
  }
  for (const std::string mode : {"extended", "lru"}) {
    const auto out = dir / mode;
    r = runVolroam("replay " + (dir / "s.json").string() + " --out " + out.string() +
                   " --no-png --pi gaze --stream " + mode + " --ram-bricks 32 --stream-reads 8");
    ASSERT_EQ(r.exit_code, 0) << r.output;
    std::set<std::string> bricks;
    std::size_t logged = 0;
    for (std::size_t p = r.output.find("fails its checksum"); p != std::string::npos; p = r.output.find("fails its checksum", p + 1)) {
      const std::size_t b = r.output.rfind("brick ", p);
      bricks.insert(r.output.substr(b, p - b));
      ++logged;
    }
    EXPECT_GE(logged, 1u) << r.output;
    EXPECT_EQ(bricks.size(), logged) << "a damaged brick was logged twice:\n" << r.output;
    const auto rows = readCsv(out / "stats.csv");
    ASSERT_EQ(rows.size(), 13u);
    EXPECT_EQ(rows[0].size(), 25u);
    EXPECT_EQ(rows[0][19], "misses");
    EXPECT_EQ(rows[0][22], "render_cpu_ms");
    EXPECT_EQ(rows[0][23], "boxes_pending");
    EXPECT_EQ(rows[0][24], "boxes_applied");
    std::size_t read = 0;
    double render_cpu_ms = 0;
    for (std::size_t i = 1; i < rows.size(); ++i) {
      read += std::stoul(rows[i][20]);
      render_cpu_ms += std::stod(rows[i][22]);
      EXPECT_LE(std::stoul(rows[i][23]), std::stoul(rows[i][8])) << "pending boxes are cut bricks' (row " << i << ")";
    }
    EXPECT_GT(render_cpu_ms, 0.0);
    const auto summary = nlohmann::json::parse(slurp(out / "summary.json"));
    EXPECT_EQ(summary["stream"], mode);
    EXPECT_EQ(summary["stream_faults"].get<std::size_t>(), logged);
    // The loader is asynchronous: under load its reads can land after the last frame's row (the
    // per-frame column then sums to 0; seen at load 8-9), but the summary's totals are taken after
    // its last step, so the rows never count more than was read after the start-up, and the loader
    // did work mid-replay (read or found damaged) in every run.
    const std::size_t after_startup =
        summary["stream_bricks_read"].get<std::size_t>() - summary["stream_startup_bricks"].get<std::size_t>();
    EXPECT_LE(read, after_startup);
    EXPECT_GT(after_startup + logged, 0u);
    EXPECT_GT(summary["final_cut_bricks"].get<int>(), 1) << "the undamaged regions refine";
    EXPECT_EQ(summary["stream_startup"], "N");
    EXPECT_GT(summary["stream_startup_bricks"].get<int>(), 1) << "the default start-up read holds levels below the root";
  }
  // --stream-startup 0: the root only before the first frame; the loader reads the rest.
  r = runVolroam("replay " + (dir / "s.json").string() + " --out " + (dir / "root-only").string() +
                 " --no-png --pi gaze --stream extended --ram-bricks 32 --stream-reads 8 --stream-startup 0");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  {
    const auto summary = nlohmann::json::parse(slurp(dir / "root-only" / "summary.json"));
    EXPECT_EQ(summary["stream_startup_bricks"].get<int>(), 1);
    EXPECT_GT(summary["stream_bricks_read"].get<int>(), 1) << "the loader read below the root";
  }
  for (const std::string bad : {"-1", "all", "n", "4294967296"}) {
    r = runVolroam("replay " + (dir / "s.json").string() + " --out " + (dir / "bad").string() +
                   " --pi gaze --stream extended --stream-startup " + bad);
    EXPECT_NE(r.exit_code, 0) << bad;
    EXPECT_NE(r.output.find("--stream-startup"), std::string::npos) << r.output;
    EXPECT_NE(r.output.find("\"" + bad + "\": expected N"), std::string::npos) << r.output;
    EXPECT_EQ(std::count(r.output.begin(), r.output.end(), '\n'), 1) << "one line:\n" << r.output;
    EXPECT_FALSE(std::filesystem::exists(dir / "bad")) << "nothing written";
  }
  r = runVolroam("replay " + (dir / "s.json").string() + " --out " + (dir / "bad").string() + " --pi gaze --stream fifo");
  EXPECT_NE(r.exit_code, 0);
  EXPECT_NE(r.output.find("--stream"), std::string::npos) << r.output;
  r = runVolroam("replay " + (dir / "s.json").string() + " --out " + (dir / "bad").string() + " --pi gaze --stream lru --ram-bricks 10");
  EXPECT_NE(r.exit_code, 0);
  EXPECT_NE(r.output.find("too small"), std::string::npos) << r.output;
}

}  // namespace
}  // namespace volroam
