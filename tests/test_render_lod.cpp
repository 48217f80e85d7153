// LOD transitions on a volume whose levels agree exactly (issue 5): a linear ramp in x, for which
// the 2x2x2 box down-sampling of brick_builder.cpp gives every coarser level the same field (at
// its own sample centres, which trilinear interpolation then reproduces). On such a volume any
// transition between levels must leave the image as it is without one; a difference is a bug in
// the transition (a half-voxel offset between the levels' sample centres, apron or border
// handling, the wrong neighbour, the zone width in the wrong units), not the data. A striped TF
// makes the image sensitive to small shifts of the field (a stripe is 6 voxels); it is
// transparent within 6 voxels of the volume's x ends, where each level clamps at its own outermost
// sample centre (in y and z the field is constant, so clamping changes nothing there).
// 112 x 56 x 56 voxels in bricks of 16 (4 levels), 48 x 48 pixels per eye, lavapipe, validation on.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "renderer/cut_session.h"
#include "renderer/image_metric.h"
#include "renderer/ray_caster.h"
#include "tests/gpu_test_support.h"
#include "tests/test_support.h"
#include "volume/brick_builder.h"
#include "volume/brick_store.h"
#include "volume/cut_tree.h"
#include "volume/transfer_function.h"
#include "volume/volume_source.h"

namespace volroam::test {
namespace {

constexpr glm::u32vec3 kDims{112, 56, 56};
constexpr std::uint32_t kBrick = 16;  // interior 14: levels of 14, 28, 56, 112 voxels per brick
constexpr std::uint32_t kPixels = 48;
constexpr double kSlope = 512.0;      // internal units per voxel along x
constexpr double kOffset = 1024.0;
constexpr double kStripe = 6.0 * kSlope;

// The ramp at a point in finest-voxel coordinates (voxel x has its centre at x + 0.5).
double ramp(double x) { return kOffset + kSlope * (x - 0.5); }

// The ramp sampled at voxel centres. Every sum the down-sampling takes is even, so each coarser
// sample is exact, with no rounding.
std::unique_ptr<InMemoryVolume> rampVolume() {
  VolumeInfo info;
  info.dims = kDims;
  info.description = "linear ramp";
  std::vector<Scalar> samples(std::size_t(kDims.x) * kDims.y * kDims.z);
  std::size_t i = 0;
  for (std::uint32_t z = 0; z < kDims.z; ++z)
    for (std::uint32_t y = 0; y < kDims.y; ++y)
      for (std::uint32_t x = 0; x < kDims.x; ++x)
        samples[i++] = static_cast<Scalar>(ramp(x + 0.5));
  return std::make_unique<InMemoryVolume>(info, std::move(samples));
}

// Colour stripes (warm, cold) half a stripe each at a constant thin opacity, transparent within
// a stripe of the x ends.
TransferFunction stripedTf() {
  std::vector<TfPoint> points;
  const double lo = ramp(kStripe / kSlope), hi = ramp(kDims.x - kStripe / kSlope);
  points.push_back({lo, {1.0, 0.55, 0.15, 0.0}});
  for (int k = 0; lo + k * 0.5 * kStripe <= hi; ++k) {
    const bool warm = k % 2 == 0;
    points.push_back({lo + k * 0.5 * kStripe, warm ? glm::dvec4(1.0, 0.55, 0.15, 0.04) : glm::dvec4(0.1, 0.35, 1.0, 0.04)});
  }
  points.push_back({hi, {0.1, 0.35, 1.0, 0.0}});
  auto tf = TransferFunction::create(points);
  VR_CHECK(tf.ok(), "striped TF");
  return std::move(tf).value();
}

class LodRampTest : public GpuTest {
 protected:
  static void SetUpTestSuite() {
    dir_ = new ScratchDir("render-lod");
    auto volume = rampVolume();
    VR_CHECK(buildBrickStore(*volume, *dir_ / "ramp.vrs", {.brick_size = kBrick}).ok(), "ramp store");
    auto store = BrickStore::open(*dir_ / "ramp.vrs");
    VR_CHECK(store.ok(), "ramp store opens");
    store_ = std::move(store).value().release();
    tf_ = new TransferFunction(stripedTf());
  }
  static void TearDownTestSuite() {
    delete tf_;
    delete store_;
    delete dir_;
  }
  void TearDown() override {
    renderer_.reset();
    GpuTest::TearDown();
  }

  // The cut of the nodes at the level `want` gives them (descending from the root while a node
  // is coarser than that).
  static std::vector<std::uint32_t> cutBy(const std::function<int(const OctreeNode&)>& want) {
    const OctreeLayout& layout = store_->layout();
    std::vector<std::uint32_t> cut;
    std::function<void(std::uint32_t)> visit = [&](std::uint32_t id) {
      const OctreeNode& n = layout.node(id);
      if (n.isLeaf() || n.level >= want(n)) {
        cut.push_back(id);
        return;
      }
      for (std::uint32_t c = n.first_child; c < n.first_child + n.child_count; ++c) visit(c);
    };
    visit(0);
    return cut;
  }

  StereoImage draw(const std::vector<std::uint32_t>& cut, LodTransition transition, float zone = 1.0f) {
    if (!renderer_) {
      auto r = Renderer::create(*ctx_, *store_, *tf_,
                                {.width = kPixels, .height = kPixels, .atlas = {.max_bricks = 160, .max_uploads = 160}});
      VR_CHECK(r.ok(), "renderer");
      renderer_ = std::move(r).value();
    }
    const glm::dquat tilt = glm::angleAxis(0.35, glm::normalize(glm::dvec3(1.0, 2.0, 0.0)));
    const Pose pose{tilt * glm::dvec3(0.0, 0.0, 0.8), tilt};
    const RayCastSettings settings{.sampling = SamplingMode::Constant, .base_step = 0.5f,
                                   .ert_threshold = kNoEarlyTermination, .lod_transition = transition,
                                   .transition_zone = zone};
    auto frame = renderer_->render({.cut = cut, .view = stereoView(pose, 1.0), .settings = settings, .readback = true});
    VR_CHECK(frame.ok(), "frame");
    return *frame->image;
  }

  static ScratchDir* dir_;
  static BrickStore* store_;
  static TransferFunction* tf_;
  std::unique_ptr<Renderer> renderer_;
};

ScratchDir* LodRampTest::dir_ = nullptr;
BrickStore* LodRampTest::store_ = nullptr;
TransferFunction* LodRampTest::tf_ = nullptr;

double meanAlpha(const StereoImage& image) {
  double sum = 0.0;
  for (std::size_t i = 3; i < image.rgba.size(); i += 4) sum += static_cast<double>(image.rgba[i]);
  return sum / static_cast<double>(image.rgba.size() / 4);
}

// The precondition of the next test: every brick of every level holds the ramp at its samples'
// centres (apron included, except where it is clamped at the volume's x ends).
TEST_F(LodRampTest, EveryLevelHoldsTheRampExactly) {
  const OctreeLayout& layout = store_->layout();
  ASSERT_EQ(layout.finest(), 3);
  std::vector<Scalar> brick(std::size_t(kBrick) * kBrick * kBrick);
  std::size_t checked = 0;
  for (std::uint32_t id = 0; id < layout.nodeCount(); ++id) {
    const OctreeNode& n = layout.node(id);
    ASSERT_TRUE(store_->readBrick(id, brick.data()).ok());
    const double scale = layout.scale(n.level);
    for (std::uint32_t i = 0; i < kBrick; ++i) {
      const double centre = n.voxel_lo.x + (double(i) - 0.5) * scale;  // texel i = sample i - 1 (the apron)
      if (centre < 0.5 * scale || centre > kDims.x - 0.5 * scale) continue;
      for (std::uint32_t k = 0; k < kBrick; k += kBrick - 1)
        for (std::uint32_t j = 0; j < kBrick; j += kBrick - 1) {
          ASSERT_EQ(double(brick[(std::size_t(k) * kBrick + j) * kBrick + i]), ramp(centre)) << "node " << id << ", texel " << i;
          ++checked;
        }
    }
  }
  EXPECT_GT(checked, layout.nodeCount() * kBrick);
}

// Every transition against none, on cuts with one-level borders (x = 28 and 56), a two-level
// border (x = 56), and a coarse brick inside finer ones (faces, edges and corners): the same
// image within what texel filtering rounds.
TEST_F(LodRampTest, TransitionsChangeNothingWhereTheLevelsAgree) {
  const int f = store_->layout().finest();
  struct Cut {
    const char* name;
    std::vector<std::uint32_t> nodes;
  };
  const Cut cuts[] = {
      {"ladder 3|2|1", cutBy([&](const OctreeNode& n) { return n.voxel_lo.x < 28 ? f : n.voxel_lo.x < 56 ? f - 1 : f - 2; })},
      {"jump 3|1", cutBy([&](const OctreeNode& n) { return n.voxel_lo.x < 56 ? f : f - 2; })},
      {"coarse brick inside", cutBy([&](const OctreeNode& n) {
         const bool inside = n.voxel_lo.x >= 28 && n.voxel_hi.x <= 56 && n.voxel_lo.y >= 28 && n.voxel_lo.z >= 28;
         return inside ? f - 1 : f;
       })},
  };
  struct Transition {
    LodTransition t;
    float zone;
    const char* name;
  };
  const Transition transitions[] = {{LodTransition::Narrow, 1.0f, "narrow"},
                                    {LodTransition::Zone, 1.0f, "zone 1"},
                                    {LodTransition::Zone, 0.5f, "zone 0.5"},
                                    {LodTransition::Zone, 0.25f, "zone 0.25"}};
  for (const Cut& cut : cuts) {
    const StereoImage none = draw(cut.nodes, LodTransition::None);
    EXPECT_GT(meanAlpha(none), 0.15) << cut.name;  // measured 0.22 (with the background)
    for (const Transition& t : transitions) {
      const StereoImage img = draw(cut.nodes, t.t, t.zone);
      const ImageDifference d = compareImages(img, none);
      std::printf("%-20s %-10s against none: dE mean %.4f p95 %.4f max %.4f\n", cut.name, t.name, d.mean, d.p95, d.max);
      // Measured 0.0001 at most; a rebuilt coarser level off by half a sample near the brick
      // faces (the zone before this test) gave max 0.9..5.3 and mean up to 0.07.
      EXPECT_LT(d.mean, 0.005) << cut.name << ", " << t.name;
      EXPECT_LT(d.max, 0.05) << cut.name << ", " << t.name;
      if (HasFailure()) {
        const auto out = std::filesystem::temp_directory_path() / "volroam-render-failures";
        std::filesystem::create_directories(out);
        const std::string stem = std::string("lod-ramp-") + t.name;
        (void)writeStereoPng(img, out / (stem + "-actual.png"));
        (void)writeStereoPng(none, out / (stem + "-none.png"));
        (void)writeHeatMapPng(d, kPixels, kPixels, 2.0, out / (stem + "-dE.png"));
      }
    }
  }
}

// The seam measure on synthetic error fields (no GPU): against a flat grey reference, an image
// whose error steps from 0 to E at one column gives the 5 x 5 low-passed field's gradient E / 5
// on four of the five masked columns and E / 10 on the fifth (0.18 E), the same step spread
// linearly over 20 columns about a fifth of that, and a constant error none.
TEST(SeamMeasure, StepAgainstRampAgainstConstant) {
  const std::uint32_t w = 40, h = 12, border = 20;
  const auto image = [&](const std::function<float(std::uint32_t)>& grey) {
    StereoImage img{.width = w, .height = h, .rgba = std::vector<float>(std::size_t(w) * h * 2 * 4)};
    for (std::size_t i = 0; i < img.rgba.size() / 4; ++i) {
      const float v = grey(static_cast<std::uint32_t>(i % w));
      img.rgba[i * 4] = img.rgba[i * 4 + 1] = img.rgba[i * 4 + 2] = v;
      img.rgba[i * 4 + 3] = 1.0f;
    }
    return img;
  };
  const float lo = 0.2f, hi = 0.3f;
  const StereoImage reference = image([&](std::uint32_t) { return lo; });
  const StereoImage step = image([&](std::uint32_t x) { return x < border ? lo : hi; });
  const StereoImage ramp = image([&](std::uint32_t x) {
    const float t = std::clamp((float(x) - float(border - 10) + 0.5f) / 20.0f, 0.0f, 1.0f);
    return lo + (hi - lo) * t;
  });
  const StereoImage constant = image([&](std::uint32_t) { return hi; });
  std::vector<std::uint8_t> mask(std::size_t(w) * h * 2, 0);
  for (std::size_t i = 0; i < mask.size(); ++i) {
    const long x = long(i % w);
    mask[i] = std::abs(x - long(border)) <= 2 ? 1 : 0;
  }
  const double e = compareImages(constant, reference).mean;  // the step's height in dE
  const BorderDifference at_step = compareAtBorder(step, reference, mask);
  const BorderDifference at_ramp = compareAtBorder(ramp, reference, mask);
  const BorderDifference at_constant = compareAtBorder(constant, reference, mask);
  std::printf("step E = %.3f: seam step %.4f, ramp %.4f, constant %.4f; border dE step %.3f\n", e, at_step.seam,
              at_ramp.seam, at_constant.seam, at_step.de_mean);
  EXPECT_GT(e, 1.0);
  EXPECT_NEAR(at_step.seam, 0.18 * e, 1e-6 * e);
  EXPECT_NEAR(at_step.de_mean, 0.6 * e, 1e-6 * e);  // columns 18, 19 at 0; 20, 21, 22 at E
  EXPECT_LT(at_ramp.seam, 0.4 * at_step.seam);
  EXPECT_GT(at_ramp.seam, 0.0);
  EXPECT_LT(at_constant.seam, 1e-9);
}

}  // namespace
}  // namespace volroam::test
