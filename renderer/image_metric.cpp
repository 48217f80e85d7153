#include "renderer/image_metric.h"

#include <algorithm>
#include <cmath>
#include <cstdio>

#include <png.h>

#include "volume/colour.h"

namespace volroam {
namespace {

std::uint8_t toByte(double v) {
  return static_cast<std::uint8_t>(std::lround(std::clamp(v, 0.0, 1.0) * 255.0));
}

// libpng reports errors by longjmp: keep the jump target in a function with no locals to clobber.
bool encodeRows(png_structp png, png_infop info, FILE* f, const std::uint8_t* rgb,
                std::uint32_t width, std::uint32_t height) {
  if (setjmp(png_jmpbuf(png))) return false;
  png_init_io(png, f);
  png_set_IHDR(png, info, width, height, 8, PNG_COLOR_TYPE_RGB, PNG_INTERLACE_NONE,
               PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
  png_write_info(png, info);
  for (std::uint32_t y = 0; y < height; ++y)
    png_write_row(png, const_cast<png_bytep>(rgb + std::size_t(y) * width * 3));
  png_write_end(png, nullptr);
  return true;
}

// The only libpng user: 8-bit RGB rows, temp file then rename.
Status writeRgbPng(const std::vector<std::uint8_t>& rgb, std::uint32_t width, std::uint32_t height,
                   const std::filesystem::path& path) {
  const std::filesystem::path tmp = path.string() + ".tmp";
  FILE* f = std::fopen(tmp.c_str(), "wb");
  if (!f) return makeError(path.string() + ": cannot write the PNG");
  png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, nullptr, nullptr, nullptr);
  png_infop info = png ? png_create_info_struct(png) : nullptr;
  bool ok = png && info && encodeRows(png, info, f, rgb.data(), width, height);
  png_destroy_write_struct(&png, &info);
  ok = (std::fclose(f) == 0) && ok;
  std::error_code ec;
  if (ok) std::filesystem::rename(tmp, path, ec);
  if (!ok || ec) {
    std::filesystem::remove(tmp, ec);
    return makeError(path.string() + ": writing the PNG failed");
  }
  return Ok{};
}

}  // namespace

ImageDifference compareImages(const StereoImage& a, const StereoImage& b) {
  VR_CHECK(a.width == b.width && a.height == b.height && a.rgba.size() == b.rgba.size(),
           "compareImages: the images differ in size");
  ImageDifference d;
  const std::size_t pixels = a.rgba.size() / 4;
  d.per_pixel.resize(pixels);
  double sum = 0.0;
  for (std::size_t i = 0; i < pixels; ++i) {
    const glm::dvec3 ca(a.rgba[i * 4], a.rgba[i * 4 + 1], a.rgba[i * 4 + 2]);
    const glm::dvec3 cb(b.rgba[i * 4], b.rgba[i * 4 + 1], b.rgba[i * 4 + 2]);
    const double e = deltaELuv(linearRgbToLuv(glm::max(ca, 0.0)), linearRgbToLuv(glm::max(cb, 0.0)));
    d.per_pixel[i] = static_cast<float>(e);
    sum += e;
    d.max = std::max(d.max, e);
  }
  if (pixels == 0) return d;
  d.mean = sum / static_cast<double>(pixels);
  std::vector<float> sorted = d.per_pixel;
  const std::size_t k = std::min(pixels - 1, static_cast<std::size_t>(std::ceil(0.95 * static_cast<double>(pixels))) - 1);
  std::nth_element(sorted.begin(), sorted.begin() + static_cast<std::ptrdiff_t>(k), sorted.end());
  d.p95 = sorted[k];
  return d;
}

double maxChannelDifference(const StereoImage& a, const StereoImage& b) {
  VR_CHECK(a.rgba.size() == b.rgba.size(), "maxChannelDifference: the images differ in size");
  double m = 0.0;
  for (std::size_t i = 0; i < a.rgba.size(); ++i)
    m = std::max(m, static_cast<double>(std::abs(a.rgba[i] - b.rgba[i])));
  return m;
}

Status writeStereoPng(const StereoImage& image, const std::filesystem::path& path) {
  const std::uint32_t w = image.width, h = image.height;
  std::vector<std::uint8_t> rgb(std::size_t(w) * 2 * h * 3);
  for (int eye = 0; eye < 2; ++eye)
    for (std::uint32_t y = 0; y < h; ++y)
      for (std::uint32_t x = 0; x < w; ++x) {
        const glm::vec4 c = image.at(eye, x, y);
        std::uint8_t* out = &rgb[(std::size_t(y) * w * 2 + eye * w + x) * 3];
        for (int k = 0; k < 3; ++k) out[k] = toByte(linearToSrgb(static_cast<double>(c[k])));
      }
  return writeRgbPng(rgb, w * 2, h, path);
}

Status writeHeatMapPng(const ImageDifference& diff, std::uint32_t width, std::uint32_t height,
                       double full_scale, const std::filesystem::path& path) {
  VR_CHECK(diff.per_pixel.size() == std::size_t(width) * height * 2, "heat map size mismatch");
  std::vector<std::uint8_t> rgb(std::size_t(width) * 2 * height * 3);
  for (int eye = 0; eye < 2; ++eye)
    for (std::uint32_t y = 0; y < height; ++y)
      for (std::uint32_t x = 0; x < width; ++x) {
        const double v = std::clamp(static_cast<double>(diff.per_pixel[(std::size_t(eye) * height + y) * width + x]) / full_scale, 0.0, 1.0);
        std::uint8_t* out = &rgb[(std::size_t(y) * width * 2 + eye * width + x) * 3];
        out[0] = toByte(v * 3.0);
        out[1] = toByte(v * 3.0 - 1.0);
        out[2] = toByte(v * 3.0 - 2.0);
      }
  return writeRgbPng(rgb, width * 2, height, path);
}

}  // namespace volroam
