#include "app/bench_stream_memory.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <memory>

#include "app/bench_util.h"
#include "renderer/cut_session.h"
#include "volume/brick_cache.h"
#include "volume/brick_store.h"
#include "volume/cut_tree.h"
#include "volume/cut_update.h"
#include "xr/head_path.h"

namespace volroam::app {
namespace {

using nlohmann::json;

// A line of /proc/self/status in KiB (VmRSS: resident now, VmHWM: the peak); 0 when unreadable.
double statusKiB(const char* key) {
  std::ifstream in("/proc/self/status");
  const std::string k = std::string(key) + ":";
  for (std::string line; std::getline(in, line);)
    if (line.rfind(k, 0) == 0) return std::stod(line.substr(k.size()));
  return 0.0;
}

// A tree's arrays; with `of`, t is a residency view of it, sharing its topology and NodeData and
// holding its own residency (CutTree::residencyView, as BrickCache builds its tree).
void addTree(json& s, const std::string& who, const CutTree& t, const CutTree* of = nullptr) {
  const CutTree::MemoryUse m = t.memoryUse();
  const bool topo_shared = of && t.sharesTopology(*of), data_shared = of && t.sharesData(*of);
  const char* topo = topo_shared ? "shared with the GPU cut tree" : "capacity";
  s.push_back({{"name", who + ": boxes and topology (Hot)"}, {"bytes", topo_shared ? 0 : m.hot}, {"source", topo}});
  s.push_back({{"name", who + ": D, diag, flags (NodeData)"}, {"bytes", data_shared ? 0 : m.data},
               {"source", data_shared ? "shared with the GPU cut tree" : "capacity"}});
  s.push_back({{"name", who + ": parent"}, {"bytes", topo_shared ? 0 : m.parent}, {"source", topo}});
  if (t.isResidencyView())
    s.push_back({{"name", who + ": residency"}, {"bytes", m.view_residency}, {"source", "capacity"}});
}

// The child's work: one streaming session's structures (as bench stream's path runs and
// `replay --stream extended` build them: the store, the GPU cut's tree and updater, the cache with
// its own tree and S+), then a lockstep replay of the path. gib < 0: the real store.
json childRun(const MemoryBenchOptions& o, double gib) {
  json j;
  const double r0 = statusKiB("VmRSS");
  std::unique_ptr<BrickStore> store;
  OctreeLayout own;
  if (gib < 0) {
    auto s = BrickStore::open(o.store);
    if (!s) return {{"error", s.error().message}};
    store = std::move(s).value();
  } else {
    const auto edge = static_cast<std::uint32_t>(std::cbrt(gib * double(1ull << 30) / 2.0));
    auto l = OctreeLayout::create({edge, edge, edge}, kDefaultBrickSize);
    if (!l) return {{"error", l.error().message}};
    own = std::move(l).value();
  }
  const OctreeLayout& layout = store ? store->layout() : own;
  const std::size_t k = layout.nodeCount();
  const double r1 = statusKiB("VmRSS");
  CutTree tree;
  if (store) {
    auto tf = TransferFunction::load(o.tf);
    if (!tf) return {{"error", tf.error().message}};
    tree = CutTree::fromLayout(layout, store->distortions(*tf), store->transparency(*tf));
  } else {
    SyntheticField f = syntheticField(layout, 11);
    tree = CutTree::fromLayout(layout, std::move(f.distortion), std::move(f.transparent));
  }
  CutUpdater gpu(tree, rendererCutOptions());
  const double r2 = statusKiB("VmRSS");
  BrickCacheOptions co;
  co.capacity = o.ram_bricks;
  co.reads_per_frame = o.reads;
  co.gpu_uploads = o.uploads;
  co.startup_bricks = o.bricks;
  co.lockstep = true;
  auto cache = BrickCache::create(store.get(), tree, co);
  if (!cache) return {{"error", cache.error().message}};
  const double r3 = statusKiB("VmRSS");
  // As the frame loop does once its cut is built: D is known, the packed histograms go.
  const std::size_t histograms_at_open = store ? store->histogramBytes() : 0;
  if (store) store->releaseHistograms();
  gpu.setHooks((*cache)->renderHooks());
  auto path = xr::loadHeadPath(o.path);
  if (!path) return {{"error", path.error().message}};
  VolumeInfo info = store ? store->info() : VolumeInfo{};
  if (!store) info.dims = layout.dims();
  const std::size_t frames = o.frames > 0 ? std::min<std::size_t>(o.frames, path->frames.size()) : path->frames.size();
  for (std::size_t n = 0; n < frames; ++n) {
    const xr::HeadPathFrame& f = path->frames[n];
    const Importance imp{pointOfInterest({f.head.position, f.head.orientation}, info), 1.0, {}};
    (*cache)->beginFrame(imp);
    const CutDelta d = gpu.update(imp, {o.bricks, o.uploads});
    (*cache)->endFrame(gpu, d);
  }
  (*cache)->waitIdle();
  const double r4 = statusKiB("VmRSS");

  const std::size_t brick_bytes = store ? store->brickBytes() : sizeof(Scalar);
  const std::size_t pool = std::size_t(std::min<std::uint64_t>(o.ram_bricks, k)) * brick_bytes;
  // The updaters' per-node state (NodeState pages held near S and S+, after the replay) and their
  // queues' handle arrays (cut positions, C slots: O(|S|) and O(|S+|)), by capacity.
  const CutUpdater::MemoryUse gpu_mem = gpu.memoryUse(), plus_mem = (*cache)->extendedUpdaterMemory();
  const std::size_t gpu_handles = gpu_mem.queue_handles, plus_handles = plus_mem.queue_handles;
  // BrickCache keeps a residency view of the tree (CutTree::residencyView, as here): its own bytes
  // are what it does not share.
  const CutTree view = tree.residencyView();
  const CutTree::MemoryUse vm = view.memoryUse();
  const std::size_t tree_bytes = vm.total() - (view.sharesTopology(tree) ? vm.topology() : 0) -
                                 (view.sharesData(tree) ? vm.data : 0);
  json s = json::array();
  s.push_back({{"name", "octree layout (node records)"}, {"bytes", layout.memoryBytes()}, {"source", "capacity"}});
  if (store) {
    s.push_back({{"name", "store node table (in RAM)"}, {"bytes", store->nodeTableBytes()}, {"source", "capacity"}});
    s.push_back({{"name", "store histograms (packed; released once D is computed)"}, {"bytes", store->histogramBytes()},
                 {"source", "capacity"}});
  }
  addTree(s, "GPU cut tree", tree);
  s.push_back({{"name", "GPU cut updater: NodeState"}, {"bytes", gpu_mem.node_state}, {"source", "capacity (pages held)"}});
  s.push_back({{"name", "GPU cut updater: queue handles"}, {"bytes", gpu_handles}, {"source", "capacity (O(N))"}});
  addTree(s, "cache's tree (residency view)", view, &tree);
  s.push_back({{"name", "S+ updater: NodeState"}, {"bytes", plus_mem.node_state}, {"source", "capacity (pages held)"}});
  s.push_back({{"name", "S+ updater: queue handles"}, {"bytes", plus_handles}, {"source", "capacity (O(N+))"}});
  // BrickCache's own per-node arrays (atomics and flags) are private: measured from the RSS its
  // creation added beyond its tree view, S+'s updater and the brick pool (measureMemory).
  // (S+'s updater is read after the replay, when the loader is idle; its pages then may differ from
  // those at creation by the few the replay moved.)
  j["cache_residual_bytes"] = std::max(0.0, (r3 - r2) * 1024.0 - double(tree_bytes + plus_mem.node_state + plus_handles + pool));
  j["node_state_pages"] = {{"gpu", gpu_mem.node_state_pages}, {"s_plus", plus_mem.node_state_pages},
                           {"of", (k + PagedArray<CutUpdater::NodeState>::kPageSize - 1) / PagedArray<CutUpdater::NodeState>::kPageSize},
                           {"page_bytes", gpu_mem.node_state_page_bytes}};
  j["structures"] = s;
  j["histogram_bytes_at_open"] = histograms_at_open;  // held from open() until the release
  j["brick_pool_bytes"] = pool;
  j["brick_bytes"] = brick_bytes;
  j["nodes"] = k;
  j["levels"] = layout.levelCount();
  j["dims"] = {layout.dims().x, layout.dims().y, layout.dims().z};
  j["frames"] = frames;
  j["s_plus_bricks"] = (*cache)->extendedCut().size();
  j["rss_kib"] = {{"start", r0}, {"store_or_layout", r1}, {"gpu_cut", r2}, {"cache", r3}, {"after_replay", r4}};
  j["vm_hwm_kib"] = statusKiB("VmHWM");
  return j;
}

// Runs childRun in a child process (runInChild), so that its peak RSS is its own.
Expected<json> runChild(const MemoryBenchOptions& o, double gib) {
  VR_TRY(ChildResult child, runInChild([&] { return childRun(o, gib); }));
  json j = std::move(child.json);
  // The kernel's RSS counters are per-CPU: ru_maxrss (its high-water mark at exit) was 12-108 KiB
  // below the VmRSS the child read after the replay (kernel 6.18), while VmHWM, read next, is at
  // least the exact RSS then; the peak is the larger of the two.
  j["ru_maxrss_kib"] = double(child.usage.ru_maxrss);
  j["peak_rss_kib"] = std::max(double(child.usage.ru_maxrss), j.value("vm_hwm_kib", 0.0));
  return j;
}

}  // namespace

Expected<json> measureMemory(const MemoryBenchOptions& o) {
  std::vector<double> volumes;
  if (!o.store.empty()) volumes.push_back(-1.0);
  volumes.insert(volumes.end(), o.gib.begin(), o.gib.end());
  json out = json::array();
  double hist_per_node = -1.0, table_per_node = -1.0;  // the real store's, for the virtual volumes
  std::size_t real_brick_bytes = std::size_t(kDefaultBrickSize) * kDefaultBrickSize * kDefaultBrickSize * sizeof(Scalar);
  std::printf("\nmemory of a streaming session against volume size (each volume in a child process; N = %u, M = %u, "
              "N+ = %u, %u frames of the path, lockstep, %u reads per frame):\n",
              o.bricks, o.uploads, o.ram_bricks, o.frames, o.reads);
  std::vector<json> runs;
  for (double gib : volumes) {
    auto j = runChild(o, gib);
    if (!j)
      return makeError("bench stream: memory: " + std::string(gib < 0 ? o.store : std::to_string(gib) + " GiB virtual") +
                       ": " + j.error().message);
    runs.push_back(std::move(j).value());
  }
  // The cache's residual (its RSS growth beyond its tree view, S+'s NodeState and the pool) holds
  // per-node arrays and a constant (S+'s per-position arrays, the loader's stack, the allocator):
  // its bytes per node are the least-squares slope over the volumes; one volume: residual / nodes.
  double sn = 0, sr = 0, snn = 0, snr = 0;
  for (const json& j : runs) {
    const double n = j["nodes"].get<double>(), r = j["cache_residual_bytes"].get<double>();
    sn += n, sr += r, snn += n * n, snr += n * r;
  }
  const double m = double(runs.size()), var = snn - sn * sn / m;
  const double slope = runs.size() > 1 && var > 0 ? std::max(0.0, (snr - sn * sr / m) / var)
                                                  : (runs.empty() ? 0.0 : sr / std::max(sn, 1.0));
  for (std::size_t i = 0; i < runs.size(); ++i) {
    json& j = runs[i];
    const double gib = volumes[i];
    const double nodes = j["nodes"].get<double>();
    j["structures"].push_back({{"name", "brick cache per-node arrays"}, {"bytes", std::uint64_t(slope * nodes)},
                               {"source", runs.size() > 1 ? "measured (slope over the volumes)" : "measured residual"}});
    j["volume"] = gib < 0 ? "store" : "virtual";
    j["volume_gib"] = gib < 0 ? nullptr : json(gib);
    // What a virtual volume's child does not hold, accounted: a store's node table and histograms
    // (at the real store's bytes per node: extrapolated) and the brick pool at the store's brick size.
    if (gib >= 0) {
      const double table = table_per_node >= 0 ? table_per_node : double(sizeof(StoreNodeRecord));
      j["structures"].push_back({{"name", "store node table (in RAM)"}, {"bytes", std::uint64_t(table * nodes)},
                                 {"source", "accounted (not held)"}});
      if (hist_per_node >= 0)
        j["structures"].push_back({{"name", "store histograms (packed; released once D is computed)"},
                                   {"bytes", std::uint64_t(hist_per_node * nodes)},
                                   {"source", "extrapolated (not held: the store's bytes per node)"}});
    }
    double per_node_bytes = 0, held = j["brick_pool_bytes"].get<double>();
    for (json& s : j["structures"]) {
      const std::string name = s["name"], source = s["source"];
      const double bytes = s["bytes"].get<double>();
      if (gib < 0 && name.rfind("store node table", 0) == 0) table_per_node = bytes / nodes;
      if (gib < 0 && name.rfind("store histograms", 0) == 0) hist_per_node = bytes / nodes;
      s["bytes_per_node"] = bytes / nodes;
      per_node_bytes += bytes;
      if (source.rfind("capacity", 0) == 0 || source.rfind("measured", 0) == 0) held += bytes;
    }
    if (gib < 0) real_brick_bytes = j["brick_bytes"].get<std::size_t>();
    const double pool = gib < 0 ? j["brick_pool_bytes"].get<double>() : std::min<double>(o.ram_bricks, nodes) * double(real_brick_bytes);
    const json& r = j["rss_kib"];
    const double measured = (r["after_replay"].get<double>() - r["start"].get<double>()) * 1024.0;
    j["brick_pool_bytes_accounted"] = pool;  // at the real store's brick size
    j["per_node_total_bytes"] = per_node_bytes;     // every per-node structure, held or accounted
    j["bytes_per_node"] = per_node_bytes / nodes;
    j["accounted_held_bytes"] = held;               // what the child holds, by capacity (pool included)
    j["measured_growth_bytes"] = measured;          // its RSS after the replay minus at its start
    j["constant_bytes"] = measured - held;          // the rest: O(N + N+) arrays, allocator, stacks
    j["cache_per_node_slope_bytes"] = slope;
    // A session's RSS: the child's start, what it measured, plus what it did not hold (virtual).
    const double pool_held = j["brick_pool_bytes"].get<double>();
    const double not_held = per_node_bytes - (held - pool_held) + (pool - pool_held);
    j["not_held_bytes"] = not_held;
    j["session_rss_bytes_projected"] = r["start"].get<double>() * 1024.0 + measured + not_held;
    out.push_back(j);
  }
  std::printf("%-14s %10s %12s %12s %12s %12s %12s %10s %12s %14s\n", "volume", "nodes", "RSS start", "+store/lay",
              "+GPU cut", "+cache", "+replay", "peak", "B/node", "session (proj)");
  for (const json& j : out) {
    const json& r = j["rss_kib"];
    const std::string name = j["volume"] == "store" ? "store" : std::to_string(j["volume_gib"].get<double>()).substr(0, 6) + " GiB";
    auto mib = [](double kib) { return kib / 1024.0; };
    std::printf("%-14s %10.0f %9.1f MiB %9.1f MiB %9.1f MiB %9.1f MiB %9.1f MiB %6.0f MiB %12.1f %10.1f MiB\n", name.c_str(),
                j["nodes"].get<double>(), mib(r["start"].get<double>()),
                mib(r["store_or_layout"].get<double>() - r["start"].get<double>()),
                mib(r["gpu_cut"].get<double>() - r["store_or_layout"].get<double>()),
                mib(r["cache"].get<double>() - r["gpu_cut"].get<double>()),
                mib(r["after_replay"].get<double>() - r["cache"].get<double>()), mib(j["peak_rss_kib"].get<double>()),
                j["bytes_per_node"].get<double>(), j["session_rss_bytes_projected"].get<double>() / double(1 << 20));
  }
  if (!out.empty()) {
    const json& last = out.back();
    std::printf("bytes per node by structure (%s):\n", last["volume"] == "store" ? "the store" : "the largest volume");
    for (const json& s : last["structures"])
      std::printf("  %-48s %8.2f B/node  %s\n", s["name"].get<std::string>().c_str(), s["bytes_per_node"].get<double>(),
                  s["source"].get<std::string>().c_str());
  }
  return out;
}

}  // namespace volroam::app
