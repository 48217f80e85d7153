// The main-memory brick cache (ALGORITHMS.md section 6, FRAME.md): N+ bricks in RAM, filled by a
// loader thread beside the render thread, under a per-frame read budget (fixed, or auto: from the
// measured read time per brick and frame period, volume/brick_cache_budget.h). Two policies:
//   extended  the cache holds a rooted subtree of the octree whose leaves are the extended cut S+,
//             kept by split-and-collapse (CutUpdater, priority improved: extendedCutOptions()) on S+
//             and C+ under N+ and the read budget, so bricks are fetched and evicted in the order
//             the GPU cut will want them; the children of one split are one contiguous read.
//             Each step first splits the S+ leaves the GPU cut was refused (refused_first),
//             then reads ahead for the GPU cut's next split candidates (lookahead_splits).
//   lru       the baseline, demand paging: the GPU cut's refused splits become requests, read in
//             that order within the budget, and the least recently used bricks are evicted.
// The GPU cut only splits into bricks in RAM (renderHooks()), and no policy evicts a GPU-cut node or
// an ancestor of one, so a collapse never waits for disk.
//
// Threads: the render thread calls beginFrame, the hooks, endFrame and copyBrick; none of them does
// I/O or waits for the loader (endFrame only try-locks the mailbox the loader holds to copy it).
// Evictions are agreed through two per-node atomics: the render thread marks a node `split` (a
// GPU-cut node lies below it) before it checks that node's children, the loader marks children
// `withdrawn` before it checks their parent's mark. With sequentially consistent atomics at least
// one of the two sees the other and backs off (the store-load handshake), so the loader never frees
// a brick the GPU cut uses or is about to use.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <string_view>
#include <thread>
#include <vector>

#include "volume/brick_cache_budget.h"
#include "volume/brick_store.h"
#include "volume/cut_tree.h"
#include "volume/cut_update.h"
#include "volume/file_io.h"

namespace volroam {

// Where the renderer's atlas takes the samples of a brick it uploads.
class BrickSource {
 public:
  virtual ~BrickSource() = default;
  virtual Status copyBrick(std::uint32_t id, Scalar* out) const = 0;
};

enum class CachePolicy { ExtendedCut, Lru };
std::string_view cachePolicyName(CachePolicy p);
Expected<CachePolicy> parseCachePolicy(std::string_view name);  // extended | lru

// S+'s update options: priority improved, not the GPU cut's lagrangian (renderer/cut_session.h).
// Measured side by side under the renderer's GPU cut on the bench's two paths (docs/BENCHMARKS.md,
// Streaming, 2026-12-21): with the auto read budget improved gave the lowest mean E(cut) of
// improved, improved-upload and lagrangian on both paths (lagrangian 0.2% and 4.3% above it) at a
// third of lagrangian's CPU per step; at 16 and 8 reads per frame the three were within 0.1%.
// Lagrangian's S+ left the GPU cut fewer misses (a quarter to a half of improved's miss frames).
inline CutUpdateOptions extendedCutOptions() {
  CutUpdateOptions o;
  o.priority = CutPriority::Improved;
  return o;
}

struct BrickCacheOptions {
  CachePolicy policy = CachePolicy::ExtendedCut;
  std::uint32_t capacity = 4096;       // N+: bricks held in RAM (the root included)
  // The disk budget: bricks the loader reads per step (one step per frame handed over). 0: auto
  // (ReadBudget): as many as the measured read time per brick fits into read_frame_fraction of the
  // measured frame period, at least 8, at most max_reads_per_frame and (N+ - 16) / 2.
  std::uint32_t reads_per_frame = 0;
  double read_frame_fraction = 0.5;
  std::uint32_t max_reads_per_frame = 256;
  // M, the GPU cut's uploads per frame: auto's floor while the GPU cut is refused splits, and its
  // first budget (ReadBudgetSettings::gpu_uploads). 0: unknown (no floor beyond one sibling group).
  std::uint32_t gpu_uploads = 0;
  bool grouped_reads = true;           // one read per sibling group (false: one per brick)
  // The start-up read: create() reads the top of the tree before it returns (before the first
  // frame), as many whole levels below the root as fit in this many bricks, at most N+ / 2;
  // typically N, the GPU cut's size, so that the cold start's first frames split into bricks
  // already in RAM whenever the loader thread gets the CPU (docs/BENCHMARKS.md, Streaming). The
  // same bricks for every policy; extended: S+ starts as the deepest level read. 0: the root only.
  std::uint32_t startup_bricks = 0;
  // The kernel's readahead on the store's file. Off by default: the loader reads exactly the bricks
  // it wants, and readahead would read bricks past them (docs/BENCHMARKS.md measured 12% more disk
  // bytes with grouped reads and 3x with single-brick reads along the default path).
  bool readahead = false;
  // How the loader reads the store (BrickStore::readBricks): direct (O_DIRECT into the loader's
  // aligned staging buffer: the page cache keeps no second copy of the bricks this cache holds, so
  // memory stays bounded by N+) or buffered (through the page cache, the old behaviour). Direct by
  // default: along the default path its grouped reads were as fast as buffered ones and its
  // single-brick reads 1.8x faster (docs/BENCHMARKS.md). Direct on a filesystem that refuses
  // O_DIRECT falls back to buffered, with one warning (options() then says buffered).
  IoPath io = IoPath::Direct;
  CutUpdateOptions cut = extendedCutOptions();  // the extended cut's (S+'s) update options
  // Extended: S+ also zeroes the importance outside the eyes' frusta, as the GPU cut does. Off by
  // default, so S+ keeps the surroundings of the PI for head turns.
  bool view_restricted = false;
  // Extended: S+ is scored with the PI extrapolated this many frames ahead along its motion over
  // the last frame (the render thread's PI minus the previous frame's), so the loader reads ahead
  // of a moving head instead of a step behind it. 0: the frame's own PI. 4 by default: with 0, 4
  // and 10 on the bench's two paths every read budget's mean E(cut) fell from 0 to 4 and again to
  // 10 (docs/BENCHMARKS.md, Streaming); 10 is not the default because the lead multiplies the
  // PI's frame-to-frame jitter, which these smooth paths do not have.
  double pi_lead_frames = 4.0;
  // Extended: each step first splits the S+ leaves whose split the GPU cut was refused in the
  // frame handed over (CacheFrameStats::misses and the plan's refused candidates, in the order the
  // GPU cut asked), reading their sibling groups within the read budget; S+'s own split-and-collapse
  // then runs with the budget left, and may not collapse those nodes again within the step. The
  // lagrangian GPU cut asks for more splits a frame than S+ (improved, no frusta) holds; LRU reads
  // exactly those. false: S+'s update alone (the behaviour before, a control).
  bool refused_first = true;
  // Extended: the lookahead. The render thread hands over, with each frame, the GPU cut's
  // `lookahead_splits` best split candidates after its update (CutUpdater::nextSplits: where the
  // next frame's plan and loop start) that have a child not in RAM, or a chain child (one visible
  // child) whose child is not; after the refused splits (refused_first) the loader splits those S+
  // leaves the same way, best first, then those candidates' chain children that are S+ leaves,
  // while their reads fit the budget left and the slots free at the step's start (it never
  // evicts for them), so the next frame finds the bricks in RAM instead of being refused once.
  // 0: off. 72 by default (2M + 8 at the renderer's M = 32: as many as the lagrangian plan weighs),
  // with lookahead_candidates off: on the bench's two paths (docs/BENCHMARKS.md, Streaming, "The
  // lookahead") this left the GPU cut 2.5-3.1x fewer miss frames than LRU on the default path
  // (the refused splits alone: 1.5-1.8x) and 2.1-3.2x on the fast roam, at a lower mean E(cut)
  // than LRU in every pair; on the fast roam the refused splits alone gave the same miss share at
  // a 0.16-0.33% lower E(cut).
  std::uint32_t lookahead_splits = 72;
  // The lookahead also splits the candidates themselves (false, the default: only their chain
  // children, the splits the GPU cut takes in the frame a node enters; with the candidates too,
  // one repeat: the same miss share on the default path, 0.071 against 0.079 on the fast roam,
  // mean E(cut) within 0.02%: no clear gain for more reads).
  bool lookahead_candidates = false;
  // Tests: called inside each timed disk read with the number of bricks it reads, on the loader
  // thread (a stand-in for a slower disk: the test sleeps there). Empty in every real run.
  std::function<void(std::uint32_t bricks)> on_read;
  // endFrame waits until the loader has finished that frame's step: deterministic for tests, and
  // then the render thread DOES wait for I/O (counted as stall). Off in every real run.
  bool lockstep = false;
  // Benchmarks: the loader keeps a record of its first `record_steps` steps (stepRecords()).
  std::uint32_t record_steps = 0;
};

struct CacheFrameStats {
  // Splits of the GPU cut refused this frame (a child not in RAM) where its loop took them
  // (CutFrameStats::blocked_splits).
  std::uint32_t misses = 0;
  // Of the misses, those the frame's uploads could have taken (CutFrameStats::blocked_affordable).
  std::uint32_t affordable_misses = 0;
  // The nodes may_split refused this frame, each once: `misses` and the candidates a planning
  // method (lagrangian, ours) asked about and dropped before its loop (it may not have taken them).
  std::uint32_t refused = 0;
  // Of the refusals (counted per may_split call), those whose child was in RAM but withdrawn by the
  // loader's collapse check at that moment (the store-load handshake backing off), not absent.
  std::uint32_t refused_withdrawn = 0;
  // The render thread blocked inside the cache this frame: 0 unless lockstep (endFrame only
  // try-locks the mailbox; when the loader holds it, the frame hands over with the next one).
  double stall_ms = 0.0;
  bool deferred = false;     // this frame's importance waits for the next frame's hand-over
  std::uint32_t read_budget = 0;  // the read budget of the loader's latest step (fixed or auto)
  double read_ms_per_brick = 0.0; // the loader's running average of its read time per brick
  std::uint32_t demand = 0;  // bricks not in RAM that this frame's refused splits needed
  // The loader as this frame ended: the latest frame whose step it had finished (frames before the
  // first step: 0) and the bricks it had read since the cache was created (the start-up included).
  std::uint64_t loader_frame = 0;
  std::uint64_t bricks_read = 0;
};

// One loader step, for benchmarks (BrickCacheOptions::record_steps). Times in seconds since the
// cache was created.
struct LoaderStepRecord {
  std::uint64_t frame = 0;       // the hand-over it worked on (the newest; older ones were skipped)
  double handover_s = 0.0;       // when the render thread handed that frame over
  double start_s = 0.0, end_s = 0.0;
  double read_s = 0.0;           // inside reads
  std::uint32_t budget = 0, bricks = 0, rounds = 0;
  // Extended: the GPU cut's refused splits handed over, those that were S+ leaves, those split
  // (refused_first), why that stopped; the same for the lookahead's candidates.
  std::uint32_t refused = 0, refused_leaves = 0, refused_split = 0;
  std::uint32_t ahead = 0, ahead_leaves = 0, ahead_split = 0;
  std::uint8_t refused_limit = 0, ahead_limit = 0;  // BrickCache::SplitLimit
};

struct CacheTotals {
  std::uint64_t bricks_read = 0, read_calls = 0, bytes_read = 0, faults = 0, evictions = 0;
  std::uint64_t loader_steps = 0;
  std::uint64_t startup_bricks = 0;  // read by create() (the root and the start-up levels)
  double startup_seconds = 0.0;      // create()'s reads, wall
  std::uint64_t s_plus_operations = 0;  // extended: splits + collapses of S+ over all steps
  double read_seconds = 0.0;    // loader thread inside reads
  double update_seconds = 0.0;  // loader thread in the cache update (everything but reads), wall
  double max_update_ms = 0.0;
  // The same on the loader thread's CPU clock (CLOCK_THREAD_CPUTIME_ID): time the thread ran, not
  // time it waited for a core, so less disturbed by other processes on a loaded machine.
  double update_cpu_seconds = 0.0;
  double max_update_cpu_ms = 0.0;
  std::uint64_t read_budget_sum = 0;  // the read budgets of all steps (mean: / loader_steps)
  std::uint32_t resident = 0;   // bricks in RAM now
};

class BrickCache : public BrickSource {
 public:
  // `tree` is the GPU cut's tree (D and transparency; copied). `store` null: a virtual volume whose
  // bricks read as zeros, to time the cache update on trees larger than the disk. Reads the root
  // and the start-up levels (BrickCacheOptions::startup_bricks) synchronously, then starts the
  // loader thread. An error for budgets that cannot work, a root that cannot be read, or a store
  // that failed during the start-up read (a brick that fails its read is logged and skipped, as
  // mid-session).
  static Expected<std::unique_ptr<BrickCache>> create(const BrickStore* store, const CutTree& tree,
                                                      const BrickCacheOptions& options);
  ~BrickCache() override;  // stops the loader between two reads and joins it
  BrickCache(const BrickCache&) = delete;
  BrickCache& operator=(const BrickCache&) = delete;

  // ---- render thread ----
  // For the GPU cut's updater: may_split(b) is true only when b's visible children are in RAM.
  CutHooks renderHooks();
  // Before the GPU cut's update of a frame, with that frame's importance.
  void beginFrame(const Importance& imp);
  // After the GPU cut's update: releases marks, records use, hands the frame to the loader.
  CacheFrameStats endFrame(const CutUpdater& gpu, const CutDelta& delta);
  // The nodes may_split refused in the latest frame, in the order asked (a node may appear twice),
  // valid from endFrame to the next beginFrame (benchmarks: which splits were refused).
  const std::vector<std::uint32_t>& refusedNodes() const { return misses_; }
  // A brick of the GPU cut, from RAM (never from disk); an error for a brick not in RAM.
  Status copyBrick(std::uint32_t id, Scalar* out) const override;
  // A store that was truncated, removed or replaced: the session must end. Empty while fine.
  std::optional<Error> fatalError() const;

  // ---- any thread ----
  CacheTotals totals() const;
  const BrickCacheOptions& options() const { return opt_; }
  std::uint32_t capacity() const { return opt_.capacity; }
  // Waits until the loader has finished the step of the last frame handed to it.
  void waitIdle();
  // After waitIdle(): capacity; the GPU cut and its ancestors in RAM; extended: RAM holds exactly
  // the rooted subtree of S+ (minus bricks that failed to read) and S lies within it.
  Status checkInvariant(const CutUpdater& gpu) const;
  // S+'s updater's per-node state and queue handles (CutUpdater::memoryUse; zeros for lru). Read
  // it while the loader is idle (waitIdle, lockstep).
  CutUpdater::MemoryUse extendedUpdaterMemory() const;
  bool inRam(std::uint32_t id) const;
  // The extended cut S+ (extended policy), after waitIdle().
  std::vector<std::uint32_t> extendedCut() const;
  // Extended: what the loader's latest step worked on, after waitIdle() or a lockstep endFrame;
  // nullopt for LRU. Benchmarks report the work per step beside its time.
  struct ExtendedStepStats {
    std::uint32_t rounds = 0;      // S+ updates in the step (it plans again after refused splits)
    std::uint32_t splittable = 0;  // S+ nodes in the updater's split queue at the first refresh
    std::uint32_t refinements = 0, splits = 0, collapses = 0;  // sums over the rounds
    std::uint32_t refused_splits = 0, refused_reads = 0;  // refused_first: S+ leaves split first, their bricks
    std::uint32_t ahead_splits = 0, ahead_reads = 0;      // lookahead_splits: the same for the candidates
    std::size_t s_plus = 0, c_plus = 0;  // |S+| and |C+| after the step
  };
  std::optional<ExtendedStepStats> extendedStepStats() const;
  // The loader's first BrickCacheOptions::record_steps steps, after waitIdle().
  std::vector<LoaderStepRecord> stepRecords() const;

 private:
  enum : std::uint8_t { kAbsent = 0, kReady = 1, kWithdrawn = 2, kFailed = 3 };
  struct Mailbox {
    std::uint64_t frame = 0;
    std::chrono::steady_clock::time_point time;  // the hand-over (frame period for the budget)
    Importance imp;
    // lru, extended with refused_first: nodes whose split the GPU cut wanted, in the order it asked
    std::vector<std::uint32_t> misses;
    std::vector<std::uint32_t> lookahead;  // lookahead_splits: candidates with children not in RAM
    std::uint32_t demand = 0;           // CacheFrameStats::demand (the auto budget's floor)
  };

  BrickCache(const BrickStore* store, const CutTree& tree, const BrickCacheOptions& options);
  Status loadRoot();
  Status loadTop();  // the start-up levels (BrickCacheOptions::startup_bricks), after loadRoot
  void loaderMain();
  void step(const Mailbox& m);
  std::uint32_t planReads(const Mailbox& m);
  void stepExtended(const Mailbox& m, std::uint32_t reads);
  std::uint32_t extendedRound(const Mailbox& m, std::uint32_t reads);
  // Why a list of GPU-cut splits stopped before its end (LoaderStepRecord).
  enum SplitLimit : std::uint8_t { kLimitNone = 0, kLimitBudget = 1, kLimitCapacity = 2 };
  struct SplitFirst {
    std::uint32_t given = 0, leaves = 0, splits = 0, reads = 0;
    SplitLimit limit = kLimitNone;
  };
  SplitFirst splitForGpu(const std::vector<std::uint32_t>& nodes, std::uint32_t budget);
  SplitFirst splitLookahead(const Mailbox& m, std::uint32_t budget);
  void stepLru(const Mailbox& m, std::uint32_t reads);
  bool loaderMaySplit(std::uint32_t b) const;
  bool loaderMayCollapse(std::uint32_t p);
  bool withdrawIfUnused(std::uint32_t x);
  void readNodes(const std::vector<std::uint32_t>& nodes, std::uint64_t frame);
  bool readGroup(std::uint32_t first, std::uint32_t count, const std::vector<std::uint32_t>& wanted);
  void publish(std::uint32_t node, std::uint32_t slot);
  void evict(std::uint32_t node);
  std::uint32_t takeSlot();
  bool checkStore();
  void setFatal(const Error& e);
  Scalar* stagingData() { return static_cast<Scalar*>(staging_.data()); }
  Scalar* slotData(std::uint32_t slot) { return pool_.data() + std::size_t(slot) * brick_samples_; }
  const Scalar* slotData(std::uint32_t slot) const { return pool_.data() + std::size_t(slot) * brick_samples_; }
  bool renderMaySplit(std::uint32_t b);
  std::uint32_t demandOf(const std::vector<std::uint32_t>& refused, std::uint32_t& distinct);
  bool belowCut(const CutUpdater& gpu, std::uint32_t b) const;
  bool missingBelow(std::uint32_t b, bool own, bool chains) const;
  bool isChain(std::uint32_t c) const;
  bool inSubtree(std::uint32_t b) const;

  const BrickStore* store_;
  BrickCacheOptions opt_;
  CutTree tree_;  // the GPU tree's residency view: resident = in RAM (extended's S+ updater works on it)
  std::unique_ptr<CutUpdater> plus_;  // S+ (extended)
  std::size_t brick_samples_ = 0;
  std::vector<Scalar> pool_;          // capacity bricks
  AlignedBuffer staging_;             // one sibling group, aligned for direct reads
  std::vector<std::uint32_t> free_slots_;
  std::vector<std::uint32_t> slot_owner_;  // loader: node in each slot (kNoNode when free)

  // Shared per-node state (see the header comment).
  std::unique_ptr<std::atomic<std::uint8_t>[]> state_;
  std::unique_ptr<std::atomic<std::uint8_t>[]> split_mark_;
  std::unique_ptr<std::atomic<std::uint32_t>[]> slot_of_;
  std::unique_ptr<std::atomic<std::uint32_t>[]> last_used_;  // lru only: last frame the GPU cut held it

  // Render thread only.
  Importance frame_imp_;
  std::optional<glm::dvec3> last_pi_;  // the previous frame's PI (pi_lead_frames)
  std::vector<std::uint32_t> marked_;  // nodes may_split marked this frame
  std::vector<std::uint32_t> misses_;
  std::uint32_t refused_withdrawn_ = 0;
  std::vector<std::uint32_t> ahead_;   // lookahead scratch
  std::vector<std::uint8_t> counted_;  // demandOf's scratch marks (all zero between calls)
  std::uint64_t frame_ = 0;
  double frame_stall_ms_ = 0.0;

  // Loader thread only.
  std::vector<std::uint32_t> withdrawn_;  // children withdrawn by may_collapse this step
  std::vector<std::uint8_t> member_;      // extended: in the rooted subtree of S+
  std::vector<std::uint8_t> pinned_;      // extended: split by splitRefused this step (no collapse)
  std::vector<std::uint32_t> pinned_list_;
  std::uint32_t subtree_count_ = 0;
  std::vector<std::uint64_t> lru_order_;
  ReadBudget budget_;
  std::uint64_t last_handover_frame_ = 0;
  std::chrono::steady_clock::time_point last_handover_time_;
  std::uint64_t read_cpu_ns_ = 0;  // CPU time inside reads (loader thread's clock)
  ExtendedStepStats step_stats_;   // the latest extended step (extendedStepStats)
  SplitFirst refused_step_, ahead_step_;  // the latest step's splitForGpu calls (step records)
  std::vector<LoaderStepRecord> step_records_;  // record_steps (guarded by mutex_ for readers)
  std::chrono::steady_clock::time_point created_;

  // Mailbox and lifecycle.
  mutable std::mutex mutex_;
  std::condition_variable wake_, idle_;
  Mailbox posted_;
  std::uint64_t posted_frame_ = 0;
  std::uint64_t done_frame_ = 0;
  bool busy_ = false, stop_requested_ = false;
  std::atomic<bool> stop_{false};
  std::optional<Error> fatal_;
  std::atomic<bool> has_fatal_{false};
  std::thread loader_;

  // Totals (written by the loader, read anywhere).
  std::atomic<std::uint64_t> bricks_read_{0}, read_calls_{0}, bytes_read_{0}, faults_{0}, evictions_{0},
      steps_{0}, plus_ops_{0}, read_ns_{0}, update_ns_{0}, max_update_ns_{0}, update_cpu_ns_{0},
      max_update_cpu_ns_{0}, budget_sum_{0}, per_brick_ns_{0};
  std::atomic<std::uint32_t> resident_{0}, last_budget_{0};
  std::atomic<std::uint64_t> done_frame_seen_{0};
  std::uint64_t startup_bricks_ = 0;  // written by create() before the loader starts
  double startup_seconds_ = 0.0;
  std::vector<std::uint32_t> startup_cut_;  // extended: S+ after the start-up read  // done_frame_, readable without the mutex
};

}  // namespace volroam
