#include "volume/brick_cache_budget.h"

#include <algorithm>
#include <charconv>
#include <cmath>

namespace volroam {
namespace {

void blend(std::optional<double>& avg, double value, double weight) {
  avg = avg ? (1.0 - weight) * *avg + weight * value : value;
}

}  // namespace

Expected<std::uint32_t> parseReadBudget(std::string_view text) {
  if (text == "auto") return 0u;
  std::uint32_t n = 0;
  const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), n);
  if (ec == std::errc() && end == text.data() + text.size() && n >= 8) return n;
  return makeError("read budget \"" + std::string(text) +
                   "\": expected auto or a number of bricks per frame of at least 8 (one sibling group)");
}

std::string readBudgetName(std::uint32_t fixed) { return fixed == 0 ? "auto" : std::to_string(fixed); }

void ReadBudget::observeReads(double seconds, std::uint64_t bricks) {
  if (bricks == 0 || !(seconds >= 0.0) || !std::isfinite(seconds)) return;
  seconds_ = (1.0 - s_.smoothing) * seconds_ + seconds;
  bricks_ = (1.0 - s_.smoothing) * bricks_ + double(bricks);
}

void ReadBudget::observeFramePeriod(double seconds) {
  if (seconds > 0.0 && std::isfinite(seconds)) blend(period_s_, seconds, s_.smoothing);
}

std::uint32_t ReadBudget::demandFloor() const {
  if (s_.fixed > 0 || s_.gpu_uploads == 0 || demand_ == 0) return 0;
  const std::uint64_t m = s_.gpu_uploads;
  return static_cast<std::uint32_t>(std::clamp<std::uint64_t>(demand_, m, 8 * m));
}

std::uint32_t ReadBudget::budget() const {
  if (s_.fixed > 0) return s_.fixed;
  const std::uint32_t lo = s_.min_reads, hi = std::max(s_.min_reads, s_.max_reads);
  const std::uint32_t floor = std::min(hi, std::max(lo, demandFloor()));
  if (bricks_ > 0.0 && seconds_ <= 0.0) return hi;
  if (bricks_ <= 0.0 || !period_s_) return std::min(hi, std::max(floor, s_.gpu_uploads));
  const double fit = std::floor(s_.frame_fraction * *period_s_ * bricks_ / seconds_);
  return static_cast<std::uint32_t>(std::clamp(fit, double(floor), double(hi)));
}

}  // namespace volroam
