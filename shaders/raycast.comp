#version 460
// The stereo ray caster: one invocation per pixel per eye (z = eye layer), front-to-back
// compositing over the cut's bricks, each sampled at its own level, segments clipped at brick
// boundaries. Variants by specialization constant (gpu_shared.h): bricks or one plain texture,
// the sampling mode, and post-classification or pre-integration.
#extension GL_GOOGLE_include_directive : require
#include "gpu_shared.h"

layout(local_size_x = kLocalSize, local_size_y = kLocalSize, local_size_z = 1) in;

layout(constant_id = kSpecBricked) const bool kBricked = true;
layout(constant_id = kSpecSampling) const uint kSampling = kSamplingConstant;
layout(constant_id = kSpecPreint) const bool kPreint = false;
layout(constant_id = kSpecTransition) const uint kTransition = kTransitionNone;

layout(set = 0, binding = kBindingFrame, std140) uniform FrameBlock { FrameUniforms u; };
layout(set = 0, binding = kBindingVolume) uniform sampler3D volumeTex;
layout(set = 0, binding = kBindingTf) uniform sampler1D tfTex;
layout(set = 0, binding = kBindingPreint) uniform sampler3D preintTex;
layout(set = 0, binding = kBindingGrid, std430) readonly buffer GridBlock { uint cells[]; };
layout(set = 0, binding = kBindingNodes, std430) readonly buffer NodeBlock { GpuNode nodes[]; };
layout(set = 0, binding = kBindingOutput, rgba32f) uniform writeonly image2DArray outImage;
layout(set = 0, binding = kBindingCounters, std430) buffer CounterBlock { uint samples_taken; };
layout(set = 0, binding = kBindingMeshColour, rgba32f) uniform readonly image2DArray meshColour;
layout(set = 0, binding = kBindingMeshDepth, r32f) uniform readonly image2DArray meshDepth;
layout(set = 0, binding = kBindingDisplayLut) uniform sampler3D displayLut;
layout(set = 0, binding = kBindingDepth, r32f) uniform writeonly image2DArray depthImage;

// The ray's depth point (kBindingDepth): the ray parameter where the accumulated opacity first
// reached u.depth.x; negative until then.
float g_depth_t = -1.0;

// Called when a step of opacity `a` over [t, t + dt] took the accumulated opacity from `before`
// to at least the threshold: the crossing inside the step, with opacity accruing as in a
// homogeneous medium (1 - (1 - a)^f over the fraction f of the step).
void noteDepthCrossing(float before, float a, float t, float dt) {
  float f = 0.0;
  if (a < 0.999999 && before < u.depth.x)
    f = clamp(log((1.0 - u.depth.x) / (1.0 - before)) / log(1.0 - a), 0.0, 1.0);
  g_depth_t = t + f * dt;
}

// Where a segment samples: texel = tex_origin + (p - box_lo) * tex_scale, in atlas texels.
struct Segment {
  vec3 tex_origin;
  float tex_scale;
  vec3 box_lo;
  float level_factor;  // finest voxels per sample of the segment's level
  vec3 box_hi;
  uint coarse_count;   // coarser neighbour nodes (kTransition*), distinct, in coarse[0..count)
  uint coarse[kMaxCoarseNeighbours];
};

float sampleAt(vec3 tex_origin, float tex_scale, vec3 box_lo, vec3 p) {
  vec3 texel = tex_origin + (p - box_lo) * tex_scale;
  return texture(volumeTex, texel / u.atlas_dims.xyz).r;
}

float sampleNode(uint n, vec3 p) {
  GpuNode c = nodes[n];
  return sampleAt(c.slot_origin.xyz, c.slot_origin.w, c.box_lo.xyz, p);
}

// Distance from p to a node's box (0 inside).
float boxDistance(uint n, vec3 p) {
  vec3 outside = max(max(nodes[n].box_lo.xyz - p, p - nodes[n].box_hi.xyz), vec3(0.0));
  return length(outside);
}

// The brick's own field averaged over a box of one sample, half a sample either side of p (8
// fetches, all inside the brick's apron for p in its box). At the next coarser level's sample
// centres this is exactly that level's sample; it is the same function in every brick of a level.
float sampleSmoothed(Segment s, vec3 p) {
  float r = 0.5 * s.level_factor;
  float sum = 0.0;
  for (int i = 0; i < 8; ++i) {
    vec3 o = vec3((i & 1) != 0 ? r : -r, (i & 2) != 0 ? r : -r, (i & 4) != 0 ? r : -r);
    sum += sampleAt(s.tex_origin, s.tex_scale, s.box_lo, p + o);
  }
  return 0.125 * sum;
}

float sampleValue(Segment s, vec3 p) {
  float v = sampleAt(s.tex_origin, s.tex_scale, s.box_lo, p);
  if (kTransition == kTransitionNone || !kBricked || s.coarse_count == 0u) return v;
  // The nearest coarser node: the blend weight is a function of the distance to the union of
  // coarser nodes, so bricks of one level agree on it where they meet.
  float best = 1e30;
  uint nb = kEmptyCell;
  for (uint i = 0u; i < s.coarse_count; ++i) {
    float d = boxDistance(s.coarse[i], p);
    if (d < best) {
      best = d;
      nb = s.coarse[i];
    }
  }
  float narrow = 0.5 * nodes[nb].box_hi.w;  // the coarse brick's apron reaches this far
  if (kTransition == kTransitionNarrow) {
    if (best >= narrow) return v;
    return mix(sampleNode(nb, p), v, best / narrow);
  }
  float zone = max(u.lod.x * float(u.grid_dims.w) * s.level_factor, narrow);
  if (best >= zone) return v;
  float target = sampleSmoothed(s, p);
  if (best < narrow) target = mix(sampleNode(nb, p), target, best / narrow);
  return mix(v, target, smoothstep(0.0, 1.0, 1.0 - best / zone));
}

uint cellNode(vec3 p) {
  float cell_size = float(u.grid_dims.w);
  if (any(lessThan(p, vec3(0.0))) || any(greaterThanEqual(p, u.volume_dims.xyz))) return kEmptyCell;
  ivec3 grid = u.grid_dims.xyz;
  ivec3 cell = clamp(ivec3(floor(p / cell_size)), ivec3(0), grid - 1);
  return cells[(cell.z * grid.y + cell.y) * grid.x + cell.x];
}

// Coarser neighbours of a node among its 26 neighbour regions (each as large as the node's box).
// Nodes are aligned to their own size, so a coarser node that touches a region covers all of it
// and one lookup just outside the box finds it; a zone of at most one brick reaches no further.
void findCoarseNeighbours(inout Segment s, float level) {
  s.coarse_count = 0u;
  if (kTransition == kTransitionNone) return;
  vec3 centre = 0.5 * (s.box_lo + s.box_hi);
  vec3 half_extent = 0.5 * (s.box_hi - s.box_lo) + 0.5;
  for (int i = 0; i < 27; ++i) {
    ivec3 dir = ivec3(i % 3, (i / 3) % 3, i / 9) - 1;
    if (dir == ivec3(0)) continue;
    uint n = cellNode(centre + vec3(dir) * half_extent);
    if (n == kEmptyCell || nodes[n].box_lo.w >= level) continue;
    bool seen = false;
    for (uint j = 0u; j < s.coarse_count; ++j) seen = seen || s.coarse[j] == n;
    if (!seen) s.coarse[s.coarse_count++] = n;
  }
}

// Normalised internal value -> TF domain coordinate in [0, 1].
float tfDomain(float v) {
  return clamp((v - u.tf_range.x) / (u.tf_range.y - u.tf_range.x), 0.0, 1.0);
}

// Post-classification, opacity-corrected for a step of dt voxels. The TF texture holds
// premultiplied colour, so interpolation between texels does not bleed colour.
vec4 classifyPost(float v, float dt) {
  float n = u.tf_range.w;
  vec4 e = texture(tfTex, (tfDomain(v) * (n - 1.0) + 0.5) / n);
  if (e.a <= 0.0) return vec4(0.0);
  float a = min(e.a, 0.999999);
  float corrected = 1.0 - pow(1.0 - a, dt / u.volume_dims.w);
  return vec4(e.rgb * (corrected / e.a), corrected);
}

// Pre-integrated segment from s_f to s_b over dt voxels: exponential slices h_j = h0 2^j, linear
// in h between the two slices around dt (ALGORITHMS.md section 8; the texture's filter does it
// with the slice coordinate j + (h - h_j) / h_j, not log2(h / h0), which would over-weight the
// longer slice: +5% opacity midway for thin media); outside the slices' range the nearest slice
// is opacity-corrected.
vec4 classifyPreint(float s_f, float s_b, float dt) {
  float n = u.preint.z;
  float slices = u.preint.y;
  float h_lo = u.preint.x;
  float h_hi = h_lo * exp2(slices - 1.0);
  float h = clamp(dt, h_lo, h_hi);
  float j = min(floor(log2(h / h_lo)), max(slices - 2.0, 0.0));
  float h_j = h_lo * exp2(j);
  float slice = min(j + (h - h_j) / h_j, slices - 1.0);
  vec3 coord = vec3((tfDomain(s_f) * (n - 1.0) + 0.5) / n, (tfDomain(s_b) * (n - 1.0) + 0.5) / n,
                    (slice + 0.5) / slices);
  vec4 e = texture(preintTex, coord);
  if (h == dt || e.a <= 0.0) return e;
  float a = min(e.a, 0.999999);
  float corrected = 1.0 - pow(1.0 - a, dt / h);
  return vec4(e.rgb * (corrected / e.a), corrected);
}

float stepFor(float level_factor, float alpha) {
  float h = u.step.x;
  if (kSampling == kSamplingOpacity || kSampling == kSamplingLodOpacity)
    h = u.step.y + (u.step.z - u.step.y) * pow(alpha, u.step.w);
  if (kSampling == kSamplingLod || kSampling == kSamplingLodOpacity)
    h *= min(level_factor, kMaxLodStepFactor);
  return h;
}

// Composites [ta, tb] of the ray o + t d inside one segment; steps are shortened so that a whole
// number of them ends exactly on the segment's boundary.
void marchSegment(Segment s, vec3 o, vec3 d, float ta, float tb, inout vec4 acc, inout uint count) {
  float ert = u.tf_range.z;
  float t = ta;
  float s_front = kPreint ? sampleValue(s, o + d * ta) : 0.0;
  if (kPreint) count += 1u;
  while (t < tb - 1e-4 && acc.a < ert) {
    float h = stepFor(s.level_factor, acc.a);
    float remaining = tb - t;
    float dt = remaining / max(ceil(remaining / h - 1e-3), 1.0);
    vec4 c;
    if (kPreint) {
      float s_back = sampleValue(s, o + d * (t + dt));
      c = classifyPreint(s_front, s_back, dt);
      s_front = s_back;
    } else {
      c = classifyPost(sampleValue(s, o + d * (t + 0.5 * dt)), dt);
    }
    count += 1u;
    float before = acc.a;
    acc += (1.0 - acc.a) * c;
    if (g_depth_t < 0.0 && acc.a >= u.depth.x) noteDepthCrossing(before, c.a, t, dt);
    t += dt;
  }
}

// Exit distance of the ray from the box [lo, hi] (inv_d: 1 / d with zeros made tiny).
float boxExit(vec3 o, vec3 inv_d, vec3 lo, vec3 hi) {
  vec3 a = (lo - o) * inv_d;
  vec3 b = (hi - o) * inv_d;
  vec3 far_t = max(a, b);
  return min(far_t.x, min(far_t.y, far_t.z));
}

float boxEntry(vec3 o, vec3 inv_d, vec3 lo, vec3 hi) {
  vec3 a = (lo - o) * inv_d;
  vec3 b = (hi - o) * inv_d;
  vec3 near_t = min(a, b);
  return max(near_t.x, max(near_t.y, near_t.z));
}

// Scene-linear colour -> display-encoded colour through the OCIO display LUT (LutShaper in
// colour_management.h: linear below the knee, logarithmic above, clamped to [0, max_linear]).
vec3 displayTransform(vec3 scene_linear) {
  vec3 x = clamp(scene_linear, vec3(0.0), vec3(u.display.y));
  vec3 unit = log2(1.0 + x / u.display.x) * u.display.z;
  float n = u.display.w;
  return texture(displayLut, unit * ((n - 1.0) / n) + 0.5 / n).rgb;
}

// Composites the volume along [t0, t1] of the ray o + t d into acc.
void marchRange(vec3 o, vec3 d, vec3 inv_d, float t0, float t1, inout vec4 acc, inout uint count) {
  vec3 dims = u.volume_dims.xyz;
  if (t0 < t1) {
    if (!kBricked) {
      Segment whole;
      whole.tex_origin = vec3(0.0);
      whole.tex_scale = 1.0;
      whole.box_lo = vec3(0.0);
      whole.level_factor = 1.0;
      whole.box_hi = dims;
      whole.coarse_count = 0u;
      marchSegment(whole, o, d, t0, t1, acc, count);
    } else {
      float cell_size = float(u.grid_dims.w);
      ivec3 grid = u.grid_dims.xyz;
      float t = t0;
      // Each pass of the loop leaves one node box (or one empty grid cell), so a ray visits at
      // most the grid's cells; the bound only guards against a malformed page table.
      for (int guard = 0; guard < 4 * (grid.x + grid.y + grid.z) + 16 && t < t1 &&
                          acc.a < u.tf_range.z; ++guard) {
        vec3 p = o + d * (t + 1e-3);
        ivec3 cell = clamp(ivec3(floor(p / cell_size)), ivec3(0), grid - 1);
        uint index = cells[(cell.z * grid.y + cell.y) * grid.x + cell.x];
        vec3 lo, hi;
        if (index == kEmptyCell) {
          lo = vec3(cell) * cell_size;
          hi = min(lo + cell_size, dims);
        } else {
          lo = nodes[index].box_lo.xyz;
          hi = nodes[index].box_hi.xyz;
        }
        float t_exit = max(min(boxExit(o, inv_d, lo, hi), t1), t + 1e-3);
        if (index != kEmptyCell) {
          GpuNode node = nodes[index];
          Segment s;
          s.tex_origin = node.slot_origin.xyz;
          s.tex_scale = node.slot_origin.w;
          s.box_lo = node.box_lo.xyz;
          s.level_factor = node.box_hi.w;
          s.box_hi = node.box_hi.xyz;
          findCoarseNeighbours(s, node.box_lo.w);
          marchSegment(s, o, d, t, t_exit, acc, count);
        }
        t = t_exit;
      }
    }
  }
}

void main() {
  uvec3 gid = gl_GlobalInvocationID;
  if (gid.x >= uint(u.image.x) || gid.y >= uint(u.image.y)) return;
  uint eye = gid.z;

  // The ray starts on the near plane (z = 0 in Vulkan clip space), so nothing in front of it
  // is drawn and nothing behind the eye is either.
  vec2 ndc = (vec2(gid.xy) + 0.5) / vec2(u.image.xy) * 2.0 - 1.0;
  vec4 near_h = u.eye[eye].voxel_from_clip * vec4(ndc, 0.0, 1.0);
  vec3 o = u.eye[eye].origin_voxel.xyz;
  vec3 near_p = near_h.xyz / near_h.w;
  vec3 d = normalize(near_p - o);
  float t_near = length(near_p - o);
  vec3 inv_d = 1.0 / mix(d, vec3(1e-8), lessThan(abs(d), vec3(1e-8)));

  vec3 dims = u.volume_dims.xyz;
  float t0 = max(boxEntry(o, inv_d, vec3(0.0), dims), t_near);
  float t1 = boxExit(o, inv_d, vec3(0.0), dims);
  // Context geometry: the ray stops at its depth, and the volume composites over its colour.
  // Depth 1 (the clear value) is no geometry, so t1 and the result are unchanged there.
  float mesh_z = imageLoad(meshDepth, ivec3(gid.xy, int(eye))).r;
  bool has_mesh = mesh_z < 1.0;
  if (has_mesh) {
    vec4 mesh_h = u.eye[eye].voxel_from_clip * vec4(ndc, mesh_z, 1.0);
    t1 = min(t1, length(mesh_h.xyz / mesh_h.w - o));
  }
  vec4 acc = vec4(0.0);
  uint count = 0u;
  // Blended geometry (one layer, its nearest depth; in front of the opaque geometry by the depth
  // test): the volume in front of it, then it, then the volume behind it down to t1.
  float blend_z = imageLoad(meshDepth, ivec3(gid.xy, int(eye + kMeshBlendLayer))).r;
  if (blend_z < 1.0) {
    vec4 blend_h = u.eye[eye].voxel_from_clip * vec4(ndc, blend_z, 1.0);
    float t_blend = length(blend_h.xyz / blend_h.w - o);
    marchRange(o, d, inv_d, t0, min(t1, t_blend), acc, count);
    acc += (1.0 - acc.a) * imageLoad(meshColour, ivec3(gid.xy, int(eye + kMeshBlendLayer)));
    if (g_depth_t < 0.0 && acc.a >= u.depth.x) g_depth_t = t_blend;
    marchRange(o, d, inv_d, max(t0, t_blend), t1, acc, count);
  } else {
    marchRange(o, d, inv_d, t0, t1, acc, count);
  }
  if (has_mesh) acc += (1.0 - acc.a) * imageLoad(meshColour, ivec3(gid.xy, int(eye)));
  // Depth: the opaque geometry's (1: none), or the ray's depth point when it is nearer.
  float depth = mesh_z;
  if (g_depth_t >= 0.0) {
    vec4 hit_h = u.eye[eye].clip_from_voxel * vec4(o + d * g_depth_t, 1.0);
    depth = min(depth, clamp(hit_h.z / hit_h.w, 0.0, 1.0));
  }
  imageStore(depthImage, ivec3(gid.xy, int(eye)), vec4(depth));
  // Everything above is scene-linear, composited over black; the display transform comes last.
  if (u.display.w > 0.0) acc.rgb = displayTransform(acc.rgb);
  imageStore(outImage, ivec3(gid.xy, int(eye)), acc);
  atomicAdd(samples_taken, count);
}
