// Transfer functions: piecewise-linear RGBA control points in data units, colours in a named
// colour space. Opacity alpha is the opacity of a slab `opacity_reference_voxels` finest voxels
// thick, so the extinction coefficient is tau(s) = -ln(1 - alpha(s)) / reference.
#pragma once

#include <filesystem>
#include <string>
#include <vector>

#include <glm/vec3.hpp>
#include <glm/vec4.hpp>
#include <nlohmann/json_fwd.hpp>

#include "volume/expected.h"
#include "volume/value_mapping.h"

namespace volroam {

enum class ColourSpace { Srgb, LinearRec709 };

struct TfPoint {
  double value = 0.0;      // data units
  glm::dvec4 rgba{0.0};    // colour in the TF's colour space, alpha in [0,1]
};

class TransferFunction {
 public:
  // Points must be sorted by value (two equal values make a step), components in [0,1].
  static Expected<TransferFunction> create(std::vector<TfPoint> points,
                                           ColourSpace space = ColourSpace::Srgb,
                                           double opacity_reference_voxels = 1.0);
  static Expected<TransferFunction> fromJson(const nlohmann::json& j, const std::string& where);
  static Expected<TransferFunction> load(const std::filesystem::path& path);
  nlohmann::json toJson() const;

  // Linear Rec.709 colour (not premultiplied) and alpha at a data value; clamps outside the points.
  glm::dvec4 evaluate(double data_value) const;
  // Extinction per finest voxel length.
  double extinction(double data_value) const;
  // Opacity-weighted (premultiplied, over black) linear colour.
  glm::dvec3 premultiplied(double data_value) const;

  const std::vector<TfPoint>& points() const { return points_; }
  ColourSpace colourSpace() const { return space_; }
  double opacityReferenceVoxels() const { return reference_; }

 private:
  std::vector<TfPoint> points_;  // colours already converted to linear
  std::vector<TfPoint> declared_;  // as written, for toJson()
  ColourSpace space_ = ColourSpace::Srgb;
  double reference_ = 1.0;
};

// O(1) test "does the TF give zero opacity on the whole internal range [lo, hi]?" by a prefix
// count of internal cells [k, k+1] on which alpha is non-zero anywhere.
class OpacityPrefix {
 public:
  OpacityPrefix() = default;
  OpacityPrefix(const TransferFunction& tf, const ValueMapping& mapping);
  bool transparent(Scalar lo, Scalar hi) const;

 private:
  std::vector<std::uint32_t> prefix_;  // prefix_[k] = visible cells among [0, k)
  std::vector<std::uint8_t> point_visible_;  // alpha > 0 at the integer value itself
};

}  // namespace volroam
