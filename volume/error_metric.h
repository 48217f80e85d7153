// The TF-aware error of ALGORITHMS.md section 2: per-node joint histograms of (original value
// bin, reconstructed value bin), the bins x bins CIELUV dE matrix of a TF, the distortion D(b)
// with block monotonicity, and the PI importance I(b).
#pragma once

#include <cstdint>
#include <span>
#include <vector>

#include <glm/vec3.hpp>

#include "volume/octree.h"
#include "volume/transfer_function.h"
#include "volume/value_mapping.h"

namespace volroam {

// Bins over the internal value range [lo, hi] of a volume.
struct HistogramBinning {
  Scalar lo = 0, hi = 65535;
  std::uint32_t bins = 64;

  std::uint32_t bin(Scalar s) const {
    const std::uint32_t v = s <= lo ? 0u : (s >= hi ? hi - lo : std::uint32_t(s - lo));
    return static_cast<std::uint32_t>(std::uint64_t(v) * bins / (std::uint64_t(hi - lo) + 1));
  }
  // Internal values [first, last] that fall into bin b.
  Scalar binFirst(std::uint32_t b) const;
  Scalar binLast(std::uint32_t b) const;
};

// One non-zero cell of a node's sparse joint histogram.
struct HistogramEntry {
  std::uint32_t cell = 0;   // original_bin * bins + reconstructed_bin
  std::uint32_t reserved = 0;
  std::uint64_t count = 0;
};
static_assert(sizeof(HistogramEntry) == 16);

// Delta[i * bins + j] = dE between the mean premultiplied TF colours of bins i and j.
std::vector<double> deltaMatrix(const HistogramBinning& binning, const TransferFunction& tf,
                                const ValueMapping& mapping);

// D(b) = sum_ij H_b[i][j] * Delta[i][j] for one node.
double distortion(std::span<const HistogramEntry> histogram, const std::vector<double>& delta);

void enforceBlockMonotonicity(const OctreeLayout& layout, std::vector<double>& d);

// D for every node, then block monotonicity bottom up: D(p) = max(D(p), sum of D(children)).
// `histogram(id)` gives node id's sparse histogram (empty at the finest level: D = 0 there).
template <class HistogramOf>
std::vector<double> nodeDistortions(const OctreeLayout& layout, const std::vector<double>& delta,
                                    HistogramOf&& histogram) {
  std::vector<double> d(layout.nodeCount(), 0.0);
  for (std::uint32_t id = 0; id < layout.nodeCount(); ++id) d[id] = distortion(histogram(id), delta);
  enforceBlockMonotonicity(layout, d);
  return d;
}
// I(b) = diag(b) / (diag(b) + dist(PI, box(b))), dist = 0 inside; all in the same units.
double importance(glm::dvec3 pi, glm::dvec3 box_lo, glm::dvec3 box_hi, double exponent = 1.0);

}  // namespace volroam
