// Procedural volumes, deterministic by (name, size, seed): the project's default data and the
// analytic ground truth of its tests. Generated slab by slab, cheap at 512^3.
//   angio           branching vessel tree of varying radius with contrast, noise, background tissue
//   head            CT-like head phantom: air, skin/soft tissue, skull shell, brain, sinuses (HU)
//   marschner-lobb  the Marschner-Lobb test signal (f_M = 6, alpha = 0.25) for accuracy tests
#pragma once

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "volume/volume_source.h"

namespace volroam {

struct ProceduralSpec {
  std::string name;        // angio | head | marschner-lobb
  std::uint32_t size = 256;  // cube edge in voxels
  std::uint64_t seed = 1;
};

// True when the part of `input` before the first ':' names a generator.
bool isProceduralSpec(const std::string& input);
// "angio", "angio:256", "head:512:7" -> spec; an error for a bad size or seed.
Expected<ProceduralSpec> parseProceduralSpec(const std::string& input);
Expected<std::unique_ptr<VolumeSource>> makeProcedural(const ProceduralSpec& spec);
std::vector<std::string> proceduralNames();

// The Marschner-Lobb signal at (x, y, z) in [-1,1]^3, in [0, 1]: the analytic truth that the
// "marschner-lobb" generator samples at voxel centres (-1 + (i + 0.5) * 2 / size).
double marschnerLobb(double x, double y, double z);

}  // namespace volroam
