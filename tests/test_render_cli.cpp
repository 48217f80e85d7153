// `volroam render`: a stereo PNG of twice the eye width, dE against the reference on request,
// and one clear line with a non-zero exit for bad input.
#include <gtest/gtest.h>

#include <algorithm>
#include <fstream>

#include "renderer/context.h"
#include "tests/test_support.h"

namespace volroam {
namespace {

bool haveVulkan(std::string* why) {
  auto ctx = Context::create({.print_device = false});
  if (!ctx) *why = ctx.error().message;
  return ctx.ok();
}

// Width and height from a PNG's IHDR chunk.
std::pair<std::uint32_t, std::uint32_t> pngSize(const std::filesystem::path& path) {
  std::ifstream f(path, std::ios::binary);
  unsigned char b[24] = {};
  f.read(reinterpret_cast<char*>(b), 24);
  const auto be = [&](int o) { return (std::uint32_t(b[o]) << 24) | (b[o + 1] << 16) | (b[o + 2] << 8) | b[o + 3]; };
  return {be(16), be(20)};
}

std::string tf() { return std::string(VOLROAM_SOURCE_DIR) + "/scenes/tf/head.json"; }

TEST(RenderCli, WritesAStereoPngAndComparesWithTheReference) {
  std::string why;
  if (!haveVulkan(&why)) GTEST_SKIP() << "no Vulkan device: " << why;
  test::ScratchDir dir("render-cli");
  const auto out = dir / "frame.png", heat = dir / "dE.png";
  const auto r = test::runVolroam("render head:64 --tf " + tf() + " --pose 0,0.1,1.1,0,0,0,1 --size 48x40 --budget 16 --uploads 8 --out " +
                                  out.string() + " --compare-reference --heatmap " + heat.string() + " --validation --cache " +
                                  dir.path().string());
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_EQ(pngSize(out), std::make_pair(96u, 40u));
  EXPECT_EQ(pngSize(heat), std::make_pair(96u, 40u));
  EXPECT_NE(r.output.find("dE vs reference"), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find("validation error"), std::string::npos) << r.output;
  EXPECT_FALSE(std::filesystem::exists(out.string() + ".tmp"));
}

void expectOneLineError(const std::string& args, const std::string& needle) {
  test::ScratchDir dir("render-cli-bad");
  const auto r = test::runVolroam("render head:16 --tf " + tf() + " --out " + (dir / "x.png").string() + " --cache " +
                                  dir.path().string() + " " + args);
  EXPECT_NE(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find(needle), std::string::npos) << "wanted '" << needle << "' in: " << r.output;
  EXPECT_EQ(std::count(r.output.begin(), r.output.end(), '\n'), 1) << r.output;
  EXPECT_FALSE(std::filesystem::exists(dir / "x.png"));
}

TEST(RenderCli, BadInputIsOneClearLine) {
  expectOneLineError("--pose 1,2,3", "has 3 numbers");
  expectOneLineError("--pose 0,0,1,0,0,0,0", "quaternion is zero");
  expectOneLineError("--pose 0,0,1,a,0,0,1", "bad number");
  expectOneLineError("--size 64", "--size");
  expectOneLineError("--size 64x2", "--size");
  expectOneLineError("--sampling fast", "--sampling");
  expectOneLineError("--classification pre", "--classification");
  test::ScratchDir dir("render-cli-tf");
  const auto r = test::runVolroam("render head:16 --tf " + (dir / "missing.json").string() + " --out " +
                                  (dir / "x.png").string());
  EXPECT_NE(r.exit_code, 0);
  EXPECT_EQ(std::count(r.output.begin(), r.output.end(), '\n'), 1) << r.output;
}

}  // namespace
}  // namespace volroam
