// The OCIO display transform on the GPU (issue 6): the renderer with the baked display LUT against
// OpenColorIO's own CPU processor applied to the same frame rendered scene-linear, for the plain
// sRGB view and the ACES tone-mapping view; PNGs and the image metric take display-referred images
// as they are (nothing is encoded twice); and the first-opaque-hit point of interest.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <optional>
#include <random>

#include "renderer/colour_management.h"
#include "renderer/context.h"
#include "renderer/image_metric.h"
#include "renderer/ray_caster.h"
#include "tests/gpu_test_support.h"
#include "tests/test_support.h"
#include "volume/brick_builder.h"
#include "volume/colour.h"
#include "volume/volume_source.h"

namespace volroam::test {
namespace {

const std::filesystem::path kProjectConfig = std::filesystem::path(VOLROAM_SOURCE_DIR) / "scenes/ocio/config.ocio";

// A head phantom under a TF of many random linear colours and opacities, so one frame holds
// thousands of different scene-linear colours in [0, 1] (composited, premultiplied over black).
class DisplayTransformTest : public GpuTest {
 protected:
  void SetUp() override {
    GpuTest::SetUp();
    if (IsSkipped()) return;
    if (const char* env = std::getenv("OCIO")) GTEST_SKIP() << "$OCIO is set (" << env << "): the test needs the project config";
    auto cm = ColourManagement::load(kProjectConfig);
    ASSERT_TRUE(cm.ok()) << cm.error().message;
    cm_.emplace(std::move(cm).value());
    const auto path = dir_ / "head-32.vrs";
    auto source = openVolume("head:32");
    ASSERT_TRUE(source.ok());
    ASSERT_TRUE(buildBrickStore(**source, path).ok());
    auto store = BrickStore::open(path);
    ASSERT_TRUE(store.ok());
    store_ = std::move(store).value();
    std::mt19937 rng(61);
    std::uniform_real_distribution<double> unit(0.0, 1.0);
    std::vector<TfPoint> points{{-1024.0, {0.0, 0.0, 0.0, 0.0}}};
    for (int i = 1; i <= 16; ++i)
      points.push_back({-1024.0 + i * 4095.0 / 16.0, {unit(rng), unit(rng), unit(rng), 0.05 + 0.6 * unit(rng)}});
    auto tf = TransferFunction::create(points, ColourSpace::LinearRec709, 4.0);
    ASSERT_TRUE(tf.ok()) << tf.error().message;
    tf_ = std::move(tf).value();
  }
  StereoImage render(const DisplayLut* lut) {
    constexpr std::uint32_t kSize = 40;
    auto r = Renderer::create(*ctx_, *store_, tf_,
                              {.width = kSize, .height = kSize, .atlas = {.max_bricks = 8, .max_uploads = 8},
                               .plain_volume = true, .display_lut = lut});
    VR_CHECK(r.ok(), "renderer for the display test");
    const glm::dquat tilt = glm::angleAxis(0.3, glm::normalize(glm::dvec3(1.0, 1.0, 0.0)));
    const Pose pose{tilt * glm::dvec3(0.0, 0.0, 0.9), tilt};
    auto frame = (*r)->render({.cut = {}, .view = stereoView(pose, 1.0),
                               .settings = {.sampling = SamplingMode::Constant, .base_step = 0.5f},
                               .plain = true, .readback = true});
    VR_CHECK(frame.ok(), "display test frame");
    return *frame->image;
  }

  std::optional<ColourManagement> cm_;
  ScratchDir dir_{"display-transform"};
  std::unique_ptr<BrickStore> store_;
  TransferFunction tf_;
};

struct Deviation {
  float max = 0.0f, mean = 0.0f;
};

// Per-channel |a - b| over all pixels' colour.
Deviation deviation(const std::vector<glm::vec3>& a, const std::vector<glm::vec3>& b) {
  Deviation d;
  for (std::size_t i = 0; i < a.size(); ++i) {
    const glm::vec3 e = glm::abs(a[i] - b[i]);
    const float m = std::max({e.r, e.g, e.b});
    d.max = std::max(d.max, m);
    d.mean += m / static_cast<float>(a.size());
  }
  return d;
}

std::vector<glm::vec3> colours(const StereoImage& image) {
  std::vector<glm::vec3> out(image.rgba.size() / 4);
  for (std::size_t i = 0; i < out.size(); ++i)
    out[i] = {image.rgba[4 * i], image.rgba[4 * i + 1], image.rgba[4 * i + 2]};
  return out;
}

// Tolerances in 8-bit display steps (1/255). "Standard" (the sRGB encoding): the GPU image within
// 1 step of OCIO's CPU processor at every pixel (measured on lavapipe: 0.33), 0.5 on average (0.20).
// "ACES 1.0 SDR-video": within 2 steps (measured 1.22; the 33^3 LUT is off by up to ~5 steps only
// near saturated primaries, DisplayLut tests, which composited colours here do not reach), 0.5 on
// average (0.22). Against the LUT evaluated on the CPU (applyDisplayLut) the GPU is within 0.25
// steps (measured 0.0001): texture filtering only, with margin for GPUs with 8-bit filter weights.
TEST_F(DisplayTransformTest, GpuMatchesOcioCpuProcessor) {
  const StereoImage linear = render(nullptr);
  EXPECT_FALSE(linear.display_referred);
  const std::vector<glm::vec3> scene_linear = colours(linear);
  // The frame must really hold many colours for the comparison to mean something.
  std::size_t lit = 0;
  for (const glm::vec3& c : scene_linear) lit += (c.r + c.g + c.b) > 0.02f;
  ASSERT_GT(lit, scene_linear.size() / 4) << "too few lit pixels";
  const float step = 1.0f / 255.0f;
  struct Case {
    const char* view;
    float max_steps, mean_steps;
  };
  for (const Case& c : {Case{"Standard", 1.0f, 0.5f}, Case{"ACES 1.0 SDR-video", 2.0f, 0.5f}}) {
    auto lut = cm_->bakeDisplayLut("sRGB", c.view);
    ASSERT_TRUE(lut.ok()) << lut.error().message;
    const StereoImage shown = render(&*lut);
    EXPECT_TRUE(shown.display_referred);
    auto ocio = cm_->applyDisplay("sRGB", c.view, scene_linear);
    ASSERT_TRUE(ocio.ok()) << ocio.error().message;
    const Deviation vs_ocio = deviation(colours(shown), *ocio);
    std::vector<glm::vec3> cpu_lut = scene_linear;
    applyDisplayLut(*lut, cpu_lut);
    const Deviation vs_lut = deviation(colours(shown), cpu_lut);
    std::printf("%-20s GPU vs OCIO: max %.3f mean %.3f steps; GPU vs CPU LUT: max %.4f steps\n", c.view,
                static_cast<double>(vs_ocio.max / step), static_cast<double>(vs_ocio.mean / step),
                static_cast<double>(vs_lut.max / step));
    EXPECT_LT(vs_ocio.max, c.max_steps * step) << c.view;
    EXPECT_LT(vs_ocio.mean, c.mean_steps * step) << c.view;
    EXPECT_LT(vs_lut.max, 0.25f * step) << c.view;
    // Alpha (coverage) is not touched by the display transform.
    for (std::size_t i = 3; i < linear.rgba.size(); i += 4) ASSERT_EQ(shown.rgba[i], linear.rgba[i]) << i;
  }
}

// The image metric on display-referred images is CIELUV of the sRGB-decoded display output, so
// the Standard view (the sRGB encoding) gives the same dE as the scene-linear images (colours in
// [0, 1]); and PNG bytes are not encoded twice.
TEST_F(DisplayTransformTest, MetricAndPngTakeDisplayReferredImagesAsTheyAre) {
  auto standard = cm_->bakeDisplayLut("sRGB", "Standard");
  ASSERT_TRUE(standard.ok());
  StereoImage linear = render(nullptr), shown = render(&*standard);
  StereoImage black_linear = linear, black_shown = shown;
  std::fill(black_linear.rgba.begin(), black_linear.rgba.end(), 0.0f);
  std::fill(black_shown.rgba.begin(), black_shown.rgba.end(), 0.0f);
  const ImageDifference d_linear = compareImages(linear, black_linear);
  const ImageDifference d_shown = compareImages(shown, black_shown);
  ASSERT_GT(d_linear.mean, 1.0);
  EXPECT_NEAR(d_shown.mean, d_linear.mean, 0.01 * d_linear.mean);
  EXPECT_NEAR(d_shown.max, d_linear.max, 0.02 * d_linear.max);
  // PNG bytes: a display-referred image is stored as is, a scene-linear one sRGB-encoded, so for
  // the Standard view both give the same bytes up to the LUT's rounding (one step).
  const auto bytes_linear = stereoRgbBytes(linear), bytes_shown = stereoRgbBytes(shown);
  ASSERT_EQ(bytes_linear.size(), bytes_shown.size());
  int worst = 0;
  for (std::size_t i = 0; i < bytes_linear.size(); ++i)
    worst = std::max(worst, std::abs(int(bytes_linear[i]) - int(bytes_shown[i])));
  EXPECT_LE(worst, 1);
  // Encoding the display-referred image again would brighten the mid-tones by far more.
  StereoImage twice = shown;
  twice.display_referred = false;
  const auto bytes_twice = stereoRgbBytes(twice);
  int worst_twice = 0;
  for (std::size_t i = 0; i < bytes_linear.size(); ++i)
    worst_twice = std::max(worst_twice, std::abs(int(bytes_linear[i]) - int(bytes_twice[i])));
  EXPECT_GT(worst_twice, 20);
}

// The first-opaque-hit PI (stereo_view.h) on the CPU, no GPU needed: an opaque TF is hit where
// the gaze enters the volume, a transparent one never (the gaze PI is the fallback), a ray that
// misses the box has no hit, and under the head TF the opacity accumulated up to the hit,
// integrated from the original voxels, is about the threshold.
TEST(OpaqueHit, FirstHitAlongTheGaze) {
  ScratchDir dir("opaque-hit");
  auto source = openVolume("head:32");
  ASSERT_TRUE(source.ok());
  ASSERT_TRUE(buildBrickStore(**source, dir / "head.vrs").ok());
  auto store = BrickStore::open(dir / "head.vrs");
  ASSERT_TRUE(store.ok());
  const VolumeInfo& info = (*store)->info();
  const auto flat = [](double alpha) {
    return TransferFunction::create({{-1024.0, {1.0, 1.0, 1.0, alpha}}, {3071.0, {1.0, 1.0, 1.0, alpha}}},
                                    ColourSpace::LinearRec709)
        .value();
  };
  const Pose front{{0.0, 0.0, 1.5}, {1.0, 0.0, 0.0, 0.0}};  // looks down -z at the centre
  auto opaque = OpaqueHitFinder::build(**store, flat(1.0));
  ASSERT_TRUE(opaque.ok()) << opaque.error().message;
  bool hit = false;
  const glm::dvec3 entry = pointOfInterest(front, info);  // the gaze PI: the box entry
  const glm::dvec3 p = opaque->pointOfInterest(front, &hit);
  EXPECT_TRUE(hit);
  EXPECT_LT(glm::length(p - entry), 0.5) << p.z << " vs " << entry.z;  // finest voxels
  EXPECT_LE(opaque->steps(), 1u);
  auto clear = OpaqueHitFinder::build(**store, flat(0.0));
  ASSERT_TRUE(clear.ok());
  EXPECT_EQ(clear->pointOfInterest(front, &hit), entry);
  EXPECT_FALSE(hit);
  const Pose away{{0.0, 0.0, 1.5}, glm::angleAxis(3.14159265358979, glm::dvec3(0.0, 1.0, 0.0))};  // looks down +z
  EXPECT_FALSE(opaque->firstHit(glm::dvec3(info.dims) * glm::dvec3(0.5, 0.5, 3.0), {0.0, 0.0, 1.0}).has_value());
  EXPECT_EQ(opaque->pointOfInterest(away, &hit), pointOfInterest(away, info));
  EXPECT_FALSE(hit);
  // The head TF: at the hit, the opacity accumulated along the ray, integrated independently
  // from the original voxels (nearest sample, a tenth of a voxel per step), is about the
  // threshold 0.5 (the finder marches trilinearly, half a sample per step).
  auto head_tf = TransferFunction::load(std::string(VOLROAM_SOURCE_DIR) + "/scenes/tf/head.json");
  ASSERT_TRUE(head_tf.ok());
  auto head = OpaqueHitFinder::build(**store, *head_tf);
  ASSERT_TRUE(head.ok());
  const glm::dvec3 o = glm::dvec3(info.dims) * glm::dvec3(0.45, 0.55, 2.0), d(0.0, 0.0, -1.0);
  const auto h = head->firstHit(o, d);
  ASSERT_TRUE(h.has_value());
  EXPECT_GT(head->steps(), 1u);
  std::vector<Scalar> voxels(info.voxelCount());
  ASSERT_TRUE((*source)->readSlices(0, info.dims.z, voxels.data()).ok());
  double depth = 0.0;
  for (double z = double(info.dims.z); z > h->z; z -= 0.1) {
    const glm::uvec3 v(glm::clamp(glm::dvec3(o.x, o.y, z - 0.05), glm::dvec3(0.0), glm::dvec3(info.dims) - 1.0));
    const Scalar value = voxels[(std::size_t(v.z) * info.dims.y + v.y) * info.dims.x + v.x];
    depth += 0.1 * head_tf->extinction(info.mapping.toData(value));
  }
  const double alpha = 1.0 - std::exp(-depth);
  EXPECT_GT(alpha, 0.3) << "hit at z " << h->z;
  EXPECT_LT(alpha, 0.7) << "hit at z " << h->z;
}

}  // namespace
}  // namespace volroam::test
