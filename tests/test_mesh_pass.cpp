// Context geometry (issue 6): glTF boxes and quads written by the test, drawn per eye before the
// ray cast. An occluder in front of half the volume shows its shaded colour there and leaves the
// other half bit-identical to the render without meshes; a thin rod inside the volume is seen
// through the volume in front of it (composited linearly, dimmed); a wall behind the volume shows
// through by exactly (1 - alpha) of the volume. Materials: base colour textures (PNG written by the
// test with libpng; external file, data URI or .glb buffer view) decoded from sRGB and filtered in
// linear, the sampler's wrap modes and mipmaps; MASK discards without depth; BLEND composites in
// front of the volume behind it and behind the volume in front of it, blended quads sorted back to
// front; single-sided faces culled from behind. No validation errors. 48^3 volume, 48x48 per eye.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <memory>
#include <string>
#include <vector>

#include <glm/gtc/quaternion.hpp>
#include <nlohmann/json.hpp>
#include <png.h>

#include "renderer/context.h"
#include "renderer/cut_session.h"
#include "renderer/gltf_loader.h"
#include "renderer/ray_caster.h"
#include "tests/gpu_test_support.h"
#include "tests/test_support.h"
#include "volume/brick_store.h"
#include "volume/transfer_function.h"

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
  std::vector<std::uint32_t> indices;  // counter-clockwise seen from outside (glTF front faces)
  for (const auto& q : quads)
    for (std::uint32_t k : {q[0], q[2], q[1], q[0], q[3], q[2]}) indices.push_back(k);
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

// An 8-bit RGBA PNG, rows top to bottom, encoded by libpng.
std::string encodePng(std::uint32_t width, std::uint32_t height, const std::vector<std::uint8_t>& rgba) {
  png_image image{};
  image.version = PNG_IMAGE_VERSION;
  image.width = width;
  image.height = height;
  image.format = PNG_FORMAT_RGBA;
  png_alloc_size_t size = 0;
  VR_CHECK(png_image_write_to_memory(&image, nullptr, &size, 0, rgba.data(), 0, nullptr), "PNG size");
  std::string out(size, '\0');
  VR_CHECK(png_image_write_to_memory(&image, out.data(), &size, 0, rgba.data(), 0, nullptr), "PNG encode");
  out.resize(size);
  return out;
}

// glTF's sRGB transfer function, decoding an 8-bit value.
double srgbToLinear(std::uint8_t c) {
  const double v = c / 255.0;
  return v <= 0.04045 ? v / 12.92 : std::pow((v + 0.055) / 1.055, 2.4);
}

enum class ImageIn { External, DataUri, Glb };

// One quad [x0, x1] x [y0, y1] in the plane z, facing +z (counter-clockwise seen from +z) or -z,
// UVs from (u0, v0) at the top left to (u1, v1) at the bottom right, with one material.
struct Quad {
  double x0 = -0.3, x1 = 0.3, y0 = -0.3, y1 = 0.3, z = 0.7;
  bool faces_plus_z = true;
  double u0 = 0, v0 = 0, u1 = 1, v1 = 1;
  glm::dvec4 factor{1.0};
  std::string alpha_mode = "OPAQUE";
  double cutoff = 0.5;
  bool double_sided = false;
  std::uint32_t tex_width = 0, tex_height = 0;  // 0: no texture
  std::vector<std::uint8_t> texels;             // RGBA8, sRGB-encoded
  nlohmann::json sampler;                       // null: no sampler
  ImageIn image_in = ImageIn::DataUri;
  glm::dvec3 node_scale{1.0};

  // The texture coordinate where the world point (x, y) on the quad is.
  glm::dvec2 uvAt(double x, double y) const {
    return {u0 + (x - x0) / (x1 - x0) * (u1 - u0), v0 + (y1 - y) / (y1 - y0) * (v1 - v0)};
  }
};

// Writes `q` as path.gltf (buffer and image as data URIs, or the image as path-image.png) or as a
// .glb with the image in a buffer view; returns the file written.
std::filesystem::path writeQuad(const std::filesystem::path& path, const Quad& q) {
  using nlohmann::json;
  std::vector<float> positions, uvs;
  for (double v : {q.x0, q.y1, q.z, q.x1, q.y1, q.z, q.x1, q.y0, q.z, q.x0, q.y0, q.z})
    positions.push_back(static_cast<float>(v));
  for (double v : {q.u0, q.v0, q.u1, q.v0, q.u1, q.v1, q.u0, q.v1}) uvs.push_back(static_cast<float>(v));
  // Corners: top left, top right, bottom right, bottom left; seen from +z that turns clockwise.
  const std::vector<std::uint32_t> indices =
      q.faces_plus_z ? std::vector<std::uint32_t>{0, 2, 1, 0, 3, 2} : std::vector<std::uint32_t>{0, 1, 2, 0, 2, 3};
  std::string bin;
  json views = json::array();
  const auto add = [&](const void* data, std::size_t bytes) {
    while (bin.size() % 4) bin += '\0';
    views.push_back({{"buffer", 0}, {"byteOffset", bin.size()}, {"byteLength", bytes}});
    bin.append(static_cast<const char*>(data), bytes);
    return static_cast<int>(views.size()) - 1;
  };
  add(positions.data(), positions.size() * 4);
  add(uvs.data(), uvs.size() * 4);
  add(indices.data(), indices.size() * 4);
  json material = {{"pbrMetallicRoughness", {{"baseColorFactor", {q.factor.r, q.factor.g, q.factor.b, q.factor.a}}}},
                   {"alphaMode", q.alpha_mode}, {"alphaCutoff", q.cutoff}, {"doubleSided", q.double_sided}};
  json j = {{"asset", {{"version", "2.0"}}}, {"scene", 0}, {"scenes", {{{"nodes", {0}}}}},
            {"nodes", {{{"mesh", 0}, {"scale", {q.node_scale.x, q.node_scale.y, q.node_scale.z}}}}},
            {"meshes", {{{"primitives", {{{"attributes", {{"POSITION", 0}, {"TEXCOORD_0", 1}}}, {"indices", 2},
                                          {"material", 0}}}}}}},
            {"accessors", {{{"bufferView", 0}, {"componentType", 5126}, {"count", 4}, {"type", "VEC3"}},
                           {{"bufferView", 1}, {"componentType", 5126}, {"count", 4}, {"type", "VEC2"}},
                           {{"bufferView", 2}, {"componentType", 5125}, {"count", 6}, {"type", "SCALAR"}}}}};
  if (q.tex_width > 0) {
    const std::string png = encodePng(q.tex_width, q.tex_height, q.texels);
    json image;
    if (q.image_in == ImageIn::Glb) {
      image = {{"bufferView", add(png.data(), png.size())}, {"mimeType", "image/png"}};
    } else if (q.image_in == ImageIn::External) {
      const std::string leaf = path.stem().string() + "-image.png";
      writeFile(path.parent_path() / leaf, png);
      image = {{"uri", leaf}};
    } else {
      image = {{"uri", "data:image/png;base64," + base64(std::vector<std::uint8_t>(png.begin(), png.end()))}};
    }
    j["images"] = {image};
    j["textures"] = {{{"source", 0}}};
    if (!q.sampler.is_null()) {
      j["samplers"] = {q.sampler};
      j["textures"][0]["sampler"] = 0;
    }
    material["pbrMetallicRoughness"]["baseColorTexture"] = {{"index", 0}};
  }
  j["materials"] = {material};
  j["bufferViews"] = views;
  j["buffers"] = {{{"byteLength", bin.size()}}};
  if (q.image_in != ImageIn::Glb) {
    j["buffers"][0]["uri"] = "data:application/octet-stream;base64," +
                             base64(std::vector<std::uint8_t>(bin.begin(), bin.end()));
    const std::filesystem::path file = path.string() + ".gltf";
    writeFile(file, j.dump());
    return file;
  }
  std::string text = j.dump();
  while (text.size() % 4) text += ' ';
  while (bin.size() % 4) bin += '\0';
  std::string glb;
  const auto u32 = [&](std::uint32_t v) { glb.append(reinterpret_cast<const char*>(&v), 4); };
  u32(0x46546C67);
  u32(2);
  u32(static_cast<std::uint32_t>(12 + 8 + text.size() + 8 + bin.size()));
  u32(static_cast<std::uint32_t>(text.size()));
  u32(0x4E4F534A);
  glb += text;
  u32(static_cast<std::uint32_t>(bin.size()));
  u32(0x004E4942);
  glb += bin;
  const std::filesystem::path file = path.string() + ".glb";
  writeFile(file, glb);
  return file;
}

class MeshPassTest : public GpuTest {
 protected:
  static void SetUpTestSuite() {
    dir_ = new ScratchDir("mesh-pass");
    store_ = phantomStore("head:48", *dir_ / "head.vrs").release();
    tf_ = new TransferFunction(sceneTf("head.json"));
  }
  static void TearDownTestSuite() {
    delete tf_;
    delete store_;
    delete dir_;
  }
  void SetUp() override {
    GpuTest::SetUp();
    if (IsSkipped()) return;
    auto r = Renderer::create(*ctx_, *store_, *tf_,
                              {.width = kSize, .height = kSize, .atlas = {.max_bricks = 64, .max_uploads = 64},
                               .plain_volume = true});
    ASSERT_TRUE(r.ok()) << r.error().message;
    renderer_ = std::move(r).value();
    view_ = stereoView(Pose{{0.0, 0.0, 1.0}, glm::dquat(1.0, 0.0, 0.0, 0.0)}, 1.0);
  }
  void TearDown() override {
    renderer_.reset();
    GpuTest::TearDown();
  }

  ContextModel box(const std::string& name, glm::vec3 lo, glm::vec3 hi, glm::vec3 colour) {
    auto model = loadGltf(writeBox(*dir_ / (name + ".gltf"), lo, hi, colour));
    VR_CHECK(model.ok(), "test glTF loads");
    return std::move(model).value();
  }
  ContextModel quad(const std::string& name, const Quad& q) {
    auto model = loadGltf(writeQuad(*dir_ / name, q));
    VR_CHECK(model.ok(), "test quad loads");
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
  static inline BrickStore* store_ = nullptr;
  static inline TransferFunction* tf_ = nullptr;
  std::unique_ptr<Renderer> renderer_;
  StereoView view_;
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

// Pixels whose ray meets the quad's plane at least `margin` inside it (or outside it), with the
// point and the headlight shade there.
struct QuadPixel {
  int eye;
  std::uint32_t x, y;
  glm::dvec3 point;
  double shade;
};

// A 2x2 texture: red, mid grey / blue, a light blue (sRGB-encoded values; alpha as given).
std::vector<std::uint8_t> checker2x2(std::uint8_t a0 = 255, std::uint8_t a1 = 255) {
  return {255, 0, 0, a0, 188, 188, 188, a1, 0, 0, 255, a1, 64, 128, 255, a0};
}

// Texel (column, row) that NEAREST sampling of a w x h texture picks at uv, after wrapping.
glm::ivec2 nearestTexel(glm::dvec2 uv, std::uint32_t w, std::uint32_t h, const std::string& wrap) {
  glm::ivec2 out;
  for (int k = 0; k < 2; ++k) {
    const double n = k == 0 ? w : h;
    double c = uv[k];
    if (wrap == "repeat") c -= std::floor(c);
    if (wrap == "clamp") c = std::clamp(c, 0.0, 1.0 - 1e-9);
    if (wrap == "mirror") {
      const double m = c - 2.0 * std::floor(c / 2.0);
      c = m < 1.0 ? m : 2.0 - m;
    }
    out[k] = std::min(static_cast<int>(std::floor(c * n)), static_cast<int>(n) - 1);
  }
  return out;
}

class MeshMaterialTest : public MeshPassTest {
 protected:
  // Every pixel whose ray meets the plane z inside [x0 + m, x1 - m] x [y0 + m, y1 - m] (inside)
  // or outside the quad grown by m (outside).
  std::vector<QuadPixel> pixels(const Quad& q, bool inside, double margin = 0.01) const {
    std::vector<QuadPixel> out;
    for (int eye = 0; eye < 2; ++eye)
      for (std::uint32_t y = 0; y < kSize; ++y)
        for (std::uint32_t x = 0; x < kSize; ++x) {
          double shade = 0.0;
          const glm::dvec3 h = hit(eye, x, y, q.z, &shade);
          const bool in = h.x > q.x0 + margin && h.x < q.x1 - margin && h.y > q.y0 + margin && h.y < q.y1 - margin;
          const bool out_side =
              h.x < q.x0 - margin || h.x > q.x1 + margin || h.y < q.y0 - margin || h.y > q.y1 + margin;
          if (inside ? in : out_side) out.push_back({eye, x, y, h, shade});
        }
    return out;
  }
  // Checks the NEAREST-sampled texture on the opaque quad in front of the volume: factor * the
  // texel decoded from sRGB * shade. Returns the pixels checked.
  int expectTexels(const StereoImage& img, const Quad& q, const std::string& wrap) const {
    int checked = 0;
    for (const QuadPixel& p : pixels(q, true)) {
      const glm::dvec2 uv = q.uvAt(p.point.x, p.point.y);
      // Stay clear of texel edges, where the pixel centre's exact texel is a rounding matter.
      const glm::dvec2 f = uv * glm::dvec2(q.tex_width, q.tex_height);
      if (std::abs(f.x - std::round(f.x)) < 0.08 || std::abs(f.y - std::round(f.y)) < 0.08) continue;
      const glm::ivec2 t = nearestTexel(uv, q.tex_width, q.tex_height, wrap);
      const std::uint8_t* texel = &q.texels[(std::size_t(t.y) * q.tex_width + t.x) * 4];
      const glm::dvec4 got(img.at(p.eye, p.x, p.y));
      for (int c = 0; c < 3; ++c)
        EXPECT_NEAR(got[c], srgbToLinear(texel[c]) * q.factor[c] * p.shade, 3e-3)
            << wrap << " eye " << p.eye << " pixel " << p.x << "," << p.y << " uv " << uv.x << "," << uv.y;
      EXPECT_EQ(got.a, 1.0f);
      ++checked;
    }
    return checked;
  }
};

TEST_F(MeshMaterialTest, TexturedQuadShowsItsTexelsDecodedFromSrgb) {
  const StereoImage none = draw({});
  Quad q;
  q.factor = {1.0, 0.5, 1.0, 1.0};
  q.tex_width = q.tex_height = 2;
  q.texels = checker2x2();
  q.sampler = {{"magFilter", 9728}, {"minFilter", 9728}};
  const ContextModel external = quad("tex-external", q);
  const StereoImage img = draw({&external});
  const int checked = expectTexels(img, q, "clamp");
  EXPECT_GT(checked, 400);
  for (const QuadPixel& p : pixels(q, false)) ASSERT_EQ(img.at(p.eye, p.x, p.y), none.at(p.eye, p.x, p.y));
  // The same PNG as a data URI and in a .glb buffer view draws the same pixels.
  q.image_in = ImageIn::DataUri;
  const ContextModel data_uri = quad("tex-data-uri", q);
  EXPECT_EQ(draw({&data_uri}).rgba, img.rgba);
  q.image_in = ImageIn::Glb;
  const ContextModel glb = quad("tex-glb", q);
  EXPECT_EQ(draw({&glb}).rgba, img.rgba);
}

TEST_F(MeshMaterialTest, SamplerWrapModes) {
  Quad q;
  q.u0 = q.v0 = -0.5;  // UVs from -0.5 to 2: both sides of [0, 1]
  q.u1 = q.v1 = 2.0;
  q.tex_width = q.tex_height = 2;
  q.texels = checker2x2();
  for (const auto& [wrap, mode] : {std::pair<std::string, int>{"repeat", 10497}, {"clamp", 33071}, {"mirror", 33648}}) {
    q.sampler = {{"magFilter", 9728}, {"minFilter", 9728}, {"wrapS", mode}, {"wrapT", mode}};
    const ContextModel m = quad("wrap-" + wrap, q);
    EXPECT_GT(expectTexels(draw({&m}), q, wrap), 300) << wrap;
  }
}

// Linear filtering between a black and a white texel happens on decoded values: halfway is
// linear 0.5 (decoding after filtering would give 0.21).
TEST_F(MeshMaterialTest, LinearFilteringIsInLinearLight) {
  Quad q;
  q.tex_width = 2;
  q.tex_height = 1;
  q.texels = {0, 0, 0, 255, 255, 255, 255, 255};
  q.sampler = {{"magFilter", 9729}, {"minFilter", 9729}, {"wrapS", 33071}, {"wrapT", 33071}};
  const ContextModel m = quad("linear", q);
  const StereoImage img = draw({&m});
  int checked = 0;
  for (const QuadPixel& p : pixels(q, true)) {
    const double u = q.uvAt(p.point.x, p.point.y).x;
    if (u < 0.3 || u > 0.7) continue;  // between the texel centres 0.25 and 0.75
    const double expected = (u - 0.25) / 0.5 * p.shade;
    for (int c = 0; c < 3; ++c) ASSERT_NEAR(img.at(p.eye, p.x, p.y)[c], expected, 6e-3) << "u " << u;
    ++checked;
  }
  EXPECT_GT(checked, 300);
}

// A 64x64 one-texel black/white checker seen over about 5 pixels: with mipmaps each pixel is
// close to the mean (linear 0.5); without (NEAREST, no mipmaps) each pixel is black or white.
TEST_F(MeshMaterialTest, MipmapsAverageAMinifiedTexture) {
  Quad q;
  q.x0 = q.y0 = -0.03;
  q.x1 = q.y1 = 0.03;
  q.tex_width = q.tex_height = 64;
  for (std::uint32_t y = 0; y < 64; ++y)
    for (std::uint32_t x = 0; x < 64; ++x) {
      const std::uint8_t v = (x + y) % 2 ? 255 : 0;
      q.texels.insert(q.texels.end(), {v, v, v, 255});
    }
  q.sampler = {{"magFilter", 9729}, {"minFilter", 9987}};
  const ContextModel mipped = quad("mip", q);
  q.sampler = {{"magFilter", 9728}, {"minFilter", 9728}};
  const ContextModel nearest = quad("no-mip", q);
  const StereoImage a = draw({&mipped}), b = draw({&nearest});
  int n = 0;
  for (const QuadPixel& p : pixels(q, true, 0.002)) {
    const double half = 0.5 * p.shade;
    EXPECT_NEAR(a.at(p.eye, p.x, p.y).g, half, 0.1) << "mipmapped " << p.x << "," << p.y;
    EXPECT_GT(std::abs(double(b.at(p.eye, p.x, p.y).g) - half), 0.25) << "nearest " << p.x << "," << p.y;
    ++n;
  }
  EXPECT_GE(n, 8);
}

// MASK: texels below the cutoff leave no colour and no depth (the volume behind them is drawn,
// bit for bit as without the quad); texels above it draw as OPAQUE does. The quad sits inside
// the volume, so a depth written by a discarded fragment would cut the ray short.
TEST_F(MeshMaterialTest, AlphaMaskDiscardsColourAndDepth) {
  const StereoImage none = draw({});
  Quad q;
  q.x0 = q.y0 = -0.4;
  q.x1 = q.y1 = 0.4;
  q.z = 0.0;
  q.tex_width = q.tex_height = 2;
  q.texels = checker2x2(160, 100);  // alpha 0.63 on the diagonal, 0.39 off it
  q.sampler = {{"magFilter", 9728}, {"minFilter", 9728}};
  q.alpha_mode = "OPAQUE";
  const ContextModel opaque = quad("mask-opaque", q);
  q.alpha_mode = "MASK";
  q.cutoff = 0.5;
  const ContextModel mask = quad("mask", q);
  q.cutoff = 0.3;
  const ContextModel low = quad("mask-low", q);
  const StereoImage o = draw({&opaque}), m = draw({&mask}), l = draw({&low});
  int kept = 0, dropped = 0;
  for (const QuadPixel& p : pixels(q, true)) {
    const glm::dvec2 f = q.uvAt(p.point.x, p.point.y) * 2.0;
    if (std::abs(f.x - 1.0) < 0.08 || std::abs(f.y - 1.0) < 0.08) continue;
    const bool diagonal = (f.x < 1.0) == (f.y < 1.0);
    ASSERT_EQ(l.at(p.eye, p.x, p.y), o.at(p.eye, p.x, p.y)) << "cutoff 0.3 keeps every texel";
    if (diagonal) {
      ASSERT_EQ(m.at(p.eye, p.x, p.y), o.at(p.eye, p.x, p.y));
      ++kept;
    } else {
      ASSERT_EQ(m.at(p.eye, p.x, p.y), none.at(p.eye, p.x, p.y)) << "a discarded texel must not stop the ray";
      ASSERT_NE(o.at(p.eye, p.x, p.y), none.at(p.eye, p.x, p.y));
      ++dropped;
    }
  }
  EXPECT_GT(kept, 150);
  EXPECT_GT(dropped, 150);
}

// BLEND in front of the volume: B + (1 - B.a) * volume, B = (colour * shade * a, a).
TEST_F(MeshMaterialTest, BlendedQuadInFrontShowsTheVolumeBehind) {
  const StereoImage none = draw({});
  Quad q;
  q.alpha_mode = "BLEND";
  q.factor = {0.9, 0.3, 0.1, 0.4};
  const ContextModel m = quad("blend-front", q);
  const StereoImage img = draw({&m});
  int checked = 0, through = 0;
  for (const QuadPixel& p : pixels(q, true)) {
    const glm::dvec4 v(none.at(p.eye, p.x, p.y)), got(img.at(p.eye, p.x, p.y));
    const double a = q.factor.a;
    for (int c = 0; c < 3; ++c) ASSERT_NEAR(got[c], q.factor[c] * p.shade * a + (1.0 - a) * v[c], 2e-3);
    ASSERT_NEAR(got.a, a + (1.0 - a) * v.a, 2e-3);
    through += v.a > 0.2;
    ++checked;
  }
  EXPECT_GT(checked, 400);
  EXPECT_GT(through, 50) << "the volume should be visible behind the quad";
  for (const QuadPixel& p : pixels(q, false)) ASSERT_EQ(img.at(p.eye, p.x, p.y), none.at(p.eye, p.x, p.y));
}

// BLEND inside the volume: the ray is split at the quad. With F the volume in front of the plane
// (from opaque black and white planes there), a blended colour c contributes (1 - F.a) a c shade,
// and the volume behind the plane still shows, dimmed by (1 - a).
TEST_F(MeshMaterialTest, BlendedPlaneInsideTheVolumeSplitsTheRay) {
  const StereoImage none = draw({});
  Quad q;
  q.x0 = q.y0 = -3.0;
  q.x1 = q.y1 = 3.0;
  q.z = 0.0;
  q.factor = {0.0, 0.0, 0.0, 1.0};
  const ContextModel black = quad("plane-black", q);
  q.factor = {1.0, 1.0, 1.0, 1.0};
  const ContextModel white = quad("plane-white", q);
  q.alpha_mode = "BLEND";
  q.factor = {1.0, 1.0, 1.0, 0.5};
  const ContextModel blend_white = quad("plane-blend-white", q);
  q.factor = {0.0, 0.0, 0.0, 0.5};
  const ContextModel blend_black = quad("plane-blend-black", q);
  const StereoImage k = draw({&black}), w = draw({&white}), bw = draw({&blend_white}), bk = draw({&blend_black});
  int checked = 0, in_front = 0, behind = 0, off_by_more = 0;
  double error_sum = 0.0;
  for (const QuadPixel& p : pixels(q, true)) {
    const glm::dvec4 front(k.at(p.eye, p.x, p.y)), full(none.at(p.eye, p.x, p.y));
    const double transmit = (double(w.at(p.eye, p.x, p.y).r) - front.r) / p.shade;  // 1 - F.a
    for (int c = 0; c < 3; ++c) {
      ASSERT_NEAR(bw.at(p.eye, p.x, p.y)[c] - bk.at(p.eye, p.x, p.y)[c], transmit * 0.5 * p.shade, 2e-3)
          << "eye " << p.eye << " pixel " << p.x << "," << p.y;
      // full = F + (1 - F.a) behind, and the black blend gives F + (1 - F.a) (1 - a) behind; up to
      // the volume's sampling, which the split at the plane moves by part of a step (a few
      // pixels on sharp features differ by more than the tolerance).
      const double e = std::abs(double(bk.at(p.eye, p.x, p.y)[c]) - (front[c] + 0.5 * (full[c] - front[c])));
      off_by_more += e > 1e-2;
      error_sum += e;
    }
    in_front += transmit < 0.9;
    behind += full.g - front.g > 0.05;
    ++checked;
  }
  EXPECT_GT(checked, 1000);
  EXPECT_LT(off_by_more, checked * 3 / 100) << "of " << checked << " pixels x 3 channels";
  EXPECT_LT(error_sum / (3.0 * checked), 2e-3);
  EXPECT_GT(in_front, 50) << "some of the volume should lie in front of the plane";
  EXPECT_GT(behind, 50) << "some of the volume should lie behind the plane";
}

// Two blended quads, whichever order the scene lists them: the nearer composites over the farther.
TEST_F(MeshMaterialTest, BlendedQuadsAreSortedBackToFront) {
  const StereoImage none = draw({});
  Quad near_q, far_q;
  near_q.z = 0.75;
  far_q.z = 0.7;
  near_q.alpha_mode = far_q.alpha_mode = "BLEND";
  near_q.factor = {1.0, 0.0, 0.0, 0.5};
  far_q.factor = {0.0, 1.0, 0.0, 0.5};
  const ContextModel n = quad("blend-near", near_q), f = quad("blend-far", far_q);
  const StereoImage a = draw({&n, &f}), b = draw({&f, &n});
  EXPECT_EQ(a.rgba, b.rgba);
  int checked = 0;
  for (const QuadPixel& p : pixels(near_q, true, 0.05)) {
    double far_shade = 0.0;
    hit(p.eye, p.x, p.y, far_q.z, &far_shade);
    const glm::dvec4 v(none.at(p.eye, p.x, p.y)), got(a.at(p.eye, p.x, p.y));
    const glm::dvec3 expected = 0.5 * glm::dvec3(near_q.factor) * p.shade +
                                0.5 * (0.5 * glm::dvec3(far_q.factor) * far_shade + 0.5 * glm::dvec3(v));
    for (int c = 0; c < 3; ++c) ASSERT_NEAR(got[c], expected[c], 2e-3) << p.x << "," << p.y;
    ++checked;
  }
  EXPECT_GT(checked, 300);
}

// A single-sided quad facing away from the eye is culled (bit-identical to no quad); facing the
// eye, or double-sided, it is drawn; a mirroring node (scale -1) keeps the front face in front.
TEST_F(MeshMaterialTest, SingleSidedQuadIsCulledFromBehind) {
  const StereoImage none = draw({});
  Quad q;
  q.factor = {0.2, 0.6, 0.9, 1.0};
  const ContextModel front = quad("face-front", q);
  q.faces_plus_z = false;
  const ContextModel back = quad("face-back", q);
  q.double_sided = true;
  const ContextModel both = quad("face-back-double", q);
  q.double_sided = false;
  q.faces_plus_z = true;
  q.node_scale = {-1.0, 1.0, 1.0};
  const ContextModel mirrored = quad("face-mirrored", q);
  EXPECT_EQ(draw({&back}).rgba, none.rgba) << "a back face must be culled";
  for (const ContextModel* m : {&front, &both, &mirrored}) {
    const StereoImage img = draw({m});
    int covered = 0;
    for (const QuadPixel& p : pixels(q, true)) {
      const glm::dvec4 got(img.at(p.eye, p.x, p.y));
      for (int c = 0; c < 3; ++c) ASSERT_NEAR(got[c], q.factor[c] * p.shade, 2e-3);
      ++covered;
    }
    EXPECT_GT(covered, 400);
  }
}

}  // namespace
}  // namespace volroam::test
