// The octree layout, the streaming brick builder and the brick store, against a direct
// in-memory reference: down-sampling, aprons (seamless levels), ranges, joint histograms,
// D(b) from histograms against D(b) from the voxels, block monotonicity, bad stores.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <fstream>

#include "tests/test_support.h"
#include "volume/brick_builder.h"
#include "volume/brick_store.h"
#include "volume/colour.h"
#include "volume/error_metric.h"

namespace volroam {
namespace {

using test::ScratchDir;

// A deterministic test volume with structure at several scales.
std::unique_ptr<InMemoryVolume> makeVolume(glm::u32vec3 d) {
  VolumeInfo info;
  info.dims = d;
  info.description = "test pattern";
  std::vector<Scalar> v(info.voxelCount());
  for (std::uint32_t z = 0; z < d.z; ++z)
    for (std::uint32_t y = 0; y < d.y; ++y)
      for (std::uint32_t x = 0; x < d.x; ++x) {
        const double f = 1000.0 + 800.0 * std::sin(0.31 * x) * std::cos(0.17 * y + 0.05 * z) +
                         ((x * 7 + y * 13 + z * 29) % 11) * 20.0 + (x > d.x / 2 && y < d.y / 3 ? 1500.0 : 0.0);
        v[(std::size_t(z) * d.y + y) * d.x + x] = static_cast<Scalar>(f);
      }
  return std::make_unique<InMemoryVolume>(info, std::move(v));
}

// Level L of the pyramid computed directly (2x2x2 box averages of the level below, rounded).
std::vector<std::vector<Scalar>> pyramid(const InMemoryVolume& vol, const OctreeLayout& layout) {
  std::vector<std::vector<Scalar>> levels(layout.levelCount());
  levels[layout.finest()] = vol.samples();
  for (int l = layout.finest() - 1; l >= 0; --l) {
    const glm::u32vec3 fd = layout.levelDims(l + 1), cd = layout.levelDims(l);
    levels[l].resize(std::size_t(cd.x) * cd.y * cd.z);
    for (std::uint32_t z = 0; z < cd.z; ++z)
      for (std::uint32_t y = 0; y < cd.y; ++y)
        for (std::uint32_t x = 0; x < cd.x; ++x) {
          std::uint32_t sum = 0, n = 0;
          for (std::uint32_t dz = 0; dz < 2; ++dz)
            for (std::uint32_t dy = 0; dy < 2; ++dy)
              for (std::uint32_t dx = 0; dx < 2; ++dx) {
                const glm::u32vec3 p{2 * x + dx, 2 * y + dy, 2 * z + dz};
                if (p.x >= fd.x || p.y >= fd.y || p.z >= fd.z) continue;
                sum += levels[l + 1][(std::size_t(p.z) * fd.y + p.y) * fd.x + p.x];
                ++n;
              }
          levels[l][(std::size_t(z) * cd.y + y) * cd.x + x] = static_cast<Scalar>((sum + n / 2) / n);
        }
  }
  return levels;
}

struct Built {
  ScratchDir dir{"store"};
  std::unique_ptr<InMemoryVolume> volume;
  std::unique_ptr<BrickStore> store;
};

std::unique_ptr<Built> build(glm::u32vec3 dims, std::uint32_t brick, std::uint32_t bins = 64) {
  auto b = std::make_unique<Built>();
  b->volume = makeVolume(dims);
  BuildOptions options;
  options.brick_size = brick;
  options.histogram_bins = bins;
  auto stats = buildBrickStore(*b->volume, b->dir / "v.vrs", options);
  EXPECT_TRUE(stats.ok()) << stats.error().message;
  auto store = BrickStore::open(b->dir / "v.vrs");
  EXPECT_TRUE(store.ok()) << store.error().message;
  if (store.ok()) b->store = std::move(store).value();
  return b;
}

TEST(OctreeLayout, EveryVoxelCoveredOncePerLevelAndLinksConsistent) {
  for (glm::u32vec3 dims : {glm::u32vec3{1, 1, 1}, {30, 30, 30}, {31, 7, 64}, {100, 61, 45}}) {
    auto layout = OctreeLayout::create(dims, 32);
    ASSERT_TRUE(layout.ok());
    EXPECT_EQ(layout->node(0).level, 0);
    EXPECT_EQ(layout->levelBricks(0), glm::u32vec3(1));
    for (int l = 0; l < layout->levelCount(); ++l) {
      std::uint64_t covered = 0;
      for (std::uint32_t id = layout->levelBegin(l); id < layout->levelBegin(l + 1); ++id) {
        const OctreeNode& n = layout->node(id);
        EXPECT_EQ(n.level, l);
        EXPECT_EQ(layout->nodeId(l, n.coord), id);
        covered += n.voxels();
        EXPECT_GT(n.voxels(), 0u) << "empty node at the border";
        if (l > 0) {
          const OctreeNode& p = layout->node(n.parent);
          EXPECT_EQ(p.coord, n.coord / 2u);
          EXPECT_TRUE(glm::all(glm::greaterThanEqual(n.voxel_lo, p.voxel_lo)));
          EXPECT_TRUE(glm::all(glm::lessThanEqual(n.voxel_hi, p.voxel_hi)));
        }
        for (std::uint32_t c = layout->firstChild(id); c < layout->firstChild(id) + layout->childCount(id); ++c)
          EXPECT_EQ(layout->node(c).parent, id);
        EXPECT_EQ(n.isLeaf(), l == layout->finest());
      }
      EXPECT_EQ(covered, layout->voxelCount()) << "level " << l;
    }
  }
}

TEST(OctreeLayout, BordersAndLevelSizes) {
  auto layout = OctreeLayout::create({100, 61, 45}, 32);  // interior 30
  ASSERT_TRUE(layout.ok());
  EXPECT_EQ(layout->finest(), 2);  // 30 * 4 >= 100
  EXPECT_EQ(layout->levelBricks(2), glm::u32vec3(4, 3, 2));
  EXPECT_EQ(layout->levelDims(1), glm::u32vec3(50, 31, 23));
  const OctreeNode& corner = layout->node(layout->nodeId(2, {3, 2, 1}));
  EXPECT_EQ(corner.voxel_lo, glm::u32vec3(90, 60, 30));
  EXPECT_EQ(corner.voxel_hi, glm::u32vec3(100, 61, 45));
  EXPECT_FALSE(OctreeLayout::create({0, 1, 1}).ok());
  EXPECT_FALSE(OctreeLayout::create({8, 8, 8}, 3).ok());
}

TEST(BrickStore, BricksMatchDirectPyramidWithAprons) {
  auto b = build({45, 37, 29}, 8);  // interior 6: several levels, odd sizes, partial borders
  ASSERT_TRUE(b->store);
  const OctreeLayout& layout = b->store->layout();
  const auto levels = pyramid(*b->volume, layout);
  const std::uint32_t B = layout.brickSize(), C = layout.interior();
  std::vector<Scalar> brick(b->store->brickSamples());
  for (std::uint32_t id = 0; id < layout.nodeCount(); ++id) {
    const OctreeNode& n = layout.node(id);
    ASSERT_TRUE(b->store->readBrick(id, brick.data()).ok());
    const glm::u32vec3 ld = layout.levelDims(n.level);
    const auto& lv = levels[n.level];
    Scalar lo = 65535, hi = 0;
    for (std::uint32_t k = 0; k < B; ++k)
      for (std::uint32_t j = 0; j < B; ++j)
        for (std::uint32_t i = 0; i < B; ++i) {
          auto clampi = [](std::int64_t v, std::uint32_t d) { return std::uint32_t(std::clamp<std::int64_t>(v, 0, d - 1)); };
          const std::uint32_t x = clampi(std::int64_t(n.coord.x) * C - 1 + i, ld.x);
          const std::uint32_t y = clampi(std::int64_t(n.coord.y) * C - 1 + j, ld.y);
          const std::uint32_t z = clampi(std::int64_t(n.coord.z) * C - 1 + k, ld.z);
          const Scalar expected = lv[(std::size_t(z) * ld.y + y) * ld.x + x];
          ASSERT_EQ(brick[(std::size_t(k) * B + j) * B + i], expected) << "node " << id << " sample " << i << "," << j << "," << k;
          lo = std::min(lo, expected);
          hi = std::max(hi, expected);
        }
    EXPECT_EQ(b->store->record(id).own_min, lo);
    EXPECT_EQ(b->store->record(id).own_max, hi);
    EXPECT_LE(b->store->record(id).subtree_min, lo);
    EXPECT_GE(b->store->record(id).subtree_max, hi);
  }
  // Subtree ranges enclose the children's.
  for (std::uint32_t id = 0; id < layout.nodeCount(); ++id)
    for (std::uint32_t cid = layout.firstChild(id); cid < layout.firstChild(id) + layout.childCount(id); ++cid) {
      EXPECT_LE(b->store->record(id).subtree_min, b->store->record(cid).subtree_min);
      EXPECT_GE(b->store->record(id).subtree_max, b->store->record(cid).subtree_max);
    }
}

// Trilinear sample of a brick at brick-local continuous coordinates (sample centres at integers).
double sampleBrick(const std::vector<Scalar>& brick, std::uint32_t B, glm::dvec3 p) {
  glm::dvec3 f = glm::floor(p);
  f = glm::clamp(f, glm::dvec3(0.0), glm::dvec3(B - 2.0));
  const glm::dvec3 w = glm::clamp(p - f, 0.0, 1.0);
  const glm::u32vec3 i(f);
  auto at = [&](std::uint32_t x, std::uint32_t y, std::uint32_t z) {
    return double(brick[(std::size_t(z) * B + y) * B + x]);
  };
  double r = 0.0;
  for (int dz = 0; dz < 2; ++dz)
    for (int dy = 0; dy < 2; ++dy)
      for (int dx = 0; dx < 2; ++dx)
        r += (dx ? w.x : 1 - w.x) * (dy ? w.y : 1 - w.y) * (dz ? w.z : 1 - w.z) * at(i.x + dx, i.y + dy, i.z + dz);
  return r;
}

TEST(BrickStore, SeamlessAcrossSameLevelBricks) {
  auto b = build({40, 40, 40}, 8);
  ASSERT_TRUE(b->store);
  const OctreeLayout& layout = b->store->layout();
  const std::uint32_t B = layout.brickSize(), C = layout.interior();
  const int l = layout.finest();
  std::vector<Scalar> a(b->store->brickSamples()), n(b->store->brickSamples());
  ASSERT_TRUE(b->store->readBrick(layout.nodeId(l, {1, 2, 3}), a.data()).ok());
  ASSERT_TRUE(b->store->readBrick(layout.nodeId(l, {2, 2, 3}), n.data()).ok());
  // Points in the half-sample gap between the two bricks' interiors (x between C and C+1 in A's
  // local coordinates = between 0 and 1 in B's): both bricks must reconstruct the same value.
  for (double x = C; x <= C + 1.0; x += 0.125)
    for (double y = 1.0; y <= C; y += 0.7)
      for (double z = 1.0; z <= C; z += 0.9)
        EXPECT_NEAR(sampleBrick(a, B, {x, y, z}), sampleBrick(n, B, {x - C, y, z}), 1e-9);
}

// Direct joint histogram and D(b) of one coarse node from the original voxels.
struct Direct {
  std::vector<std::uint64_t> counts;
  double d = 0.0;
};

Direct directNode(const Built& b, std::uint32_t id, const TransferFunction* tf) {
  const OctreeLayout& layout = b.store->layout();
  const OctreeNode& n = layout.node(id);
  const HistogramBinning bins = b.store->binning();
  const std::uint32_t B = layout.brickSize(), C = layout.interior(), f = layout.scale(n.level);
  std::vector<Scalar> brick(b.store->brickSamples());
  EXPECT_TRUE(b.store->readBrick(id, brick.data()).ok());
  Direct out;
  out.counts.assign(std::size_t(bins.bins) * bins.bins, 0);
  const ValueMapping& m = b.store->info().mapping;
  for (std::uint32_t z = n.voxel_lo.z; z < n.voxel_hi.z; ++z)
    for (std::uint32_t y = n.voxel_lo.y; y < n.voxel_hi.y; ++y)
      for (std::uint32_t x = n.voxel_lo.x; x < n.voxel_hi.x; ++x) {
        const glm::dvec3 u = (glm::dvec3(x, y, z) + 0.5) / double(f) - 0.5 - glm::dvec3(n.coord * C) + 1.0;
        const double rec = sampleBrick(brick, B, u);
        const Scalar orig = b.volume->at(x, y, z);
        ++out.counts[std::size_t(bins.bin(orig)) * bins.bins + bins.bin(Scalar(std::lround(rec)))];
        if (tf)
          out.d += deltaELuv(linearRgbToLuv(tf->premultiplied(m.toData(orig))),
                             linearRgbToLuv(tf->premultiplied(m.toData(rec))));
      }
  return out;
}

TEST(ErrorMetric, HistogramsMatchDirectCountsAndFinestIsEmpty) {
  auto b = build({50, 44, 38}, 8, 32);
  ASSERT_TRUE(b->store);
  const OctreeLayout& layout = b->store->layout();
  for (std::uint32_t id = 0; id < layout.nodeCount(); ++id) {
    const auto h = b->store->histogram(id);
    if (layout.node(id).level == layout.finest()) {
      EXPECT_TRUE(h.empty());
      continue;
    }
    const Direct direct = directNode(*b, id, nullptr);
    std::uint64_t total = 0, mismatched = 0;
    std::vector<std::uint64_t> stored(direct.counts.size(), 0);
    for (const HistogramEntry& e : h) stored[e.cell] = e.count;
    for (std::size_t c = 0; c < stored.size(); ++c) {
      total += stored[c];
      mismatched += stored[c] > direct.counts[c] ? stored[c] - direct.counts[c] : direct.counts[c] - stored[c];
    }
    EXPECT_EQ(total, layout.node(id).voxels()) << "node " << id;
    // float vs double reconstruction may round a few exact .5 ties differently.
    EXPECT_LE(mismatched, total / 500 + 2) << "node " << id;
  }
}

TEST(ErrorMetric, DistortionFromHistogramsAgreesWithVoxels) {
  auto b = build({48, 48, 48}, 10, 128);
  ASSERT_TRUE(b->store);
  auto tf = TransferFunction::create({{0, {0, 0, 0, 0}}, {800, {0.9, 0.3, 0.1, 0.2}},
                                      {1800, {1, 1, 0.8, 0.7}}, {4000, {1, 1, 1, 0.9}}},
                                     ColourSpace::LinearRec709);
  ASSERT_TRUE(tf.ok());
  const OctreeLayout& layout = b->store->layout();
  const auto delta = deltaMatrix(b->store->binning(), *tf, b->store->info().mapping);
  double sum_hist = 0.0, sum_direct = 0.0;
  for (std::uint32_t id = 0; id < layout.levelBegin(layout.finest()); ++id) {
    const double from_hist = distortion(b->store->histogram(id), delta);
    const double direct = directNode(*b, id, &*tf).d;
    EXPECT_NEAR(from_hist, direct, 0.15 * direct + 1.0) << "node " << id;
    sum_hist += from_hist;
    sum_direct += direct;
  }
  EXPECT_GT(sum_direct, 0.0);
  EXPECT_NEAR(sum_hist / sum_direct, 1.0, 0.08);
  // D = 0 at the finest level, block monotonicity everywhere.
  const auto d = b->store->distortions(*tf);
  for (std::uint32_t id = 0; id < layout.nodeCount(); ++id) {
    const OctreeNode& n = layout.node(id);
    if (n.isLeaf()) {
      EXPECT_EQ(d[id], 0.0);
    }
    double children = 0.0;
    for (std::uint32_t c = n.first_child; c < n.first_child + n.child_count; ++c) children += d[c];
    EXPECT_GE(d[id], children);
  }
}

TEST(ErrorMetric, BlockMonotonicityRaisesParents) {
  auto layout = OctreeLayout::create({60, 30, 30}, 32);  // root + 2 children
  ASSERT_TRUE(layout.ok());
  ASSERT_EQ(layout->nodeCount(), 3u);
  std::vector<double> d{1.0, 2.0, 3.0};
  enforceBlockMonotonicity(*layout, d);
  EXPECT_EQ(d[0], 5.0);
  d = {9.0, 2.0, 3.0};
  enforceBlockMonotonicity(*layout, d);
  EXPECT_EQ(d[0], 9.0);
}

TEST(ErrorMetric, ImportanceFromPointOfInterest) {
  EXPECT_EQ(importance({0.5, 0.5, 0.5}, {0, 0, 0}, {1, 1, 1}), 1.0);
  const double diag = std::sqrt(3.0);
  EXPECT_NEAR(importance({3, 0.5, 0.5}, {0, 0, 0}, {1, 1, 1}), diag / (diag + 2.0), 1e-12);
  EXPECT_LT(importance({30, 0, 0}, {0, 0, 0}, {1, 1, 1}), importance({3, 0, 0}, {0, 0, 0}, {1, 1, 1}));
}

TEST(BrickStore, TransparencyFollowsSubtreeRanges) {
  auto b = build({40, 40, 40}, 8);
  ASSERT_TRUE(b->store);
  auto none = TransferFunction::create({{0, {0, 0, 0, 0}}, {70000, {0, 0, 0, 0}}});
  auto all = TransferFunction::create({{0, {1, 1, 1, 0.5}}, {70000, {1, 1, 1, 0.5}}});
  ASSERT_TRUE(none.ok() && all.ok());
  for (auto t : b->store->transparency(*none)) EXPECT_EQ(t, 1);
  for (auto t : b->store->transparency(*all)) EXPECT_EQ(t, 0);
  // A parent is transparent only if every child is.
  auto high = TransferFunction::create({{0, {0, 0, 0, 0}}, {2400, {0, 0, 0, 0}}, {2600, {1, 1, 1, 1}}});
  ASSERT_TRUE(high.ok());
  const auto t = b->store->transparency(*high);
  const OctreeLayout& layout = b->store->layout();
  for (std::uint32_t id = 0; id < layout.nodeCount(); ++id)
    for (std::uint32_t c = layout.node(id).first_child; c < layout.node(id).first_child + layout.node(id).child_count; ++c)
      if (t[id]) {
        EXPECT_TRUE(t[c]);
      }
}

// ---- Bad stores and atomic output ----

std::string readAllBytes(const std::filesystem::path& p) {
  std::ifstream in(p, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), {}};
}

TEST(BrickStore, TruncatedCorruptedAndForeignFilesAreRejected) {
  auto b = build({40, 40, 40}, 8);
  ASSERT_TRUE(b->store);
  const auto path = b->dir / "v.vrs";
  const std::string bytes = readAllBytes(path);

  test::writeFile(b->dir / "trunc.vrs", bytes.substr(0, bytes.size() - 100));
  auto t = BrickStore::open(b->dir / "trunc.vrs");
  ASSERT_FALSE(t.ok());
  EXPECT_NE(t.error().message.find("truncated"), std::string::npos) << t.error().message;
  EXPECT_NE(t.error().message.find("trunc.vrs"), std::string::npos);

  std::string header = bytes;
  header[40] ^= 0x5a;
  test::writeFile(b->dir / "header.vrs", header);
  auto h = BrickStore::open(b->dir / "header.vrs");
  ASSERT_FALSE(h.ok());
  EXPECT_NE(h.error().message.find("checksum"), std::string::npos) << h.error().message;

  test::writeFile(b->dir / "foreign.vrs", std::string(8192, 'x'));
  auto f = BrickStore::open(b->dir / "foreign.vrs");
  ASSERT_FALSE(f.ok());
  EXPECT_NE(f.error().message.find("not a brick store"), std::string::npos);

  // A flipped byte inside brick 3: the store opens, that brick (and only it) fails its checksum.
  std::string brick = bytes;
  brick[kStoreHeaderBytes + 3 * b->store->brickBytes() + 17] ^= 0x01;
  test::writeFile(b->dir / "brick.vrs", brick);
  auto s = BrickStore::open(b->dir / "brick.vrs");
  ASSERT_TRUE(s.ok()) << s.error().message;
  std::vector<Scalar> out(s.value()->brickSamples() * 8);
  EXPECT_TRUE(s.value()->readBrick(2, out.data()).ok());
  auto bad = s.value()->readBrick(3, out.data());
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.error().message.find("brick 3 fails its checksum"), std::string::npos) << bad.error().message;
  EXPECT_FALSE(s.value()->readBricks(1, 4, out.data()).ok());
}

// The store's sections as the file holds them (the reference the packed histograms must match).
struct RawStore {
  StoreHeader header{};
  std::vector<StoreNodeRecord> records;
  std::vector<HistogramEntry> entries;
};
RawStore readRaw(const std::string& bytes) {
  RawStore r;
  std::memcpy(&r.header, bytes.data(), sizeof r.header);
  r.records.resize(r.header.node_count);
  std::memcpy(r.records.data(), bytes.data() + r.header.node_table_offset, r.records.size() * sizeof(StoreNodeRecord));
  r.entries.resize(r.header.histogram_entries);
  std::memcpy(r.entries.data(), bytes.data() + r.header.histogram_offset, r.entries.size() * sizeof(HistogramEntry));
  return r;
}
// Writes `raw` back into `bytes` with every checksum recomputed: a store whose only fault is the
// one `raw` was given (the checks behind the checksums must find it).
std::string withSections(std::string bytes, RawStore raw) {
  raw.header.node_table_crc = crc32Bytes(raw.records.data(), raw.records.size() * sizeof(StoreNodeRecord));
  raw.header.histogram_crc = crc32Bytes(raw.entries.data(), raw.entries.size() * sizeof(HistogramEntry));
  raw.header.header_crc = 0;
  raw.header.header_crc = crc32Bytes(&raw.header, sizeof raw.header);
  std::memcpy(bytes.data(), &raw.header, sizeof raw.header);
  std::memcpy(bytes.data() + raw.header.node_table_offset, raw.records.data(), raw.records.size() * sizeof(StoreNodeRecord));
  std::memcpy(bytes.data() + raw.header.histogram_offset, raw.entries.data(), raw.entries.size() * sizeof(HistogramEntry));
  return bytes;
}

// open() keeps the histograms packed (varint cell deltas and counts, read in chunks): every node's
// decoded entries are the file's, in its order, and D is bit-identical to D from the file's entries.
TEST(BrickStore, PackedHistogramsDecodeToTheStoredEntries) {
  auto b = build({112, 112, 112}, 8, 64);
  ASSERT_TRUE(b->store);
  const RawStore raw = readRaw(readAllBytes(b->dir / "v.vrs"));
  const OctreeLayout& layout = b->store->layout();
  ASSERT_EQ(raw.records.size(), layout.nodeCount());
  // The section spans several chunks and some node's entries cross a chunk's end (read again).
  constexpr std::uint64_t chunk = BrickStore::kHistogramChunkEntries;
  ASSERT_GT(raw.entries.size(), 2 * chunk);
  std::size_t crossing = 0;
  for (const StoreNodeRecord& r : raw.records)
    if (r.histogram_count > 0 && r.histogram_first / chunk != (r.histogram_first + r.histogram_count - 1) / chunk) ++crossing;
  ASSERT_GT(crossing, 0u);

  std::uint64_t decoded = 0;
  for (std::uint32_t id = 0; id < layout.nodeCount(); ++id) {
    const StoreNodeRecord& r = raw.records[id];
    const std::vector<HistogramEntry> h = b->store->histogram(id);
    ASSERT_EQ(h.size(), r.histogram_count) << "node " << id;
    for (std::size_t i = 0; i < h.size(); ++i) {
      const HistogramEntry& e = raw.entries[r.histogram_first + i];
      ASSERT_EQ(h[i].cell, e.cell) << "node " << id << " entry " << i;
      ASSERT_EQ(h[i].reserved, e.reserved) << "node " << id << " entry " << i;
      ASSERT_EQ(h[i].count, e.count) << "node " << id << " entry " << i;
    }
    decoded += h.size();
    // The ranges kept in RAM are the record's.
    const StoreNodeRanges& kept = b->store->record(id);
    EXPECT_EQ(kept.own_min, r.own_min);
    EXPECT_EQ(kept.own_max, r.own_max);
    EXPECT_EQ(kept.subtree_min, r.subtree_min);
    EXPECT_EQ(kept.subtree_max, r.subtree_max);
    EXPECT_EQ(kept.brick_crc, r.brick_crc);
  }
  EXPECT_EQ(decoded, raw.entries.size());
  EXPECT_LT(b->store->histogramBytes(), raw.entries.size() * sizeof(HistogramEntry));

  auto tf = TransferFunction::create({{0, {0, 0, 0, 0}}, {800, {0.9, 0.3, 0.1, 0.2}},
                                      {1800, {1, 1, 0.8, 0.7}}, {4000, {1, 1, 1, 0.9}}},
                                     ColourSpace::LinearRec709);
  ASSERT_TRUE(tf.ok());
  const auto delta = deltaMatrix(b->store->binning(), *tf, b->store->info().mapping);
  const std::vector<double> from_file = nodeDistortions(layout, delta, [&](std::uint32_t id) {
    const StoreNodeRecord& r = raw.records[id];
    return std::span<const HistogramEntry>(raw.entries.data() + r.histogram_first, r.histogram_count);
  });
  const std::vector<double> d = b->store->distortions(*tf);
  ASSERT_EQ(d.size(), from_file.size());
  std::size_t positive = 0;
  for (std::size_t id = 0; id < d.size(); ++id) {
    EXPECT_EQ(std::memcmp(&d[id], &from_file[id], sizeof(double)), 0) << "node " << id << ": " << d[id] << " vs " << from_file[id];
    positive += d[id] > 0.0;
  }
  EXPECT_GT(positive, layout.levelBegin(layout.finest()) / 2) << "D must not be trivially 0";

  // Released (a session once its D is computed): no histogram bytes held, and D and the
  // histograms read from the file again are the same, bit for bit.
  EXPECT_TRUE(b->store->histogramsHeld());
  b->store->releaseHistograms();
  EXPECT_FALSE(b->store->histogramsHeld());
  EXPECT_EQ(b->store->histogramBytes(), 0u);
  const std::vector<double> again = b->store->distortions(*tf);
  ASSERT_EQ(again.size(), d.size());
  for (std::size_t id = 0; id < d.size(); ++id)
    ASSERT_EQ(std::memcmp(&again[id], &d[id], sizeof(double)), 0) << "node " << id;
  for (std::uint32_t id : {0u, 1u, layout.levelBegin(layout.finest()) - 1}) {
    const StoreNodeRecord& r = raw.records[id];
    const std::vector<HistogramEntry> h = b->store->histogram(id);
    ASSERT_EQ(h.size(), r.histogram_count) << "node " << id;
    for (std::size_t i = 0; i < h.size(); ++i) EXPECT_EQ(h[i].count, raw.entries[r.histogram_first + i].count);
  }
  EXPECT_EQ(b->store->histogramBytes(), 0u) << "a reload is temporary";
  // The file changed under the released store: the reload fails its checksum, says so, and takes
  // no histogram (D = 0) instead of wrong ones; the store's bricks still read.
  {
    std::fstream f(b->dir / "v.vrs", std::ios::in | std::ios::out | std::ios::binary);
    const auto at = std::streamoff(raw.header.histogram_offset + 5);
    f.seekg(at);
    const char was = static_cast<char>(f.get());
    f.seekp(at);
    f.put(static_cast<char>(was ^ 0x5a));
  }
  const std::vector<double> broken = b->store->distortions(*tf);
  ASSERT_EQ(broken.size(), d.size());
  for (double x : broken) ASSERT_EQ(x, 0.0);
  std::vector<Scalar> brick(b->store->brickSamples());
  EXPECT_TRUE(b->store->readBrick(0, brick.data()).ok());
}

// The node table's and the histograms' checks: flipped bytes fail the checksums; faults behind
// valid checksums (a histogram range past the section, also one whose end wraps around, a cell
// out of range, a reserved field that is not 0, a section size that wraps around) are named too.
TEST(BrickStore, CorruptedNodeTableAndHistogramsAreRejected) {
  auto b = build({40, 40, 40}, 8);
  ASSERT_TRUE(b->store);
  const std::string bytes = readAllBytes(b->dir / "v.vrs");
  const RawStore raw = readRaw(bytes);
  ASSERT_GT(raw.entries.size(), 10u);
  std::uint32_t with = 0;  // a node with a histogram
  while (raw.records[with].histogram_count == 0) ++with;
  auto expectRejected = [&](const std::string& name, const std::string& file, const std::string& message) {
    test::writeFile(b->dir / name, file);
    auto s = BrickStore::open(b->dir / name);
    ASSERT_FALSE(s.ok()) << name;
    EXPECT_NE(s.error().message.find(message), std::string::npos) << name << ": " << s.error().message;
    EXPECT_NE(s.error().message.find(name), std::string::npos) << s.error().message;
  };
  std::string flipped = bytes;
  flipped[raw.header.histogram_offset + (raw.entries.size() / 2) * sizeof(HistogramEntry) + 8] ^= 0x10;
  expectRejected("hist-flip.vrs", flipped, "histogram checksum mismatch (corrupted store)");
  flipped = bytes;
  flipped[raw.header.node_table_offset + 5 * sizeof(StoreNodeRecord) + 2] ^= 0x01;
  expectRejected("table-flip.vrs", flipped, "node table checksum mismatch (corrupted store)");

  RawStore r = raw;
  r.records[with].histogram_count = static_cast<std::uint32_t>(raw.entries.size() - r.records[with].histogram_first + 1);
  expectRejected("beyond.vrs", withSections(bytes, r), "node " + std::to_string(with) + ": histogram beyond its section");
  r = raw;
  r.records[with].histogram_first = ~std::uint64_t(0) - 1;  // first + count wraps around to a small number
  expectRejected("wraps.vrs", withSections(bytes, r), "node " + std::to_string(with) + ": histogram beyond its section");
  r = raw;
  r.entries[raw.records[with].histogram_first].cell = raw.header.histogram_bins * raw.header.histogram_bins;
  expectRejected("cell.vrs", withSections(bytes, r), "node " + std::to_string(with) + ": histogram cell out of range");
  r = raw;
  r.entries[raw.records[with].histogram_first + 1].reserved = 1;
  expectRejected("reserved.vrs", withSections(bytes, r), "node " + std::to_string(with) + ": histogram entry's reserved field is not 0");
  r = raw;
  r.header.histogram_entries = ~std::uint64_t(0) / sizeof(HistogramEntry) + 2;  // its bytes wrap around to 16
  expectRejected("entries.vrs", withSections(bytes, r), "section offsets beyond the end of the file (corrupted store)");
  // The helper itself leaves a valid store valid.
  test::writeFile(b->dir / "same.vrs", withSections(bytes, raw));
  auto same = BrickStore::open(b->dir / "same.vrs");
  EXPECT_TRUE(same.ok()) << same.error().message;
}

class FailingSource final : public VolumeSource {
 public:
  FailingSource() { info_.dims = {40, 40, 40}; }
  const VolumeInfo& info() const override { return info_; }
  Status readSlices(std::uint32_t z0, std::uint32_t count, Scalar* out) override {
    if (z0 >= 16) return makeError("input.raw: read error at slice " + std::to_string(z0));
    std::fill(out, out + std::size_t(40) * 40 * count, Scalar(100));
    return Ok{};
  }

 private:
  VolumeInfo info_;
};

TEST(BrickBuilder, FailureLeavesNoOutputAndNoTemporary) {
  ScratchDir dir("fail");
  FailingSource source;
  auto stats = buildBrickStore(source, dir / "out.vrs");
  ASSERT_FALSE(stats.ok());
  EXPECT_NE(stats.error().message.find("read error at slice 16"), std::string::npos);
  EXPECT_TRUE(std::filesystem::is_empty(dir.path())) << "left files behind";
}

}  // namespace
}  // namespace volroam
