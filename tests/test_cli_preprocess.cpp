// The preprocess and inspect commands end to end: a store that inspects right, and bad input
// that gets one clear line, a non-zero exit and no output file.
#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <csignal>
#include <fcntl.h>
#include <fstream>
#include <map>
#include <sstream>
#include <sys/wait.h>
#include <thread>
#include <unistd.h>

#include <nlohmann/json.hpp>

#include "tests/test_support.h"
#include "volume/brick_store.h"

namespace volroam {
namespace {

using test::runVolroam;
using test::ScratchDir;

int lineCount(const std::string& s) { return static_cast<int>(std::count(s.begin(), s.end(), '\n')); }

TEST(CliPreprocess, ProceduralInputToStoreAndInspect) {
  ScratchDir dir("cli");
  const auto store = dir / "angio.vrs";
  auto r = runVolroam("preprocess angio:64 --out " + store.string() + " --brick 16");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("wrote"), std::string::npos);
  ASSERT_TRUE(std::filesystem::exists(store));
  // Not a terminal (the test captures stderr): progress is a line of its own at each tenth and
  // each new phase, never a carriage return.
  EXPECT_EQ(r.output.find('\r'), std::string::npos) << r.output;
  std::map<std::string, std::vector<int>> by_phase;
  std::istringstream lines(r.output);
  for (std::string line; std::getline(lines, line);) {
    if (line.rfind("preprocess: ", 0) != 0 || line.back() != '%') continue;
    std::istringstream words(line.substr(12));
    std::string phase;
    int percent = -1;
    words >> phase >> percent;
    by_phase[phase].push_back(percent);
  }
  EXPECT_FALSE(by_phase.empty()) << r.output;
  for (const auto& [phase, percents] : by_phase) {
    EXPECT_LE(percents.size(), 11u) << phase << ": " << r.output;
    for (std::size_t i = 1; i < percents.size(); ++i)
      EXPECT_GT(percents[i] / 10, percents[i - 1] / 10) << phase << ": a tenth printed twice: " << r.output;
  }
  r = runVolroam("inspect " + store.string() + " --tf " + VOLROAM_SOURCE_DIR "/scenes/tf/angio.json");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("64 x 64 x 64 voxels"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("16^3 samples"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("transparent"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("HU"), std::string::npos) << r.output;
}

TEST(CliPreprocess, RawInputWithFlags) {
  ScratchDir dir("cli-raw");
  std::string bytes(10 * 12 * 14, '\0');
  for (std::size_t i = 0; i < bytes.size(); ++i) bytes[i] = static_cast<char>(i % 200);
  test::writeFile(dir / "v.raw", bytes);
  auto r = runVolroam("preprocess " + (dir / "v.raw").string() + " --dims 10,12,14 --type uint8 --out " +
                      (dir / "v.vrs").string());
  ASSERT_EQ(r.exit_code, 0) << r.output;
  r = runVolroam("inspect " + (dir / "v.vrs").string());
  EXPECT_NE(r.output.find("10 x 12 x 14 voxels"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("values      0 .. 199"), std::string::npos) << r.output;
}

void expectCleanFailure(const std::string& args, const std::filesystem::path& out, const std::string& needle) {
  const auto r = runVolroam(args);
  EXPECT_NE(r.exit_code, 0) << args;
  EXPECT_EQ(lineCount(r.output), 1) << "expected one line, got: " << r.output;
  EXPECT_NE(r.output.find(needle), std::string::npos) << r.output;
  EXPECT_FALSE(std::filesystem::exists(out)) << "output written despite the error";
  if (!std::filesystem::exists(out.parent_path())) return;
  for (const auto& e : std::filesystem::directory_iterator(out.parent_path()))
    EXPECT_EQ(e.path().string().find(".tmp-"), std::string::npos) << "temporary left: " << e.path();
}

TEST(CliPreprocess, BadInputsFailWithOneLine) {
  ScratchDir dir("cli-bad");
  const auto out = dir / "out.vrs";
  test::writeFile(dir / "short.raw", std::string(100, 'x'));
  expectCleanFailure("preprocess " + (dir / "short.raw").string() + " --dims 10,10,10 --type uint8 --out " + out.string(),
                     out, "short.raw");
  expectCleanFailure("preprocess " + (dir / "short.raw").string() + " --dims 10,10 --out " + out.string(), out, "--dims");
  expectCleanFailure("preprocess " + (dir / "short.raw").string() + " --dims 1,1,100 --type complex --out " + out.string(),
                     out, "--type");
  expectCleanFailure("preprocess " + (dir / "missing.nrrd").string() + " --out " + out.string(), out, "missing.nrrd");
  expectCleanFailure("preprocess angio:abc --out " + out.string(), out, "angio:abc");
  expectCleanFailure("preprocess angio:32 --brick 2 --out " + out.string(), out, "--brick");
  expectCleanFailure("preprocess angio:32 --out " + (dir / "no-such-dir" / "x.vrs").string(),
                     dir / "no-such-dir" / "x.vrs", "no-such-dir");
}

TEST(CliPreprocess, InspectRejectsCorruptStore) {
  ScratchDir dir("cli-corrupt");
  const auto store = dir / "s.vrs";
  ASSERT_EQ(runVolroam("preprocess marschner-lobb:24 --brick 8 --out " + store.string()).exit_code, 0);
  std::filesystem::resize_file(store, std::filesystem::file_size(store) - 10);
  const auto r = runVolroam("inspect " + store.string());
  EXPECT_NE(r.exit_code, 0);
  EXPECT_EQ(lineCount(r.output), 1) << r.output;
  EXPECT_NE(r.output.find("truncated"), std::string::npos) << r.output;
}

// Killed in the middle (SIGKILL: no cleanup runs), the run leaves only a partial OUT.tmp-PID that
// does not open as a store; the restarted run removes it and writes a complete store.
TEST(CliPreprocess, KilledRunLeavesNothingThatLooksCompleteAndARestartFinishes) {
  ScratchDir dir("cli-kill");
  const auto store = dir / "angio.vrs";
  const pid_t pid = ::fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    const int null = ::open("/dev/null", O_WRONLY);
    ::dup2(null, 1);
    ::dup2(null, 2);
    ::execl(VOLROAM_BINARY, VOLROAM_BINARY, "preprocess", "angio:192", "--brick", "16", "--out", store.c_str(),
            static_cast<char*>(nullptr));
    ::_exit(127);
  }
  const std::filesystem::path temp = store.string() + ".tmp-" + std::to_string(pid);
  std::error_code ec;
  for (int i = 0; i < 20000 && !(std::filesystem::exists(temp) && std::filesystem::file_size(temp, ec) > 0); ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  ::kill(pid, SIGKILL);
  int status = 0;
  ::waitpid(pid, &status, 0);
  ASSERT_TRUE(WIFSIGNALED(status)) << "the run finished before it could be killed";
  EXPECT_FALSE(std::filesystem::exists(store));
  ASSERT_TRUE(std::filesystem::exists(temp));
  const auto partial = BrickStore::open(temp);
  ASSERT_FALSE(partial.ok());
  EXPECT_NE(partial.error().message.find("not a brick store"), std::string::npos) << partial.error().message;

  const auto r = runVolroam("preprocess angio:192 --brick 16 --out " + store.string());
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("removed 1 partial output"), std::string::npos) << r.output;
  EXPECT_FALSE(std::filesystem::exists(temp));
  const auto done = BrickStore::open(store);
  ASSERT_TRUE(done.ok()) << done.error().message;
  for (const auto& e : std::filesystem::directory_iterator(dir.path()))
    EXPECT_EQ(e.path().filename().string().find(".tmp-"), std::string::npos) << e.path();
}

// `bench preprocess` builds each store in a child process (runInChild) and reports the child's
// stats and its own peak RSS; the child's failure reaches the user as its one line.
TEST(CliBenchPreprocess, ReportsTheChildsBuildAndPeakRss) {
  ScratchDir dir("bench-preprocess");
  const auto json_path = dir / "bench.json";
  const auto r = runVolroam("bench preprocess --sizes 32 --generator angio --dir " + dir.path().string() +
                            " --json " + json_path.string());
  ASSERT_EQ(r.exit_code, 0) << r.output;
  std::ifstream in(json_path);
  const nlohmann::json j = nlohmann::json::parse(in);
  ASSERT_EQ(j.at("cases").size(), 1u) << j.dump(1);
  const nlohmann::json& c = j["cases"][0];
  EXPECT_EQ(c.at("input_bytes").get<std::uint64_t>(), std::uint64_t(32) * 32 * 32 * sizeof(Scalar));
  EXPECT_GT(c.at("store_bytes").get<std::uint64_t>(), 0u);
  EXPECT_GT(c.at("nodes").get<std::uint64_t>(), 0u);
  EXPECT_GT(c.at("peak_rss_mib").get<double>(), 0.0);
  for (const auto& e : std::filesystem::directory_iterator(dir.path()))
    EXPECT_EQ(e.path().extension(), ".json") << "the temporary store should be gone: " << e.path();
}

TEST(CliBenchPreprocess, TheChildsErrorIsOneLineAndTheExitNonZero) {
  ScratchDir dir("bench-preprocess-bad");
  const auto r = runVolroam("bench preprocess --sizes 0 --generator angio --dir " + dir.path().string());
  EXPECT_NE(r.exit_code, 0) << r.output;
  std::string last = r.output.substr(0, r.output.size() - 1);
  last = last.substr(last.rfind('\n') + 1);
  EXPECT_NE(last.find("angio:0: size must be an integer"), std::string::npos) << r.output;
  EXPECT_EQ(last.find("angio:0: angio:0"), std::string::npos) << "the input named twice: " << r.output;
  EXPECT_EQ(r.output.find("benchmark child"), std::string::npos) << "the child ran and reported: " << r.output;
  EXPECT_TRUE(std::filesystem::is_empty(dir.path())) << r.output;
}

}  // namespace
}  // namespace volroam
