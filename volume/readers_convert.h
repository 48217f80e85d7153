// Internal to the file readers: the value-range policy applied to typed samples, so raw, NRRD and
// NIfTI map every scalar type to internal 16-bit the same way. Not part of the volume API.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <string>
#include <type_traits>
#include <vector>

#include "volume/expected.h"
#include "volume/value_mapping.h"

namespace volroam::detail {

// How a file's stored number becomes a data value: data = inter + slope * stored (NIfTI
// scl_slope/scl_inter; the identity for formats without scaling).
struct StoredToData {
  double slope = 1.0;
  double inter = 0.0;
  double apply(double stored) const { return inter + slope * stored; }
};

// Types stored without loss: uint8/uint16 as they are, int16 shifted by 32768.
template <class T>
inline constexpr bool kExactType = std::is_same_v<T, std::uint8_t> ||
                                   std::is_same_v<T, std::uint16_t> ||
                                   std::is_same_v<T, std::int16_t>;

template <class T>
constexpr double exactShift() {
  return std::is_same_v<T, std::int16_t> ? 32768.0 : 0.0;
}

// Min and max of the data values and of the stored numbers; the index of the first
// non-finite sample when there is one.
struct DataRange {
  double min = std::numeric_limits<double>::infinity();
  double max = -std::numeric_limits<double>::infinity();
  double stored_min = std::numeric_limits<double>::infinity();
  double stored_max = -std::numeric_limits<double>::infinity();
  std::uint64_t non_finite_at = std::numeric_limits<std::uint64_t>::max();
  bool finite() const { return non_finite_at == std::numeric_limits<std::uint64_t>::max(); }
  bool empty() const { return min > max; }
};

// Extends range by n samples whose first has index first_index (so streaming passes report the
// global index of a NaN).
template <class T>
void extendRange(DataRange& range, const T* v, std::size_t n, StoredToData units,
                 std::uint64_t first_index = 0) {
  for (std::size_t i = 0; i < n; ++i) {
    const auto stored = static_cast<double>(v[i]);
    const double d = units.apply(stored);
    if (!std::isfinite(d)) {
      if (range.finite()) range.non_finite_at = first_index + i;
      continue;
    }
    range.min = std::min(range.min, d);
    range.max = std::max(range.max, d);
    range.stored_min = std::min(range.stored_min, stored);
    range.stored_max = std::max(range.stored_max, stored);
  }
}

// How stored numbers become internal scalars. Exact: internal = stored + shift, no rounding,
// so integer data survives unchanged; otherwise the data value is quantized by the mapping.
struct SampleMapping {
  ValueMapping mapping;  // internal -> data units, what VolumeInfo records
  bool exact = false;
  double shift = 0.0;
};

inline SampleMapping exactMapping(double shift, StoredToData units) {
  SampleMapping m{.mapping = {}, .exact = true, .shift = shift};
  m.mapping.offset = units.apply(-shift);
  m.mapping.scale = units.slope;
  return m;
}

// uint8/uint16 keep their numbers and int16 is shifted by 32768, whatever the data; other
// integers whose stored range fits 16 bits are shifted to start at 0; everything else (wide
// integer ranges, floats) spreads its actual data range over the internal range.
template <class T>
SampleMapping mappingFor(const DataRange& range, StoredToData units) {
  if constexpr (kExactType<T>) {
    return exactMapping(exactShift<T>(), units);
  } else {
    if (range.empty()) return {ValueMapping::forRange(0.0, 0.0)};
    if (std::is_integral_v<T> && range.stored_max - range.stored_min <= kInternalMax)
      return exactMapping(-range.stored_min, units);
    return {ValueMapping::forRange(range.min, range.max)};
  }
}

template <class T>
Scalar toInternal(T stored, const SampleMapping& m, StoredToData units) {
  if (m.exact) return static_cast<Scalar>(static_cast<double>(stored) + m.shift);
  return m.mapping.quantize(units.apply(static_cast<double>(stored)));
}

template <class T>
void convertSamples(const T* v, std::size_t n, const SampleMapping& m, StoredToData units,
                    Scalar* out) {
  for (std::size_t i = 0; i < n; ++i) out[i] = toInternal(v[i], m, units);
}

struct Converted {
  ValueMapping mapping;
  std::vector<Scalar> samples;
};

// Whole-array conversion for the in-memory readers. what names the file and type for errors.
template <class T>
Expected<Converted> convertAll(const T* v, std::size_t n, StoredToData units,
                               const std::string& what) {
  if (units.slope == 0.0 || !std::isfinite(units.slope) || !std::isfinite(units.inter))
    return makeError(what + ": invalid value scaling (slope " + std::to_string(units.slope) +
                     ", intercept " + std::to_string(units.inter) + ")");
  DataRange range;
  extendRange(range, v, n, units);
  if (!range.finite())
    return makeError(what + ": sample " + std::to_string(range.non_finite_at) +
                     " is NaN or infinite; only finite values are supported");
  const SampleMapping m = mappingFor<T>(range, units);
  Converted c{m.mapping, std::vector<Scalar>(n)};
  convertSamples(v, n, m, units, c.samples.data());
  return c;
}

}  // namespace volroam::detail
