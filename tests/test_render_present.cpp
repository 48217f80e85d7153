// Frames into someone else's images on the GPU (issue 8, the XR swapchains), on lavapipe with
// validation and without a runtime: stand-in swapchain images (R8G8B8A8 / B8G8R8A8, sRGB / UNORM,
// handed over in COLOR_ATTACHMENT_OPTIMAL, and D32 depth in DEPTH_STENCIL_ATTACHMENT_OPTIMAL, as
// OpenXR hands them out) receive the frame's colour with the transfer each format needs (an sRGB
// image stores the sRGB encoding, a UNORM image linear values: display-referred colour is decoded
// for UNORM, scene-linear colour encoded for sRGB; never twice), in the format's channel order,
// within one 8-bit step of the read-back float frame, and the frame's depth bit for bit. Targets
// smaller than the frame get the overlap. Formats the pass cannot write are refused.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <memory>
#include <vector>

#include "renderer/context.h"
#include "renderer/gpu_resources.h"
#include "renderer/ray_caster.h"
#include "renderer/vk_check.h"
#include "tests/gpu_test_support.h"
#include "tests/test_support.h"
#include "volume/brick_store.h"
#include "volume/transfer_function.h"

namespace volroam::test {
namespace {

constexpr std::uint32_t kSize = 24;

double srgbEncode(double v) { return v <= 0.0031308 ? 12.92 * v : 1.055 * std::pow(v, 1.0 / 2.4) - 0.055; }
double srgbDecode(double v) { return v <= 0.04045 ? v / 12.92 : std::pow((v + 0.055) / 1.055, 2.4); }

// A swapchain image stand-in: device-local, optimal tiling, the usage OpenXR swapchains get here.
struct TargetImage {
  ImageOwner image;
  MemoryOwner memory;
};

TargetImage makeTarget(const Context& ctx, VkFormat format, std::uint32_t w, std::uint32_t h, bool depth) {
  const VkImageCreateInfo info{
      .sType = VK_STRUCTURE_TYPE_IMAGE_CREATE_INFO, .imageType = VK_IMAGE_TYPE_2D, .format = format,
      .extent = {w, h, 1}, .mipLevels = 1, .arrayLayers = 1, .samples = VK_SAMPLE_COUNT_1_BIT,
      .tiling = VK_IMAGE_TILING_OPTIMAL,
      .usage = VkImageUsageFlags(depth ? VK_IMAGE_USAGE_DEPTH_STENCIL_ATTACHMENT_BIT : VK_IMAGE_USAGE_COLOR_ATTACHMENT_BIT) |
               VK_IMAGE_USAGE_TRANSFER_DST_BIT | VK_IMAGE_USAGE_TRANSFER_SRC_BIT,
      .sharingMode = VK_SHARING_MODE_EXCLUSIVE, .initialLayout = VK_IMAGE_LAYOUT_UNDEFINED};
  VkImage image = VK_NULL_HANDLE;
  VK_CHECK(vkCreateImage(ctx.device(), &info, nullptr, &image));
  TargetImage t{ImageOwner(ctx.device(), image), {}};
  ctx.name(image, VK_OBJECT_TYPE_IMAGE, depth ? "test/swapchain-depth" : "test/swapchain-colour");
  VkMemoryRequirements req;
  vkGetImageMemoryRequirements(ctx.device(), image, &req);
  const VkMemoryAllocateInfo alloc{.sType = VK_STRUCTURE_TYPE_MEMORY_ALLOCATE_INFO, .allocationSize = req.size,
                                   .memoryTypeIndex = ctx.memoryType(req.memoryTypeBits, VK_MEMORY_PROPERTY_DEVICE_LOCAL_BIT)};
  VkDeviceMemory memory = VK_NULL_HANDLE;
  VK_CHECK(vkAllocateMemory(ctx.device(), &alloc, nullptr, &memory));
  t.memory = MemoryOwner(ctx.device(), memory);
  VK_CHECK(vkBindImageMemory(ctx.device(), image, memory, 0));
  const VkImageAspectFlags aspect = depth ? VK_IMAGE_ASPECT_DEPTH_BIT : VK_IMAGE_ASPECT_COLOR_BIT;
  const VkImageLayout layout =
      depth ? VK_IMAGE_LAYOUT_DEPTH_STENCIL_ATTACHMENT_OPTIMAL : VK_IMAGE_LAYOUT_COLOR_ATTACHMENT_OPTIMAL;
  ctx.submitAndWait([&](VkCommandBuffer cmd) {  // as the runtime hands it out
    imageBarrier(cmd, image, VK_PIPELINE_STAGE_TOP_OF_PIPE_BIT, 0, VK_IMAGE_LAYOUT_UNDEFINED,
                 VK_PIPELINE_STAGE_ALL_COMMANDS_BIT, VK_ACCESS_MEMORY_READ_BIT, layout, {aspect, 0, 1, 0, 1});
  });
  return t;
}

// The image's texels (4 bytes each), read as the next user would: from its hand-over layout.
std::vector<std::uint8_t> readTarget(const Context& ctx, VkImage image, std::uint32_t w, std::uint32_t h, bool depth) {
  Buffer buffer = createBuffer(ctx, VkDeviceSize(w) * h * 4, VK_BUFFER_USAGE_TRANSFER_DST_BIT, MemoryIntent::Readback,
                               "test/target-readback");
  const VkImageAspectFlags aspect = depth ? VK_IMAGE_ASPECT_DEPTH_BIT : VK_IMAGE_ASPECT_COLOR_BIT;
  const VkImageLayout layout =
      depth ? VK_IMAGE_LAYOUT_DEPTH_STENCIL_ATTACHMENT_OPTIMAL : VK_IMAGE_LAYOUT_COLOR_ATTACHMENT_OPTIMAL;
  ctx.submitAndWait([&](VkCommandBuffer cmd) {
    imageBarrier(cmd, image, VK_PIPELINE_STAGE_ALL_COMMANDS_BIT, VK_ACCESS_MEMORY_WRITE_BIT, layout,
                 VK_PIPELINE_STAGE_TRANSFER_BIT, VK_ACCESS_TRANSFER_READ_BIT, VK_IMAGE_LAYOUT_TRANSFER_SRC_OPTIMAL,
                 {aspect, 0, 1, 0, 1});
    const VkBufferImageCopy region{.imageSubresource = {aspect, 0, 0, 1}, .imageExtent = {w, h, 1}};
    vkCmdCopyImageToBuffer(cmd, image, VK_IMAGE_LAYOUT_TRANSFER_SRC_OPTIMAL, buffer.get(), 1, &region);
    const VkMemoryBarrier to_host{.sType = VK_STRUCTURE_TYPE_MEMORY_BARRIER, .srcAccessMask = VK_ACCESS_TRANSFER_WRITE_BIT,
                                  .dstAccessMask = VK_ACCESS_HOST_READ_BIT};
    vkCmdPipelineBarrier(cmd, VK_PIPELINE_STAGE_TRANSFER_BIT, VK_PIPELINE_STAGE_HOST_BIT, 0, 1, &to_host, 0, nullptr, 0,
                         nullptr);
  });
  const auto* p = static_cast<const std::uint8_t*>(buffer.mapped);
  return {p, p + std::size_t(w) * h * 4};
}

class PresentTest : public GpuTest {
 protected:
  static void SetUpTestSuite() {
    dir_ = new ScratchDir("render-present");
    store_ = phantomStore("head:32", *dir_ / "head.vrs").release();
    tf_ = new TransferFunction(sceneTf("head.json"));
    // A display LUT by hand (the renderer only needs its shape): identity over the shaper's
    // domain, so the display-referred frame is the shaped, log-like colour in [0, 1].
    lut_ = new DisplayLut;
    lut_->size = 2;
    for (int b = 0; b < 2; ++b)
      for (int g = 0; g < 2; ++g)
        for (int r = 0; r < 2; ++r)
          for (float v : {float(r), float(g), float(b), 1.0f}) lut_->rgba.push_back(v);
  }
  static void TearDownTestSuite() {
    delete lut_;
    delete tf_;
    delete store_;
    delete dir_;
  }
  std::unique_ptr<Renderer> renderer(bool display_referred) const {
    auto r = Renderer::create(*ctx_, *store_, *tf_,
                              {.width = kSize, .height = kSize, .atlas = {.max_bricks = 8, .max_uploads = 8},
                               .plain_volume = true, .display_lut = display_referred ? lut_ : nullptr});
    VR_CHECK(r.ok(), "renderer");
    return std::move(r).value();
  }
  static FrameRequest request(const PresentTargets* targets) {
    const glm::dquat tilt = glm::angleAxis(0.3, glm::normalize(glm::dvec3(1.0, 1.0, 0.0)));
    return {.view = stereoView(Pose{tilt * glm::dvec3(0.0, 0.0, 0.9), tilt}, 1.0), .settings = {.base_step = 0.5f},
            .plain = true, .readback = true, .present = targets};
  }

  // Renders one frame into targets of `format` (w x h) and checks every texel of both eyes.
  void check(bool display_referred, VkFormat format, std::uint32_t w, std::uint32_t h) {
    SCOPED_TRACE(std::string(display_referred ? "display-referred" : "scene-linear") + " into format " +
                 std::to_string(format) + " " + std::to_string(w) + "x" + std::to_string(h));
    std::vector<TargetImage> colour, depth;
    for (int e = 0; e < 2; ++e) {
      colour.push_back(makeTarget(*ctx_, format, w, h, false));
      depth.push_back(makeTarget(*ctx_, VK_FORMAT_D32_SFLOAT, w, h, true));
    }
    const PresentTargets targets{.colour = {colour[0].image.get(), colour[1].image.get()}, .colour_format = format,
                                 .depth = {depth[0].image.get(), depth[1].image.get()}, .width = w, .height = h};
    auto r = renderer(display_referred);
    auto frame = r->render(request(&targets));
    ASSERT_TRUE(frame.ok()) << frame.error().message;
    const StereoImage& img = *frame->image;
    const bool srgb = format == VK_FORMAT_R8G8B8A8_SRGB || format == VK_FORMAT_B8G8R8A8_SRGB;
    const bool bgra = format == VK_FORMAT_B8G8R8A8_SRGB || format == VK_FORMAT_B8G8R8A8_UNORM;
    int worst = 0, distinct_reds = 0;
    std::vector<bool> seen(256, false);
    for (int e = 0; e < 2; ++e) {
      const auto texels = readTarget(*ctx_, colour[e].image.get(), w, h, false);
      const auto depths = readTarget(*ctx_, depth[e].image.get(), w, h, true);
      for (std::uint32_t y = 0; y < h; ++y)
        for (std::uint32_t x = 0; x < w; ++x) {
          const glm::vec4 c = img.at(e, x, y);
          const std::uint8_t* t = &texels[(std::size_t(y) * w + x) * 4];
          for (int k = 0; k < 3; ++k) {
            double v = std::clamp(double(c[k]), 0.0, 1.0);  // as the frame holds it
            if (srgb && !display_referred) v = srgbEncode(v);
            if (!srgb && display_referred) v = srgbDecode(v);
            const int stored = t[bgra ? 2 - k : k];
            worst = std::max(worst, std::abs(stored - int(std::lround(v * 255.0))));
            if (k == 0 && !seen[stored]) seen[stored] = true, ++distinct_reds;
          }
          ASSERT_EQ(t[3], 255) << "shown opaque";
          float z = 0.0f;
          std::memcpy(&z, &depths[(std::size_t(y) * w + x) * 4], 4);
          ASSERT_EQ(z, img.depthAt(e, x, y)) << "eye " << e << " pixel " << x << "," << y;
        }
    }
    EXPECT_LE(worst, 1) << "8-bit steps between the stored texel and the frame's colour";
    EXPECT_GT(distinct_reds, 20) << "the frame should hold many colours";
  }

  static inline ScratchDir* dir_ = nullptr;
  static inline BrickStore* store_ = nullptr;
  static inline TransferFunction* tf_ = nullptr;
  static inline DisplayLut* lut_ = nullptr;
};

TEST_F(PresentTest, EachSwapchainFormatGetsTheFrameEncodedOnce) {
  for (bool display_referred : {true, false})
    for (VkFormat f : {VK_FORMAT_R8G8B8A8_SRGB, VK_FORMAT_B8G8R8A8_SRGB, VK_FORMAT_R8G8B8A8_UNORM,
                       VK_FORMAT_B8G8R8A8_UNORM})
      check(display_referred, f, kSize, kSize);
}

TEST_F(PresentTest, SmallerTargetsGetTheOverlap) { check(true, VK_FORMAT_R8G8B8A8_SRGB, kSize - 8, kSize - 5); }

TEST_F(PresentTest, FormatsThePassCannotWriteAreRefused) {
  std::vector<TargetImage> colour;
  for (int e = 0; e < 2; ++e) colour.push_back(makeTarget(*ctx_, VK_FORMAT_R16G16B16A16_SFLOAT, kSize, kSize, false));
  const PresentTargets targets{.colour = {colour[0].image.get(), colour[1].image.get()},
                               .colour_format = VK_FORMAT_R16G16B16A16_SFLOAT, .width = kSize, .height = kSize};
  auto r = renderer(true);
  const auto frame = r->render(request(&targets));
  ASSERT_FALSE(frame.ok());
  EXPECT_NE(frame.error().message.find("expected R8G8B8A8 or B8G8R8A8"), std::string::npos) << frame.error().message;
}

}  // namespace
}  // namespace volroam::test
