// The main-memory brick cache (volume/brick_cache.h) on a small store: the cut-update hooks, the
// cache invariants (rooted subtree, S within S+, capacity) under a moving PI for both policies,
// bricks served from RAM equal to the store's, loader shutdown under load, bricks corrupted
// mid-session (logged once, the parent keeps rendering), a store truncated or removed
// mid-session (a clear fatal error), the start-up read of the top levels (both policies, its
// cap, a corrupted brick in it), and the read budget: the auto rule on its own, a cache whose
// disk turns slow (the budget follows it, for both policies), and the bounds it keeps.
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstring>
#include <fstream>
#include <iterator>
#include <set>
#include <sstream>
#include <thread>
#include <fcntl.h>
#include <sys/mman.h>
#include <sys/mount.h>
#include <unistd.h>

#include <nlohmann/json.hpp>

#include "tests/test_support.h"
#include "volume/brick_builder.h"
#include "volume/brick_cache.h"
#include "volume/file_io.h"
#include "volume/procedural.h"
#include "volume/transfer_function.h"

namespace volroam {
namespace {

using test::ScratchDir;

struct Fixture {
  ScratchDir dir{"brick_cache"};
  std::filesystem::path path = dir / "angio64.vrs";
  std::unique_ptr<BrickStore> store;
  CutTree tree;

  explicit Fixture(std::uint32_t brick = 8) {
    auto source = makeProcedural({"angio", 64, 1});
    EXPECT_TRUE(source.ok());
    BuildOptions build;
    build.brick_size = brick;
    EXPECT_TRUE(buildBrickStore(**source, path, build).ok());
    reopen();
  }
  void reopen() {
    auto s = BrickStore::open(path);
    ASSERT_TRUE(s.ok()) << s.error().message;
    store = std::move(s).value();
    auto tf = TransferFunction::load(std::string(VOLROAM_SOURCE_DIR) + "/scenes/tf/angio.json");
    ASSERT_TRUE(tf.ok()) << tf.error().message;
    tree = CutTree::fromLayout(store->layout(), store->distortions(*tf), store->transparency(*tf));
    tree.setTotalVoxels(store->layout().voxelCount());
  }
};

// A PI that sweeps through the volume (finest-voxel coordinates).
Importance movingPi(const OctreeLayout& layout, int frame) {
  const glm::dvec3 d(layout.dims());
  const double f = frame;
  return {d * (glm::dvec3(0.5) + 0.4 * glm::dvec3(std::sin(0.11 * f), std::sin(0.07 * f + 1.0), std::cos(0.05 * f))),
          1.0, {}};
}

// The GPU cut beside a cache, as CutSession drives them.
struct Session {
  CutTree tree;
  CutUpdater gpu;
  BrickCache& cache;
  std::vector<std::uint32_t> refused;  // with recordRefusedSplits: since the caller last cleared it
  Session(const CutTree& t, BrickCache& c, CutUpdateOptions options = {})
      : tree(t), gpu(tree, options), cache(c) {
    gpu.setHooks(cache.renderHooks());
  }
  Session(const Session&) = delete;  // gpu and its hooks point into this one
  // Lists in `refused` the splits the cache refuses the GPU cut, each once, in the order it asked.
  void recordRefusedSplits() {
    const CutHooks inner = cache.renderHooks();
    gpu.setHooks({.may_split =
                      [this, inner](std::uint32_t b) {
                        const bool ok = inner.may_split(b);
                        if (!ok && std::find(refused.begin(), refused.end(), b) == refused.end()) refused.push_back(b);
                        return ok;
                      },
                  .may_collapse = inner.may_collapse});
  }
  CacheFrameStats step(const Importance& imp, CutBudgets budgets = {48, 8}) {
    cache.beginFrame(imp);
    const CutDelta d = gpu.update(imp, budgets);
    return cache.endFrame(gpu, d);
  }
};

std::unique_ptr<BrickCache> makeCache(const BrickStore* store, const CutTree& tree, BrickCacheOptions o) {
  auto c = BrickCache::create(store, tree, o);
  EXPECT_TRUE(c.ok()) << c.error().message;
  return c.ok() ? std::move(c).value() : nullptr;
}

// A store-less tree (a store-less cache reads in no time): 512^3 in bricks of 32, synthetic D.
struct VirtualTree {
  OctreeLayout layout;
  CutTree tree;
};
VirtualTree virtualTree() {
  auto layout = OctreeLayout::create({512, 512, 512}, 32);
  EXPECT_TRUE(layout.ok());
  SyntheticField field = syntheticField(*layout, 3);
  CutTree tree = CutTree::fromLayout(*layout, std::move(field.distortion), std::move(field.transparent));
  return {std::move(layout).value(), std::move(tree)};
}

// Lockstep options for it: N+ = 600, 64 reads per frame.
BrickCacheOptions virtualTreeOptions() {
  BrickCacheOptions o;
  o.capacity = 600;
  o.reads_per_frame = 64;
  o.lockstep = true;
  return o;
}

void corruptBrick(const BrickStore& store, std::uint32_t id) {
  const int fd = ::open(store.path().c_str(), O_WRONLY);
  ASSERT_GE(fd, 0);
  const std::uint64_t offset = kStoreHeaderBytes + std::uint64_t(id) * store.brickBytes() + 17;
  const char junk[3] = {'\x5a', '\x17', '\x3c'};
  ASSERT_EQ(::pwrite(fd, junk, sizeof junk, static_cast<off_t>(offset)), 3);
  ::close(fd);
}

// Drops the clean pages of `path` from the page cache (POSIX_FADV_DONTNEED); true when it could.
bool dropCachedPages(const std::filesystem::path& path) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) return false;
  const bool ok = ::posix_fadvise(fd, 0, 0, POSIX_FADV_DONTNEED) == 0;
  ::close(fd);
  return ok;
}

// Pages of [offset, offset + bytes) of `path` in the page cache (mincore).
std::size_t cachedPages(const std::filesystem::path& path, std::uint64_t offset, std::size_t bytes) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  EXPECT_GE(fd, 0);
  const std::size_t page = static_cast<std::size_t>(::sysconf(_SC_PAGESIZE));
  const std::uint64_t lo = offset / page * page;
  const std::size_t len = static_cast<std::size_t>(offset + bytes - lo);
  void* map = ::mmap(nullptr, len, PROT_READ, MAP_SHARED, fd, static_cast<off_t>(lo));
  EXPECT_NE(map, MAP_FAILED);
  std::vector<unsigned char> in((len + page - 1) / page);
  EXPECT_EQ(::mincore(map, len, in.data()), 0);
  ::munmap(map, len);
  ::close(fd);
  return static_cast<std::size_t>(std::count_if(in.begin(), in.end(), [](unsigned char c) { return c & 1; }));
}

TEST(BrickStoreGroups, SiblingsAreOneContiguousRead) {
  Fixture f;
  const OctreeLayout& layout = f.store->layout();
  const std::size_t n = f.store->brickSamples();
  std::vector<Scalar> group(8 * n), single(n);
  std::size_t groups = 0;
  for (std::uint32_t id = 0; id < layout.nodeCount(); ++id) {
    const OctreeNode& node = layout.node(id);
    if (node.isLeaf()) continue;
    for (std::uint32_t i = 0; i < node.child_count; ++i) EXPECT_EQ(layout.node(node.first_child + i).parent, id);
    ASSERT_TRUE(f.store->readBricks(node.first_child, node.child_count, group.data()).ok());
    for (std::uint32_t i = 0; i < node.child_count; ++i) {
      ASSERT_TRUE(f.store->readBrick(node.first_child + i, single.data()).ok());
      ASSERT_TRUE(std::equal(single.begin(), single.end(), group.begin() + std::ptrdiff_t(i * n)));
    }
    ++groups;
  }
  EXPECT_GT(groups, 10u);
}

// The cache turns the kernel's readahead off on its store (its reads are exact); reads verify the
// same either way.
TEST(BrickStoreGroups, ReadaheadOffAndOnReadTheSameBricks) {
  Fixture f;
  const std::size_t n = f.store->brickSamples();
  const OctreeNode& root = f.store->layout().node(0);
  ASSERT_GT(root.child_count, 1u);
  std::vector<Scalar> off(root.child_count * n), on(root.child_count * n);
  ASSERT_TRUE(f.store->setReadahead(false).ok());
  ASSERT_TRUE(f.store->readBricks(root.first_child, root.child_count, off.data()).ok());
  ASSERT_TRUE(f.store->setReadahead(true).ok());
  ASSERT_TRUE(f.store->readBricks(root.first_child, root.child_count, on.data()).ok());
  EXPECT_EQ(off, on);
  BrickCacheOptions o;
  o.capacity = 80;
  o.reads_per_frame = 16;
  EXPECT_TRUE(BrickCache::create(f.store.get(), f.tree, o).ok());
}

// O_DIRECT reads (BrickStore::readBricks(..., IoPath::Direct)) return what buffered reads return, for
// bricks whose offsets are 4096-aligned (B = 16: 8 KiB bricks) or not (B = 8: 1 KiB bricks, read
// through the aligned bounce buffer), into aligned and unaligned memory; they see a brick damaged
// through the page cache (its checksum fails) and a truncated file (a short read, an error).
TEST(BrickStoreGroups, DirectReadsMatchBufferedReadsAndSeeDamage) {
  for (std::uint32_t brick : {8u, 16u}) {
    Fixture f(brick);
    ASSERT_TRUE(f.store->directIoStatus().ok()) << f.store->directIoStatus().error().message;
    EXPECT_EQ(f.store->directAlignment() % 4096, 0u);
    const OctreeLayout& layout = f.store->layout();
    const std::size_t n = f.store->brickSamples();
    AlignedBuffer aligned(f.store->directAlignment());
    auto* direct = static_cast<Scalar*>(aligned.reserve((8 * n + 1) * sizeof(Scalar)));
    std::vector<Scalar> buffered(8 * n);
    std::size_t groups = 0;
    for (std::uint32_t id = 0; id < layout.nodeCount(); ++id) {
      const OctreeNode& node = layout.node(id);
      if (node.isLeaf()) continue;
      ASSERT_TRUE(f.store->readBricks(node.first_child, node.child_count, buffered.data()).ok());
      for (Scalar* out : {direct, direct + 1}) {  // aligned memory, then unaligned
        const Status st = f.store->readBricks(node.first_child, node.child_count, out, IoPath::Direct);
        ASSERT_TRUE(st.ok()) << "B = " << brick << " node " << id << ": " << st.error().message;
        ASSERT_TRUE(std::equal(out, out + node.child_count * n, buffered.begin())) << "B = " << brick << " node " << id;
      }
      ++groups;
    }
    EXPECT_GT(groups, 8u);
    // Direct reads bypass the page cache: after the file's pages are dropped, a direct read of
    // the first group brings none of them back, a buffered read does.
    const OctreeNode& root = layout.node(0);
    const std::uint64_t lo = kStoreHeaderBytes + std::uint64_t(root.first_child) * f.store->brickBytes();
    const std::size_t span = root.child_count * f.store->brickBytes();
    ASSERT_TRUE(dropCachedPages(f.path));
    ASSERT_EQ(cachedPages(f.path, lo, span), 0u);
    ASSERT_TRUE(f.store->readBricks(root.first_child, root.child_count, direct, IoPath::Direct).ok());
    EXPECT_EQ(cachedPages(f.path, lo, span), 0u) << "B = " << brick << ": the direct read went through the page cache";
    ASSERT_TRUE(f.store->readBricks(root.first_child, root.child_count, buffered.data()).ok());
    EXPECT_GT(cachedPages(f.path, lo, span), 0u) << "B = " << brick;
    const std::uint32_t last = layout.nodeCount() - 1;  // the last brick, before the node table
    ASSERT_TRUE(f.store->readBricks(last, 1, buffered.data()).ok());
    ASSERT_TRUE(f.store->readBricks(last, 1, direct + 1, IoPath::Direct).ok());
    EXPECT_TRUE(std::equal(direct + 1, direct + 1 + n, buffered.begin()));

    corruptBrick(*f.store, last);
    const Status damaged = f.store->readBricks(last, 1, direct, IoPath::Direct);
    ASSERT_FALSE(damaged.ok());
    EXPECT_NE(damaged.error().message.find("fails its checksum"), std::string::npos) << damaged.error().message;
    std::filesystem::resize_file(f.path, kStoreHeaderBytes + f.store->brickBytes() * 3 + 100);
    const Status cut = f.store->readBricks(1, 8, direct, IoPath::Direct);
    ASSERT_FALSE(cut.ok());
    EXPECT_NE(cut.error().message.find("file ended at byte"), std::string::npos) << cut.error().message;
    EXPECT_NE(cut.error().message.find(f.path.string()), std::string::npos) << cut.error().message;
  }
  EXPECT_EQ(parseIoPath("direct").value(), IoPath::Direct);
  EXPECT_EQ(parseIoPath("buffered").value(), IoPath::Buffered);
  EXPECT_FALSE(parseIoPath("mmap").ok());
}

// A directory on a filesystem that refuses O_DIRECT, for the fallback test below, removed (and
// unmounted) at the end. tmpfs at /dev/shm refused O_DIRECT before Linux 6.6; where it accepts it,
// a private ramfs (which has no direct I/O on any kernel) is mounted on a fresh directory, which
// needs CAP_SYS_ADMIN (root in CI). `why_not` says what was tried when neither works.
struct NoDirectDir {
  std::filesystem::path dir;
  bool mounted = false;
  std::string why_not;

  NoDirectDir() {
    const std::string tag = "volroam-test-direct-" + std::to_string(::getpid());
    if (tryDir(std::filesystem::path("/dev/shm") / tag)) return;
    const std::filesystem::path mnt = std::filesystem::temp_directory_path() / (tag + "-ramfs");
    std::error_code ec;
    std::filesystem::create_directories(mnt, ec);
    if (ec) {
      why_not += "; cannot create " + mnt.string() + ": " + ec.message();
      return;
    }
    if (::mount("volroam-test", mnt.c_str(), "ramfs", MS_NOSUID | MS_NODEV, nullptr) != 0) {
      why_not += "; cannot mount a ramfs on " + mnt.string() + ": " + std::strerror(errno);
      std::filesystem::remove(mnt, ec);
      return;
    }
    if (!tryDir(mnt)) {
      ::umount2(mnt.c_str(), MNT_DETACH);
      std::filesystem::remove(mnt, ec);
      why_not += " (a ramfs)";
      return;
    }
    mounted = true;
  }
  ~NoDirectDir() {
    std::error_code ec;
    if (dir.empty()) return;
    std::filesystem::remove_all(dir, ec);
    if (mounted) {
      ::umount2(dir.c_str(), MNT_DETACH);
      std::filesystem::remove(dir, ec);
    }
  }
  bool found() const { return !dir.empty(); }

 private:
  // Keeps `d` as the directory when a file on it cannot be opened with O_DIRECT.
  bool tryDir(const std::filesystem::path& d) {
    std::error_code ec;
    const bool existed = std::filesystem::exists(d, ec);
    std::filesystem::create_directories(d, ec);
    if (ec) {
      why_not += "cannot create " + d.string() + ": " + ec.message();
      return false;
    }
    const std::filesystem::path probe = d / "probe";
    { std::ofstream(probe) << "probe"; }
    const int fd = ::open(probe.c_str(), O_RDONLY | O_DIRECT);
    const bool refused = fd < 0;
    if (fd >= 0) ::close(fd);
    std::filesystem::remove(probe, ec);
    if (refused) {
      dir = d;
      return true;
    }
    if (!existed) std::filesystem::remove(d, ec);
    if (why_not.empty()) why_not = d.string() + " accepts O_DIRECT";
    else why_not += "; " + d.string() + " accepts O_DIRECT";
    return false;
  }
};

// The fallback from O_DIRECT to buffered reads (BrickCache::create, BrickStore::directIoStatus):
// on a filesystem that refuses O_DIRECT the cache warns once, names the reason, reads through the
// page cache (options().io says buffered) and serves the same bricks. Skips only where no such
// filesystem can be had (tmpfs accepts O_DIRECT and a ramfs cannot be mounted).
TEST(BrickCache, DirectReadsFallBackToBufferedWhereTheFilesystemRefusesThem) {
  NoDirectDir nodirect;
  if (!nodirect.found()) {
    const std::string why = nodirect.why_not;
    GTEST_SKIP() << "no filesystem here refuses O_DIRECT (" << why << "): the fallback is not exercised";
  }
  const std::filesystem::path dir = nodirect.dir;
  auto source = makeProcedural({"angio", 64, 1});
  ASSERT_TRUE(source.ok());
  BuildOptions build;
  build.brick_size = 8;
  ASSERT_TRUE(buildBrickStore(**source, dir / "s.vrs", build).ok());
  auto store = BrickStore::open(dir / "s.vrs");
  ASSERT_TRUE(store.ok()) << store.error().message;
  const Status direct = (*store)->directIoStatus();
  ASSERT_FALSE(direct.ok()) << "the probe file was refused O_DIRECT on " << dir << ", the store was not";
  EXPECT_NE(direct.error().message.find("O_DIRECT"), std::string::npos) << direct.error().message;
  auto tf = TransferFunction::load(std::string(VOLROAM_SOURCE_DIR) + "/scenes/tf/angio.json");
  ASSERT_TRUE(tf.ok());
  const CutTree tree = CutTree::fromLayout((*store)->layout(), (*store)->distortions(*tf), (*store)->transparency(*tf));
  BrickCacheOptions o;
  o.capacity = 80;
  o.reads_per_frame = 16;
  o.lockstep = true;
  o.io = IoPath::Direct;
  testing::internal::CaptureStderr();
  auto cache = makeCache(store->get(), tree, o);
  const std::string err = testing::internal::GetCapturedStderr();
  ASSERT_TRUE(cache);
  EXPECT_EQ(cache->options().io, IoPath::Buffered);
  EXPECT_NE(err.find("direct reads"), std::string::npos) << err;
  EXPECT_NE(err.find("through the page cache instead"), std::string::npos) << err;
  EXPECT_EQ(std::count(err.begin(), err.end(), '\n'), 1) << "one warning:\n" << err;
  Session s(tree, *cache);
  std::vector<Scalar> a((*store)->brickSamples()), b(a.size());
  for (int frame = 0; frame < 20; ++frame) s.step(movingPi((*store)->layout(), frame), {32, 8});
  EXPECT_GT(s.gpu.cut().size(), 1u);
  for (std::uint32_t node : s.gpu.cut()) {
    ASSERT_TRUE(cache->copyBrick(node, a.data()).ok()) << node;
    ASSERT_TRUE((*store)->readBrick(node, b.data()).ok());
    ASSERT_EQ(a, b) << node;
  }
  const Status inv = cache->checkInvariant(s.gpu);
  EXPECT_TRUE(inv.ok()) << inv.error().message;
}

TEST(CutHooks, RefusedSplitsAreSetAsideAndVetoedCollapsesKept) {
  Fixture f;
  CutTree tree = f.tree;
  CutUpdater u(tree);
  const std::uint32_t root = tree.root();
  u.setHooks({.may_split = [&](std::uint32_t b) { return b == root; }, .may_collapse = {}});
  const Importance imp = movingPi(f.store->layout(), 0);
  u.update(imp, {48, 16});
  for (std::uint32_t b : u.cut()) EXPECT_EQ(tree.parent(b), root);  // only the root was split
  EXPECT_GT(u.lastStats().blocked_splits, 0u);
  EXPECT_TRUE(u.checkInvariant({48, 0}).ok());

  CutTree tree2 = f.tree;
  CutUpdater v(tree2);
  for (int i = 0; i < 5; ++i) v.update(imp, {200, 64});
  const auto fine = v.cut();
  v.setHooks({.may_split = {}, .may_collapse = [](std::uint32_t) { return false; }});
  v.update(imp, {8, 64});  // far under the cut's size, but no collapse is allowed
  EXPECT_EQ(v.lastStats().collapses, 0u);
  EXPECT_GE(v.cut().size(), fine.size());
}

// `gpu`: the GPU cut's priority (the renderer's is lagrangian, renderer/cut_session.h: it asks the
// cache about the candidates of its plan as well as the splits of its loop).
void runInvariants(CachePolicy policy, bool lockstep, IoPath io = IoPath::Buffered,
                   CutPriority gpu = CutPriority::Improved, bool refused_first = true,
                   std::uint32_t lookahead = BrickCacheOptions{}.lookahead_splits, bool candidates = false) {
  Fixture f;
  BrickCacheOptions o;
  o.policy = policy;
  o.io = io;
  o.refused_first = refused_first;
  o.lookahead_splits = lookahead;
  o.lookahead_candidates = candidates;
  // LRU holds only what the cut asked for (no prefetch): a smaller N+ makes it evict too.
  o.capacity = policy == CachePolicy::ExtendedCut ? 80 : 50;
  o.reads_per_frame = 16;
  o.lockstep = lockstep;
  auto cache = makeCache(f.store.get(), f.tree, o);
  ASSERT_TRUE(cache);
  CutUpdateOptions uo;
  uo.priority = gpu;
  Session s(f.tree, *cache, uo);
  std::vector<Scalar> a(f.store->brickSamples()), b(a.size());
  std::size_t max_cut = 0, misses = 0, refused = 0;
  for (int frame = 0; frame < 120; ++frame) {
    const CacheFrameStats st = s.step(movingPi(f.store->layout(), frame), {32, 8});
    misses += st.misses;
    refused += st.refused;
    // Every split the loop was refused is one of the nodes the hook refused (each counted once),
    // and (the loader idle during the frame) each refused node has a child not in RAM.
    ASSERT_GE(st.refused, st.misses) << "frame " << frame;
    if (lockstep) {
      ASSERT_EQ(st.refused > 0, st.demand > 0) << "frame " << frame;
    }
    // Every upload of the frame comes from RAM, equal to the store's brick.
    for (std::uint32_t node : s.gpu.cut()) {
      ASSERT_TRUE(cache->copyBrick(node, a.data()).ok()) << "frame " << frame << " node " << node;
      ASSERT_TRUE(f.store->readBrick(node, b.data()).ok());
      ASSERT_EQ(a, b);
    }
    if (lockstep || frame % 10 == 9) {
      cache->waitIdle();
      const Status inv = cache->checkInvariant(s.gpu);
      ASSERT_TRUE(inv.ok()) << cachePolicyName(policy) << " frame " << frame << ": " << inv.error().message;
    }
    max_cut = std::max(max_cut, s.gpu.cut().size());
  }
  const CacheTotals t = cache->totals();
  EXPECT_GT(max_cut, 20u) << "the GPU cut never refined past the cache";
  EXPECT_LE(t.resident, o.capacity);
  EXPECT_GT(t.evictions, 0u) << "the PI sweep should overflow N+";
  EXPECT_EQ(t.faults, 0u);
  if (policy == CachePolicy::ExtendedCut) {
    EXPECT_GT(cache->extendedCut().size(), max_cut / 2);
  } else {
    EXPECT_GT(gpu == CutPriority::Improved ? misses : refused, 0u);  // demand paging misses before it reads
  }
}

TEST(BrickCache, ExtendedInvariantsLockstep) { runInvariants(CachePolicy::ExtendedCut, true); }
TEST(BrickCache, ExtendedInvariantsAsync) { runInvariants(CachePolicy::ExtendedCut, false); }
TEST(BrickCache, LruInvariantsLockstep) { runInvariants(CachePolicy::Lru, true); }
TEST(BrickCache, LruInvariantsAsync) { runInvariants(CachePolicy::Lru, false); }
TEST(BrickCache, ExtendedInvariantsDirectIo) { runInvariants(CachePolicy::ExtendedCut, false, IoPath::Direct); }
TEST(BrickCache, LruInvariantsDirectIo) { runInvariants(CachePolicy::Lru, true, IoPath::Direct); }
// With the renderer's GPU cut (lagrangian), which run --stream and replay --stream use.
TEST(BrickCache, ExtendedInvariantsWithTheRenderersCut) {
  runInvariants(CachePolicy::ExtendedCut, false, IoPath::Direct, CutPriority::Lagrangian);
}
TEST(BrickCache, LruInvariantsWithTheRenderersCut) {
  runInvariants(CachePolicy::Lru, true, IoPath::Direct, CutPriority::Lagrangian);
}
// The control without the refused splits first (BrickCacheOptions::refused_first false).
TEST(BrickCache, ExtendedInvariantsWithoutRefusedSplitsFirst) {
  runInvariants(CachePolicy::ExtendedCut, true, IoPath::Buffered, CutPriority::Lagrangian, false);
  runInvariants(CachePolicy::ExtendedCut, false, IoPath::Buffered, CutPriority::Improved, false);
}
TEST(BrickCache, ExtendedInvariantsWithRefusedSplitsFirstLockstep) {
  runInvariants(CachePolicy::ExtendedCut, true, IoPath::Buffered, CutPriority::Lagrangian);
}
// The lookahead (BrickCacheOptions::lookahead_splits), with and without the refused splits first.
TEST(BrickCache, ExtendedInvariantsWithLookahead) {
  for (bool candidates : {false, true}) {
    runInvariants(CachePolicy::ExtendedCut, true, IoPath::Buffered, CutPriority::Lagrangian, true, 24, candidates);
    runInvariants(CachePolicy::ExtendedCut, false, IoPath::Buffered, CutPriority::Lagrangian, true, 24, candidates);
    runInvariants(CachePolicy::ExtendedCut, true, IoPath::Buffered, CutPriority::Improved, false, 24, candidates);
  }
  runInvariants(CachePolicy::ExtendedCut, true, IoPath::Buffered, CutPriority::Lagrangian, true, 0);  // off
}

// refused_first: the step first reads the sibling groups of the GPU cut's refused splits that are
// leaves of S+, in the order the GPU cut asked, while they fit the read budget; they are still in
// RAM when the step ends. Without it, S+'s own update leaves some of them unread.
TEST(BrickCache, RefusedSplitsGroupsAreReadFirstWithinTheBudget) {
  const VirtualTree v = virtualTree();
  for (bool first : {true, false}) {
    BrickCacheOptions o = virtualTreeOptions();
    o.refused_first = first;
    o.lookahead_splits = 0;  // the refused splits alone (the lookahead has its own test)
    auto cache = makeCache(nullptr, v.tree, o);
    ASSERT_TRUE(cache);
    CutUpdateOptions uo;
    uo.priority = CutPriority::Lagrangian;
    Session s(v.tree, *cache, uo);
    s.recordRefusedSplits();
    CutUpdater& gpu = s.gpu;
    std::vector<std::uint32_t>& refused = s.refused;
    std::size_t expected_total = 0, unread = 0;
    for (int frame = 0; frame < 40; ++frame) {
      const Importance imp = movingPi(v.layout, 3 * frame);
      refused.clear();
      cache->beginFrame(imp);
      const CutDelta d = gpu.update(imp, {256, 32});
      // What the step should read first (the loader is idle: lockstep).
      std::vector<std::uint32_t> s_plus = cache->extendedCut();
      std::sort(s_plus.begin(), s_plus.end());
      std::vector<std::uint32_t> expected;
      std::uint32_t reads = 0, subtree = cache->totals().resident;
      for (std::uint32_t b : refused) {
        if (!std::binary_search(s_plus.begin(), s_plus.end(), b) || !v.tree.splittable(b) || !cache->inRam(b)) continue;
        std::uint32_t need = 0;
        for (std::uint32_t i = 0; i < v.tree.childCount(b); ++i)
          need += !v.tree.transparent(v.tree.firstChild(b) + i) && !cache->inRam(v.tree.firstChild(b) + i);
        if (need == 0) continue;
        // Within the budget and the slots free now (the rooted subtree of S+ is all in RAM).
        if (reads + need > o.reads_per_frame || subtree + need > o.capacity) break;
        expected.push_back(b);
        reads += need;
        subtree += need;
      }
      cache->endFrame(gpu, d);
      const auto x = cache->extendedStepStats();
      ASSERT_TRUE(x);
      if (first) {
        EXPECT_EQ(x->refused_splits, expected.size()) << "frame " << frame;
        EXPECT_EQ(x->refused_reads, reads) << "frame " << frame;
      } else {
        EXPECT_EQ(x->refused_splits, 0u);
      }
      for (std::uint32_t b : expected)
        for (std::uint32_t i = 0; i < v.tree.childCount(b); ++i) {
          const std::uint32_t c = v.tree.firstChild(b) + i;
          if (v.tree.transparent(c)) continue;
          if (first) {
            EXPECT_TRUE(cache->inRam(c)) << "frame " << frame << ": child " << c << " of refused split " << b;
          }
          unread += !cache->inRam(c);
        }
      expected_total += expected.size();
      const Status inv = cache->checkInvariant(gpu);
      ASSERT_TRUE(inv.ok()) << "frame " << frame << ": " << inv.error().message;
    }
    EXPECT_GT(expected_total, 0u) << "the GPU cut should be refused splits of S+ leaves";
    if (first) {
      EXPECT_EQ(unread, 0u);
    } else {
      EXPECT_GT(unread, 0u) << "without refused_first S+'s update should leave some refused groups unread";
    }
  }
}

// The lookahead: after the refused splits, the step splits the S+ leaves among the GPU cut's
// next split candidates (CutUpdater::nextSplits after its update) whose children, or the child of
// a chain child (one visible child), are not all in RAM, best first, then the S+ leaves among
// those candidates' chain children, while
// their reads fit the budget left and the slots free; their children are in RAM when the step
// ends. Without it, S+'s own update leaves some of them unread.
TEST(BrickCache, LookaheadReadsTheGpuCutsNextSplitsAfterTheRefusedOnes) {
  // The angio store: its transparency leaves thin vessels, chains of nodes with one visible child.
  Fixture f;
  const CutTree& base = f.tree;
  const OctreeLayout& layout = f.store->layout();
  constexpr std::uint32_t kAhead = 24;
  auto need = [&](BrickCache& cache, std::uint32_t b) {
    std::uint32_t n = 0;
    for (std::uint32_t i = 0; i < base.childCount(b); ++i)
      n += !base.transparent(base.firstChild(b) + i) && !cache.inRam(base.firstChild(b) + i);
    return n;
  };
  for (const auto& [ahead, own] : {std::pair{kAhead, true}, std::pair{kAhead, false}, std::pair{0u, true}}) {
    BrickCacheOptions o;
    o.capacity = 80;
    o.reads_per_frame = 16;
    o.lockstep = true;
    o.io = IoPath::Buffered;
    o.lookahead_splits = ahead;
    o.lookahead_candidates = own;
    auto cache = makeCache(f.store.get(), base, o);
    ASSERT_TRUE(cache);
    CutUpdateOptions uo;
    uo.priority = CutPriority::Lagrangian;
    Session s(base, *cache, uo);
    s.recordRefusedSplits();
    CutUpdater& gpu = s.gpu;
    std::vector<std::uint32_t>& refused = s.refused;
    std::size_t expected_total = 0, unread = 0;
    for (int frame = 0; frame < 40; ++frame) {
      const Importance imp = movingPi(layout, 3 * frame);
      refused.clear();
      cache->beginFrame(imp);
      const CutDelta d = gpu.update(imp, {32, 8});
      std::vector<std::uint32_t> s_plus = cache->extendedCut();
      std::sort(s_plus.begin(), s_plus.end());
      std::vector<std::uint32_t> candidates;
      gpu.nextSplits(kAhead, candidates);
      // What the step should read (the loader is idle: lockstep): the refused splits first, then
      // the candidates with the budget and the slots left.
      std::vector<std::uint32_t> split, expected;
      std::uint32_t reads = 0, subtree = cache->totals().resident;
      auto take = [&](const std::vector<std::uint32_t>& nodes, std::vector<std::uint32_t>* into) {
        for (std::uint32_t b : nodes) {
          if (std::find(split.begin(), split.end(), b) != split.end()) continue;
          if (!std::binary_search(s_plus.begin(), s_plus.end(), b) || !base.splittable(b) || !cache->inRam(b)) continue;
          const std::uint32_t n = need(*cache, b);
          if (n == 0) continue;
          if (reads + n > o.reads_per_frame || subtree + n > o.capacity) break;
          split.push_back(b);
          if (into) into->push_back(b);
          reads += n;
          subtree += n;
        }
      };
      take(refused, nullptr);
      std::vector<std::uint32_t> wanted, below;  // the candidates with a child or grandchild not in RAM
      for (std::uint32_t b : candidates) {
        bool missing = own && need(*cache, b) > 0;
        for (std::uint32_t i = 0; i < base.childCount(b); ++i) {
          const std::uint32_t c = base.firstChild(b) + i;
          if (base.transparent(c)) continue;
          if (!base.splittable(c) || base.visibleChildren(c) != 1) continue;  // chain children only
          missing = missing || (cache->inRam(c) && need(*cache, c) > 0);
          below.push_back(c);
        }
        if (missing) wanted.push_back(b);
      }
      below.erase(std::remove_if(below.begin(), below.end(),
                                 [&](std::uint32_t c) {
                                   return std::find(wanted.begin(), wanted.end(), base.parent(c)) == wanted.end();
                                 }),
                  below.end());
      if (ahead > 0) {
        if (own) take(wanted, &expected);
        take(below, &expected);
      }
      cache->endFrame(gpu, d);
      const auto x = cache->extendedStepStats();
      ASSERT_TRUE(x);
      EXPECT_EQ(x->ahead_splits, expected.size()) << "frame " << frame;
      if (ahead == 0)  // the control: the candidates' children S+'s update alone would have to read
        for (const auto* list : {&wanted, &below})
          for (std::uint32_t b : *list)
            if (std::binary_search(s_plus.begin(), s_plus.end(), b) && std::find(split.begin(), split.end(), b) == split.end())
              expected.push_back(b);
      for (std::uint32_t b : expected)
        for (std::uint32_t i = 0; i < base.childCount(b); ++i) {
          const std::uint32_t c = base.firstChild(b) + i;
          if (base.transparent(c)) continue;
          if (ahead > 0) {
            EXPECT_TRUE(cache->inRam(c)) << "frame " << frame << ": child " << c << " of candidate " << b;
          }
          unread += !cache->inRam(c);
        }
      expected_total += expected.size();
      const Status inv = cache->checkInvariant(gpu);
      ASSERT_TRUE(inv.ok()) << "frame " << frame << ": " << inv.error().message;
    }
    EXPECT_GT(expected_total, 0u) << "the GPU cut's next splits should include S+ leaves not split yet (candidates "
                                  << own << ")";
    if (ahead > 0) {
      EXPECT_EQ(unread, 0u);
    } else {
      EXPECT_GT(unread, 0u) << "without the lookahead S+'s update should leave some candidates' children unread";
    }
  }
}

void corruptBrick(const BrickStore& store, std::uint32_t id);

// The visible nodes of each level (a level's nodes are one id range).
std::vector<std::vector<std::uint32_t>> visibleLevels(const OctreeLayout& layout, const CutTree& tree) {
  std::vector<std::vector<std::uint32_t>> levels(static_cast<std::size_t>(layout.levelCount()));
  for (int l = 0; l < layout.levelCount(); ++l)
    for (std::uint32_t id = layout.levelBegin(l); id < layout.levelBegin(l + 1); ++id)
      if (!tree.transparent(id)) levels[static_cast<std::size_t>(l)].push_back(id);
  return levels;
}

// The start-up read (BrickCacheOptions::startup_bricks): create() holds the whole top levels
// that fit (never part of a level, at most N+ / 2), the same bricks for both policies, before the
// loader's first step; the extended cut's S+ is their deepest level; the invariants hold; the GPU
// cut's first frame splits into them while the loader is held up (without them the first frame's
// splits are all refused: the loader starts after the first hand-over).
TEST(BrickCache, StartupReadHoldsTheTopLevelsForBothPolicies) {
  Fixture f;
  const OctreeLayout& layout = f.store->layout();
  const auto levels = visibleLevels(layout, f.tree);
  ASSERT_GE(levels.size(), 4u);
  ASSERT_EQ(levels[0].size(), 1u);
  // Room for levels 0-2 and part of level 3: only 0-2 are read.
  const std::uint32_t top = static_cast<std::uint32_t>(levels[0].size() + levels[1].size() + levels[2].size());
  ASSERT_GT(levels[3].size(), 1u);
  for (CachePolicy policy : {CachePolicy::ExtendedCut, CachePolicy::Lru}) {
    for (std::uint32_t startup : {0u, top + 1}) {
      SCOPED_TRACE(std::string(cachePolicyName(policy)) + " startup " + std::to_string(startup));
      BrickCacheOptions o;
      o.policy = policy;
      o.capacity = 400;
      o.reads_per_frame = 8;
      o.startup_bricks = startup;
      std::atomic<bool> hold{false};
      o.on_read = [&](std::uint32_t) {  // after create(): a loader that gets the CPU late
        while (hold.load()) std::this_thread::sleep_for(std::chrono::milliseconds(1));
      };
      auto cache = makeCache(f.store.get(), f.tree, o);
      ASSERT_TRUE(cache);
      hold.store(true);
      const CacheTotals t = cache->totals();
      EXPECT_EQ(t.startup_bricks, startup ? top : 1u);
      EXPECT_EQ(t.resident, startup ? top : 1u);
      EXPECT_EQ(t.loader_steps, 0u);
      for (int l = 0; l < 4; ++l)
        for (std::uint32_t id : levels[static_cast<std::size_t>(l)])
          ASSERT_EQ(cache->inRam(id), l == 0 || (startup > 0 && l < 3)) << "level " << l << " node " << id;
      if (policy == CachePolicy::ExtendedCut) {
        std::vector<std::uint32_t> s_plus = cache->extendedCut(), expected;
        for (int l = 0; l < 3; ++l)
          for (std::uint32_t id : levels[static_cast<std::size_t>(l)])
            if (startup > 0 ? (l == 2 || !f.tree.splittable(id)) : l == 0) expected.push_back(id);
        std::sort(s_plus.begin(), s_plus.end());
        EXPECT_EQ(s_plus, expected);
      }
      Session s(f.tree, *cache);
      ASSERT_TRUE(cache->checkInvariant(s.gpu).ok()) << cache->checkInvariant(s.gpu).error().message;
      const CacheFrameStats first = s.step({glm::dvec3(layout.dims()) * 0.5, 1.0, {}}, {64, 16});
      if (startup > 0) {  // (splits of level-2 nodes are refused: level 3 is not read yet)
        EXPECT_GT(s.gpu.cut().size(), levels[1].size()) << "the root and a level-1 node split from RAM";
      } else {
        EXPECT_GT(first.misses, 0u);
        EXPECT_EQ(s.gpu.cut().size(), 1u);
      }
      hold.store(false);
      for (int frame = 0; frame < 20; ++frame) s.step(movingPi(layout, frame), {64, 16});
      cache->waitIdle();
      const Status inv = cache->checkInvariant(s.gpu);
      EXPECT_TRUE(inv.ok()) << inv.error().message;
    }
  }
}

// The start-up read stops at N+ / 2 (whole levels only), whatever it is asked.
TEST(BrickCache, StartupReadKeepsHalfTheCapacityFree) {
  Fixture f;
  const auto levels = visibleLevels(f.store->layout(), f.tree);
  std::uint32_t held = 0, within = 0;
  const std::uint32_t capacity = 2 * static_cast<std::uint32_t>(levels[0].size() + levels[1].size() + levels[2].size()) + 2;
  for (const auto& level : levels) {
    held += static_cast<std::uint32_t>(level.size());
    if (held <= capacity / 2) within = held;
  }
  for (CachePolicy policy : {CachePolicy::ExtendedCut, CachePolicy::Lru}) {
    BrickCacheOptions o;
    o.policy = policy;
    o.capacity = capacity;
    o.reads_per_frame = 8;
    o.startup_bricks = 1u << 30;
    auto cache = makeCache(f.store.get(), f.tree, o);
    ASSERT_TRUE(cache);
    EXPECT_EQ(cache->totals().startup_bricks, within) << cachePolicyName(policy);
    EXPECT_LE(cache->totals().resident, capacity / 2);
  }
}

// A brick of the start-up levels that fails its checksum: logged once, create() succeeds, the
// brick stays out of the cut and its parent renders; the invariants hold for both policies.
TEST(BrickCache, CorruptedBrickInTheStartupReadIsLoggedOnceAndSkipped) {
  Fixture f;
  const OctreeLayout& layout = f.store->layout();
  const auto levels = visibleLevels(layout, f.tree);
  std::uint32_t victim = kNoNode;
  for (std::uint32_t id : levels[2])
    if (f.tree.splittable(id)) victim = id;
  ASSERT_NE(victim, kNoNode);
  corruptBrick(*f.store, victim);
  const std::uint32_t top = static_cast<std::uint32_t>(levels[0].size() + levels[1].size() + levels[2].size());
  for (CachePolicy policy : {CachePolicy::ExtendedCut, CachePolicy::Lru}) {
    SCOPED_TRACE(cachePolicyName(policy));
    BrickCacheOptions o;
    o.policy = policy;
    o.capacity = 400;
    o.reads_per_frame = 16;
    o.startup_bricks = top;
    o.lockstep = true;
    testing::internal::CaptureStderr();
    auto cache = makeCache(f.store.get(), f.tree, o);
    ASSERT_TRUE(cache);
    EXPECT_FALSE(cache->inRam(victim));
    EXPECT_EQ(cache->totals().faults, 1u);
    Session s(f.tree, *cache);
    const Importance imp{0.5 * (f.tree.boxLo(victim) + f.tree.boxHi(victim)), 1.0, {}};
    for (int frame = 0; frame < 30; ++frame) {
      s.step(imp);
      ASSERT_FALSE(cache->fatalError());
      const Status inv = cache->checkInvariant(s.gpu);
      ASSERT_TRUE(inv.ok()) << inv.error().message;
    }
    const std::string log = testing::internal::GetCapturedStderr();
    std::size_t lines = 0;
    for (std::size_t p = log.find("fails its checksum"); p != std::string::npos; p = log.find("fails its checksum", p + 1)) ++lines;
    EXPECT_EQ(lines, 1u) << log;
    EXPECT_EQ(cache->totals().faults, 1u);
    EXPECT_FALSE(s.gpu.inCut(victim));
    EXPECT_TRUE(s.gpu.inCut(f.tree.parent(victim))) << "the parent of the damaged brick should cover its region";
  }
}

TEST(BrickCache, RejectsBudgetsThatCannotWork) {
  Fixture f;
  BrickCacheOptions o;
  o.capacity = 20;
  o.reads_per_frame = 16;
  auto c = BrickCache::create(f.store.get(), f.tree, o);
  ASSERT_FALSE(c.ok());
  EXPECT_NE(c.error().message.find("too small"), std::string::npos) << c.error().message;
  o.reads_per_frame = 4;
  EXPECT_FALSE(BrickCache::create(f.store.get(), f.tree, o).ok());
}

TEST(BrickCache, LoaderShutsDownUnderLoad) {
  Fixture f(4);  // B = 4: many small bricks, long steps
  for (CachePolicy policy : {CachePolicy::ExtendedCut, CachePolicy::Lru}) {
    for (int run = 0; run < 3; ++run) {
      BrickCacheOptions o;
      o.policy = policy;
      o.capacity = 4000;
      o.reads_per_frame = 1000;
      o.grouped_reads = run != 1;
      auto cache = makeCache(f.store.get(), f.tree, o);
      ASSERT_TRUE(cache);
      {
        Session s(f.tree, *cache);
        for (int frame = 0; frame <= run * 3; ++frame) s.step(movingPi(f.store->layout(), frame), {400, 64});
      }
      cache.reset();  // joins the loader in the middle of its reads
    }
  }
}


void corruptedBrickMidSession(IoPath io) {
  Fixture f;
  const OctreeLayout& layout = f.store->layout();
  // The visible level-2 node nearest the volume centre, and the PI right on it.
  std::uint32_t victim = kNoNode;
  double best = 1e300;
  for (std::uint32_t id = layout.levelBegin(2); id < layout.levelBegin(3); ++id) {
    if (f.tree.transparent(id) || !f.tree.splittable(id)) continue;
    const glm::dvec3 c = 0.5 * (f.tree.boxLo(id) + f.tree.boxHi(id)) - glm::dvec3(layout.dims()) * 0.5;
    if (glm::length(c) < best) best = glm::length(c), victim = id;
  }
  ASSERT_NE(victim, kNoNode);
  const Importance imp{0.5 * (f.tree.boxLo(victim) + f.tree.boxHi(victim)), 1.0, {}};
  BrickCacheOptions o;
  o.capacity = 400;
  o.reads_per_frame = 8;  // one sibling group: the first step reads level 1 only (no second round)
  o.lockstep = true;
  o.io = io;
  auto cache = makeCache(f.store.get(), f.tree, o);
  ASSERT_TRUE(cache);
  Session s(f.tree, *cache);
  s.step({glm::dvec3(layout.dims()) - 1.0, 1.0, {}});  // the session runs (far from the victim) before the damage
  ASSERT_FALSE(cache->inRam(victim));
  corruptBrick(*f.store, victim);
  testing::internal::CaptureStderr();
  for (int frame = 0; frame < 60; ++frame) {
    s.step(imp);
    ASSERT_FALSE(cache->fatalError());
    ASSERT_TRUE(cache->checkInvariant(s.gpu).ok());
  }
  const std::string log = testing::internal::GetCapturedStderr();
  EXPECT_EQ(cache->totals().faults, 1u);
  std::size_t lines = 0;
  for (std::size_t p = log.find("fails its checksum"); p != std::string::npos; p = log.find("fails its checksum", p + 1)) ++lines;
  EXPECT_EQ(lines, 1u) << log;
  EXPECT_NE(log.find("brick " + std::to_string(victim) + " "), std::string::npos) << log;
  EXPECT_FALSE(s.gpu.inCut(victim));
  EXPECT_TRUE(s.gpu.inCut(f.tree.parent(victim))) << "the parent of the damaged brick should cover its region";
  EXPECT_GT(s.gpu.cut().size(), 20u) << "the rest of the volume refines as usual";
  EXPECT_EQ(cache->options().io, io);
}

TEST(BrickCache, CorruptedBrickMidSessionIsLoggedOnceAndItsParentKeepsRendering) {
  corruptedBrickMidSession(IoPath::Buffered);
}
TEST(BrickCache, CorruptedBrickMidSessionWithDirectReads) { corruptedBrickMidSession(IoPath::Direct); }

void truncatedStoreMidSession(IoPath io) {
  Fixture f;
  BrickCacheOptions o;
  o.io = io;
  o.capacity = 160;
  o.reads_per_frame = 16;
  o.lockstep = true;
  auto cache = makeCache(f.store.get(), f.tree, o);
  ASSERT_TRUE(cache);
  Session s(f.tree, *cache);
  for (int frame = 0; frame < 5; ++frame) s.step(movingPi(f.store->layout(), frame));
  ASSERT_FALSE(cache->fatalError());
  std::filesystem::resize_file(f.path, f.store->fileBytes() / 2);
  for (int frame = 5; frame < 10 && !cache->fatalError(); ++frame) s.step(movingPi(f.store->layout(), frame));
  const auto e = cache->fatalError();
  ASSERT_TRUE(e);
  EXPECT_NE(e->message.find("truncated during the session"), std::string::npos) << e->message;
  EXPECT_NE(e->message.find(f.path.string()), std::string::npos) << e->message;
}

TEST(BrickCache, TruncatedStoreEndsTheSessionWithAClearError) { truncatedStoreMidSession(IoPath::Buffered); }
TEST(BrickCache, TruncatedStoreWithDirectReadsEndsTheSessionWithAClearError) {
  truncatedStoreMidSession(IoPath::Direct);
}

TEST(BrickCache, RemovedStoreEndsTheSessionWithAClearError) {
  Fixture f;
  BrickCacheOptions o;
  o.capacity = 160;
  o.reads_per_frame = 16;
  o.policy = CachePolicy::Lru;
  o.lockstep = true;
  auto cache = makeCache(f.store.get(), f.tree, o);
  ASSERT_TRUE(cache);
  Session s(f.tree, *cache);
  s.step(movingPi(f.store->layout(), 0));
  std::filesystem::remove(f.path);
  for (int frame = 1; frame < 5 && !cache->fatalError(); ++frame) s.step(movingPi(f.store->layout(), frame));
  const auto e = cache->fatalError();
  ASSERT_TRUE(e);
  EXPECT_NE(e->message.find("vanished during the session"), std::string::npos) << e->message;
}

TEST(BrickCache, VirtualTreeNeedsNoStore) {
  const VirtualTree v = virtualTree();
  const OctreeLayout* layout = &v.layout;
  const CutTree& tree = v.tree;
  BrickCacheOptions o = virtualTreeOptions();
  auto cache = makeCache(nullptr, tree, o);
  ASSERT_TRUE(cache);
  Session s(tree, *cache);
  for (int frame = 0; frame < 30; ++frame) s.step(movingPi(*layout, frame), {256, 32});
  ASSERT_TRUE(cache->checkInvariant(s.gpu).ok());
  EXPECT_GT(cache->totals().bricks_read, 300u);
  EXPECT_EQ(cache->totals().bytes_read, 0u);
}

// What a step worked on, as the cost benchmark reports it: the S+ updater's own counts (LRU: none).
// BrickCacheOptions::pi_lead_frames: S+ is scored with the PI extrapolated along its motion, so
// with a PI moving along x the extended cut holds more of its bricks ahead of the PI than
// without the lead (the same tree, budgets and frames otherwise).
TEST(BrickCache, PiLeadMovesTheExtendedCutAheadOfAMovingPi) {
  const VirtualTree v = virtualTree();
  const glm::dvec3 d(v.layout.dims());
  auto pi = [&](int frame) { return Importance{glm::dvec3(0.1 * d.x + 12.0 * frame, 0.5 * d.y, 0.5 * d.z), 1.0, {}}; };
  auto ahead = [&](double lead) {
    BrickCacheOptions o = virtualTreeOptions();
    o.pi_lead_frames = lead;
    auto cache = makeCache(nullptr, v.tree, o);
    EXPECT_TRUE(cache);
    if (!cache) return std::size_t(0);
    Session s(v.tree, *cache);
    constexpr int kFrames = 30;
    for (int frame = 0; frame < kFrames; ++frame) s.step(pi(frame), {256, 32});
    EXPECT_TRUE(cache->checkInvariant(s.gpu).ok());
    const double x = pi(kFrames - 1).pi.x;
    std::size_t n = 0;  // S+'s levels summed over its bricks whose centre lies ahead of the PI
    for (std::uint32_t b : cache->extendedCut()) {
      const OctreeNode& node = v.layout.node(b);
      if (0.5 * double(node.voxel_lo.x + node.voxel_hi.x) > x) n += node.level;
    }
    return n;
  };
  const std::size_t without = ahead(0.0), with = ahead(8.0);
  EXPECT_GT(with, without) << "S+ levels summed over its bricks ahead of the PI: " << with << " with a lead of 8 frames, " << without
                           << " without";
}

// S+'s priority is a choice of the cache (extendedCutOptions(), measured against the others in
// docs/BENCHMARKS.md), not the cut library's default, and docs/ARCHITECTURE.md names it.
TEST(BrickCache, ExtendedCutPriorityIsTheOneTheDocsName) {
  const BrickCacheOptions o;
  EXPECT_EQ(o.cut.priority, extendedCutOptions().priority);
  std::ifstream in(std::string(VOLROAM_SOURCE_DIR) + "/docs/ARCHITECTURE.md");
  ASSERT_TRUE(in);
  const std::string doc((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const std::string phrase = "S+'s priority is `" + std::string(priorityName(o.cut.priority)) + "`";
  EXPECT_NE(doc.find(phrase), std::string::npos) << "docs/ARCHITECTURE.md should say: " << phrase;
}

TEST(BrickCache, ExtendedStepStatsDescribeTheLatestStep) {
  const VirtualTree v = virtualTree();
  const OctreeLayout* layout = &v.layout;
  const CutTree& tree = v.tree;
  BrickCacheOptions o = virtualTreeOptions();
  for (CachePolicy policy : {CachePolicy::ExtendedCut, CachePolicy::Lru}) {
    o.policy = policy;
    auto cache = makeCache(nullptr, tree, o);
    ASSERT_TRUE(cache);
    Session s(tree, *cache);
    std::uint64_t ops = 0;
    for (int frame = 0; frame < 12; ++frame) {
      s.step(movingPi(*layout, frame), {256, 32});
      const auto x = cache->extendedStepStats();
      ASSERT_EQ(x.has_value(), policy == CachePolicy::ExtendedCut);
      if (!x) continue;
      EXPECT_EQ(x->s_plus, cache->extendedCut().size());
      EXPECT_GE(x->rounds, 1u);
      EXPECT_LE(x->splittable, x->s_plus + 7 * x->collapses);  // counted before the step's operations
      EXPECT_LE(x->c_plus, x->s_plus);
      ops += x->splits + x->collapses + x->refused_splits + x->ahead_splits;
    }
    if (policy == CachePolicy::ExtendedCut) {
      EXPECT_EQ(ops, cache->totals().s_plus_operations);
    }
  }
}

// ---- the read budget ------------------------------------------------------------------------

TEST(ReadBudget, FixedIgnoresWhatItMeasures) {
  ReadBudget b({.fixed = 24});
  EXPECT_EQ(b.budget(), 24u);
  b.observeFramePeriod(1.0);
  b.observeReads(1e-6, 100);
  EXPECT_EQ(b.budget(), 24u);
  b.observeReads(10.0, 1);
  EXPECT_EQ(b.budget(), 24u);
}

TEST(ReadBudget, AutoFitsTheReadTimeIntoItsShareOfTheFramePeriod) {
  const ReadBudgetSettings s;  // auto
  ReadBudget b(s);
  EXPECT_EQ(b.budget(), s.min_reads) << "nothing measured yet: one sibling group";
  const double period = 1.0 / 30.0, per_brick = 0.5e-3;
  b.observeFramePeriod(period);
  EXPECT_EQ(b.budget(), s.min_reads) << "no read time measured yet";
  b.observeReads(per_brick * 40, 40);
  EXPECT_DOUBLE_EQ(b.secondsPerBrick(), per_brick);
  const auto expected = static_cast<std::uint32_t>(std::floor(s.frame_fraction * period / per_brick));
  ASSERT_GT(expected, s.min_reads);
  ASSERT_LT(expected, s.max_reads);
  EXPECT_EQ(b.budget(), expected);
  // A shorter frame period leaves fewer reads.
  ReadBudget fast_frames(s);
  fast_frames.observeReads(per_brick * 40, 40);
  fast_frames.observeFramePeriod(period / 3.0);
  EXPECT_LT(fast_frames.budget(), expected);
  EXPECT_GE(fast_frames.budget(), s.min_reads);
}

TEST(ReadBudget, AutoFollowsADiskThatSlowsDownOrSpeedsUpWithinItsBounds) {
  const ReadBudgetSettings s{.max_reads = 100};
  ReadBudget b(s);
  b.observeFramePeriod(1.0 / 30.0);
  b.observeReads(1e-5 * 8, 8);  // 10 us per brick: more than the cap fits
  EXPECT_EQ(b.budget(), s.max_reads);
  std::uint32_t last = b.budget();
  for (int step = 0; step < 40; ++step) {  // the disk turns slow: 20 ms per brick
    b.observeReads(20e-3 * 8, 8);
    EXPECT_LE(b.budget(), last) << "step " << step;
    EXPECT_GE(b.budget(), s.min_reads);
    last = b.budget();
  }
  EXPECT_EQ(b.budget(), s.min_reads) << "a split still reads its sibling group";
  for (int step = 0; step < 40; ++step) {  // and fast again
    b.observeReads(1e-5 * 8, 8);
    EXPECT_GE(b.budget(), last) << "step " << step;
    EXPECT_LE(b.budget(), s.max_reads);
    last = b.budget();
  }
  EXPECT_EQ(b.budget(), s.max_reads);
  ReadBudget no_disk(s);  // a store-less cache reads in no time
  no_disk.observeReads(0.0, 8);
  EXPECT_EQ(no_disk.budget(), s.max_reads);
}

// While the GPU cut is refused splits, auto reads at least what those splits need, between M and
// 8 M and within the cap; before anything is measured, M; with nothing refused, the disk decides.
TEST(ReadBudget, AutoNeverFallsBelowWhatTheGpuCutWaitsFor) {
  const ReadBudgetSettings s{.max_reads = 200, .gpu_uploads = 16};
  ReadBudget b(s);
  EXPECT_EQ(b.budget(), s.gpu_uploads) << "nothing measured yet: M";
  b.observeDemand(8);
  EXPECT_EQ(b.demandFloor(), s.gpu_uploads) << "a demand below M: M";
  const double period = 1.0 / 30.0;
  b.observeFramePeriod(period);
  b.observeReads(10e-3 * 8, 8);  // 10 ms per brick: the period's half fits one brick
  EXPECT_EQ(b.budget(), s.gpu_uploads) << "a slow disk, and the GPU cut waits: M";
  b.observeDemand(100);
  EXPECT_EQ(b.demandFloor(), 100u);
  EXPECT_EQ(b.budget(), 100u) << "what the refused splits need";
  b.observeDemand(1000);
  EXPECT_EQ(b.demandFloor(), 8 * s.gpu_uploads) << "at most the children of M splits";
  EXPECT_EQ(b.budget(), 8 * s.gpu_uploads);
  ReadBudget capped({.max_reads = 50, .gpu_uploads = 16});
  capped.observeDemand(1000);
  EXPECT_EQ(capped.budget(), 50u) << "never above the cap";
  b.observeDemand(0);
  EXPECT_EQ(b.demandFloor(), 0u);
  EXPECT_EQ(b.budget(), s.min_reads) << "the cache is ahead: the disk's speed decides";
  for (int step = 0; step < 40; ++step) b.observeReads(1e-5 * 8, 8);  // the disk turns fast
  b.observeDemand(50);
  EXPECT_GT(b.budget(), 50u) << "a fast disk reads more than the floor";
  ReadBudget fixed({.fixed = 24, .gpu_uploads = 16});
  fixed.observeDemand(1000);
  EXPECT_EQ(fixed.budget(), 24u) << "a fixed budget has no floor";
  ReadBudget unknown_m(ReadBudgetSettings{});
  unknown_m.observeDemand(1000);
  EXPECT_EQ(unknown_m.budget(), unknown_m.settings().min_reads) << "M unknown: one sibling group";
}

// The cache reports what the GPU cut's refused splits need, and with M given, its first auto step
// may read M bricks instead of one sibling group.
TEST(BrickCache, DemandOfRefusedSplitsSetsTheFirstAutoBudget) {
  Fixture f;
  const CutTree& t = f.tree;
  std::uint32_t root_children = 0;
  for (std::uint32_t i = 0; i < t.childCount(t.root()); ++i) root_children += !t.transparent(t.firstChild(t.root()) + i);
  ASSERT_GT(root_children, 1u);
  for (const std::uint32_t m : {0u, 32u}) {
    BrickCacheOptions o;  // auto
    o.capacity = 400;
    o.gpu_uploads = m;
    o.lockstep = true;
    auto cache = makeCache(f.store.get(), f.tree, o);
    ASSERT_TRUE(cache);
    Session s(f.tree, *cache);
    const CacheFrameStats st = s.step(movingPi(f.store->layout(), 0), {48, 32});
    EXPECT_GT(st.misses, 0u) << "only the root is in RAM";
    EXPECT_EQ(st.demand, root_children) << "the root's split was refused: its children";
    EXPECT_EQ(st.read_budget, m ? m : 8u) << "M " << m;
    const std::uint64_t read = cache->totals().bricks_read - 1;  // the root, read at create()
    EXPECT_LE(read, st.read_budget);
    EXPECT_GE(read, root_children) << "the first step reads the children the GPU cut waits for";
    const CacheFrameStats next = s.step(movingPi(f.store->layout(), 1), {48, 32});
    EXPECT_LE(next.demand, 8 * next.misses) << "at most 8 children per refused split";
    ASSERT_TRUE(cache->checkInvariant(s.gpu).ok());
  }
}

TEST(ReadBudget, ParsesAutoOrAtLeastOneSiblingGroup) {
  EXPECT_EQ(parseReadBudget("auto").value(), 0u);
  EXPECT_EQ(parseReadBudget("8").value(), 8u);
  EXPECT_EQ(parseReadBudget("64").value(), 64u);
  EXPECT_EQ(readBudgetName(0), "auto");
  EXPECT_EQ(readBudgetName(64), "64");
  for (const char* bad : {"", "0", "7", "-8", "32x", "x32", "Auto", "4294967296", " 32"}) {
    auto r = parseReadBudget(bad);
    ASSERT_FALSE(r.ok()) << "'" << bad << "'";
    EXPECT_NE(r.error().message.find("\"" + std::string(bad) + "\""), std::string::npos) << r.error().message;
    EXPECT_NE(r.error().message.find("expected auto or a number"), std::string::npos) << r.error().message;
  }
}

TEST(BrickCache, RejectsReadBudgetSettingsThatCannotWork) {
  Fixture f;
  BrickCacheOptions o;  // auto
  o.capacity = 31;
  auto c = BrickCache::create(f.store.get(), f.tree, o);
  ASSERT_FALSE(c.ok());
  EXPECT_NE(c.error().message.find("too small for auto reads"), std::string::npos) << c.error().message;
  o.capacity = 80;
  for (double fraction : {0.0, -0.5, 1.5}) {
    o.read_frame_fraction = fraction;
    c = BrickCache::create(f.store.get(), f.tree, o);
    ASSERT_FALSE(c.ok()) << fraction;
    EXPECT_NE(c.error().message.find("share of the frame period"), std::string::npos) << c.error().message;
  }
  o.read_frame_fraction = 0.5;
  o.max_reads_per_frame = 7;
  c = BrickCache::create(f.store.get(), f.tree, o);
  ASSERT_FALSE(c.ok());
  EXPECT_NE(c.error().message.find("cap 7"), std::string::npos) << c.error().message;
}

// Auto on a store-less cache (reads take no time): the cap, bounded by the capacity; every step
// reads at most its budget; a fixed budget is what it says.
TEST(BrickCache, ReadBudgetKeepsItsBounds) {
  const VirtualTree v = virtualTree();
  const OctreeLayout* layout = &v.layout;
  const CutTree& tree = v.tree;
  for (const auto& [capacity, fixed] : {std::pair{600u, 0u}, std::pair{100u, 0u}, std::pair{600u, 16u}}) {
    BrickCacheOptions o;
    o.capacity = capacity;
    o.reads_per_frame = fixed;
    o.lockstep = true;
    const std::uint32_t expected = fixed ? fixed : std::min(o.max_reads_per_frame, (capacity - 16) / 2);
    auto cache = makeCache(nullptr, tree, o);
    ASSERT_TRUE(cache);
    Session s(tree, *cache);
    std::uint64_t read = cache->totals().bricks_read;
    for (int frame = 0; frame < 30; ++frame) {
      const CacheFrameStats st = s.step(movingPi(*layout, frame), {256, 32});
      const std::uint64_t now = cache->totals().bricks_read;
      EXPECT_EQ(st.read_budget, expected) << "N+ " << capacity << " frame " << frame;
      EXPECT_LE(now - read, st.read_budget) << "N+ " << capacity << " frame " << frame;
      read = now;
    }
    const Status inv = cache->checkInvariant(s.gpu);
    ASSERT_TRUE(inv.ok()) << "N+ " << capacity << ": " << inv.error().message;
    const CacheTotals t = cache->totals();
    EXPECT_EQ(t.read_budget_sum, std::uint64_t(expected) * t.loader_steps);
  }
}

// A disk that turns slow mid-session (the test's stand-in sleeps in each read): the auto budget,
// above one sibling group while reads are fast, drops to one group, for both policies.
void budgetFollowsTheDisk(CachePolicy policy) {
  Fixture f;
  std::atomic<bool> slow{false};
  BrickCacheOptions o;  // auto, not lockstep: frames paced, the loader beside them
  o.policy = policy;
  o.capacity = policy == CachePolicy::Lru ? 50 : 120;  // LRU reads only misses: small, so it evicts and reads again
  o.on_read = [&](std::uint32_t bricks) {
    if (slow.load()) std::this_thread::sleep_for(std::chrono::milliseconds(20) * bricks);
  };
  const std::uint32_t cap = std::min(o.max_reads_per_frame, (o.capacity - 16) / 2);
  auto cache = makeCache(f.store.get(), f.tree, o);
  ASSERT_TRUE(cache);
  Session s(f.tree, *cache);
  std::uint32_t fast_max = 0;
  double fast_ms = 0.0;
  int frame = 0;
  for (; frame < 40; ++frame) {
    const CacheFrameStats st = s.step(movingPi(f.store->layout(), frame), {32, 8});
    EXPECT_GE(st.read_budget, 8u);
    EXPECT_LE(st.read_budget, cap);
    fast_max = std::max(fast_max, st.read_budget);
    fast_ms = st.read_ms_per_brick;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  EXPECT_GT(fast_max, 8u) << cachePolicyName(policy) << ": fast reads (" << fast_ms << " ms per brick) fit more than one group";
  cache->waitIdle();
  slow = true;
  // Until the slow reads outweigh the fast ones in the running average (48 bricks at 20 ms: at least
  // 5 ms per brick whatever the fast reads were).
  const std::uint64_t read_before = cache->totals().bricks_read;
  for (int n = 0; n < 1000 && cache->totals().bricks_read < read_before + 48; ++n, ++frame) {
    const CacheFrameStats st = s.step(movingPi(f.store->layout(), frame), {32, 8});
    EXPECT_GE(st.read_budget, 8u);
    EXPECT_LE(st.read_budget, cap);
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  ASSERT_GE(cache->totals().bricks_read, read_before + 48) << cachePolicyName(policy) << ": the slow disk was hardly read";
  cache->waitIdle();
  s.step(movingPi(f.store->layout(), frame++), {32, 8});  // a step planned after the slow reads
  cache->waitIdle();
  const CacheFrameStats st = s.step(movingPi(f.store->layout(), frame), {32, 8});
  EXPECT_EQ(st.read_budget, 8u) << cachePolicyName(policy) << ": " << st.read_ms_per_brick << " ms per brick";
  EXPECT_GE(st.read_ms_per_brick, 5.0) << cachePolicyName(policy);
  EXPECT_GT(st.read_ms_per_brick, fast_ms);
}

TEST(BrickCache, ExtendedReadBudgetFollowsTheDisk) { budgetFollowsTheDisk(CachePolicy::ExtendedCut); }
TEST(BrickCache, LruReadBudgetFollowsTheDisk) { budgetFollowsTheDisk(CachePolicy::Lru); }

// `bench stream FLAGS` fails in one line naming each of `expected`, before it opens (or
// generates) the store.
void expectBenchStreamRejects(const std::string& name, const std::string& flags,
                              const std::vector<std::string>& expected) {
  ScratchDir dir(name);
  const auto store = dir / "none.vrs";
  const auto r = test::runVolroam("bench stream " + flags + " --store " + store.string() + " --out-dir " +
                                  (dir / "out").string() + " --chart ''");
  EXPECT_NE(r.exit_code, 0) << r.output;
  for (const std::string& e : expected) EXPECT_NE(r.output.find(e), std::string::npos) << r.output;
  EXPECT_EQ(std::count(r.output.begin(), r.output.end(), '\n'), 1) << "one line:\n" << r.output;
  EXPECT_FALSE(std::filesystem::exists(store));
}

// `bench stream` checks its read budgets before it opens (or generates) the store.
TEST(BenchStreamCli, RejectsABadReadBudgetInOneLineBeforeTouchingTheStore) {
  for (const std::string bad : {"auto,4", "fast", "0"})
    expectBenchStreamRejects("bench-stream-flags", "--reads " + bad,
                             {"bench stream: --reads: read budget", "expected auto or a number"});
}

// `bench stream --io` takes direct or buffered only, checked before the store.
TEST(BenchStreamCli, RejectsAnUnknownReadPathInOneLineBeforeTouchingTheStore) {
  expectBenchStreamRejects("bench-stream-io", "--io mmap", {"--io", "mmap", "buffered", "direct"});
}

// `bench stream --cost-variants` names an unknown variant in one line, before the store.
TEST(BenchStreamCli, RejectsAnUnknownCostVariantInOneLineBeforeTouchingTheStore) {
  expectBenchStreamRejects("bench-stream-variants", "--parts cost --cost-variants extended,cold",
                           {"--cost-variants: unknown variant \"cold\""});
}

// `bench stream --startup-bricks` takes N or numbers, and names a bad one in one line.
TEST(BenchStreamCli, RejectsABadStartupReadInOneLineBeforeTouchingTheStore) {
  expectBenchStreamRejects("bench-stream-startup", "--startup-bricks N,many",
                           {"--startup-bricks: \"many\" is not N or a number of bricks"});
}

// `bench stream --gpu-method` and `--s-plus-methods` take the cut's priority names, checked before
// the store.
TEST(BenchStreamCli, RejectsAnUnknownCutMethodInOneLineBeforeTouchingTheStore) {
  expectBenchStreamRejects("bench-stream-gpu-method", "--gpu-method greedy",
                           {"--gpu-method: unknown cut priority \"greedy\"", "lagrangian"});
  expectBenchStreamRejects("bench-stream-s-plus", "--s-plus-methods improved,fast",
                           {"--s-plus-methods: unknown cut priority \"fast\"", "improved-upload"});
}

// The reads part's stores, modes and bytes per pass, and the parts, are checked before any store
// is opened or generated: a bad one is named in one line.
TEST(BenchStreamCli, RejectsBadReadStoresModesAndPartsInOneLineBeforeTouchingTheStore) {
  for (const std::string bad : {"16x", "2", "257", "big"})
    expectBenchStreamRejects("bench-stream-read-stores", "--parts reads --read-stores store," + bad,
                             {"--read-stores: \"" + bad + "\" is neither store nor a brick edge 4..256"});
  expectBenchStreamRejects("bench-stream-read-modes", "--parts reads --read-modes single,fast",
                           {"--read-modes: unknown read mode \"fast\"", "grouped-direct"});
  expectBenchStreamRejects("bench-stream-read-mib", "--parts reads --read-pass-mib 0", {"--read-pass-mib must be above 0"});
  expectBenchStreamRejects("bench-stream-parts", "--parts reads,speed", {"--parts: unknown part \"speed\"", "loader-groups"});
}

// Runs `volroam bench stream ARGS` with its store, outputs and JSON in `dir` (no chart) and parses
// the JSON into `j` (its printout into `output`); a failed run fails the test (check
// HasFatalFailure()).
void runBenchStream(const ScratchDir& dir, const std::string& args, nlohmann::json& j, std::string* output = nullptr) {
  const auto json_path = dir / "bench.json";
  const auto r = test::runVolroam("bench stream " + args + " --store " + (dir / "s.vrs").string() + " --out-dir " +
                                  (dir / "out").string() + " --chart '' --read-chart '' --json " + json_path.string());
  ASSERT_EQ(r.exit_code, 0) << r.output;
  if (output) *output = r.output;
  std::ifstream in(json_path);
  j = nlohmann::json::parse(in);
}

// The cost curve on tiny virtual trees: only the variants asked, --frames steps per replay (one
// loader step per frame, lockstep), and its statistics consistent with the replays' medians.
TEST(BenchStreamCli, CostCurveRunsTheVariantsAskedForTheFramesAsked) {
  ScratchDir dir("bench-stream-cost");
  nlohmann::json j;
  std::string output;
  runBenchStream(dir,
                 "--parts cost --generator angio:48 --cost-gib 0.01,0.08 --cost-variants extended,extended+flushed"
                 " --cost-flush-mib 1 --cost-repeats 3 --frames 12",
                 j, &output);
  if (HasFatalFailure()) return;
  const nlohmann::json& cost = j.at("cache_update_cost");
  ASSERT_EQ(cost.size(), 4u) << cost.dump(1);  // 2 sizes x 2 variants, no lru
  std::set<std::string> policies;
  for (const nlohmann::json& c : cost) {
    policies.insert(c.at("policy").get<std::string>());
    EXPECT_EQ(c.at("loader_steps").get<std::uint64_t>(), 12u) << c.dump();
    const std::vector<double> medians = c.at("cache_update_cpu_ms_median_per_repeat").get<std::vector<double>>();
    ASSERT_EQ(medians.size(), 3u);
    EXPECT_EQ(c.at("cache_update_cpu_ms_min_of_medians").get<double>(), *std::min_element(medians.begin(), medians.end()));
    EXPECT_LE(c.at("cache_update_cpu_ms_min_of_medians").get<double>(), c.at("cache_update_cpu_ms_median").get<double>());
    EXPECT_GT(c.at("s_plus_bricks_at_end").get<double>(), 1.0) << "S+ never split";
    EXPECT_GT(c.at("s_plus_splittable_per_step").get<double>(), 0.0);
    EXPECT_LE(c.at("s_plus_splittable_per_step").get<double>(), c.at("s_plus_bricks_per_step").get<double>());
    EXPECT_LE(c.at("c_plus_per_step").get<double>(), c.at("s_plus_bricks_per_step").get<double>());
    if (c.at("volume_gib").get<double>() == 0.01) {  // the first size over itself
      EXPECT_EQ(c.at("cache_update_cpu_over_first_size_paired_median").get<double>(), 1.0);
    }
  }
  EXPECT_EQ(policies, (std::set<std::string>{"extended", "extended+flushed"}));
  EXPECT_NE(output.find("largest / smallest over the sizes"), std::string::npos) << output;
}

// The reads part on the --store and on a tiny store of another brick size, generated once into
// --read-store-dir (a second run opens it): both report single and grouped reads, each pass with
// its reads and bytes, per-round ratios, and the model of the time per read over both stores.
TEST(BenchStreamCli, ReadsPartMeasuresAStoreOfAnotherBrickSizeInBothModes) {
  ScratchDir dir("bench-stream-read-stores");
  const std::string args = "--parts reads --generator angio:48 --read-stores store,16 --read-generator angio:48 --read-store-dir " +
                           (dir / "stores").string() +
                           " --read-modes single,grouped,single-direct,grouped-direct --read-groups 3 --read-rounds 2 --no-drop-caches";
  nlohmann::json j;
  std::string output;
  runBenchStream(dir, args, j, &output);
  if (HasFatalFailure()) return;
  EXPECT_NE(output.find("generating angio:48 (16^3 bricks)"), std::string::npos) << output;
  EXPECT_TRUE(std::filesystem::exists(dir / "stores" / "stream-reads-angio-48-b16.vrs"));
  const nlohmann::json& stores = j.at("read_throughput").at("stores");
  ASSERT_EQ(stores.size(), 2u) << stores.dump(1);
  EXPECT_EQ(stores[0].at("store"), "store");
  EXPECT_EQ(stores[0].at("brick_size").get<std::uint32_t>(), 32u);
  EXPECT_EQ(stores[1].at("store"), "b16");
  EXPECT_EQ(stores[1].at("brick_size").get<std::uint32_t>(), 16u);
  for (const nlohmann::json& st : stores) {
    const std::uint64_t brick = st.at("brick_bytes").get<std::uint64_t>();
    EXPECT_EQ(brick, std::uint64_t(st.at("brick_size").get<std::uint32_t>()) * st.at("brick_size").get<std::uint32_t>() *
                         st.at("brick_size").get<std::uint32_t>() * 2u);
    const nlohmann::json& r = st.at("reads");
    std::set<std::string> keys;
    for (const nlohmann::json& p : r.at("passes")) {
      const std::string key = p.at("key").get<std::string>();
      keys.insert(key);
      const bool grouped = p.at("grouped").get<bool>();
      const std::uint64_t groups = std::min<std::uint64_t>(3, r.at("groups_in_store").get<std::uint64_t>());
      EXPECT_EQ(p.at("read_calls").get<std::uint64_t>(), grouped ? groups : 8 * groups) << p.dump();
      EXPECT_EQ(p.at("bytes_per_read").get<std::uint64_t>(), grouped ? 8 * brick : brick) << p.dump();
      EXPECT_NEAR(p.at("mb").get<double>(), double(groups * 8 * brick) / 1e6, 1e-9) << p.dump();
      EXPECT_GT(p.at("ms_per_read").get<double>(), 0.0);
    }
    EXPECT_TRUE(keys.count("single") && keys.count("grouped")) << r.dump(1);
    EXPECT_EQ(keys.count("single-readahead"), 0u);  // not asked for
    EXPECT_EQ(r.at("passes").size(), 2 * keys.size());
    const nlohmann::json& ratio = r.at("ratio_median").at("grouped_over_single_readahead_off");
    EXPECT_EQ(ratio.at("per_round").size(), 2u);
    EXPECT_GT(ratio.at("median").get<double>(), 0.0);
    EXPECT_EQ(r.at("ratio_median").contains("grouped_over_single_readahead_on"), false);
  }
  // The smaller store has more groups than the larger; with 2 rounds of 3 groups per mode the
  // 32^3 store (one group: the root's) reads groups again, and says so.
  EXPECT_GT(stores[0].at("reads").at("reused_passes").get<std::uint32_t>(), 0u);
  EXPECT_NE(output.find("read groups read before in this run"), std::string::npos) << output;
  const nlohmann::json& model = j.at("read_throughput").at("model");
  ASSERT_TRUE(model.contains("buffered")) << model.dump(1);
  EXPECT_EQ(model.at("buffered").at("points").get<std::size_t>(), 4u);
  EXPECT_EQ(model.at("buffered").at("predicted").size(), 2u);
  // Generated once: the second run opens the store.
  runBenchStream(dir, args, j, &output);
  if (HasFatalFailure()) return;
  EXPECT_EQ(output.find("generating"), std::string::npos) << output;
  EXPECT_EQ(j.at("read_throughput").at("stores").size(), 2u);
}

// loader-groups: lockstep replays with the extended cache and LRU; every brick that entered RAM is
// counted in one of the groups, the runs partition the groups, and the loader made at least one
// read call per group.
TEST(BenchStreamCli, LoaderGroupsCountsTheGroupsAndRunsOfBothPolicies) {
  ScratchDir dir("bench-stream-loader-groups");
  nlohmann::json j;
  runBenchStream(dir,
                 "--parts loader-groups --paths default --generator angio:160 --bricks 64 --uploads 8 --ram-bricks 160"
                 " --startup-bricks 0 --frames 30 --no-drop-caches",
                 j);
  if (HasFatalFailure()) return;
  const nlohmann::json& runs = j.at("loader_groups");
  ASSERT_EQ(runs.size(), 2u) << runs.dump(1);
  std::set<std::string> policies;
  for (const nlohmann::json& r : runs) {
    policies.insert(r.at("policy").get<std::string>());
    EXPECT_EQ(r.at("steps").get<std::uint64_t>(), 30u);
    const std::uint64_t groups = r.at("groups").get<std::uint64_t>(), run_count = r.at("runs").get<std::uint64_t>();
    EXPECT_GT(r.at("bricks_read").get<std::uint64_t>(), 0u) << r.dump();
    EXPECT_GE(r.at("bricks_read").get<std::uint64_t>(), groups);
    EXPECT_LE(run_count, groups);
    EXPECT_GT(run_count, 0u);
    EXPECT_LE(groups, r.at("loader_read_calls").get<std::uint64_t>()) << r.dump();
    double share = 0;
    for (const auto& [len, x] : r.at("share_of_groups_in_runs_of").items()) share += x.get<double>();
    EXPECT_NEAR(share, 1.0, 1e-9) << r.dump();
    EXPECT_GE(r.at("bytes_per_read_if_runs_merged").get<double>(), r.at("bytes_per_read_now").get<double>());
  }
  EXPECT_EQ(policies, (std::set<std::string>{"extended", "lru"}));
}

// The control in-core+refuse: no cache, but the GPU cut is refused splits at random; plain in-core
// is refused none. Both replay the frames asked; the affordable misses are a part of the misses.
TEST(BenchStreamCli, InCoreRefuseControlRefusesSplitsAndInCoreNone) {
  ScratchDir dir("bench-stream-refuse");
  nlohmann::json j;
  runBenchStream(dir,
                 "--parts paths --paths default --policies in-core,in-core+refuse --refuse-share 0.5"
                 " --generator angio:160 --bricks 64 --uploads 8 --repeats 1 --frames 30 --no-drop-caches",
                 j);
  if (HasFatalFailure()) return;
  std::set<std::string> seen;
  for (const nlohmann::json& run : j.at("runs")) {
    const std::string policy = run.at("policy").get<std::string>();
    seen.insert(policy);
    EXPECT_EQ(run.at("frames").get<std::size_t>(), 30u);
    if (policy == "in-core") {
      EXPECT_EQ(run.at("refused_per_frame").get<double>(), 0.0);
      EXPECT_EQ(run.at("miss_frame_share").get<double>(), 0.0);
      EXPECT_EQ(run.at("affordable_miss_frame_share").get<double>(), 0.0);
    } else {
      EXPECT_GT(run.at("refused_per_frame").get<double>(), 0.0) << run.dump();
      EXPECT_GT(run.at("miss_frame_share").get<double>(), 0.0) << run.dump();
    }
    // The misses the frame's uploads could have taken are some of the misses.
    EXPECT_LE(run.at("affordable_miss_frame_share").get<double>(), run.at("miss_frame_share").get<double>());
    EXPECT_LE(run.at("affordable_misses_per_frame").get<double>(), run.at("misses_per_frame").get<double>());
  }
  EXPECT_EQ(seen, (std::set<std::string>{"in-core", "in-core+refuse"}));
  // The chart's trade-off data: the path's block holds every run but in-core, at its miss share and
  // its mean E(cut) in % above the in-core run's.
  std::ifstream in(dir / "out" / "stream-tradeoff.dat");
  ASSERT_TRUE(in) << "no stream-tradeoff.dat";
  double incore = 0.0;
  std::vector<std::pair<double, double>> expected;
  for (const nlohmann::json& run : j.at("runs"))
    if (run.at("policy") == "in-core") incore = run.at("e_cut_mean").get<double>();
  ASSERT_GT(incore, 0.0);
  for (const nlohmann::json& run : j.at("runs"))
    if (run.at("policy") != "in-core")
      expected.push_back({run.at("miss_frame_share").get<double>(),
                          100.0 * (run.at("e_cut_mean").get<double>() / incore - 1.0)});
  std::vector<std::pair<double, double>> got;
  for (std::string line; std::getline(in, line);) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream row(line);
    double share = 0.0, above = 0.0;
    std::string policy;
    row >> share >> above >> policy;
    EXPECT_EQ(policy, "\"in-core+refuse\"") << line;
    got.push_back({share, above});
  }
  ASSERT_EQ(got.size(), expected.size());
  for (std::size_t i = 0; i < got.size(); ++i) {
    EXPECT_NEAR(got[i].first, expected[i].first, 1e-5);
    EXPECT_NEAR(got[i].second, expected[i].second, 1e-4 * std::max(1.0, std::abs(expected[i].second)));
  }
}

// The GPU cut's decisions per run (splits, collapses, chain collapses, the stop rule of every
// frame, churn) and per frame with --frame-detail; the control --gpu-no-chain-collapses is
// recorded and does no chain collapse.
TEST(BenchStreamCli, PathRunsReportTheGpuCutsDecisions) {
  ScratchDir dir("bench-stream-decisions");
  for (const bool control : {false, true}) {
    nlohmann::json j;
    std::string output;
    runBenchStream(dir,
                   std::string("--parts paths --paths fast-roam --policies in-core --generator angio:160 --bricks 64"
                               " --uploads 8 --repeats 1 --frames 30 --frame-detail 30 --no-drop-caches") +
                       (control ? " --gpu-no-chain-collapses" : ""),
                   j, &output);
    if (HasFatalFailure()) return;
    EXPECT_EQ(j.at("gpu_no_chain_collapses").get<bool>(), control);
    EXPECT_NE(output.find("GPU cut per frame: uploads"), std::string::npos) << output;
    const nlohmann::json& run = j.at("runs").at(0);
    const nlohmann::json& frames = run.at("first_frames");
    ASSERT_EQ(frames.at("splits").size(), 30u);
    ASSERT_EQ(frames.at("stop").size(), 30u);
    double splits = 0, collapses = 0;
    for (std::size_t i = 0; i < 30; ++i) {
      splits += frames.at("splits")[i].get<double>();
      collapses += frames.at("collapses")[i].get<double>();
    }
    EXPECT_NEAR(run.at("splits_per_frame").get<double>(), splits / 30.0, 1e-12);
    EXPECT_NEAR(run.at("collapses_per_frame").get<double>(), collapses / 30.0, 1e-12);
    EXPECT_GT(splits, 0.0);
    EXPECT_LE(run.at("chain_collapses_per_frame").get<double>(), run.at("collapses_per_frame").get<double>());
    if (control) {
      EXPECT_EQ(run.at("chain_collapses_per_frame").get<double>(), 0.0);
    }
    int stops = 0;
    for (const auto& [rule, n] : run.at("stop_rules").items()) stops += n.get<int>();
    EXPECT_EQ(stops, 30);
    const double short_lived = run.at("short_lived_upload_share").get<double>();
    EXPECT_GE(short_lived, 0.0);
    EXPECT_LE(short_lived, 1.0);
    EXPECT_GE(run.at("reentries_per_frame").get<double>(), 0.0);
  }
}

// With several --s-plus-methods the extended variants run once per method, named by it; LRU (no
// S+) once. The GPU cut is the renderer's by default (lagrangian, renderer/cut_session.h), S+'s
// the cache's (BrickCacheOptions::cut), as the JSON records.
TEST(BenchStreamCli, CostCurveRunsTheExtendedCutOncePerSPlusMethod) {
  ScratchDir dir("bench-stream-s-plus-methods");
  nlohmann::json j;
  runBenchStream(dir,
                 "--parts cost --generator angio:48 --cost-gib 0.01 --cost-variants extended,lru"
                 " --s-plus-methods improved,lagrangian --cost-repeats 1 --frames 8",
                 j);
  if (HasFatalFailure()) return;
  EXPECT_EQ(j.at("gpu_method").get<std::string>(), "lagrangian");
  EXPECT_EQ(j.at("s_plus_methods").get<std::vector<std::string>>(), (std::vector<std::string>{"improved", "lagrangian"}));
  std::set<std::pair<std::string, std::string>> runs;
  for (const nlohmann::json& c : j.at("cache_update_cost")) {
    runs.insert({c.at("policy").get<std::string>(), c.at("s_plus_method").get<std::string>()});
    EXPECT_EQ(c.at("loader_steps").get<std::uint64_t>(), 8u) << c.dump();
  }
  EXPECT_EQ(runs, (std::set<std::pair<std::string, std::string>>{
                      {"extended:improved", "improved"}, {"extended:lagrangian", "lagrangian"}, {"lru", "-"}}));
}

}  // namespace
}  // namespace volroam
