// The value-range policy: every volume is stored as 16-bit internal scalars; the affine mapping
// back to the data's own units (Hounsfield, raw intensity, ...) is recorded with the volume, so
// transfer functions are written in data units and never depend on the internal encoding.
#pragma once

#include <cstdint>
#include <string>

namespace volroam {

using Scalar = std::uint16_t;  // internal sample type
inline constexpr double kInternalMax = 65535.0;

struct ValueMapping {
  double offset = 0.0;  // data value of internal 0
  double scale = 1.0;   // data units per internal step
  std::string unit;     // free text, e.g. "HU"; may be empty

  double toData(double internal) const { return offset + scale * internal; }
  double toInternal(double data) const { return (data - offset) / scale; }
  // Clamped and rounded to the internal range.
  Scalar quantize(double data) const;

  // Spreads [data_min, data_max] over the full internal range (for float and wide integer
  // data; uint8/uint16/int16 keep their integers with scale 1 instead, see the readers).
  static ValueMapping forRange(double data_min, double data_max, std::string unit = {});
};

}  // namespace volroam
