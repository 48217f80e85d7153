// The reads part of `volroam bench stream` (issue 7): single-brick against grouped reads of random
// sibling groups of one store, on each I/O path, with the time per read against the bytes per read;
// several stores (brick sizes) side by side, a model of the time per read, and their chart.
#pragma once

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "volume/brick_store.h"
#include "volume/expected.h"

namespace volroam::app {

// Drops the page cache so reads hit the disk (root only); false when not allowed.
bool dropPageCache();
// Bytes of `path` in the page cache now (mincore over a read-only mapping); -1 when unknown.
double pageCacheBytes(const std::filesystem::path& path);

// One way of reading a pass of sibling groups (--read-modes).
struct ReadMode {
  const char* key;   // as --read-modes names it
  const char* name;  // as the table and the JSON name it
  bool grouped = false, readahead = false;
  IoPath io = IoPath::Buffered;
  bool reversed = false;  // a control: each group's bricks in descending id order (not the cache's)
};
// Every mode, in the default order of --read-modes.
const std::vector<ReadMode>& allReadModes();
// The modes named by `keys` (each once, in the default order); an error names an unknown one.
Expected<std::vector<ReadMode>> parseReadModes(const std::vector<std::string>& keys);
// The keys of allReadModes(), comma separated (for --help and errors).
std::string readModeKeys();

struct ReadsOptions {
  std::uint32_t groups = 400;  // sibling groups per pass
  std::uint32_t rounds = 3;    // every mode once per round, the order rotated
  bool drop = true;            // drop the page cache before every pass
  std::uint64_t seed = 7;      // which random groups
  std::vector<ReadMode> modes = allReadModes();
};

// Sibling groups per pass: `groups` when > 0, else as many as `pass_mib` MiB hold (at least 1).
std::uint32_t readGroupsPerPass(std::uint32_t groups, double pass_mib, std::size_t brick_bytes);

// Random sibling groups of 8 of `store` in the cache's order, read pass by pass in every mode (the
// JSON: passes, per-mode summary, per-round ratios of grouped over single).
nlohmann::json measureReads(const BrickStore& store, const ReadsOptions& o);

// Over the stores measured: per I/O path (buffered without readahead; direct), the line through
// the median time per read against the bytes per read, t = a + bytes / bandwidth (least squares
// of the relative error: the times span orders of magnitude),
// and what it predicts for grouping 8 bricks (the ratio 8 t(s) / t(8 s), and the largest brick for
// which that reaches `target`).
nlohmann::json readTimeModel(const std::vector<nlohmann::json>& stores, double target);

// The chart (gnuplot): ms per read and MB/s against bytes per read, per mode over the stores; and
// grouped over single per store (the median of the rounds' ratios, their range) against the brick
// bytes, beside the model's curve and the target.
void writeReadsChart(const std::vector<nlohmann::json>& stores, const nlohmann::json& model, double target,
                     const std::filesystem::path& dat_prefix, const std::string& png);

}  // namespace volroam::app
