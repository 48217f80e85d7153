#include "volume/brick_builder.h"

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstring>
#include <deque>
#include <csignal>
#include <fcntl.h>
#include <thread>
#include <unistd.h>

#include "volume/brick_store.h"
#include "volume/error_metric.h"
#include "volume/file_io.h"
#include "volume/octree.h"

namespace volroam {
namespace {

using Clock = std::chrono::steady_clock;
double secondsSince(Clock::time_point t) {
  return std::chrono::duration<double>(Clock::now() - t).count();
}

std::uint32_t clampIndex(std::int64_t i, std::uint32_t n) {
  return static_cast<std::uint32_t>(std::clamp<std::int64_t>(i, 0, std::int64_t(n) - 1));
}

// The temporary output file: removed unless committed.
class TempFile {
 public:
  explicit TempFile(std::filesystem::path final_path)
      : final_(std::move(final_path)),
        temp_(final_.string() + ".tmp-" + std::to_string(::getpid())) {}
  ~TempFile() {
    if (fd_ >= 0) ::close(fd_);
    if (!committed_) std::filesystem::remove(temp_, ignored_);
  }
  TempFile(const TempFile&) = delete;
  TempFile& operator=(const TempFile&) = delete;

  Status create() {
    fd_ = ::open(temp_.c_str(), O_RDWR | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
    if (fd_ < 0) return makeError(temp_.string() + ": cannot create: " + std::strerror(errno));
    return Ok{};
  }
  int fd() const { return fd_; }
  Status commit() {
    if (::fsync(fd_) != 0) return makeError(temp_.string() + ": fsync failed: " + std::strerror(errno));
    ::close(fd_);
    fd_ = -1;
    std::error_code ec;
    std::filesystem::rename(temp_, final_, ec);
    if (ec) return makeError(final_.string() + ": cannot rename the finished store into place: " + ec.message());
    committed_ = true;
    return Ok{};
  }

 private:
  std::filesystem::path final_, temp_;
  int fd_ = -1;
  bool committed_ = false;
  std::error_code ignored_;
};

// Partial outputs `OUT.tmp-PID` of runs that were killed (SIGKILL, power loss) before they could
// remove them: their process is gone. They never look complete (the header is written last and
// the name only becomes OUT by the final rename), but at store sizes they fill the disk.
std::uint32_t removeStaleTemps(const std::filesystem::path& out) {
  const std::filesystem::path dir = out.has_parent_path() ? out.parent_path() : std::filesystem::path(".");
  const std::string prefix = out.filename().string() + ".tmp-";
  std::uint32_t removed = 0;
  std::error_code ec;
  for (const auto& entry : std::filesystem::directory_iterator(dir, ec)) {
    const std::string name = entry.path().filename().string();
    if (name.rfind(prefix, 0) != 0 || name.size() == prefix.size()) continue;
    const std::string digits = name.substr(prefix.size());
    if (digits.find_first_not_of("0123456789") != std::string::npos || digits.size() > 9) continue;
    const auto pid = static_cast<pid_t>(std::stol(digits));
    if (pid == ::getpid() || ::kill(pid, 0) == 0 || errno != ESRCH) continue;  // alive (or not ours to judge)
    std::error_code rm;
    if (std::filesystem::remove(entry.path(), rm)) ++removed;
  }
  return removed;
}

// ---- Pass 1: the level pyramid, streamed in z ----

struct LevelState {
  glm::u32vec3 dims{0};
  std::deque<std::vector<Scalar>> slices;  // slices [first, first + slices.size())
  std::uint32_t first = 0;
  std::uint32_t next_row = 0;        // next brick row (z) to emit
  std::uint32_t next_downsample = 0; // next slice of the coarser level to produce

  std::uint32_t end() const { return first + static_cast<std::uint32_t>(slices.size()); }
  const Scalar* slice(std::uint32_t z) const { return slices[z - first].data(); }
};

class PyramidBuilder {
 public:
  PyramidBuilder(const OctreeLayout& layout, int fd, std::vector<StoreNodeRecord>& records)
      : layout_(layout), fd_(fd), records_(records), levels_(layout.levelCount()) {
    for (int l = 0; l < layout.levelCount(); ++l) levels_[l].dims = layout.levelDims(l);
    const std::size_t b = layout.brickSize();
    brick_.resize(b * b * b);
  }

  Status pushFinest(std::vector<Scalar> slice) { return push(layout_.finest(), std::move(slice)); }

 private:
  Status push(int level, std::vector<Scalar> slice) {
    LevelState& s = levels_[level];
    s.slices.push_back(std::move(slice));
    VR_TRY_STATUS(emitReadyRows(level));
    if (level > 0) VR_TRY_STATUS(downsampleReady(level));
    dropUnneeded(level);
    return Ok{};
  }

  Status emitReadyRows(int level) {
    LevelState& s = levels_[level];
    const std::uint32_t c = layout_.interior();
    const std::uint32_t rows = layout_.levelBricks(level).z;
    while (s.next_row < rows &&
           s.end() >= std::min<std::uint32_t>((s.next_row + 1) * c + 1, s.dims.z)) {
      VR_TRY_STATUS(emitRow(level, s.next_row));
      ++s.next_row;
    }
    return Ok{};
  }

  Status emitRow(int level, std::uint32_t row) {
    const LevelState& s = levels_[level];
    const std::uint32_t b = layout_.brickSize(), c = layout_.interior();
    const glm::u32vec3 nb = layout_.levelBricks(level);
    for (std::uint32_t by = 0; by < nb.y; ++by)
      for (std::uint32_t bx = 0; bx < nb.x; ++bx) {
        const std::int64_t x0 = std::int64_t(bx) * c - 1;
        const bool inside_x = x0 >= 0 && x0 + b <= s.dims.x;
        std::size_t o = 0;
        for (std::uint32_t k = 0; k < b; ++k) {
          const Scalar* sl = s.slice(clampIndex(std::int64_t(row) * c - 1 + k, s.dims.z));
          for (std::uint32_t j = 0; j < b; ++j, o += b) {
            const Scalar* line = sl + std::size_t(clampIndex(std::int64_t(by) * c - 1 + j, s.dims.y)) * s.dims.x;
            if (inside_x) {
              std::memcpy(&brick_[o], line + x0, b * sizeof(Scalar));
            } else {
              for (std::uint32_t i = 0; i < b; ++i) brick_[o + i] = line[clampIndex(x0 + i, s.dims.x)];
            }
          }
        }
        const auto [lo_it, hi_it] = std::minmax_element(brick_.begin(), brick_.end());
        const Scalar lo = *lo_it, hi = *hi_it;
        const std::uint32_t id = layout_.nodeId(level, {bx, by, row});
        StoreNodeRecord& r = records_[id];
        r.own_min = lo;
        r.own_max = hi;
        const std::size_t bytes = brick_.size() * sizeof(Scalar);
        r.brick_crc = crc32Bytes(brick_.data(), bytes);
        VR_TRY_STATUS(writeExactly(fd_, brick_.data(), bytes, kStoreHeaderBytes + std::uint64_t(id) * bytes));
      }
    return Ok{};
  }

  Status downsampleReady(int level) {
    LevelState& s = levels_[level];
    const glm::u32vec3 cd = levels_[level - 1].dims;
    while (s.next_downsample < cd.z &&
           s.end() >= std::min<std::uint32_t>(2 * s.next_downsample + 2, s.dims.z)) {
      const std::uint32_t z0 = 2 * s.next_downsample;
      const bool two = z0 + 1 < s.dims.z;
      std::vector<Scalar> out(std::size_t(cd.x) * cd.y);
      const Scalar* a = s.slice(z0);
      const Scalar* b = two ? s.slice(z0 + 1) : nullptr;
      for (std::uint32_t y = 0; y < cd.y; ++y)
        for (std::uint32_t x = 0; x < cd.x; ++x) {
          std::uint32_t sum = 0, count = 0;
          for (std::uint32_t dy = 0; dy < 2; ++dy) {
            const std::uint32_t yy = 2 * y + dy;
            if (yy >= s.dims.y) continue;
            for (std::uint32_t dx = 0; dx < 2; ++dx) {
              const std::uint32_t xx = 2 * x + dx;
              if (xx >= s.dims.x) continue;
              const std::size_t at = std::size_t(yy) * s.dims.x + xx;
              sum += a[at];
              ++count;
              if (b) { sum += b[at]; ++count; }
            }
          }
          out[std::size_t(y) * cd.x + x] = static_cast<Scalar>((sum + count / 2) / count);
        }
      ++s.next_downsample;
      VR_TRY_STATUS(push(level - 1, std::move(out)));
    }
    return Ok{};
  }

  void dropUnneeded(int level) {
    LevelState& s = levels_[level];
    const std::uint32_t c = layout_.interior();
    std::uint32_t keep = s.end();
    if (s.next_row < layout_.levelBricks(level).z)
      keep = std::min(keep, s.next_row == 0 ? 0u : s.next_row * c - 1);
    if (level > 0 && s.next_downsample < levels_[level - 1].dims.z)
      keep = std::min(keep, 2 * s.next_downsample);
    while (s.first < keep && !s.slices.empty()) {
      s.slices.pop_front();
      ++s.first;
    }
  }

  const OctreeLayout& layout_;
  int fd_;
  std::vector<StoreNodeRecord>& records_;
  std::vector<LevelState> levels_;
  std::vector<Scalar> brick_;
};

// ---- Pass 2: joint histograms of (original, reconstructed) values per coarse node ----

// Per axis, for the original voxels [v0, v1) inside one coarse brick: the lower sample index
// (brick-local) and the weight of the upper one.
struct AxisWeights {
  std::vector<std::uint32_t> i0;
  std::vector<float> w;
  std::uint32_t lo = 0, hi = 0;  // brick-local sample range touched: [lo, hi]
};

AxisWeights axisWeights(std::uint32_t v0, std::uint32_t v1, std::uint32_t scale,
                        std::uint32_t brick_origin /* level-L index of local 0 */,
                        std::uint32_t brick_size) {
  AxisWeights a;
  a.lo = brick_size;
  for (std::uint32_t v = v0; v < v1; ++v) {
    const double u = (v + 0.5) / scale - 0.5 - double(brick_origin) + 1.0;  // +1: the apron
    const double fl = std::clamp(std::floor(u), 0.0, double(brick_size - 2));
    a.i0.push_back(static_cast<std::uint32_t>(fl));
    a.w.push_back(static_cast<float>(std::clamp(u - fl, 0.0, 1.0)));
    a.lo = std::min(a.lo, a.i0.back());
    a.hi = std::max(a.hi, a.i0.back() + 1);
  }
  return a;
}

class HistogramBuilder {
 public:
  HistogramBuilder(const OctreeLayout& layout, int fd, const HistogramBinning& binning,
                   std::vector<std::vector<HistogramEntry>>& out)
      : layout_(layout), fd_(fd), binning_(binning), out_(out) {
    lut_.resize(65536);
    for (std::uint32_t v = 0; v < 65536; ++v) lut_[v] = static_cast<std::uint8_t>(binning.bin(Scalar(v)));
    const std::size_t b = layout.brickSize();
    brick_samples_ = b * b * b;
    levels_.resize(layout.finest());
  }

  // Processes finest brick row `row` given its bricks (x fastest over the row).
  Status processRow(std::uint32_t row, const std::vector<Scalar>& finest, unsigned threads) {
    const int coarse_levels = layout_.finest();
    for (int l = 0; l < coarse_levels; ++l) VR_TRY_STATUS(loadCoarseRow(l, row / layout_.scale(l)));
    auto work = [&](unsigned t) {
      for (int l = static_cast<int>(t); l < coarse_levels; l += static_cast<int>(threads))
        accumulateLevel(l, row, finest);
    };
    std::vector<std::thread> pool;
    for (unsigned t = 1; t < threads; ++t) pool.emplace_back(work, t);
    work(0);
    for (auto& th : pool) th.join();
    return Ok{};
  }

  void finish() {
    for (int l = 0; l < layout_.finest(); ++l) flushLevel(l);
  }

 private:
  struct CoarseRow {
    std::int64_t row = -1;
    std::vector<Scalar> bricks;           // all bricks of the row, x fastest
    std::vector<std::uint64_t> counts;    // bins^2 per brick of the row
  };

  Status loadCoarseRow(int level, std::uint32_t row) {
    CoarseRow& cr = levels_[level];
    if (cr.row == row) return Ok{};
    flushLevel(level);
    const glm::u32vec3 nb = layout_.levelBricks(level);
    const std::size_t n = std::size_t(nb.x) * nb.y;
    cr.bricks.resize(n * brick_samples_);
    cr.counts.assign(n * binning_.bins * binning_.bins, 0);
    const std::size_t bytes = brick_samples_ * sizeof(Scalar);
    for (std::uint32_t by = 0; by < nb.y; ++by)
      for (std::uint32_t bx = 0; bx < nb.x; ++bx) {
        const std::uint32_t id = layout_.nodeId(level, {bx, by, row});
        VR_TRY_STATUS(readExactly(fd_, cr.bricks.data() + (std::size_t(by) * nb.x + bx) * brick_samples_,
                               bytes, kStoreHeaderBytes + std::uint64_t(id) * bytes));
      }
    cr.row = row;
    return Ok{};
  }

  void flushLevel(int level) {
    CoarseRow& cr = levels_[level];
    if (cr.row < 0) return;
    const glm::u32vec3 nb = layout_.levelBricks(level);
    const std::size_t cells = std::size_t(binning_.bins) * binning_.bins;
    for (std::uint32_t by = 0; by < nb.y; ++by)
      for (std::uint32_t bx = 0; bx < nb.x; ++bx) {
        const std::uint32_t id = layout_.nodeId(level, {bx, by, static_cast<std::uint32_t>(cr.row)});
        const std::uint64_t* counts = cr.counts.data() + (std::size_t(by) * nb.x + bx) * cells;
        for (std::size_t cell = 0; cell < cells; ++cell)
          if (counts[cell]) out_[id].push_back({static_cast<std::uint32_t>(cell), 0, counts[cell]});
      }
    cr.row = -1;
  }

  void accumulateLevel(int level, std::uint32_t row, const std::vector<Scalar>& finest) {
    const std::uint32_t c = layout_.interior(), b = layout_.brickSize();
    const std::uint32_t scale = layout_.scale(level);
    const glm::u32vec3 nbf = layout_.levelBricks(layout_.finest());
    const glm::u32vec3 nbc = layout_.levelBricks(level);
    const glm::u32vec3 dims = layout_.dims();
    CoarseRow& cr = levels_[level];
    const std::size_t cells = std::size_t(binning_.bins) * binning_.bins;
    std::vector<float> plane, line;
    for (std::uint32_t fy = 0; fy < nbf.y; ++fy)
      for (std::uint32_t fx = 0; fx < nbf.x; ++fx) {
        const glm::u32vec3 fcoord{fx, fy, row};
        const glm::u32vec3 lo = fcoord * c;
        const glm::u32vec3 hi = glm::u32vec3(std::min(lo.x + c, dims.x), std::min(lo.y + c, dims.y),
                                             std::min(lo.z + c, dims.z));
        const glm::u32vec3 ccoord = lo / (c * scale);
        const std::size_t slot = std::size_t(ccoord.y) * nbc.x + ccoord.x;
        const Scalar* coarse = cr.bricks.data() + slot * brick_samples_;
        std::uint64_t* counts = cr.counts.data() + slot * cells;
        const Scalar* fine = finest.data() + (std::size_t(fy) * nbf.x + fx) * brick_samples_;
        const AxisWeights ax = axisWeights(lo.x, hi.x, scale, ccoord.x * c, b);
        const AxisWeights ay = axisWeights(lo.y, hi.y, scale, ccoord.y * c, b);
        const AxisWeights az = axisWeights(lo.z, hi.z, scale, ccoord.z * c, b);
        const std::uint32_t pw = ax.hi - ax.lo + 1, ph = ay.hi - ay.lo + 1;
        plane.resize(std::size_t(pw) * ph);
        line.resize(pw);
        for (std::uint32_t z = lo.z; z < hi.z; ++z) {
          // Reconstruct in z once per plane, then in y per line, then in x per voxel.
          const std::uint32_t k0 = az.i0[z - lo.z];
          const float wz = az.w[z - lo.z];
          for (std::uint32_t j = 0; j < ph; ++j)
            for (std::uint32_t i = 0; i < pw; ++i) {
              const std::size_t at = (std::size_t(k0) * b + ay.lo + j) * b + ax.lo + i;
              const float s0 = coarse[at], s1 = coarse[at + std::size_t(b) * b];
              plane[std::size_t(j) * pw + i] = s0 + (s1 - s0) * wz;
            }
          const Scalar* fplane = fine + (std::size_t(z - lo.z) + 1) * b * b;
          for (std::uint32_t y = lo.y; y < hi.y; ++y) {
            const std::uint32_t j0 = ay.i0[y - lo.y] - ay.lo;
            const float wy = ay.w[y - lo.y];
            const float* r0 = plane.data() + std::size_t(j0) * pw;
            const float* r1 = r0 + pw;
            for (std::uint32_t i = 0; i < pw; ++i) line[i] = r0[i] + (r1[i] - r0[i]) * wy;
            const Scalar* fline = fplane + (std::size_t(y - lo.y) + 1) * b + 1;
            for (std::uint32_t x = lo.x; x < hi.x; ++x) {
              const std::uint32_t i0 = ax.i0[x - lo.x] - ax.lo;
              const float wx = ax.w[x - lo.x];
              const float rec = line[i0] + (line[i0 + 1] - line[i0]) * wx;
              const auto rq = static_cast<Scalar>(rec + 0.5f);  // rec >= 0: rounds half up
              ++counts[std::size_t(lut_[fline[x - lo.x]]) * binning_.bins + lut_[rq]];
            }
          }
        }
      }
  }

  const OctreeLayout& layout_;
  int fd_;
  HistogramBinning binning_;
  std::vector<std::vector<HistogramEntry>>& out_;
  std::vector<std::uint8_t> lut_;
  std::size_t brick_samples_ = 0;
  std::vector<CoarseRow> levels_;
};

void copyString(char* dst, std::size_t n, const std::string& s) {
  std::memset(dst, 0, n);
  std::memcpy(dst, s.data(), std::min(n - 1, s.size()));
}

StoreHeader makeHeader(const VolumeInfo& info, const OctreeLayout& layout, const HistogramBinning& binning) {
  StoreHeader h{};
  std::memcpy(h.magic, kStoreMagic, sizeof kStoreMagic);
  h.version = kStoreVersion;
  for (int a = 0; a < 3; ++a) {
    h.dims[a] = info.dims[a];
    h.spacing[a] = info.spacing[a];
  }
  h.brick_size = layout.brickSize();
  h.level_count = static_cast<std::uint32_t>(layout.levelCount());
  h.node_count = static_cast<std::uint32_t>(layout.nodeCount());
  h.histogram_bins = binning.bins;
  h.histogram_lo = binning.lo;
  h.histogram_hi = binning.hi;
  std::memcpy(h.physical_from_index, &info.physical_from_index[0][0], sizeof h.physical_from_index);
  h.mapping_offset = info.mapping.offset;
  h.mapping_scale = info.mapping.scale;
  copyString(h.unit, sizeof h.unit, info.mapping.unit);
  copyString(h.description, sizeof h.description, info.description);
  return h;
}

}  // namespace

Expected<BuildStats> buildBrickStore(VolumeSource& source, const std::filesystem::path& out,
                                     const BuildOptions& options) {
  const VolumeInfo& info = source.info();
  const std::string where = out.string() + ": ";
  if (options.histogram_bins < 2 || options.histogram_bins > 256)
    return makeError("histogram bins must be in 2..256");
  auto layout_or = OctreeLayout::create(info.dims, options.brick_size);
  if (!layout_or) return makeError(info.description + ": " + layout_or.error().message);
  const OctreeLayout& layout = layout_or.value();
  const unsigned threads = std::max(1u, options.threads);
  auto report = [&](double f, const char* phase) { if (options.progress) options.progress(f, phase); };

  const std::uint32_t stale = removeStaleTemps(out);
  TempFile file(out);
  VR_TRY_STATUS(file.create());
  std::vector<StoreNodeRecord> records(layout.nodeCount());
  BuildStats stats;
  stats.stale_temps_removed = stale;
  stats.nodes = static_cast<std::uint32_t>(layout.nodeCount());
  stats.levels = layout.levelCount();
  stats.input_bytes = info.voxelCount() * sizeof(Scalar);

  // Pass 1.
  auto t1 = Clock::now();
  {
    PyramidBuilder pyramid(layout, file.fd(), records);
    const std::size_t slice = std::size_t(info.dims.x) * info.dims.y;
    const std::uint32_t chunk = std::max<std::uint32_t>(1, std::min<std::uint32_t>(16, info.dims.z));
    std::vector<Scalar> buffer(slice * chunk);
    for (std::uint32_t z = 0; z < info.dims.z; z += chunk) {
      const std::uint32_t n = std::min(chunk, info.dims.z - z);
      VR_TRY_STATUS(source.readSlices(z, n, buffer.data()));
      for (std::uint32_t k = 0; k < n; ++k) {
        auto status = pyramid.pushFinest(std::vector<Scalar>(buffer.begin() + std::ptrdiff_t(k * slice),
                                                             buffer.begin() + std::ptrdiff_t((k + 1) * slice)));
        if (!status) return makeError(where + status.error().message);
      }
      report(0.5 * (z + n) / info.dims.z, "bricks");
    }
  }
  for (std::uint32_t id = static_cast<std::uint32_t>(layout.nodeCount()); id-- > 0;) {
    StoreNodeRecord& r = records[id];
    r.subtree_min = r.own_min;
    r.subtree_max = r.own_max;
    const std::uint32_t first = layout.firstChild(id);
    for (std::uint32_t cid = first; cid < first + layout.childCount(id); ++cid) {
      r.subtree_min = std::min(r.subtree_min, records[cid].subtree_min);
      r.subtree_max = std::max(r.subtree_max, records[cid].subtree_max);
    }
  }
  stats.pass1_seconds = secondsSince(t1);

  // Pass 2.
  auto t2 = Clock::now();
  const HistogramBinning binning{records[0].subtree_min, records[0].subtree_max, options.histogram_bins};
  std::vector<std::vector<HistogramEntry>> histograms(layout.nodeCount());
  {
    HistogramBuilder hb(layout, file.fd(), binning, histograms);
    const int f = layout.finest();
    const glm::u32vec3 nbf = layout.levelBricks(f);
    const std::size_t bytes = std::size_t(layout.brickSize()) * layout.brickSize() * layout.brickSize() * sizeof(Scalar);
    std::vector<Scalar> row_bricks(std::size_t(nbf.x) * nbf.y * bytes / sizeof(Scalar));
    for (std::uint32_t row = 0; row < nbf.z && f > 0; ++row) {
      for (std::uint32_t by = 0; by < nbf.y; ++by)
        for (std::uint32_t bx = 0; bx < nbf.x; ++bx) {
          const std::uint32_t id = layout.nodeId(f, {bx, by, row});
          auto status = readExactly(file.fd(), row_bricks.data() + (std::size_t(by) * nbf.x + bx) * (bytes / sizeof(Scalar)),
                                 bytes, kStoreHeaderBytes + std::uint64_t(id) * bytes);
          if (!status) return makeError(where + status.error().message);
        }
      auto status = hb.processRow(row, row_bricks, threads);
      if (!status) return makeError(where + status.error().message);
      report(0.5 + 0.5 * (row + 1) / nbf.z, "histograms");
    }
    hb.finish();
  }
  stats.pass2_seconds = secondsSince(t2);

  // Node table and histograms after the bricks; then the header, last.
  StoreHeader h = makeHeader(info, layout, binning);
  const std::uint64_t brick_bytes = std::uint64_t(layout.nodeCount()) *
      layout.brickSize() * layout.brickSize() * layout.brickSize() * sizeof(Scalar);
  h.brick_offset = kStoreHeaderBytes;
  std::vector<HistogramEntry> all;
  for (std::uint32_t id = 0; id < layout.nodeCount(); ++id) {
    records[id].histogram_first = all.size();
    records[id].histogram_count = static_cast<std::uint32_t>(histograms[id].size());
    all.insert(all.end(), histograms[id].begin(), histograms[id].end());
  }
  h.node_table_offset = h.brick_offset + brick_bytes;
  const std::size_t table_bytes = records.size() * sizeof(StoreNodeRecord);
  h.histogram_offset = h.node_table_offset + table_bytes;
  h.histogram_entries = all.size();
  h.node_table_crc = crc32Bytes(records.data(), table_bytes);
  h.histogram_crc = crc32Bytes(all.data(), all.size() * sizeof(HistogramEntry));
  h.file_bytes = h.histogram_offset + all.size() * sizeof(HistogramEntry);
  h.header_crc = 0;
  h.header_crc = crc32Bytes(&h, sizeof h);
  for (const Status& s : {writeExactly(file.fd(), records.data(), table_bytes, h.node_table_offset),
                          writeExactly(file.fd(), all.data(), all.size() * sizeof(HistogramEntry), h.histogram_offset),
                          writeExactly(file.fd(), &h, sizeof h, 0)})
    if (!s) return makeError(where + s.error().message);
  VR_TRY_STATUS(file.commit());
  stats.store_bytes = h.file_bytes;
  return stats;
}

}  // namespace volroam
