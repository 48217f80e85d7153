#include "renderer/governor.h"

#include <algorithm>
#include <cmath>

namespace volroam {
namespace {

void blend(std::optional<double>& avg, double value, double weight) {
  avg = avg ? (1.0 - weight) * *avg + weight * value : value;
}

}  // namespace

UploadGovernor::UploadGovernor(GovernorSettings settings)
    : s_(settings), allowance_(settings.fixed ? std::min(*settings.fixed, settings.max_uploads)
                                              : settings.max_uploads) {}

void UploadGovernor::observe(double frame_ms, double upload_ms, std::uint32_t uploads) {
  if (s_.fixed || s_.budget_ms <= 0.0) return;
  blend(base_ms_, std::max(0.0, frame_ms - upload_ms), s_.smoothing);
  if (uploads > 0) blend(per_upload_ms_, upload_ms / uploads, s_.smoothing);
  if (!per_upload_ms_) return;  // nothing uploaded yet: keep allowing M
  const double room = (1.0 - s_.headroom) * s_.budget_ms - *base_ms_;
  const double fit = *per_upload_ms_ > 0.0 ? std::floor(room / *per_upload_ms_) : double(s_.max_uploads);
  const double floor = double(std::min(std::max(1u, s_.min_uploads), std::max(1u, s_.max_uploads)));
  allowance_ = static_cast<std::uint32_t>(std::clamp(fit, floor, double(std::max(1u, s_.max_uploads))));
}

}  // namespace volroam
