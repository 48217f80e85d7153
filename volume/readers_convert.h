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

// Min and max of the data values; the index of the first non-finite sample when there is one.
struct DataRange {
  double min = std::numeric_limits<double>::infinity();
  double max = -std::numeric_limits<double>::infinity();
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
    const double d = units.apply(static_cast<double>(v[i]));
    if (!std::isfinite(d)) {
      if (range.finite()) range.non_finite_at = first_index + i;
      continue;
    }
    range.min = std::min(range.min, d);
    range.max = std::max(range.max, d);
  }
}

// The mapping internal -> data units. Exact types keep their stored integers (composed with the
// file's scaling); every other type spreads its actual data range over the internal range.
template <class T>
ValueMapping mappingFor(const DataRange& range, StoredToData units) {
  if constexpr (kExactType<T>) {
    ValueMapping m;
    m.offset = units.apply(-exactShift<T>());
    m.scale = units.slope;
    return m;
  } else {
    if (range.empty()) return ValueMapping::forRange(0.0, 0.0);
    return ValueMapping::forRange(range.min, range.max);
  }
}

template <class T>
Scalar toInternal(T stored, const ValueMapping& mapping, StoredToData units) {
  if constexpr (kExactType<T>) {
    return static_cast<Scalar>(static_cast<double>(stored) + exactShift<T>());
  } else {
    return mapping.quantize(units.apply(static_cast<double>(stored)));
  }
}

template <class T>
void convertSamples(const T* v, std::size_t n, const ValueMapping& mapping, StoredToData units,
                    Scalar* out) {
  for (std::size_t i = 0; i < n; ++i) out[i] = toInternal(v[i], mapping, units);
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
  Converted c{mappingFor<T>(range, units), std::vector<Scalar>(n)};
  convertSamples(v, n, c.mapping, units, c.samples.data());
  return c;
}

}  // namespace volroam::detail
