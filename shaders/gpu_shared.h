// The one place where the ray caster's GPU constants and buffer layouts are written: included by
// the C++ renderer (which static_asserts the sizes) and by the GLSL compute shader. Every member
// is 16 bytes (vec4 / ivec4 / uvec4 / mat4) or, in GpuCounters, four uints, so std140, std430 and C++
// agree without padding rules.
#ifndef VOLROAM_GPU_SHARED_H
#define VOLROAM_GPU_SHARED_H

#ifdef __cplusplus
#include <cstdint>
#include <glm/mat4x4.hpp>
#include <glm/vec4.hpp>
namespace volroam::gpu {
using vec4 = glm::vec4;
using ivec4 = glm::ivec4;
using uvec4 = glm::uvec4;
using mat4 = glm::mat4;
using uint = std::uint32_t;
#define VR_CONST inline constexpr
#else
#define VR_CONST const
#endif

// Work-group edge of the ray caster (x and y; z is the eye layer).
VR_CONST uint kLocalSize = 8u;
// Grid cells that no cut node covers (transparent regions) hold kEmptyCell | box (every value
// from kEmptyCell up is an empty cell; node indices are below it): a box of empty cells around
// the cell, which a ray crosses in one entry pass (FrameUniforms::image.w, the empty-space skip;
// ray_caster.h, writeEmptySpaceBoxes). Bits 10a .. 10a + 4 hold how many cells the box reaches
// below the cell along axis a (x, y, z), bits 10a + 5 .. 10a + 9 above it (each <= kEmptyBoxMax).
VR_CONST uint kEmptyCell = 0x80000000u;
VR_CONST uint kEmptyBoxMax = 31u;
// GpuNode::transition.zw of a brick with no occupied cell.
#ifdef __cplusplus
VR_CONST std::uint64_t kOccupiedNone = 0xffffffull;
#endif
// Adaptive sampling by LOD: the step doubles per level, capped at this many base steps.
VR_CONST float kMaxLodStepFactor = 8.0f;

// Descriptor bindings of the ray casting pass.
VR_CONST uint kBindingFrame = 0u;    // uniform FrameUniforms
VR_CONST uint kBindingVolume = 1u;   // sampler3D: brick atlas (R16_UNORM) or the plain volume
VR_CONST uint kBindingTf = 2u;       // sampler1D: premultiplied RGBA TF over [tf_lo, tf_hi]
VR_CONST uint kBindingPreint = 3u;   // sampler3D: pre-integration table (s_f, s_b, h slice)
VR_CONST uint kBindingGrid = 4u;     // buffer: finest-brick cell -> cut node index, or kEmptyCell | r
VR_CONST uint kBindingNodes = 5u;    // buffer: GpuNode per cut node
VR_CONST uint kBindingOutput = 6u;   // image2DArray rgba32f, layer = eye
VR_CONST uint kBindingCounters = 7u; // buffer: uint samples taken (per frame)
// Context geometry drawn before the ray cast (mesh_pass.h): premultiplied colour and the window
// depth per pixel; depth 1 (the clear value) means no geometry. Layer = eye for the opaque (and
// alpha-masked) geometry, eye + kMeshBlendLayer for the blended geometry in front of it.
VR_CONST uint kBindingMeshColour = 8u;  // image2DArray rgba32f
VR_CONST uint kBindingMeshDepth = 9u;   // image2DArray r32f
// The OCIO display transform as a 3D LUT (colour_management.h), applied at the final write when
// FrameUniforms::display.w (the LUT size) is not 0.
VR_CONST uint kBindingDisplayLut = 10u;  // sampler3D rgba32f
// The frame's window depth per eye (layer = eye), what an XR depth layer carries: the depth of the
// first point where the ray's accumulated opacity (volume and blended geometry) reaches
// FrameUniforms::depth.x, or the opaque geometry's depth, the nearer of the two; 1 where neither.
VR_CONST uint kBindingDepth = 11u;  // image2DArray r32f

// Specialization constant ids (variants, not copies of the shader).
VR_CONST uint kSpecBricked = 0u;   // 1: traverse the cut's bricks; 0: one plain 3D texture
VR_CONST uint kSpecSampling = 1u;  // a SamplingMode value
VR_CONST uint kSpecPreint = 2u;    // 1: pre-integrated classification; 0: post-classification
// How a finer brick meets a coarser neighbour (face, edge or corner): a kTransition* value.
VR_CONST uint kSpecTransition = 3u;
// Per-ray work that lavapipe's gallivm would run in every subgroup even when a uniform says it is
// off (it runs both sides of every `if`), so it is compiled out instead: 1 when the renderer has a
// display LUT (FrameUniforms::display), 1 when context geometry is set (kBindingMeshColour/Depth:
// without it the mesh images are not read and the ray is marched in one call, not two).
VR_CONST uint kSpecDisplay = 4u;
VR_CONST uint kSpecMeshes = 5u;

// Each brick sampled at its own level up to its box: the field jumps at LOD borders.
VR_CONST uint kTransitionNone = 0u;
// Within half a coarse sample of the nearest coarser neighbour (as far as that brick's apron
// reconstructs), blend towards its value: continuous, but the whole jump happens in that sliver.
VR_CONST uint kTransitionNarrow = 1u;
// The transition zone: within FrameUniforms.lod.x bricks of the nearest coarser neighbour, blend
// (smoothstep weight, 0 at the zone's inner edge, 1 at the border) towards the next coarser
// level's field, rebuilt from the finer brick's own samples (8 linear fetches at that level's
// sample centres, moved onto the brick's faces where they lie beyond it, so the rebuilt field is
// continuous across the finer level's bricks and exact for a linear field: tests/
// test_render_lod.cpp), which goes into the coarser neighbour's own value over the narrow sliver. For
// a neighbour one level coarser the field is then C0 at the border and the step in it is spread
// over the zone on the finer side.
VR_CONST uint kTransitionZone = 2u;
// The neighbour regions of a node box: index i in 0..26 is the direction
// (i % 3, (i / 3) % 3, i / 9) - 1 (13 is the box itself); GpuNode::transition.x has bit i set
// when a coarser cut node holds region i (a region as large as the box, beside it).
VR_CONST uint kNeighbourRegions = 27u;

VR_CONST uint kSamplingConstant = 0u;
VR_CONST uint kSamplingLod = 1u;      // h doubles per level coarser than the finest, capped
VR_CONST uint kSamplingOpacity = 2u;  // h = h_min + (h_max - h_min) * alpha^p
VR_CONST uint kSamplingLodOpacity = 3u;

struct GpuEye {
  mat4 voxel_from_clip;  // inverse of clip_from_eye * eye_from_world * world_from_voxel
  mat4 clip_from_voxel;  // projects the ray's depth point (kBindingDepth)
  vec4 origin_voxel;     // eye position in finest-voxel coordinates (w = 1)
};

struct FrameUniforms {
  GpuEye eye[2];
  vec4 volume_dims;   // finest voxels (xyz), w: opacity reference length in voxels
  vec4 step;          // x: base step h (voxels), y: h_min, z: h_max, w: opacity exponent p
  vec4 tf_range;      // x, y: TF domain lo, hi as normalised internal values; z: ERT threshold; w: TF texels
  vec4 atlas_dims;    // atlas texels (xyz), w: brick size B
  vec4 preint;        // x: h0 of slice 0, y: slices, z: table n, w: unused
  ivec4 grid_dims;    // finest-brick grid (xyz), w: interior C = B - 2
  ivec4 image;        // x, y: pixels per eye, z: finest level, w: 1 to cross empty cubes of cells in one entry pass (kEmptyCell), 0 one cell per pass
  vec4 lod;           // x: transition zone width in bricks (kTransitionZone), y: 1 to clip segments to the occupied box, zw: unused
  vec4 display;       // display LUT shaper: x knee, y max_linear, z 1 / log2(1 + max_linear / knee); w: LUT size (0: off)
  vec4 depth;         // x: accumulated opacity at which the ray's depth is taken (above 1: never); yzw unused
};

// One node of the cut as the shader sees it.
struct GpuNode {
  // Atlas texel position of box_lo: the slot's first texel + 1 (the apron); w: level samples per
  // finest voxel (1 / 2^(finest - level)). A point p maps to texel slot_origin + (p - box_lo) * w.
  vec4 slot_origin;
  vec4 box_lo;  // covered finest voxels [box_lo, box_hi), w: level
  vec4 box_hi;  // w: 2^(finest - level), the finest voxels per level sample
  // x: bit i set when a coarser node holds neighbour region i (kNeighbourRegions); y: the bits of
  // a float, half the sample (in finest voxels) of the coarsest such node, 0 without; z, w: the
  // brick's occupied box (occupiedBox in ray_caster.h): cells [lo, hi) between its sample centres,
  // 8 bits per axis (x lowest), lo in z and hi in w; cell i spans level samples [i - 0.5, i + 0.5]
  // from box_lo. kOccupiedNone (lo 255, hi 0): no cell.
  uvec4 transition;
};

// What the ray caster counts per frame (one atomic per subgroup): the volume samples taken, the
// march loop's passes summed over rays, and summed over subgroups of each subgroup's longest ray
// (the passes its lanes ran in lock-step). lane_passes / (simd_passes * subgroup size) is the
// fraction of the SIMD lanes that did work. simd_entry_passes: the part of simd_passes that were
// brick entry passes (page table lookups, empty cells skipped), of the longest such count of the
// subgroup's rays (the cost model: an entry pass and a sample pass cost differently).
struct GpuCounters {
  uint samples_taken;
  uint lane_passes;
  uint simd_passes;
  uint simd_entry_passes;
};

// The mesh pass (mesh_pass.cpp, mesh.frag): its per-draw descriptor set, the alpha-mode
// specialization constant and the material block.
VR_CONST uint kMeshBlendLayer = 2u;           // mesh colour/depth layers: opaque 0, 1; blended 2, 3
VR_CONST uint kBindingMeshBaseColour = 0u;    // sampler2D: base colour texture (sRGB format)
VR_CONST uint kBindingMeshMaterial = 1u;      // uniform MeshMaterial
VR_CONST uint kSpecMeshAlphaMode = 0u;
VR_CONST uint kMeshAlphaOpaque = 0u;
VR_CONST uint kMeshAlphaMask = 1u;   // discard alpha < cutoff (no colour, no depth)
VR_CONST uint kMeshAlphaBlend = 2u;  // premultiplied, into the blended layers

struct MeshMaterial {
  vec4 base_colour_factor;  // linear RGBA, multiplies the texture
  vec4 alpha_cutoff;        // x: MASK cutoff; yzw unused
};

// The present pass (present.comp, renderer/present_pass.h): the frame's colour into 8-bit texels
// as a swapchain image stores them, then copied (bit for bit) into that image.
VR_CONST uint kPresentBindingColour = 0u;  // image2DArray rgba32f: the ray caster's output
VR_CONST uint kPresentBindingOut = 1u;     // image2DArray rgba8 (R8G8B8A8_UNORM storage)
VR_CONST uint kSpecPresentTransfer = 0u;   // a kPresent* value
VR_CONST uint kSpecPresentBgra = 1u;       // 1: stored as blue, green, red (B8G8R8A8 targets)
VR_CONST uint kPresentRaw = 0u;         // the values are already encoded as the target stores them
VR_CONST uint kPresentEncodeSrgb = 1u;  // linear values into an sRGB target
VR_CONST uint kPresentDecodeSrgb = 2u;  // sRGB-encoded (display-referred) values into a UNORM target

#ifdef __cplusplus
static_assert(sizeof(GpuEye) == 144);
static_assert(sizeof(MeshMaterial) == 32);
static_assert(sizeof(FrameUniforms) == 2 * 144 + 10 * 16);
static_assert(sizeof(GpuNode) == 64);
static_assert(sizeof(GpuCounters) == 16);
}  // namespace volroam::gpu
#endif

#endif  // VOLROAM_GPU_SHARED_H
