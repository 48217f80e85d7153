// Colour science used by the error metric and the image metric: linear Rec.709/sRGB (D65)
// to CIE XYZ to CIELUV, and the CIELUV colour difference dE.
#pragma once

#include <glm/vec3.hpp>

namespace volroam {

// sRGB transfer function (IEC 61966-2-1), per channel.
double srgbToLinear(double encoded);
double linearToSrgb(double linear);

// Linear Rec.709 primaries, D65 white -> XYZ with Y in [0,1].
glm::dvec3 linearRgbToXyz(glm::dvec3 rgb);
// XYZ -> CIE L*u*v* relative to the D65 white point (Yn = 1).
glm::dvec3 xyzToLuv(glm::dvec3 xyz);
glm::dvec3 linearRgbToLuv(glm::dvec3 rgb);

// Euclidean distance in CIELUV.
double deltaELuv(glm::dvec3 luv_a, glm::dvec3 luv_b);

}  // namespace volroam
