// The brick store: one file holding every brick of the octree, per-node value ranges and joint
// histograms, each section checksummed. Bricks are in node-id order (breadth first), so the
// children of a node, a "group of bricks", are one contiguous read.
//
// File layout (little endian; docs/ARCHITECTURE.md has the table):
//   [0, 4096)            StoreHeader (CRC32 over the header with header_crc = 0)
//   node_table_offset    StoreNodeRecord[node_count]         (CRC32 in the header)
//   histogram_offset     HistogramEntry[...] of all nodes     (CRC32 in the header)
//   brick_offset         node_count bricks of B^3 uint16, x fastest; node id i at
//                        brick_offset + i * B^3 * 2           (CRC32 per brick in its record)
#pragma once

#include <cstdint>
#include <filesystem>
#include <memory>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "volume/error_metric.h"
#include "volume/expected.h"
#include "volume/octree.h"
#include "volume/volume_source.h"

namespace volroam {

inline constexpr char kStoreMagic[8] = {'V', 'R', 'S', 'T', 'O', 'R', 'E', '1'};
inline constexpr std::uint32_t kStoreVersion = 1;
inline constexpr std::uint64_t kStoreHeaderBytes = 4096;
inline constexpr std::uint64_t kStoreBrickAlign = 4096;

#pragma pack(push, 1)
struct StoreHeader {
  char magic[8];
  std::uint32_t version;
  std::uint32_t header_crc;
  std::uint32_t dims[3];
  std::uint32_t brick_size;
  std::uint32_t level_count;
  std::uint32_t node_count;
  std::uint32_t histogram_bins;
  std::uint16_t histogram_lo, histogram_hi;
  double spacing[3];
  double physical_from_index[16];  // column major
  double mapping_offset, mapping_scale;
  char unit[32];
  char description[256];
  std::uint64_t node_table_offset, histogram_offset, histogram_entries, brick_offset;
  std::uint32_t node_table_crc, histogram_crc;
  std::uint64_t file_bytes;
};

struct StoreNodeRecord {
  std::uint16_t own_min, own_max;          // over the brick's samples, apron included
  std::uint16_t subtree_min, subtree_max;  // over the node and all its descendants
  std::uint64_t histogram_first;           // index into the histogram section
  std::uint32_t histogram_count;
  std::uint32_t brick_crc;                 // CRC32 of the brick's bytes
};
#pragma pack(pop)
static_assert(sizeof(StoreNodeRecord) == 24);
// What a session keeps in RAM of a node's record (12 bytes): the histogram range is needed only
// while open() packs the histograms.
struct StoreNodeRanges {
  std::uint16_t own_min, own_max;
  std::uint16_t subtree_min, subtree_max;
  std::uint32_t brick_crc;
};
static_assert(sizeof(StoreNodeRanges) == 12);
static_assert(sizeof(StoreHeader) <= kStoreHeaderBytes);

// How the store's bricks are read: through the page cache (buffered), or with O_DIRECT, from the
// disk into the caller's memory, bypassing the page cache (no second copy of what the brick cache
// holds; the kernel's readahead does not apply).
enum class IoPath { Buffered, Direct };
std::string_view ioPathName(IoPath io);
Expected<IoPath> parseIoPath(std::string_view name);  // buffered | direct

class BrickStore {
 public:
  // Validates magic, version, checksums of header/table/histograms and the file size.
  static Expected<std::unique_ptr<BrickStore>> open(const std::filesystem::path& path);
  ~BrickStore();
  BrickStore(const BrickStore&) = delete;
  BrickStore& operator=(const BrickStore&) = delete;

  const std::filesystem::path& path() const { return path_; }
  const VolumeInfo& info() const { return info_; }
  const OctreeLayout& layout() const { return layout_; }
  const StoreNodeRanges& record(std::uint32_t id) const { return records_[id]; }
  HistogramBinning binning() const { return binning_; }
  // Node id's sparse histogram, as stored (the same entries in the same order), decoded from the
  // packed form open() keeps in RAM (issue 7's memory bound: varint cell deltas and counts,
  // about a fifth of the section's 16 bytes per entry).
  std::vector<HistogramEntry> histogram(std::uint32_t id) const;
  // Frees the packed histograms: a session that has computed D for its TF needs them no more
  // (the frame loop calls it once its cut is built). histogram() and distortions() still work
  // after it: they read and check the file's node table and histograms again (as open() did:
  // O(file's tables)), and when that fails they say so on stderr and take no histogram (D = 0).
  void releaseHistograms();
  bool histogramsHeld() const { return !released_; }
  // open() reads the histogram section in chunks of this many entries (1 MiB): a node's entries
  // that cross a chunk's end are read again from their first.
  static constexpr std::size_t kHistogramChunkEntries = std::size_t(1) << 16;
  std::uint64_t fileBytes() const { return file_bytes_; }
  // Bytes the store holds in RAM (capacities), for the memory benchmark: the node table and the
  // packed histograms with their per-node offsets.
  std::size_t nodeTableBytes() const { return records_.capacity() * sizeof(StoreNodeRanges); }
  std::size_t histogramBytes() const {
    return packed_.bytes.capacity() + packed_.offset.capacity() * sizeof(std::uint64_t);
  }
  std::size_t brickSamples() const;
  std::size_t brickBytes() const { return brickSamples() * sizeof(Scalar); }

  // D(b) of every node under `tf` (histograms x delta matrix, block monotonicity).
  std::vector<double> distortions(const TransferFunction& tf) const;
  // Node is transparent under `tf` when its subtree's [min,max] maps to zero opacity.
  std::vector<std::uint8_t> transparency(const TransferFunction& tf) const;

  // Reads one brick (brickSamples() scalars) and verifies its checksum. Thread safe.
  Status readBrick(std::uint32_t id, Scalar* out) const;
  // Reads `count` consecutive bricks (a sibling group) in one read and verifies each. Direct:
  // one O_DIRECT read of the aligned span holding them, straight into `out` when `out` and the
  // span are aligned (directAlignment()), else into a per-thread aligned buffer, then copied.
  Status readBricks(std::uint32_t first, std::uint32_t count, Scalar* out, IoPath io = IoPath::Buffered) const;
  // Direct reads work on this store's file: an error saying why not (the filesystem refuses
  // O_DIRECT), then readBricks(..., Direct) fails with it too.
  Status directIoStatus() const;
  // The alignment of a direct read's memory, offset and length (at least 4096, the page size).
  std::size_t directAlignment() const { return direct_align_; }
  // Kernel readahead on this store's open file: on (the OS default) or off (POSIX_FADV_RANDOM:
  // every read brings exactly the bytes asked for). The reads benchmark measures both.
  Status setReadahead(bool on) const;
  // The file is still the one opened, at its full size: an error when it was truncated, removed
  // or replaced since open() (a long session streams from it). Two system calls; thread safe.
  Status checkUnchanged() const;

 private:
  BrickStore() = default;
  std::filesystem::path path_;
  int fd_ = -1;
  int direct_fd_ = -1;          // the same file opened with O_DIRECT; -1 when refused
  std::string direct_error_;    // why direct_fd_ is -1
  std::size_t direct_align_ = 4096;
  VolumeInfo info_;
  OctreeLayout layout_;
  HistogramBinning binning_;
  std::vector<StoreNodeRanges> records_;
  // The histograms, packed: node id's entries are bytes[offset[id], offset[id + 1]) for
  // id < offset.size() - 1 (later ids have none: the finest level).
  struct Packed {
    std::vector<std::uint8_t> bytes;
    std::vector<std::uint64_t> offset;
  };
  Packed packed_;
  bool released_ = false;
  StoreHeader header_{};  // as read and checked by open(): where the tables are (a reload)
  static Expected<Packed> packHistograms(int fd, const StoreHeader& h, const std::vector<StoreNodeRecord>& records);
  Expected<Packed> reloadHistograms() const;
  // packed_, or (released) the histograms read again into `temp`.
  const Packed& histograms(Packed& temp) const;
  template <class Visit>
  static void decodeHistogram(const Packed& packed, std::uint32_t id, Visit&& visit);
  std::uint64_t brick_offset_ = 0, file_bytes_ = 0;
};

std::uint32_t crc32Bytes(const void* data, std::size_t bytes);

}  // namespace volroam
