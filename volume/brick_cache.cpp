#include "volume/brick_cache.h"

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <ctime>
#include <unordered_map>

namespace volroam {
namespace {

using Clock = std::chrono::steady_clock;
constexpr std::uint32_t kNoSlot = 0xffffffffu;

std::uint64_t nanosSince(Clock::time_point t0) {
  return static_cast<std::uint64_t>(std::chrono::duration_cast<std::chrono::nanoseconds>(Clock::now() - t0).count());
}

// The calling thread's CPU time (CLOCK_THREAD_CPUTIME_ID): excludes time spent waiting for a core.
std::uint64_t threadCpuNs() {
  timespec ts{};
  ::clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return std::uint64_t(ts.tv_sec) * 1000000000ull + std::uint64_t(ts.tv_nsec);
}

// The budget's cap also keeps S+ room to split: the extended step plans S+ within N+ minus the
// step's reads (create() checks N+ >= 2 reads + 16).
ReadBudgetSettings budgetSettings(const BrickCacheOptions& o) {
  ReadBudgetSettings s;
  s.fixed = o.reads_per_frame;
  s.frame_fraction = o.read_frame_fraction;
  s.max_reads = std::min(o.max_reads_per_frame, o.capacity > 16 ? (o.capacity - 16) / 2 : 0u);
  s.gpu_uploads = o.gpu_uploads;
  return s;
}

void atomicMax(std::atomic<std::uint64_t>& a, std::uint64_t v) {
  std::uint64_t cur = a.load(std::memory_order_relaxed);
  while (v > cur && !a.compare_exchange_weak(cur, v, std::memory_order_relaxed)) {
  }
}

}  // namespace

std::string_view cachePolicyName(CachePolicy p) { return p == CachePolicy::ExtendedCut ? "extended" : "lru"; }

Expected<CachePolicy> parseCachePolicy(std::string_view name) {
  if (name == "extended") return CachePolicy::ExtendedCut;
  if (name == "lru") return CachePolicy::Lru;
  return makeError("unknown cache policy \"" + std::string(name) + "\" (expected extended or lru)");
}

BrickCache::BrickCache(const BrickStore* store, const CutTree& tree, const BrickCacheOptions& options)
    : store_(store), opt_(options), tree_(tree.residencyView()), budget_(budgetSettings(options)), created_(Clock::now()) {
  const std::uint32_t k = tree_.size();
  for (std::uint32_t b = 0; b < k; ++b) tree_.setResident(b, false);
  brick_samples_ = store_ ? store_->brickSamples() : std::size_t(1);
  const std::uint32_t slots = std::min<std::uint32_t>(opt_.capacity, k);
  pool_.assign(std::size_t(slots) * brick_samples_, 0);
  staging_ = AlignedBuffer(store_ ? store_->directAlignment() : 4096);
  staging_.reserve(8 * brick_samples_ * sizeof(Scalar));
  free_slots_.resize(slots);
  for (std::uint32_t i = 0; i < slots; ++i) free_slots_[i] = slots - 1 - i;
  slot_owner_.assign(slots, kNoNode);
  state_ = std::make_unique<std::atomic<std::uint8_t>[]>(k);
  split_mark_ = std::make_unique<std::atomic<std::uint8_t>[]>(k);
  slot_of_ = std::make_unique<std::atomic<std::uint32_t>[]>(k);
  // Only LRU orders its victims by the last frame a node was used (4 bytes per node it alone pays).
  if (opt_.policy == CachePolicy::Lru) last_used_ = std::make_unique<std::atomic<std::uint32_t>[]>(k);
  for (std::uint32_t b = 0; b < k; ++b) {
    state_[b].store(kAbsent, std::memory_order_relaxed);
    split_mark_[b].store(0, std::memory_order_relaxed);
    slot_of_[b].store(kNoSlot, std::memory_order_relaxed);
    if (last_used_) last_used_[b].store(0, std::memory_order_relaxed);
  }
  member_.assign(k, 0);
  pinned_.assign(k, 0);
  counted_.assign(k, 0);
}

Expected<std::unique_ptr<BrickCache>> BrickCache::create(const BrickStore* store, const CutTree& tree,
                                                         const BrickCacheOptions& options) {
  const bool fixed = options.reads_per_frame > 0;
  if (fixed && options.reads_per_frame < 8)
    return makeError("brick cache: reads per frame " + std::to_string(options.reads_per_frame) +
                     " is below one sibling group (8)");
  if (!fixed && !(options.read_frame_fraction > 0.0 && options.read_frame_fraction <= 1.0))
    return makeError("brick cache: the auto read budget's share of the frame period must be in (0, 1], not " +
                     std::to_string(options.read_frame_fraction));
  if (!fixed && options.max_reads_per_frame < 8)
    return makeError("brick cache: the auto read budget's cap " + std::to_string(options.max_reads_per_frame) +
                     " is below one sibling group (8)");
  // The smallest budget must fit (auto shrinks its cap to the capacity).
  const std::uint64_t minimum = 2ull * (fixed ? options.reads_per_frame : 8u) + 16;
  if (options.capacity < minimum)
    return makeError("brick cache: N+ = " + std::to_string(options.capacity) + " bricks is too small for " +
                     (fixed ? std::to_string(options.reads_per_frame) : std::string("auto")) +
                     " reads per frame (at least " + std::to_string(minimum) + ")");
  if (store && store->layout().nodeCount() != tree.size())
    return makeError("brick cache: the cut tree does not match the brick store");
  if (store) VR_TRY_STATUS(store->setReadahead(options.readahead));
  BrickCacheOptions effective = options;
  if (store && options.io == IoPath::Direct)
    if (auto d = store->directIoStatus(); !d) {
      std::fprintf(stderr, "volroam: warning: %s; the loader reads through the page cache instead\n",
                   d.error().message.c_str());
      effective.io = IoPath::Buffered;
    }
  std::unique_ptr<BrickCache> c(new BrickCache(store, tree, effective));
  const auto t0 = Clock::now();
  VR_TRY_STATUS(c->loadRoot());
  VR_TRY_STATUS(c->loadTop());
  c->startup_seconds_ = double(nanosSince(t0)) * 1e-9;
  c->startup_bricks_ = c->bricks_read_.load();
  c->last_budget_.store(c->budget_.budget());  // what frames report until the loader's first step
  if (options.policy == CachePolicy::ExtendedCut) {
    c->plus_ = std::make_unique<CutUpdater>(c->tree_, options.cut);
    BrickCache* self = c.get();
    c->plus_->setHooks({.may_split = [self](std::uint32_t b) { return self->loaderMaySplit(b); },
                        .may_collapse = [self](std::uint32_t p) { return self->loaderMayCollapse(p); }});
    if (!c->startup_cut_.empty()) VR_TRY_STATUS(c->plus_->setCut(c->startup_cut_));
  }
  c->loader_ = std::thread([self = c.get()] { self->loaderMain(); });
  return c;
}

BrickCache::~BrickCache() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stop_requested_ = true;
  }
  stop_.store(true);
  wake_.notify_all();
  if (loader_.joinable()) loader_.join();
}

Status BrickCache::loadRoot() {
  if (tree_.size() == 0 || tree_.transparent(tree_.root())) return Ok{};
  const std::uint32_t root = tree_.root();
  const std::uint32_t slot = takeSlot();
  const auto t0 = Clock::now();
  if (store_) VR_TRY_STATUS(store_->readBrick(root, slotData(slot)));
  budget_.observeReads(store_ ? double(nanosSince(t0)) * 1e-9 : 0.0, 1);  // the budget's first estimate
  per_brick_ns_.store(static_cast<std::uint64_t>(budget_.secondsPerBrick() * 1e9));
  publish(root, slot);
  tree_.setResident(root, true);
  member_[root] = 1;
  subtree_count_ = 1;
  bricks_read_.fetch_add(1);
  return Ok{};
}

// The start-up read: whole levels below the root while they fit in startup_bricks (and N+ / 2),
// each sibling group in one read, before the loader starts and before the first frame. The GPU
// cut's cold start is upload-bound (M per frame, every refused split's uploads are lost for good),
// so the bricks its first frames split into must not wait for the loader's first steps, which a
// loaded machine schedules late. PI-agnostic, so the same for both policies: LRU finds them as
// the least recently used, the extended cut's S+ starts as their leaves.
Status BrickCache::loadTop() {
  if (tree_.size() == 0 || tree_.transparent(tree_.root())) return Ok{};
  const std::uint64_t limit = std::min<std::uint64_t>(opt_.startup_bricks, opt_.capacity / 2);
  std::vector<std::uint32_t> level{tree_.root()}, next, all;
  std::uint64_t held = 1;
  std::vector<std::uint32_t> leaves;  // S+: the deepest level read and the unsplittable nodes above it
  while (true) {
    next.clear();
    for (std::uint32_t b : level) {
      const std::uint32_t first = tree_.firstChild(b);
      for (std::uint32_t i = 0; i < tree_.childCount(b); ++i)
        if (!tree_.transparent(first + i)) next.push_back(first + i);
    }
    if (next.empty() || held + next.size() > limit) break;
    for (std::uint32_t b : level)
      if (!tree_.splittable(b)) leaves.push_back(b);
    held += next.size();
    all.insert(all.end(), next.begin(), next.end());
    level.swap(next);
  }
  if (all.empty()) return Ok{};
  leaves.insert(leaves.end(), level.begin(), level.end());
  const std::uint64_t ns0 = read_ns_.load(), bricks0 = bricks_read_.load();
  readNodes(all, 0);
  budget_.observeReads(double(read_ns_.load() - ns0) * 1e-9, bricks_read_.load() - bricks0);
  per_brick_ns_.store(static_cast<std::uint64_t>(budget_.secondsPerBrick() * 1e9));
  if (has_fatal_.load()) {
    std::lock_guard<std::mutex> lock(mutex_);
    return *fatal_;
  }
  for (std::uint32_t b : all) {
    member_[b] = 1;
    if (state_[b].load() == kReady) tree_.setResident(b, true);
  }
  subtree_count_ += static_cast<std::uint32_t>(all.size());
  if (opt_.policy == CachePolicy::ExtendedCut) startup_cut_ = std::move(leaves);
  return Ok{};
}

// ---- render thread ------------------------------------------------------------------------

CutHooks BrickCache::renderHooks() {
  // Collapses are never refused (parents are in RAM); they are only noted, so that endFrame can
  // clear the mark of a node collapsed into and then collapsed away within the same frame.
  return {.may_split = [this](std::uint32_t b) { return renderMaySplit(b); },
          .may_collapse = [this](std::uint32_t p) {
            marked_.push_back(p);
            return true;
          }};
}

// Mark first, then look at the children (the handshake of the header comment).
bool BrickCache::renderMaySplit(std::uint32_t b) {
  split_mark_[b].store(1);
  marked_.push_back(b);
  const std::uint32_t first = tree_.firstChild(b);
  for (std::uint32_t i = 0; i < tree_.childCount(b); ++i) {
    const std::uint32_t c = first + i;
    if (tree_.transparent(c)) continue;
    if (const std::uint8_t st = state_[c].load(); st != kReady) {
      split_mark_[b].store(0);
      misses_.push_back(b);
      refused_withdrawn_ += st == kWithdrawn;
      return false;
    }
  }
  return true;
}

void BrickCache::beginFrame(const Importance& imp) {
  frame_imp_ = imp;
  marked_.clear();
  misses_.clear();
  refused_withdrawn_ = 0;
}

bool BrickCache::belowCut(const CutUpdater& gpu, std::uint32_t b) const {
  for (std::uint32_t a = tree_.parent(b); a != kNoNode; a = tree_.parent(a))
    if (gpu.inCut(a)) return true;
  return false;
}

// `own`: a visible child of b not in RAM; `chains`: the one visible child of a chain child of b (a
// splittable child with one visible child) not in RAM. What splitting b, and then a chain child,
// would be refused for.
bool BrickCache::missingBelow(std::uint32_t b, bool own, bool chains) const {
  const std::uint32_t first = tree_.firstChild(b);
  for (std::uint32_t i = 0; i < tree_.childCount(b); ++i) {
    const std::uint32_t c = first + i;
    if (tree_.transparent(c)) continue;
    const bool ready = state_[c].load(std::memory_order_relaxed) == kReady;
    if (own && !ready) return true;
    if (chains && ready && isChain(c) && missingBelow(c, true, false)) return true;
  }
  return false;
}

bool BrickCache::isChain(std::uint32_t c) const { return tree_.splittable(c) && tree_.visibleChildren(c) == 1; }

// Children not in RAM of the refused splits (each node once: a node may be refused twice a frame);
// `distinct`: the refused nodes, each once.
std::uint32_t BrickCache::demandOf(const std::vector<std::uint32_t>& refused, std::uint32_t& distinct) {
  std::uint32_t n = 0;
  distinct = 0;
  for (std::uint32_t b : refused) {
    if (counted_[b]) continue;
    counted_[b] = 1;
    ++distinct;
    const std::uint32_t first = tree_.firstChild(b);
    for (std::uint32_t i = 0; i < tree_.childCount(b); ++i)
      n += !tree_.transparent(first + i) && state_[first + i].load(std::memory_order_relaxed) != kReady;
  }
  for (std::uint32_t b : refused) counted_[b] = 0;
  return n;
}

CacheFrameStats BrickCache::endFrame(const CutUpdater& gpu, const CutDelta& delta) {
  ++frame_;
  // A mark stays only on nodes the GPU cut now lies below (split and not collapsed back).
  for (std::uint32_t b : marked_)
    if (gpu.inCut(b) || belowCut(gpu, b)) split_mark_[b].store(0);
  for (std::uint32_t e : delta.entered) split_mark_[e].store(0);
  if (opt_.policy == CachePolicy::Lru)
    for (std::uint32_t b : gpu.cut()) last_used_[b].store(static_cast<std::uint32_t>(frame_), std::memory_order_relaxed);

  Mailbox m;
  m.frame = frame_;
  m.time = Clock::now();
  m.imp = frame_imp_;
  if (opt_.pi_lead_frames > 0.0 && last_pi_) m.imp.pi += opt_.pi_lead_frames * (frame_imp_.pi - *last_pi_);
  last_pi_ = frame_imp_.pi;
  if (!opt_.view_restricted) m.imp.frusta.clear();
  if (opt_.policy == CachePolicy::Lru || opt_.refused_first) m.misses = misses_;
  if (opt_.policy == CachePolicy::ExtendedCut && opt_.lookahead_splits > 0) {
    ahead_.clear();
    gpu.nextSplits(opt_.lookahead_splits, ahead_);
    for (std::uint32_t b : ahead_)
      if (missingBelow(b, opt_.lookahead_candidates, true)) m.lookahead.push_back(b);
  }
  CacheFrameStats s;
  m.demand = demandOf(misses_, s.refused);
  s.misses = gpu.lastStats().blocked_splits;
  s.affordable_misses = gpu.lastStats().blocked_affordable;
  s.refused_withdrawn = refused_withdrawn_;
  s.demand = m.demand;
  s.read_budget = last_budget_.load(std::memory_order_relaxed);
  s.read_ms_per_brick = double(per_brick_ns_.load(std::memory_order_relaxed)) * 1e-6;
  s.loader_frame = done_frame_seen_.load(std::memory_order_relaxed);
  s.bricks_read = bricks_read_.load(std::memory_order_relaxed);
  // try_lock: the loader holds the mutex only to swap the mailbox, but a preempted loader must
  // not hold up a frame; a frame that finds it taken hands its importance over with the next one.
  std::unique_lock<std::mutex> lock(mutex_, std::try_to_lock);
  if (!lock.owns_lock() && !opt_.lockstep) {
    s.deferred = true;
    return s;
  }
  const auto t0 = Clock::now();
  if (!lock.owns_lock()) lock.lock();
  std::swap(posted_, m);
  posted_frame_ = frame_;
  wake_.notify_one();
  if (opt_.lockstep) idle_.wait(lock, [&] { return done_frame_ >= frame_; });
  if (opt_.lockstep) s.stall_ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
  return s;
}

Status BrickCache::copyBrick(std::uint32_t id, Scalar* out) const {
  VR_CHECK(id < tree_.size(), "copyBrick: node id out of range");
  const std::uint8_t st = state_[id].load();
  if (st != kReady && st != kWithdrawn)
    return makeError("brick cache: brick " + std::to_string(id) + " is not in RAM (the cut must only use cached bricks)");
  const std::uint32_t slot = slot_of_[id].load();
  std::memcpy(out, slotData(slot), brick_samples_ * sizeof(Scalar));
  return Ok{};
}

std::optional<Error> BrickCache::fatalError() const {
  if (!has_fatal_.load()) return std::nullopt;
  std::lock_guard<std::mutex> lock(mutex_);
  return fatal_;
}

// ---- loader thread ------------------------------------------------------------------------

void BrickCache::loaderMain() {
  while (true) {
    Mailbox m;
    {
      std::unique_lock<std::mutex> lock(mutex_);
      wake_.wait(lock, [&] { return stop_requested_ || posted_frame_ > done_frame_; });
      if (stop_requested_) break;
      std::swap(m, posted_);
      m.frame = posted_frame_;
      busy_ = true;
    }
    if (!has_fatal_.load()) step(m);
    {
      std::lock_guard<std::mutex> lock(mutex_);
      done_frame_ = m.frame;
      done_frame_seen_.store(m.frame, std::memory_order_relaxed);
      busy_ = false;
    }
    idle_.notify_all();
  }
  std::lock_guard<std::mutex> lock(mutex_);
  busy_ = false;
  idle_.notify_all();
}

void BrickCache::waitIdle() {
  std::unique_lock<std::mutex> lock(mutex_);
  idle_.wait(lock, [&] { return stop_requested_ || (!busy_ && done_frame_ >= posted_frame_); });
}

void BrickCache::setFatal(const Error& e) {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (!fatal_) fatal_ = e;
  }
  has_fatal_.store(true);
}

bool BrickCache::checkStore() {
  if (!store_) return true;
  const Status s = store_->checkUnchanged();
  if (!s) setFatal(s.error());
  return s.ok();
}

// This step's read budget; the hand-overs' spacing feeds the auto budget's frame period (per
// frame: a deferred hand-over carries two frames).
std::uint32_t BrickCache::planReads(const Mailbox& m) {
  if (last_handover_frame_ > 0 && m.frame > last_handover_frame_)
    budget_.observeFramePeriod(std::chrono::duration<double>(m.time - last_handover_time_).count() /
                               double(m.frame - last_handover_frame_));
  last_handover_frame_ = m.frame;
  last_handover_time_ = m.time;
  budget_.observeDemand(m.demand);
  const std::uint32_t reads = budget_.budget();
  last_budget_.store(reads, std::memory_order_relaxed);
  budget_sum_.fetch_add(reads, std::memory_order_relaxed);
  return reads;
}

void BrickCache::step(const Mailbox& m) {
  const std::uint32_t reads = planReads(m);
  const auto t0 = Clock::now();
  const std::uint64_t bricks_at_start = bricks_read_.load();
  const std::uint64_t cpu0 = threadCpuNs();
  const std::uint64_t read_before = read_ns_.load(), read_cpu_before = read_cpu_ns_, bricks_before = bricks_read_.load();
  if (checkStore()) {
    if (opt_.policy == CachePolicy::ExtendedCut) stepExtended(m, reads);
    else stepLru(m, reads);
  }
  const std::uint64_t cpu = threadCpuNs() - cpu0, read_cpu = read_cpu_ns_ - read_cpu_before;
  const std::uint64_t total = nanosSince(t0), reading = read_ns_.load() - read_before;
  const std::uint64_t update = total > reading ? total - reading : 0;
  const std::uint64_t update_cpu = cpu > read_cpu ? cpu - read_cpu : 0;
  update_ns_.fetch_add(update);
  atomicMax(max_update_ns_, update);
  update_cpu_ns_.fetch_add(update_cpu);
  atomicMax(max_update_cpu_ns_, update_cpu);
  budget_.observeReads(double(reading) * 1e-9, bricks_read_.load() - bricks_before);
  per_brick_ns_.store(static_cast<std::uint64_t>(budget_.secondsPerBrick() * 1e9), std::memory_order_relaxed);
  if (step_records_.size() < opt_.record_steps) {
    auto since = [&](Clock::time_point t) { return std::chrono::duration<double>(t - created_).count(); };
    const LoaderStepRecord rec{.frame = m.frame, .handover_s = since(m.time), .start_s = since(t0),
                               .end_s = since(Clock::now()), .read_s = double(reading) * 1e-9, .budget = reads,
                               .bricks = static_cast<std::uint32_t>(bricks_read_.load() - bricks_at_start),
                               .rounds = opt_.policy == CachePolicy::ExtendedCut ? step_stats_.rounds : 1u,
                               .refused = refused_step_.given, .refused_leaves = refused_step_.leaves,
                               .refused_split = refused_step_.splits, .ahead = ahead_step_.given,
                               .ahead_leaves = ahead_step_.leaves, .ahead_split = ahead_step_.splits,
                               .refused_limit = refused_step_.limit, .ahead_limit = ahead_step_.limit};
    std::lock_guard<std::mutex> lock(mutex_);
    step_records_.push_back(rec);
  }
  steps_.fetch_add(1);
}

bool BrickCache::loaderMaySplit(std::uint32_t b) const {
  if (state_[b].load() != kReady) return false;
  const std::uint32_t first = tree_.firstChild(b);
  for (std::uint32_t i = 0; i < tree_.childCount(b); ++i)
    if (!tree_.transparent(first + i) && state_[first + i].load() == kFailed) return false;
  return true;
}

// Withdraw first, then look at the parent's mark (the handshake of the header comment).
bool BrickCache::loaderMayCollapse(std::uint32_t p) {
  if (pinned_[p]) return false;  // split for the GPU cut's refused split this step
  const std::size_t mark = withdrawn_.size();
  const std::uint32_t first = tree_.firstChild(p);
  for (std::uint32_t i = 0; i < tree_.childCount(p); ++i) {
    const std::uint32_t c = first + i;
    if (tree_.transparent(c) || state_[c].load() != kReady) continue;
    state_[c].store(kWithdrawn);
    withdrawn_.push_back(c);
  }
  if (split_mark_[p].load() == 0) return true;
  for (std::size_t i = mark; i < withdrawn_.size(); ++i) state_[withdrawn_[i]].store(kReady);
  withdrawn_.resize(mark);
  return false;
}

bool BrickCache::inSubtree(std::uint32_t b) const {
  if (plus_->inCut(b)) return true;
  for (std::uint32_t a = tree_.parent(b); a != kNoNode; a = tree_.parent(a))
    if (plus_->inCut(a)) return false;
  return true;
}

// S+ splits only bricks in RAM (an interior node of the cached subtree must be cached), so one
// update descends one level of the octree. While the budget is not used up and the last round was
// refused splits into the bricks it had not read yet, the step plans again after its reads: the
// cold start grows S+ several levels per step (coarse levels read first, as the GPU cut needs
// them), within the same read budget. At most kRounds rounds (the levels of a 2^13 volume at 32^3).
void BrickCache::stepExtended(const Mailbox& m, std::uint32_t budget) {
  constexpr int kRounds = 8;
  step_stats_ = {};
  std::uint32_t left = budget;
  // Read by the first round (its uploads): the refused splits first, then the lookahead's.
  refused_step_ = opt_.refused_first ? splitForGpu(m.misses, budget) : SplitFirst{};
  ahead_step_ = splitLookahead(m, budget - refused_step_.reads);
  step_stats_.refused_splits = refused_step_.splits;
  step_stats_.refused_reads = refused_step_.reads;
  step_stats_.ahead_splits = ahead_step_.splits;
  step_stats_.ahead_reads = ahead_step_.reads;
  plus_ops_.fetch_add(refused_step_.splits + ahead_step_.splits, std::memory_order_relaxed);
  for (int round = 0; round < kRounds && left >= 8; ++round) {
    const std::uint32_t asked = extendedRound(m, left);
    if (stop_.load() || has_fatal_.load()) break;
    if (asked == 0 || plus_->lastStats().blocked_splits == 0) break;
    left -= std::min(left, asked);
  }
  for (std::uint32_t b : pinned_list_) pinned_[b] = 0;
  pinned_list_.clear();
}

// refused_first and the lookahead: splits the S+ leaves among `nodes` (GPU-cut splits, in the
// order given) while their bricks not in RAM fit in `budget`, before the round's update.
// CutUpdater::split between two updates: the children enter S+ and its DL, so the next update
// counts them against its upload allowance (the round's budget) and lists them in its uploads,
// which the round reads; S+'s own splits get what is left. The split nodes stay interior (in RAM)
// and are pinned against collapses for the step; the update brings S+ back within its share of N+
// by other collapses (or, when every collapse is vetoed, stays over it and splits nothing).
BrickCache::SplitFirst BrickCache::splitForGpu(const std::vector<std::uint32_t>& nodes, std::uint32_t budget) {
  SplitFirst r;
  r.given = static_cast<std::uint32_t>(nodes.size());
  for (std::uint32_t b : nodes) {
    if (!plus_->inCut(b) || !tree_.splittable(b) || !loaderMaySplit(b)) continue;
    ++r.leaves;
    const std::uint32_t first = tree_.firstChild(b);
    std::uint32_t need = 0, members = 0;
    for (std::uint32_t i = 0; i < tree_.childCount(b); ++i) {
      need += !tree_.transparent(first + i) && state_[first + i].load() == kAbsent;
      members += !tree_.transparent(first + i) && !member_[first + i];
    }
    if (need == 0) continue;
    // Within the budget, and within the slots free now: the update may not find collapses to
    // make room (the GPU cut's parents and the pinned nodes are vetoed), so these reads must fit
    // without them.
    if (r.reads + need > budget) {
      r.limit = kLimitBudget;
      break;
    }
    if (subtree_count_ + members > opt_.capacity) {
      r.limit = kLimitCapacity;
      break;
    }
    plus_->split(b);
    pinned_[b] = 1;
    pinned_list_.push_back(b);
    for (std::uint32_t i = 0; i < tree_.childCount(b); ++i) {
      const std::uint32_t c = first + i;
      if (tree_.transparent(c) || member_[c]) continue;
      member_[c] = 1;
      ++subtree_count_;
    }
    r.reads += need;
    ++r.splits;
  }
  return r;
}

// The lookahead's candidates (lookahead_splits), then their chain children: a child with one
// visible child costs the GPU cut one upload and no brick to split, so it takes that split in the
// frame the child enters, before the cache hears of it (on the bench's default path most of the
// misses left with the refused splits first were such splits, docs/BENCHMARKS.md); one brick each.
BrickCache::SplitFirst BrickCache::splitLookahead(const Mailbox& m, std::uint32_t budget) {
  SplitFirst r = opt_.lookahead_candidates ? splitForGpu(m.lookahead, budget) : SplitFirst{};
  std::vector<std::uint32_t> below;
  for (std::uint32_t b : m.lookahead) {
    const std::uint32_t first = tree_.firstChild(b);
    for (std::uint32_t i = 0; i < tree_.childCount(b); ++i)
      if (!tree_.transparent(first + i) && isChain(first + i) && plus_->inCut(first + i)) below.push_back(first + i);
  }
  const SplitFirst deeper = splitForGpu(below, budget - r.reads);
  r.given += deeper.given;
  r.leaves += deeper.leaves;
  r.splits += deeper.splits;
  r.reads += deeper.reads;
  if (r.limit == kLimitNone) r.limit = deeper.limit;
  return r;
}

// One update of S+ with `budget` reads, then its reads; returns the bricks it asked for.
std::uint32_t BrickCache::extendedRound(const Mailbox& m, std::uint32_t budget) {
  const std::int64_t reads = budget;
  const std::int64_t interior = std::int64_t(subtree_count_) - std::int64_t(plus_->cut().size());
  // Splits this step add at most `reads` interior nodes: S+ plus its ancestors stays within N+.
  const std::int64_t bricks = std::max<std::int64_t>(1, std::int64_t(opt_.capacity) - interior - reads);
  withdrawn_.clear();
  const CutDelta d = plus_->update(m.imp, {.max_bricks = static_cast<std::uint32_t>(bricks),
                                           .max_uploads = static_cast<std::uint32_t>(reads)});
  plus_ops_.fetch_add(plus_->lastStats().splits + plus_->lastStats().collapses, std::memory_order_relaxed);
  const CutFrameStats& round = plus_->lastStats();
  if (step_stats_.rounds++ == 0) step_stats_.splittable = round.splittable;
  step_stats_.refinements += round.refinements;
  step_stats_.splits += round.splits;
  step_stats_.collapses += round.collapses;
  auto settle = [&](std::uint32_t x) {
    const bool now = inSubtree(x);
    if (now == (member_[x] != 0)) return;
    member_[x] = now ? 1 : 0;
    if (now) {
      ++subtree_count_;
    } else {
      --subtree_count_;
      evict(x);
    }
  };
  for (std::uint32_t x : d.left) {
    settle(x);
    if (member_[x]) tree_.setResident(x, true);  // split: an interior node stays in RAM
    // A collapse into a node collapsed further within the same update (it entered and left S+,
    // so neither list names it) leaves interior nodes above x outside the subtree.
    for (std::uint32_t a = tree_.parent(x); !member_[x] && a != kNoNode && member_[a] && !plus_->inCut(a);
         a = tree_.parent(a)) {
      if (inSubtree(a)) break;
      settle(a);
    }
  }
  for (std::uint32_t x : d.entered) settle(x);
  for (std::uint32_t c : withdrawn_)
    if (member_[c] && state_[c].load() == kWithdrawn) state_[c].store(kReady);
  withdrawn_.clear();
  std::vector<std::uint32_t> wanted;
  for (std::uint32_t u : d.uploads)
    if (member_[u] && state_[u].load() == kAbsent) wanted.push_back(u);
  readNodes(wanted, m.frame);
  return static_cast<std::uint32_t>(wanted.size());
}

bool BrickCache::withdrawIfUnused(std::uint32_t x) {
  state_[x].store(kWithdrawn);
  const std::uint32_t p = tree_.parent(x);
  if (split_mark_[x].load() == 0 && (p == kNoNode || split_mark_[p].load() == 0)) return true;
  state_[x].store(kReady);
  return false;
}

void BrickCache::stepLru(const Mailbox& m, std::uint32_t budget) {
  std::uint32_t planned = 0;
  bool ordered = false;
  std::size_t next_victim = 0;
  auto makeRoom = [&](std::size_t need) {
    if (!ordered) {  // oldest first; ties: the finer brick first
      lru_order_.clear();
      for (std::uint32_t node : slot_owner_)
        if (node != kNoNode && node != tree_.root())
          lru_order_.push_back((std::uint64_t(last_used_[node].load(std::memory_order_relaxed)) << 32) |
                               (0xffffffffu - node));
      std::sort(lru_order_.begin(), lru_order_.end());
      ordered = true;
    }
    while (free_slots_.size() < need && next_victim < lru_order_.size()) {
      const auto node = static_cast<std::uint32_t>(0xffffffffu - (lru_order_[next_victim++] & 0xffffffffu));
      if (state_[node].load() != kReady || slot_of_[node].load() == kNoSlot) continue;
      if (withdrawIfUnused(node)) evict(node);
    }
    return free_slots_.size() >= need;
  };
  for (std::uint32_t b : m.misses) {
    if (stop_.load()) return;
    if (state_[b].load() != kReady) continue;
    std::vector<std::uint32_t> group;
    const std::uint32_t first = tree_.firstChild(b);
    for (std::uint32_t i = 0; i < tree_.childCount(b); ++i)
      if (!tree_.transparent(first + i) && state_[first + i].load() == kAbsent) group.push_back(first + i);
    if (group.empty()) continue;
    if (planned + group.size() > budget) break;
    if (!makeRoom(group.size())) break;
    planned += static_cast<std::uint32_t>(group.size());
    readNodes(group, m.frame);
  }
}

// Groups the nodes by parent (first appearance order) and reads each group as one span.
void BrickCache::readNodes(const std::vector<std::uint32_t>& nodes, std::uint64_t frame) {
  std::vector<std::vector<std::uint32_t>> groups;
  std::unordered_map<std::uint32_t, std::size_t> index;
  for (std::uint32_t n : nodes) {
    auto [it, fresh] = index.try_emplace(tree_.parent(n), groups.size());
    if (fresh) groups.emplace_back();
    groups[it->second].push_back(n);
  }
  for (auto& g : groups) {
    std::sort(g.begin(), g.end());
    if (opt_.grouped_reads) {
      if (!readGroup(g.front(), g.back() - g.front() + 1, g)) return;
    } else {
      for (std::uint32_t n : g)
        if (!readGroup(n, 1, {n})) return;
    }
    if (opt_.policy == CachePolicy::Lru)  // only LRU reads it: the extended step leaves the tree-sized array alone
      for (std::uint32_t n : g) last_used_[n].store(static_cast<std::uint32_t>(frame), std::memory_order_relaxed);
  }
}

// Reads bricks [first, first + count) in one call and keeps `wanted` of them. A failing read is
// retried brick by brick: a brick that still fails is logged once and never asked for again (its
// parent keeps rendering). False when the loader must stop (shutdown or a fatal store error).
bool BrickCache::readGroup(std::uint32_t first, std::uint32_t count, const std::vector<std::uint32_t>& wanted) {
  if (stop_.load() || has_fatal_.load()) return false;
  if (!store_) {
    for (std::uint32_t c : wanted) publish(c, takeSlot());
    bricks_read_.fetch_add(wanted.size());
    return true;
  }
  const std::size_t bytes = store_->brickBytes();
  auto timedRead = [&](std::uint32_t id, std::uint32_t n, Scalar* out) {
    const auto t0 = Clock::now();
    const std::uint64_t cpu0 = threadCpuNs();
    if (opt_.on_read) opt_.on_read(n);
    const Status s = store_->readBricks(id, n, out, opt_.io);
    read_cpu_ns_ += threadCpuNs() - cpu0;
    read_ns_.fetch_add(nanosSince(t0));
    read_calls_.fetch_add(1);
    bytes_read_.fetch_add(std::uint64_t(n) * bytes);
    return s;
  };
  if (count == 1) {
    const std::uint32_t slot = takeSlot();
    if (timedRead(first, 1, slotData(slot))) {
      publish(first, slot);
      bricks_read_.fetch_add(1);
      return true;
    }
    free_slots_.push_back(slot);
  } else {
    VR_CHECK(count <= 8, "readGroup: a sibling group has at most 8 bricks");
    if (timedRead(first, count, stagingData())) {
      for (std::uint32_t c : wanted) {
        const std::uint32_t slot = takeSlot();
        std::memcpy(slotData(slot), stagingData() + std::size_t(c - first) * brick_samples_, bytes);
        publish(c, slot);
      }
      bricks_read_.fetch_add(wanted.size());
      return true;
    }
  }
  if (!checkStore()) return false;
  for (std::uint32_t c : wanted) {
    if (state_[c].load() != kAbsent) continue;
    const std::uint32_t slot = takeSlot();
    const Status s = timedRead(c, 1, slotData(slot));
    if (s) {
      publish(c, slot);
      bricks_read_.fetch_add(1);
      continue;
    }
    free_slots_.push_back(slot);
    if (!checkStore()) return false;
    state_[c].store(kFailed);
    faults_.fetch_add(1);
    std::fprintf(stderr, "volroam: warning: %s; node %u stays out of the cut (its parent keeps rendering)\n",
                 s.error().message.c_str(), c);
  }
  return true;
}

std::uint32_t BrickCache::takeSlot() {
  VR_CHECK(!free_slots_.empty(), "brick cache: no free slot (the capacity accounting is broken)");
  const std::uint32_t slot = free_slots_.back();
  free_slots_.pop_back();
  return slot;
}

void BrickCache::publish(std::uint32_t node, std::uint32_t slot) {
  slot_of_[node].store(slot);
  slot_owner_[slot] = node;
  resident_.fetch_add(1);
  state_[node].store(kReady);  // after the data: the render thread reads it once it sees kReady
}

void BrickCache::evict(std::uint32_t node) {
  const std::uint8_t st = state_[node].load();
  VR_CHECK(st != kReady, "brick cache: evicting a brick that was not withdrawn first");
  const std::uint32_t slot = slot_of_[node].load();
  if (slot != kNoSlot) {
    slot_of_[node].store(kNoSlot);
    slot_owner_[slot] = kNoNode;
    free_slots_.push_back(slot);
    resident_.fetch_sub(1);
    evictions_.fetch_add(1);
  }
  if (st != kFailed) state_[node].store(kAbsent);
  tree_.setResident(node, false);
}

// ---- any thread ---------------------------------------------------------------------------

CacheTotals BrickCache::totals() const {
  CacheTotals t;
  t.bricks_read = bricks_read_.load();
  t.read_calls = read_calls_.load();
  t.bytes_read = bytes_read_.load();
  t.faults = faults_.load();
  t.evictions = evictions_.load();
  t.loader_steps = steps_.load();
  t.startup_bricks = startup_bricks_;
  t.startup_seconds = startup_seconds_;
  t.s_plus_operations = plus_ops_.load();
  t.read_seconds = double(read_ns_.load()) * 1e-9;
  t.update_seconds = double(update_ns_.load()) * 1e-9;
  t.max_update_ms = double(max_update_ns_.load()) * 1e-6;
  t.update_cpu_seconds = double(update_cpu_ns_.load()) * 1e-9;
  t.max_update_cpu_ms = double(max_update_cpu_ns_.load()) * 1e-6;
  t.read_budget_sum = budget_sum_.load();
  t.resident = resident_.load();
  return t;
}

bool BrickCache::inRam(std::uint32_t id) const {
  const std::uint8_t st = state_[id].load();
  return st == kReady || st == kWithdrawn;
}

std::vector<std::uint32_t> BrickCache::extendedCut() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return plus_ ? plus_->cut() : std::vector<std::uint32_t>{};
}

std::optional<BrickCache::ExtendedStepStats> BrickCache::extendedStepStats() const {
  std::lock_guard<std::mutex> lock(mutex_);
  if (!plus_) return std::nullopt;
  ExtendedStepStats s = step_stats_;
  s.s_plus = plus_->cut().size();
  s.c_plus = plus_->collapsibleCount();
  return s;
}

std::vector<LoaderStepRecord> BrickCache::stepRecords() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return step_records_;
}

CutUpdater::MemoryUse BrickCache::extendedUpdaterMemory() const {
  return plus_ ? plus_->memoryUse() : CutUpdater::MemoryUse{0, 0, 0};
}

Status BrickCache::checkInvariant(const CutUpdater& gpu) const {
  std::lock_guard<std::mutex> lock(mutex_);  // after waitIdle: orders the loader's last step before us
  const std::uint32_t k = tree_.size();
  std::uint32_t held = 0;
  for (std::uint32_t b = 0; b < k; ++b) held += slot_of_[b].load() != kNoSlot ? 1 : 0;
  if (held > opt_.capacity)
    return makeError("capacity: " + std::to_string(held) + " bricks in RAM, N+ = " + std::to_string(opt_.capacity));
  if (held != resident_.load()) return makeError("the resident count is stale");
  for (std::uint32_t b : gpu.cut())
    for (std::uint32_t a = b; a != kNoNode; a = tree_.parent(a))
      if (state_[a].load() != kReady)
        return makeError("GPU cut node " + std::to_string(b) + ": node " + std::to_string(a) +
                         (a == b ? "" : " (an ancestor)") + " is not in RAM");
  if (!plus_) return Ok{};
  std::vector<std::uint8_t> expected(k, 0);
  for (std::uint32_t b : plus_->cut())
    for (std::uint32_t a = b; a != kNoNode && !expected[a]; a = tree_.parent(a)) expected[a] = 1;
  for (std::uint32_t b = 0; b < k; ++b) {
    const bool failed = state_[b].load() == kFailed;
    if (expected[b] != member_[b]) return makeError("node " + std::to_string(b) + ": stale subtree membership");
    if ((slot_of_[b].load() != kNoSlot) != (expected[b] && !failed))
      return makeError("node " + std::to_string(b) + (expected[b] ? ": in the rooted subtree of S+ but not in RAM"
                                                                   : ": in RAM but outside the rooted subtree of S+"));
  }
  for (std::uint32_t b : gpu.cut())
    if (!expected[b]) return makeError("GPU cut node " + std::to_string(b) + " is not within S+");
  return Ok{};
}

}  // namespace volroam
