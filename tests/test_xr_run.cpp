// `volroam run` and the live pieces end to end. Without a runtime and a display (CI): auto falls
// back to a headless replay and says so; xr and desktop modes fail in one line. With a display
// (Xvfb) the window shows, resizes and closes, and desktop mode runs and records; with an OpenXR
// runtime (Monado headless, docs/BENCHMARKS.md) an XR session reaches FOCUSED, submits frames
// (colour and depth copied into sRGB or UNORM swapchains on the GPU) without validation errors and
// records a head path that replays. Tests that need a display or a runtime skip, saying why.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdlib>
#include <fstream>
#include <iterator>
#include <sys/wait.h>
#include <optional>

#include <nlohmann/json.hpp>

#include "tests/test_support.h"
#include "xr/desktop_window.h"
#include "xr/head_path.h"
#include "xr/openxr_session.h"

namespace volroam {
namespace {

using test::runVolroam;
using test::ScratchDir;

// Sets (or, with nullopt, removes) an environment variable for the scope; child processes see it.
class ScopedEnv {
 public:
  ScopedEnv(const char* name, std::optional<std::string> value) : name_(name) {
    if (const char* old = std::getenv(name)) old_ = old;
    if (value) setenv(name, value->c_str(), 1);
    else unsetenv(name);
  }
  ~ScopedEnv() {
    if (old_) setenv(name_, old_->c_str(), 1);
    else unsetenv(name_);
  }
  ScopedEnv(const ScopedEnv&) = delete;
  ScopedEnv& operator=(const ScopedEnv&) = delete;

 private:
  const char* name_;
  std::optional<std::string> old_;
};

void writeScene(const ScratchDir& dir) {
  std::ofstream path(dir / "p.path");
  path << "volroam-head-path 1\n";
  for (int i = 0; i < 6; ++i) path << i / 30.0 << " " << 0.02 * i << " 0 1.2 0 0 0 1\n";
  nlohmann::json scene = {
      {"volume", {{"input", "head:64"}, {"cache", (dir / "head.vrs").string()}}},
      {"tf", std::string(VOLROAM_SOURCE_DIR) + "/scenes/tf/head.json"},
      {"budgets", {{"bricks", 20}, {"uploads", 8}, {"frame_ms", 1000}}},
      {"render", {{"size", "32x32"}, {"sampling", "constant"}, {"classification", "post"}}},
      {"head_path", "p.path"}};
  std::ofstream(dir / "s.json") << scene.dump(2);
}

bool hasDisplay() {
  const char* d = std::getenv("DISPLAY");
  return d && *d;
}

std::size_t count(const std::string& text, const std::string& what) {
  std::size_t n = 0;
  for (std::size_t at = text.find(what); at != std::string::npos; at = text.find(what, at + 1)) ++n;
  return n;
}

TEST(RunCli, AutoWithoutRuntimeOrDisplayReplaysHeadlessAndSaysWhatItFound) {
  ScratchDir dir("run-auto");
  writeScene(dir);
  const ScopedEnv runtime("XR_RUNTIME_JSON", (dir / "no-such-runtime.json").string());
  const ScopedEnv display("DISPLAY", std::nullopt);
  const ScopedEnv wayland("WAYLAND_DISPLAY", std::nullopt);
  const auto r = runVolroam("run " + (dir / "s.json").string() + " --stats " + (dir / "stats.csv").string());
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("no OpenXR runtime"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("no desktop display"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("replaying the scene's head path headless"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("headless replay: 6 frames"), std::string::npos) << r.output;
  std::ifstream csv(dir / "stats.csv");
  std::size_t lines = 0;
  for (std::string l; std::getline(csv, l);) ++lines;
  EXPECT_EQ(lines, 7u) << "header + 6 frames";
}

TEST(RunCli, XrModeWithoutRuntimeFailsInOneLine) {
  ScratchDir dir("run-xr-none");
  writeScene(dir);
  const ScopedEnv runtime("XR_RUNTIME_JSON", (dir / "no-such-runtime.json").string());
  const auto r = runVolroam("run " + (dir / "s.json").string() + " --mode xr");
  EXPECT_EQ(r.exit_code, 1) << r.output;
  EXPECT_EQ(count(r.output, "volroam:"), 1u) << r.output;
  EXPECT_NE(r.output.find("volroam: OpenXR: no OpenXR runtime (XR_ERROR_RUNTIME_UNAVAILABLE)"), std::string::npos)
      << r.output;
}

TEST(RunCli, DesktopModeWithoutDisplayFailsInOneLine) {
  ScratchDir dir("run-desktop-none");
  writeScene(dir);
  const ScopedEnv display("DISPLAY", std::nullopt);
  const ScopedEnv wayland("WAYLAND_DISPLAY", std::nullopt);
  const auto r = runVolroam("run " + (dir / "s.json").string() + " --mode desktop");
  EXPECT_EQ(r.exit_code, 1) << r.output;
  EXPECT_NE(r.output.find("volroam: desktop: no desktop display"), std::string::npos) << r.output;
}

// The live modes stream as replay does: `run --stream` builds the RAM cache the atlas uploads
// from (the loader's reads show in stats.csv and the summary line); a bad mode or budget fails in
// one line before any session is tried.
TEST(RunCli, StreamFlagsBuildTheRamCacheTheFrameLoopUses) {
  ScratchDir dir("run-stream");
  writeScene(dir);
  const ScopedEnv runtime("XR_RUNTIME_JSON", (dir / "no-such-runtime.json").string());
  const ScopedEnv display("DISPLAY", std::nullopt);
  const ScopedEnv wayland("WAYLAND_DISPLAY", std::nullopt);
  for (const std::string mode : {"extended", "lru"}) {
    const auto stats = dir / (mode + ".csv");
    // extended with the default read budget (auto), lru with a fixed one
    const std::string reads = mode == "lru" ? " --stream-reads 8" : "";
    // N+ = 32: the start-up read holds the two coarse levels (at most N+ / 2 bricks), the loader
    // reads the finest level (16 visible bricks) as the frames go.
    const auto r = runVolroam("run " + (dir / "s.json").string() + " --stream " + mode + " --ram-bricks 32" + reads +
                              " --stats " + stats.string());
    ASSERT_EQ(r.exit_code, 0) << r.output;
    EXPECT_NE(r.output.find("headless replay: stream " + mode + ": "), std::string::npos) << r.output;
    EXPECT_NE(r.output.find(std::string("(read budget ") + (mode == "lru" ? "8" : "auto") + ": "), std::string::npos)
        << r.output;
    std::ifstream csv(stats);
    std::string header;
    ASSERT_TRUE(std::getline(csv, header));
    std::vector<std::string> names;
    for (std::size_t at = 0; at <= header.size();) {
      const std::size_t comma = std::min(header.find(',', at), header.size());
      names.push_back(header.substr(at, comma - at));
      at = comma + 1;
    }
    const auto column = std::find(names.begin(), names.end(), "bricks_read") - names.begin();
    ASSERT_LT(std::size_t(column), names.size()) << header;
    std::size_t read = 0, frames = 0;
    for (std::string line; std::getline(csv, line); ++frames) {
      std::size_t at = 0;
      for (long c = 0; c < column; ++c) at = line.find(',', at) + 1;
      read += std::stoul(line.substr(at));
    }
    EXPECT_EQ(frames, 6u);
    EXPECT_GT(read, 0u) << "the loader read bricks for the frame loop";
    EXPECT_NE(r.output.find(std::to_string(read) + " bricks read by the loader"), std::string::npos) << r.output;
    EXPECT_NE(r.output.find("bricks read before the first frame (--stream-startup N)"), std::string::npos) << r.output;
    EXPECT_EQ(r.output.find(": 1 bricks read before the first frame"), std::string::npos)
        << "the default start-up read holds levels below the root:\n" << r.output;
  }
  {  // --stream-startup 0: the root only before the first frame
    const auto r = runVolroam("run " + (dir / "s.json").string() + " --stream extended --ram-bricks 32 --stream-startup 0");
    ASSERT_EQ(r.exit_code, 0) << r.output;
    EXPECT_NE(r.output.find(": 1 bricks read before the first frame (--stream-startup 0)"), std::string::npos) << r.output;
  }
  for (const std::string bad : {"-1", "all", "12x"}) {
    const auto r = runVolroam("run " + (dir / "s.json").string() + " --stream extended --stream-startup " + bad);
    EXPECT_NE(r.exit_code, 0) << bad;
    EXPECT_NE(r.output.find("--stream-startup"), std::string::npos) << r.output;
    EXPECT_NE(r.output.find("\"" + bad + "\": expected N"), std::string::npos) << r.output;
    EXPECT_EQ(std::count(r.output.begin(), r.output.end(), '\n'), 1) << "one line:\n" << r.output;
  }
  auto r = runVolroam("run " + (dir / "s.json").string() + " --stream fifo");
  EXPECT_NE(r.exit_code, 0);
  EXPECT_NE(r.output.find("--stream"), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find("OpenXR"), std::string::npos) << "refused before any session:\n" << r.output;
  r = runVolroam("run " + (dir / "s.json").string() + " --stream lru --ram-bricks 10");
  EXPECT_NE(r.exit_code, 0);
  EXPECT_NE(r.output.find("too small"), std::string::npos) << r.output;
  for (const std::string bad : {"4", "fast", "16k"}) {  // a read budget is auto or at least one sibling group
    r = runVolroam("run " + (dir / "s.json").string() + " --stream extended --stream-reads " + bad);
    EXPECT_NE(r.exit_code, 0) << bad;
    EXPECT_NE(r.output.find("--stream-reads"), std::string::npos) << r.output;
    EXPECT_NE(r.output.find("\"" + bad + "\": expected auto or a number"), std::string::npos) << r.output;
    EXPECT_EQ(std::count(r.output.begin(), r.output.end(), '\n'), 1) << "one line:\n" << r.output;
  }
}

TEST(DesktopWindow, ShowsScalesOnResizeAndCloses) {
  if (!hasDisplay()) GTEST_SKIP() << "no display (DISPLAY unset): run under xvfb-run to test the window";
  auto window = xr::DesktopWindow::create("volroam test", 64, 32);
  if (!window) GTEST_SKIP() << window.error().message;
  // 4x2 image: left half red, right half blue (sRGB bytes).
  std::vector<std::uint8_t> image(4 * 2 * 4, 255);
  for (int y = 0; y < 2; ++y)
    for (int x = 0; x < 4; ++x) {
      std::uint8_t* p = &image[(y * 4 + x) * 4];
      p[0] = x < 2 ? 255 : 0;
      p[1] = 0;
      p[2] = x < 2 ? 0 : 255;
    }
  auto pixelAt = [](const std::vector<std::uint8_t>& px, int w, int x, int y) { return &px[(std::size_t(y) * w + x) * 4]; };
  (*window)->captureFrames(true);
  (*window)->show(image.data(), 4, 2);
  auto [w, h] = (*window)->framebufferSize();
  auto px = (*window)->capturedPixels();
  ASSERT_EQ(px.size(), std::size_t(w) * h * 4);
  EXPECT_EQ(pixelAt(px, w, w / 4, h / 2)[0], 255) << "left quarter red";
  EXPECT_EQ(pixelAt(px, w, 3 * w / 4, h / 2)[2], 255) << "right quarter blue";
  // Taller window: the image keeps its aspect, centred, black bars above and below.
  (*window)->resize(64, 96);
  (*window)->poll();
  (*window)->show(image.data(), 4, 2);
  std::tie(w, h) = (*window)->framebufferSize();
  EXPECT_EQ(h, 96);
  EXPECT_EQ((*window)->resizes(), 1u);
  px = (*window)->capturedPixels();
  EXPECT_EQ(pixelAt(px, w, w / 4, 4)[0], 0) << "bar above the image";
  EXPECT_EQ(pixelAt(px, w, w / 4, h / 2)[0], 255) << "image in the middle";
  EXPECT_FALSE((*window)->closed());
  (*window)->requestClose();
  EXPECT_TRUE((*window)->closed());
}

TEST(RunCli, DesktopModeRunsRecordsAndTheRecordingReplays) {
  if (!hasDisplay()) GTEST_SKIP() << "no display (DISPLAY unset): run under xvfb-run to test desktop mode";
  ScratchDir dir("run-desktop");
  writeScene(dir);
  const auto rec = dir / "rec.path";
  const auto r = runVolroam("run " + (dir / "s.json").string() + " --mode desktop --frames 8 --record " + rec.string());
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("desktop: 8 frames"), std::string::npos) << r.output;
  auto path = xr::loadHeadPath(rec);
  ASSERT_TRUE(path) << path.error().message;
  EXPECT_EQ(path->frames.size(), 8u);
  const auto replay = runVolroam("replay " + (dir / "s.json").string() + " --path " + rec.string() + " --no-png --out " +
                                 (dir / "out").string());
  EXPECT_EQ(replay.exit_code, 0) << replay.output;
}

TEST(RunCli, InterruptEndsADesktopRunCleanlyAndKeepsTheRecording) {
  if (!hasDisplay()) GTEST_SKIP() << "no display (DISPLAY unset): run under xvfb-run to test desktop mode";
  ScratchDir dir("run-interrupt");
  writeScene(dir);
  const auto rec = dir / "rec.path";
  const auto out = dir / "out.txt";
  // No --frames: the run lasts until the window closes or the signal comes.
  const std::string cmd = "timeout --preserve-status -s INT 3 " + std::string(VOLROAM_BINARY) + " run " + (dir / "s.json").string() +
                          " --mode desktop --record " + rec.string() + " > " + out.string() + " 2>&1";
  const int status = std::system(cmd.c_str());
  std::ifstream in(out);
  const std::string output((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  ASSERT_TRUE(WIFEXITED(status)) << output;
  EXPECT_EQ(WEXITSTATUS(status), 0) << output;
  EXPECT_NE(output.find("desktop: interrupted, stopped cleanly"), std::string::npos) << output;
  auto path = xr::loadHeadPath(rec);
  ASSERT_TRUE(path) << path.error().message;
  EXPECT_GT(path->frames.size(), 0u);
  EXPECT_NE(output.find("recorded " + std::to_string(path->frames.size()) + " frames"), std::string::npos) << output;
}

// An OpenXR runtime must be installed or named by XR_RUNTIME_JSON; Monado's null compositor and
// simulated headset (XRT_COMPOSITOR_NULL=true SIMULATED_ENABLE=true) run headless.
TEST(RunCli, XrModeOnARuntimeReachesFocusedSubmitsFramesAndRecords) {
  {
    auto probe = xr::OpenXrSession::create({.log = [](const std::string&) {}});
    if (!probe) GTEST_SKIP() << "no OpenXR session possible here: " << probe.error().message;
  }
  ScratchDir dir("run-xr");
  writeScene(dir);
  const auto rec = dir / "rec.path";
  const auto r = runVolroam("run " + (dir / "s.json").string() + " --mode xr --mirror none --frames 12 --validation --record " +
                            rec.string());
  ASSERT_EQ(r.exit_code, 0) << r.output;  // a validation error fails the run
  for (const char* state : {"session READY", "session FOCUSED", "session STOPPING", "session EXITING"})
    EXPECT_NE(r.output.find(state), std::string::npos) << state << "\n" << r.output;
  EXPECT_NE(r.output.find("xr: 12 frames"), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find(" 0 frames submitted"), std::string::npos) << r.output;
  auto path = xr::loadHeadPath(rec);
  ASSERT_TRUE(path) << path.error().message;
  EXPECT_EQ(path->frames.size(), 12u);
  ASSERT_TRUE(path->frames[0].eyes);
}

// The frame goes into the swapchains on the GPU (renderer/present_pass.h) for the formats a
// runtime may offer: here Monado's UNORM colour swapchain (the compositor takes it as linear, so
// the display-referred frame is decoded once), with the depth layer, under validation.
TEST(RunCli, XrModeIntoUnormSwapchainsWithDepthHasNoValidationErrors) {
  {
    auto probe = xr::OpenXrSession::create({.log = [](const std::string&) {}});
    if (!probe) GTEST_SKIP() << "no OpenXR session possible here: " << probe.error().message;
  }
  ScratchDir dir("run-xr-unorm");
  writeScene(dir);
  const auto r = runVolroam("run " + (dir / "s.json").string() +
                            " --mode xr --mirror none --frames 6 --validation --swapchain unorm");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("_UNORM"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("with depth D32_SFLOAT"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("xr: 6 frames"), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find(" 0 frames submitted"), std::string::npos) << r.output;
}

}  // namespace
}  // namespace volroam
