// The image metric of issue 5: per-pixel CIELUV dE between two stereo images (colours are
// premultiplied linear Rec.709 over black, as the ray caster writes them), with mean, 95th
// percentile and max, a dE heat map, and PNG output (sRGB-encoded, eyes side by side).
#pragma once

#include <filesystem>
#include <vector>

#include "renderer/ray_caster.h"
#include "volume/expected.h"

namespace volroam {

struct ImageDifference {
  double mean = 0.0, p95 = 0.0, max = 0.0;
  std::vector<float> per_pixel;  // same layout as StereoImage, one value per pixel
};

// The images must have the same size (a broken invariant otherwise).
ImageDifference compareImages(const StereoImage& a, const StereoImage& b);

// Largest absolute per-channel difference of any pixel.
double maxChannelDifference(const StereoImage& a, const StereoImage& b);

// 8-bit sRGB, eyes side by side (left, right): width 2W, height H. Written to a temporary name
// beside `path` and renamed, so no reader sees half a file.
Status writeStereoPng(const StereoImage& image, const std::filesystem::path& path);
// The dE heat map: black at 0, through red and yellow to white at `full_scale` and above.
Status writeHeatMapPng(const ImageDifference& diff, std::uint32_t width, std::uint32_t height,
                       double full_scale, const std::filesystem::path& path);

}  // namespace volroam
