// Context geometry (issue 6): glTF boxes written by the test, drawn per eye before the ray cast.
// An occluder in front of half the volume shows its shaded colour there and leaves the other half
// bit-identical to the render without meshes; a thin rod inside the volume is seen through the
// volume in front of it (composited linearly, dimmed); a wall behind the volume shows through by
// exactly (1 - alpha) of the volume; no validation errors. 48^3 volume, 48x48 pixels per eye.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <memory>
#include <string>
#include <vector>

#include <glm/gtc/quaternion.hpp>

#include "renderer/context.h"
#include "renderer/cut_session.h"
#include "renderer/gltf_loader.h"
#include "renderer/ray_caster.h"
#include "tests/test_support.h"
#include "volume/brick_builder.h"
#include "volume/brick_store.h"
#include "volume/transfer_function.h"
#include "volume/volume_source.h"

namespace volroam::test {
namespace {

constexpr std::uint32_t kSize = 48;

std::string base64(const std::vector<std::uint8_t>& bytes) {
  static const char* table = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  std::string out;
  for (std::size_t i = 0; i < bytes.size(); i += 3) {
    const std::uint32_t b0 = bytes[i], b1 = i + 1 < bytes.size() ? bytes[i + 1] : 0,
                        b2 = i + 2 < bytes.size() ? bytes[i + 2] : 0;
    const std::uint32_t v = (b0 << 16) | (b1 << 8) | b2;
    out += table[(v >> 18) & 63];
    out += table[(v >> 12) & 63];
    out += i + 1 < bytes.size() ? table[(v >> 6) & 63] : '=';
    out += i + 2 < bytes.size() ? table[v & 63] : '=';
  }
  return out;
}

// An axis-aligned box [lo, hi] (world = renderer world) as a one-node .gltf with a data-URI buffer.
std::filesystem::path writeBox(const std::filesystem::path& path, glm::vec3 lo, glm::vec3 hi, glm::vec3 colour) {
  std::vector<float> positions;
  for (int i = 0; i < 8; ++i) {
    positions.push_back(i & 1 ? hi.x : lo.x);
    positions.push_back(i & 2 ? hi.y : lo.y);
    positions.push_back(i & 4 ? hi.z : lo.z);
  }
  const std::uint32_t quads[6][4] = {{0, 2, 6, 4}, {1, 5, 7, 3}, {0, 4, 5, 1},
                                     {2, 3, 7, 6}, {0, 1, 3, 2}, {4, 6, 7, 5}};
  std::vector<std::uint32_t> indices;
  for (const auto& q : quads)
    for (std::uint32_t k : {q[0], q[1], q[2], q[0], q[2], q[3]}) indices.push_back(k);
  std::vector<std::uint8_t> bytes(positions.size() * 4 + indices.size() * 4);
  std::memcpy(bytes.data(), positions.data(), positions.size() * 4);
  std::memcpy(bytes.data() + positions.size() * 4, indices.data(), indices.size() * 4);
  const auto f = [](float x) { return std::to_string(x); };
  std::ofstream out(path);
  out << R"({"asset":{"version":"2.0"},"scene":0,"scenes":[{"nodes":[0]}],"nodes":[{"mesh":0}],)"
      << R"("meshes":[{"primitives":[{"attributes":{"POSITION":0},"indices":1,"material":0}]}],)"
      << R"("materials":[{"pbrMetallicRoughness":{"baseColorFactor":[)" << f(colour.r) << "," << f(colour.g)
      << "," << f(colour.b) << R"(,1.0]}}],)"
      << R"("buffers":[{"byteLength":)" << bytes.size()
      << R"(,"uri":"data:application/octet-stream;base64,)" << base64(bytes) << R"("}],)"
      << R"("bufferViews":[{"buffer":0,"byteOffset":0,"byteLength":96,"target":34962},)"
      << R"({"buffer":0,"byteOffset":96,"byteLength":144,"target":34963}],)"
      << R"("accessors":[{"bufferView":0,"componentType":5126,"count":8,"type":"VEC3","min":[)" << f(lo.x) << ","
      << f(lo.y) << "," << f(lo.z) << R"(],"max":[)" << f(hi.x) << "," << f(hi.y) << "," << f(hi.z) << "]},"
      << R"({"bufferView":1,"componentType":5125,"count":36,"type":"SCALAR"}]})";
  return path;
}

class MeshPassTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new ScratchDir("mesh-pass");
    auto c = Context::create({.validation = true});
    if (!c) {
      why_ = c.error().message;
      return;
    }
    ctx_ = std::move(c).value().release();
    auto source = openVolume("head:48");
    VR_CHECK(source.ok(), "test volume");
    VR_CHECK(buildBrickStore(**source, *dir_ / "head.vrs").ok(), "test store");
    auto store = BrickStore::open(*dir_ / "head.vrs");
    VR_CHECK(store.ok(), "test store opens");
    store_ = std::move(store).value().release();
    auto tf = TransferFunction::load(std::string(VOLROAM_SOURCE_DIR) + "/scenes/tf/head.json");
    VR_CHECK(tf.ok(), "test TF");
    tf_ = new TransferFunction(std::move(tf).value());
  }
  static void TearDownTestSuite() {
    delete tf_;
    delete store_;
    delete ctx_;
    delete dir_;
  }
  void SetUp() override {
    if (!ctx_) GTEST_SKIP() << "no Vulkan device: " << why_;
    errors_before_ = ctx_->validationErrors();
    auto r = Renderer::create(*ctx_, *store_, *tf_,
                              {.width = kSize, .height = kSize, .atlas = {.max_bricks = 64, .max_uploads = 64},
                               .plain_volume = true});
    ASSERT_TRUE(r.ok()) << r.error().message;
    renderer_ = std::move(r).value();
    view_ = stereoView(Pose{{0.0, 0.0, 1.0}, glm::dquat(1.0, 0.0, 0.0, 0.0)}, 1.0);
  }
  void TearDown() override {
    if (!ctx_) return;
    renderer_.reset();
    EXPECT_EQ(ctx_->validationErrors(), errors_before_) << "validation errors during the test (see stderr)";
  }

  ContextModel box(const std::string& name, glm::vec3 lo, glm::vec3 hi, glm::vec3 colour) {
    auto model = loadGltf(writeBox(*dir_ / (name + ".gltf"), lo, hi, colour));
    VR_CHECK(model.ok(), "test glTF loads");
    return std::move(model).value();
  }
  StereoImage draw(const std::vector<const ContextModel*>& models, std::span<const std::uint32_t> cut = {}) {
    std::vector<ContextMeshInstance> instances;
    for (const ContextModel* m : models) instances.push_back({m, glm::dmat4(1.0)});
    const Status s = renderer_->setContextMeshes(instances);
    VR_CHECK(s.ok(), "meshes upload");
    auto result = renderer_->render({.cut = cut, .view = view_,
                                     .settings = {.base_step = 0.5f, .ert_threshold = kNoEarlyTermination},
                                     .plain = cut.empty(), .readback = true});
    VR_CHECK(result.ok(), "test frame");
    return *result->image;
  }
  // Where the pixel's ray (from the eye) meets the plane z = z_plane, and the headlight shade
  // 0.3 + 0.7 |n . l| of a face with normal +z there.
  glm::dvec3 hit(int eye, std::uint32_t x, std::uint32_t y, double z_plane, double* shade) const {
    const EyeView& e = view_.eye[eye];
    const glm::dvec2 ndc = (glm::dvec2(x, y) + 0.5) / double(kSize) * 2.0 - 1.0;
    const glm::dvec4 near_h = glm::inverse(e.clip_from_eye * e.eye_from_world) * glm::dvec4(ndc, 0.0, 1.0);
    const glm::dvec3 o = glm::dvec3(glm::inverse(e.eye_from_world) * glm::dvec4(0, 0, 0, 1));
    const glm::dvec3 d = glm::normalize(glm::dvec3(near_h) / near_h.w - o);
    if (shade) *shade = 0.3 + 0.7 * std::abs(d.z);
    return o + d * ((z_plane - o.z) / d.z);
  }

  static inline ScratchDir* dir_ = nullptr;
  static inline Context* ctx_ = nullptr;
  static inline BrickStore* store_ = nullptr;
  static inline TransferFunction* tf_ = nullptr;
  static inline std::string why_;
  std::unique_ptr<Renderer> renderer_;
  StereoView view_;
  std::uint32_t errors_before_ = 0;
};

double meanAlpha(const StereoImage& image) {
  double sum = 0.0;
  for (std::size_t i = 3; i < image.rgba.size(); i += 4) sum += static_cast<double>(image.rgba[i]);
  return sum / static_cast<double>(image.rgba.size() / 4);
}

TEST_F(MeshPassTest, NoMeshesAndRemovedMeshesGiveTheSameImage) {
  const StereoImage none = draw({});
  EXPECT_GT(meanAlpha(none), 0.05) << "the view should see the volume";
  const ContextModel wall = box("wall", {-2, -2, 0.6f}, {2, 2, 0.7f}, {1, 1, 1});
  const StereoImage walled = draw({&wall});
  EXPECT_NE(walled.rgba, none.rgba);
  const StereoImage again = draw({});
  EXPECT_EQ(again.rgba, none.rgba) << "no meshes must give the render without geometry, bit for bit";
}

TEST_F(MeshPassTest, OccluderInFrontCoversHalfTheImage) {
  const StereoImage none = draw({});
  const glm::dvec3 colour(0.2, 0.8, 0.3);
  const ContextModel occluder = box("occluder", {-2, -2, 0.6f}, {0, 2, 0.7f}, glm::vec3(colour));
  const StereoImage img = draw({&occluder});
  int covered = 0, open = 0;
  for (int eye = 0; eye < 2; ++eye)
    for (std::uint32_t y = 0; y < kSize; ++y)
      for (std::uint32_t x = 0; x < kSize; ++x) {
        double shade = 0.0;
        const double hx = hit(eye, x, y, 0.7, &shade).x;
        const glm::dvec4 p(img.at(eye, x, y)), q(none.at(eye, x, y));
        if (hx < -0.01) {
          ++covered;
          ASSERT_NEAR(p.r, colour.r * shade, 2e-3) << eye << " " << x << "," << y;
          ASSERT_NEAR(p.g, colour.g * shade, 2e-3);
          ASSERT_NEAR(p.b, colour.b * shade, 2e-3);
          ASSERT_EQ(p.a, 1.0);
        } else if (hx > 0.01) {
          ++open;
          ASSERT_EQ(p, q) << "uncovered pixel " << eye << " " << x << "," << y << " must match the no-mesh render";
        }
      }
  std::printf("occluder: %d covered, %d open pixels\n", covered, open);
  EXPECT_GT(covered, int(kSize * kSize) * 2 / 3);
  EXPECT_GT(open, int(kSize * kSize) * 2 / 3);
}

TEST_F(MeshPassTest, RodInsideTheVolumeIsSeenThroughTheVolumeInFront) {
  const StereoImage none = draw({});
  const glm::dvec3 lo(-0.05, -0.3, -0.05), hi(0.05, 0.3, 0.05);
  const ContextModel white = box("rod-white", glm::vec3(lo), glm::vec3(hi), {1, 1, 1});
  const ContextModel grey = box("rod-grey", glm::vec3(lo), glm::vec3(hi), {0.5f, 0.5f, 0.5f});
  const ContextModel black = box("rod-black", glm::vec3(lo), glm::vec3(hi), {0, 0, 0});
  const StereoImage w = draw({&white}), g = draw({&grey}), k = draw({&black});
  int rod = 0, dimmed = 0, visible = 0;
  for (int eye = 0; eye < 2; ++eye)
    for (std::uint32_t y = 0; y < kSize; ++y)
      for (std::uint32_t x = 0; x < kSize; ++x) {
        double shade = 0.0;
        const glm::dvec3 h = hit(eye, x, y, hi.z, &shade);
        const glm::dvec4 pw(w.at(eye, x, y)), pg(g.at(eye, x, y)), pk(k.at(eye, x, y)), pn(none.at(eye, x, y));
        const bool on = h.x > lo.x + 0.01 && h.x < hi.x - 0.01 && h.y > lo.y + 0.01 && h.y < hi.y - 0.01;
        const bool off = h.x < lo.x - 0.02 || h.x > hi.x + 0.02 || h.y < lo.y - 0.02 || h.y > hi.y + 0.02;
        if (off) {
          ASSERT_EQ(pw, pn) << "off the rod " << eye << " " << x << "," << y;
          continue;
        }
        if (!on) continue;
        ++rod;
        // result = F + (1 - F.a) * rod: F (the volume in front of the rod) is the black rod's image.
        const double transmit = (pw.r - pk.r) / shade;  // 1 - F.a
        ASSERT_GE(transmit, -1e-4);
        ASSERT_LE(transmit, 1.0 + 1e-4);
        for (int c = 0; c < 3; ++c) {
          ASSERT_NEAR(pw[c], pk[c] + transmit * shade, 2e-3);
          ASSERT_NEAR(pg[c], pk[c] + transmit * 0.5 * shade, 2e-3) << "composite is linear in the rod colour";
          ASSERT_LE(pk[c], pn[c] + 1e-4) << "the front part of the volume is no brighter than the whole";
        }
        ASSERT_EQ(pw.a, 1.0);
        ASSERT_NE(pw, pn);
        if (transmit < 0.95) ++dimmed;
        if (transmit > 0.05) ++visible;
      }
  std::printf("rod: %d pixels, %d dimmed by the volume in front\n", rod, dimmed);
  EXPECT_GT(rod, 20);
  EXPECT_GT(dimmed, rod / 4) << "the volume in front should dim the rod";
  EXPECT_GT(visible, rod / 4) << "the rod should show through the volume";
}

TEST_F(MeshPassTest, WallBehindShowsThroughWhereTheVolumeIsTransparent) {
  const StereoImage none = draw({});
  const glm::dvec3 colour(1.0, 0.25, 0.5);
  const ContextModel wall = box("behind", {-3, -3, -0.9f}, {3, 3, -0.8f}, glm::vec3(colour));
  const StereoImage img = draw({&wall});
  int transparent = 0, opaque = 0;
  for (int eye = 0; eye < 2; ++eye)
    for (std::uint32_t y = 0; y < kSize; ++y)
      for (std::uint32_t x = 0; x < kSize; ++x) {
        double shade = 0.0;
        hit(eye, x, y, -0.8, &shade);
        const glm::dvec4 p(img.at(eye, x, y)), q(none.at(eye, x, y));
        for (int c = 0; c < 3; ++c)
          ASSERT_NEAR(p[c], q[c] + (1.0 - q.a) * colour[c] * shade, 2e-3) << eye << " " << x << "," << y;
        ASSERT_NEAR(p.a, 1.0, 1e-5);
        if (q.a < 0.01) ++transparent;
        if (q.a > 0.9) ++opaque;
      }
  std::printf("wall behind: %d transparent, %d opaque pixels\n", transparent, opaque);
  EXPECT_GT(transparent, 50);
  EXPECT_GT(opaque, 10);
}

// The bricked path (the cut's bricks, finest level) stops at the geometry like the plain one.
TEST_F(MeshPassTest, BrickedCutStopsAtTheGeometryToo) {
  const CutTree tree = CutTree::fromLayout(store_->layout(), store_->distortions(*tf_), store_->transparency(*tf_));
  const auto cut = levelCut(store_->layout(), tree, store_->layout().finest());
  ASSERT_LE(cut.size(), 64u);
  const StereoImage none = draw({}, cut);
  const glm::dvec3 colour(1.0, 0.25, 0.5);
  const ContextModel wall = box("behind-bricked", {-3, -3, -0.9f}, {3, 3, -0.8f}, glm::vec3(colour));
  const StereoImage behind = draw({&wall}, cut);
  const ContextModel black = box("front-bricked", {-3, -3, 0.6f}, {3, 3, 0.7f}, {0, 0, 0});
  const StereoImage front = draw({&black}, cut);
  EXPECT_GT(meanAlpha(none), 0.05);
  for (int eye = 0; eye < 2; ++eye)
    for (std::uint32_t y = 0; y < kSize; ++y)
      for (std::uint32_t x = 0; x < kSize; ++x) {
        double shade = 0.0;
        hit(eye, x, y, -0.8, &shade);
        const glm::dvec4 p(behind.at(eye, x, y)), q(none.at(eye, x, y)), f(front.at(eye, x, y));
        for (int c = 0; c < 3; ++c) {
          ASSERT_NEAR(p[c], q[c] + (1.0 - q.a) * colour[c] * shade, 2e-3) << eye << " " << x << "," << y;
          ASSERT_EQ(f[c], 0.0) << "a black wall in front hides the volume";
        }
        ASSERT_EQ(f.a, 1.0);
      }
}

}  // namespace
}  // namespace volroam::test
