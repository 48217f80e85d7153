// The reads part of `volroam bench stream`: single-brick against grouped reads (bench_stream_reads.h).
#include "app/bench_stream_reads.h"

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <fstream>
#include <random>
#include <sstream>

#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include "app/bench_util.h"
#include "volume/file_io.h"

namespace volroam::app {

using nlohmann::json;

bool dropPageCache() {
  ::sync();
  std::ofstream f("/proc/sys/vm/drop_caches");
  f << "3\n";
  f.flush();
  return bool(f);
}

double pageCacheBytes(const std::filesystem::path& path) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) return -1.0;
  struct stat st {};
  double bytes = -1.0;
  if (::fstat(fd, &st) == 0 && st.st_size > 0) {
    const auto size = static_cast<std::size_t>(st.st_size);
    void* map = ::mmap(nullptr, size, PROT_READ, MAP_SHARED, fd, 0);
    if (map != MAP_FAILED) {
      const std::size_t page = static_cast<std::size_t>(::sysconf(_SC_PAGESIZE));
      std::vector<unsigned char> in_core((size + page - 1) / page);
      if (::mincore(map, size, in_core.data()) == 0)
        bytes = double(page) * double(std::count_if(in_core.begin(), in_core.end(), [](unsigned char c) { return c & 1; }));
      ::munmap(map, size);
    }
  }
  ::close(fd);
  return bytes;
}

const std::vector<ReadMode>& allReadModes() {
  static const std::vector<ReadMode> modes = {
      {"single-readahead", "single, readahead on (OS default)", false, true, IoPath::Buffered},
      {"single", "single, readahead off", false, false, IoPath::Buffered},
      {"grouped", "grouped (8 siblings, one read)", true, false, IoPath::Buffered},
      {"single-direct", "single, O_DIRECT", false, false, IoPath::Direct},
      {"grouped-direct", "grouped, O_DIRECT", true, false, IoPath::Direct},
      {"single-direct-descending", "single, O_DIRECT, descending (control)", false, false, IoPath::Direct, true}};
  return modes;
}

std::string readModeKeys() {
  std::string s;
  for (const ReadMode& m : allReadModes()) s += (s.empty() ? "" : ", ") + std::string(m.key);
  return s;
}

Expected<std::vector<ReadMode>> parseReadModes(const std::vector<std::string>& keys) {
  for (const std::string& k : keys)
    if (std::none_of(allReadModes().begin(), allReadModes().end(), [&](const ReadMode& m) { return k == m.key; }))
      return makeError("unknown read mode \"" + k + "\" (expected " + readModeKeys() + ")");
  std::vector<ReadMode> out;
  for (const ReadMode& m : allReadModes())
    if (std::find(keys.begin(), keys.end(), m.key) != keys.end()) out.push_back(m);
  if (out.empty()) return makeError("no read mode given (expected " + readModeKeys() + ")");
  return out;
}

std::uint32_t readGroupsPerPass(std::uint32_t groups, double pass_mib, std::size_t brick_bytes) {
  if (groups > 0) return groups;
  const double n = pass_mib * double(1u << 20) / (8.0 * double(brick_bytes));
  return static_cast<std::uint32_t>(std::max(1.0, std::floor(n + 0.5)));
}

namespace {

using Clock = std::chrono::steady_clock;

// Grouped over single within one round, then the median: the pairs on one I/O path (buffered
// without readahead; direct) isolate grouping, the others compare I/O paths too.
struct RatioPair {
  const char* key;
  const char* grouped;
  const char* single;
};
const RatioPair kRatioPairs[] = {
    {"grouped_over_single_readahead_on", "grouped", "single-readahead"},
    {"grouped_over_single_readahead_off", "grouped", "single"},
    {"direct_grouped_over_direct_single", "grouped-direct", "single-direct"},
    {"direct_grouped_over_single_readahead_off", "grouped-direct", "single"},
    {"direct_grouped_over_single_readahead_on", "grouped-direct", "single-readahead"},
    {"direct_grouped_over_direct_single_descending", "grouped-direct", "single-direct-descending"}};

// The two pairs that isolate grouping, with the modes of their I/O path (the model's points).
struct IoPathPair {
  const char* io;
  const char* ratio_key;
  const char* single;
  const char* grouped;
};
const IoPathPair kIoPaths[] = {{"buffered", "grouped_over_single_readahead_off", "single", "grouped"},
                               {"direct", "direct_grouped_over_direct_single", "single-direct", "grouped-direct"}};

const json* summaryOf(const json& store, const char* key) {
  for (const json& m : store["reads"]["summary"])
    if (m["key"] == key) return &m;
  return nullptr;
}

}  // namespace

// Random sibling groups of 8, each group's bricks in id order (BrickCache::readNodes' order),
// either one read per brick (with the kernel's readahead on, the OS default, or off as the cache
// has it) or one read per group (readahead off; a random group read is read as is either way),
// through the page cache (buffered) and with O_DIRECT (the loader's default), so each I/O path has
// its own single against grouped pair; a control reads single bricks of each group in descending
// order (O_DIRECT: the kernel reads nothing ahead, so what differs is the host's handling of
// ascending reads). Every pass starts from a dropped page cache and reads its own groups: the
// virtual disk's host serves a second read of the same blocks faster (dd iflag=direct: 324 then
// 695 MB/s), so reading the same bricks twice would favour whichever pass went second; a store
// with fewer groups than the passes need is read again from its first groups, and the passes that
// did are counted (reused_passes). The mode order rotates per round; the page cache's growth
// during a pass shows what the kernel read besides the bricks asked for.
json measureReads(const BrickStore& store, const ReadsOptions& o) {
  const OctreeLayout& layout = store.layout();
  std::vector<std::uint32_t> parents;
  for (std::uint32_t id = 0; id < layout.nodeCount(); ++id)
    if (layout.node(id).child_count == 8) parents.push_back(id);
  std::mt19937_64 rng(o.seed);
  std::shuffle(parents.begin(), parents.end(), rng);
  const bool direct = store.directIoStatus().ok();
  if (!direct) std::printf("  (no O_DIRECT rows: %s)\n", store.directIoStatus().error().message.c_str());
  std::vector<ReadMode> modes;
  for (const ReadMode& m : o.modes)
    if (direct || m.io != IoPath::Direct) modes.push_back(m);
  AlignedBuffer aligned(store.directAlignment());
  auto* buf = static_cast<Scalar*>(aligned.reserve(8 * store.brickBytes()));
  std::size_t next = 0;
  std::uint32_t reused = 0;
  json passes = json::array();
  for (std::uint32_t round = 0; round < o.rounds; ++round)
    for (std::size_t k = 0; k < modes.size(); ++k) {
      const ReadMode& m = modes[(k + round) % modes.size()];
      if (next > 0 && next + o.groups > parents.size()) next = 0, ++reused;  // more passes than disjoint groups
      const bool reread = reused > 0;
      (void)store.setReadahead(m.readahead);
      const bool dropped = o.drop && dropPageCache();
      const double cached_before = pageCacheBytes(store.path());
      std::uint64_t bytes = 0, calls = 0;
      const auto t0 = Clock::now();
      for (std::uint32_t g = 0; g < o.groups && next + g < parents.size(); ++g) {
        const std::uint32_t first = layout.node(parents[next + g]).first_child;
        if (m.grouped) {
          calls += 1;
          if (store.readBricks(first, 8, buf, m.io)) bytes += 8 * store.brickBytes();
        } else {
          for (std::uint32_t i = 0; i < 8; ++i, ++calls) {
            const std::uint32_t c = m.reversed ? 7 - i : i;
            if (store.readBricks(first + c, 1, buf + c * store.brickSamples(), m.io)) bytes += store.brickBytes();
          }
        }
      }
      const double sec = std::chrono::duration<double>(Clock::now() - t0).count();
      const double cached_after = pageCacheBytes(store.path());
      next += o.groups;
      passes.push_back({{"round", round}, {"key", m.key}, {"reads", m.name}, {"grouped", m.grouped},
                        {"readahead", m.readahead}, {"io", ioPathName(m.io)}, {"read_calls", calls},
                        {"bytes_per_read", (m.grouped ? 8 : 1) * store.brickBytes()}, {"mb", double(bytes) / 1e6},
                        {"seconds", sec}, {"mb_per_s", double(bytes) / 1e6 / sec},
                        {"ms_per_read", calls ? 1e3 * sec / double(calls) : 0.0},
                        {"page_cache_mb_added", cached_before >= 0 && cached_after >= 0 ? (cached_after - cached_before) / 1e6 : -1.0},
                        {"page_cache_dropped", dropped}, {"groups_read_before", reread}});
    }
  (void)store.setReadahead(false);
  json summary = json::array();
  for (const ReadMode& m : modes) {
    std::vector<double> rate, added, ms;
    for (const json& p : passes)
      if (p["key"] == m.key) {
        rate.push_back(p["mb_per_s"].get<double>());
        added.push_back(p["page_cache_mb_added"].get<double>());
        ms.push_back(p["ms_per_read"].get<double>());
      }
    summary.push_back({{"key", m.key}, {"reads", m.name}, {"io", ioPathName(m.io)},
                       {"bytes_per_read", (m.grouped ? 8 : 1) * store.brickBytes()},
                       {"mb_per_s_median", percentile(rate, 0.5)}, {"mb_per_s_min", percentile(rate, 0.0)},
                       {"mb_per_s_max", percentile(rate, 1.0)}, {"ms_per_read_median", percentile(ms, 0.5)},
                       {"page_cache_mb_added_median", percentile(added, 0.5)},
                       {"mb_asked_per_pass", double(o.groups) * 8.0 * double(store.brickBytes()) / 1e6}});
  }
  auto has = [&](const char* key) {
    return std::any_of(modes.begin(), modes.end(), [&](const ReadMode& m) { return std::string(m.key) == key; });
  };
  json ratios = json::object();
  for (const RatioPair& pr : kRatioPairs) {
    if (!has(pr.grouped) || !has(pr.single)) continue;
    std::vector<double> r;
    for (std::uint32_t round = 0; round < o.rounds; ++round) {
      double g = 0, s1 = 0;
      for (const json& p : passes)
        if (p["round"] == round) {
          if (p["key"] == pr.grouped) g = p["mb_per_s"].get<double>();
          if (p["key"] == pr.single) s1 = p["mb_per_s"].get<double>();
        }
      if (s1 > 0) r.push_back(g / s1);
    }
    ratios[pr.key] = {{"median", percentile(r, 0.5)}, {"min", percentile(r, 0.0)}, {"max", percentile(r, 1.0)},
                      {"per_round", r}};
  }
  return {{"passes", passes}, {"summary", summary}, {"ratio_median", ratios}, {"groups_per_pass", o.groups},
          {"groups_in_store", parents.size()}, {"reused_passes", reused}, {"rounds", o.rounds}, {"seed", o.seed},
          {"direct_alignment", store.directAlignment()}};
}

json readTimeModel(const std::vector<json>& stores, double target) {
  json out = json::object();
  for (const IoPathPair& io : kIoPaths) {
    std::vector<std::pair<double, double>> pts;  // bytes per read, median ms per read
    for (const json& s : stores)
      for (const char* key : {io.single, io.grouped})
        if (const json* m = summaryOf(s, key))
          pts.push_back({(*m)["bytes_per_read"].get<double>(), (*m)["ms_per_read_median"].get<double>()});
    // Weighted by 1 / t^2 (least squares of the relative error): the reads span three orders of
    // magnitude in time, and an unweighted fit would follow the largest reads only.
    double n = 0, sx = 0, sy = 0, sxx = 0, sxy = 0;
    for (const auto& [x, y] : pts) {
      if (!(y > 0)) continue;
      const double w = 1.0 / (y * y);
      n += w, sx += w * x, sy += w * y, sxx += w * x * x, sxy += w * x * y;
    }
    const double den = n * sxx - sx * sx;
    if (pts.size() < 2 || !(den > 1e-12 * n * sxx)) continue;  // one size of read: no line
    const double b = (n * sxy - sx * sy) / den, a = (sy - b * sx) / n;  // ms per byte, ms
    json predicted = json::array();
    for (const json& s : stores) {
      const double bytes = s["brick_bytes"].get<double>();
      predicted.push_back({{"brick_bytes", bytes}, {"ratio", 8.0 * (a + b * bytes) / (a + 8.0 * b * bytes)}});
    }
    // 8 (a + b s) >= target (a + 8 b s)  <=>  s <= (8 - target) a / (8 b (target - 1)).
    const double largest = a > 0 && b > 0 ? (8.0 - target) * a / (8.0 * b * (target - 1.0)) : 0.0;
    out[io.io] = {{"points", pts.size()}, {"ms_per_request", a}, {"ms_per_byte", b}, {"mb_per_s_transfer", b > 0 ? 1e-3 / b : 0.0},
                  {"bytes_at_equal_cost", a > 0 && b > 0 ? a / b : 0.0}, {"predicted", predicted},
                  {"largest_brick_bytes_for_target", largest}, {"target", target}};
  }
  return out;
}

void writeReadsChart(const std::vector<json>& stores, const json& model, double target,
                     const std::filesystem::path& dat_prefix, const std::string& png) {
  // Points: per mode (one series each), over the stores by bytes per read.
  const std::filesystem::path points = dat_prefix.string() + "-points.dat", ratio = dat_prefix.string() + "-ratio.dat";
  std::vector<ReadMode> series;  // the modes with data, in index order
  {
    std::ofstream f(points);
    for (const ReadMode& m : allReadModes()) {
      std::vector<std::pair<double, std::string>> rows;
      for (const json& s : stores)
        if (const json* x = summaryOf(s, m.key)) {
          std::ostringstream r;
          r << (*x)["bytes_per_read"].get<double>() << ' ' << (*x)["ms_per_read_median"].get<double>() << ' '
            << (*x)["mb_per_s_median"].get<double>();
          rows.push_back({(*x)["bytes_per_read"].get<double>(), r.str()});
        }
      if (rows.empty()) continue;
      std::sort(rows.begin(), rows.end());
      for (const auto& r : rows) f << r.second << '\n';
      f << "\n\n";
      series.push_back(m);
    }
  }
  std::vector<const char*> ratio_series;
  {
    std::ofstream f(ratio);
    for (const IoPathPair& io : kIoPaths) {
      std::vector<std::pair<double, std::string>> rows;
      for (const json& s : stores)
        if (s["reads"]["ratio_median"].contains(io.ratio_key)) {
          const json& r = s["reads"]["ratio_median"][io.ratio_key];
          std::ostringstream line;
          line << s["brick_bytes"].get<double>() << ' ' << r["median"].get<double>() << ' ' << r["min"].get<double>() << ' '
               << r["max"].get<double>();
          rows.push_back({s["brick_bytes"].get<double>(), line.str()});
        }
      if (rows.empty()) continue;
      std::sort(rows.begin(), rows.end());
      for (const auto& r : rows) f << r.second << '\n';
      f << "\n\n";
      ratio_series.push_back(io.io);
    }
  }
  if (series.empty()) return;
  // One colour per I/O path (the model's line in it), open points single, filled grouped.
  auto colour = [](const char* io_or_key) {
    const std::string k = io_or_key;
    if (k == "single-readahead") return "'dark-violet'";
    if (k == "single-direct-descending") return "'dark-orange'";
    return k == "direct" || k.find("direct") != std::string::npos ? "'blue'" : "'dark-green'";
  };
  auto style = [&](const ReadMode& m) {
    return std::string(" with points pt ") + (m.grouped ? "7" : "6") + " ps 1.5 lc rgb " + colour(m.key) + " title '" +
           m.name + "'";
  };
  std::ostringstream s;
  s << "set terminal png size 1000,1400\nset output '" << png << "'\nset multiplot layout 3,1\n"
    << "set termoption noenhanced\nset key below\nset logscale x 2\nset grid\n"
    << "set xtics ('4 KiB' 4096, '8 KiB' 8192, '16 KiB' 16384, '32 KiB' 32768, '64 KiB' 65536, '128 KiB' 131072, "
       "'256 KiB' 262144, '512 KiB' 524288, '1 MiB' 1048576, '2 MiB' 2097152, '4 MiB' 4194304, '8 MiB' 8388608)\n"
    << "set xrange [5000:6000000]\nset xlabel 'bytes per read'\nset ylabel 'ms per read (median)'\nset logscale y 10\n"
    << "set title 'bench stream reads: time per read against its size (random sibling groups, page cache dropped)'\nplot ";
  for (std::size_t i = 0; i < series.size(); ++i)
    s << (i ? ", " : "") << "'" << points.string() << "' index " << i << " using 1:2" << style(series[i]);
  for (const IoPathPair& io : kIoPaths)
    if (model.contains(io.io))
      s << ", " << model[io.io]["ms_per_request"].get<double>() << " + x * " << model[io.io]["ms_per_byte"].get<double>()
        << " with lines dashtype 2 lc rgb " << colour(io.io) << " title 'model " << io.io << ": a + bytes / bandwidth'";
  s << "\nset title 'throughput against the size of a read'\nset ylabel 'MB/s (median)'\nunset logscale y\nset yrange [0:*]\nplot ";
  for (std::size_t i = 0; i < series.size(); ++i)
    s << (i ? ", " : "") << "'" << points.string() << "' index " << i << " using 1:3" << style(series[i]);
  for (const IoPathPair& io : kIoPaths)
    if (model.contains(io.io))
      s << ", 1e-3 * x / (" << model[io.io]["ms_per_request"].get<double>() << " + x * "
        << model[io.io]["ms_per_byte"].get<double>() << ") with lines dashtype 2 lc rgb " << colour(io.io) << " title 'model "
        << io.io << "'";
  s << "\nset title 'grouped (one read of 8 siblings) over single (8 reads), the same I/O path: median and range of the rounds'\n"
    << "set xlabel 'brick bytes (brick size of the store)'\nset ylabel 'grouped / single'\nset xrange [5000:800000]\nplot "
    << target << " with lines dashtype 3 lc rgb 'black' title 'target " << target << "x'";
  for (std::size_t i = 0; i < ratio_series.size(); ++i)
    s << ", '" << ratio.string() << "' index " << i << " using 1:2:3:4 with yerrorbars pt 7 ps 1.5 lc rgb " << colour(ratio_series[i])
      << " title '" << ratio_series[i] << "'";
  for (const IoPathPair& io : kIoPaths)
    if (model.contains(io.io)) {
      const double a = model[io.io]["ms_per_request"].get<double>(), b = model[io.io]["ms_per_byte"].get<double>();
      s << ", 8 * (" << a << " + " << b << " * x) / (" << a << " + 8 * " << b << " * x) with lines dashtype 2 lc rgb "
        << colour(io.io) << " title 'model " << io.io << "'";
    }
  s << "\nunset multiplot\n";
  if (runGnuplot(s.str())) std::printf("chart: %s\n", png.c_str());
}

}  // namespace volroam::app
