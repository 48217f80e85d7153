#include "volume/brick_store.h"

#include "volume/file_io.h"

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <zlib.h>

namespace volroam {
namespace {

std::string fixedString(const char* s, std::size_t n) { return std::string(s, strnlen(s, n)); }

// Opens `path` a second time with O_DIRECT (the same file as `fd`) and finds the alignment direct
// reads need (statx's STATX_DIOALIGN where the kernel reports it, else 4096). An error says why
// direct reads cannot be used.
Status openDirect(const std::filesystem::path& path, int fd, int& direct_fd, std::size_t& align) {
  direct_fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC | O_DIRECT);
  if (direct_fd < 0) return makeError(std::string("O_DIRECT refused: ") + std::strerror(errno));
  auto fail = [&](const std::string& what) {
    ::close(direct_fd);
    direct_fd = -1;
    return makeError(what);
  };
  struct stat a {}, b {};
  if (::fstat(fd, &a) != 0 || ::fstat(direct_fd, &b) != 0 || a.st_dev != b.st_dev || a.st_ino != b.st_ino)
    return fail("the file changed while it was opened for O_DIRECT");
  align = 4096;
#ifdef STATX_DIOALIGN
  struct statx sx {};
  if (::statx(direct_fd, "", AT_EMPTY_PATH, STATX_DIOALIGN, &sx) == 0 && (sx.stx_mask & STATX_DIOALIGN)) {
    if (sx.stx_dio_offset_align == 0) return fail("the filesystem does not support O_DIRECT on this file");
    align = std::max<std::size_t>({align, sx.stx_dio_offset_align, sx.stx_dio_mem_align});
  }
#endif
  if ((align & (align - 1)) != 0) return fail("O_DIRECT alignment " + std::to_string(align) + " is not a power of two");
  return Ok{};
}

// LEB128 varints: a histogram entry packs as the zigzag delta of its cell from the previous
// entry's (cells ascend, so mostly one byte) and its count.
void putVarint(std::vector<std::uint8_t>& out, std::uint64_t v) {
  while (v >= 0x80) {
    out.push_back(static_cast<std::uint8_t>(v | 0x80));
    v >>= 7;
  }
  out.push_back(static_cast<std::uint8_t>(v));
}
std::uint64_t getVarint(const std::uint8_t*& p) {
  std::uint64_t v = 0;
  for (int shift = 0;; shift += 7) {
    const std::uint8_t b = *p++;
    v |= std::uint64_t(b & 0x7f) << shift;
    if (!(b & 0x80)) return v;
  }
}
std::uint64_t zigzag(std::int64_t d) { return (std::uint64_t(d) << 1) ^ std::uint64_t(d >> 63); }
std::int64_t unzigzag(std::uint64_t z) { return std::int64_t(z >> 1) ^ -std::int64_t(z & 1); }

}  // namespace

template <class Visit>
void BrickStore::decodeHistogram(const Packed& packed, std::uint32_t id, Visit&& visit) {
  if (std::size_t(id) + 1 >= packed.offset.size()) return;
  const std::uint8_t* p = packed.bytes.data() + packed.offset[id];
  const std::uint8_t* end = packed.bytes.data() + packed.offset[id + 1];
  std::int64_t cell = 0;
  while (p < end) {
    cell += unzigzag(getVarint(p));
    const std::uint64_t count = getVarint(p);
    visit(HistogramEntry{static_cast<std::uint32_t>(cell), 0, count});
  }
}

std::string_view ioPathName(IoPath io) { return io == IoPath::Direct ? "direct" : "buffered"; }

Expected<IoPath> parseIoPath(std::string_view name) {
  if (name == "buffered") return IoPath::Buffered;
  if (name == "direct") return IoPath::Direct;
  return makeError("unknown read path \"" + std::string(name) + "\" (expected buffered or direct)");
}

std::uint32_t crc32Bytes(const void* data, std::size_t bytes) {
  uLong crc = crc32(0L, Z_NULL, 0);
  const auto* p = static_cast<const Bytef*>(data);
  while (bytes > 0) {  // zlib takes uInt lengths
    const uInt chunk = static_cast<uInt>(std::min<std::size_t>(bytes, 1u << 30));
    crc = crc32(crc, p, chunk);
    p += chunk;
    bytes -= chunk;
  }
  return static_cast<std::uint32_t>(crc);
}

BrickStore::~BrickStore() {
  if (fd_ >= 0) ::close(fd_);
  if (direct_fd_ >= 0) ::close(direct_fd_);
}

// The histogram section in chunks: its checksum, then each node's entries packed (a node's range
// read again where it is not in the chunk at hand), never the whole section in RAM.
Expected<BrickStore::Packed> BrickStore::packHistograms(int fd, const StoreHeader& h,
                                                        const std::vector<StoreNodeRecord>& records) {
  Packed out;
  constexpr std::size_t kChunk = kHistogramChunkEntries;
  std::vector<HistogramEntry> chunk;
  {
    uLong crc = crc32(0L, Z_NULL, 0);
    for (std::uint64_t at = 0; at < h.histogram_entries; at += kChunk) {
      chunk.resize(std::size_t(std::min<std::uint64_t>(kChunk, h.histogram_entries - at)));
      const std::size_t bytes = chunk.size() * sizeof(HistogramEntry);
      if (auto r = readExactly(fd, chunk.data(), bytes, h.histogram_offset + at * sizeof(HistogramEntry)); !r)
        return makeError("reading histograms: " + r.error().message);
      crc = crc32(crc, reinterpret_cast<const Bytef*>(chunk.data()), static_cast<uInt>(bytes));
    }
    if (static_cast<std::uint32_t>(crc) != h.histogram_crc) return makeError("histogram checksum mismatch (corrupted store)");
  }
  const std::uint64_t cells = std::uint64_t(h.histogram_bins) * h.histogram_bins;
  std::uint32_t with_entries = 0;  // 1 + the last node with a histogram
  for (std::uint32_t id = 0; id < h.node_count; ++id) {
    const StoreNodeRecord& r = records[id];
    if (r.histogram_first > h.histogram_entries || r.histogram_count > h.histogram_entries - r.histogram_first)
      return makeError("node " + std::to_string(id) + ": histogram beyond its section (corrupted store)");
    if (r.histogram_count > 0) with_entries = id + 1;
  }
  out.offset.reserve(std::size_t(with_entries) + 1);
  std::uint64_t chunk_first = 0;
  chunk.clear();
  for (std::uint32_t id = 0; id < with_entries; ++id) {
    out.offset.push_back(out.bytes.size());
    const StoreNodeRecord& r = records[id];
    if (r.histogram_count == 0) continue;
    if (r.histogram_first < chunk_first || r.histogram_first + r.histogram_count > chunk_first + chunk.size()) {
      chunk_first = r.histogram_first;
      chunk.resize(std::size_t(std::min<std::uint64_t>(std::max<std::uint64_t>(kChunk, r.histogram_count),
                                                       h.histogram_entries - chunk_first)));
      if (auto e = readExactly(fd, chunk.data(), chunk.size() * sizeof(HistogramEntry),
                               h.histogram_offset + chunk_first * sizeof(HistogramEntry));
          !e)
        return makeError("reading histograms: " + e.error().message);
    }
    std::int64_t prev = 0;
    for (std::uint64_t i = 0; i < r.histogram_count; ++i) {
      const HistogramEntry& e = chunk[std::size_t(r.histogram_first - chunk_first + i)];
      if (e.cell >= cells) return makeError("node " + std::to_string(id) + ": histogram cell out of range");
      // The packed form drops the reserved field: the builder writes 0, anything else is not a
      // store this version wrote.
      if (e.reserved != 0)
        return makeError("node " + std::to_string(id) + ": histogram entry's reserved field is not 0 (corrupted store)");
      putVarint(out.bytes, zigzag(std::int64_t(e.cell) - prev));
      putVarint(out.bytes, e.count);
      prev = e.cell;
    }
  }
  out.offset.push_back(out.bytes.size());
  out.bytes.shrink_to_fit();
  return out;
}

Expected<std::unique_ptr<BrickStore>> BrickStore::open(const std::filesystem::path& path) {
  const std::string where = path.string() + ": ";
  auto fail = [&](const std::string& what) { return makeError(where + what); };
  std::unique_ptr<BrickStore> s(new BrickStore());
  s->path_ = path;
  s->fd_ = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (s->fd_ < 0) return fail(std::string("cannot open brick store: ") + std::strerror(errno));
  struct stat st {};
  if (::fstat(s->fd_, &st) != 0) return fail(std::strerror(errno));
  const auto actual_bytes = static_cast<std::uint64_t>(st.st_size);
  if (actual_bytes < kStoreHeaderBytes) return fail("not a brick store (file too small for a header)");

  StoreHeader h{};
  if (auto r = readExactly(s->fd_, &h, sizeof h, 0); !r) return fail("reading header: " + r.error().message);
  if (std::memcmp(h.magic, kStoreMagic, sizeof kStoreMagic) != 0) return fail("not a brick store (bad magic)");
  if (h.version != kStoreVersion)
    return fail("brick store version " + std::to_string(h.version) + " is not supported (expected " +
                std::to_string(kStoreVersion) + ")");
  const std::uint32_t header_crc = h.header_crc;
  h.header_crc = 0;
  if (crc32Bytes(&h, sizeof h) != header_crc) return fail("header checksum mismatch (corrupted store)");
  h.header_crc = header_crc;
  if (h.file_bytes != actual_bytes)
    return fail("size mismatch: header says " + std::to_string(h.file_bytes) + " bytes, file has " +
                std::to_string(actual_bytes) + " (truncated or corrupted store)");

  auto layout = OctreeLayout::create({h.dims[0], h.dims[1], h.dims[2]}, h.brick_size);
  if (!layout) return fail("bad geometry: " + layout.error().message);
  s->layout_ = std::move(layout).value();
  if (s->layout_.nodeCount() != h.node_count || s->layout_.levelCount() != int(h.level_count))
    return fail("node count does not match the volume geometry (corrupted store)");
  if (h.histogram_bins == 0 || h.histogram_bins > 256 || h.histogram_lo > h.histogram_hi)
    return fail("bad histogram binning (corrupted store)");

  std::vector<StoreNodeRecord> records(h.node_count);
  const std::size_t table_bytes = records.size() * sizeof(StoreNodeRecord);
  const std::uint64_t bricks_bytes = std::uint64_t(h.node_count) * s->brickBytes();
  if (h.node_table_offset + table_bytes > actual_bytes ||
      h.histogram_entries > actual_bytes / sizeof(HistogramEntry) ||
      h.histogram_offset + h.histogram_entries * sizeof(HistogramEntry) > actual_bytes ||
      h.brick_offset + bricks_bytes > actual_bytes)
    return fail("section offsets beyond the end of the file (corrupted store)");
  if (auto r = readExactly(s->fd_, records.data(), table_bytes, h.node_table_offset); !r)
    return fail("reading node table: " + r.error().message);
  if (crc32Bytes(records.data(), table_bytes) != h.node_table_crc)
    return fail("node table checksum mismatch (corrupted store)");
  auto packed = packHistograms(s->fd_, h, records);
  if (!packed) return fail(packed.error().message);
  s->packed_ = std::move(packed).value();
  s->header_ = h;
  s->records_.resize(records.size());
  for (std::size_t i = 0; i < records.size(); ++i) {
    const StoreNodeRecord& r = records[i];
    s->records_[i] = {r.own_min, r.own_max, r.subtree_min, r.subtree_max, r.brick_crc};
  }

  s->binning_ = {h.histogram_lo, h.histogram_hi, h.histogram_bins};
  s->brick_offset_ = h.brick_offset;
  s->file_bytes_ = actual_bytes;
  if (auto d = openDirect(path, s->fd_, s->direct_fd_, s->direct_align_); !d) s->direct_error_ = d.error().message;
  VolumeInfo& info = s->info_;
  info.dims = {h.dims[0], h.dims[1], h.dims[2]};
  info.spacing = {h.spacing[0], h.spacing[1], h.spacing[2]};
  std::memcpy(&info.physical_from_index[0][0], h.physical_from_index, sizeof h.physical_from_index);
  info.mapping.offset = h.mapping_offset;
  info.mapping.scale = h.mapping_scale;
  info.mapping.unit = fixedString(h.unit, sizeof h.unit);
  info.description = fixedString(h.description, sizeof h.description);
  return s;
}

std::size_t BrickStore::brickSamples() const {
  const std::size_t b = layout_.brickSize();
  return b * b * b;
}

void BrickStore::releaseHistograms() {
  packed_ = Packed{};  // the vectors' memory goes (swap with empty ones)
  released_ = true;
}

Expected<BrickStore::Packed> BrickStore::reloadHistograms() const {
  std::vector<StoreNodeRecord> records(header_.node_count);
  const std::size_t table_bytes = records.size() * sizeof(StoreNodeRecord);
  if (auto r = readExactly(fd_, records.data(), table_bytes, header_.node_table_offset); !r)
    return makeError("reading node table: " + r.error().message);
  if (crc32Bytes(records.data(), table_bytes) != header_.node_table_crc)
    return makeError("node table checksum mismatch (the store changed since it was opened)");
  return packHistograms(fd_, header_, records);
}

const BrickStore::Packed& BrickStore::histograms(Packed& temp) const {
  if (!released_) return packed_;
  auto again = reloadHistograms();
  if (!again) {
    std::fprintf(stderr, "volroam: warning: %s: the histograms cannot be read again (%s): D is 0 for every node\n",
                 path_.string().c_str(), again.error().message.c_str());
    temp = Packed{};
  } else {
    temp = std::move(again).value();
  }
  return temp;
}

std::vector<HistogramEntry> BrickStore::histogram(std::uint32_t id) const {
  std::vector<HistogramEntry> out;
  Packed temp;
  decodeHistogram(histograms(temp), id, [&](const HistogramEntry& e) { out.push_back(e); });
  return out;
}

std::vector<double> BrickStore::distortions(const TransferFunction& tf) const {
  const std::vector<double> delta = deltaMatrix(binning_, tf, info_.mapping);
  Packed temp;
  const Packed& packed = histograms(temp);
  std::vector<HistogramEntry> buffer;  // one node's entries, reused
  return nodeDistortions(layout_, delta, [&](std::uint32_t id) {
    buffer.clear();
    decodeHistogram(packed, id, [&](const HistogramEntry& e) { buffer.push_back(e); });
    return std::span<const HistogramEntry>(buffer);
  });
}

std::vector<std::uint8_t> BrickStore::transparency(const TransferFunction& tf) const {
  const OpacityPrefix prefix(tf, info_.mapping);
  std::vector<std::uint8_t> t(records_.size());
  for (std::size_t i = 0; i < records_.size(); ++i)
    t[i] = prefix.transparent(records_[i].subtree_min, records_[i].subtree_max);
  return t;
}

Status BrickStore::readBrick(std::uint32_t id, Scalar* out) const { return readBricks(id, 1, out); }

Status BrickStore::directIoStatus() const {
  if (direct_fd_ < 0) return makeError(path_.string() + ": direct reads: " + direct_error_);
  return Ok{};
}

Status BrickStore::readBricks(std::uint32_t first, std::uint32_t count, Scalar* out, IoPath io) const {
  VR_CHECK(std::uint64_t(first) + count <= records_.size(), "readBricks: node id out of range");
  const std::size_t bytes = brickBytes();
  const std::uint64_t offset = brick_offset_ + std::uint64_t(first) * bytes;
  Status r = Ok{};
  if (io == IoPath::Buffered) {
    r = readExactly(fd_, out, bytes * count, offset);
  } else {
    if (auto d = directIoStatus(); !d) return d;
    const std::uint64_t a = direct_align_;
    const std::uint64_t lo = offset / a * a, hi = (offset + bytes * count + a - 1) / a * a;
    const std::size_t span = static_cast<std::size_t>(hi - lo), need = static_cast<std::size_t>(offset + bytes * count - lo);
    if (lo == offset && span == need && reinterpret_cast<std::uintptr_t>(out) % a == 0) {
      r = readDirect(direct_fd_, out, span, need, lo);
    } else {  // the aligned superset into this thread's bounce buffer
      thread_local std::unique_ptr<AlignedBuffer> bounce;
      if (!bounce || bounce->alignment() != a) bounce = std::make_unique<AlignedBuffer>(a);
      char* p = static_cast<char*>(bounce->reserve(span));
      r = readDirect(direct_fd_, p, span, need, lo);
      if (r) std::memcpy(out, p + (offset - lo), bytes * count);
    }
  }
  if (!r)
    return makeError(path_.string() + ": reading bricks " + std::to_string(first) + ".." +
                     std::to_string(first + count - 1) + ": " + r.error().message);
  for (std::uint32_t k = 0; k < count; ++k) {
    const auto* brick = reinterpret_cast<const char*>(out) + k * bytes;
    if (crc32Bytes(brick, bytes) != records_[first + k].brick_crc)
      return makeError(path_.string() + ": brick " + std::to_string(first + k) +
                       " fails its checksum (corrupted store)");
  }
  return Ok{};
}

Status BrickStore::setReadahead(bool on) const {
  const int err = ::posix_fadvise(fd_, 0, 0, on ? POSIX_FADV_NORMAL : POSIX_FADV_RANDOM);
  if (err != 0) return makeError(path_.string() + ": posix_fadvise: " + std::strerror(err));
  return Ok{};
}

Status BrickStore::checkUnchanged() const {
  struct stat open_st {}, path_st {};
  if (::fstat(fd_, &open_st) != 0)
    return makeError(path_.string() + ": brick store cannot be examined: " + std::strerror(errno));
  if (static_cast<std::uint64_t>(open_st.st_size) != file_bytes_)
    return makeError(path_.string() + ": brick store was truncated during the session (" +
                     std::to_string(open_st.st_size) + " of " + std::to_string(file_bytes_) + " bytes left)");
  if (::stat(path_.c_str(), &path_st) != 0)
    return makeError(path_.string() + ": brick store vanished during the session (" + std::strerror(errno) + ")");
  if (path_st.st_dev != open_st.st_dev || path_st.st_ino != open_st.st_ino)
    return makeError(path_.string() + ": brick store was replaced by another file during the session");
  return Ok{};
}

}  // namespace volroam
