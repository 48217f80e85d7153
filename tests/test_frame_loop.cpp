// The shared frame loop driven by a stand-in live pose source (per-eye asymmetric fields of view,
// a stretch of lost tracking, like an OpenXR session): what it records while running is readable
// mid-run (flushed periodically) and replays to the same cut sequence. The streaming session's
// GPU cut on the cache's tree (one topology) makes the cuts its own tree made.
#include <gtest/gtest.h>

#include <fstream>
#include <numbers>

#include <nlohmann/json.hpp>

#include "app/frame_loop.h"
#include "tests/test_support.h"
#include "volume/brick_builder.h"
#include "volume/brick_cache.h"
#include "volume/procedural.h"
#include "xr/head_path.h"

namespace volroam {
namespace {

using test::ScratchDir;

void writeScene(const ScratchDir& dir) {
  nlohmann::json scene = {
      {"volume", {{"input", "head:64"}, {"cache", (dir / "head.vrs").string()}}},
      {"tf", std::string(VOLROAM_SOURCE_DIR) + "/scenes/tf/head.json"},
      {"budgets", {{"bricks", 24}, {"uploads", 8}, {"frame_ms", 1000}}},
      {"render", {{"size", "16x16"}, {"sampling", "constant"}, {"classification", "post"}}}};
  std::ofstream(dir / "s.json") << scene.dump(2);
}

// A headset stand-in: the head sweeps sideways and turns, each eye has its own asymmetric field,
// frames 8..11 have no valid pose (the source repeats the last valid one, as XrPoseSource does).
class StandInHeadset final : public xr::PoseSource {
 public:
  explicit StandInHeadset(int frames) : frames_(frames) {}
  Expected<std::optional<xr::FrameViews>> next() override {
    if (i_ == frames_) return std::optional<xr::FrameViews>{};
    const bool valid = i_ < 8 || i_ > 11;
    if (valid) {
      const double a = 0.05 * i_;
      last_.position = {0.03 * i_, 0.01 * std::sin(a), 1.1 - 0.02 * i_};
      last_.orientation = glm::normalize(glm::angleAxis(a, glm::dvec3(0, 1, 0)));
    }
    xr::ProjectionSettings projection;
    projection.near_metres = kNearMetres;
    xr::FrameViews v = xr::framesFromHead(i_ / 72.0, last_, xr::symmetricFov(), projection);
    const xr::Fov fovs[2] = {{-0.90, 0.70, 0.80, -0.85}, {-0.70, 0.90, 0.80, -0.85}};
    for (int e = 0; e < 2; ++e)
      v.eyes[e] = xr::makeEyeView({v.eyes[e].position, v.eyes[e].orientation}, fovs[e], projection);
    v.pose_valid = valid;
    v.frame_budget_ms = 1000.0 / 72.0;
    ++i_;
    return std::optional<xr::FrameViews>(v);
  }
  std::string describe() const override { return "stand-in headset"; }

 private:
  int frames_, i_ = 0;
  xr::Pose last_;
};

class NullSink final : public app::FrameSink {
 public:
  bool needsImage() const override { return false; }
  Status present(std::uint32_t, const xr::FrameViews&, const FrameResult&) override { return Ok{}; }
};

TEST(FrameLoop, RecordingReplaysToTheSameCutSequence) {
  ScratchDir dir("frame-loop-record");
  writeScene(dir);
  auto setup = app::openScene({.scene = (dir / "s.json").string(), .print_device = false});
  ASSERT_TRUE(setup) << setup.error().message;
  const auto recording = dir / "rec.path";
  constexpr int kFrames = 20;

  std::vector<std::vector<std::uint32_t>> live_cuts, replay_cuts;
  std::size_t frames_on_disk_mid_run = 0;
  {
    auto writer = xr::HeadPathWriter::create(recording, {.flush_every_frames = 5, .comment = "test"});
    ASSERT_TRUE(writer) << writer.error().message;
    StandInHeadset headset(kFrames);
    NullSink sink;
    app::FrameLoopOptions loop{.fixed_uploads = 8, .record = &*writer};
    loop.on_cut = [&](std::uint32_t frame, const CutSession& s) {
      live_cuts.push_back(s.cut());
      if (frame == 9) {  // 10 frames appended, two flushes: what a crash now would leave
        auto partial = xr::loadHeadPath(recording);
        ASSERT_TRUE(partial) << partial.error().message;
        frames_on_disk_mid_run = partial->frames.size();
      }
    };
    auto ran = app::runFrameLoop(**setup, headset, sink, loop);
    ASSERT_TRUE(ran) << ran.error().message;
    ASSERT_EQ(ran->rows.size(), std::size_t(kFrames));
    EXPECT_FALSE(ran->rows[9].pose_valid);
    EXPECT_TRUE(ran->rows[12].pose_valid);
    EXPECT_NEAR(ran->rows[0].budget_ms, 1000.0 / 72.0, 1e-9) << "the source's budget, not the scene's";
  }
  EXPECT_EQ(frames_on_disk_mid_run, 10u);

  auto path = xr::loadHeadPath(recording);
  ASSERT_TRUE(path) << path.error().message;
  ASSERT_EQ(path->frames.size(), std::size_t(kFrames));
  ASSERT_TRUE(path->frames[0].eyes) << "per-eye poses and fields recorded";
  xr::ReplaySettings replay;
  replay.projection.near_metres = kNearMetres;
  xr::ReplayPoseSource source(std::move(path).value(), replay);
  NullSink sink;
  app::FrameLoopOptions loop{.fixed_uploads = 8};
  loop.on_cut = [&](std::uint32_t, const CutSession& s) { replay_cuts.push_back(s.cut()); };
  auto ran = app::runFrameLoop(**setup, source, sink, loop);
  ASSERT_TRUE(ran) << ran.error().message;
  ASSERT_EQ(replay_cuts.size(), live_cuts.size());
  bool changed = false;
  for (std::size_t i = 0; i < live_cuts.size(); ++i) {
    EXPECT_EQ(replay_cuts[i], live_cuts[i]) << "frame " << i;
    changed |= i > 0 && live_cuts[i] != live_cuts[i - 1];
  }
  EXPECT_TRUE(changed) << "the path must move the cut, or the comparison proves nothing";
}

TEST(FrameLoop, MaxFramesStopsALiveSource) {
  ScratchDir dir("frame-loop-max");
  writeScene(dir);
  auto setup = app::openScene({.scene = (dir / "s.json").string(), .print_device = false});
  ASSERT_TRUE(setup) << setup.error().message;
  StandInHeadset headset(50);
  NullSink sink;
  auto ran = app::runFrameLoop(**setup, headset, sink, {.max_frames = 3});
  ASSERT_TRUE(ran) << ran.error().message;
  EXPECT_EQ(ran->rows.size(), 3u);
}

// The frame loop's streaming session takes over the tree the cache was made from (SceneSetup::
// cut_tree), so the GPU cut's tree and the cache's share one topology; its cuts and E(cut) are
// those of a session that built its own tree from the TF, frame by frame, beside a lockstep cache.
TEST(FrameLoop, StreamingSessionOnTheCachesTreeMakesTheSameCuts) {
  ScratchDir dir("frame-loop-shared-tree");
  auto source = makeProcedural({"angio", 64, 1});
  ASSERT_TRUE(source.ok()) << source.error().message;
  BuildOptions build;
  build.brick_size = 8;
  ASSERT_TRUE(buildBrickStore(**source, dir / "a.vrs", build).ok());
  auto store = BrickStore::open(dir / "a.vrs");
  ASSERT_TRUE(store.ok()) << store.error().message;
  auto tf = TransferFunction::load(std::string(VOLROAM_SOURCE_DIR) + "/scenes/tf/angio.json");
  ASSERT_TRUE(tf.ok()) << tf.error().message;
  const BrickStore& st = **store;
  const CutTree tree = CutTree::fromLayout(st.layout(), st.distortions(*tf), st.transparency(*tf));
  BrickCacheOptions o;
  o.capacity = 80;
  o.reads_per_frame = 16;
  o.lockstep = true;
  auto shared_cache = BrickCache::create(&st, tree, o);
  auto own_cache = BrickCache::create(&st, tree, o);
  ASSERT_TRUE(shared_cache.ok() && own_cache.ok());
  const CutBudgets budgets{.max_bricks = 32, .max_uploads = 8};
  CutSession shared(st, CutTree(tree), budgets);
  CutSession own(st, *tf, budgets);
  EXPECT_TRUE(shared.tree().sharesTopology(tree));
  EXPECT_FALSE(own.tree().sharesTopology(tree));
  shared.attachCache(shared_cache->get());
  own.attachCache(own_cache->get());
  std::size_t changes = 0, misses = 0;
  for (int i = 0; i < 60; ++i) {
    const double a = 0.05 * i;
    const Pose pose{{0.4 * std::sin(a), 0.1 * std::cos(0.7 * a), 0.9 - 0.01 * i},
                    glm::normalize(glm::angleAxis(0.3 * std::sin(a), glm::dvec3(0, 1, 0)))};
    const CutDelta ds = shared.step(pose), d_own = own.step(pose);
    ASSERT_EQ(shared.cut(), own.cut()) << "frame " << i;
    ASSERT_EQ(ds.entered, d_own.entered) << "frame " << i;
    ASSERT_EQ(shared.lastCacheStats().misses, own.lastCacheStats().misses) << "frame " << i;
    const Importance imp{pointOfInterest(pose, st.info()), 1.0, {}};
    const double e_shared = cutError(shared.tree(), shared.cut(), imp), e_own = cutError(own.tree(), own.cut(), imp);
    ASSERT_EQ(e_shared, e_own) << "frame " << i;
    changes += !ds.entered.empty();
    misses += shared.lastCacheStats().misses;
  }
  EXPECT_GT(changes, 5u) << "the path must move the cut, or the comparison proves nothing";
  EXPECT_GT(misses, 0u) << "the cache must refuse splits, or the hooks are not exercised";
  EXPECT_TRUE(shared.tree().sharesTopology(tree));
}

// openScene's streaming setup keeps the tree its cache was made from until the frame loop's
// session takes it over: the session's D and transparency are the scene TF's, and the setup holds
// no third copy once the loop runs (a later loop builds its own tree again).
TEST(FrameLoop, StreamingSetupHandsItsTreeToTheSession) {
  ScratchDir dir("frame-loop-stream-tree");
  writeScene(dir);
  app::SceneSetupOptions so{.scene = (dir / "s.json").string(), .print_device = false};
  so.stream.mode = "extended";
  so.stream.ram_bricks = 64;
  auto setup = app::openScene(so);
  ASSERT_TRUE(setup) << setup.error().message;
  ASSERT_TRUE((*setup)->cut_tree.has_value()) << "a streaming setup keeps the cache's tree for its session";
  const BrickStore& store = *(*setup)->store;
  const CutTree ref = CutTree::fromLayout(store.layout(), store.distortions((*setup)->scene.tf),
                                          store.transparency((*setup)->scene.tf));
  const std::vector<double> d = ref.distortions();
  for (int run = 0; run < 2; ++run) {
    std::size_t checked = 0;
    app::FrameLoopOptions loop{.max_frames = 4, .fixed_uploads = 8};
    loop.on_cut = [&](std::uint32_t, const CutSession& s) {
      ASSERT_EQ(s.tree().distortions(), d);
      for (std::uint32_t id = 0; id < s.tree().size(); ++id) ASSERT_EQ(s.tree().transparent(id), ref.transparent(id)) << id;
      ++checked;
    };
    StandInHeadset headset(4);
    NullSink sink;
    auto ran = app::runFrameLoop(**setup, headset, sink, loop);
    ASSERT_TRUE(ran) << ran.error().message;
    EXPECT_EQ(checked, 4u);
    EXPECT_FALSE((*setup)->cut_tree.has_value()) << "run " << run << ": the session took the tree over";
  }
}

}  // namespace
}  // namespace volroam
