#include "app/stream_flags.h"

#include <charconv>

namespace volroam::app {

Expected<std::uint32_t> parseStartupBricks(const std::string& value, std::uint32_t gpu_bricks) {
  if (value == "N") return gpu_bricks;
  std::uint32_t n = 0;
  const auto [end, ec] = std::from_chars(value.data(), value.data() + value.size(), n);
  if (value.empty() || ec != std::errc() || end != value.data() + value.size())
    return makeError("\"" + value + "\": expected N (the GPU cut's bricks) or a number of bricks (0: the root only)");
  return n;
}

void addStreamFlags(CLI::App& cmd, StreamFlags& flags) {
  cmd.add_option("--stream", flags.mode,
                 "Stream bricks through a RAM cache filled by a loader thread: extended (the extended cut), lru "
                 "(demand paging), off (read bricks from the store when uploading). Before the first frame the cache "
                 "reads the top levels of the octree, as many whole levels as fit in N bricks")
      ->check(CLI::IsMember({"extended", "lru", "off"}))
      ->capture_default_str();
  cmd.add_option("--ram-bricks", flags.ram_bricks, "N+: bricks the RAM cache holds (0: 4 N)")->capture_default_str();
  cmd.add_option("--stream-reads", flags.reads,
                 "Bricks the loader reads per frame: auto (as many as its measured read time per brick fits into half "
                 "the measured frame period, 8 to 256 and at most (N+ - 16) / 2, and while the GPU cut is refused splits at "
                 "least the bricks they need, M to 8 M) or a fixed number (at least 8)")
      ->check(CLI::Validator(
          [](std::string& v) {
            auto n = parseReadBudget(v);
            return n ? std::string() : n.error().message;
          },
          "auto|N", "read budget"))
      ->capture_default_str();
  cmd.add_option("--stream-io", flags.io,
                 "How the loader reads the store: direct (O_DIRECT: the page cache keeps no second copy of the RAM "
                 "cache's bricks; falls back to buffered, with a warning, where the filesystem refuses it) or buffered "
                 "(through the page cache)")
      ->check(CLI::IsMember({"buffered", "direct"}))
      ->capture_default_str();
  cmd.add_option("--stream-startup", flags.startup,
                 "The start-up read before the first frame: as many whole levels below the root as fit in N (the GPU "
                 "cut's bricks, the default) or in this many bricks, at most N+ / 2 (0: the root only; the loader "
                 "thread then reads everything else as the frames go)")
      ->check(CLI::Validator(
          [](std::string& v) {
            auto n = parseStartupBricks(v, 0);
            return n ? std::string() : n.error().message;
          },
          "N|B", "start-up bricks"))
      ->capture_default_str();
}

Expected<std::unique_ptr<BrickCache>> makeStreamCache(const StreamFlags& flags, const BrickStore& store,
                                                      const CutTree& tree, std::uint32_t gpu_bricks,
                                                      std::uint32_t gpu_uploads) {
  if (flags.mode == "off") return std::unique_ptr<BrickCache>();
  auto policy = parseCachePolicy(flags.mode);
  if (!policy) return makeError("--stream: " + policy.error().message + " or off");
  BrickCacheOptions o;
  o.policy = *policy;
  o.capacity = flags.ram_bricks > 0 ? flags.ram_bricks : 4 * gpu_bricks;
  auto reads = parseReadBudget(flags.reads);
  if (!reads) return makeError("--stream-reads: " + reads.error().message);
  o.reads_per_frame = *reads;
  o.gpu_uploads = gpu_uploads;
  auto io = parseIoPath(flags.io);
  if (!io) return makeError("--stream-io: " + io.error().message);
  o.io = *io;
  auto startup = parseStartupBricks(flags.startup, gpu_bricks);  // the start-up read's levels
  if (!startup) return makeError("--stream-startup: " + startup.error().message);
  o.startup_bricks = *startup;
  auto cache = BrickCache::create(&store, tree, o);
  if (!cache) return makeError("--stream " + flags.mode + ": " + cache.error().message);
  return cache;
}

}  // namespace volroam::app
