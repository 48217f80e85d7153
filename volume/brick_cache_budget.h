// The brick cache's read budget per loader step (docs/BENCHMARKS.md, Streaming): fixed, or `auto`,
// derived from the disk's measured speed and the frame period as the upload governor derives M's
// allowance from GPU time: as many bricks as the loader's measured read time per brick fits into a
// stated fraction of the measured frame period, never fewer than one sibling group (a split reads
// its children together) nor more than the cap, and never fewer than the GPU cut can consume while
// it waits for the cache (the demand floor below). The same rule for every cache policy.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <string_view>

#include "volume/expected.h"

namespace volroam {

struct ReadBudgetSettings {
  std::uint32_t fixed = 0;       // bricks per loader step; 0: auto
  // Auto: the share of the frame period the loader may spend reading. Reads wait on the disk and
  // leave the CPU to the render thread; the other half absorbs the cache update and the variance
  // of read times, so a step normally ends before the next frame's hand-over.
  double frame_fraction = 0.5;
  std::uint32_t min_reads = 8;   // one sibling group
  std::uint32_t max_reads = 256; // the cap (the cache also bounds it by its capacity)
  // M, the GPU cut's uploads per frame (0: unknown, no demand floor). Auto: while the GPU cut is
  // refused splits (the cache is not ahead of it), the budget is at least the bricks those splits
  // need, between M and 8 M (the children of the GPU cut's next M splits), and before anything is
  // measured it is M: a frame whose splits are refused loses its uploads for good (the cold start
  // is upload-bound). The disk still caps the rate: a step that reads more than the frame period
  // fits runs into the next frames, whose hand-overs the loader then takes as one.
  std::uint32_t gpu_uploads = 0;
  // Weight of the newest step in the running averages. The read time per brick is a ratio of
  // decayed sums (seconds over bricks), so a step that read many bricks counts for more than one
  // that read a few, and the first cold read does not hold the budget down for long.
  double smoothing = 0.25;
};

// "auto" or a number of bricks (at least one sibling group, 8): the fixed count, 0 for auto.
// The error says what was given and what is expected (for --stream-reads, bench stream --reads).
Expected<std::uint32_t> parseReadBudget(std::string_view text);
std::string readBudgetName(std::uint32_t fixed);  // "auto" or the number

class ReadBudget {
 public:
  explicit ReadBudget(ReadBudgetSettings settings) : s_(settings) {}
  // One loader step's reads: their wall time and the bricks they brought in.
  void observeReads(double seconds, std::uint64_t bricks);
  // The render thread's frame period, as measured between two hand-overs to the loader.
  void observeFramePeriod(double seconds);
  // The latest hand-over's demand: bricks not in RAM that the GPU cut's refused splits need (0:
  // nothing was refused, the cache is ahead of the GPU cut).
  void observeDemand(std::uint64_t bricks) { demand_ = bricks; }
  // Bricks the next step may read. Auto before the first frame period or read time is known: one
  // sibling group (M with gpu_uploads); a read time of zero (no disk: a virtual store): the cap;
  // never below the demand floor (gpu_uploads).
  std::uint32_t budget() const;
  // The demand floor alone (0 without gpu_uploads or demand).
  std::uint32_t demandFloor() const;
  bool fixed() const { return s_.fixed > 0; }
  double secondsPerBrick() const { return bricks_ > 0.0 ? seconds_ / bricks_ : 0.0; }
  double framePeriod() const { return period_s_.value_or(0.0); }
  const ReadBudgetSettings& settings() const { return s_; }

 private:
  ReadBudgetSettings s_;
  double seconds_ = 0.0, bricks_ = 0.0;  // decayed sums of the reads' time and bricks
  std::optional<double> period_s_;
  std::uint64_t demand_ = 0;
};

}  // namespace volroam
