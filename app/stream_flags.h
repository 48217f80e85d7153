// The streaming flags of the frame loop (`--stream extended|lru|off`, `--ram-bricks`,
// `--stream-reads`, `--stream-io`, `--stream-startup`) and the BrickCache (volume/brick_cache.h) they select.
#pragma once

#include <cstdint>
#include <memory>
#include <string>

#include <CLI/CLI.hpp>

#include "volume/brick_cache.h"

namespace volroam::app {

struct StreamFlags {
  std::string mode = "off";
  std::uint32_t ram_bricks = 0;  // 0: 4 N
  std::string reads = "auto";  // auto or a number of bricks per frame (volume/brick_cache_budget.h)
  std::string io = "direct";  // how the loader reads the store: buffered or direct (BrickCacheOptions::io)
  // The start-up read before the first frame (BrickCacheOptions::startup_bricks): N (the GPU cut's
  // size) or a number of bricks (0: the root only, no start-up levels).
  std::string startup = "N";
};

// --stream-startup's value: N gives gpu_bricks, a number itself; anything else an error that
// names the value.
Expected<std::uint32_t> parseStartupBricks(const std::string& value, std::uint32_t gpu_bricks);

void addStreamFlags(CLI::App& cmd, StreamFlags& flags);
// Null for --stream off; an error for a bad mode or budgets the cache cannot work with.
Expected<std::unique_ptr<BrickCache>> makeStreamCache(const StreamFlags& flags, const BrickStore& store,
                                                      const CutTree& tree, std::uint32_t gpu_bricks,
                                                      std::uint32_t gpu_uploads);

}  // namespace volroam::app
