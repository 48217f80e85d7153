#include "volume/error_metric.h"

#include <algorithm>
#include <cmath>

#include "volume/colour.h"

namespace volroam {

Scalar HistogramBinning::binFirst(std::uint32_t b) const {
  const std::uint64_t span = std::uint64_t(hi - lo) + 1;
  return static_cast<Scalar>(lo + (std::uint64_t(b) * span + bins - 1) / bins);
}

Scalar HistogramBinning::binLast(std::uint32_t b) const {
  const std::uint64_t span = std::uint64_t(hi - lo) + 1;
  return static_cast<Scalar>(lo + (std::uint64_t(b + 1) * span + bins - 1) / bins - 1);
}

std::vector<double> deltaMatrix(const HistogramBinning& binning, const TransferFunction& tf,
                                const ValueMapping& mapping) {
  const std::uint32_t n = binning.bins;
  std::vector<glm::dvec3> luv(n);
  for (std::uint32_t b = 0; b < n; ++b) {
    // Mean premultiplied colour over the bin's values: a bin narrower than a TF feature still
    // sees the feature in proportion.
    const double first = binning.binFirst(b), last = std::max<double>(binning.binLast(b), first);
    constexpr int kSamples = 16;
    glm::dvec3 sum(0.0);
    for (int k = 0; k < kSamples; ++k) {
      const double s = first + (last - first) * (k + 0.5) / kSamples;
      sum += tf.premultiplied(mapping.toData(s));
    }
    luv[b] = linearRgbToLuv(sum / double(kSamples));
  }
  std::vector<double> delta(std::size_t(n) * n);
  for (std::uint32_t i = 0; i < n; ++i)
    for (std::uint32_t j = 0; j < n; ++j) delta[std::size_t(i) * n + j] = deltaELuv(luv[i], luv[j]);
  return delta;
}

double distortion(std::span<const HistogramEntry> histogram, const std::vector<double>& delta) {
  double d = 0.0;
  for (const HistogramEntry& e : histogram) d += double(e.count) * delta[e.cell];
  return d;
}

void enforceBlockMonotonicity(const OctreeLayout& layout, std::vector<double>& d) {
  // Breadth-first ids: every child id is larger than its parent's, so one reverse sweep suffices.
  for (std::uint32_t id = static_cast<std::uint32_t>(layout.nodeCount()); id-- > 0;) {
    const OctreeNode& n = layout.node(id);
    if (n.isLeaf()) continue;
    double sum = 0.0;
    for (std::uint32_t c = n.first_child; c < n.first_child + n.child_count; ++c) sum += d[c];
    d[id] = std::max(d[id], sum);
  }
}

double importance(glm::dvec3 pi, glm::dvec3 lo, glm::dvec3 hi, double exponent) {
  const glm::dvec3 e = hi - lo;
  const double diag = std::sqrt(e.x * e.x + e.y * e.y + e.z * e.z);
  glm::dvec3 out(0.0);
  for (int a = 0; a < 3; ++a) out[a] = std::max({lo[a] - pi[a], 0.0, pi[a] - hi[a]});
  const double dist = std::sqrt(out.x * out.x + out.y * out.y + out.z * out.z);
  if (diag <= 0.0) return dist <= 0.0 ? 1.0 : 0.0;
  const double i = diag / (diag + dist);
  return exponent == 1.0 ? i : std::pow(i, exponent);
}

}  // namespace volroam
