// The memory part of `volroam bench stream` (issue 7: RSS about N+ bricks plus a constant, whatever
// the volume size): a streaming session's structures built, each volume in its own child process,
// with its RSS measured after each stage beside an accounting of every structure's capacity.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "volume/expected.h"

namespace volroam::app {

struct MemoryBenchOptions {
  std::string store;         // a real store; empty: virtual volumes only
  std::string tf;            // the store's transfer function (JSON file)
  std::string path;          // the head path replayed (file)
  std::vector<double> gib;   // virtual volumes (GiB of 16-bit voxels, 32^3 bricks, SYNTHETIC D)
  std::uint32_t bricks = 1024, uploads = 32, ram_bricks = 4096;  // N, M, N+
  std::uint32_t reads = 32;   // the cache's fixed read budget per frame (lockstep replay)
  std::uint32_t frames = 300; // frames of the path replayed (0: all)
};

// One entry per volume (the real store first): nodes, RSS per stage, peak RSS (the larger of
// ru_maxrss from wait4 and the child's VmHWM), the structures with their bytes and bytes per node, and the totals.
Expected<nlohmann::json> measureMemory(const MemoryBenchOptions& o);

}  // namespace volroam::app
