// `volroam bench stream [--json FILE]`: out-of-core streaming (issue 7) without the GPU. A
// procedural volume larger than the RAM cache (generated once into out/cache) is replayed along
// head paths with CutSession's logic and a BrickCache (the GPU side only copies each frame's
// uploads out of RAM), paced at the path's frame times, every configuration --repeats times
// (interleaved; medians); for the extended cut and for LRU at the same capacity and read-budget
// rule (auto by default, or fixed; --reads lists several) it reports the share of frames where the
// cut wanted a brick not in RAM (whole path and each half: the first half holds the cold start),
// bricks read per frame, the read budget the loader chose per frame, mean and p95 E(cut), the
// render thread's longest stall and the disk bytes the kernel brought in, beside an in-core run
// (no cache, every brick available; with the renderer's lagrangian cut not a bound: the cached
// runs can be below it, docs/BENCHMARKS.md) and, as a control, in-core+refuse (random
// refusals). Then single-brick against grouped reads of sibling groups in the cache's order
// (MB/s and ms per read, page cache dropped, rounds with the modes rotated) on stores of several
// brick sizes side by side (app/bench_stream_reads.h), and the cache update's CPU cost against the
// volume size on virtual trees (SYNTHETIC D; sizes interleaved, repeated, medians; the loader
// thread's CPU time beside its wall time). On request (loader-groups), the sibling groups the
// loader reads per step and how many lie back to back on disk. Gnuplot charts of E(cut), misses
// and the read budget per frame, and of the reads.
#include <algorithm>
#include <charconv>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <map>
#include <numeric>
#include <random>
#include <sstream>
#include <thread>
#include <unordered_map>
#include <ctime>
#include <unistd.h>

#include <glm/gtc/quaternion.hpp>
#include <nlohmann/json.hpp>

#include "app/bench_stream_memory.h"
#include "app/bench_stream_reads.h"
#include "app/bench_util.h"
#include "app/command.h"
#include "app/frame_loop.h"
#include "app/volume_input.h"
#include "renderer/cut_session.h"
#include "volume/brick_builder.h"
#include "volume/brick_cache.h"
#include "xr/head_path.h"

namespace volroam::app {
namespace {

using Clock = std::chrono::steady_clock;
using nlohmann::json;

std::vector<std::string> defaultReadModeKeys() {
  std::vector<std::string> keys;
  for (const ReadMode& m : allReadModes()) keys.push_back(m.key);
  return keys;
}

struct StreamOptions {
  std::string json_path, chart = "docs/charts/stream.png";
  std::string store = "out/cache/stream-angio-1470-b32.vrs";
  std::string generator = "angio:1470";
  std::string out_dir = "out/bench-stream";
  std::uint32_t ram_bricks = 4096, bricks = 1024, uploads = 32;
  std::vector<std::string> reads = {"auto"};  // read budgets of the path runs: auto or a number each
  // BrickCacheOptions::startup_bricks of the path runs: N (= --bricks) or a number each.
  std::vector<std::string> startup = {"N"};
  std::uint32_t cost_reads = 32;              // the cost curve's fixed read budget (same work per size)
  std::uint32_t frames = 0;  // 0: whole paths
  std::uint64_t read_seed = 7;  // which random sibling groups the reads part reads
  std::uint32_t frame_detail = 0;  // per-frame data of the first this many frames in the JSON
  // The reads part: its stores (store: --store; a brick edge: a store of that brick size from
  // read_generator, generated once into read_store_dir), the modes, and the bytes per pass.
  std::vector<std::string> read_stores = {"store"};
  std::string read_generator = "angio:1024", read_store_dir = "out/cache";
  std::vector<std::string> read_modes = defaultReadModeKeys();
  std::string read_chart = "docs/charts/stream-reads.png";
  double read_pass_mib = 200;    // bytes per pass when read_groups is 0 (400 groups of 32^3 bricks)
  double read_target = 2.5;      // issue 7: grouped reads at least 2.5x single reads
  std::uint32_t read_groups = 0, read_rounds = 3, cost_repeats = 5, repeats = 3, cost_flush_mib = 64;
  std::vector<double> cost_gib = {1, 8, 64};
  std::vector<double> memory_gib = {1, 8, 64, 512, 1024};  // the memory part's virtual volumes
  std::uint32_t memory_frames = 300;
  std::vector<std::string> paths = {"default", "fast-roam"};
  std::vector<std::string> parts = {"paths", "reads", "cost"};
  std::vector<std::string> policies = {"in-core", "extended", "extended+view", "lru", "extended-single"};
  std::vector<std::string> cost_variants = {"extended", "lru", "extended+flushed"};
  bool drop_caches = true;
  bool readahead = false;  // BrickCacheOptions::readahead
  // The GPU cut's priority (CutUpdateOptions::priority); by default the renderer's (run, replay:
  // rendererCutOptions()). A control: improved, whose frame ends at its first unaffordable split.
  std::string gpu_method = std::string(priorityName(rendererCutOptions().priority));
  // S+'s priorities (BrickCacheOptions::cut.priority); by default the cache's (run --stream). A list
  // runs the extended policies once per method, side by side.
  std::vector<std::string> s_plus_methods = {std::string(priorityName(BrickCacheOptions{}.cut.priority))};
  // A control: the GPU cut sets an unaffordable split aside and goes on with the next one
  // (CutUpdateOptions::skip_unaffordable) instead of ending the frame. Changes only the methods
  // that end the frame there (naive, improved, improved-net, improved-upload; lagrangian and ours
  // already set such splits aside).
  bool gpu_skip_unaffordable = false;
  bool gpu_no_chain_collapses = false;  // a control: the GPU cut's lagrangian plan as before chain collapses
  double refuse_share = 0.1;  // policy in-core+refuse: the share of may_split calls refused
  double pi_lead = BrickCacheOptions{}.pi_lead_frames;  // of the path runs (the cache's default)
  std::string io = "direct";  // BrickCacheOptions::io of the path runs
  // Policy extended+ahead: BrickCacheOptions::lookahead_splits, one run per value.
  std::vector<std::uint32_t> lookahead = {72};
};

double msSince(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }

// This thread's CPU time in ms (CLOCK_THREAD_CPUTIME_ID).
double threadCpuMs() {
  timespec ts{};
  ::clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return double(ts.tv_sec) * 1e3 + double(ts.tv_nsec) * 1e-6;
}

// The 1-minute load average now; -1 when unknown.
double loadAverage() {
  double l[1] = {0.0};
  return ::getloadavg(l, 1) == 1 ? l[0] : -1.0;
}

// Resident set of this process now, from /proc/self/status (MiB; 0 when unreadable).
double rssMiB() {
  std::ifstream in("/proc/self/status");
  for (std::string line; std::getline(in, line);)
    if (line.rfind("VmRSS:", 0) == 0) return std::stod(line.substr(6)) / 1024.0;
  return 0.0;
}

// Opens `path`, or generates it from `generator` with bricks of `brick` samples first (once: the
// next run opens it), with a progress line every 5%.
Expected<std::unique_ptr<BrickStore>> openOrGenerate(const std::filesystem::path& path, const std::string& generator,
                                                     std::uint32_t brick = BuildOptions{}.brick_size) {
  if (std::filesystem::exists(path))
    if (auto s = BrickStore::open(path)) return s;
  std::error_code ec;
  if (path.has_parent_path()) std::filesystem::create_directories(path.parent_path(), ec);
  VR_TRY(auto source, openVolume(generator));
  std::fprintf(stderr, "bench stream: generating %s (%u^3 bricks) into %s once (minutes; cached afterwards)\n",
               generator.c_str(), brick, path.c_str());
  BuildOptions build;
  build.brick_size = brick;
  int last = -1;
  build.progress = [&](double f, const char* phase) {
    const int pct = static_cast<int>(f * 100.0);
    if (pct / 5 != last / 5) std::fprintf(stderr, "bench stream: %s %d%%\n", phase, pct);
    last = pct;
  };
  VR_TRY_STATUS(buildBrickStore(*source, path, build));
  return BrickStore::open(path);
}

// A store of the reads part (--read-stores): `store` is --store; a brick edge names a store of
// that brick size, generated once from --read-generator into --read-store-dir.
struct ReadStoreSpec {
  std::string label;
  std::filesystem::path path;
  std::string generator;
  std::uint32_t brick = 0;  // 0: --store as it is
};

Expected<std::vector<ReadStoreSpec>> readStoreSpecs(const StreamOptions& o) {
  std::vector<ReadStoreSpec> out;
  std::string slug = o.read_generator;
  std::replace(slug.begin(), slug.end(), ':', '-');
  for (const std::string& v : o.read_stores) {
    if (v == "store") {
      out.push_back({"store", o.store, o.generator, 0});
      continue;
    }
    std::uint32_t b = 0;
    const auto [end, ec] = std::from_chars(v.data(), v.data() + v.size(), b);
    if (ec != std::errc() || end != v.data() + v.size() || b < 4 || b > 256)
      return makeError("\"" + v + "\" is neither store nor a brick edge 4..256");
    out.push_back({"b" + v, std::filesystem::path(o.read_store_dir) / ("stream-reads-" + slug + "-b" + v + ".vrs"),
                   o.read_generator, b});
  }
  if (out.empty()) return makeError("no store given (store or brick edges)");
  return out;
}

// A fast roam: the head circles the volume a full turn every 4 s (90 degrees/s), swinging
// between 1.1 m and 0.2 m from its centre (inside it), looking at a point that wanders inside.
xr::HeadPath fastRoam(std::size_t frames, double fps) {
  xr::HeadPath path;
  path.name = "fast-roam (generated)";
  for (std::size_t i = 0; i < frames; ++i) {
    const double t = double(i) / fps;
    const double w = 2.0 * M_PI / 4.0, r = 0.65 + 0.45 * std::cos(2.0 * M_PI * t / 5.0);
    const glm::dvec3 pos = r * glm::dvec3(std::cos(w * t), 0.3 * std::sin(0.5 * w * t), std::sin(w * t));
    const glm::dvec3 target = 0.2 * glm::dvec3(std::sin(1.7 * t), std::sin(1.1 * t), std::cos(1.3 * t));
    xr::HeadPathFrame f;
    f.time = t;
    f.head.position = pos;
    f.head.orientation = glm::normalize(glm::quatLookAt(glm::normalize(target - pos), glm::dvec3(0, 1, 0)));
    path.frames.push_back(f);
  }
  return path;
}

struct PathRun {
  std::string path, policy, reads, budget;
  std::string s_plus_method = "-";  // S+'s priority (extended policies)
  std::uint32_t startup = 0;  // BrickCacheOptions::startup_bricks
  bool refused_first = false;       // extended: BrickCacheOptions::refused_first
  std::uint32_t lookahead = 0;      // extended: BrickCacheOptions::lookahead_splits
  bool ahead_candidates = false;    // extended: BrickCacheOptions::lookahead_candidates
  double create_ms = 0;       // BrickCache::create (the root and the start-up read)
  std::size_t frames = 0, miss_frames = 0, misses = 0, uploads = 0, deferred = 0;
  std::vector<double> error, stall, step_ms, read_budget, read_ms_per_brick;
  std::vector<std::uint32_t> miss_per_frame;
  // Misses the frame's uploads could have taken (CutFrameStats::blocked_affordable): a refused
  // split that did not fit what was left of M would have been set aside or ended the frame anyway.
  std::size_t affordable_miss_frames = 0, affordable_misses = 0;
  // CacheFrameStats::refused per frame: the misses and the candidates a planning GPU cut dropped.
  std::vector<std::uint32_t> refused_per_frame;
  std::vector<std::uint32_t> withdrawn_per_frame;  // CacheFrameStats::refused_withdrawn
  // --frame-detail: per frame, the nodes refused (each once, at most 16): id, octree level, its rank
  // among the previous frame's GPU-cut split candidates (CutUpdater::nextSplits, -1: not among the
  // first 1024 or not in the cut then), and its children missing from RAM.
  struct RefusedNode {
    std::uint32_t id = 0;
    int level = 0, prev_rank = -1;
    std::uint32_t missing = 0;
    bool in_prev_cut = false, queued = false;  // in the previous frame's cut; among its queued candidates
  };
  std::vector<std::vector<RefusedNode>> refused_nodes;
  // Frames where a split was refused and fewer than M bricks were uploaded: the refusal cost that
  // frame's uploads (gone for good in an upload-bound cold start). A refusal in a frame that still
  // uploaded M bricks only replaced the refused split by the next one of S.
  std::size_t lost_upload_frames = 0, uploads_short = 0;
  std::vector<double> demand, upload_count;  // CacheFrameStats::demand and the uploads per frame
  std::vector<double> cut_size, loader_frame, bricks_read;  // per frame (--frame-detail)
  std::vector<LoaderStepRecord> steps;  // the loader's steps over the first --frame-detail frames
  // The cold start: frames before the GPU cut first holds N - 7 bricks (within one split of N).
  std::size_t fill_frame = 0;
  bool filled = false;
  CacheTotals totals;
  double seconds = 0, rss_mib = 0, load_average = -1;
  double page_cache_mb = -1;  // the store's bytes in the page cache at the end (dropped at the start)
  // The GPU cut's decisions per frame (CutFrameStats): splits, collapses, why its loop stopped.
  std::vector<double> splits, collapses, chain_collapses;
  std::vector<std::string> stop;
  // Churn over the path (ChurnTracker): uploads of bricks that left the cut again within
  // kChurnFrames frames, and nodes that left the cut and entered it again within them (a split
  // undone by a collapse, or the reverse).
  std::size_t short_lived_uploads = 0, reentries = 0;
};

// Churn: for each node, the frames it last entered and last left the GPU cut.
constexpr std::uint64_t kChurnFrames = 8;
class ChurnTracker {
 public:
  void frame(const CutDelta& d, PathRun& run) {
    ++frame_;
    for (std::uint32_t u : d.uploads) uploaded_[u] = frame_;
    for (std::uint32_t l : d.left) {
      if (auto it = uploaded_.find(l); it != uploaded_.end()) {
        run.short_lived_uploads += frame_ - it->second <= kChurnFrames;
        uploaded_.erase(it);
      }
      left_[l] = frame_;
    }
    for (std::uint32_t e : d.entered)
      if (auto it = left_.find(e); it != left_.end()) {
        run.reentries += frame_ - it->second <= kChurnFrames;
        left_.erase(it);
      }
  }

 private:
  std::uint64_t frame_ = 0;
  std::unordered_map<std::uint32_t, std::uint64_t> uploaded_, left_;
};

void noteDecisions(PathRun& run, const CutFrameStats& s) {
  run.splits.push_back(double(s.splits));
  run.collapses.push_back(double(s.collapses));
  run.chain_collapses.push_back(double(s.chain_collapses));
  run.stop.emplace_back(stopRuleName(s.stop));
}

// `incore`: no cache, every brick available (the GPU cut bound by N and M alone): the E(cut) that
// both policies approach, unpaced (nothing runs beside the render thread).
void noteFill(PathRun& run, std::size_t cut_size, std::uint32_t n) {
  if (!run.filled && cut_size + 7 >= n) {
    run.filled = true;
    run.fill_frame = run.frames;
  }
  if (!run.filled) run.fill_frame = run.frames + 1;
}

void noteLostUploads(PathRun& run, std::uint32_t misses, std::size_t uploads, std::uint32_t m) {
  if (misses == 0 || uploads >= m) return;
  ++run.lost_upload_frames;
  run.uploads_short += m - uploads;
}

xr::ReplaySettings replaySettings() {
  xr::ReplaySettings rs;
  rs.projection.near_metres = kNearMetres;
  return rs;
}

// --frames, when given, shortens the path.
std::size_t framesToRun(const xr::ReplayPoseSource& source, const StreamOptions& o) {
  return o.frames > 0 ? std::min<std::size_t>(o.frames, source.frameCount()) : source.frameCount();
}

// The GPU cut's options: the renderer's (rendererCutOptions()) with --gpu-method's priority and
// the --gpu-skip-unaffordable control; no O(N) invariant check per frame (timing, as in release).
CutUpdateOptions gpuCutOptions(const StreamOptions& o) {
  CutUpdateOptions gpu = rendererCutOptions();
  gpu.priority = parsePriority(o.gpu_method).value();  // checked by runBench
  gpu.skip_unaffordable = o.gpu_skip_unaffordable;
  gpu.chain_collapses = !o.gpu_no_chain_collapses;
  gpu.check_every_frame = false;
  return gpu;
}

// S+'s options: the cache's (BrickCacheOptions::cut) with the given priority, unchecked per step.
CutUpdateOptions sPlusCutOptions(CutPriority priority) {
  CutUpdateOptions c = BrickCacheOptions{}.cut;
  c.priority = priority;
  c.check_every_frame = false;
  return c;
}

// The cache of a streamed replay of the store: N+ (--ram-bricks), M, --readahead, --io,
// --pi-lead, the policy, S+'s priority, the read budget and the startup bricks; the rest default.
BrickCacheOptions streamCacheOptions(const StreamOptions& o, CachePolicy policy, CutPriority s_plus,
                                     std::uint32_t reads, std::uint32_t startup) {
  BrickCacheOptions co;
  co.cut = sPlusCutOptions(s_plus);
  co.policy = policy;
  co.capacity = o.ram_bricks;
  co.reads_per_frame = reads;
  co.gpu_uploads = o.uploads;
  co.readahead = o.readahead;
  co.io = parseIoPath(o.io).value();  // checked by the flag's validator
  co.pi_lead_frames = o.pi_lead;
  co.startup_bricks = startup;
  return co;
}

// Paces a replay at the path's recorded frame times, so the loader gets the time a real frame
// would leave it: sleeps until `start` + `since_first` (the frame's time after the first frame's)
// + one 30 Hz frame.
void paceFrame(Clock::time_point start, double since_first) {
  std::this_thread::sleep_until(start + std::chrono::duration_cast<Clock::duration>(
                                            std::chrono::duration<double>(since_first + 1.0 / 30.0)));
}

// `refuse_share` > 0 (a control, policy in-core+refuse): no cache either, but the GPU cut's
// may_split refuses each split with this probability, drawn afresh per node and frame (a fixed
// hash): whether refusals alone, without a cache that decides which, change the cut's E(cut).
PathRun replayInCore(CutSession& session, const VolumeInfo& info, const xr::HeadPath& path, const StreamOptions& o,
                     double refuse_share) {
  xr::ReplayPoseSource source(path, replaySettings());
  const std::size_t total = framesToRun(source, o);
  PathRun run;
  run.path = path.name;
  run.policy = refuse_share > 0.0 ? "in-core+refuse" : "in-core";
  std::uint64_t frame = 0;
  std::uint32_t refused = 0;
  CutTree tree = session.tree();
  ChurnTracker churn;
  CutUpdater refusing(tree, gpuCutOptions(o));
  refusing.setHooks({.may_split = [&](std::uint32_t b) {
                       std::uint64_t h = (std::uint64_t(b) << 32 | frame) * 0x9e3779b97f4a7c15ull;
                       h ^= h >> 29;
                       h *= 0xbf58476d1ce4e5b9ull;
                       h ^= h >> 32;
                       const bool refuse = double(h >> 11) * 0x1.0p-53 < refuse_share;
                       refused += refuse;
                       return !refuse;
                     },
                     .may_collapse = {}});
  run.reads = "-";
  run.budget = "-";
  run.load_average = loadAverage();
  const auto start = Clock::now();
  for (std::size_t i = 0; i < total; ++i) {
    auto views = source.next();
    if (!views || !*views) break;
    const xr::FrameViews& v = **views;
    const StereoView view = toStereoView(v);
    const auto t0 = Clock::now();
    CutDelta delta;
    refused = 0;
    ++frame;
    if (refuse_share > 0.0) {
      Importance imp{pointOfInterest({v.head.position, v.head.orientation}, info), 1.0};
      for (const EyeView& eye : view.eye) imp.frusta.push_back(frustumInVoxels(eye, info));
      delta = refusing.update(imp, session.budgets());
    } else {
      delta = session.step({v.head.position, v.head.orientation}, view);
    }
    const CutUpdater& cut = refuse_share > 0.0 ? refusing : session.updater();
    run.step_ms.push_back(msSince(t0));
    run.uploads += delta.uploads.size();
    run.miss_per_frame.push_back(cut.lastStats().blocked_splits);
    run.miss_frames += cut.lastStats().blocked_splits > 0;
    run.misses += cut.lastStats().blocked_splits;
    run.affordable_miss_frames += cut.lastStats().blocked_affordable > 0;
    run.affordable_misses += cut.lastStats().blocked_affordable;
    run.refused_per_frame.push_back(refused);
    for (auto* series : {&run.stall, &run.read_budget, &run.read_ms_per_brick, &run.demand}) series->push_back(0.0);
    run.error.push_back(cut.lastStats().output_error);
    noteFill(run, cut.cut().size(), o.bricks);
    noteLostUploads(run, cut.lastStats().blocked_splits, delta.uploads.size(), o.uploads);
    run.upload_count.push_back(double(delta.uploads.size()));
    run.cut_size.push_back(double(cut.cut().size()));
    noteDecisions(run, cut.lastStats());
    churn.frame(delta, run);
    ++run.frames;
  }
  run.seconds = std::chrono::duration<double>(Clock::now() - start).count();
  run.rss_mib = rssMiB();
  return run;
}

Expected<PathRun> replayPath(const BrickStore& store, const TransferFunction& tf, const xr::HeadPath& path,
                             CachePolicy policy, bool grouped, bool view_restricted, std::uint32_t reads,
                             std::uint32_t startup, CutPriority s_plus, const std::string& label,
                             const StreamOptions& o, bool incore = false, double refuse_share = 0.0,
                             bool refused_first = true, std::uint32_t lookahead = BrickCacheOptions{}.lookahead_splits,
                             bool ahead_candidates = BrickCacheOptions{}.lookahead_candidates) {
  CutSession session(store, tf, {.max_bricks = o.bricks, .max_uploads = o.uploads}, gpuCutOptions(o));
  if (incore) return replayInCore(session, store.info(), path, o, refuse_share);
  BrickCacheOptions co = streamCacheOptions(o, policy, s_plus, reads, startup);
  co.grouped_reads = grouped;
  co.view_restricted = view_restricted;
  co.refused_first = refused_first;
  co.lookahead_splits = lookahead;
  co.lookahead_candidates = ahead_candidates;
  co.record_steps = o.frame_detail;
  const auto t_create = Clock::now();
  VR_TRY(auto cache, BrickCache::create(&store, session.tree(), co));
  const double create_ms = msSince(t_create);
  session.attachCache(cache.get());
  xr::ReplayPoseSource source(path, replaySettings());
  const std::size_t total = framesToRun(source, o);
  PathRun run;
  run.path = path.name;
  run.policy = label;
  run.s_plus_method = policy == CachePolicy::ExtendedCut ? std::string(priorityName(s_plus)) : "-";
  run.reads = grouped ? "grouped" : "single";
  run.budget = readBudgetName(reads);
  run.startup = startup;
  run.refused_first = policy == CachePolicy::ExtendedCut && refused_first;
  run.lookahead = policy == CachePolicy::ExtendedCut ? lookahead : 0;
  run.ahead_candidates = policy == CachePolicy::ExtendedCut && lookahead > 0 && ahead_candidates;
  run.create_ms = create_ms;
  run.load_average = loadAverage();
  std::vector<Scalar> staging(store.brickSamples());
  ChurnTracker churn;
  std::vector<std::uint32_t> prev_candidates, prev_all, prev_cut;
  const auto start = Clock::now();
  double t_first = 0.0;
  for (std::size_t i = 0; i < total; ++i) {
    auto views = source.next();
    if (!views) return views.error();
    if (!*views) break;
    const xr::FrameViews& v = **views;
    if (i == 0) t_first = v.time;
    const Pose head{v.head.position, v.head.orientation};  // world_from_volume = identity
    const StereoView view = toStereoView(v);
    const auto t0 = Clock::now();
    const CutDelta delta = session.step(head, view);
    for (std::uint32_t u : delta.uploads) VR_TRY_STATUS(cache->copyBrick(u, staging.data()));  // the atlas's part
    run.step_ms.push_back(msSince(t0));
    if (auto fatal = cache->fatalError()) return *fatal;
    const CacheFrameStats& cs = session.lastCacheStats();
    run.miss_per_frame.push_back(cs.misses);
    run.refused_per_frame.push_back(cs.refused);
    run.withdrawn_per_frame.push_back(cs.refused_withdrawn);
    if (i < o.frame_detail) {
      std::vector<PathRun::RefusedNode> nodes;
      for (std::uint32_t b : cache->refusedNodes()) {
        if (nodes.size() >= 16) break;
        if (std::any_of(nodes.begin(), nodes.end(), [&](const auto& n) { return n.id == b; })) continue;
        const auto it = std::find(prev_candidates.begin(), prev_candidates.end(), b);
        std::uint32_t missing = 0;
        const CutTree& t = session.tree();
        for (std::uint32_t k = 0; k < t.childCount(b); ++k)
          missing += !t.transparent(t.firstChild(b) + k) && !cache->inRam(t.firstChild(b) + k);
        nodes.push_back({b, store.layout().node(b).level,
                         it == prev_candidates.end() ? -1 : int(it - prev_candidates.begin()), missing,
                         std::binary_search(prev_cut.begin(), prev_cut.end(), b), false});
        nodes.back().queued = std::find(prev_all.begin(), prev_all.end(), b) != prev_all.end();
      }
      run.refused_nodes.push_back(std::move(nodes));
      prev_candidates.clear();
      session.updater().nextSplits(1024, prev_candidates);
      prev_all.clear();
      session.updater().nextSplits(1u << 20, prev_all);
      prev_cut = session.cut();
      std::sort(prev_cut.begin(), prev_cut.end());
    }
    run.miss_frames += cs.misses > 0;
    noteLostUploads(run, cs.misses, delta.uploads.size(), o.uploads);
    run.demand.push_back(double(cs.demand));
    run.deferred += cs.deferred;
    run.misses += cs.misses;
    run.affordable_miss_frames += cs.affordable_misses > 0;
    run.affordable_misses += cs.affordable_misses;
    run.uploads += delta.uploads.size();
    run.stall.push_back(cs.stall_ms);
    run.read_budget.push_back(double(cs.read_budget));
    run.read_ms_per_brick.push_back(cs.read_ms_per_brick);
    run.error.push_back(session.updater().lastStats().output_error);
    noteFill(run, session.cut().size(), o.bricks);
    run.upload_count.push_back(double(delta.uploads.size()));
    run.cut_size.push_back(double(session.cut().size()));
    run.loader_frame.push_back(double(cs.loader_frame));
    run.bricks_read.push_back(double(cs.bricks_read));
    noteDecisions(run, session.updater().lastStats());
    churn.frame(delta, run);
    ++run.frames;
    paceFrame(start, v.time - t_first);
  }
  run.seconds = std::chrono::duration<double>(Clock::now() - start).count();
  cache->waitIdle();
  run.totals = cache->totals();
  run.steps = cache->stepRecords();
  run.rss_mib = rssMiB();
  const double cached = pageCacheBytes(store.path());
  run.page_cache_mb = cached >= 0 ? cached / 1e6 : -1.0;
  return run;
}

json refusedNodesJson(const PathRun& r, std::size_t n) {
  json frames = json::array();
  for (std::size_t i = 0; i < std::min(n, r.refused_nodes.size()); ++i) {
    json f = json::array();
    for (const auto& x : r.refused_nodes[i])
      f.push_back({{"id", x.id}, {"level", x.level}, {"prev_rank", x.prev_rank}, {"missing", x.missing},
                   {"in_prev_cut", x.in_prev_cut}, {"queued", x.queued}});
    frames.push_back(std::move(f));
  }
  return frames;
}

// The first `n` frames one by one, and the loader's steps over them (--frame-detail): what the
// cold start did frame by frame (loader_lag: frames since the step the loader had finished last).
json frameDetail(const PathRun& r, std::size_t n) {
  n = std::min(n, r.frames);
  auto first = [&](const std::vector<double>& v) {
    return std::vector<double>(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(std::min(n, v.size())));
  };
  std::vector<double> lag, misses;
  for (std::size_t i = 0; i < std::min(n, r.loader_frame.size()); ++i) lag.push_back(double(i + 1) - r.loader_frame[i]);
  std::vector<double> refused, withdrawn;
  for (std::size_t i = 0; i < std::min(n, r.withdrawn_per_frame.size()); ++i) withdrawn.push_back(double(r.withdrawn_per_frame[i]));
  for (std::size_t i = 0; i < n; ++i) misses.push_back(double(r.miss_per_frame[i]));
  for (std::size_t i = 0; i < std::min(n, r.refused_per_frame.size()); ++i) refused.push_back(double(r.refused_per_frame[i]));
  json steps = json::array();
  for (const LoaderStepRecord& s : r.steps)
    if (s.frame <= n)
      steps.push_back({{"frame", s.frame}, {"handover_ms", 1e3 * s.handover_s}, {"wake_ms", 1e3 * (s.start_s - s.handover_s)},
                       {"start_ms", 1e3 * s.start_s}, {"ms", 1e3 * (s.end_s - s.start_s)}, {"read_ms", 1e3 * s.read_s},
                       {"budget", s.budget}, {"bricks", s.bricks}, {"rounds", s.rounds},
                       {"refused", s.refused}, {"refused_leaves", s.refused_leaves}, {"refused_split", s.refused_split},
                       {"refused_limit", s.refused_limit}, {"ahead", s.ahead}, {"ahead_leaves", s.ahead_leaves},
                       {"ahead_split", s.ahead_split}, {"ahead_limit", s.ahead_limit}});
  return {{"e_cut", first(r.error)}, {"misses", misses}, {"refused", refused}, {"refused_withdrawn", withdrawn}, {"refused_nodes", refusedNodesJson(r, n)}, {"demand", first(r.demand)}, {"uploads", first(r.upload_count)},
          {"cut_size", first(r.cut_size)}, {"read_budget", first(r.read_budget)}, {"loader_lag", lag},
          {"bricks_read", first(r.bricks_read)}, {"render_step_ms", first(r.step_ms)}, {"splits", first(r.splits)},
          {"collapses", first(r.collapses)},
          {"stop", std::vector<std::string>(r.stop.begin(), r.stop.begin() + static_cast<std::ptrdiff_t>(std::min(n, r.stop.size())))},
          {"loader_steps", steps}};
}

// How often each stop rule ended the GPU cut's frame.
json stopRuleCounts(const std::vector<std::string>& stops) {
  json j = json::object();
  for (const std::string& s : stops) j[s] = j.value(s, 0) + 1;
  return j;
}

json runJson(const PathRun& r, std::size_t detail) {
  const double frames = double(std::max<std::size_t>(r.frames, 1));
  const CacheTotals& t = r.totals;
  const std::size_t half = r.miss_per_frame.size() / 2;
  const std::size_t fill = std::min(r.fill_frame, r.error.size());
  auto share = [&](std::size_t from, std::size_t to) {
    std::size_t n = 0;
    for (std::size_t i = from; i < to; ++i) n += r.miss_per_frame[i] > 0;
    return to > from ? double(n) / double(to - from) : 0.0;
  };
  auto refusedShare = [&] {
    return double(std::count_if(r.refused_per_frame.begin(), r.refused_per_frame.end(), [](std::uint32_t x) { return x > 0; })) /
           frames;
  };
  auto refusedPerFrame = [&] {
    double n = 0;
    for (std::uint32_t x : r.refused_per_frame) n += x;
    return n / frames;
  };
  return {{"path", r.path}, {"policy", r.policy}, {"s_plus_method", r.s_plus_method},
          {"refused_first", r.refused_first}, {"lookahead_splits", r.lookahead},
          {"lookahead_candidates", r.ahead_candidates}, {"reads", r.reads}, {"read_budget", r.budget}, {"frames", r.frames},
          {"load_average_at_start", r.load_average},
          {"read_budget_mean", mean(r.read_budget)}, {"read_budget_p05", percentile(r.read_budget, 0.05)},
          {"read_budget_p50", percentile(r.read_budget, 0.5)}, {"read_budget_p95", percentile(r.read_budget, 0.95)},
          {"read_budget_min", percentile(r.read_budget, 0.0)}, {"read_budget_max", percentile(r.read_budget, 1.0)},
          {"read_ms_per_brick_p50", percentile(r.read_ms_per_brick, 0.5)},
          {"read_budget_steps_mean", t.loader_steps ? double(t.read_budget_sum) / double(t.loader_steps) : 0.0},
          {"miss_frame_share_first_half", share(0, half)},
          {"miss_frame_share_second_half", share(half, r.miss_per_frame.size())},
          {"miss_frame_share", double(r.miss_frames) / frames}, {"misses_per_frame", double(r.misses) / frames},
          {"affordable_miss_frame_share", double(r.affordable_miss_frames) / frames},
          {"affordable_misses_per_frame", double(r.affordable_misses) / frames},
          {"refused_frame_share", refusedShare()}, {"refused_per_frame", refusedPerFrame()},
          {"refused_withdrawn_per_frame",
           double(std::accumulate(r.withdrawn_per_frame.begin(), r.withdrawn_per_frame.end(), std::uint64_t(0))) / frames},
          {"lost_upload_frame_share", double(r.lost_upload_frames) / frames},
          {"uploads_short_per_frame", double(r.uploads_short) / frames},
          {"fill_frame", r.fill_frame}, {"e_cut_mean_cold_start", mean(std::vector<double>(r.error.begin(), r.error.begin() + fill))},
          {"e_cut_mean_after_cold_start", mean(std::vector<double>(r.error.begin() + fill, r.error.end()))},
          {"bricks_read_per_frame", double(t.bricks_read) / frames}, {"read_calls", t.read_calls},
          {"read_mb_per_s", t.read_seconds > 0 ? double(t.bytes_read) / 1e6 / t.read_seconds : 0.0},
          {"uploads_per_frame", double(r.uploads) / frames}, {"e_cut_mean", mean(r.error)},
          {"splits_per_frame", mean(r.splits)}, {"collapses_per_frame", mean(r.collapses)},
          {"chain_collapses_per_frame", mean(r.chain_collapses)},
          {"stop_rules", stopRuleCounts(r.stop)}, {"churn_frames", kChurnFrames},
          {"short_lived_upload_share", r.uploads ? double(r.short_lived_uploads) / double(r.uploads) : 0.0},
          {"reentries_per_frame", double(r.reentries) / frames},
          {"e_cut_p95", percentile(r.error, 0.95)}, {"stall_ms_max", percentile(r.stall, 1.0)},
          {"stall_ms_mean", mean(r.stall)}, {"deferred_handovers", r.deferred}, {"render_step_ms_p50", percentile(r.step_ms, 0.5)},
          {"render_step_ms_max", percentile(r.step_ms, 1.0)},
          {"cache_update_ms_mean", t.loader_steps ? 1e3 * t.update_seconds / double(t.loader_steps) : 0.0},
          {"cache_update_ms_max", t.max_update_ms},
          {"cache_update_cpu_ms_mean", t.loader_steps ? 1e3 * t.update_cpu_seconds / double(t.loader_steps) : 0.0},
          {"cache_update_cpu_ms_max", t.max_update_cpu_ms},
          {"s_plus_operations_per_step", t.loader_steps ? double(t.s_plus_operations) / double(t.loader_steps) : 0.0},
          {"loader_steps", t.loader_steps}, {"faults", t.faults},
          {"resident_at_end", t.resident}, {"evictions", t.evictions}, {"rss_mib_at_end", r.rss_mib},
          {"page_cache_mb_at_end", r.page_cache_mb}, {"mb_read", double(t.bytes_read) / 1e6},
          {"startup_bricks_option", r.startup}, {"startup_bricks_read", t.startup_bricks},
          {"startup_read_ms", 1e3 * t.startup_seconds}, {"create_ms", r.create_ms},
          {"first_frames", detail > 0 ? frameDetail(r, detail) : json(nullptr)}};
}

// A virtual volume of `gib` GiB of 16-bit voxels: layout and tree with SYNTHETIC D.
struct VirtualTree {
  double gib = 0;
  std::uint32_t edge = 0;
  OctreeLayout layout;
  CutTree tree;
};

VirtualTree virtualTree(double gib) {
  VirtualTree v;
  v.gib = gib;
  v.edge = static_cast<std::uint32_t>(std::cbrt(gib * double(1ull << 30) / 2.0));
  auto layout = OctreeLayout::create({v.edge, v.edge, v.edge}, 32);
  VR_CHECK(layout.ok(), "virtual layout");
  v.layout = std::move(layout).value();
  SyntheticField field = syntheticField(v.layout, 11);
  v.tree = CutTree::fromLayout(v.layout, std::move(field.distortion), std::move(field.transparent));
  v.tree.setTotalVoxels(v.layout.voxelCount());
  return v;
}

struct CostRun {
  std::vector<double> update_ms, update_cpu_ms, gpu_ms, gpu_cpu_ms;  // per step: wall and thread CPU time
  std::uint64_t steps = 0;  // loader steps (one per frame: lockstep)
  // Extended, means over the steps: the work each step did (the S+ updater's queue of splittable
  // S+ nodes, keys it refined, |S+|, |C+|).
  double splittable = 0, refinements = 0, s_plus = 0, c_plus = 0, rounds = 0;
  double ops_per_step = 0;
  std::size_t s_plus_bricks = 0;  // at the end
};

// One replay of `path` on a virtual tree: the cache update's time per loader step (lockstep, so each
// step is timed alone), on the wall clock and on the loader thread's CPU clock, and the GPU cut's
// update time per frame (both clocks, render thread). The read budget is fixed (--cost-reads): a
// store-less cache reads in no time, so auto would read its cap, and every size does the same work.
// `flush` > 0: before each frame the render thread writes that many bytes, evicting the CPU caches
// (a control: a small tree's step with cold caches against a large tree's).
CostRun measureCost(const VirtualTree& v, const xr::HeadPath& path, CachePolicy policy, CutPriority s_plus,
                    const StreamOptions& o, std::vector<std::uint8_t>* flush = nullptr) {
  BrickCacheOptions co;
  co.policy = policy;
  co.capacity = o.ram_bricks;
  co.reads_per_frame = o.cost_reads;
  co.lockstep = true;
  co.cut = sPlusCutOptions(s_plus);
  auto cache = BrickCache::create(nullptr, v.tree, co);
  VR_CHECK(cache.ok(), "virtual cache");
  CutTree gpu_tree = v.tree;
  CutUpdater gpu(gpu_tree, gpuCutOptions(o));
  gpu.setHooks((*cache)->renderHooks());
  VolumeInfo info;
  info.dims = v.layout.dims();
  CostRun run;
  std::uint64_t steps_before = 0;
  double update_before = 0, cpu_before = 0;
  const std::size_t frames = o.frames > 0 ? std::min<std::size_t>(o.frames, path.frames.size()) : path.frames.size();
  for (std::size_t n = 0; n < frames; ++n) {
    const xr::HeadPathFrame& f = path.frames[n];
    const Importance imp{pointOfInterest({f.head.position, f.head.orientation}, info), 1.0, {}};
    if (flush)
      for (std::size_t i = 0; i < flush->size(); i += 64) ++(*flush)[i];
    const auto t0 = Clock::now();
    const double c0 = threadCpuMs();
    (*cache)->beginFrame(imp);
    const CutDelta d = gpu.update(imp, {o.bricks, o.uploads});
    run.gpu_cpu_ms.push_back(threadCpuMs() - c0);
    run.gpu_ms.push_back(msSince(t0));
    (*cache)->endFrame(gpu, d);
    if (const auto x = (*cache)->extendedStepStats()) {
      run.splittable += x->splittable;
      run.refinements += x->refinements;
      run.rounds += x->rounds;
      run.s_plus += double(x->s_plus);
      run.c_plus += double(x->c_plus);
    }
    const CacheTotals t = (*cache)->totals();
    if (t.loader_steps > steps_before) {
      run.update_ms.push_back(1e3 * (t.update_seconds - update_before));
      run.update_cpu_ms.push_back(1e3 * (t.update_cpu_seconds - cpu_before));
    }
    steps_before = t.loader_steps;
    update_before = t.update_seconds;
    cpu_before = t.update_cpu_seconds;
  }
  const CacheTotals t = (*cache)->totals();
  run.steps = t.loader_steps;
  for (double* x : {&run.splittable, &run.refinements, &run.s_plus, &run.c_plus, &run.rounds}) *x /= double(std::max<std::size_t>(frames, 1));
  run.ops_per_step = t.loader_steps ? double(t.s_plus_operations) / double(t.loader_steps) : 0.0;
  run.s_plus_bricks = (*cache)->extendedCut().size();
  return run;
}

// The cost curve: the sizes interleaved (1, 8, 64, 1, 8, 64, ...) so that load changes on the
// shared machine spread over all sizes, `repeats` times; per size the median over the repeats of
// each replay's median and mean step time, the smallest replay median (the least disturbed
// replay), and the step time over the first size's in the same repeat (paired: a load change
// between repeats cancels), median over the repeats.
json measureCostCurve(const xr::HeadPath& path, const StreamOptions& o) {
  std::vector<VirtualTree> trees;
  for (double gib : o.cost_gib) trees.push_back(virtualTree(gib));
  std::vector<std::uint8_t> flush(std::size_t(o.cost_flush_mib) << 20);
  struct Variant {
    CachePolicy policy;
    bool flushed;
    CutPriority s_plus = CutPriority::Improved;
  };
  std::vector<Variant> variants;
  std::vector<CutPriority> methods;  // checked by runBench
  for (const std::string& m : o.s_plus_methods) methods.push_back(parsePriority(m).value());
  for (const std::string& name : o.cost_variants) {
    for (CutPriority m : methods) {
      if (name == "extended") variants.push_back({CachePolicy::ExtendedCut, false, m});
      if (name == "extended+flushed" && !flush.empty()) variants.push_back({CachePolicy::ExtendedCut, true, m});
    }
    if (name == "lru") variants.push_back({CachePolicy::Lru, false});
  }
  std::vector<std::vector<CostRun>> runs(trees.size() * variants.size());
  for (std::uint32_t r = 0; r < o.cost_repeats; ++r)
    for (std::size_t t = 0; t < trees.size(); ++t)
      for (std::size_t k = 0; k < variants.size(); ++k)
        runs[t * variants.size() + k].push_back(
            measureCost(trees[t], path, variants[k].policy, variants[k].s_plus, o, variants[k].flushed ? &flush : nullptr));
  auto replayMedians = [&](std::size_t t, std::size_t k) {
    std::vector<double> v;
    for (const CostRun& c : runs[t * variants.size() + k]) v.push_back(percentile(c.update_cpu_ms, 0.5));
    return v;
  };
  json out = json::array();
  for (std::size_t t = 0; t < trees.size(); ++t)
    for (std::size_t k = 0; k < variants.size(); ++k) {
      std::vector<double> medians, means, p95s, cpu_means, cpu_p95s, gpu, gpu_cpu, ops, s_plus, paired;
      std::vector<double> splittable, refinements, s_plus_mean, c_plus_mean, rounds;
      const std::vector<double> cpu_medians = replayMedians(t, k), first = replayMedians(0, k);
      for (std::size_t r = 0; r < cpu_medians.size(); ++r)
        if (first[r] > 0) paired.push_back(cpu_medians[r] / first[r]);
      std::uint64_t steps = 0;
      for (const CostRun& c : runs[t * variants.size() + k]) {
        s_plus.push_back(double(c.s_plus_bricks));
        medians.push_back(percentile(c.update_ms, 0.5));
        means.push_back(mean(c.update_ms));
        p95s.push_back(percentile(c.update_ms, 0.95));
        cpu_means.push_back(mean(c.update_cpu_ms));
        cpu_p95s.push_back(percentile(c.update_cpu_ms, 0.95));
        gpu.push_back(percentile(c.gpu_ms, 0.5));
        gpu_cpu.push_back(percentile(c.gpu_cpu_ms, 0.5));
        ops.push_back(c.ops_per_step);
        splittable.push_back(c.splittable);
        refinements.push_back(c.refinements);
        s_plus_mean.push_back(c.s_plus);
        c_plus_mean.push_back(c.c_plus);
        rounds.push_back(c.rounds);
        steps = c.steps;
      }
      const bool extended = variants[k].policy == CachePolicy::ExtendedCut;
      const std::string s_plus_method = extended ? std::string(priorityName(variants[k].s_plus)) : "-";
      const std::string policy = std::string(cachePolicyName(variants[k].policy)) + (variants[k].flushed ? "+flushed" : "") +
                                 (extended && methods.size() > 1 ? ":" + s_plus_method : "");
      out.push_back({{"volume_gib", trees[t].gib}, {"edge", trees[t].edge}, {"nodes", trees[t].layout.nodeCount()},
                     {"levels", trees[t].layout.levelCount()}, {"policy", policy}, {"s_plus_method", s_plus_method},
                     {"cpu_caches_flushed_mib", variants[k].flushed ? o.cost_flush_mib : 0u},
                     {"repeats", o.cost_repeats}, {"cache_update_ms_median", percentile(medians, 0.5)},
                     {"cache_update_ms_mean", percentile(means, 0.5)}, {"cache_update_ms_p95", percentile(p95s, 0.5)},
                     {"cache_update_ms_median_per_repeat", medians},
                     {"cache_update_cpu_ms_median", percentile(cpu_medians, 0.5)},
                     {"cache_update_cpu_ms_min_of_medians", *std::min_element(cpu_medians.begin(), cpu_medians.end())},
                     {"cache_update_cpu_over_first_size_paired_median", percentile(paired, 0.5)},
                     {"cache_update_cpu_ms_mean", percentile(cpu_means, 0.5)},
                     {"cache_update_cpu_ms_p95", percentile(cpu_p95s, 0.5)},
                     {"cache_update_cpu_ms_median_per_repeat", cpu_medians},
                     {"gpu_cut_update_cpu_ms_median", percentile(gpu_cpu, 0.5)}, {"read_budget", o.cost_reads},
                     {"s_plus_operations_per_step", percentile(ops, 0.5)},
                     {"s_plus_bricks_at_end", percentile(s_plus, 0.5)}, {"loader_steps", steps},
                     {"s_plus_bricks_per_step", percentile(s_plus_mean, 0.5)},
                     {"c_plus_per_step", percentile(c_plus_mean, 0.5)},
                     {"s_plus_splittable_per_step", percentile(splittable, 0.5)},
                     {"s_plus_refinements_per_step", percentile(refinements, 0.5)},
                     {"s_plus_rounds_per_step", percentile(rounds, 0.5)},
                     {"gpu_cut_update_ms_median", percentile(gpu, 0.5)}, {"frames", steps}});
    }
  return out;
}

// The chart: three per-frame panels of the first repeat's grouped runs (`dat`), then every cached
// run as one point, its mean E(cut) above the path's reference against its share of miss frames
// (`tradeoff`: one data block per path, `paths` in order), so what a policy buys is seen beside what
// it costs.
void writeChart(const std::filesystem::path& dat, const std::string& png, const std::vector<std::string>& titles,
                const std::filesystem::path& tradeoff, const std::vector<std::string>& paths, const std::string& reference) {
  std::ostringstream s;
  s << "set terminal png size 1000,1200\nset output '" << png << "'\nset multiplot layout 4,1\n"
    << "set key outside right\nset xlabel 'frame'\nset ylabel 'E(cut)'\n"
    << "set title 'bench stream: E(cut) of the GPU cut per frame, extended cut vs LRU at the same N+'\nplot ";
  for (std::size_t i = 0; i < titles.size(); ++i)
    s << (i ? ", " : "") << "'" << dat.string() << "' using 1:" << (2 + 5 * i) << " with lines title '" << titles[i] << "'";
  s << "\nset title 'splits refused because a child was not in RAM (misses) per frame'\nset ylabel 'misses'\nplot ";
  for (std::size_t i = 0; i < titles.size(); ++i)
    s << (i ? ", " : "") << "'" << dat.string() << "' using 1:" << (3 + 5 * i) << " with lines title '" << titles[i] << "'";
  s << "\nset title 'read budget of the loader per frame (bricks; its latest step as of each frame)'\nset ylabel 'bricks'\nplot ";
  for (std::size_t i = 0; i < titles.size(); ++i)
    s << (i ? ", " : "") << "'" << dat.string() << "' using 1:" << (4 + 5 * i) << " with lines title '" << titles[i] << "'";
  s << "\nset title 'every cached run: mean E(cut) against the share of frames with a miss (lower left is better)'\n"
    << "set xlabel 'share of frames with a refused split (miss)'\nset ylabel 'mean E(cut) above " << reference
    << " (%)'\nset xrange [0:*]\nplot ";
  for (std::size_t i = 0; i < paths.size(); ++i)
    s << (i ? ", " : "") << "'" << tradeoff.string() << "' index " << i << " using 1:2 with points pt 7 ps 1.2 title '"
      << paths[i] << "', '' index " << i << " using 1:2:3 with labels left offset char 0.8,0 font ',8' notitle";
  s << "\nunset multiplot\n";
  if (runGnuplot(s.str())) std::printf("chart: %s\n", png.c_str());
}

// Lockstep replays of the paths (the render thread waits for each loader step, so every step's
// reads are seen alone; paced at the path's frame times like the path runs) with the extended cache
// and with LRU on --store: after each step, the bricks that entered RAM, grouped by parent as the
// loader reads them (BrickCache::readNodes: one read per sibling group, from its first to its last
// brick wanted), and the runs of those groups that lie back to back on disk (one group's last brick
// right before the next one's first: in the store's breadth-first order, the children of nodes with
// consecutive ids), which one larger read could cover if the loader issued a step's reads together.
// The extended loader plans a step in rounds (CacheFrameStats: rounds per step), each round's reads
// one call, so the runs within a step are an upper bound of what one call could merge.
Expected<json> measureLoaderGroups(const BrickStore& store, const TransferFunction& tf,
                                   const std::vector<const xr::HeadPath*>& paths, const StreamOptions& o,
                                   std::uint32_t reads, std::uint32_t startup, CutPriority s_plus) {
  const OctreeLayout& layout = store.layout();
  json out = json::array();
  for (const xr::HeadPath* path : paths)
    for (CachePolicy policy : {CachePolicy::ExtendedCut, CachePolicy::Lru}) {
      if (o.drop_caches) (void)dropPageCache();
      CutSession session(store, tf, {.max_bricks = o.bricks, .max_uploads = o.uploads}, gpuCutOptions(o));
      BrickCacheOptions co = streamCacheOptions(o, policy, s_plus, reads, startup);
      co.lockstep = true;
      VR_TRY(auto cache, BrickCache::create(&store, session.tree(), co));
      session.attachCache(cache.get());
      std::vector<std::uint8_t> was(layout.nodeCount());
      for (std::uint32_t id = 0; id < layout.nodeCount(); ++id) was[id] = cache->inRam(id);
      const std::uint64_t calls_before = cache->totals().read_calls;
      xr::ReplayPoseSource source(*path, replaySettings());
      const std::size_t total = framesToRun(source, o);
      std::uint64_t groups = 0, runs = 0, bricks = 0, steps_with_reads = 0, rounds = 0, steps = 0;
      std::vector<std::uint64_t> by_length(5, 0);  // groups in runs of 1, 2, 3-4, 5-8, more groups
      std::uint64_t longest = 0;
      const auto start = Clock::now();
      double t_first = 0.0;
      for (std::size_t i = 0; i < total; ++i) {
        auto views = source.next();
        if (!views) return views.error();
        if (!*views) break;
        const xr::FrameViews& v = **views;
        if (i == 0) t_first = v.time;
        const StereoView view = toStereoView(v);
        (void)session.step({v.head.position, v.head.orientation}, view);
        if (auto fatal = cache->fatalError()) return *fatal;
        ++steps;
        if (const auto x = cache->extendedStepStats()) rounds += x->rounds;
        std::map<std::uint32_t, std::pair<std::uint32_t, std::uint32_t>> spans;  // parent: first, last brick read
        for (std::uint32_t id = 0; id < layout.nodeCount(); ++id) {
          const std::uint8_t now = cache->inRam(id);
          if (now && !was[id]) {
            const std::uint32_t p = layout.node(id).parent;
            auto [it, fresh] = spans.try_emplace(p, id, id);
            if (!fresh) it->second = {std::min(it->second.first, id), std::max(it->second.second, id)};
            ++bricks;
          }
          was[id] = now;
        }
        std::vector<std::pair<std::uint32_t, std::uint32_t>> sorted;
        for (const auto& [p, span] : spans) sorted.push_back(span);
        std::sort(sorted.begin(), sorted.end());
        steps_with_reads += !sorted.empty();
        for (std::size_t a = 0; a < sorted.size();) {
          std::size_t b = a + 1;
          while (b < sorted.size() && sorted[b].first == sorted[b - 1].second + 1) ++b;
          const std::uint64_t len = b - a;
          by_length[len == 1 ? 0 : len == 2 ? 1 : len <= 4 ? 2 : len <= 8 ? 3 : 4] += len;
          longest = std::max(longest, len);
          groups += len;
          ++runs;
          a = b;
        }
        paceFrame(start, v.time - t_first);
      }
      const double g = double(std::max<std::uint64_t>(groups, 1));
      json j = {{"path", path->name}, {"policy", cachePolicyName(policy)}, {"read_budget", readBudgetName(reads)},
                {"startup_bricks", startup}, {"steps", steps}, {"steps_with_reads", steps_with_reads},
                {"bricks_read", bricks}, {"groups", groups}, {"loader_read_calls", cache->totals().read_calls - calls_before},
                {"runs", runs}, {"groups_per_run", runs ? double(groups) / double(runs) : 0.0},
                {"groups_per_step_with_reads", steps_with_reads ? double(groups) / double(steps_with_reads) : 0.0},
                {"share_of_groups_in_runs_of", {{"1", by_length[0] / g}, {"2", by_length[1] / g}, {"3-4", by_length[2] / g},
                                                 {"5-8", by_length[3] / g}, {"9+", by_length[4] / g}}},
                {"longest_run", longest}, {"rounds_per_step", policy == CachePolicy::ExtendedCut && steps ? double(rounds) / double(steps) : 1.0},
                {"bytes_per_read_if_runs_merged", runs ? double(bricks) * double(store.brickBytes()) / double(runs) : 0.0},
                {"bytes_per_read_now", groups ? double(bricks) * double(store.brickBytes()) / double(groups) : 0.0}};
      std::printf("  %-10s %-8s budget %-5s steps %llu (%llu with reads), %llu bricks in %llu groups (loader's read calls %llu): "
                  "%llu runs back to back on disk, %.2f groups per run (longest %llu); share of groups in runs of 1 / 2 / "
                  "3-4 / 5-8 / 9+: %.3f / %.3f / %.3f / %.3f / %.3f; %.2f rounds per step; bytes per read %.0f now, %.0f merged\n",
                  path->name.c_str(), std::string(cachePolicyName(policy)).c_str(), readBudgetName(reads).c_str(),
                  static_cast<unsigned long long>(steps), static_cast<unsigned long long>(steps_with_reads),
                  static_cast<unsigned long long>(bricks), static_cast<unsigned long long>(groups),
                  static_cast<unsigned long long>(j["loader_read_calls"].get<std::uint64_t>()),
                  static_cast<unsigned long long>(runs), j["groups_per_run"].get<double>(),
                  static_cast<unsigned long long>(longest), by_length[0] / g, by_length[1] / g, by_length[2] / g,
                  by_length[3] / g, by_length[4] / g, j["rounds_per_step"].get<double>(),
                  j["bytes_per_read_now"].get<double>(), j["bytes_per_read_if_runs_merged"].get<double>());
      std::fflush(stdout);
      out.push_back(j);
    }
  return out;
}

// The reads part over --read-stores: measureReads on each (bytes per pass the same for every brick
// size unless --read-groups fixes the groups), its table, the time-per-read model over them, and
// the chart.
Expected<json> measureReadStores(const StreamOptions& o, const BrickStore& main_store, const std::vector<ReadStoreSpec>& specs,
                                 const std::vector<ReadMode>& modes) {
  std::vector<json> stores;
  for (const ReadStoreSpec& spec : specs) {
    std::unique_ptr<BrickStore> own;
    if (spec.brick > 0) {
      VR_TRY(own, openOrGenerate(spec.path, spec.generator, spec.brick));
      if (own->layout().brickSize() != spec.brick)
        return makeError(spec.path.string() + " holds " + std::to_string(own->layout().brickSize()) + "^3 bricks, not " +
                         std::to_string(spec.brick) + "^3 (--read-stores); remove it to regenerate");
    }
    const BrickStore& st = own ? *own : main_store;
    ReadsOptions ro{.groups = readGroupsPerPass(o.read_groups, o.read_pass_mib, st.brickBytes()), .rounds = o.read_rounds,
                    .drop = o.drop_caches, .seed = o.read_seed, .modes = modes};
    std::printf("\nreads, %s (%s, %.2f GiB, %u^3 bricks of %zu KiB): %u random sibling groups per pass (%.1f MB), %u rounds, "
                "page cache dropped before each pass; load average %.2f:\n",
                spec.label.c_str(), st.path().c_str(), double(st.fileBytes()) / double(1ull << 30), st.layout().brickSize(),
                st.brickBytes() / 1024, ro.groups, double(ro.groups) * 8.0 * double(st.brickBytes()) / 1e6, ro.rounds,
                loadAverage());
    const double load_start = loadAverage();
    json r = measureReads(st, ro);
    for (const json& p : r["passes"])
      std::printf("  round %d %-40s %7llu reads of %7llu B %8.1f MB in %7.3f s: %8.1f MB/s, %.4f ms per read; page cache +%.1f MB%s%s\n",
                  p["round"].get<int>(), p["reads"].get<std::string>().c_str(),
                  static_cast<unsigned long long>(p["read_calls"].get<std::uint64_t>()),
                  static_cast<unsigned long long>(p["bytes_per_read"].get<std::uint64_t>()), p["mb"].get<double>(),
                  p["seconds"].get<double>(), p["mb_per_s"].get<double>(), p["ms_per_read"].get<double>(),
                  p["page_cache_mb_added"].get<double>(), p["page_cache_dropped"].get<bool>() ? "" : " (page cache NOT dropped)",
                  p["groups_read_before"].get<bool>() ? " (groups read before in this run)" : "");
    for (const json& m : r["summary"])
      std::printf("  median %-40s %8.1f MB/s (min %.1f, max %.1f), %.4f ms per read of %llu B; page cache +%.1f MB for %.1f MB asked\n",
                  m["reads"].get<std::string>().c_str(), m["mb_per_s_median"].get<double>(), m["mb_per_s_min"].get<double>(),
                  m["mb_per_s_max"].get<double>(), m["ms_per_read_median"].get<double>(),
                  static_cast<unsigned long long>(m["bytes_per_read"].get<std::uint64_t>()),
                  m["page_cache_mb_added_median"].get<double>(), m["mb_asked_per_pass"].get<double>());
    for (const auto& [key, x] : r["ratio_median"].items()) {
      std::printf("  %-46s median of the per-round ratios %.2fx (rounds:", key.c_str(), x["median"].get<double>());
      for (const json& v : x["per_round"]) std::printf(" %.2f", v.get<double>());
      std::printf(")\n");
    }
    if (r["reused_passes"].get<std::uint32_t>() > 0)
      std::printf("  NOTE: %u of the passes read groups read before in this run (the store has %zu groups of 8; fewer "
                  "--read-pass-mib or --read-rounds, or a larger store, avoid it): the host's cache may serve them\n",
                  r["reused_passes"].get<std::uint32_t>(), r["groups_in_store"].get<std::size_t>());
    stores.push_back({{"store", spec.label}, {"path", st.path().string()}, {"generator", spec.brick ? spec.generator : o.generator},
                      {"brick_size", st.layout().brickSize()}, {"brick_bytes", st.brickBytes()},
                      {"store_gib", double(st.fileBytes()) / double(1ull << 30)}, {"load_average_start", load_start},
                      {"load_average_end", loadAverage()}, {"reads", r}});
  }
  const json model = readTimeModel(stores, o.read_target);
  for (const auto& [io, m] : model.items())
    std::printf("  model, %s: %.4f ms per read + %.1f MB/s (from %zu medians; equal cost at %.0f B per read); grouping 8 "
                "reaches %.2gx for bricks up to %.0f B\n",
                io.c_str(), m["ms_per_request"].get<double>(), m["mb_per_s_transfer"].get<double>(), m["points"].get<std::size_t>(),
                m["bytes_at_equal_cost"].get<double>(), o.read_target, m["largest_brick_bytes_for_target"].get<double>());
  if (!o.read_chart.empty())
    writeReadsChart(stores, model, o.read_target, std::filesystem::path(o.out_dir) / "stream-reads", o.read_chart);
  return json{{"stores", stores}, {"model", model}, {"target", o.read_target}};
}

int runBench(const StreamOptions& o) {
  std::vector<std::uint32_t> budgets;  // checked before the store is opened or generated
  for (const std::string& r : o.reads) {
    auto b = parseReadBudget(r);
    if (!b) return fail("bench stream: --reads: " + b.error().message);
    budgets.push_back(*b);
  }
  if (budgets.empty()) return fail("bench stream: --reads: no read budget given (auto or a number)");
  std::vector<std::uint32_t> startups;
  for (const std::string& v : o.startup) {
    std::uint32_t n = 0;
    const auto [end, ec] = std::from_chars(v.data(), v.data() + v.size(), n);
    if (v == "N") n = o.bricks;
    else if (ec != std::errc() || end != v.data() + v.size())
      return fail("bench stream: --startup-bricks: \"" + v + "\" is not N or a number of bricks");
    startups.push_back(n);
  }
  if (startups.empty()) return fail("bench stream: --startup-bricks: nothing given (N or a number)");
  for (const std::string& v : o.cost_variants)
    if (v != "extended" && v != "lru" && v != "extended+flushed")
      return fail("bench stream: --cost-variants: unknown variant \"" + v + "\" (expected extended, lru, extended+flushed)");
  if (auto g = parsePriority(o.gpu_method); !g) return fail("bench stream: --gpu-method: " + g.error().message);
  std::vector<CutPriority> s_plus_methods;
  for (const std::string& v : o.s_plus_methods) {
    auto m = parsePriority(v);
    if (!m) return fail("bench stream: --s-plus-methods: " + m.error().message);
    s_plus_methods.push_back(*m);
  }
  if (s_plus_methods.empty()) return fail("bench stream: --s-plus-methods: no method given");
  for (const std::string& v : o.policies)
    if (v != "in-core" && v != "in-core+refuse" && v != "extended" && v != "extended+view" && v != "lru" &&
        v != "extended-single" && v != "extended-no-refused" && v != "extended-refused" && v != "extended+ahead" &&
        v != "extended+chains")
      return fail("bench stream: --policies: unknown policy \"" + v +
                  "\" (expected in-core, in-core+refuse, extended, extended+view, lru, extended-single, "
                  "extended-no-refused, extended-refused, extended+ahead, extended+chains)");
  if (o.lookahead.empty()) return fail("bench stream: --lookahead: no count given");
  if (o.cost_reads < 8) return fail("bench stream: --cost-reads " + std::to_string(o.cost_reads) + " is below one sibling group (8)");
  for (const std::string& p : o.parts)
    if (p != "paths" && p != "reads" && p != "cost" && p != "loader-groups" && p != "memory")
      return fail("bench stream: --parts: unknown part \"" + p + "\" (expected paths, reads, cost, loader-groups, memory)");
  auto read_specs = readStoreSpecs(o);
  if (!read_specs) return fail("bench stream: --read-stores: " + read_specs.error().message);
  auto read_modes = parseReadModes(o.read_modes);
  if (!read_modes) return fail("bench stream: --read-modes: " + read_modes.error().message);
  if (!(o.read_pass_mib > 0.0)) return fail("bench stream: --read-pass-mib must be above 0");
  const double load_start = loadAverage();
  // Memory first, before this process holds the store: each volume's child starts small.
  json memory = json::array();
  if (std::find(o.parts.begin(), o.parts.end(), "memory") != o.parts.end()) {
    if (!std::filesystem::exists(o.store))
      if (auto s = openOrGenerate(o.store, o.generator); !s) return fail(s.error().message);
    auto m = measureMemory({.store = o.store, .tf = scenesDir() + "/tf/angio.json",
                            .path = scenesDir() + "/paths/default.path", .gib = o.memory_gib, .bricks = o.bricks,
                            .uploads = o.uploads, .ram_bricks = o.ram_bricks, .reads = o.cost_reads,
                            .frames = o.memory_frames});
    if (!m) return fail(m.error().message);
    memory = std::move(m).value();
  }
  auto store = openOrGenerate(o.store, o.generator);
  if (!store) return fail(store.error().message);
  const BrickStore& st = **store;
  auto tf = TransferFunction::load(scenesDir() + "/tf/angio.json");
  if (!tf) return fail(tf.error().message);
  auto def = xr::loadHeadPath(scenesDir() + "/paths/default.path");
  if (!def) return fail(def.error().message);
  def->name = "default";
  xr::HeadPath fast = fastRoam(def->frames.size(), 30.0);
  fast.name = "fast-roam";
  std::error_code ec;
  std::filesystem::create_directories(o.out_dir, ec);
  {
    auto w = xr::HeadPathWriter::create(std::filesystem::path(o.out_dir) / "fast-roam.path",
                                        {.comment = "generated by volroam bench stream (fastRoam)"});
    if (w)
      for (const auto& f : fast.frames) (void)w->append(f);
  }
  const double store_gib = double(st.fileBytes()) / double(1ull << 30);
  const double cache_gib = double(o.ram_bricks) * double(st.brickBytes()) / double(1ull << 30);
  std::string budget_names;
  for (std::uint32_t b : budgets) budget_names += (budget_names.empty() ? "" : ", ") + readBudgetName(b);
  std::string s_plus_names;
  for (const std::string& m : o.s_plus_methods) s_plus_names += (s_plus_names.empty() ? "" : ", ") + m;
  std::printf("bench stream: %s, %.2f GiB on disk (%zu nodes, %u^3 samples per brick); N = %u, M = %u, N+ = %u (%.2f GiB), "
              "read budgets per frame: %s\nGPU cut: %s; S+: %s\nmachine: %s; load average (1 min) at the start: %.2f\n",
              o.store.c_str(), store_gib, st.layout().nodeCount(), st.layout().brickSize(), o.bricks, o.uploads,
              o.ram_bricks, cache_gib, budget_names.c_str(),
              (o.gpu_method + (o.gpu_skip_unaffordable ? " (skip unaffordable)" : "") +
               (o.gpu_no_chain_collapses ? " (no chain collapses)" : ""))
                  .c_str(),
              s_plus_names.c_str(),
              machineDescription().c_str(), load_start);

  json runs = json::array();
  std::vector<PathRun> chart_runs;
  std::printf("\n%-10s %-14s %-8s %-6s %-5s %6s %10s %10s %10s %16s %12s %12s %10s %10s %10s  %s\n", "path", "policy", "reads",
              "budget", "start", "frames", "miss share", "misses/fr", "reads/fr", "budget p5/50/95", "E mean", "E p95", "step max",
              "upd cpu ms", "read MB/s", "miss 1st/2nd half, MB read/page cache, lost-upload frames, fill frame, E cold/after, refused share");
  struct Config {
    const xr::HeadPath* path;
    CachePolicy policy;
    bool grouped, view;
    const char* name;  // for --policies
    std::uint32_t reads = 0;  // the read budget (0: auto)
    std::uint32_t startup = 0;  // BrickCacheOptions::startup_bricks
    bool incore = false;      // no cache (replayInCore)
    CutPriority s_plus = CutPriority::Improved;  // extended: S+'s priority
    std::string label;        // the policy as printed (with S+'s method when several are run)
    bool refused_first = true;  // extended: BrickCacheOptions::refused_first
    std::uint32_t lookahead = BrickCacheOptions{}.lookahead_splits;  // extended: lookahead_splits
    bool ahead_candidates = BrickCacheOptions{}.lookahead_candidates;  // extended: lookahead_candidates
  };
  auto part = [&](const char* name) { return std::find(o.parts.begin(), o.parts.end(), name) != o.parts.end(); };
  std::vector<Config> configs;
  for (const xr::HeadPath* p : {&*def, &fast}) {
    if (!part("paths")) break;
    if (std::find(o.paths.begin(), o.paths.end(), p->name) == o.paths.end()) continue;
    if (std::find(o.policies.begin(), o.policies.end(), "in-core") != o.policies.end())
      configs.push_back(Config{p, CachePolicy::ExtendedCut, true, false, "in-core", 0, 0, true, CutPriority::Improved, "in-core"});
    if (std::find(o.policies.begin(), o.policies.end(), "in-core+refuse") != o.policies.end())
      configs.push_back(Config{p, CachePolicy::ExtendedCut, true, false, "in-core+refuse", 0, 0, true, CutPriority::Improved,
                               "in-core+refuse"});
    for (std::uint32_t startup : startups)
    for (std::uint32_t reads : budgets)
      for (Config c : {Config{p, CachePolicy::ExtendedCut, true, false, "extended"},
                       Config{p, CachePolicy::ExtendedCut, true, true, "extended+view"},
                       Config{p, CachePolicy::Lru, true, false, "lru"},
                       Config{p, CachePolicy::ExtendedCut, false, false, "extended-single"},
                       Config{p, CachePolicy::ExtendedCut, true, false, "extended-no-refused", 0, 0, false,
                              CutPriority::Improved, "", false, 0},
                       Config{p, CachePolicy::ExtendedCut, true, false, "extended-refused", 0, 0, false,
                              CutPriority::Improved, "", true, 0},
                       Config{p, CachePolicy::ExtendedCut, true, false, "extended+ahead", 0, 0, false,
                              CutPriority::Improved, "", true, 0, true},
                       Config{p, CachePolicy::ExtendedCut, true, false, "extended+chains", 0, 0, false,
                              CutPriority::Improved, "", true, 0, false}})
        if (std::find(o.policies.begin(), o.policies.end(), c.name) != o.policies.end() &&
            (c.grouped || p == &*def || o.policies.size() == 1)) {
          c.reads = reads;
          c.startup = startup;
          c.label = c.name;
          if (c.policy == CachePolicy::Lru) {
            configs.push_back(c);
            continue;
          }
          const bool ahead = c.label == "extended+ahead" || c.label == "extended+chains";
          for (CutPriority m : s_plus_methods)
            for (std::uint32_t k : ahead ? o.lookahead : std::vector<std::uint32_t>{c.lookahead}) {
              c.s_plus = m;
              c.lookahead = k;
              c.label = c.name;
              if (s_plus_methods.size() > 1) c.label += ":" + std::string(priorityName(m));
              if (ahead && o.lookahead.size() > 1) c.label += ":" + std::to_string(k);
              configs.push_back(c);
            }
        }
  }
  // Repeats interleaved (every configuration once, then again), so load changes on the shared
  // machine spread over all of them; the summary takes medians per configuration.
  std::vector<std::vector<json>> per_config(configs.size());
  for (std::uint32_t rep = 0; rep < o.repeats; ++rep)
    for (std::size_t k = 0; k < configs.size(); ++k) {
      const Config& c = configs[k];
      const bool dropped = o.drop_caches && dropPageCache();
      auto r = replayPath(st, *tf, *c.path, c.policy, c.grouped, c.view, c.reads, c.startup, c.s_plus, c.label, o,
                          c.incore, c.label == "in-core+refuse" ? o.refuse_share : 0.0, c.refused_first, c.lookahead,
                          c.ahead_candidates);
      if (!r) return fail(r.error().message);
      json j = runJson(*r, o.frame_detail);
      j["page_cache_dropped"] = dropped;
      j["repeat"] = rep;
      std::printf("%-10s %-14s %-8s %-6s %-5u %6zu %10.3f %10.2f %10.2f %5.0f/%4.0f/%4.0f %12.6g %12.6g %10.3f %10.3f %10.1f  "
                  "%.3f/%.3f %.0f/%.0f %.3f %zu %.6g/%.6g %.3f\n",
                  r->path.c_str(), r->policy.c_str(), r->reads.c_str(), r->budget.c_str(), r->startup, r->frames,
                  j["miss_frame_share"].get<double>(), j["misses_per_frame"].get<double>(),
                  j["bricks_read_per_frame"].get<double>(), j["read_budget_p05"].get<double>(),
                  j["read_budget_p50"].get<double>(), j["read_budget_p95"].get<double>(), j["e_cut_mean"].get<double>(),
                  j["e_cut_p95"].get<double>(), j["render_step_ms_max"].get<double>(),
                  j["cache_update_cpu_ms_mean"].get<double>(), j["read_mb_per_s"].get<double>(),
                  j["miss_frame_share_first_half"].get<double>(), j["miss_frame_share_second_half"].get<double>(),
                  j["mb_read"].get<double>(), j["page_cache_mb_at_end"].get<double>(),
                  j["lost_upload_frame_share"].get<double>(), r->fill_frame, j["e_cut_mean_cold_start"].get<double>(),
                  j["e_cut_mean_after_cold_start"].get<double>(), j["refused_frame_share"].get<double>());
      std::printf("%-10s %-14s misses the frame's uploads could have taken: share %.3f, %.2f per frame\n", "", "",
                  j["affordable_miss_frame_share"].get<double>(), j["affordable_misses_per_frame"].get<double>());
      std::printf("%-10s %-14s GPU cut per frame: uploads %.2f, splits %.2f, collapses %.2f (chain %.2f); uploads "
                  "gone again within %u frames %.3f, nodes back within them %.2f per frame\n",
                  "", "", j["uploads_per_frame"].get<double>(), j["splits_per_frame"].get<double>(),
                  j["collapses_per_frame"].get<double>(), j["chain_collapses_per_frame"].get<double>(),
                  static_cast<unsigned>(kChurnFrames), j["short_lived_upload_share"].get<double>(),
                  j["reentries_per_frame"].get<double>());
      std::fflush(stdout);
      runs.push_back(j);
      per_config[k].push_back(j);
      if (c.grouped && rep == 0 && (c.incore || c.reads == budgets.front())) chart_runs.push_back(std::move(r).value());
    }
  json medians = json::array();
  if (!configs.empty()) std::printf("\nmedians over %u repeats:\n", o.repeats);
  for (std::size_t k = 0; k < configs.size(); ++k) {
    json m = {{"path", per_config[k][0]["path"]}, {"policy", per_config[k][0]["policy"]},
              {"s_plus_method", per_config[k][0]["s_plus_method"]},
              {"reads", per_config[k][0]["reads"]}, {"read_budget", per_config[k][0]["read_budget"]},
              {"startup_bricks_option", per_config[k][0]["startup_bricks_option"]},
              {"repeats", o.repeats}};
    for (const char* key : {"miss_frame_share", "affordable_miss_frame_share", "miss_frame_share_first_half", "miss_frame_share_second_half",
                            "misses_per_frame", "refused_frame_share", "refused_per_frame", "bricks_read_per_frame",
                            "read_budget_mean", "read_budget_p05", "read_budget_p50", "read_budget_p95", "read_ms_per_brick_p50", "e_cut_mean", "e_cut_p95",
                            "stall_ms_max", "render_step_ms_max", "cache_update_ms_mean", "cache_update_cpu_ms_mean",
                            "read_mb_per_s", "mb_read", "page_cache_mb_at_end", "rss_mib_at_end",
                            "lost_upload_frame_share", "uploads_short_per_frame", "fill_frame", "e_cut_mean_cold_start",
                            "e_cut_mean_after_cold_start", "startup_bricks_read", "startup_read_ms"}) {
      std::vector<double> v;
      for (const json& j : per_config[k]) v.push_back(j[key].get<double>());
      m[key] = percentile(v, 0.5);
      const std::string name = key;
      if (name == "miss_frame_share" || name == "affordable_miss_frame_share" || name == "refused_frame_share" || name == "lost_upload_frame_share" || name.rfind("e_cut_mean", 0) == 0 ||
          name == "e_cut_p95" || name == "startup_read_ms")
        m[name + "_per_repeat"] = v;
    }
    std::printf("%-10s %-14s %-8s budget %-5s start %u (%.0f bricks, %.0f ms) miss share %.3f (first half %.3f, second %.3f; affordable %.3f), misses/fr %.2f, reads/fr "
                "%.2f, budget mean %.1f (p5 %.0f, p50 %.0f, p95 %.0f; %.3f ms per brick), E mean %.6g p95 %.6g, stall max "
                "%.3f ms, read %.0f MB, page cache %.0f MB; lost-upload frames %.3f, E cold start %.6g after %.6g\n",
                m["path"].get<std::string>().c_str(), m["policy"].get<std::string>().c_str(),
                m["reads"].get<std::string>().c_str(), m["read_budget"].get<std::string>().c_str(),
                m["startup_bricks_option"].get<std::uint32_t>(), m["startup_bricks_read"].get<double>(),
                m["startup_read_ms"].get<double>(), m["miss_frame_share"].get<double>(), m["miss_frame_share_first_half"].get<double>(),
                m["miss_frame_share_second_half"].get<double>(), m["affordable_miss_frame_share"].get<double>(),
                m["misses_per_frame"].get<double>(), m["bricks_read_per_frame"].get<double>(),
                m["read_budget_mean"].get<double>(),
                m["read_budget_p05"].get<double>(), m["read_budget_p50"].get<double>(), m["read_budget_p95"].get<double>(),
                m["read_ms_per_brick_p50"].get<double>(), m["e_cut_mean"].get<double>(), m["e_cut_p95"].get<double>(),
                m["stall_ms_max"].get<double>(), m["mb_read"].get<double>(), m["page_cache_mb_at_end"].get<double>(),
                m["lost_upload_frame_share"].get<double>(), m["e_cut_mean_cold_start"].get<double>(),
                m["e_cut_mean_after_cold_start"].get<double>());
    medians.push_back(m);
  }

  json reads = json::object();
  if (part("reads")) {
    auto r = measureReadStores(o, st, *read_specs, *read_modes);
    if (!r) return fail(r.error().message);
    reads = std::move(r).value();
  }

  json loader_groups = json::array();
  if (part("loader-groups")) {
    std::printf("\nthe loader's sibling groups per step and the runs of them back to back on disk (lockstep replays, "
                "read budget %s, start-up %u bricks):\n", readBudgetName(budgets.front()).c_str(), startups.front());
    std::vector<const xr::HeadPath*> ps;
    for (const xr::HeadPath* p : {&*def, &fast})
      if (std::find(o.paths.begin(), o.paths.end(), p->name) != o.paths.end()) ps.push_back(p);
    auto g = measureLoaderGroups(st, *tf, ps, o, budgets.front(), startups.front(), s_plus_methods.front());
    if (!g) return fail(g.error().message);
    loader_groups = std::move(g).value();
  }

  if (part("cost"))
    std::printf("\ncache update CPU cost per frame against volume size (virtual trees, SYNTHETIC D, default path):\n");
  const json cost = part("cost") ? measureCostCurve(*def, o) : json::array();
  for (const json& c : cost)
    std::printf("  %6.2f GiB (%5u^3, %8zu nodes, %d levels) %-16s cache update CPU ms median %.4f (min of the replays' "
                "medians %.4f, over the first size paired %.2fx) mean %.4f p95 %.4f, wall median %.4f; S+ operations "
                "per step %.1f in %.2f rounds, S+ %.0f bricks (per step %.0f, splittable %.0f, keys refined %.1f, C+ %.0f); GPU cut "
                "update ms median CPU %.4f wall %.4f\n",
                c["volume_gib"].get<double>(), c["edge"].get<std::uint32_t>(), c["nodes"].get<std::size_t>(),
                c["levels"].get<int>(), c["policy"].get<std::string>().c_str(), c["cache_update_cpu_ms_median"].get<double>(),
                c["cache_update_cpu_ms_min_of_medians"].get<double>(),
                c["cache_update_cpu_over_first_size_paired_median"].get<double>(),
                c["cache_update_cpu_ms_mean"].get<double>(), c["cache_update_cpu_ms_p95"].get<double>(),
                c["cache_update_ms_median"].get<double>(), c["s_plus_operations_per_step"].get<double>(),
                c["s_plus_rounds_per_step"].get<double>(), c["s_plus_bricks_at_end"].get<double>(), c["s_plus_bricks_per_step"].get<double>(),
                c["s_plus_splittable_per_step"].get<double>(), c["s_plus_refinements_per_step"].get<double>(),
                c["c_plus_per_step"].get<double>(), c["gpu_cut_update_cpu_ms_median"].get<double>(),
                c["gpu_cut_update_ms_median"].get<double>());
  // Flatness per variant: largest over smallest across the sizes (issue 7's target: within 1.2x).
  for (const json& c : cost) {
    if (c["volume_gib"] != cost.front()["volume_gib"]) continue;
    double lo[2] = {1e300, 1e300}, hi[2] = {0, 0};
    for (const json& d : cost)
      if (d["policy"] == c["policy"]) {
        const double v[2] = {d["cache_update_cpu_ms_median"].get<double>(), d["cache_update_cpu_ms_min_of_medians"].get<double>()};
        for (int i = 0; i < 2; ++i) lo[i] = std::min(lo[i], v[i]), hi[i] = std::max(hi[i], v[i]);
      }
    std::printf("  %-16s largest / smallest over the sizes: %.2fx (medians), %.2fx (min of medians)\n",
                c["policy"].get<std::string>().c_str(), lo[0] > 0 ? hi[0] / lo[0] : 0.0, lo[1] > 0 ? hi[1] / lo[1] : 0.0);
  }

  // Per frame of the grouped runs (the chart's data): E(cut), misses, read budget, demand, uploads.
  const std::filesystem::path dat = std::filesystem::path(o.out_dir) / "stream.dat";
  {
    std::ofstream f(dat);
    std::size_t n = 0;
    for (const PathRun& r : chart_runs) n = std::max(n, r.frames);
    for (std::size_t i = 0; i < n; ++i) {
      f << i;
      for (const PathRun& r : chart_runs)
        if (i < r.frames)
          f << ' ' << r.error[i] << ' ' << r.miss_per_frame[i] << ' ' << r.read_budget[i] << ' ' << r.demand[i] << ' '
            << r.upload_count[i];
        else f << " NaN NaN NaN NaN NaN";
      f << '\n';
    }
  }
  std::vector<std::string> titles;
  for (const PathRun& r : chart_runs) titles.push_back(r.path + " " + r.policy + " reads " + r.budget);
  // The trade-off panel's data: per path, each cached run's miss share and its mean E(cut) in % above
  // the path's in-core run (no in-core run: above the path's lowest mean), labelled by its policy.
  const std::filesystem::path tradeoff = std::filesystem::path(o.out_dir) / "stream-tradeoff.dat";
  bool have_incore = true;
  {
    std::ofstream f(tradeoff);
    for (const std::string& p : o.paths) {
      double incore = -1.0, lowest = 1e300;
      for (const json& r : runs)
        if (r["path"] == p) {
          if (r["policy"] == "in-core") incore = r["e_cut_mean"].get<double>();
          lowest = std::min(lowest, r["e_cut_mean"].get<double>());
        }
      have_incore = have_incore && incore > 0.0;
      const double ref = incore > 0.0 ? incore : lowest;
      f << "# " << p << ": miss share, mean E(cut) above " << (incore > 0.0 ? "in-core" : "the lowest") << " (%), policy\n";
      for (const json& r : runs)
        if (r["path"] == p && r["policy"] != "in-core")
          f << r["miss_frame_share"].get<double>() << ' ' << 100.0 * (r["e_cut_mean"].get<double>() / ref - 1.0) << " \""
            << r["policy"].get<std::string>() << "\"\n";
      f << "\n\n";
    }
  }
  if (!o.chart.empty())
    writeChart(dat, o.chart, titles, tradeoff, o.paths, have_incore ? "in-core" : "the path's lowest run");

  if (!o.json_path.empty()) {
    const json j = {{"machine", machineDescription()}, {"command", commandLine()}, {"store", o.store},
                    {"generator", o.generator}, {"store_gib", store_gib}, {"nodes", st.layout().nodeCount()},
                    {"brick_bytes", st.brickBytes()}, {"budget_bricks", o.bricks}, {"budget_uploads", o.uploads},
                    {"ram_bricks", o.ram_bricks}, {"ram_cache_gib", cache_gib}, {"read_budgets", o.reads},
                    {"cost_read_budget", o.cost_reads}, {"load_average_start", load_start},
                    {"load_average_end", loadAverage()},
                    {"runs", runs}, {"run_medians", medians}, {"readahead", o.readahead}, {"io", o.io}, {"gpu_method", o.gpu_method},
                    {"s_plus_methods", o.s_plus_methods}, {"gpu_skip_unaffordable", o.gpu_skip_unaffordable},
                    {"gpu_no_chain_collapses", o.gpu_no_chain_collapses}, {"pi_lead_frames", o.pi_lead}, {"read_throughput", reads},
                    {"loader_groups", loader_groups}, {"cache_update_cost", cost},
                    {"memory", memory}, {"memory_frames", o.memory_frames}};
    if (auto s = writeJsonAtomically(o.json_path, j); !s) return fail(s.error().message);
    std::printf("wrote %s\n", o.json_path.c_str());
  }
  return 0;
}

const BenchRegistrar reg("stream", [](CLI::App& bench, int& exit_code) {
  auto o = std::make_shared<StreamOptions>();
  CLI::App* cmd = bench.add_subcommand("stream", "Out-of-core streaming: extended cut vs LRU, grouped reads, cache update cost (no GPU)");
  cmd->add_option("--json", o->json_path, "Write the results as JSON");
  cmd->add_option("--store", o->store, "Brick store to stream from (generated from --generator when missing)")->capture_default_str();
  cmd->add_option("--generator", o->generator, "Procedural volume for a missing store")->capture_default_str();
  cmd->add_option("--out-dir", o->out_dir, "Folder for the generated fast-roam path and the chart data")->capture_default_str();
  cmd->add_option("--chart", o->chart, "Chart PNG (empty: none)")->capture_default_str();
  cmd->add_option("--ram-bricks", o->ram_bricks, "N+: bricks the RAM cache holds")->capture_default_str();
  cmd->add_option("--reads", o->reads,
                  "Read budgets of the path runs, each auto (from the loader's measured read time per brick and the "
                  "frame period, as --stream-reads auto) or a fixed number of bricks per frame; a list runs each")
      ->delimiter(',')
      ->capture_default_str();
  cmd->add_option("--cost-reads", o->cost_reads, "Fixed read budget of the cost curve (a store-less cache reads in no time)")
      ->capture_default_str();
  cmd->add_option("--bricks", o->bricks, "N: bricks of the GPU cut")->capture_default_str();
  cmd->add_option("--uploads", o->uploads, "M: uploads per frame")->capture_default_str();
  cmd->add_option("--parts", o->parts,
                  "What to measure: paths, reads, cost, loader-groups (the loader's sibling groups per step and the runs "
                  "of them back to back on disk: lockstep replays of --paths on --store with the first of --reads and "
                  "--startup-bricks; not in the default), memory (a streaming session's RSS per stage and its "
                  "structures' bytes per node, for --store and virtual volumes of --memory-gib, each in a child "
                  "process; not in the default)")->delimiter(',')->capture_default_str();
  cmd->add_option("--memory-gib", o->memory_gib,
                  "The memory part's virtual volumes (GiB of 16-bit voxels, 32^3 bricks; the largest needs several GiB "
                  "of RAM for its metadata)")->delimiter(',')->capture_default_str();
  cmd->add_option("--memory-frames", o->memory_frames,
                  "The memory part: frames of the default path replayed per volume (lockstep, --cost-reads per frame; 0: all)")
      ->capture_default_str();
  cmd->add_option("--paths", o->paths, "Head paths to replay: default, fast-roam")->delimiter(',')->capture_default_str();
  cmd->add_option("--policies", o->policies,
                  "Runs per path: in-core (no cache: every brick available), extended, extended+view, lru, "
                  "extended-single (single-brick reads; default path only unless it is the only one), extended-no-refused "
                  "(a control: S+'s update alone, without first splitting the GPU cut's refused splits, no lookahead), "
                  "extended-refused (the refused splits first, no lookahead), extended+ahead (the refused splits first, "
                  "then the lookahead of --lookahead candidates and their chain children), extended+chains (the "
                  "refused splits first, then only the chain children of the lookahead's candidates), in-core+refuse (a control: no cache, --refuse-share of "
                  "the GPU cut's splits refused at random); extended is the cache's defaults, as run --stream")
      ->delimiter(',')
      ->capture_default_str();
  cmd->add_option("--lookahead", o->lookahead,
                  "Policies extended+ahead, extended+chains: the GPU cut's best split candidates after each frame whose children the "
                  "loader reads ahead (BrickCacheOptions::lookahead_splits); a list runs each")
      ->delimiter(',')
      ->check(CLI::Range(1u, 4096u))
      ->capture_default_str();
  cmd->add_option("--frames", o->frames, "Replay at most this many frames per path, and in the cost curve (0: all)")->capture_default_str();
  cmd->add_option("--startup-bricks", o->startup,
                  "The cache's start-up read before the first frame: whole levels below the root within this many "
                  "bricks (N: --bricks, as run --stream; 0: the root only); a list runs each")
      ->delimiter(',')
      ->capture_default_str();
  cmd->add_option("--frame-detail", o->frame_detail,
                  "Per-frame data of each path run's first this many frames in the JSON (E(cut), misses, demand, "
                  "uploads, cut size, read budget, loader lag, bricks read) and the loader's steps over them (0: none)")
      ->capture_default_str();
  cmd->add_option("--read-groups", o->read_groups,
                  "Sibling groups read per pass of the read-throughput test (0: as many as --read-pass-mib holds, "
                  "so every brick size reads the same bytes per pass)")
      ->capture_default_str();
  cmd->add_option("--read-pass-mib", o->read_pass_mib,
                  "MiB read per pass of the read-throughput test when --read-groups is 0 (200: 400 groups of 32^3 bricks)")
      ->capture_default_str();
  cmd->add_option("--read-stores", o->read_stores,
                  "Stores of the read-throughput test, each side by side: store (--store) or a brick edge (e.g. 16, 32, "
                  "64: a store of that brick size from --read-generator in --read-store-dir, generated once)")
      ->delimiter(',')
      ->capture_default_str();
  cmd->add_option("--read-generator", o->read_generator,
                  "Procedural volume of the --read-stores given as brick edges")
      ->capture_default_str();
  cmd->add_option("--read-store-dir", o->read_store_dir,
                  "Folder of the --read-stores given as brick edges (stream-reads-GENERATOR-bEDGE.vrs)")
      ->capture_default_str();
  cmd->add_option("--read-modes", o->read_modes,
                  "Read modes of the read-throughput test: " + readModeKeys() +
                      " (single: one read per brick; grouped: one per sibling group; -direct: O_DIRECT, else buffered; "
                      "single-readahead: with the kernel's readahead, the OS default; descending: a control)")
      ->delimiter(',')
      ->capture_default_str();
  cmd->add_option("--read-chart", o->read_chart,
                  "Chart PNG of the read-throughput test: ms per read and MB/s against bytes per read, grouped over "
                  "single per brick size (empty: none)")
      ->capture_default_str();
  cmd->add_option("--read-target", o->read_target,
                  "Grouped over single that the model and the chart are compared with (issue 7: 2.5)")
      ->check(CLI::Range(1.01, 7.99))
      ->capture_default_str();
  cmd->add_option("--repeats", o->repeats, "Replays of every path and policy (interleaved; the summary takes medians)")->capture_default_str();
  cmd->add_option("--cost-repeats", o->cost_repeats, "Replays per volume size of the cost curve (sizes interleaved)")->capture_default_str();
  cmd->add_option("--cost-flush-mib", o->cost_flush_mib,
                  "Cost curve: also time the extended cut with this many MiB written before each frame (CPU caches "
                  "cold; 0: not)")
      ->capture_default_str();
  cmd->add_option("--cost-variants", o->cost_variants,
                  "Cost curve runs: extended, lru, extended+flushed (CPU caches cold, --cost-flush-mib)")
      ->delimiter(',')
      ->capture_default_str();
  cmd->add_option("--read-rounds", o->read_rounds, "Rounds of the read-throughput test (each reads every mode once)")->capture_default_str();
  cmd->add_option("--cost-gib", o->cost_gib, "Virtual volume sizes (GiB of 16-bit voxels) for the cost curve")->delimiter(',')->capture_default_str();
  cmd->add_flag("--readahead", o->readahead,
                "Replay with the kernel's readahead on the store (the OS default; the cache turns it off)");
  cmd->add_option("--pi-lead", o->pi_lead,
                  "Extended: score S+ with the PI extrapolated this many frames ahead along its last frame's motion "
                  "(0: the frame's own PI; the default is the cache's, as run --stream)")
      ->check(CLI::Range(0.0, 60.0))
      ->capture_default_str();
  cmd->add_option("--gpu-method", o->gpu_method,
                  "The GPU cut's priority (naive, improved, improved-net, improved-upload, ours, lagrangian); the "
                  "default is the renderer's, as run and replay")
      ->capture_default_str();
  cmd->add_option("--s-plus-methods", o->s_plus_methods,
                  "S+'s priorities (as --gpu-method); the default is the cache's, as run --stream; a list runs the "
                  "extended policies once per method")
      ->delimiter(',')
      ->capture_default_str();
  cmd->add_flag("--gpu-skip-unaffordable", o->gpu_skip_unaffordable,
                "A control: the GPU cut sets a split that does not fit the frame's uploads aside and tries the next one "
                "(as it does with a split the cache refuses) instead of ending the frame; changes only --gpu-method "
                "naive, improved, improved-net and improved-upload (ours and lagrangian already do); S+ unchanged");
  cmd->add_flag("--gpu-no-chain-collapses", o->gpu_no_chain_collapses,
                "A control: the GPU cut's lagrangian plan without chain collapses (CutUpdateOptions::chain_collapses "
                "off: split single-child chains are never collapsed again, the plan before 2026-12-21 19:00)");
  cmd->add_option("--refuse-share", o->refuse_share,
                  "Policy in-core+refuse: the probability that the GPU cut's may_split refuses a split (per node and "
                  "frame)")
      ->check(CLI::Range(0.0, 1.0))
      ->capture_default_str();
  cmd->add_option("--read-seed", o->read_seed,
                  "Seed of the read-throughput test's random sibling groups (another seed reads other groups: the "
                  "virtual disk's host caches what was read before)")
      ->capture_default_str();
  cmd->add_option("--io", o->io,
                  "How the path runs' loader reads the store: direct (O_DIRECT) or buffered (page cache); as --stream-io")
      ->check(CLI::IsMember({"buffered", "direct"}))
      ->capture_default_str();
  cmd->add_flag("!--no-drop-caches", o->drop_caches, "Do not drop the page cache before each run");
  cmd->callback([o, &exit_code] { exit_code = runBench(*o); });
});

}  // namespace
}  // namespace volroam::app
