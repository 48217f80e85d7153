// The streaming flags of the frame loop (`--stream extended|lru|off`, `--ram-bricks`,
// `--stream-reads`, `--stream-io`) and the BrickCache (volume/brick_cache.h) they select.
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
};

void addStreamFlags(CLI::App& cmd, StreamFlags& flags);
// Null for --stream off; an error for a bad mode or budgets the cache cannot work with.
Expected<std::unique_ptr<BrickCache>> makeStreamCache(const StreamFlags& flags, const BrickStore& store,
                                                      const CutTree& tree, std::uint32_t gpu_bricks,
                                                      std::uint32_t gpu_uploads);

}  // namespace volroam::app
