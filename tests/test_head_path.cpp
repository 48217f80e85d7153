// Head-path format (parse, write, round trip, every bad line with its line number), the replay
// pose source, eye derivation and the OpenXR-style projection.
#include <gtest/gtest.h>

#include <fstream>
#include <numbers>
#include <sstream>

#include <glm/gtc/matrix_transform.hpp>

#include "tests/test_support.h"
#include "xr/head_path.h"

namespace volroam::xr {
namespace {

using test::ScratchDir;

std::string withHeader(const std::string& body) { return "volroam-head-path 1\n" + body; }

// The error message of parsing `text` as "p.path"; fails the test when it parses.
std::string parseError(const std::string& text) {
  auto r = parseHeadPath(text, "p.path");
  EXPECT_FALSE(r.ok()) << "parsed: " << text;
  return r.ok() ? std::string() : r.error().message;
}

HeadPathFrame sampleFrame(double t, bool eyes) {
  HeadPathFrame f;
  f.time = t;
  f.head.position = {0.1 * t, 1.6, 2.0 - 0.3 * t};
  f.head.orientation =
      glm::normalize(glm::angleAxis(0.2 * t + 0.1, glm::normalize(glm::dvec3(0.3, 1.0, 0.1))));
  if (eyes)
    f.eyes = std::array<EyeSample, 2>{EyeSample{eyePoseFromHead(f.head, 0), Fov{-0.79, 0.71, 0.75, -0.8}},
                                      EyeSample{eyePoseFromHead(f.head, 1), Fov{-0.71, 0.79, 0.75, -0.8}}};
  return f;
}

std::string readAll(const std::filesystem::path& p) {
  std::ifstream in(p);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

TEST(HeadPath, WriteThenReadEquals) {
  ScratchDir dir("head_path_round_trip");
  std::vector<HeadPathFrame> frames;
  for (int i = 0; i < 7; ++i) frames.push_back(sampleFrame(i / 30.0, i % 2 == 1));
  {
    auto w =
        HeadPathWriter::create(dir / "r.path", {.flush_every_frames = 3, .comment = "scene x\ndevice y"});
    ASSERT_TRUE(w.ok()) << w.error().message;
    for (const auto& f : frames) ASSERT_TRUE(w->append(f).ok());
    EXPECT_EQ(w->framesWritten(), frames.size());
  }
  auto path = loadHeadPath(dir / "r.path");
  ASSERT_TRUE(path.ok()) << path.error().message;
  ASSERT_EQ(path->frames.size(), frames.size());
  for (std::size_t i = 0; i < frames.size(); ++i) EXPECT_EQ(path->frames[i], frames[i]) << "frame " << i;
  EXPECT_NE(readAll(dir / "r.path").find("# device y\n"), std::string::npos);
}

TEST(HeadPath, WriterFlushesEveryNFrames) {
  ScratchDir dir("head_path_flush");
  HeadPathWriterOptions options;
  options.flush_every_frames = 2;
  auto w = HeadPathWriter::create(dir / "f.path", options);
  ASSERT_TRUE(w.ok());
  ASSERT_TRUE(w->append(sampleFrame(0.0, false)).ok());
  // Not yet flushed: only the header is on disk (what a crash now would keep).
  EXPECT_EQ(readAll(dir / "f.path"), "volroam-head-path 1\n");
  ASSERT_TRUE(w->append(sampleFrame(0.1, false)).ok());
  auto on_disk = parseHeadPath(readAll(dir / "f.path"), "f.path");
  ASSERT_TRUE(on_disk.ok()) << on_disk.error().message;
  EXPECT_EQ(on_disk->frames.size(), 2u);
}

TEST(HeadPath, WriterRejectsBackwardsTimeAndNaN) {
  ScratchDir dir("head_path_writer_bad");
  auto w = HeadPathWriter::create(dir / "b.path");
  ASSERT_TRUE(w.ok());
  ASSERT_TRUE(w->append(sampleFrame(1.0, false)).ok());
  auto back = w->append(sampleFrame(0.5, false));
  ASSERT_FALSE(back.ok());
  EXPECT_NE(back.error().message.find("goes backwards"), std::string::npos) << back.error().message;
  HeadPathFrame nan = sampleFrame(2.0, false);
  nan.head.position.y = std::nan("");
  auto bad = w->append(nan);
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.error().message.find("non-finite"), std::string::npos);
  ASSERT_TRUE(w->close().ok());
  auto path = loadHeadPath(dir / "b.path");
  ASSERT_TRUE(path.ok());
  EXPECT_EQ(path->frames.size(), 1u);
}

TEST(HeadPath, WriterCannotCreateNamesTheFile) {
  auto w = HeadPathWriter::create("/nonexistent-dir/x.path");
  ASSERT_FALSE(w.ok());
  EXPECT_NE(w.error().message.find("/nonexistent-dir/x.path: cannot create"), std::string::npos);
}

TEST(HeadPath, CommentsBlankLinesAndCrLf) {
  auto p = parseHeadPath(
      "# recorded by hand\n\nvolroam-head-path 1  # header\r\n"
      "0 0 1.6 2 0 0 0 1   # first\r\n  # indented comment\n"
      "0.5 0 1.6 1.5 0 0 0 1\n0.5 0 1.6 1.4 0 0 0 1\n",
      "c.path");
  ASSERT_TRUE(p.ok()) << p.error().message;
  ASSERT_EQ(p->frames.size(), 3u);  // equal times are allowed
  EXPECT_EQ(p->frames[1].head.position.z, 1.5);
  EXPECT_FALSE(p->frames[0].eyes.has_value());
}

TEST(HeadPath, SmallQuaternionDeviationIsNormalised) {
  auto p = parseHeadPath(withHeader("0 0 0 0 0 0 0 1.0004\n"), "n.path");
  ASSERT_TRUE(p.ok()) << p.error().message;
  EXPECT_NEAR(glm::length(p->frames[0].head.orientation), 1.0, 1e-15);
}

TEST(HeadPath, BadLinesNameFileAndLine) {
  EXPECT_EQ(parseError(withHeader("0 0 0 0 0 0 0 1\n0 0 0\n")).rfind("p.path:3: 3 fields, want 8", 0), 0u);
  EXPECT_EQ(parseError(withHeader("# c\n0 0 0 0 0 0 0 1 9\n")).rfind("p.path:3: 9 fields", 0), 0u);
  EXPECT_EQ(parseError(withHeader("0 0 1.6 abc 0 0 0 1\n")), "p.path:2: field 4 (pz): 'abc' is not a number");
  EXPECT_EQ(parseError(withHeader("0 0 1.6 1e 0 0 0 1\n")), "p.path:2: field 4 (pz): '1e' is not a number");
  EXPECT_EQ(parseError(withHeader("0 nan 1.6 2 0 0 0 1\n")),
            "p.path:2: field 2 (px): 'nan' is not a finite number");
  EXPECT_EQ(parseError(withHeader("0 0 1.6 2 0 0 0 inf\n")),
            "p.path:2: field 8 (qw): 'inf' is not a finite number");
  EXPECT_EQ(parseError(withHeader("\n0 0 1.6 2 0 0 0 0.5\n"))
                .rfind("p.path:3: head quaternion (qx qy qz qw) has length 0.5, want 1 within 0.001", 0),
            0u);
  EXPECT_EQ(parseError(withHeader("0 0 1.6 2 0 0 0 0\n")).rfind("p.path:2: head quaternion", 0), 0u);
}

TEST(HeadPath, BadEyeDataNamesFieldAndLine) {
  const std::string head = "0 0 1.6 2 0 0 0 1";
  const std::string eye = " -0.03 1.6 2 0 0 0 1 -0.7 0.7 0.7 -0.7";
  const std::string good = head + " left" + eye + " right" + eye;
  ASSERT_TRUE(parseHeadPath(withHeader(good + "\n"), "p.path").ok());
  EXPECT_EQ(parseError(withHeader(head + " lft" + eye + " right" + eye + "\n"))
                .rfind("p.path:2: field 9 must be 'left' and field 21 'right' (found 'lft' and 'right')", 0),
            0u);
  EXPECT_EQ(parseError(withHeader(head + " left" + eye + " right -0.03 1.6 2 0 0 0 1 x 0.7 0.7 -0.7\n")),
            "p.path:2: field 29 (right.angleLeft): 'x' is not a number");
  EXPECT_EQ(parseError(withHeader(head + " left -0.03 1.6 2 0 0 0 3 -0.7 0.7 0.7 -0.7 right" + eye + "\n"))
                .rfind("p.path:2: left quaternion", 0),
            0u);
  EXPECT_EQ(parseError(withHeader(head + " left -0.03 1.6 2 0 0 0 1 0.7 -0.7 0.7 -0.7 right" + eye + "\n")),
            "p.path:2: left eye: angleLeft must be smaller than angleRight");
  EXPECT_EQ(parseError(withHeader(head + " left" + eye + " right -0.03 1.6 2 0 0 0 1 -0.7 0.7 -0.7 0.7\n")),
            "p.path:2: right eye: angleDown must be smaller than angleUp");
  EXPECT_EQ(parseError(withHeader(head + " left -0.03 1.6 2 0 0 0 1 -1.6 0.7 0.7 -0.7 right" + eye + "\n")),
            "p.path:2: left eye: field-of-view angles must be finite radians inside (-pi/2, pi/2)");
}

TEST(HeadPath, TimeGoingBackwards) {
  EXPECT_EQ(parseError(withHeader("0 0 0 0 0 0 0 1\n# gap\n2 0 0 0 0 0 0 1\n1.5 0 0 0 0 0 0 1\n")),
            "p.path:5: time 1.5 s goes backwards (line 4 has 2 s)");
}

TEST(HeadPath, HeaderAndEmptyFile) {
  EXPECT_EQ(parseError("0 0 0 0 0 0 0 1\n"),
            "p.path:1: expected the header line 'volroam-head-path 1' before any data");
  EXPECT_EQ(parseError("# only\nvolroam-head-path 2\n"),
            "p.path:2: unsupported head-path version '2' (this build reads version 1)");
  EXPECT_EQ(parseError("# nothing\n"), "p.path: empty head path (no header line 'volroam-head-path 1')");
  EXPECT_EQ(parseError("volroam-head-path 1\n"), "p.path: the head path has no frames");
  auto missing = loadHeadPath("/nonexistent/none.path");
  ASSERT_FALSE(missing.ok());
  EXPECT_EQ(missing.error().message.rfind("/nonexistent/none.path: cannot open head path", 0), 0u);
}

TEST(PoseSource, EyesFromHead) {
  const Pose head{{0.2, 1.6, 1.0}, glm::angleAxis(0.7, glm::dvec3(0, 1, 0))};
  const FrameViews v = framesFromHead(1.25, head, symmetricFov());
  EXPECT_NEAR(glm::distance(v.eyes[0].position, v.eyes[1].position), 0.063, 1e-12);
  EXPECT_NEAR(glm::length(0.5 * (v.eyes[0].position + v.eyes[1].position) - head.position), 0.0, 1e-12);
  // Left eye on the head's -x side, both looking down the head's -z.
  const glm::dvec3 head_x = head.orientation * glm::dvec3(1, 0, 0);
  EXPECT_NEAR(glm::dot(v.eyes[1].position - v.eyes[0].position, head_x), 0.063, 1e-12);
  const glm::dvec3 forward = head.orientation * glm::dvec3(0, 0, -1);
  for (const EyeView& e : v.eyes) {
    const glm::dvec3 ahead = e.position + 2.0 * forward;
    const glm::dvec4 in_eye = e.eye_from_world * glm::dvec4(ahead, 1.0);
    EXPECT_NEAR(in_eye.x, 0.0, 1e-12);
    EXPECT_NEAR(in_eye.y, 0.0, 1e-12);
    EXPECT_NEAR(in_eye.z, -2.0, 1e-12);
  }
  // The eye's own origin maps to the eye-space origin.
  const glm::dvec4 o = v.eyes[0].eye_from_world * glm::dvec4(v.eyes[0].position, 1.0);
  EXPECT_NEAR(glm::length(glm::dvec3(o)), 0.0, 1e-12);
}

glm::dvec3 ndc(const glm::dmat4& clip_from_eye, const glm::dvec3& eye_point) {
  const glm::dvec4 c = clip_from_eye * glm::dvec4(eye_point, 1.0);
  return glm::dvec3(c) / c.w;
}

TEST(Projection, ViewAxisLandsAtImageCentre) {
  const glm::dmat4 p = clipFromEye(symmetricFov(90.0));
  const glm::dvec3 c = ndc(p, {0.0, 0.0, -3.0});
  EXPECT_NEAR(c.x, 0.0, 1e-12);
  EXPECT_NEAR(c.y, 0.0, 1e-12);
  // Asymmetric: the axis is off centre, by the tangents.
  const Fov f{-0.8, 0.6, 0.7, -0.5};
  const glm::dvec3 a = ndc(clipFromEye(f), {0.0, 0.0, -3.0});
  const double l = std::tan(-0.8), r = std::tan(0.6);
  EXPECT_NEAR(a.x, -(r + l) / (r - l), 1e-12);
}

TEST(Projection, FovEdgesMapToNdcPlusMinusOne) {
  const Fov f{-0.8, 0.6, 0.7, -0.5};
  for (const DepthRange depth : {DepthRange::Standard, DepthRange::Reversed}) {
    const glm::dmat4 p = clipFromEye(f, {.near_metres = 0.05, .far_metres = 100.0, .depth = depth});
    const double z = -2.0;
    EXPECT_NEAR(ndc(p, {std::tan(f.angle_left) * -z, 0, z}).x, -1.0, 1e-12);
    EXPECT_NEAR(ndc(p, {std::tan(f.angle_right) * -z, 0, z}).x, 1.0, 1e-12);
    EXPECT_NEAR(ndc(p, {0, std::tan(f.angle_up) * -z, z}).y, -1.0, 1e-12);  // Vulkan: top row is -1
    EXPECT_NEAR(ndc(p, {0, std::tan(f.angle_down) * -z, z}).y, 1.0, 1e-12);
    const double near_depth = ndc(p, {0, 0, -0.05}).z, far_depth = ndc(p, {0, 0, -100.0}).z;
    EXPECT_NEAR(near_depth, depth == DepthRange::Standard ? 0.0 : 1.0, 1e-12);
    EXPECT_NEAR(far_depth, depth == DepthRange::Standard ? 1.0 : 0.0, 1e-9);
  }
  const glm::dmat4 inf =
      clipFromEye(f, {.near_metres = 0.1, .far_metres = INFINITY, .depth = DepthRange::Reversed});
  EXPECT_NEAR(ndc(inf, {0, 0, -0.1}).z, 1.0, 1e-12);
  EXPECT_NEAR(ndc(inf, {0, 0, -1e9}).z, 0.0, 1e-9);
}

TEST(Projection, SymmetricMatchesTheRayCastersPerspective) {
  // renderer/stereo_view.cpp builds perspectiveRH_ZO(fov, aspect 1, 0.01, 1000) with y flipped:
  // a symmetric Fov must give the same matrix, so FrameViews feed the renderer unchanged.
  glm::dmat4 expected = glm::perspectiveRH_ZO(glm::radians(90.0), 1.0, 0.01, 1000.0);
  expected[1][1] *= -1.0;
  const glm::dmat4 actual = clipFromEye(symmetricFov(90.0));
  for (int c = 0; c < 4; ++c)
    for (int r = 0; r < 4; ++r) EXPECT_NEAR(actual[c][r], expected[c][r], 1e-12) << c << "," << r;
}

TEST(Replay, PlaysEveryFrameWithRecordedTimes) {
  HeadPath path;
  path.name = "mem.path";
  path.frames = {sampleFrame(0.0, false), sampleFrame(0.04, true), sampleFrame(0.1, false)};
  ReplaySettings settings;
  settings.fov = symmetricFov(80.0);
  settings.frame_budget_ms = 33.0;
  ReplayPoseSource source(path, settings);
  EXPECT_EQ(source.describe(), "head path mem.path (3 frames, 0.1 s)");
  for (std::size_t i = 0; i < 3; ++i) {
    auto v = source.next();
    ASSERT_TRUE(v.ok());
    ASSERT_TRUE(v->has_value());
    const FrameViews& f = **v;
    EXPECT_EQ(f.time, path.frames[i].time);
    EXPECT_EQ(f.head, path.frames[i].head);
    EXPECT_EQ(f.frame_budget_ms, 33.0);
    EXPECT_TRUE(f.pose_valid);
    if (path.frames[i].eyes) {  // recorded eyes are used as they are
      EXPECT_EQ(f.eyes[0].fov, (*path.frames[i].eyes)[0].fov);
      EXPECT_EQ(f.eyes[1].position, (*path.frames[i].eyes)[1].pose.position);
    } else {
      EXPECT_EQ(f.eyes[0].fov, symmetricFov(80.0));
      EXPECT_NEAR(glm::distance(f.eyes[0].position, f.eyes[1].position), 0.063, 1e-12);
    }
  }
  auto end = source.next();
  ASSERT_TRUE(end.ok());
  EXPECT_FALSE(end->has_value());
}

TEST(DefaultPath, ApproachesLooksAroundAndPassesThrough) {
  auto path = loadHeadPath(std::filesystem::path(VOLROAM_SOURCE_DIR) / "scenes/paths/default.path");
  ASSERT_TRUE(path.ok()) << path.error().message;
  ASSERT_EQ(path->frames.size(), 240u);
  const auto inside = [](const glm::dvec3& p) {
    return glm::all(glm::lessThan(glm::abs(p), glm::dvec3(0.5)));
  };
  EXPECT_FALSE(inside(path->frames.front().head.position));
  EXPECT_FALSE(inside(path->frames.back().head.position));
  int frames_inside = 0;
  double max_step = 0.0, max_turn = 0.0;
  for (std::size_t i = 0; i < path->frames.size(); ++i) {
    const HeadPathFrame& f = path->frames[i];
    EXPECT_NEAR(f.time, double(i) / 30.0, 1e-6);
    frames_inside += inside(f.head.position) ? 1 : 0;
    if (i == 0) continue;
    const HeadPathFrame& g = path->frames[i - 1];
    max_step = std::max(max_step, glm::distance(f.head.position, g.head.position));
    max_turn = std::max(
        max_turn, 2.0 * std::acos(std::min(1.0, std::abs(glm::dot(f.head.orientation, g.head.orientation)))));
  }
  EXPECT_GT(frames_inside, 20);
  EXPECT_LT(max_step, 0.05);  // metres per frame: smooth, no jumps
  EXPECT_LT(max_turn, 0.06);  // radians per frame
}

}  // namespace
}  // namespace volroam::xr
