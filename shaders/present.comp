#version 460
// The present pass: the ray caster's stereo colour (premultiplied over black, shown opaque) into
// 8-bit texels exactly as the target swapchain image stores them, so that a bit-for-bit image copy
// puts the frame on the headset. The transfer is chosen per target so nothing is encoded twice:
// display-referred colour (the OCIO LUT's sRGB-encoded output) goes into an sRGB image as is and is
// decoded for a UNORM image, which the compositor reads as linear; scene-linear colour is encoded
// for an sRGB image. Variants by specialization constant (gpu_shared.h).
#extension GL_GOOGLE_include_directive : require
#include "gpu_shared.h"

layout(local_size_x = kLocalSize, local_size_y = kLocalSize, local_size_z = 1) in;

layout(constant_id = kSpecPresentTransfer) const uint kTransfer = kPresentRaw;
layout(constant_id = kSpecPresentBgra) const bool kBgra = false;

layout(set = 0, binding = kPresentBindingColour, rgba32f) uniform readonly image2DArray colour;
layout(set = 0, binding = kPresentBindingOut, rgba8) uniform writeonly image2DArray texels;

vec3 srgbEncode(vec3 v) {
  return mix(1.055 * pow(v, vec3(1.0 / 2.4)) - 0.055, 12.92 * v, lessThanEqual(v, vec3(0.0031308)));
}

vec3 srgbDecode(vec3 v) {
  return mix(pow((v + 0.055) / 1.055, vec3(2.4)), v / 12.92, lessThanEqual(v, vec3(0.04045)));
}

void main() {
  ivec3 p = ivec3(gl_GlobalInvocationID);
  if (any(greaterThanEqual(p.xy, imageSize(colour).xy))) return;
  vec3 c = clamp(imageLoad(colour, p).rgb, vec3(0.0), vec3(1.0));
  if (kTransfer == kPresentEncodeSrgb) c = srgbEncode(c);
  if (kTransfer == kPresentDecodeSrgb) c = srgbDecode(c);
  imageStore(texels, p, vec4(kBgra ? c.bgr : c, 1.0));
}
