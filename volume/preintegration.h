// Pre-integrated classification tables for segments of varying length (ALGORITHMS.md section 8):
// 2D tables for one step, 3D tables stacked over h (exponential or uniform), four ways to build
// them (reference, naive, reuse, fast), lookups, and a validated binary file format.
//
// What one entry means. A ray segment of length h (in finest-voxel units) whose scalar runs
// linearly from s_f (front) to s_b (back), s(t) = s_f + (s_b - s_f) t / h, t in [0, h], with the
// TF's linear colour c(s) and extinction tau(s) (TransferFunction::extinction, per finest voxel):
//   alpha = 1 - exp(-integral_0^h tau(s(t)) dt)
//   C     = integral_0^h c(s(t)) tau(s(t)) exp(-integral_0^t tau(s(u)) du) dt   (premultiplied)
// stored as RGBA float (C.r, C.g, C.b, alpha), to be composited front to back as
// acc += (1 - acc.a) * entry. For s_f = s_b the segment is homogeneous and the entry is exactly
// alpha = 1 - exp(-tau h), C = c alpha.
//
// Grid. Entry (i_f, i_b) of a slice is the segment from s_i_f to s_i_b with
// s_i = s_min + i (s_max - s_min) / (n - 1), i = 0..n-1 (node-centred: the end points of the range
// are entries). A GPU texture of width n samples entry i at texture coordinate (i + 0.5) / n.
// data() holds slices one after the other, each n rows of i_b, each row n entries of i_f, each
// entry 4 floats: index ((slice * n + i_b) * n + i_f) * 4 + channel.
//
// Slices. 2d: one slice, h = h0. exponential: k slices, h_j = 2^j h0, j = 0..k-1. uniform: 2k
// slices evenly spaced up to h_max, h_m = m h_max / (2k), m = 1..2k.
#pragma once

#include <filesystem>
#include <string>
#include <string_view>
#include <vector>

#include <glm/vec4.hpp>

#include "volume/expected.h"
#include "volume/transfer_function.h"

namespace volroam {

// Table storage: large blocks are 2 MB aligned and advised as transparent huge pages, because
// first-touch page faults of a fresh 3D table otherwise cost as much as building it (measured on
// the 2-core VM: ~30% of a k = 9, n = 256 build). Small blocks use the ordinary heap.
template <class T>
struct HugePageAllocator {
  using value_type = T;
  HugePageAllocator() = default;
  template <class U>
  HugePageAllocator(const HugePageAllocator<U>&) {}  // NOLINT: rebinding
  T* allocate(std::size_t count);
  void deallocate(T* p, std::size_t count);
  bool operator==(const HugePageAllocator&) const { return true; }
};
using TableData = std::vector<float, HugePageAllocator<float>>;

enum class PreintLayout { TwoD, Exponential, Uniform };

// reference: every entry by adaptive Simpson to 7 exact decimals (ground truth, slow).
// naive: Lum, Wilson & Ma's per-diagonal sliding window (removes the front piece by dividing by
//   its transparency), each slice separately, per-bin pieces by adaptive Simpson.
// reuse: naive, but a per-bin piece depends only on the bin and the rate h / (i_b - i_f), so pieces
//   are computed once per distinct rate and shared between slices (the seed paper's optimisation).
// fast: ours. Per-bin pieces by Gauss-Legendre on precomputed per-bin optical depths (adaptive
//   only where a piece is optically thick), diagonals by division-free sliding-window aggregation
//   (block prefix/suffix composites), and slices whose rate is shared with a shorter slice built
//   by compositing that slice's entries (2h from h through the midpoint); threads optional.
enum class PreintMethod { Reference, Naive, Reuse, Fast };

Expected<PreintLayout> parsePreintLayout(std::string_view name);
Expected<PreintMethod> parsePreintMethod(std::string_view name);
const char* preintLayoutName(PreintLayout layout);
const char* preintMethodName(PreintMethod method);

struct PreintSpec {
  int n = 256;          // entries per scalar axis, 2..65536
  double s_min = 0.0;   // data units
  double s_max = 1.0;
  PreintLayout layout = PreintLayout::TwoD;
  int k = 9;            // exponential: k slices; uniform: 2k slices
  double h0 = 1.0;      // 2d: the step; exponential: the first step (finest-voxel units)
  double h_max = 0.0;   // uniform: the longest step; 0 means 2^(k-1) h0
};

// The slice steps of a spec, each an integer multiple of h_unit (the fast method relies on it).
struct PreintSlices {
  double h_unit = 1.0;
  std::vector<int> multiplier;
  std::vector<double> h;  // h[j] = h_unit * multiplier[j], increasing
};
Expected<PreintSlices> preintSlices(const PreintSpec& spec);

class PreintTable {
 public:
  PreintTable() = default;
  PreintTable(int n, double s_min, double s_max, PreintLayout layout, std::vector<double> h);

  int n() const { return n_; }
  double sMin() const { return s_min_; }
  double sMax() const { return s_max_; }
  PreintLayout layout() const { return layout_; }
  const std::vector<double>& h() const { return h_; }
  int slices() const { return static_cast<int>(h_.size()); }
  double node(int i) const { return s_min_ + (s_max_ - s_min_) * i / (n_ - 1); }

  glm::vec4 entry(int slice, int i_f, int i_b) const;
  float* entryPtr(int slice, int i_f, int i_b);
  // Bilinear in (s_f, s_b) (clamped to the range), linear in h between the two slices around it;
  // below the first slice it blends towards the exact value 0 at h = 0, above the last it clamps.
  glm::vec4 lookup(double s_f, double s_b, double h) const;

  const TableData& data() const { return data_; }
  TableData& data() { return data_; }

 private:
  glm::vec4 bilinear(int slice, double x_f, double x_b) const;

  int n_ = 0;
  double s_min_ = 0.0, s_max_ = 1.0;
  PreintLayout layout_ = PreintLayout::TwoD;
  std::vector<double> h_;
  TableData data_;
};

struct PreintOptions {
  PreintMethod method = PreintMethod::Fast;
  // fast and reference only; naive and reuse are single-threaded as in the paper. One by default:
  // on the shared 2-core machine a second thread did not pay off (docs/BENCHMARKS.md).
  int threads = 1;
};

Expected<PreintTable> buildPreintegration(const TransferFunction& tf, const PreintSpec& spec,
                                          const PreintOptions& options = {});

// One segment by the reference integrator (adaptive Simpson, absolute tolerance per channel).
glm::dvec4 preintegrateSegment(const TransferFunction& tf, double s_f, double s_b, double h,
                               double tolerance = 5e-9);

struct PreintError {
  double max_abs = 0.0;
  double mean_abs = 0.0;
  std::size_t non_finite = 0;  // entries that are NaN or infinite (counted, not in max/mean)
};

// Accumulates per-channel absolute errors into a PreintError (whole tables or sampled entries).
class PreintErrorAccumulator {
 public:
  void add(double value, double expected);
  PreintError result() const;

 private:
  PreintError e_;
  double sum_ = 0.0;
  std::size_t count_ = 0;
};
// Per-channel absolute error of `table` against `reference`; both must have the same shape.
PreintError comparePreintTables(const PreintTable& table, const PreintTable& reference);

// File layout (little-endian), version 1:
//   0  char[8]  magic "VRPREINT"
//   8  u32      version = 1
//  12  u32      n
//  16  u32      layout (0 = 2d, 1 = exponential, 2 = uniform)
//  20  u32      slices
//  24  f64      s_min
//  32  f64      s_max
//  40  f64[slices]  h of each slice
//   .  f32[slices * n * n * 4]  data() as described above
//   .  u32      CRC-32 (zlib) of every byte before it
// Written to "<path>.tmp" and renamed, so a reader never sees half a file.
Status writePreintTable(const PreintTable& table, const std::filesystem::path& path);
Expected<PreintTable> readPreintTable(const std::filesystem::path& path);

}  // namespace volroam
