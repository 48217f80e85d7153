// The ray caster on lavapipe (issue 5): seams, error against the reference as N grows, early
// ray termination bounds, adaptive sampling, eyes inside / at corners / on faces / at the near
// plane, mixed-level cuts, a transparent TF, the atlas under a moving cut, and no validation
// errors in any of it. Images are small (64..96 pixels per eye, volumes 64^3..96^3); reference
// images are rendered by the reference renderer at test time, none are stored. On failure the
// actual, expected and dE images are written to $TMPDIR/volroam-render-failures.
#include <gtest/gtest.h>

#include <cmath>
#include <condition_variable>
#include <filesystem>
#include <map>
#include <random>
#include <memory>
#include <mutex>
#include <set>
#include <string>
#include <thread>
#include <tuple>
#include <vector>

#include "renderer/context.h"
#include "renderer/cut_session.h"
#include "renderer/empty_space.h"
#include "renderer/image_metric.h"
#include "renderer/ray_caster.h"
#include "shaders/gpu_shared.h"
#include "tests/gpu_test_support.h"
#include "tests/test_support.h"
#include "volume/brick_builder.h"
#include "volume/volume_source.h"
#include "volume/brick_store.h"
#include "volume/transfer_function.h"

namespace volroam::test {
namespace {

struct RenderScene {
  std::unique_ptr<BrickStore> store;
  TransferFunction tf;
};


const RenderScene& scene(const std::string& spec, const std::string& tf_name) {
  static ScratchDir dir("render-stores");
  static std::map<std::string, RenderScene> scenes;
  const std::string key = spec + "|" + tf_name;
  auto it = scenes.find(key);
  if (it != scenes.end()) return it->second;
  std::string file = spec;
  for (char& c : file)
    if (c == ':') c = '-';
  return scenes.emplace(key, RenderScene{phantomStore(spec, dir / (file + ".vrs")), sceneTf(tf_name)}).first->second;
}

// A scene whose TF is made by the test (key names it in the cache).
const RenderScene& sceneWithTf(const std::string& spec, const std::string& key, const TransferFunction& tf) {
  static std::map<std::string, RenderScene> scenes;
  auto it = scenes.find(key);
  if (it != scenes.end()) return it->second;
  const RenderScene& base = scene(spec, "head.json");  // builds the store once
  auto store = BrickStore::open(base.store->path());
  VR_CHECK(store.ok(), "test store reopens");
  return scenes.emplace(key, RenderScene{std::move(store).value(), tf}).first->second;
}

// Base fixture: skips without Vulkan, fails on any validation error during the test.
class RenderTest : public GpuTest {
 protected:
  // `box_worker` false: the occupied boxes are computed as bricks are staged (AtlasOptions::
  // summary_worker), so that a frame's sample count does not depend on when the worker finishes.
  std::unique_ptr<Renderer> makeRenderer(const RenderScene& s, std::uint32_t size,
                                         std::uint32_t max_bricks, std::uint32_t max_uploads,
                                         bool preint = false, bool box_worker = true,
                                         std::size_t empty_box_worker_cells = RendererOptions{}.empty_box_worker_cells);
  StereoImage draw(Renderer& r, std::span<const std::uint32_t> cut, const Pose& pose,
                   const RayCastSettings& settings, FrameStats* stats = nullptr);
  StereoImage drawPlain(Renderer& r, const Pose& pose, const RayCastSettings& settings,
                        FrameStats* stats = nullptr);
  // Writes actual, expected and the dE heat map under the build's temp dir (on failure only).
  void writeArtefacts(const std::string& name, const StereoImage& actual, const StereoImage& expected);
  // One frame drawn with a speed-up on (as `settings` has it, asserted) and off (`flag` cleared),
  // with both frames' counts printed under `what`: what the tests of the speed-ups compare.
  struct OnAndOff {
    StereoImage on, off;
    FrameStats on_stats, off_stats;
    double worst = 0.0;  // the largest channel change between the two
  };
  OnAndOff drawOnAndOff(Renderer& r, std::span<const std::uint32_t> cut, const Pose& pose,
                        const RayCastSettings& settings, bool RayCastSettings::*flag, const std::string& what);
};

std::unique_ptr<Renderer> RenderTest::makeRenderer(const RenderScene& s, std::uint32_t size,
                                                   std::uint32_t max_bricks, std::uint32_t max_uploads,
                                                   bool preint, bool box_worker, std::size_t empty_box_worker_cells) {
  RendererOptions o{.width = size, .height = size,
                    .atlas = {.max_bricks = max_bricks, .max_uploads = max_uploads, .summary_worker = box_worker},
                    .plain_volume = true, .preintegration = preint, .preint_n = 256,
                    .empty_box_worker_cells = empty_box_worker_cells};
  auto r = Renderer::create(*ctx_, *s.store, s.tf, o);
  VR_CHECK(r.ok(), "renderer for a test");
  return std::move(r).value();
}

StereoImage RenderTest::draw(Renderer& r, std::span<const std::uint32_t> cut, const Pose& pose,
                             const RayCastSettings& settings, FrameStats* stats) {
  const auto& o = r.options();
  auto result = r.render({.cut = cut, .view = stereoView(pose, double(o.width) / o.height),
                          .settings = settings, .readback = true});
  VR_CHECK(result.ok(), "test frame");
  if (stats) *stats = result->stats;
  return *result->image;
}

StereoImage RenderTest::drawPlain(Renderer& r, const Pose& pose, const RayCastSettings& settings,
                                  FrameStats* stats) {
  const auto& o = r.options();
  auto result = r.render({.cut = {}, .view = stereoView(pose, double(o.width) / o.height), .settings = settings,
                          .plain = true, .readback = true});
  VR_CHECK(result.ok(), "test plain frame");
  if (stats) *stats = result->stats;
  return *result->image;
}

void RenderTest::writeArtefacts(const std::string& name, const StereoImage& actual,
                                const StereoImage& expected) {
  const auto dir = std::filesystem::temp_directory_path() / "volroam-render-failures";
  std::filesystem::create_directories(dir);
  (void)writeStereoPng(actual, dir / (name + "-actual.png"));
  (void)writeStereoPng(expected, dir / (name + "-expected.png"));
  (void)writeHeatMapPng(compareImages(actual, expected), actual.width, actual.height, 20.0,
                        dir / (name + "-dE.png"));
  std::fprintf(stderr, "render test artefacts in %s/%s-*.png\n", dir.c_str(), name.c_str());
}

Pose frontPose(double distance = 1.3) {
  const glm::dquat tilt = glm::angleAxis(0.15, glm::normalize(glm::dvec3(1.0, 1.0, 0.0)));
  return {tilt * glm::dvec3(0.0, 0.0, distance), tilt};
}

double meanAlpha(const StereoImage& image) {
  double sum = 0.0;
  for (std::size_t i = 3; i < image.rgba.size(); i += 4) sum += static_cast<double>(image.rgba[i]);
  return sum / static_cast<double>(image.rgba.size() / 4);
}

RenderTest::OnAndOff RenderTest::drawOnAndOff(Renderer& r, std::span<const std::uint32_t> cut, const Pose& pose,
                                              const RayCastSettings& settings, bool RayCastSettings::*flag,
                                              const std::string& what) {
  EXPECT_TRUE(settings.*flag) << what;
  RayCastSettings off = settings;
  off.*flag = false;
  OnAndOff d;
  d.on = draw(r, cut, pose, settings, &d.on_stats);
  d.off = draw(r, cut, pose, off, &d.off_stats);
  d.worst = maxChannelDifference(d.on, d.off);
  const auto n = [](std::uint64_t v) { return static_cast<unsigned long long>(v); };
  std::printf("%-28s max channel change %.2g, samples %llu / %llu, SIMD passes %llu / %llu, entry passes %llu / %llu\n",
              what.c_str(), d.worst, n(d.on_stats.samples), n(d.off_stats.samples), n(d.on_stats.simd_passes),
              n(d.off_stats.simd_passes), n(d.on_stats.simd_entry_passes), n(d.off_stats.simd_entry_passes));
  EXPECT_GT(meanAlpha(d.off), 0.01) << what;
  return d;
}

// Stages `cut` and waits for the worker's occupied boxes, so that every later frame of the cut has
// them all (its samples then do not depend on the worker's timing).
void settleOccupiedBoxes(Renderer& r, std::span<const std::uint32_t> cut) {
  auto frame = r.render({.cut = cut, .view = stereoView(Pose{}, 1.0)});
  VR_CHECK(frame.ok(), "settling frame");
  r.atlas().waitForSummaries();
}

RayCastSettings constantStep(float step, float ert = kNoEarlyTermination) {
  return {.sampling = SamplingMode::Constant, .base_step = step, .ert_threshold = ert};
}

std::vector<std::uint32_t> finestCut(const RenderScene& s, const CutTree& tree) {
  return levelCut(s.store->layout(), tree, s.store->layout().finest());
}

CutTree treeOf(const RenderScene& s) {
  return CutTree::fromLayout(s.store->layout(), s.store->distortions(s.tf), s.store->transparency(s.tf));
}

void printDiff(const char* what, const ImageDifference& d) {
  std::printf("%-40s dE mean %.3f  p95 %.3f  max %.3f\n", what, d.mean, d.p95, d.max);
}

// The messenger really counts: an invalid create-info (a zero-sized buffer, VUID
// VkBufferCreateInfo-size-00912) on a context of its own must raise the count the fixture checks.
TEST_F(RenderTest, ValidationErrorsAreCounted) {
  auto own = Context::create({.validation = true, .print_device = false});
  ASSERT_TRUE(own.ok()) << own.error().message;
  const std::uint32_t before = (*own)->validationErrors();
  VkBufferCreateInfo info{};
  info.sType = VK_STRUCTURE_TYPE_BUFFER_CREATE_INFO;
  info.size = 0;
  info.usage = VK_BUFFER_USAGE_STORAGE_BUFFER_BIT;
  VkBuffer buffer = VK_NULL_HANDLE;
  std::fprintf(stderr, "(the next validation error is expected)\n");
  if (vkCreateBuffer((*own)->device(), &info, nullptr, &buffer) == VK_SUCCESS && buffer != VK_NULL_HANDLE)
    vkDestroyBuffer((*own)->device(), buffer, nullptr);
  EXPECT_GT((*own)->validationErrors(), before);
  EXPECT_FALSE((*own)->validationMessages().empty());
}

TEST_F(RenderTest, ContextPicksADeviceWithValidation) {
  EXPECT_TRUE(ctx_->validationEnabled());
  EXPECT_FALSE(ctx_->deviceDescription().empty());
  EXPECT_GT(ctx_->timestampPeriodNs(), 0.0);
}

// The finest level as bricks against the same volume as one texture, same step: any seam at a
// brick boundary (apron, page table, segment clipping) would show as a line of large dE.
TEST_F(RenderTest, FinestLevelCutRendersLikeThePlainVolume) {
  const RenderScene& s = scene("head:64", "head.json");
  const CutTree tree = treeOf(s);
  const auto cut = finestCut(s, tree);
  auto r = makeRenderer(s, 64, static_cast<std::uint32_t>(cut.size()), static_cast<std::uint32_t>(cut.size()));
  for (const Pose& pose : {frontPose(), Pose{{0.35, 0.1, 1.0}, glm::angleAxis(0.3, glm::dvec3(0, 1, 0))}}) {
    const StereoImage bricked = draw(*r, cut, pose, constantStep(0.25f));
    const StereoImage plain = drawPlain(*r, pose, constantStep(0.25f));
    const ImageDifference d = compareImages(bricked, plain);
    printDiff("finest cut vs plain", d);
    EXPECT_GT(meanAlpha(plain), 0.05) << "the view should see the volume";
    EXPECT_LT(d.mean, 0.1);
    EXPECT_LT(d.max, 2.5);  // measured 1.3: sample phases differ where segments restart
    if (HasFailure()) writeArtefacts("finest-vs-plain", bricked, plain);
  }
}

// A TF that is transparent everywhere: every node transparent, the cut empty, the image exactly
// the black background (no noise from skipped or half-sampled bricks).
TEST_F(RenderTest, TransparentTfGivesACleanBackground) {
  const RenderScene& s = scene("head:64", "head.json");
  auto tf = TransferFunction::create({{-2000.0, {1, 1, 1, 0}}, {4000.0, {1, 1, 1, 0}}});
  ASSERT_TRUE(tf.ok());
  CutSession session(*s.store, *tf, {.max_bricks = 64, .max_uploads = 64});
  session.step(frontPose());
  EXPECT_TRUE(session.cut().empty());
  auto renderer = Renderer::create(*ctx_, *s.store, *tf,
                                   {.width = 64, .height = 64, .atlas = {.max_bricks = 64, .max_uploads = 64},
                                    .plain_volume = true});
  ASSERT_TRUE(renderer.ok());
  for (bool plain : {false, true}) {
    const StereoImage img = plain ? drawPlain(**renderer, frontPose(), constantStep(0.5f))
                                  : draw(**renderer, session.cut(), frontPose(), constantStep(0.5f));
    for (float v : img.rgba) ASSERT_EQ(v, 0.0f) << (plain ? "plain" : "bricked");
  }
}


// Split-and-collapse run to convergence for a pose (at most 40 frames).
std::vector<std::uint32_t> convergedCut(const RenderScene& s, std::uint32_t n, const Pose& pose) {
  CutSession session(*s.store, s.tf, {.max_bricks = n, .max_uploads = n});
  for (int f = 0; f < 40; ++f) {
    const CutDelta d = session.step(pose);
    if (d.entered.empty() && d.left.empty() && f > 0) break;
  }
  return session.cut();
}

bool allFinite(const StereoImage& img) {
  for (float v : img.rgba)
    if (!std::isfinite(v)) return false;
  return true;
}

// The error against the reference falls as the brick budget N grows (each cut converged for
// the same pose), down to the finest level's own sampling error.
TEST_F(RenderTest, ErrorAgainstReferenceFallsAsNGrows) {
  const RenderScene& s = scene("head:96", "head.json");
  const Pose pose = frontPose(1.0);
  auto r = makeRenderer(s, 64, 64, 64);
  const StereoImage reference = drawPlain(*r, pose, referenceSettings());
  std::vector<double> errors;
  for (std::uint32_t n : {1u, 8u, 24u, 64u}) {
    const auto cut = convergedCut(s, n, pose);
    EXPECT_LE(cut.size(), n);
    const StereoImage img = draw(*r, cut, pose, constantStep(0.5f));
    const ImageDifference d = compareImages(img, reference);
    printDiff(("N = " + std::to_string(n) + " (" + std::to_string(cut.size()) + " bricks)").c_str(), d);
    errors.push_back(d.mean);
  }
  for (std::size_t i = 1; i < errors.size(); ++i) EXPECT_LE(errors[i], errors[i - 1] + 0.02) << i;
  EXPECT_LT(errors.back(), 0.5 * errors.front());
  EXPECT_LT(errors.back(), 0.3);
}

// Early ray termination at threshold T leaves at most (1 - T) of any channel uncomposited:
// what follows is attenuated by (1 - alpha) <= 1 - T and premultiplied colour is <= 1.
TEST_F(RenderTest, EarlyTerminationChangesNoPixelBeyondItsThreshold) {
  const RenderScene& s = scene("head:64", "head.json");
  const CutTree tree = treeOf(s);
  const auto cut = finestCut(s, tree);
  auto r = makeRenderer(s, 64, static_cast<std::uint32_t>(cut.size()), static_cast<std::uint32_t>(cut.size()));
  FrameStats full_stats, ert_stats;
  const StereoImage full = draw(*r, cut, frontPose(1.0), constantStep(0.5f), &full_stats);
  for (float threshold : {0.9f, 0.99f}) {
    const StereoImage ert = draw(*r, cut, frontPose(1.0), constantStep(0.5f, threshold), &ert_stats);
    const double worst = maxChannelDifference(full, ert);
    std::printf("ERT %.2f: max channel change %.5f, samples %llu of %llu\n", static_cast<double>(threshold), worst,
                static_cast<unsigned long long>(ert_stats.samples), static_cast<unsigned long long>(full_stats.samples));
    EXPECT_LE(worst, 1.0 - static_cast<double>(threshold) + 1e-4);
    EXPECT_LT(ert_stats.samples, full_stats.samples) << "the view must have opaque rays for ERT to matter";
  }
}

// Adaptive sampling against constant sampling at the base step, on a mixed-level cut.
TEST_F(RenderTest, AdaptiveSamplingStaysWithinAStatedDeltaEOfConstant) {
  const RenderScene& s = scene("head:96", "head.json");
  const Pose pose = frontPose(1.0);
  const auto cut = convergedCut(s, 24, pose);
  auto r = makeRenderer(s, 64, 24, 24);
  FrameStats constant_stats, stats;
  // Without the occupied-box clip (which only constant and LOD-adaptive sampling have, and which
  // leaves their images the same), so that the sample counts compare the methods' steps.
  RayCastSettings unclipped = constantStep(0.5f);
  unclipped.occupied_box_clip = false;
  const StereoImage constant = draw(*r, cut, pose, unclipped, &constant_stats);
  struct Case {
    SamplingMode mode;
    double max_mean_de;
  };
  for (const Case& c : {Case{SamplingMode::Lod, 0.3}, Case{SamplingMode::Opacity, 0.3},
                        Case{SamplingMode::LodOpacity, 0.3}}) {
    RayCastSettings a = unclipped;
    a.sampling = c.mode;
    a.h_min = 0.5f;
    a.h_max = 2.0f;
    const StereoImage img = draw(*r, cut, pose, a, &stats);
    const ImageDifference d = compareImages(img, constant);
    printDiff(samplingModeName(c.mode), d);
    std::printf("  samples %llu vs constant %llu\n", static_cast<unsigned long long>(stats.samples),
                static_cast<unsigned long long>(constant_stats.samples));
    EXPECT_LT(d.mean, c.max_mean_de) << samplingModeName(c.mode);
    EXPECT_LT(stats.samples, constant_stats.samples) << samplingModeName(c.mode);
  }
}

// The march keeps one step per segment for constant and LOD-adaptive sampling (the single loop
// that enters bricks between samples); opacity-adaptive sampling with h_min = h_max re-divides
// the rest of the segment at every sample, as the march did before for every mode. Same step,
// so the same samples up to rounding: the same count and no visible difference. The loop's
// counters are consistent: a subgroup pays its longest ray's passes for each of its lanes.
TEST_F(RenderTest, FixedStepMarchMatchesThePerSampleStepAndCountsItsPasses) {
  const RenderScene& s = scene("head:96", "head.json");
  const Pose pose = frontPose(1.0);
  const auto cut = convergedCut(s, 24, pose);
  auto r = makeRenderer(s, 64, 24, 24);
  struct Case {
    SamplingMode fixed, per_sample;
  };
  for (const Case& c : {Case{SamplingMode::Constant, SamplingMode::Opacity}, Case{SamplingMode::Lod, SamplingMode::LodOpacity}}) {
    std::uint64_t bricked_entries = 0;
    for (bool plain : {false, true}) {
      if (plain && c.fixed == SamplingMode::Lod) continue;  // one level: the same as constant
      RayCastSettings a = constantStep(0.5f), b = constantStep(0.5f);
      a.sampling = c.fixed;
      a.occupied_box_clip = false;  // the per-sample step has no clip: the same samples without it
      b.sampling = c.per_sample;
      b.h_min = b.h_max = 0.5f;
      FrameStats sa, sb;
      const StereoImage ia = plain ? drawPlain(*r, pose, a, &sa) : draw(*r, cut, pose, a, &sa);
      const StereoImage ib = plain ? drawPlain(*r, pose, b, &sb) : draw(*r, cut, pose, b, &sb);
      const ImageDifference d = compareImages(ia, ib);
      const std::string what = std::string(samplingModeName(c.fixed)) + (plain ? " plain" : " bricked");
      printDiff(what.c_str(), d);
      EXPECT_GT(meanAlpha(ia), 0.05) << what;
      EXPECT_EQ(sa.samples, sb.samples) << what;
      EXPECT_LT(d.max, 0.05) << what;
      ASSERT_GT(sa.subgroup_size, 0u);
      std::printf("  samples %llu, lane passes %llu, SIMD passes %llu x %u lanes: %.0f%% of the lanes busy\n",
                  static_cast<unsigned long long>(sa.samples), static_cast<unsigned long long>(sa.lane_passes),
                  static_cast<unsigned long long>(sa.simd_passes), sa.subgroup_size,
                  100.0 * static_cast<double>(sa.lane_passes) / (static_cast<double>(sa.simd_passes) * sa.subgroup_size));
      EXPECT_GE(sa.lane_passes, sa.samples) << what;
      EXPECT_GE(sa.lane_passes, sa.simd_passes) << what;
      EXPECT_LE(sa.lane_passes, sa.simd_passes * sa.subgroup_size) << what;
      // Entry passes are a part of the SIMD passes; the plain texture is entered once per ray,
      // the cut once per brick, so the bricked frame of the same view pays more of them.
      EXPECT_GT(sa.simd_entry_passes, 0u) << what;
      EXPECT_LT(sa.simd_entry_passes, sa.simd_passes) << what;
      if (plain) {
        EXPECT_LT(sa.simd_entry_passes, bricked_entries) << what;
      } else {
        bricked_entries = sa.simd_entry_passes;
      }
    }
  }
}

// Where ray casters break: the eye inside the volume, exactly at a brick corner, on a brick face
// (rays grazing it), and with the near plane cutting into the volume. The bricked finest level
// must match the plain texture there too: a hole or a clipped corner is a blob of large dE.
TEST_F(RenderTest, HardEyePositionsHaveNoHoles) {
  const RenderScene& s = scene("head:64", "head.json");
  const CutTree tree = treeOf(s);
  const auto cut = finestCut(s, tree);
  auto r = makeRenderer(s, 64, static_cast<std::uint32_t>(cut.size()), static_cast<std::uint32_t>(cut.size()));
  const double voxel = 1.0 / 64.0;  // metres per voxel (longest side 1 m)
  const double half_ipd = 0.5 * kDefaultIpdMetres;
  const glm::dquat look_down_z{1.0, 0.0, 0.0, 0.0};
  const glm::dquat oblique = glm::angleAxis(0.6, glm::normalize(glm::dvec3(1.0, 2.0, 0.5)));
  struct Case {
    const char* name;
    Pose pose;
  };
  const glm::dvec3 corner = glm::dvec3(30.0 - 32.0) * voxel;  // finest brick corner (30,30,30)
  const Case cases[] = {
      {"inside", {{0.0, 0.05, 0.1}, oblique}},
      {"brick-corner", {corner + glm::dvec3(half_ipd, 0.0, 0.0), oblique}},
      {"brick-face", {glm::dvec3(half_ipd + corner.x, 0.0, 0.3), look_down_z}},
      {"near-plane", {{0.0, 0.0, 0.5 + 0.004}, look_down_z}},
  };
  for (const Case& c : cases) {
    const StereoImage bricked = draw(*r, cut, c.pose, constantStep(0.25f));
    const StereoImage plain = drawPlain(*r, c.pose, constantStep(0.25f));
    ASSERT_TRUE(allFinite(bricked)) << c.name;
    const ImageDifference d = compareImages(bricked, plain);
    printDiff(c.name, d);
    EXPECT_GT(meanAlpha(plain), 0.02) << c.name << ": the view should see the volume";
    EXPECT_LT(d.mean, 0.1) << c.name;
    EXPECT_LT(d.p95, 0.5) << c.name;
    EXPECT_LT(d.max, 4.0) << c.name;
    if (HasFailure()) writeArtefacts(std::string("eye-") + c.name, bricked, plain);
  }
}

// The finest level for x below one coarser brick's width, one level coarser beyond: one flat LOD
// border across the volume.
std::vector<std::uint32_t> sideBySideCut(const RenderScene& s, const CutTree& tree) {
  const OctreeLayout& layout = s.store->layout();
  std::vector<std::uint32_t> mixed;
  for (std::uint32_t id : levelCut(layout, tree, layout.finest() - 1)) {
    if (layout.node(id).coord.x == 1) {
      mixed.push_back(id);
      continue;
    }
    for (std::uint32_t c = layout.node(id).first_child; c < layout.node(id).first_child + layout.node(id).child_count; ++c)
      if (!tree.transparent(c)) mixed.push_back(c);
  }
  return mixed;
}

// Half the volume at the finest level, the other half one level coarser, side by side: the
// error lies between the two uniform cuts' and no ray loses the volume at the LOD border.
TEST_F(RenderTest, MixedLevelCutSitsBetweenItsUniformCuts) {
  const RenderScene& s = scene("head:96", "head.json");
  const OctreeLayout& layout = s.store->layout();
  const CutTree tree = treeOf(s);
  const int fine = layout.finest(), coarse = fine - 1;
  const std::vector<std::uint32_t> mixed = sideBySideCut(s, tree);
  const auto fine_cut = levelCut(layout, tree, fine), coarse_cut = levelCut(layout, tree, coarse);
  auto r = makeRenderer(s, 64, 64, 64);
  const Pose pose = frontPose(1.0);
  const StereoImage reference = drawPlain(*r, pose, referenceSettings());
  const StereoImage img_mixed = draw(*r, mixed, pose, constantStep(0.5f));
  ASSERT_TRUE(allFinite(img_mixed));
  const double e_fine = compareImages(draw(*r, fine_cut, pose, constantStep(0.5f)), reference).mean;
  const double e_coarse = compareImages(draw(*r, coarse_cut, pose, constantStep(0.5f)), reference).mean;
  const ImageDifference d = compareImages(img_mixed, reference);
  printDiff("mixed levels vs reference", d);
  RayCastSettings blended = constantStep(0.5f);
  blended.lod_transition = LodTransition::Narrow;
  const StereoImage img_blended = draw(*r, mixed, pose, blended);
  const ImageDifference d_blend = compareImages(img_blended, reference);
  printDiff("mixed levels, LOD transition blend", d_blend);
  // Only pixels whose rays cross the LOD border change; the blend must stay within the error of
  // the two uniform cuts too.
  EXPECT_GT(maxChannelDifference(img_blended, img_mixed), 0.0);
  EXPECT_LT(d_blend.mean, e_coarse + 0.01);
  // Without coarser neighbours the blend changes nothing.
  EXPECT_EQ(maxChannelDifference(draw(*r, fine_cut, pose, blended), draw(*r, fine_cut, pose, constantStep(0.5f))), 0.0);
  std::printf("  finest %.3f, coarser %.3f\n", e_fine, e_coarse);
  EXPECT_LT(e_fine, e_coarse);
  EXPECT_GT(d.mean, e_fine - 0.01);
  EXPECT_LT(d.mean, e_coarse + 0.01);
  std::size_t holes = 0;
  for (std::size_t i = 3; i < reference.rgba.size(); i += 4)
    if (reference.rgba[i] > 0.2f && img_mixed.rgba[i] < 0.5f * reference.rgba[i]) ++holes;
  EXPECT_EQ(holes, 0u);
}

RayCastSettings withTransition(RayCastSettings s, LodTransition t, float zone = 1.0f) {
  s.lod_transition = t;
  s.transition_zone = zone;
  return s;
}

// The LOD border of a side-by-side cut and of a converged cut: dE against the reference near the
// projected border and the seam (the step of the low-passed error field there), for no
// transition, the narrow blend and the transition zone (towards the next coarser level rebuilt
// from the finer brick, C0 at a one-level border); a single-level cut is unchanged by either
// blend (no seams inside a level, and bricks without a coarser neighbour pay nothing).
TEST_F(RenderTest, LodTransitionsAtTheBorder) {
  const RenderScene& s = scene("head:96", "head.json");
  const CutTree tree = treeOf(s);
  const Pose pose = frontPose(1.0);
  auto r = makeRenderer(s, 64, 64, 64);
  const StereoView view = stereoView(pose, 1.0);
  const StereoImage reference = drawPlain(*r, pose, referenceSettings());
  const double e_coarse =
      compareImages(draw(*r, levelCut(s.store->layout(), tree, s.store->layout().finest() - 1), pose, constantStep(0.5f)),
                    reference).mean;
  struct Cut {
    const char* name;
    std::vector<std::uint32_t> nodes;
  };
  const Cut cuts[] = {{"side by side", sideBySideCut(s, tree)}, {"converged N=24", convergedCut(s, 24, pose)}};
  for (const Cut& cut : cuts) {
    const auto mask = lodBorderMask(*s.store, cut.nodes, view, 64, 64);
    std::map<LodTransition, BorderDifference> at;
    std::map<LodTransition, double> whole;
    for (LodTransition t : {LodTransition::None, LodTransition::Narrow, LodTransition::Zone}) {
      const StereoImage img = draw(*r, cut.nodes, pose, withTransition(constantStep(0.5f), t));
      at[t] = compareAtBorder(img, reference, mask);
      whole[t] = compareImages(img, reference).mean;
      std::printf("%-16s %-7s border pixels %zu  dE mean %.3f  p95 %.3f  seam %.4f  (whole image %.3f)\n", cut.name,
                  lodTransitionName(t), at[t].pixels, at[t].de_mean, at[t].de_p95, at[t].seam, whole[t]);
    }
    ASSERT_GT(at[LodTransition::None].pixels, 20u) << cut.name << ": the border must be in view";
    // Blending towards coarser data can only add error against the finest-level reference, and
    // no more than the coarser level everywhere would.
    EXPECT_GT(at[LodTransition::Zone].de_mean, at[LodTransition::None].de_mean) << cut.name;
    EXPECT_LT(whole[LodTransition::Zone], e_coarse + 0.01) << cut.name;
    // On the flat one-level border the zone spreads the step in the error out (measured 0.388
    // against 0.399); on the converged cut (borders of up to two levels, many seen face-on, where
    // the error the blend adds is the detail it removes) it does not (docs/BENCHMARKS.md).
    if (&cut == &cuts[0]) {
      EXPECT_LT(at[LodTransition::Zone].seam, at[LodTransition::None].seam) << cut.name;
    }
  }
  std::printf("uniform coarser level: dE mean %.3f\n", e_coarse);
  for (int level : {s.store->layout().finest(), s.store->layout().finest() - 1}) {
    const auto uniform = levelCut(s.store->layout(), tree, level);
    FrameStats plain_stats, stats;
    // The transitions have no occupied-box clip: the same passes as without it.
    RayCastSettings none = constantStep(0.5f);
    none.occupied_box_clip = false;
    const StereoImage plain = draw(*r, uniform, pose, none, &plain_stats);
    for (LodTransition t : {LodTransition::Narrow, LodTransition::Zone}) {
      EXPECT_EQ(maxChannelDifference(draw(*r, uniform, pose, withTransition(constantStep(0.5f), t), &stats), plain), 0.0)
          << "level " << level << ", " << lodTransitionName(t);
      EXPECT_EQ(stats.simd_passes, plain_stats.simd_passes) << "level " << level << ", " << lodTransitionName(t);
    }
  }
}

// A moving pose with a small upload allowance: frames in flight two deep, bricks evicted and
// slots reused every frame. The last frame must equal a fresh renderer's image of the same cut,
// so no slot was overwritten while it was still mapped.
TEST_F(RenderTest, AtlasReusesSlotsSafelyUnderAMovingCut) {
  const RenderScene& s = scene("head:96", "head.json");
  CutSession session(*s.store, s.tf, {.max_bricks = 24, .max_uploads = 8});
  auto r = makeRenderer(s, 48, 24, 8);
  std::uint64_t uploads = 0, last = 0;
  Pose pose;
  for (int f = 0; f < 30; ++f) {
    const double a = 0.25 * f;
    pose = {{1.0 * std::sin(a), 0.2, 1.0 * std::cos(a)}, glm::angleAxis(a, glm::dvec3(0, 1, 0))};
    const CutDelta delta = session.step(pose);
    EXPECT_LE(delta.uploads.size(), 8u);
    auto frame = r->submit({.cut = session.cut(), .view = stereoView(pose, 1.0), .settings = constantStep(0.5f),
                            .readback = f == 29});
    ASSERT_TRUE(frame.ok()) << frame.error().message;
    last = *frame;
    if (f > 0) uploads += r->wait(*frame - 1).stats.uploads;
  }
  const FrameResult final_frame = r->wait(last);
  uploads += final_frame.stats.uploads;
  EXPECT_GT(uploads, 30u) << "the cut should have changed a lot";
  EXPECT_TRUE(final_frame.stats.timestamps);
  EXPECT_GT(final_frame.stats.raycast_ms, 0.0);
  auto fresh = makeRenderer(s, 48, 24, 24);
  const StereoImage expected = draw(*fresh, session.cut(), pose, constantStep(0.5f));
  EXPECT_LT(maxChannelDifference(*final_frame.image, expected), 1e-5);  // slots differ: texel rounding
}

// Pre-integration (3D table from volume/preintegration.h, exponential slices) against the
// reference: its error falls as the step shrinks, and at the base step it is at least as good as
// post-classification. (Measured on head:64: it wins at h = 0.5 but not at h >= 1. The head TF
// has no sharp features (its ramps span 7 or more table bins of 16 HU), so at coarse steps the
// error is the data's rather than the TF's, and we attribute the loss to the scalar along a
// segment not running linearly across the skin and skull surfaces, as pre-integration assumes.
// On a TF with a sharp peak it wins at every step; see the next test.)
TEST_F(RenderTest, PreintegrationConvergesToTheReference) {
  const RenderScene& s = scene("head:64", "head.json");
  const CutTree tree = treeOf(s);
  const auto cut = finestCut(s, tree);
  const auto n = static_cast<std::uint32_t>(cut.size());
  auto r = makeRenderer(s, 64, n, n, /*preint=*/true);
  const Pose pose = frontPose(1.0);
  const StereoImage reference = drawPlain(*r, pose, referenceSettings());
  std::vector<double> pre_errors;
  double post_error = 0.0;
  for (float step : {4.0f, 2.0f, 1.0f, 0.5f}) {
    RayCastSettings post = constantStep(step), pre = constantStep(step);
    pre.classification = Classification::PreIntegrated;
    const ImageDifference d_post = compareImages(draw(*r, cut, pose, post), reference);
    const ImageDifference d_pre = compareImages(draw(*r, cut, pose, pre), reference);
    std::printf("step %.1f: ", static_cast<double>(step));
    printDiff("post-classified", d_post);
    std::printf("step %.1f: ", static_cast<double>(step));
    printDiff("pre-integrated", d_pre);
    pre_errors.push_back(d_pre.mean);
    post_error = d_post.mean;
  }
  for (std::size_t i = 1; i < pre_errors.size(); ++i) EXPECT_LT(pre_errors[i], pre_errors[i - 1]);
  EXPECT_LT(pre_errors.back(), 0.06);
  EXPECT_LE(pre_errors.back(), post_error);
}

// What pre-integration is for: a TF with a sharp peak (an opacity spike 0.08 wide on the
// Marschner-Lobb signal, whose values sweep smoothly through it). At a coarse step, midpoint
// post-classification misses or hits the spike sample by sample (rings); the pre-integrated
// segment integrates the TF over every value the segment passes, so it stays close to the
// reference.
TEST_F(RenderTest, PreintegrationBeatsPostClassificationOnASharpPeakAtCoarseSteps) {
  auto tf = TransferFunction::create({{0.0, {1.0, 0.7, 0.4, 0.0}},
                                      {0.46, {1.0, 0.7, 0.4, 0.0}},
                                      {0.5, {1.0, 0.9, 0.6, 0.6}},
                                      {0.54, {0.6, 0.7, 1.0, 0.0}},
                                      {1.0, {0.6, 0.7, 1.0, 0.0}}});
  ASSERT_TRUE(tf.ok()) << tf.error().message;
  const RenderScene& s = sceneWithTf("marschner-lobb:64", "ml-spike", *tf);
  const CutTree tree = treeOf(s);
  const auto cut = finestCut(s, tree);
  const auto n = static_cast<std::uint32_t>(cut.size());
  auto r = makeRenderer(s, 64, n, n, /*preint=*/true);
  const Pose pose = frontPose(1.0);
  const StereoImage reference = drawPlain(*r, pose, referenceSettings());
  EXPECT_GT(meanAlpha(reference), 0.05) << "the spike should be visible";
  for (float step : {4.0f, 2.0f, 1.0f}) {
    RayCastSettings post = constantStep(step), pre = constantStep(step);
    pre.classification = Classification::PreIntegrated;
    const ImageDifference d_post = compareImages(draw(*r, cut, pose, post), reference);
    const ImageDifference d_pre = compareImages(draw(*r, cut, pose, pre), reference);
    std::printf("step %.1f: ", static_cast<double>(step));
    printDiff("post-classified", d_post);
    std::printf("step %.1f: ", static_cast<double>(step));
    printDiff("pre-integrated", d_pre);
    if (step >= 2.0f) {
      EXPECT_LT(d_pre.mean, d_post.mean) << "step " << step;
    }
  }
}

// The page table's empty-space boxes against brute force: random grids of several shapes and
// densities (one node cell, none, sparse, half; one longer than kEmptyBoxMax), node cells
// unchanged, each empty cell's box inside the grid, around the cell, free of node cells, holding
// the cube of the cell's chessboard radius (its distance to the nearest node cell less one, capped
// at kEmptyBoxMax), and maximal: each side at the grid's edge, at kEmptyBoxMax, or blocked by a
// node cell one step further.
TEST(EmptySpaceBoxes, AreEmptyMaximalAndHoldTheChessboardCube) {
  std::mt19937 rng(5);
  const glm::u32vec3 shapes[] = {{1, 1, 1}, {7, 1, 1}, {1, 6, 3}, {5, 5, 5}, {9, 4, 6}, {3, 8, 11}, {40, 3, 2}};
  for (const glm::u32vec3 g : shapes)
    for (double density : {0.0, 0.02, 0.1, 0.5}) {
      std::vector<std::uint32_t> cells(std::size_t(g.x) * g.y * g.z, gpu::kEmptyCell);
      std::bernoulli_distribution node(density);
      std::uint32_t nodes = 0;
      for (std::uint32_t& c : cells)
        if (node(rng)) c = nodes++;
      if (density == 0.02 && nodes == 0) cells[cells.size() / 3] = nodes++;  // a single node cell
      const std::vector<std::uint32_t> before = cells;
      writeEmptySpaceBoxes(cells, g);
      const glm::ivec3 n(g);
      const auto at = [&](glm::ivec3 p) { return (std::size_t(p.z) * g.y + std::size_t(p.y)) * g.x + std::size_t(p.x); };
      const auto nodeIn = [&](glm::ivec3 lo, glm::ivec3 hi) {  // inclusive
        for (int z = lo.z; z <= hi.z; ++z)
          for (int y = lo.y; y <= hi.y; ++y)
            for (int x = lo.x; x <= hi.x; ++x)
              if (before[at({x, y, z})] != gpu::kEmptyCell) return true;
        return false;
      };
      const int cap = static_cast<int>(gpu::kEmptyBoxMax);
      for (int z = 0; z < n.z; ++z)
        for (int y = 0; y < n.y; ++y)
          for (int x = 0; x < n.x; ++x) {
            const glm::ivec3 c(x, y, z);
            const std::uint32_t got = cells[at(c)];
            const std::string what = "cell " + std::to_string(x) + "," + std::to_string(y) + "," + std::to_string(z) +
                                     " of " + std::to_string(g.x) + "x" + std::to_string(g.y) + "x" + std::to_string(g.z) +
                                     ", density " + std::to_string(density);
            if (before[at(c)] != gpu::kEmptyCell) {
              ASSERT_EQ(got, before[at(c)]) << what;
              continue;
            }
            ASSERT_GE(got, gpu::kEmptyCell) << what;
            const std::uint32_t box = got - gpu::kEmptyCell;
            ASSERT_LT(box, 1u << 30) << what;
            glm::ivec3 lo, hi;
            for (int a = 0; a < 3; ++a) {
              lo[a] = c[a] - int(box >> (10 * a) & 31u);
              hi[a] = c[a] + int(box >> (10 * a + 5) & 31u);
            }
            ASSERT_TRUE(glm::all(glm::greaterThanEqual(lo, glm::ivec3(0))) && glm::all(glm::lessThan(hi, n))) << what;
            ASSERT_FALSE(nodeIn(lo, hi)) << what;
            int radius = std::max({n.x, n.y, n.z}) - 1;  // no node cell: the whole grid
            for (int qz = 0; qz < n.z; ++qz)
              for (int qy = 0; qy < n.y; ++qy)
                for (int qx = 0; qx < n.x; ++qx)
                  if (before[at({qx, qy, qz})] != gpu::kEmptyCell)
                    radius = std::min(radius, std::max({std::abs(x - qx), std::abs(y - qy), std::abs(z - qz)}) - 1);
            radius = std::min(radius, cap);
            for (int a = 0; a < 3; ++a) {
              EXPECT_LE(lo[a], std::max(c[a] - radius, 0)) << what << ", axis " << a;
              EXPECT_GE(hi[a], std::min(c[a] + radius, n[a] - 1)) << what << ", axis " << a;
              glm::ivec3 lo2 = lo, hi2 = hi;
              --lo2[a];
              ++hi2[a];
              const bool lo_stuck = lo[a] == 0 || c[a] - lo[a] == cap || nodeIn(lo2, hi);
              const bool hi_stuck = hi[a] == n[a] - 1 || hi[a] - c[a] == cap || nodeIn(lo, hi2);
              EXPECT_TRUE(lo_stuck && hi_stuck) << what << ": the box could grow along axis " << a;
            }
          }
    }
}

// The phantom at 64^3 in bricks of 8 (an 11^3 grid of finest bricks, so that empty space spans
// several cells).
const RenderScene& smallBrickScene(const std::string& phantom) {
  static ScratchDir dir("render-small-bricks");
  static std::map<std::string, RenderScene> scenes;
  auto it = scenes.find(phantom);
  if (it != scenes.end()) return it->second;
  const std::filesystem::path file = dir / (phantom + "-64-b8.vrs");
  auto source = openVolume(phantom + ":64");
  VR_CHECK(source.ok() && buildBrickStore(**source, file, {.brick_size = 8}).ok(), "small-brick test store");
  auto store = BrickStore::open(file);
  VR_CHECK(store.ok(), "small-brick test store opens");
  return scenes.emplace(phantom, RenderScene{std::move(store).value(), sceneTf(phantom + ".json")}).first->second;
}

// The empty-space skip (one entry pass per box of empty cells) draws the same image as one cell
// per pass, with the same samples and fewer entry passes where the cut leaves space empty (the
// angiogram between its vessels): every sampling mode, pre-integration and both LOD transitions,
// on a converged mixed-level cut, from outside and from inside the volume.
TEST_F(RenderTest, EmptySpaceSkipDrawsTheSameImageInFewerEntryPasses) {
  for (const char* phantom : {"angio", "head"}) {
    const bool angio = std::string(phantom) == "angio";
    const RenderScene& s = smallBrickScene(phantom);
    const Pose outside = frontPose(1.0);
    const auto cut = convergedCut(s, 160, outside);
    auto r = makeRenderer(s, 48, 160, 160, true);
    settleOccupiedBoxes(*r, cut);
    struct Case {
      const char* name;
      RayCastSettings settings;
    };
    RayCastSettings lod = constantStep(0.5f, 0.99f), opacity = constantStep(0.5f), preint = constantStep(0.5f);
    lod.sampling = SamplingMode::Lod;
    opacity.sampling = SamplingMode::LodOpacity;
    preint.classification = Classification::PreIntegrated;
    RayCastSettings narrow = constantStep(0.5f), zone = constantStep(0.5f);
    narrow.lod_transition = LodTransition::Narrow;
    zone.lod_transition = LodTransition::Zone;
    const Case cases[] = {{"constant", constantStep(0.5f)}, {"lod+ert", lod}, {"lod+opacity", opacity},
                          {"preint", preint}, {"narrow", narrow}, {"zone", zone}};
    const Pose inside{glm::dvec3(0.1, -0.05, 0.2), glm::dquat(1.0, 0.0, 0.0, 0.0)};
    for (int where = 0; where < 2; ++where)
      for (const Case& c : cases) {
        const std::string what = std::string(phantom) + " " + c.name + (where == 1 ? " inside" : " outside");
        const auto [on_image, off_image, on_stats, off_stats, worst] =
            drawOnAndOff(*r, cut, where == 0 ? outside : inside, c.settings, &RayCastSettings::empty_space_skip, what);
        EXPECT_LE(worst, 1e-5) << what;
        EXPECT_EQ(on_stats.samples, off_stats.samples) << what;
        EXPECT_LE(on_stats.simd_entry_passes, off_stats.simd_entry_passes) << what;
        if (angio) {
          EXPECT_LT(on_stats.simd_entry_passes, off_stats.simd_entry_passes) << what;
        }
        if (worst > 1e-5) writeArtefacts("empty-space-" + std::to_string(&c - cases), on_image, off_image);
      }
    // A later cut that leaves the same cells empty reuses the empty boxes (updated from the last
    // grid, which changes none of them), and one with other empty cells updates them: the same
    // nodes in reverse order (every node index changes), and the first cut again after a cut with
    // other empty cells, draw the first frame again.
    const std::vector<std::uint32_t> reversed(cut.rbegin(), cut.rend());
    const auto other = convergedCut(s, 40, outside);
    const StereoImage first = draw(*r, cut, outside, constantStep(0.5f));
    const StereoImage again = draw(*r, reversed, outside, constantStep(0.5f));
    const StereoImage between = draw(*r, other, outside, constantStep(0.5f));
    const StereoImage back = draw(*r, cut, outside, constantStep(0.5f));
    EXPECT_EQ(maxChannelDifference(first, again), 0.0) << phantom;
    EXPECT_EQ(maxChannelDifference(first, back), 0.0) << phantom;
    EXPECT_GT(maxChannelDifference(first, between), 0.0) << phantom << ": the other cut must draw another frame";
  }
}

// The occupied box of a brick: the cells (between sample centres) whose samples' value range can
// make a linear TF fetch opaque, against brute force on bricks with a few opaque samples.
TEST(OccupiedBox, HoldsTheCellsAroundOpaqueSamplesAndNoOthers) {
  // 16 TF texels over the domain [0, 1]: texels 10 and 11 opaque (values about 0.67 to 0.73).
  std::vector<std::uint32_t> prefix(17, 0);
  for (std::uint32_t i = 0; i < 16; ++i) prefix[i + 1] = prefix[i] + (i == 10 || i == 11 ? 1 : 0);
  const glm::vec2 domain(0.0f, 1.0f);
  const std::uint32_t b = 10;
  const auto unpack = [](std::uint64_t v) {
    return std::pair(glm::ivec3(int(v & 255), int(v >> 8 & 255), int(v >> 16 & 255)),
                     glm::ivec3(int(v >> 32 & 255), int(v >> 40 & 255), int(v >> 48 & 255)));
  };
  std::vector<Scalar> brick(std::size_t(b) * b * b, 0);
  EXPECT_EQ(occupiedBox(brick.data(), b, prefix, domain), gpu::kOccupiedNone) << "all transparent";
  // Texel of value v: floor(v * 15); transparent far below (0) and far above (1.0: texel 15).
  const auto at = [&](int x, int y, int z) -> Scalar& { return brick[(std::size_t(z) * b + y) * b + x]; };
  std::fill(brick.begin(), brick.end(), Scalar(65535));
  EXPECT_EQ(occupiedBox(brick.data(), b, prefix, domain), gpu::kOccupiedNone) << "all above the opaque texels";
  std::fill(brick.begin(), brick.end(), Scalar(0));
  at(3, 5, 8) = Scalar(0.7 * 65535);  // opaque itself: the 8 cells around it
  glm::ivec3 lo, hi;
  std::tie(lo, hi) = unpack(occupiedBox(brick.data(), b, prefix, domain));
  EXPECT_EQ(lo, glm::ivec3(2, 4, 7));
  EXPECT_EQ(hi, glm::ivec3(4, 6, 9));
  at(3, 5, 8) = 0;
  at(0, 9, 4) = Scalar(65535);  // a cell from 0 to 1 spans the opaque texels: occupied, at a corner
  std::tie(lo, hi) = unpack(occupiedBox(brick.data(), b, prefix, domain));
  EXPECT_EQ(lo, glm::ivec3(0, 8, 3));
  EXPECT_EQ(hi, glm::ivec3(1, 9, 5));
  at(7, 1, 1) = Scalar(0.4 * 65535);  // texel 5: with 0 beside it, texels 0 .. 7 with the margins: transparent
  std::tie(lo, hi) = unpack(occupiedBox(brick.data(), b, prefix, domain));
  EXPECT_EQ(lo, glm::ivec3(0, 8, 3));
  EXPECT_EQ(hi, glm::ivec3(1, 9, 5));
  at(7, 1, 1) = Scalar(0.55 * 65535);  // texel 8: one texel of margin below texel 10 makes it count
  std::tie(lo, hi) = unpack(occupiedBox(brick.data(), b, prefix, domain));
  EXPECT_EQ(lo, glm::ivec3(0, 0, 0));
  EXPECT_EQ(hi, glm::ivec3(8, 9, 5));
  std::fill(brick.begin(), brick.end(), Scalar(0.7 * 65535));
  std::tie(lo, hi) = unpack(occupiedBox(brick.data(), b, prefix, domain));
  EXPECT_EQ(lo, glm::ivec3(0));
  EXPECT_EQ(hi, glm::ivec3(int(b) - 1));
}

// The occupied box against its definition, cell by cell, on random bricks and TFs: each of a cell's
// 8 samples mapped to its TF texel (in float, as the shader maps it), the cell occupied when a
// texel from one below the smallest to two above the largest is opaque.
TEST(OccupiedBox, MatchesTheCellByCellDefinitionOnRandomBricks) {
  std::mt19937 rng(11);
  int occupied = 0, partial = 0;
  for (int trial = 0; trial < 40; ++trial) {
    const std::uint32_t b = trial % 2 ? 16 : 9;
    const auto n = std::uint32_t(8 + rng() % 200);
    std::vector<std::uint32_t> prefix(n + 1, 0);
    // Every fourth brick holds only low values under a TF opaque only near its top: no cell.
    const bool low = trial % 4 == 0;
    const auto opaque_from = low ? n - 3 : std::uint32_t(rng() % n);
    const auto opaque_to = std::min(n, std::uint32_t(opaque_from + 1 + rng() % 6));
    for (std::uint32_t i = 0; i < n; ++i) prefix[i + 1] = prefix[i] + (i >= opaque_from && i < opaque_to ? 1 : 0);
    const float d0 = float(rng() % 1000) / 4000.0f;
    const glm::vec2 domain = low ? glm::vec2(0.0f, 1.0f) : glm::vec2(d0, d0 + 0.2f + float(rng() % 1000) / 1500.0f);
    // Smooth-ish values (a few blobs) so that some cells are occupied and some are not.
    std::vector<Scalar> brick(std::size_t(b) * b * b);
    const auto coord = [&] { return float(rng() % b); };
    const glm::vec3 c0(coord(), coord(), coord()), c1(coord(), coord(), coord());
    for (std::uint32_t z = 0; z < b; ++z)
      for (std::uint32_t y = 0; y < b; ++y)
        for (std::uint32_t x = 0; x < b; ++x) {
          const glm::vec3 p(x, y, z);
          const float v = std::exp(-glm::dot(p - c0, p - c0) / 8.0f) + 0.6f * std::exp(-glm::dot(p - c1, p - c1) / 20.0f);
          brick[(std::size_t(z) * b + y) * b + x] = Scalar(std::min(v, 1.0f) * (low ? 0.5f : 1.0f) * 65535.0f);
        }
    const double lo = domain.x, span = std::max(double(domain.y) - lo, 1e-30);
    const auto scale = static_cast<float>(double(n - 1) / (kInternalMax * span));
    const auto offset = static_cast<float>(-lo / span * double(n - 1));
    const auto texel = [&](Scalar v) {
      return static_cast<std::int64_t>(std::clamp(static_cast<float>(v) * scale + offset, 0.0f, float(n - 1)));
    };
    glm::ivec3 first(255), last(-1);
    for (std::uint32_t z = 0; z + 1 < b; ++z)
      for (std::uint32_t y = 0; y + 1 < b; ++y)
        for (std::uint32_t x = 0; x + 1 < b; ++x) {
          std::int64_t tmin = n, tmax = -1;
          for (std::uint32_t k = 0; k < 8; ++k) {
            const std::int64_t t = texel(brick[(std::size_t(z + (k >> 2)) * b + y + (k >> 1 & 1)) * b + x + (k & 1)]);
            tmin = std::min(tmin, t);
            tmax = std::max(tmax, t);
          }
          const std::int64_t from = std::max<std::int64_t>(tmin - 1, 0), to = std::min<std::int64_t>(tmax + 3, n);
          if (from < to && prefix[std::size_t(to)] > prefix[std::size_t(from)]) {
            first = glm::min(first, glm::ivec3(int(x), int(y), int(z)));
            last = glm::max(last, glm::ivec3(int(x), int(y), int(z)));
          }
        }
    const std::uint64_t expected =
        last.x < 0 ? gpu::kOccupiedNone
                   : (std::uint64_t(first.x | first.y << 8 | first.z << 16) |
                      std::uint64_t((last.x + 1) | (last.y + 1) << 8 | (last.z + 1) << 16) << 32);
    EXPECT_EQ(occupiedBox(brick.data(), b, prefix, domain), expected) << "trial " << trial;
    occupied += last.x >= 0;
    partial += last.x >= 0 && (first != glm::ivec3(0) || last != glm::ivec3(int(b) - 2));
  }
  // The random cases must cover empty, partial and (at least partly) occupied boxes.
  EXPECT_GT(occupied, 5);
  EXPECT_GT(partial, 5);
  EXPECT_LT(occupied, 40);
}

// The occupied-box clip draws the same image bit for bit, in fewer samples where bricks hold
// transparent space (the angiogram around its vessels), with constant and LOD-adaptive sampling;
// where it does not apply (opacity-adaptive steps, pre-integration, LOD transitions) nothing changes.
TEST_F(RenderTest, OccupiedBoxClipDrawsTheSameImageInFewerSamples) {
  for (const char* phantom : {"angio", "head"}) {
    const bool angio = std::string(phantom) == "angio";
    const RenderScene& s = smallBrickScene(phantom);
    const Pose outside = frontPose(1.0);
    const auto cut = convergedCut(s, 160, outside);
    auto r = makeRenderer(s, 48, 160, 160, true);
    settleOccupiedBoxes(*r, cut);
    struct Case {
      const char* name;
      RayCastSettings settings;
      bool clips;
    };
    RayCastSettings lod = constantStep(0.5f, 0.99f), opacity = constantStep(0.5f), preint = constantStep(0.5f);
    lod.sampling = SamplingMode::Lod;
    opacity.sampling = SamplingMode::LodOpacity;
    preint.classification = Classification::PreIntegrated;
    RayCastSettings zone = constantStep(0.5f);
    zone.lod_transition = LodTransition::Zone;
    const Case cases[] = {{"constant", constantStep(0.5f), true}, {"lod+ert", lod, true},
                          {"lod+opacity", opacity, false}, {"preint", preint, false}, {"zone", zone, false}};
    const Pose inside{glm::dvec3(0.1, -0.05, 0.2), glm::dquat(1.0, 0.0, 0.0, 0.0)};
    for (int where = 0; where < 2; ++where)
      for (const Case& c : cases) {
        const std::string what = std::string(phantom) + " " + c.name + (where == 1 ? " inside" : " outside");
        const auto [on_image, off_image, on_stats, off_stats, worst] =
            drawOnAndOff(*r, cut, where == 0 ? outside : inside, c.settings, &RayCastSettings::occupied_box_clip, what);
        EXPECT_EQ(worst, 0.0) << what;
        if (c.clips) {
          EXPECT_LE(on_stats.samples, off_stats.samples) << what;
          if (angio) {
            EXPECT_LT(on_stats.samples, off_stats.samples) << what;
          }
        } else {
          EXPECT_EQ(on_stats.samples, off_stats.samples) << what;
        }
        if (worst > 0.0) writeArtefacts("occupied-box-" + std::to_string(&c - cases), on_image, off_image);
      }
  }
}

// The occupied boxes come from the atlas's worker thread: the frame that uploads the bricks
// draws them with the whole brick's box (the clip then keeps every step: the samples of the clip
// off), a later frame with their boxes, and all three frames are the same image bit for bit;
// every box that arrives is the one computed at staging (the inline atlas: occupiedBox of the
// brick's samples). A fresh renderer per case, as only its first frame surely has none.
TEST_F(RenderTest, OccupiedBoxesFromTheWorkerDrawTheSameImageBeforeAndAfterTheyArrive) {
  for (const char* phantom : {"angio", "head"}) {
    const bool angio = std::string(phantom) == "angio";
    const RenderScene& s = smallBrickScene(phantom);
    const std::uint32_t b = s.store->layout().brickSize();
    const Pose outside = frontPose(1.0);
    const Pose inside{glm::dvec3(0.1, -0.05, 0.2), glm::dquat(1.0, 0.0, 0.0, 0.0)};
    const auto cut = convergedCut(s, 160, outside);
    RayCastSettings lod = constantStep(0.5f, 0.99f);
    lod.sampling = SamplingMode::Lod;
    const std::pair<const char*, RayCastSettings> cases[] = {{"constant", constantStep(0.5f)}, {"lod+ert", lod}};
    auto staged = makeRenderer(s, 48, 160, 160, false, false);
    FrameStats st;
    const StereoImage inline_image = draw(*staged, cut, outside, constantStep(0.5f), &st);
    EXPECT_EQ(st.boxes_inline, cut.size()) << phantom;
    EXPECT_EQ(st.boxes_pending, 0u) << phantom;
    int clipped = 0;
    for (std::uint32_t node : cut) clipped += staged->atlas().summaryOfSlot(staged->atlas().slotOf(node)) != wholeBrickBox(b);
    EXPECT_GT(clipped, 0) << phantom << ": some box must be smaller than its brick";
    for (int where = 0; where < 2; ++where)
      for (const auto& [name, settings] : cases) {
        const std::string what = std::string(phantom) + " " + name + (where == 1 ? " inside" : " outside");
        const Pose& pose = where == 0 ? outside : inside;
        auto r = makeRenderer(s, 48, 160, 160);
        RayCastSettings off = settings;
        off.occupied_box_clip = false;
        FrameStats sp, so, sa;
        const StereoImage pending = draw(*r, cut, pose, settings, &sp);
        EXPECT_EQ(sp.boxes_pending, cut.size()) << what;
        EXPECT_EQ(sp.boxes_inline, 0u) << what;
        EXPECT_EQ(sp.boxes_applied, 0u) << what;
        for (std::uint32_t node : cut)
          EXPECT_EQ(r->atlas().summaryOfSlot(r->atlas().slotOf(node)), wholeBrickBox(b)) << what;
        const StereoImage clip_off = draw(*r, cut, pose, off, &so);
        r->atlas().waitForSummaries();
        const StereoImage applied = draw(*r, cut, pose, settings, &sa);
        EXPECT_EQ(sa.boxes_pending, 0u) << what;
        EXPECT_EQ(so.boxes_applied + sa.boxes_applied, cut.size()) << what;
        EXPECT_GE(std::max(so.box_frames_max, sa.box_frames_max), 1u) << what;
        for (std::uint32_t node : cut)
          EXPECT_EQ(r->atlas().summaryOfSlot(r->atlas().slotOf(node)),
                    staged->atlas().summaryOfSlot(staged->atlas().slotOf(node)))
              << what << ", node " << node;
        EXPECT_EQ(maxChannelDifference(pending, clip_off), 0.0) << what;
        EXPECT_EQ(maxChannelDifference(pending, applied), 0.0) << what;
        EXPECT_EQ(sp.samples, so.samples) << what << ": the whole brick's box clips nothing";
        EXPECT_LE(sa.samples, sp.samples) << what;
        if (angio) {
          EXPECT_LT(sa.samples, sp.samples) << what;
        }
        std::printf("%-26s samples pending %llu, clip off %llu, boxes applied %llu (after %u frames at most)\n",
                    what.c_str(), static_cast<unsigned long long>(sp.samples), static_cast<unsigned long long>(so.samples),
                    static_cast<unsigned long long>(sa.samples), std::max(so.box_frames_max, sa.box_frames_max));
        if (where == 0 && std::string(name) == "constant") {
          EXPECT_EQ(maxChannelDifference(applied, inline_image), 0.0) << what;
        }
      }
  }
}

// A summary in place of the occupied box that the test holds up: each call on another thread than the
// one that made the gate (the atlas's worker) records a hash of its brick's samples and waits for
// a permit (or for the gate to open); every call returns the hash.
class SummaryGate {
 public:
  static std::uint64_t hash(const Scalar* samples, std::size_t n) {
    std::uint64_t h = 1469598103934665603ull;
    for (std::size_t i = 0; i < n; ++i) h = (h ^ samples[i]) * 1099511628211ull;
    return h | 1;  // never 0, the stand-in the test gives the atlas
  }
  std::uint64_t call(const Scalar* samples, std::size_t n) {
    const std::uint64_t h = hash(samples, n);
    if (std::this_thread::get_id() == owner_) return h;  // computed at staging
    std::unique_lock lock(mutex_);
    entered_.push_back(h);
    changed_.notify_all();
    changed_.wait(lock, [&] { return open_ || permits_ > 0; });
    if (!open_) --permits_;
    return h;
  }
  void release() {
    std::lock_guard lock(mutex_);
    ++permits_;
    changed_.notify_all();
  }
  void open() {
    std::lock_guard lock(mutex_);
    open_ = true;
    changed_.notify_all();
  }
  // Waits until `count` calls have started; returns the hashes of all calls so far.
  std::vector<std::uint64_t> waitEntered(std::size_t count) {
    std::unique_lock lock(mutex_);
    changed_.wait(lock, [&] { return entered_.size() >= count; });
    return entered_;
  }

 private:
  const std::thread::id owner_ = std::this_thread::get_id();
  std::mutex mutex_;
  std::condition_variable changed_;
  std::vector<std::uint64_t> entered_;
  int permits_ = 0;
  bool open_ = false;
};

// Finest-level nodes of the head at 64^3 / 8^3 whose samples differ pairwise (by hash), with them.
std::vector<std::pair<std::uint32_t, std::uint64_t>> distinctBricks(const BrickStore& store, std::size_t count) {
  const OctreeLayout& layout = store.layout();
  std::vector<Scalar> samples(store.brickSamples());
  std::vector<std::pair<std::uint32_t, std::uint64_t>> found;
  std::set<std::uint64_t> seen;
  for (std::uint32_t id = layout.levelBegin(layout.finest()); id < layout.levelBegin(layout.finest() + 1) && found.size() < count; ++id) {
    VR_CHECK(store.readBrick(id, samples.data()).ok(), "test brick read");
    const std::uint64_t h = SummaryGate::hash(samples.data(), samples.size());
    if (seen.insert(h).second) found.emplace_back(id, h);
  }
  VR_CHECK(found.size() == count, "enough distinct bricks");
  return found;
}

// A brick's summary still being computed when it leaves its slot and another brick takes the slot
// is never applied to that brick: the worker is held in the first brick's summary while the slot
// changes hands, its result arrives at a later prepare and is dropped, and the new brick's own
// summary is applied when it comes.
TEST_F(RenderTest, AtlasNeverAppliesASummaryToTheNextBrickOfItsSlot) {
  const RenderScene& s = smallBrickScene("head");
  const auto bricks = distinctBricks(*s.store, 3);
  const auto [x, hx] = bricks[0];
  const auto [y, hy] = bricks[1];
  const auto [z, hz] = bricks[2];
  const std::size_t n = s.store->brickSamples();
  SummaryGate gate;
  auto atlas = std::make_unique<BrickAtlas>(*ctx_, *s.store, AtlasOptions{.max_bricks = 1, .max_uploads = 1});
  struct OpenOnExit {
    SummaryGate& gate;
    ~OpenOnExit() { gate.open(); }  // before the atlas joins its worker, also on a failed ASSERT
  } open_on_exit{gate};
  atlas->setBrickSummary([&gate, n](const Scalar* samples) { return gate.call(samples, n); }, 0);
  const auto frame = [&](std::uint32_t node, std::uint32_t frame_slot) {
    atlas->beginFrame(frame_slot);
    const std::uint32_t cut[1] = {node};
    ASSERT_TRUE(atlas->prepare(cut, frame_slot).ok());
  };
  frame(x, 0);
  const std::uint32_t slot = atlas->slotOf(x);
  EXPECT_EQ(atlas->summaryOfSlot(slot), 0u);
  EXPECT_EQ(atlas->summaryStats().pending, 1u);
  EXPECT_EQ(gate.waitEntered(1)[0], hx) << "the worker computes x's summary";
  frame(y, 1);  // x leaves: its slot is retired to frame slot 0
  frame(z, 0);  // frame slot 0's fence: x's slot is free again, and z takes it
  ASSERT_EQ(atlas->slotOf(z), slot) << "the test needs z in x's old slot";
  // Let the worker go on until it is in z's summary: x's result (and y's, if it computed it) is
  // then waiting for the next prepare.
  for (std::size_t calls = 1; gate.waitEntered(calls).back() != hz; ++calls) gate.release();
  frame(z, 1);
  EXPECT_EQ(atlas->summaryOfSlot(slot), 0u) << "x's summary must not become z's";
  EXPECT_EQ(atlas->summaryStats().applied, 0u);
  EXPECT_EQ(atlas->summaryStats().pending, 1u);
  gate.open();
  atlas->waitForSummaries();
  frame(z, 0);
  EXPECT_EQ(atlas->summaryOfSlot(slot), hz);
  EXPECT_EQ(atlas->summaryStats().applied, 1u);
  EXPECT_EQ(atlas->summaryStats().pending, 0u);
  EXPECT_EQ(atlas->summaryStats().max_frames, 2u) << "z was staged two prepares before";
  (void)hy;
}

// The worker's queue holds kSummaryQueueFrames frames' uploads; a brick staged while it is full
// keeps the stand-in, waits, and is queued when there is room: every brick gets its own
// summary in the end, none computed at staging. Destroying the atlas with summaries queued and one
// being computed drops the queue and joins the worker, which read only samples of bricks it was
// given. Then a renderer destroyed right after submitting a frame that uploads a whole cut.
TEST_F(RenderTest, AtlasSummariesQueueBoundedAndDestroyedWithWorkPending) {
  const RenderScene& s = smallBrickScene("head");
  const std::uint32_t m = 2, frames = kSummaryQueueFrames + 2;
  const auto bricks = distinctBricks(*s.store, m * frames);
  const std::size_t n = s.store->brickSamples();
  std::set<std::uint64_t> staged;
  for (const auto& [id, h] : bricks) staged.insert(h);
  const AtlasOptions options{.max_bricks = m * frames, .max_uploads = m};
  for (int part = 0; part < 2; ++part) {
    SummaryGate gate;
    auto atlas = std::make_unique<BrickAtlas>(*ctx_, *s.store, options);
    struct OpenOnExit {
      SummaryGate& gate;
      ~OpenOnExit() { gate.open(); }
    } open_on_exit{gate};
    atlas->setBrickSummary([&gate, n](const Scalar* samples) { return gate.call(samples, n); }, 0);
    std::vector<std::uint32_t> cut;
    std::uint32_t f = 0;
    const auto frame = [&] {
      atlas->beginFrame(f % kFramesInFlight);
      ASSERT_TRUE(atlas->prepare(cut, f % kFramesInFlight).ok());
      EXPECT_EQ(atlas->summaryStats().computed_inline, 0u);
      ++f;
    };
    for (std::uint32_t k = 0; k < frames; ++k) {
      for (std::uint32_t i = 0; i < m; ++i) cut.push_back(bricks[k * m + i].first);
      frame();
      if (k == 0) gate.waitEntered(1);  // the worker holds the first brick: the rest queue
    }
    // One brick with the worker, kSummaryQueueFrames * m queued, the rest waiting.
    EXPECT_EQ(atlas->summaryStats().pending, m * frames);
    EXPECT_EQ(atlas->summaryStats().deferred, m * frames - 1 - kSummaryQueueFrames * m);
    gate.open();
    if (part == 1) {
      atlas.reset();
      const std::vector<std::uint64_t> entered = gate.waitEntered(1);
      EXPECT_LE(entered.size(), 1 + kSummaryQueueFrames * m);
      for (std::uint64_t h : entered) EXPECT_EQ(staged.count(h), 1u) << "the worker read a brick it was not given";
      break;
    }
    atlas->waitForSummaries();
    frame();  // applies what the worker finished, queues the deferred bricks
    EXPECT_EQ(atlas->summaryStats().applied, 1 + kSummaryQueueFrames * m);
    EXPECT_EQ(atlas->summaryStats().deferred, 0u);
    atlas->waitForSummaries();
    frame();
    EXPECT_EQ(atlas->summaryStats().pending, 0u);
    for (const auto& [id, h] : bricks) EXPECT_EQ(atlas->summaryOfSlot(atlas->slotOf(id)), h) << "node " << id;
  }

  const RenderScene& a = smallBrickScene("angio");
  const Pose outside = frontPose(1.0);
  const auto big = convergedCut(a, 160, outside);
  auto r = makeRenderer(a, 48, 160, 160);
  auto submitted = r->submit({.cut = big, .view = stereoView(outside, 1.0), .settings = constantStep(0.5f)});
  ASSERT_TRUE(submitted.ok());
  r.reset();  // the frame in flight, its boxes queued
}

// The empty-space boxes updated frame by frame as a cut changes (empty_space.h, EmptyBoxUpdater)
// draw what the skip off draws: a split-and-collapse run towards and around the angiogram (its
// cut changes its empty cells frame after frame), each frame drawn with the skip on and off.
// At the end a new renderer (boxes built anew for its first frame) draws the last cut: the same
// frame; the entry passes of updated against rebuilt boxes are printed (the skip's loss). The
// occupied boxes are computed at staging, so that both frames of a pair have the same ones.
// Twice: the boxes updated on the render thread (this grid's default), and on the worker
// (EmptyBoxWorker, whose late boxes the render thread checks against each frame's grid), so the
// renderer's worker path runs on the GPU. This run seldom fills a cell that a late box covers: with
// the check's shrink removed it still passes; the shrink itself is proven by EmptySpaceCheck's
// brute-force tests (tests/test_render_empty_space.cpp).
TEST_F(RenderTest, EmptySpaceBoxesUpdatedAcrossCutChangesDrawTheSameImage) {
  for (const std::size_t worker_cells : {RendererOptions{}.empty_box_worker_cells, std::size_t{0}}) {
    SCOPED_TRACE(worker_cells == 0 ? "boxes on the worker" : "boxes on the render thread");
    const RenderScene& s = smallBrickScene("angio");
    auto updated = makeRenderer(s, 40, 160, 160, false, false, worker_cells);
    CutSession session(*s.store, s.tf, {.max_bricks = 160, .max_uploads = 12});
    const RayCastSettings on = constantStep(0.5f);
    RayCastSettings off = on;
    off.empty_space_skip = false;
    std::vector<std::uint32_t> cut;
    Pose pose;
    int changes = 0;
    for (int f = 0; f < 16; ++f) {
      const double t = f / 15.0;
      pose = Pose{glm::dvec3(0.3 * std::sin(3.0 * t), 0.1 * t, 1.4 - 0.8 * t),
                  glm::angleAxis(0.3 * std::sin(3.0 * t), glm::dvec3(0, 1, 0))};
      const CutDelta d = session.step(pose);
      changes += d.entered.empty() && d.left.empty() ? 0 : 1;
      cut = session.cut();
      FrameStats su, so;
      const StereoImage a = draw(*updated, cut, pose, on, &su);
      const StereoImage c = draw(*updated, cut, pose, off, &so);
      const std::string what = "frame " + std::to_string(f);
      const double worst = maxChannelDifference(a, c);
      EXPECT_LE(worst, 1e-5) << what;
      EXPECT_EQ(su.samples, so.samples) << what;
      EXPECT_LE(su.simd_entry_passes, so.simd_entry_passes) << what;
      if (worst > 1e-5) writeArtefacts("empty-space-update-" + std::to_string(f), a, c);
    }
    EXPECT_GE(changes, 8) << "the run should change the cut in most frames";
    auto rebuilt = makeRenderer(s, 40, 160, 160, false, false, worker_cells);
    FrameStats su, sr;
    const StereoImage a = draw(*updated, cut, pose, on, &su);
    const StereoImage b = draw(*rebuilt, cut, pose, on, &sr);
    EXPECT_LE(maxChannelDifference(a, b), 1e-5);
    EXPECT_EQ(su.samples, sr.samples);
    std::printf("boxes on the %s: last frame's entry passes: updated boxes %llu, rebuilt boxes %llu (%.3fx); "
                "%d cut changes\n",
                worker_cells == 0 ? "worker" : "render thread", static_cast<unsigned long long>(su.simd_entry_passes),
                static_cast<unsigned long long>(sr.simd_entry_passes),
                double(su.simd_entry_passes) / double(sr.simd_entry_passes), changes);
  }
}

TEST(ImageMetric, KnownDifferences) {
  StereoImage black{.width = 2, .height = 1, .rgba = std::vector<float>(16, 0.0f)};
  StereoImage white = black;
  for (std::size_t i = 0; i < white.rgba.size(); ++i) white.rgba[i] = 1.0f;
  const ImageDifference same = compareImages(black, black);
  EXPECT_EQ(same.max, 0.0);
  const ImageDifference d = compareImages(black, white);
  EXPECT_NEAR(d.mean, 100.0, 1e-4);  // L* 0 against L* 100, u* = v* = 0 at the white point
  EXPECT_NEAR(d.p95, 100.0, 1e-4);
  StereoImage one = black;
  one.rgba[0] = one.rgba[1] = one.rgba[2] = 1.0f;  // one pixel of four is white
  const ImageDifference d1 = compareImages(black, one);
  EXPECT_NEAR(d1.mean, 25.0, 1e-4);
  EXPECT_NEAR(d1.max, 100.0, 1e-4);
  EXPECT_NEAR(d1.p95, 100.0, 1e-4);
}

}  // namespace
}  // namespace volroam::test
