#include "volume/transfer_function.h"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <sstream>

#include <nlohmann/json.hpp>

#include "volume/colour.h"

namespace volroam {
namespace {

std::string colourSpaceName(ColourSpace s) {
  return s == ColourSpace::Srgb ? "srgb" : "linear";
}

glm::dvec4 lerp(const glm::dvec4& a, const glm::dvec4& b, double t) { return a + (b - a) * t; }

}  // namespace

Expected<TransferFunction> TransferFunction::create(std::vector<TfPoint> points,
                                                    ColourSpace space,
                                                    double opacity_reference_voxels) {
  if (points.size() < 2) return makeError("needs at least 2 control points");
  if (!(opacity_reference_voxels > 0.0) || !std::isfinite(opacity_reference_voxels))
    return makeError("opacity_reference_voxels must be positive");
  for (std::size_t i = 0; i < points.size(); ++i) {
    const auto& p = points[i];
    if (!std::isfinite(p.value)) return makeError("point " + std::to_string(i) + ": value is not finite");
    for (int c = 0; c < 4; ++c) {
      if (!(p.rgba[c] >= 0.0 && p.rgba[c] <= 1.0))
        return makeError("point " + std::to_string(i) + ": rgba component " + std::to_string(c) +
                         " is outside [0,1]");
    }
    if (i > 0 && p.value < points[i - 1].value)
      return makeError("points are not sorted by value (point " + std::to_string(i) + ")");
    if (i > 1 && p.value == points[i - 1].value && p.value == points[i - 2].value)
      return makeError("more than two points share value " + std::to_string(p.value));
  }
  TransferFunction tf;
  tf.declared_ = points;
  tf.space_ = space;
  tf.reference_ = opacity_reference_voxels;
  if (space == ColourSpace::Srgb) {
    for (auto& p : points)
      for (int c = 0; c < 3; ++c) p.rgba[c] = srgbToLinear(p.rgba[c]);
  }
  tf.points_ = std::move(points);
  return tf;
}

Expected<TransferFunction> TransferFunction::fromJson(const nlohmann::json& j,
                                                      const std::string& where) {
  auto fail = [&](const std::string& what) { return makeError(where + ": transfer function: " + what); };
  if (!j.is_object()) return fail("expected a JSON object");
  ColourSpace space = ColourSpace::Srgb;
  if (j.contains("colour_space")) {
    if (!j["colour_space"].is_string()) return fail("colour_space must be a string");
    const std::string s = j["colour_space"];
    if (s == "srgb") space = ColourSpace::Srgb;
    else if (s == "linear") space = ColourSpace::LinearRec709;
    else return fail("unknown colour_space '" + s + "' (use srgb or linear)");
  }
  double reference = 1.0;
  if (j.contains("opacity_reference_voxels")) {
    if (!j["opacity_reference_voxels"].is_number()) return fail("opacity_reference_voxels must be a number");
    reference = j["opacity_reference_voxels"];
  }
  if (!j.contains("points")) return fail("missing 'points'");
  if (!j["points"].is_array()) return fail("'points' must be an array");
  std::vector<TfPoint> points;
  for (std::size_t i = 0; i < j["points"].size(); ++i) {
    const auto& p = j["points"][i];
    const std::string at = "point " + std::to_string(i) + ": ";
    if (!p.is_object() || !p.contains("value") || !p["value"].is_number())
      return fail(at + "missing numeric 'value'");
    if (!p.contains("rgba") || !p["rgba"].is_array() || p["rgba"].size() != 4)
      return fail(at + "'rgba' must be an array of 4 numbers");
    TfPoint tp;
    tp.value = p["value"];
    for (int c = 0; c < 4; ++c) {
      if (!p["rgba"][c].is_number()) return fail(at + "'rgba' must be an array of 4 numbers");
      tp.rgba[c] = p["rgba"][c];
    }
    points.push_back(tp);
  }
  auto tf = create(std::move(points), space, reference);
  if (!tf) return fail(tf.error().message);
  return tf;
}

Expected<TransferFunction> TransferFunction::load(const std::filesystem::path& path) {
  std::ifstream in(path);
  if (!in) return makeError(path.string() + ": cannot open transfer function file");
  nlohmann::json j;
  try {
    in >> j;
  } catch (const nlohmann::json::parse_error& e) {
    return makeError(path.string() + ": invalid JSON at byte " + std::to_string(e.byte));
  }
  return fromJson(j, path.string());
}

nlohmann::json TransferFunction::toJson() const {
  nlohmann::json j;
  j["colour_space"] = colourSpaceName(space_);
  j["opacity_reference_voxels"] = reference_;
  j["points"] = nlohmann::json::array();
  for (const auto& p : declared_)
    j["points"].push_back({{"value", p.value}, {"rgba", {p.rgba.r, p.rgba.g, p.rgba.b, p.rgba.a}}});
  return j;
}

glm::dvec4 TransferFunction::evaluate(double s) const {
  if (s <= points_.front().value) return points_.front().rgba;
  if (s >= points_.back().value) return points_.back().rgba;
  // First point with value > s; the segment is [it-1, it]. At a step (equal values) s == value
  // falls to the right-hand side.
  auto it = std::upper_bound(points_.begin(), points_.end(), s,
                             [](double v, const TfPoint& p) { return v < p.value; });
  const TfPoint& b = *it;
  const TfPoint& a = *(it - 1);
  const double t = (s - a.value) / (b.value - a.value);
  return lerp(a.rgba, b.rgba, t);
}

double TransferFunction::extinction(double s) const {
  const double alpha = std::min(evaluate(s).a, 1.0 - 1e-12);
  return -std::log1p(-alpha) / reference_;
}

glm::dvec3 TransferFunction::premultiplied(double s) const {
  const glm::dvec4 c = evaluate(s);
  return glm::dvec3(c) * c.a;
}

OpacityPrefix::OpacityPrefix(const TransferFunction& tf, const ValueMapping& mapping) {
  const int n = 65536;
  point_visible_.resize(n);
  std::vector<std::uint8_t> cell(n, 0);
  for (int k = 0; k < n; ++k) point_visible_[k] = tf.evaluate(mapping.toData(k)).a > 0.0;
  for (int k = 0; k + 1 < n; ++k) cell[k] = point_visible_[k] || point_visible_[k + 1];
  // A control point strictly inside a cell can carry a spike the endpoints miss.
  for (const auto& p : tf.points()) {
    if (p.rgba.a <= 0.0) continue;
    const double internal = mapping.toInternal(p.value);
    if (internal < 0.0 || internal >= n - 1) continue;
    cell[static_cast<int>(std::floor(internal))] = 1;
  }
  prefix_.resize(n + 1, 0);
  for (int k = 0; k < n; ++k) prefix_[k + 1] = prefix_[k] + cell[k];
}

bool OpacityPrefix::transparent(Scalar lo, Scalar hi) const {
  VR_CHECK(!prefix_.empty(), "OpacityPrefix used before construction");
  VR_CHECK(lo <= hi, "OpacityPrefix range reversed");
  if (lo == hi) return !point_visible_[lo];
  return prefix_[hi] - prefix_[lo] == 0;
}

}  // namespace volroam
