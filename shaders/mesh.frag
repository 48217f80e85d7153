#version 460
// Context geometry: base colour * (0.3 + 0.7 * |n . l|) under a headlight (both faces lit alike),
// opaque, premultiplied; the second target keeps the window depth for the ray caster.
layout(location = 0) in vec3 eye_pos;
layout(location = 1) in vec3 eye_normal;
layout(location = 2) in vec4 base_colour;
layout(location = 0) out vec4 out_colour;
layout(location = 1) out float out_depth;
void main() {
  vec3 n = normalize(eye_normal);
  vec3 l = normalize(-eye_pos);
  float shade = 0.3 + 0.7 * abs(dot(n, l));
  out_colour = vec4(base_colour.rgb * shade, 1.0);
  out_depth = gl_FragCoord.z;
}
