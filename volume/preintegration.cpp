// Pre-integration tables: names, slice steps, the table and its lookup, error comparison, and
// the dispatch to the builders in preint_simpson.cpp and preint_fast.cpp.
#include "volume/preintegration.h"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <new>

#include <sys/mman.h>

#include "volume/preint_detail.h"

namespace volroam {

namespace {
constexpr std::size_t kHugePage = std::size_t{2} << 20;
}

template <class T>
T* HugePageAllocator<T>::allocate(std::size_t count) {
  const std::size_t bytes = count * sizeof(T);
  if (bytes < kHugePage) return static_cast<T*>(::operator new(bytes));
  const std::size_t rounded = (bytes + kHugePage - 1) / kHugePage * kHugePage;
  void* p = std::aligned_alloc(kHugePage, rounded);
  if (!p) throw std::bad_alloc();
  ::madvise(p, rounded, MADV_HUGEPAGE);  // advisory: failure only costs speed
  return static_cast<T*>(p);
}

template <class T>
void HugePageAllocator<T>::deallocate(T* p, std::size_t count) {
  if (count * sizeof(T) < kHugePage) ::operator delete(p);
  else std::free(p);
}

template struct HugePageAllocator<float>;

Expected<PreintLayout> parsePreintLayout(std::string_view name) {
  if (name == "2d") return PreintLayout::TwoD;
  if (name == "exponential") return PreintLayout::Exponential;
  if (name == "uniform") return PreintLayout::Uniform;
  return makeError("unknown pre-integration layout '" + std::string(name) +
                   "' (use 2d, exponential or uniform)");
}

Expected<PreintMethod> parsePreintMethod(std::string_view name) {
  if (name == "reference") return PreintMethod::Reference;
  if (name == "naive") return PreintMethod::Naive;
  if (name == "reuse") return PreintMethod::Reuse;
  if (name == "fast") return PreintMethod::Fast;
  return makeError("unknown pre-integration method '" + std::string(name) +
                   "' (use reference, naive, reuse or fast)");
}

const char* preintLayoutName(PreintLayout layout) {
  switch (layout) {
    case PreintLayout::TwoD: return "2d";
    case PreintLayout::Exponential: return "exponential";
    case PreintLayout::Uniform: return "uniform";
  }
  return "?";
}

const char* preintMethodName(PreintMethod method) {
  switch (method) {
    case PreintMethod::Reference: return "reference";
    case PreintMethod::Naive: return "naive";
    case PreintMethod::Reuse: return "reuse";
    case PreintMethod::Fast: return "fast";
  }
  return "?";
}

Expected<PreintSlices> preintSlices(const PreintSpec& spec) {
  if (spec.n < 2 || spec.n > 65536) return makeError("pre-integration: n must be in [2, 65536]");
  if (!std::isfinite(spec.s_min) || !std::isfinite(spec.s_max) || !(spec.s_min < spec.s_max))
    return makeError("pre-integration: the range needs finite MIN < MAX");
  if (!(spec.h0 > 0.0) || !std::isfinite(spec.h0)) return makeError("pre-integration: h0 must be positive");
  PreintSlices s;
  switch (spec.layout) {
    case PreintLayout::TwoD:
      s.h_unit = spec.h0;
      s.multiplier = {1};
      break;
    case PreintLayout::Exponential:
      if (spec.k < 1 || spec.k > 24) return makeError("pre-integration: k must be in [1, 24]");
      s.h_unit = spec.h0;
      for (int j = 0; j < spec.k; ++j) s.multiplier.push_back(1 << j);
      break;
    case PreintLayout::Uniform: {
      if (spec.k < 1 || spec.k > 512) return makeError("pre-integration: k must be in [1, 512]");
      const double h_max = spec.h_max > 0.0 ? spec.h_max : std::ldexp(spec.h0, spec.k - 1);
      if (!std::isfinite(h_max)) return makeError("pre-integration: h_max must be finite");
      s.h_unit = h_max / (2 * spec.k);
      for (int m = 1; m <= 2 * spec.k; ++m) s.multiplier.push_back(m);
      break;
    }
  }
  for (int m : s.multiplier) s.h.push_back(s.h_unit * m);
  return s;
}

PreintTable::PreintTable(int n, double s_min, double s_max, PreintLayout layout, std::vector<double> h)
    : n_(n), s_min_(s_min), s_max_(s_max), layout_(layout), h_(std::move(h)) {
  VR_CHECK(n >= 2 && !h_.empty(), "PreintTable needs n >= 2 and at least one slice");
  data_.assign(h_.size() * static_cast<std::size_t>(n) * static_cast<std::size_t>(n) * 4, 0.0f);
}

glm::vec4 PreintTable::entry(int slice, int i_f, int i_b) const {
  VR_CHECK(slice >= 0 && slice < slices() && i_f >= 0 && i_f < n_ && i_b >= 0 && i_b < n_,
           "PreintTable::entry out of range");
  const float* e = &data_[((static_cast<std::size_t>(slice) * n_ + i_b) * n_ + i_f) * 4];
  return {e[0], e[1], e[2], e[3]};
}

float* PreintTable::entryPtr(int slice, int i_f, int i_b) {
  VR_CHECK(slice >= 0 && slice < slices() && i_f >= 0 && i_f < n_ && i_b >= 0 && i_b < n_,
           "PreintTable::entryPtr out of range");
  return &data_[((static_cast<std::size_t>(slice) * n_ + i_b) * n_ + i_f) * 4];
}

glm::vec4 PreintTable::bilinear(int slice, double x_f, double x_b) const {
  const int f0 = std::min(static_cast<int>(x_f), n_ - 2), b0 = std::min(static_cast<int>(x_b), n_ - 2);
  const float wf = static_cast<float>(x_f - f0), wb = static_cast<float>(x_b - b0);
  const glm::vec4 lo = entry(slice, f0, b0) * (1.0f - wf) + entry(slice, f0 + 1, b0) * wf;
  const glm::vec4 hi = entry(slice, f0, b0 + 1) * (1.0f - wf) + entry(slice, f0 + 1, b0 + 1) * wf;
  return lo * (1.0f - wb) + hi * wb;
}

glm::vec4 PreintTable::lookup(double s_f, double s_b, double h) const {
  VR_CHECK(n_ >= 2, "PreintTable::lookup on an empty table");
  const double scale = (n_ - 1) / (s_max_ - s_min_);
  const double x_f = std::clamp((s_f - s_min_) * scale, 0.0, n_ - 1.0);
  const double x_b = std::clamp((s_b - s_min_) * scale, 0.0, n_ - 1.0);
  if (!(h > 0.0)) return glm::vec4(0.0f);
  if (h <= h_.front()) return bilinear(0, x_f, x_b) * static_cast<float>(h / h_.front());
  if (h >= h_.back()) return bilinear(slices() - 1, x_f, x_b);
  const auto it = std::upper_bound(h_.begin(), h_.end(), h);
  const int hi = static_cast<int>(it - h_.begin());
  const float w = static_cast<float>((h - h_[hi - 1]) / (h_[hi] - h_[hi - 1]));
  return bilinear(hi - 1, x_f, x_b) * (1.0f - w) + bilinear(hi, x_f, x_b) * w;
}

Expected<PreintTable> buildPreintegration(const TransferFunction& tf, const PreintSpec& spec,
                                          const PreintOptions& options) {
  VR_TRY(const PreintSlices slices, preintSlices(spec));
  if (options.threads < 1 || options.threads > 64) return makeError("pre-integration: threads must be in [1, 64]");
  PreintTable table(spec.n, spec.s_min, spec.s_max, spec.layout, slices.h);
  switch (options.method) {
    case PreintMethod::Reference: preint::buildReference(tf, slices, table, options.threads); break;
    case PreintMethod::Naive: preint::buildLum(tf, slices, table, false); break;
    case PreintMethod::Reuse: preint::buildLum(tf, slices, table, true); break;
    case PreintMethod::Fast: preint::buildFast(tf, slices, table, options.threads); break;
  }
  return table;
}

glm::dvec4 preintegrateSegment(const TransferFunction& tf, double s_f, double s_b, double h,
                               double tolerance) {
  if (s_f == s_b) {
    const preint::Piece p = preint::homogeneous(tf, s_f, h);
    return {p.r, p.g, p.b, 1.0 - p.t};
  }
  const preint::Piece p = preint::integrateSegment(preint::PiecewiseTf(tf), s_f, s_b, h, tolerance);
  return {p.r, p.g, p.b, 1.0 - p.t};
}

void PreintErrorAccumulator::add(double value, double expected) {
  const double d = std::abs(value - expected);
  if (!std::isfinite(d)) {
    ++e_.non_finite;
    return;
  }
  e_.max_abs = std::max(e_.max_abs, d);
  sum_ += d;
  ++count_;
}

PreintError PreintErrorAccumulator::result() const {
  PreintError e = e_;
  e.mean_abs = count_ ? sum_ / static_cast<double>(count_) : 0.0;
  return e;
}

PreintError comparePreintTables(const PreintTable& table, const PreintTable& reference) {
  VR_CHECK(table.n() == reference.n() && table.h() == reference.h(),
           "comparePreintTables: tables of different shape");
  PreintErrorAccumulator acc;
  const auto& a = table.data();
  const auto& b = reference.data();
  for (std::size_t i = 0; i < a.size(); ++i) acc.add(static_cast<double>(a[i]), static_cast<double>(b[i]));
  return acc.result();
}

namespace preint {

void blockWindow(const std::vector<Piece>& pieces, int d, std::vector<Piece>& out,
                 std::vector<Piece>& scratch) {
  const int count = static_cast<int>(pieces.size());
  out.resize(static_cast<std::size_t>(count - d + 1));
  scratch.resize(pieces.size());
  // Suffix composites inside each block of d pieces.
  for (int b0 = 0; b0 < count; b0 += d) {
    const int e = std::min(b0 + d, count) - 1;
    scratch[static_cast<std::size_t>(e)] = pieces[static_cast<std::size_t>(e)];
    for (int i = e - 1; i >= b0; --i)
      scratch[static_cast<std::size_t>(i)] = over(pieces[static_cast<std::size_t>(i)], scratch[static_cast<std::size_t>(i + 1)]);
  }
  // A window starting at i inside block [b0, b0+d) is that block's suffix from i followed by the
  // next block's prefix up to i+d-1.
  for (int b0 = 0; b0 + d <= count; b0 += d) {
    out[static_cast<std::size_t>(b0)] = scratch[static_cast<std::size_t>(b0)];
    Piece prefix;
    for (int i = b0 + 1; i < b0 + d && i + d <= count; ++i) {
      prefix = over(prefix, pieces[static_cast<std::size_t>(i + d - 1)]);
      out[static_cast<std::size_t>(i)] = over(scratch[static_cast<std::size_t>(i)], prefix);
    }
  }
}

}  // namespace preint
}  // namespace volroam
