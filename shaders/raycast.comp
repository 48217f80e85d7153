#version 460
// The stereo ray caster: one invocation per pixel per eye (z = eye layer), front-to-back
// compositing over the cut's bricks, each sampled at its own level, segments clipped at brick
// boundaries. Variants by specialization constant (gpu_shared.h): bricks or one plain texture,
// the sampling mode, post-classification or pre-integration, and the LOD transition.
#extension GL_GOOGLE_include_directive : require
#extension GL_KHR_shader_subgroup_arithmetic : require
#extension GL_KHR_shader_subgroup_basic : require
#extension GL_KHR_shader_subgroup_vote : require
#include "gpu_shared.h"

layout(local_size_x = kLocalSize, local_size_y = kLocalSize, local_size_z = 1) in;

layout(constant_id = kSpecBricked) const bool kBricked = true;
layout(constant_id = kSpecSampling) const uint kSampling = kSamplingConstant;
layout(constant_id = kSpecPreint) const bool kPreint = false;
layout(constant_id = kSpecTransition) const uint kTransition = kTransitionNone;
layout(constant_id = kSpecDisplay) const bool kDisplay = true;
layout(constant_id = kSpecMeshes) const bool kMeshes = true;

layout(set = 0, binding = kBindingFrame, std140) uniform FrameBlock { FrameUniforms u; };
layout(set = 0, binding = kBindingVolume) uniform sampler3D volumeTex;
layout(set = 0, binding = kBindingTf) uniform sampler1D tfTex;
layout(set = 0, binding = kBindingPreint) uniform sampler3D preintTex;
layout(set = 0, binding = kBindingGrid, std430) readonly buffer GridBlock { uint cells[]; };
layout(set = 0, binding = kBindingNodes, std430) readonly buffer NodeBlock { GpuNode nodes[]; };
layout(set = 0, binding = kBindingOutput, rgba32f) uniform writeonly image2DArray outImage;
layout(set = 0, binding = kBindingCounters, std430) buffer CounterBlock { GpuCounters counters; };
layout(set = 0, binding = kBindingMeshColour, rgba32f) uniform readonly image2DArray meshColour;
layout(set = 0, binding = kBindingMeshDepth, r32f) uniform readonly image2DArray meshDepth;
layout(set = 0, binding = kBindingDisplayLut) uniform sampler3D displayLut;
layout(set = 0, binding = kBindingDepth, r32f) uniform writeonly image2DArray depthImage;

// The ray's depth point (kBindingDepth): the ray parameter where the accumulated opacity first
// reached u.depth.x; negative until then.
float g_depth_t = -1.0;
// The step in which the march crossed u.depth.x (before: accumulated opacity before it, a: its
// opacity, t, dt: where it starts, its length), resolved once per ray by resolveDepthCrossing:
// inside the sample loop the logarithms would cost at every sample (gallivm runs both sides).
bool g_depth_pending = false;
vec4 g_depth_step = vec4(0.0);

void noteDepthCrossing(float before, float a, float t, float dt) {
  g_depth_t = t;
  g_depth_pending = true;
  g_depth_step = vec4(before, a, t, dt);
}

// The crossing inside the noted step, with opacity accruing as in a homogeneous medium
// (1 - (1 - a)^f over the fraction f of the step).
void resolveDepthCrossing() {
  if (!g_depth_pending) return;
  float before = g_depth_step.x, a = g_depth_step.y;
  float f = 0.0;
  if (a < 0.999999 && before < u.depth.x)
    f = clamp(log((1.0 - u.depth.x) / (1.0 - before)) / log(1.0 - a), 0.0, 1.0);
  g_depth_t = g_depth_step.z + f * g_depth_step.w;
}

// Where a segment samples: texel = tex_origin + (p - box_lo) * tex_scale, in atlas texels.
struct Segment {
  vec3 tex_origin;
  float tex_scale;
  vec3 box_lo;
  float level_factor;  // finest voxels per sample of the segment's level
  vec3 box_hi;
  uint coarse_mask;    // GpuNode::transition.x: neighbour regions held by coarser nodes
  float narrow_max;    // GpuNode::transition.y: half the largest coarser neighbour's sample
};

float sampleAt(vec3 tex_origin, float tex_scale, vec3 box_lo, vec3 p) {
  vec3 texel = tex_origin + (p - box_lo) * tex_scale;
  return texture(volumeTex, texel / u.atlas_dims.xyz).r;
}

float sampleNode(uint n, vec3 p) {
  GpuNode c = nodes[n];
  return sampleAt(c.slot_origin.xyz, c.slot_origin.w, c.box_lo.xyz, p);
}

// The index of the cut node that covers p, or kEmptyCell.
uint cellNode(vec3 p) {
  float cell_size = float(u.grid_dims.w);
  if (any(lessThan(p, vec3(0.0))) || any(greaterThanEqual(p, u.volume_dims.xyz))) return kEmptyCell;
  ivec3 grid = u.grid_dims.xyz;
  ivec3 cell = clamp(ivec3(floor(p / cell_size)), ivec3(0), grid - 1);
  return min(cells[(cell.z * grid.y + cell.y) * grid.x + cell.x], kEmptyCell);
}

ivec3 regionDirection(int i) { return ivec3(i % 3, (i / 3) % 3, i / 9) - 1; }

// The next coarser level's field, rebuilt from the segment's own brick: that level's sample at a
// centre c is the 2x2x2 box of this level's samples around it (brick_builder.cpp), which one
// linear fetch at c (a corner of this level's texels) returns; 8 of them interpolated trilinearly
// are that level's reconstruction. A centre beyond the box would need samples past the apron, so
// the node there moves onto the face (also a texel corner: the fetch is this level's field on the
// face) and the weights follow the moved node: the same for the bricks on both sides of a face,
// so the rebuilt field is continuous across bricks of one level, and exact for a linear field.
float sampleCoarser(Segment s, vec3 p) {
  float g = 2.0 * s.level_factor;
  vec3 c0 = (floor(p / g - 0.5) + 0.5) * g;
  vec3 x0 = max(c0, s.box_lo);
  vec3 x1 = min(c0 + g, s.box_hi);
  vec3 f = clamp((p - x0) / max(x1 - x0, vec3(1e-6)), 0.0, 1.0);
  float sum = 0.0;
  for (int i = 0; i < 8; ++i) {
    vec3 corner = vec3(float(i & 1), float((i >> 1) & 1), float((i >> 2) & 1));
    vec3 w = mix(1.0 - f, f, corner);
    sum += w.x * w.y * w.z * sampleAt(s.tex_origin, s.tex_scale, s.box_lo, mix(x0, x1, corner));
  }
  return sum;
}

// The segment's own value v at p, blended near coarser neighbours (kTransition*), for p within
// `reach` of a face of its box. The distance to the nearest region held by a coarser node (the
// page table's per-node mask) is a function of position, so bricks of one level agree on it where
// they meet; at distance 0 every blend gives the coarser node's own value (C0 there).
float blendTowardsCoarser(Segment s, vec3 p, float v, float reach) {
  vec3 dlo = p - s.box_lo;
  vec3 dhi = s.box_hi - p;
  float best2 = 1e30;
  int nearest = 13;
  for (uint m = s.coarse_mask; m != 0u; m &= m - 1u) {
    int i = findLSB(m);
    ivec3 dir = regionDirection(i);
    vec3 dd = mix(vec3(0.0), dlo, equal(dir, ivec3(-1))) + mix(vec3(0.0), dhi, equal(dir, ivec3(1)));
    float d2 = dot(dd, dd);
    if (d2 < best2) {
      best2 = d2;
      nearest = i;
    }
  }
  float best = sqrt(best2);
  if (best >= reach) return v;
  // Within half a coarse sample: the coarser node itself (its apron reaches that far).
  uint nb = kEmptyCell;
  float narrow = 0.0;
  if (best < s.narrow_max) {
    ivec3 dir = regionDirection(nearest);
    vec3 q = mix(mix(p, s.box_lo - 0.5, equal(dir, ivec3(-1))), s.box_hi + 0.5, equal(dir, ivec3(1)));
    nb = cellNode(q);
    if (nb != kEmptyCell) narrow = 0.5 * nodes[nb].box_hi.w;
  }
  if (kTransition == kTransitionNarrow) {
    if (best >= narrow) return v;
    return mix(sampleNode(nb, p), v, best / narrow);
  }
  float coarse = sampleCoarser(s, p);
  if (best < narrow) coarse = mix(sampleNode(nb, p), coarse, best / narrow);
  return mix(v, coarse, smoothstep(0.0, 1.0, 1.0 - best / reach));
}

// How far from its box's faces a segment's samples may blend (kTransition*).
float blendReach(Segment s) {
  if (kTransition == kTransitionZone) return max(u.lod.x * float(u.grid_dims.w) * s.level_factor, s.narrow_max);
  return s.narrow_max;
}

float sampleValue(Segment s, vec3 p) {
  float v = sampleAt(s.tex_origin, s.tex_scale, s.box_lo, p);
  if (kTransition == kTransitionNone || !kBricked) return v;
  float reach = blendReach(s);
  vec3 dlo = p - s.box_lo;
  vec3 dhi = s.box_hi - p;
  float to_face = min(min(min(dlo.x, dlo.y), dlo.z), min(min(dhi.x, dhi.y), dhi.z));
  // Mesa's gallivm (lavapipe) runs both sides of this branch with the lanes masked; marchRange
  // calls this only while some lane of the subgroup may need the blend.
  if (s.coarse_mask == 0u || to_face >= reach) return v;
  return blendTowardsCoarser(s, p, v, reach);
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

// Constant and LOD-adaptive sampling keep one step per segment; opacity-adaptive sampling
// recomputes it at every sample.
const bool kFixedStep = kSampling == kSamplingConstant || kSampling == kSamplingLod;
// Where the occupied-box clip applies (RayCastSettings::occupied_box_clip): a fixed step (the
// kept samples stay where they were), post-classification (a pre-integrated pair of two
// transparent values can span opaque ones) and no LOD transition (a blend reads other bricks).
const bool kClipOccupied = kBricked && kFixedStep && !kPreint && kTransition == kTransitionNone;

// The march's state along one segment.
struct March {
  float t, t_end, ta, dt, s_front;
  int steps, k;
  bool in_segment;
  // Ray parameters (free_lo, free_hi): farther than blendReach from every side of the segment's
  // box that a coarser neighbour region touches, so sampleValue does not blend there.
  float free_lo, free_hi;
};

// Whether the next step of m may need sampleValue's blend (conservatively: the whole step).
bool mayBlend(March m, Segment s) {
  if (kTransition == kTransitionNone || !kBricked) return false;
  float step = kFixedStep ? m.dt : 1.01 * max(stepFor(s.level_factor, 0.0), stepFor(s.level_factor, 1.0));
  return m.in_segment && !(m.t > m.free_lo && m.t + step < m.free_hi);
}

// One sample pass: the sample at the step's middle (post-classification) or its end
// (pre-integration), through sampleValue when `blend`, else the segment's own value; composited
// into acc; m advances by the step.
void samplePass(Segment s, vec3 o, vec3 d, bool blend, inout March m, inout vec4 acc, inout uint count) {
  if (!kFixedStep) {
    float remaining = m.t_end - m.t;
    m.dt = remaining / max(ceil(remaining / stepFor(s.level_factor, acc.a) - 1e-3), 1.0);
  }
  vec3 p = o + d * (kPreint ? m.t + m.dt : m.t + 0.5 * m.dt);
  float value = blend ? sampleValue(s, p) : sampleAt(s.tex_origin, s.tex_scale, s.box_lo, p);
  vec4 c;
  if (kPreint) {
    c = classifyPreint(m.s_front, value, m.dt);
    m.s_front = value;
  } else {
    c = classifyPost(value, m.dt);
  }
  count += 1u;
  float before = acc.a;
  acc += (1.0 - acc.a) * c;
  if (g_depth_t < 0.0 && acc.a >= u.depth.x) noteDepthCrossing(before, c.a, m.t, m.dt);
  if (kFixedStep) {
    ++m.k;
    m.t = m.ta + float(m.k) * m.dt;
    m.in_segment = m.k < m.steps;
  } else {
    m.t += m.dt;
    m.in_segment = m.t < m.t_end - 1e-4;
  }
}

// Composites the volume along [t0, t1] of the ray o + t d into acc. Loops inside a loop: brick
// entry (the page-table lookup, the segment's box and step, skipping empty space: one pass per
// box of empty grid cells, the page table's kEmptyCell | box, or per cell without the skip), then the
// sample loop, which takes one sample per pass and is left, by the whole subgroup at once, as
// soon as any of its lanes leaves its segment, and with an LOD transition a second sample loop
// that blends, run while some lane of the subgroup is near a coarser neighbour. Why: Mesa's
// gallivm (lavapipe) runs both sides of every `if` with the lanes masked, so entry or blend code
// inside the one sample loop costs at every sample; a loop is left by a real branch once no lane
// is active in it, so code outside the sample loop costs only when some lane of the subgroup
// needs it (on a GPU the same holds per warp). Each segment's steps are shortened so that a whole
// number of them ends exactly on its exit. `passes` counts this lane's loop passes that did work,
// `paid` the passes its subgroup ran while this lane was alive (for the longest ray: all of them).
void marchRange(vec3 o, vec3 d, vec3 inv_d, float t0, float t1, inout vec4 acc, inout uint count,
                inout uint passes, inout uint paid, inout uint entry_paid) {
  if (!(t0 < t1)) return;
  float ert = u.tf_range.z;
  vec3 dims = u.volume_dims.xyz;
  float cell_size = float(u.grid_dims.w);
  ivec3 grid = u.grid_dims.xyz;
  // Each entry leaves one node box (or one box of empty grid cells), so a ray makes at most the
  // grid's cells of them; the bound only guards against a malformed page table.
  int skip = u.image.w;
  int entries_left = kBricked ? 4 * (grid.x + grid.y + grid.z) + 16 : 1;
  Segment s;
  March m;
  m.t = t0;
  m.t_end = t0;
  m.ta = t0;
  m.dt = 0.0;
  m.s_front = 0.0;
  m.steps = 0;
  m.k = 0;
  m.in_segment = false;
  m.free_lo = -1e30;
  m.free_hi = 1e30;
  bool alive = acc.a < ert;
  while (alive) {
    uint entry_passes = 0u;
    while (!m.in_segment) {
      entry_passes += 1u;
      m.t = m.t_end;
      if (m.t >= t1 || entries_left == 0) {
        alive = false;
        break;
      }
      --entries_left;
      uvec2 occupied = uvec2(0u);  // the node's occupied box (GpuNode::transition.zw)
      if (!kBricked) {
        s.tex_origin = vec3(0.0);
        s.tex_scale = 1.0;
        s.box_lo = vec3(0.0);
        s.level_factor = 1.0;
        s.box_hi = dims;
        s.coarse_mask = 0u;
        s.narrow_max = 0.0;
        m.t_end = t1;
      } else {
        vec3 p = o + d * (m.t + 1e-3);
        ivec3 cell = clamp(ivec3(floor(p / cell_size)), ivec3(0), grid - 1);
        uint index = cells[(cell.z * grid.y + cell.y) * grid.x + cell.x];
        bool empty = index >= kEmptyCell;
        // An empty cell: the box of empty cells around it (without the skip: the cell itself).
        uint box = empty && skip != 0 ? index - kEmptyCell : 0u;
        ivec3 below = ivec3(uvec3(box, box >> 10u, box >> 20u) & 31u);
        ivec3 above = ivec3(uvec3(box >> 5u, box >> 15u, box >> 25u) & 31u);
        vec3 lo = vec3(max(cell - below, ivec3(0))) * cell_size;
        vec3 hi = min(vec3(cell + above + 1) * cell_size, dims);
        if (!empty) {
          GpuNode node = nodes[index];
          lo = node.box_lo.xyz;
          hi = node.box_hi.xyz;
          s.tex_origin = node.slot_origin.xyz;
          s.tex_scale = node.slot_origin.w;
          s.box_lo = lo;
          s.level_factor = node.box_hi.w;
          s.box_hi = hi;
          s.coarse_mask = node.transition.x;
          s.narrow_max = uintBitsToFloat(node.transition.y);
          occupied = node.transition.zw;
        }
        m.t_end = max(min(boxExit(o, inv_d, lo, hi), t1), m.t + 1e-3);
        if (empty) continue;
      }
      m.ta = m.t;
      m.k = 0;
      if (kFixedStep) {
        float remaining = m.t_end - m.t;
        m.steps = remaining > 1e-4 ? int(max(ceil(remaining / stepFor(s.level_factor, 0.0) - 1e-3), 1.0)) : 0;
        m.dt = remaining / float(max(m.steps, 1));
        // The occupied-box clip: only the steps whose samples (at their middles) may fall in the
        // brick's occupied box, widened by half a sample, and by one step on each side for
        // rounding; the samples skipped are transparent and the ones kept are where they were.
        if (kClipOccupied && u.lod.y != 0.0 && m.steps > 0) {
          vec3 olo = vec3(uvec3(occupied.x, occupied.x >> 8u, occupied.x >> 16u) & 255u) - 1.0;
          vec3 ohi = vec3(uvec3(occupied.y, occupied.y >> 8u, occupied.y >> 16u) & 255u);
          vec3 lo_box = s.box_lo + olo * s.level_factor;
          vec3 hi_box = s.box_lo + ohi * s.level_factor;
          float t_in = boxEntry(o, inv_d, lo_box, hi_box);
          float t_out = boxExit(o, inv_d, lo_box, hi_box);
          float span = float(m.steps) + 2.0;
          int k0 = int(floor(clamp((t_in - m.ta) / m.dt - 0.5, -2.0, span))) - 1;
          int k1 = int(ceil(clamp((t_out - m.ta) / m.dt - 0.5, -2.0, span))) + 1;
          k0 = clamp(k0, 0, m.steps);
          k1 = clamp(k1, 0, m.steps);
          if (any(greaterThanEqual(lo_box, hi_box)) || !(t_in <= t_out) || k0 >= k1) {
            m.steps = 0;
          } else {
            m.k = k0;
            m.steps = k1;
            m.t = m.ta + float(k0) * m.dt;
          }
        }
      }
      m.in_segment = kFixedStep ? m.steps > 0 : m.t < m.t_end - 1e-4;
      if (kTransition != kTransitionNone && kBricked) {
        // The box shrunk by the blend's reach (with a margin for rounding; at the reach the
        // blend's weight is 0) on the sides where a coarser neighbour region lies (a face, edge
        // or corner region on the low x side has direction x = -1, and so on: regionDirection),
        // and widened on the others.
        uint c = s.coarse_mask;
        bvec3 lo_side = notEqual(uvec3(c & 0x1249249u, c & 0x1c0e07u, c & 0x1ffu), uvec3(0u));
        bvec3 hi_side = notEqual(uvec3(c & 0x4924924u, c & 0x70381c0u, c & 0x7fc0000u), uvec3(0u));
        float reach = blendReach(s) + 1e-3;
        vec3 free_lo = s.box_lo + mix(vec3(-1.0), vec3(reach), lo_side);
        vec3 free_hi = s.box_hi - mix(vec3(-1.0), vec3(reach), hi_side);
        bool empty = any(greaterThanEqual(free_lo, free_hi));
        m.free_lo = empty ? 1e30 : boxEntry(o, inv_d, free_lo, free_hi);
        m.free_hi = empty ? -1e30 : boxExit(o, inv_d, free_lo, free_hi);
      }
      // Pre-integration needs the scalar at the segment's front.
      if (kPreint && m.in_segment) {
        m.s_front = sampleValue(s, o + d * m.t);
        count += 1u;
      }
    }
    passes += entry_passes;
    uint entry_max = subgroupMax(entry_passes);
    paid += entry_max;
    entry_paid += entry_max;
    if (!alive) break;
    bool blend_next = mayBlend(m, s);
    // Samples of the segments' own values while no lane of the subgroup may need a blend.
    while (kTransition == kTransitionNone || !subgroupAny(blend_next)) {
      passes += 1u;
      paid += 1u;
      samplePass(s, o, d, false, m, acc, count);
      // A segment ending at t1 ends the ray here rather than in an entry pass of its own.
      alive = acc.a < ert && (m.in_segment || m.t_end < t1);
      blend_next = alive && mayBlend(m, s);
      if (subgroupAny(!m.in_segment || !alive)) break;
    }
    if (kTransition != kTransitionNone) {
      // Blended samples while some lane may need one and every lane is in its segment.
      while (subgroupAny(blend_next) && !subgroupAny(!m.in_segment || !alive)) {
        passes += 1u;
        paid += 1u;
        samplePass(s, o, d, true, m, acc, count);
        alive = acc.a < ert && (m.in_segment || m.t_end < t1);
        blend_next = alive && mayBlend(m, s);
      }
    }
  }
}

void main() {
  // Each run of 8 invocations (a subgroup on lavapipe) takes a 4 x 2 block of pixels rather than a
  // row of 8: rays of a more compact block differ less in length, and lock-step lanes pay for the
  // longest (docs/BENCHMARKS.md, Table 4). 32- and 64-wide warps still get 8 x 4 and 8 x 8.
  uint local = gl_LocalInvocationIndex;
  uint block = local / 8u;
  uvec2 in_group = uvec2(4u * (block % (kLocalSize / 4u)) + local % 4u, 2u * (block / (kLocalSize / 4u)) + (local / 4u) % 2u);
  uvec3 gid = uvec3(gl_WorkGroupID.xy * kLocalSize + in_group, gl_WorkGroupID.z);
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
  float mesh_z = kMeshes ? imageLoad(meshDepth, ivec3(gid.xy, int(eye))).r : 1.0;
  bool has_mesh = mesh_z < 1.0;
  if (has_mesh) {
    vec4 mesh_h = u.eye[eye].voxel_from_clip * vec4(ndc, mesh_z, 1.0);
    t1 = min(t1, length(mesh_h.xyz / mesh_h.w - o));
  }
  vec4 acc = vec4(0.0);
  uint count = 0u;
  uint passes = 0u;
  uint paid = 0u;
  uint entry_paid = 0u;
  // Blended geometry (one layer, its nearest depth; in front of the opaque geometry by the depth
  // test): the volume in front of it, then it, then the volume behind it down to t1. Two calls,
  // not three: gallivm runs every call's loops at least once, for lanes that take it or not.
  // Without context geometry (kMeshes false) one call: the second would cost a masked pass of
  // each loop per subgroup.
  float blend_z = kMeshes ? imageLoad(meshDepth, ivec3(gid.xy, int(eye + kMeshBlendLayer))).r : 1.0;
  float t_blend = t1;
  if (kMeshes && blend_z < 1.0) {
    vec4 blend_h = u.eye[eye].voxel_from_clip * vec4(ndc, blend_z, 1.0);
    t_blend = length(blend_h.xyz / blend_h.w - o);
  }
  marchRange(o, d, inv_d, t0, min(t1, t_blend), acc, count, passes, paid, entry_paid);
  if (kMeshes) {
    if (blend_z < 1.0) {
      acc += (1.0 - acc.a) * imageLoad(meshColour, ivec3(gid.xy, int(eye + kMeshBlendLayer)));
      if (g_depth_t < 0.0 && acc.a >= u.depth.x) g_depth_t = t_blend;
    }
    marchRange(o, d, inv_d, max(t0, t_blend), t1, acc, count, passes, paid, entry_paid);
    if (has_mesh) acc += (1.0 - acc.a) * imageLoad(meshColour, ivec3(gid.xy, int(eye)));
  }
  resolveDepthCrossing();
  // Depth: the opaque geometry's (1: none), or the ray's depth point when it is nearer.
  float depth = mesh_z;
  if (g_depth_t >= 0.0) {
    vec4 hit_h = u.eye[eye].clip_from_voxel * vec4(o + d * g_depth_t, 1.0);
    depth = min(depth, clamp(hit_h.z / hit_h.w, 0.0, 1.0));
  }
  imageStore(depthImage, ivec3(gid.xy, int(eye)), vec4(depth));
  // Everything above is scene-linear, composited over black; the display transform comes last.
  if (kDisplay) acc.rgb = displayTransform(acc.rgb);
  imageStore(outImage, ivec3(gid.xy, int(eye)), acc);
  // One atomic per subgroup. The subgroup's lanes run in lock-step, so its cost is the loop
  // passes it ran (its longest ray's `paid`): simd_passes sums those, lane_passes every ray's
  // passes that did work.
  uint group_samples = subgroupAdd(count);
  uint group_passes = subgroupAdd(passes);
  uint group_longest = subgroupMax(paid);
  uint group_entries = subgroupMax(entry_paid);
  if (subgroupElect()) {
    atomicAdd(counters.samples_taken, group_samples);
    atomicAdd(counters.lane_passes, group_passes);
    atomicAdd(counters.simd_passes, group_longest);
    atomicAdd(counters.simd_entry_passes, group_entries);
  }
}
