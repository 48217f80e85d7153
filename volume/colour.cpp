#include "volume/colour.h"

#include <cmath>

namespace volroam {

double srgbToLinear(double c) {
  return c <= 0.04045 ? c / 12.92 : std::pow((c + 0.055) / 1.055, 2.4);
}

double linearToSrgb(double c) {
  return c <= 0.0031308 ? 12.92 * c : 1.055 * std::pow(c, 1.0 / 2.4) - 0.055;
}

glm::dvec3 linearRgbToXyz(glm::dvec3 c) {
  // IEC 61966-2-1 matrix.
  return {0.4124564 * c.r + 0.3575761 * c.g + 0.1804375 * c.b,
          0.2126729 * c.r + 0.7151522 * c.g + 0.0721750 * c.b,
          0.0193339 * c.r + 0.1191920 * c.g + 0.9503041 * c.b};
}

glm::dvec3 xyzToLuv(glm::dvec3 xyz) {
  constexpr double kXn = 0.95047, kYn = 1.0, kZn = 1.08883;  // D65
  constexpr double kEpsilon = 216.0 / 24389.0, kKappa = 24389.0 / 27.0;
  const double denom_n = kXn + 15.0 * kYn + 3.0 * kZn;
  const double un = 4.0 * kXn / denom_n, vn = 9.0 * kYn / denom_n;
  const double yr = xyz.y / kYn;
  const double L = yr > kEpsilon ? 116.0 * std::cbrt(yr) - 16.0 : kKappa * yr;
  const double denom = xyz.x + 15.0 * xyz.y + 3.0 * xyz.z;
  if (denom <= 0.0) return {L, 0.0, 0.0};  // black: chromaticity undefined, u* = v* = 0
  const double u = 4.0 * xyz.x / denom, v = 9.0 * xyz.y / denom;
  return {L, 13.0 * L * (u - un), 13.0 * L * (v - vn)};
}

glm::dvec3 linearRgbToLuv(glm::dvec3 rgb) { return xyzToLuv(linearRgbToXyz(rgb)); }

double deltaELuv(glm::dvec3 a, glm::dvec3 b) {
  const glm::dvec3 d = a - b;
  return std::sqrt(d.x * d.x + d.y * d.y + d.z * d.z);
}

}  // namespace volroam
