#include "volume/value_mapping.h"

#include <algorithm>
#include <cmath>

namespace volroam {

Scalar ValueMapping::quantize(double data) const {
  const double internal = std::round(toInternal(data));
  return static_cast<Scalar>(std::clamp(internal, 0.0, kInternalMax));
}

ValueMapping ValueMapping::forRange(double data_min, double data_max, std::string unit) {
  ValueMapping m;
  m.unit = std::move(unit);
  m.offset = data_min;
  // Integer data whose range fits keeps unit steps, so uint8/uint16/int16 map exactly.
  const double span = data_max - data_min;
  if (span <= 0.0) {
    m.scale = 1.0;
  } else if (span <= kInternalMax && std::floor(data_min) == data_min &&
             std::floor(data_max) == data_max) {
    m.scale = 1.0;
  } else {
    m.scale = span / kInternalMax;
  }
  return m;
}

}  // namespace volroam
