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
  const double span = data_max - data_min;
  m.scale = span > 0.0 ? span / kInternalMax : 1.0;
  return m;
}

}  // namespace volroam
