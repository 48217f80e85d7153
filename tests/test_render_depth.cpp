// The frame's window depth (issue 8, the XR depth layer) on lavapipe with validation: an opaque slab
// whose face is a plane at a known distance gives that plane's depth (within half a voxel, the
// stated tolerance: the TF's edge sits a voxel-sized ramp of the trilinear field, and the crossing
// is interpolated inside one sampling step); the same through the cut's bricks; a transparent TF
// and a thin medium (accumulated opacity below the threshold) leave the geometry's depth, or the far
// plane (1) where there is none; geometry in front of the volume wins; a threshold above 1 writes
// no volume depth. 32^3 volume, 32x32 pixels per eye.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <memory>
#include <vector>

#include "renderer/context.h"
#include "renderer/cut_session.h"
#include "renderer/gltf_loader.h"
#include "renderer/ray_caster.h"
#include "tests/gpu_test_support.h"
#include "tests/test_support.h"
#include "volume/brick_builder.h"
#include "volume/brick_store.h"
#include "volume/transfer_function.h"
#include "volume/volume_source.h"

namespace volroam::test {
namespace {

constexpr std::uint32_t kVoxels = 32;
constexpr std::uint32_t kPixels = 32;
constexpr double kVoxelMetres = 1.0 / kVoxels;  // the box's longest side is 1 m
constexpr double kEyeZ = 1.0;                   // both eyes at z = 1, looking down -z

// TFs over internal values 0..65535: the slab (65535) opaque or a thin medium; the rest (0) clear.
TransferFunction stepTf(double alpha) {
  auto tf = TransferFunction::create({{0.0, {1, 1, 1, 0}}, {30000.0, {1, 1, 1, 0}}, {35000.0, {1, 0.8, 0.6, alpha}},
                                      {65535.0, {1, 0.8, 0.6, alpha}}});
  VR_CHECK(tf.ok(), "test TF");
  return std::move(tf).value();
}

// A flat quad facing +z at height z over [x0, x1] x [-2, 2], opaque grey.
ContextModel quadAt(double z, double x0, double x1) {
  MeshPrimitive p;
  p.name = "test quad";
  const float fz = static_cast<float>(z);
  p.positions = {{float(x0), -2.0f, fz}, {float(x1), -2.0f, fz}, {float(x1), 2.0f, fz}, {float(x0), 2.0f, fz}};
  p.normals.assign(4, {0.0f, 0.0f, 1.0f});
  p.indices = {0, 1, 2, 0, 2, 3};  // counter-clockwise seen from +z
  p.base_colour_factor = {0.5f, 0.5f, 0.5f, 1.0f};
  ContextModel m;
  m.primitives.push_back(std::move(p));
  return m;
}

class DepthTest : public GpuTest {
 protected:
  static void SetUpTestSuite() {
    dir_ = new ScratchDir("render-depth");
    // The slab: voxels with z < kVoxels / 2 (world z in [-0.5, 0)) hold 65535, the rest 0, so
    // its face towards the eyes is the plane z = 0 (the trilinear field is halfway there).
    VolumeInfo info;
    info.dims = {kVoxels, kVoxels, kVoxels};
    std::vector<Scalar> samples(std::size_t(kVoxels) * kVoxels * kVoxels, 0);
    for (std::uint32_t z = 0; z < kVoxels / 2; ++z)
      std::fill_n(samples.begin() + std::ptrdiff_t(z) * kVoxels * kVoxels, kVoxels * kVoxels, Scalar(65535));
    InMemoryVolume volume(info, std::move(samples));
    VR_CHECK(buildBrickStore(volume, *dir_ / "slab.vrs", {.brick_size = 16}).ok(), "slab store");
    auto store = BrickStore::open(*dir_ / "slab.vrs");
    VR_CHECK(store.ok(), "slab store opens");
    store_ = std::move(store).value().release();
  }
  static void TearDownTestSuite() {
    delete store_;
    delete dir_;
  }
  void SetUp() override {
    GpuTest::SetUp();
    if (IsSkipped()) return;
    view_ = stereoView(Pose{{0.0, 0.0, kEyeZ}, glm::dquat(1.0, 0.0, 0.0, 0.0)}, 1.0);
  }

  // One frame with `tf`, the context geometry `models`, plain texture or the finest cut.
  StereoImage draw(const TransferFunction& tf, const std::vector<const ContextModel*>& models, bool bricked = false,
                   float depth_opacity = 0.5f) {
    auto r = Renderer::create(*ctx_, *store_, tf,
                              {.width = kPixels, .height = kPixels, .atlas = {.max_bricks = 64, .max_uploads = 64},
                               .plain_volume = true});
    VR_CHECK(r.ok(), "renderer");
    std::vector<ContextMeshInstance> instances;
    for (const ContextModel* m : models) instances.push_back({m, glm::dmat4(1.0)});
    VR_CHECK((*r)->setContextMeshes(instances).ok(), "meshes");
    std::vector<std::uint32_t> cut;
    if (bricked) {
      const CutTree tree = CutTree::fromLayout(store_->layout(), store_->distortions(tf), store_->transparency(tf));
      cut = levelCut(store_->layout(), tree, store_->layout().finest());
    }
    auto frame = (*r)->render({.cut = cut, .view = view_,
                               .settings = {.base_step = 0.5f, .ert_threshold = 0.99f, .depth_opacity = depth_opacity},
                               .plain = !bricked, .readback = true});
    VR_CHECK(frame.ok(), "frame");
    return *frame->image;
  }

  // The pixel's ray from its eye, and where it meets the plane z = z_plane (world x, y).
  glm::dvec2 hitXY(int eye, std::uint32_t x, std::uint32_t y, double z_plane) const {
    const EyeView& e = view_.eye[eye];
    const glm::dvec2 ndc = (glm::dvec2(x, y) + 0.5) / double(kPixels) * 2.0 - 1.0;
    const glm::dvec4 near_h = glm::inverse(e.clip_from_eye * e.eye_from_world) * glm::dvec4(ndc, 0.0, 1.0);
    const glm::dvec3 o = glm::dvec3(glm::inverse(e.eye_from_world) * glm::dvec4(0, 0, 0, 1));
    const glm::dvec3 d = glm::normalize(glm::dvec3(near_h) / near_h.w - o);
    const glm::dvec3 p = o + d * ((z_plane - o.z) / d.z);
    return {p.x, p.y};
  }
  // Window depth -> distance along the view axis (the eyes look down -z, so it is kEyeZ - world z).
  double viewDistance(int eye, float depth) const {
    const glm::dmat4& m = view_.eye[eye].clip_from_eye;  // z_clip = a z_eye + b, w = -z_eye
    return m[3][2] / (double(depth) + m[2][2]);
  }
  double windowDepthAt(int eye, double distance) const {
    const glm::dvec4 clip = view_.eye[eye].clip_from_eye * glm::dvec4(0.0, 0.0, -distance, 1.0);
    return clip.z / clip.w;
  }
  // Pixels whose ray meets the slab's face well inside the box (not its sides or edges).
  bool onFace(int eye, std::uint32_t x, std::uint32_t y, double margin = 0.05) const {
    const glm::dvec2 p = hitXY(eye, x, y, 0.0);
    return std::abs(p.x) < 0.5 - margin && std::abs(p.y) < 0.5 - margin;
  }
  // Pixels whose ray leaves the box through a side before it reaches the slab (z < 0).
  bool missesSlab(int eye, std::uint32_t x, std::uint32_t y) const {
    const glm::dvec2 p = hitXY(eye, x, y, 0.0);
    return std::abs(p.x) > 0.52 || std::abs(p.y) > 0.52;
  }
  // The slab's face at z = 0 lies kEyeZ = 1 m from both eyes along the view axis.
  void expectSlabDepth(const StereoImage& img, const char* what) const {
    int face = 0, empty = 0;
    double sum = 0.0, worst = 0.0;
    for (int eye = 0; eye < 2; ++eye)
      for (std::uint32_t y = 0; y < kPixels; ++y)
        for (std::uint32_t x = 0; x < kPixels; ++x) {
          const float z = img.depthAt(eye, x, y);
          if (onFace(eye, x, y)) {
            const double error = viewDistance(eye, z) - kEyeZ;
            ASSERT_LT(std::abs(error), 0.5 * kVoxelMetres) << what << ": eye " << eye << " pixel " << x << "," << y;
            ASSERT_GE(img.at(eye, x, y).a, 0.99f) << what << ": the slab is opaque";
            sum += error;
            worst = std::max(worst, std::abs(error));
            ++face;
          } else if (missesSlab(eye, x, y)) {
            ASSERT_EQ(z, 1.0f) << what << ": nothing along the ray, the far plane";
            ++empty;
          }
        }
    EXPECT_GT(face, 300) << what;
    EXPECT_GT(empty, 300) << what;
    std::printf("%s: %d face pixels, depth error mean %+.3f max %.3f voxels; %d empty pixels at 1\n", what, face,
                sum / face / kVoxelMetres, worst / kVoxelMetres, empty);
  }

  static inline ScratchDir* dir_ = nullptr;
  static inline BrickStore* store_ = nullptr;
  StereoView view_;
};

TEST_F(DepthTest, OpaqueSlabGivesItsFacesDepth) {
  const TransferFunction opaque = stepTf(1.0);
  expectSlabDepth(draw(opaque, {}), "plain texture");
  expectSlabDepth(draw(opaque, {}, true), "finest cut");
}

TEST_F(DepthTest, TransparentRaysKeepTheGeometryDepthOrTheFarPlane) {
  const ContextModel wall = quadAt(-0.8, -3.0, 3.0);  // behind the volume, filling the view
  const double wall_depth = windowDepthAt(0, kEyeZ + 0.8);
  for (double alpha : {0.0, 0.02}) {  // clear, and a medium of 1 - 0.98^16 = 0.28 opacity through the slab
    const TransferFunction tf = stepTf(alpha);
    const StereoImage none = draw(tf, {});
    const StereoImage walled = draw(tf, {&wall});
    int medium = 0;
    for (int eye = 0; eye < 2; ++eye)
      for (std::uint32_t y = 0; y < kPixels; ++y)
        for (std::uint32_t x = 0; x < kPixels; ++x) {
          ASSERT_EQ(none.depthAt(eye, x, y), 1.0f) << "alpha " << alpha << ": eye " << eye << " " << x << "," << y;
          ASSERT_NEAR(walled.depthAt(eye, x, y), wall_depth, 2e-6) << "alpha " << alpha << ": the wall's depth";
          if (onFace(eye, x, y)) {
            ASSERT_LT(none.at(eye, x, y).a, 0.5f) << "the medium stays below the threshold";
            medium += none.at(eye, x, y).a > 0.1f;
          }
        }
    if (alpha > 0.0) {
      EXPECT_GT(medium, 300) << "the thin medium is visible";
    }
  }
}

TEST_F(DepthTest, GeometryInFrontOfTheVolumeWins) {
  const ContextModel front = quadAt(0.3, -3.0, 0.0);  // in front of the slab's face, over x < 0
  const StereoImage img = draw(stepTf(1.0), {&front});
  int covered = 0, open = 0;
  for (int eye = 0; eye < 2; ++eye)
    for (std::uint32_t y = 0; y < kPixels; ++y)
      for (std::uint32_t x = 0; x < kPixels; ++x) {
        const double qx = hitXY(eye, x, y, 0.3).x;
        const double distance = viewDistance(eye, img.depthAt(eye, x, y));
        if (qx < -0.02) {
          ASSERT_NEAR(distance, kEyeZ - 0.3, 1e-4) << "the quad's depth at eye " << eye << " " << x << "," << y;
          ++covered;
        } else if (qx > 0.02 && onFace(eye, x, y)) {
          ASSERT_LT(std::abs(distance - kEyeZ), 0.5 * kVoxelMetres) << "the slab beside the quad";
          ++open;
        }
      }
  EXPECT_GT(covered, 600);
  EXPECT_GT(open, 100);
}

// Without context geometry the shader variant without the mesh reads and the second march call
// runs (gpu_shared.h, kSpecMeshes); with geometry that covers no pixel (a quad behind the eyes)
// the variant with them. Both must give the same frame, colour and depth, bit for bit.
TEST_F(DepthTest, GeometryOutOfViewGivesTheFrameWithoutGeometry) {
  const ContextModel behind = quadAt(kEyeZ + 2.0, -3.0, 3.0);
  for (double alpha : {1.0, 0.02})
    for (bool bricked : {false, true}) {
      const TransferFunction tf = stepTf(alpha);
      const StereoImage none = draw(tf, {}, bricked);
      const StereoImage with = draw(tf, {&behind}, bricked);
      EXPECT_EQ(with.rgba, none.rgba) << "alpha " << alpha << (bricked ? ", finest cut" : ", plain");
      EXPECT_EQ(with.depth, none.depth) << "alpha " << alpha << (bricked ? ", finest cut" : ", plain");
    }
}

TEST_F(DepthTest, AThresholdAboveOneWritesNoVolumeDepth) {
  const StereoImage img = draw(stepTf(1.0), {}, false, 2.0f);
  for (float z : img.depth) ASSERT_EQ(z, 1.0f);
  auto r = Renderer::create(*ctx_, *store_, stepTf(1.0), {.width = 8, .height = 8, .plain_volume = true});
  ASSERT_TRUE(r.ok()) << r.error().message;
  const auto refused = (*r)->render({.view = view_, .settings = {.depth_opacity = 0.0f}, .plain = true});
  ASSERT_FALSE(refused.ok());
  EXPECT_NE(refused.error().message.find("depth opacity"), std::string::npos) << refused.error().message;
}

}  // namespace
}  // namespace volroam::test
