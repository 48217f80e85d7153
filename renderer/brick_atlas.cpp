#include "renderer/brick_atlas.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <cstring>
#include <deque>
#include <mutex>
#include <thread>
#include <utility>

#include <glm/vector_relational.hpp>

#include "renderer/vk_check.h"

namespace volroam {

namespace {

// Slots laid out in a near-cubic grid: x = ceil(cbrt(n)), then y, then z as needed.
glm::uvec3 slotGrid(std::uint64_t capacity) {
  glm::u64vec3 g;
  g.x = static_cast<std::uint64_t>(std::ceil(std::cbrt(static_cast<double>(capacity))));
  g.y = static_cast<std::uint64_t>(std::ceil(std::sqrt(double(capacity) / double(g.x))));
  g.z = (capacity + g.x * g.y - 1) / (g.x * g.y);
  return glm::uvec3(g);
}

}  // namespace

// The brick summaries' worker: one thread, as the machine may have two cores (lavapipe's threads
// and the streaming loader share them); one keeps up with M = 32 bricks of 32^3 a frame at about
// 6 ms of a core. Jobs own a copy of their brick's samples (buffers recycled through a pool), so
// nothing the atlas frees or overwrites is read here. A job whose slot's generation moved on (the
// brick left, or another took the slot) is skipped; the atlas checks the generation again when it
// applies a result, so this is only a saving.
class SummaryWorker {
 public:
  struct Result {
    std::uint32_t slot, generation;
    std::uint64_t summary;
  };
  SummaryWorker(std::function<std::uint64_t(const Scalar*)> summary, std::uint32_t slots, std::size_t max_queued)
      : summary_(std::move(summary)), generation_(slots), max_queued_(max_queued), thread_([this] { run(); }) {}
  ~SummaryWorker() {
    {
      std::lock_guard lock(mutex_);
      stop_ = true;
    }
    wake_.notify_all();
    thread_.join();
  }
  SummaryWorker(const SummaryWorker&) = delete;
  SummaryWorker& operator=(const SummaryWorker&) = delete;

  // A slot's generation changes whenever its brick does (only the atlas's thread writes it).
  std::uint32_t bump(std::uint32_t slot) { return generation_[slot].fetch_add(1, std::memory_order_relaxed) + 1; }
  std::uint32_t generation(std::uint32_t slot) const { return generation_[slot].load(std::memory_order_relaxed); }
  std::vector<Scalar> takeBuffer() {
    std::lock_guard lock(mutex_);
    if (pool_.empty()) return {};
    std::vector<Scalar> b = std::move(pool_.back());
    pool_.pop_back();
    return b;
  }
  void giveBack(std::vector<Scalar>&& samples) {
    std::lock_guard lock(mutex_);
    pool_.push_back(std::move(samples));
  }
  // Queues the summary of `samples` (taken from the caller) for `slot` at `generation`; false,
  // with `samples` untouched, when the queue is full.
  bool push(std::uint32_t slot, std::uint32_t generation, std::vector<Scalar>& samples) {
    {
      std::lock_guard lock(mutex_);
      if (queue_.size() >= max_queued_) return false;
      queue_.push_back({slot, generation, std::move(samples)});
    }
    wake_.notify_one();
    return true;
  }
  // The results finished since the last call, oldest first.
  void drain(std::vector<Result>& out) {
    out.clear();
    std::lock_guard lock(mutex_);
    out.swap(results_);
  }
  void waitIdle() {
    std::unique_lock lock(mutex_);
    idle_.wait(lock, [&] { return queue_.empty() && !busy_; });
  }

 private:
  struct Job {
    std::uint32_t slot, generation;
    std::vector<Scalar> samples;
  };
  void run() {
    std::unique_lock lock(mutex_);
    for (;;) {
      wake_.wait(lock, [&] { return stop_ || !queue_.empty(); });
      if (stop_) return;  // queued jobs are dropped with the queue
      Job job = std::move(queue_.front());
      queue_.pop_front();
      busy_ = true;
      lock.unlock();
      const bool current = generation(job.slot) == job.generation;
      const std::uint64_t summary = current ? summary_(job.samples.data()) : 0;
      lock.lock();
      if (current) results_.push_back({job.slot, job.generation, summary});
      pool_.push_back(std::move(job.samples));
      busy_ = false;
      if (queue_.empty()) idle_.notify_all();
    }
  }

  const std::function<std::uint64_t(const Scalar*)> summary_;
  std::vector<std::atomic<std::uint32_t>> generation_;
  const std::size_t max_queued_;
  std::mutex mutex_;
  std::condition_variable wake_, idle_;
  std::deque<Job> queue_;
  std::vector<Result> results_;
  std::vector<std::vector<Scalar>> pool_;
  bool busy_ = false, stop_ = false;
  std::thread thread_;  // last: starts when the rest is built
};

AtlasDeviceLimit atlasDeviceLimit(const Context& ctx, std::uint32_t brick_size) {
  VkImageFormatProperties format{};
  const VkResult r = vkGetPhysicalDeviceImageFormatProperties(
      ctx.physicalDevice(), VK_FORMAT_R16_UNORM, VK_IMAGE_TYPE_3D, VK_IMAGE_TILING_OPTIMAL,
      VK_IMAGE_USAGE_SAMPLED_BIT | VK_IMAGE_USAGE_TRANSFER_DST_BIT, 0, &format);
  if (r != VK_SUCCESS) return {0, "R16_UNORM 3D images are not supported"};
  const std::uint64_t b = std::max<std::uint32_t>(brick_size, 1);
  const std::uint32_t edge = std::min({format.maxExtent.width, format.maxExtent.height, format.maxExtent.depth});
  const std::uint64_t slot_bytes = b * b * b * 2;
  std::uint64_t heap = 0;
  const VkPhysicalDeviceMemoryProperties& mem = ctx.memoryProperties();
  for (std::uint32_t i = 0; i < mem.memoryHeapCount; ++i)
    if (mem.memoryHeaps[i].flags & VK_MEMORY_HEAP_DEVICE_LOCAL_BIT) heap = std::max<std::uint64_t>(heap, mem.memoryHeaps[i].size);
  const std::uint64_t bytes = std::min<std::uint64_t>(heap, format.maxResourceSize);
  // The largest slot count whose grid fits the extent (binary search; the grid grows with n).
  const auto fits = [&](std::uint64_t n) { return glm::all(glm::lessThanEqual(glm::u64vec3(slotGrid(n)) * b, glm::u64vec3(edge))); };
  std::uint64_t lo = 0, hi = (edge / b) * (edge / b) * (edge / b);
  while (lo < hi) {
    const std::uint64_t mid = lo + (hi - lo + 1) / 2;
    if (fits(mid)) lo = mid; else hi = mid - 1;
  }
  const std::uint64_t by_memory = bytes / slot_bytes;
  char gib[32];
  std::snprintf(gib, sizeof gib, "%.1f GiB", double(bytes) / double(1ull << 30));
  if (by_memory < lo)
    return {by_memory, std::string(gib) + (heap <= format.maxResourceSize ? " of device-local memory" : " per 3D image")};
  return {lo, "3D images of at most " + std::to_string(edge) + " texels a side"};
}

BrickAtlas::BrickAtlas(const Context& ctx, const BrickStore& store, const AtlasOptions& options)
    : ctx_(ctx), store_(store), options_(options) {
  VR_CHECK(options.max_bricks > 0 && options.max_uploads > 0, "atlas budgets must be positive");
  const std::uint32_t b = store.layout().brickSize();
  capacity_ = std::min<std::uint32_t>(options.max_bricks + options.max_uploads,
                                      static_cast<std::uint32_t>(store.layout().nodeCount()) + options.max_uploads);
  slot_grid_ = slotGrid(capacity_);
  texels_ = slot_grid_ * b;
  const std::uint32_t limit = ctx.properties().limits.maxImageDimension3D;
  if (texels_.x > limit || texels_.y > limit || texels_.z > limit)
    throw VulkanError("brick atlas of " + std::to_string(capacity_) + " slots exceeds the device's 3D image limit " +
                          std::to_string(limit),
                      VK_ERROR_FORMAT_NOT_SUPPORTED);
  ImageDesc desc{.format = VK_FORMAT_R16_UNORM, .extent = {texels_.x, texels_.y, texels_.z}};
  image_ = createImage(ctx, desc, "volume/brick-atlas");
  ctx.submitAndWait([&](VkCommandBuffer cmd) {
    imageBarrier(cmd, image_.get(), VK_PIPELINE_STAGE_TOP_OF_PIPE_BIT, 0, VK_IMAGE_LAYOUT_UNDEFINED,
                 VK_PIPELINE_STAGE_TRANSFER_BIT, VK_ACCESS_TRANSFER_WRITE_BIT, VK_IMAGE_LAYOUT_GENERAL);
    const VkClearColorValue zero{};
    const VkImageSubresourceRange range{VK_IMAGE_ASPECT_COLOR_BIT, 0, 1, 0, 1};
    vkCmdClearColorImage(cmd, image_.get(), VK_IMAGE_LAYOUT_GENERAL, &zero, 1, &range);
    imageBarrier(cmd, image_.get(), VK_PIPELINE_STAGE_TRANSFER_BIT, VK_ACCESS_TRANSFER_WRITE_BIT,
                 VK_IMAGE_LAYOUT_GENERAL, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT,
                 VK_ACCESS_SHADER_READ_BIT, VK_IMAGE_LAYOUT_GENERAL);
  });
  brick_bytes_ = store.brickBytes();
  staging_ = createBuffer(ctx, brick_bytes_ * options.max_uploads * kFramesInFlight,
                          VK_BUFFER_USAGE_TRANSFER_SRC_BIT, MemoryIntent::Upload, "volume/staging-ring");
  free_.resize(capacity_);
  for (std::uint32_t i = 0; i < capacity_; ++i) free_[i] = capacity_ - 1 - i;  // slot 0 first
  slot_of_node_.reset(store.layout().nodeCount());
  node_of_slot_.assign(capacity_, kNoNode);
  summary_of_slot_.assign(capacity_, 0);
  summary_pending_.assign(capacity_, 0);
  staged_at_.assign(capacity_, 0);
  in_cut_.reset(store.layout().nodeCount());
}

BrickAtlas::~BrickAtlas() = default;

void BrickAtlas::setBrickSummary(std::function<std::uint64_t(const Scalar*)> summary, std::uint64_t stand_in) {
  VR_CHECK(prepares_ == 0, "BrickAtlas::setBrickSummary after the first prepare");
  worker_.reset();
  summary_ = std::move(summary);
  stand_in_ = stand_in;
  if (summary_ && options_.summary_worker)
    worker_ = std::make_unique<SummaryWorker>(summary_, capacity_, std::size_t(kSummaryQueueFrames) * options_.max_uploads);
}

void BrickAtlas::waitForSummaries() const {
  if (worker_) worker_->waitIdle();
}

// The worker's results whose slot still holds the brick they were computed from.
void BrickAtlas::applySummaries() {
  summary_stats_ = {};
  if (!worker_) return;
  std::vector<SummaryWorker::Result> results;
  worker_->drain(results);
  for (const SummaryWorker::Result& r : results) {
    if (r.generation != worker_->generation(r.slot) || !summary_pending_[r.slot]) continue;
    summary_of_slot_[r.slot] = r.summary;
    summary_pending_[r.slot] = 0;
    ++summary_stats_.applied;
    const auto frames = static_cast<std::uint32_t>(prepares_ - staged_at_[r.slot]);
    summary_stats_.max_frames = std::max(summary_stats_.max_frames, frames);
    summary_stats_.frames_sum += frames;
  }
}

Status BrickAtlas::readBrick(std::uint32_t node, Scalar* out) const {
  return options_.source ? options_.source->copyBrick(node, out) : store_.readBrick(node, out);
}

// Bricks staged while the worker's queue was full, oldest first, read again and queued while
// there is room; those that left their slot since are dropped. A brick whose read fails keeps the
// stand-in (the same image, without the clip's saving).
void BrickAtlas::queueDeferredSummaries() {
  std::vector<Scalar> samples;
  std::size_t kept = 0;
  bool room = true;
  for (const Deferred& d : deferred_) {
    if (worker_->generation(d.slot) != d.generation) continue;
    if (room) {
      if (samples.empty()) samples = worker_->takeBuffer();
      samples.resize(store_.brickSamples());
      if (!readBrick(node_of_slot_[d.slot], samples.data())) continue;
      room = worker_->push(d.slot, d.generation, samples);
      if (room) continue;
    }
    deferred_[kept++] = d;
  }
  deferred_.resize(kept);
  if (!samples.empty()) worker_->giveBack(std::move(samples));
}

// The summary a newly staged brick's slot holds: the stand-in while the worker computes it
// (queued now, or deferred while its queue is full), or computed here without a worker. Takes
// `samples` when it queues them.
std::uint64_t BrickAtlas::stageSummary(std::uint32_t slot, std::vector<Scalar>& samples) {
  if (worker_) {
    const std::uint32_t generation = worker_->bump(slot);
    summary_pending_[slot] = 1;
    staged_at_[slot] = prepares_;
    if (!worker_->push(slot, generation, samples)) deferred_.push_back({slot, generation});
    return stand_in_;
  }
  ++summary_stats_.computed_inline;
  return summary_(samples.data());
}

glm::uvec3 BrickAtlas::slotTexel(std::uint32_t slot) const {
  const glm::uvec3 c{slot % slot_grid_.x, (slot / slot_grid_.x) % slot_grid_.y,
                     slot / (slot_grid_.x * slot_grid_.y)};
  return c * store_.layout().brickSize();
}

std::uint32_t BrickAtlas::retiredSlots() const {
  std::uint32_t n = 0;
  for (const auto& q : retire_) n += static_cast<std::uint32_t>(q.size());
  return n;
}

void BrickAtlas::beginFrame(std::uint32_t frame_slot) {
  auto& queue = retire_[frame_slot];
  free_.insert(free_.end(), queue.begin(), queue.end());
  queue.clear();
  pending_[frame_slot].clear();
}

Expected<std::uint32_t> BrickAtlas::prepare(std::span<const std::uint32_t> cut,
                                            std::uint32_t frame_slot) {
  const auto node_count = static_cast<std::uint32_t>(slot_of_node_.size());
  std::uint32_t missing = 0;
  for (std::uint32_t node : cut) {
    VR_CHECK(node < node_count, "cut node id out of range");
    VR_CHECK(!in_cut_[node], "a node appears twice in the cut");
    in_cut_[node] = 1;
    if (slotOf(node) == kNoSlot) ++missing;
  }
  const auto clear_marks = [&] {
    for (std::uint32_t node : cut) in_cut_[node] = 0;
  };
  if (missing > options_.max_uploads) {
    clear_marks();
    return makeError("brick atlas: the cut needs " + std::to_string(missing) +
                     " uploads, more than this frame's allowance M = " +
                     std::to_string(options_.max_uploads));
  }
  if (cut.size() > options_.max_bricks) {
    clear_marks();
    return makeError("brick atlas: cut of " + std::to_string(cut.size()) +
                     " bricks exceeds N = " + std::to_string(options_.max_bricks));
  }
  ++prepares_;
  applySummaries();
  // Nodes of the previous cut that left were last sampled by the frame before this one: their
  // slots are free once that frame slot's fence has signalled. A summary still on its way for
  // one of them is dropped (the slot's generation moves on).
  auto& retire = retire_[(frame_slot + kFramesInFlight - 1) % kFramesInFlight];
  for (std::uint32_t node : resident_cut_) {
    if (std::as_const(in_cut_)[node]) continue;  // const: no page for a node that left
    const std::uint32_t slot = slotOf(node);
    retire.push_back(slot);
    node_of_slot_[slot] = kNoNode;
    setSlot(node, kNoSlot);
    summary_pending_[slot] = 0;
    if (worker_) worker_->bump(slot);
  }
  if (worker_) queueDeferredSummaries();
  auto& pending = pending_[frame_slot];
  pending.clear();
  auto* staging = static_cast<std::uint8_t*>(staging_.mapped);
  const VkDeviceSize region = brick_bytes_ * options_.max_uploads * frame_slot;
  Status status = Ok{};
  // With a summary the brick is read into host memory first (staging memory may be
  // write-combined, slow to read back): a buffer the worker's job then owns, or the scratch.
  std::vector<Scalar> samples;
  std::vector<Scalar>& host = worker_ ? samples : scratch_;
  for (std::uint32_t node : cut) {
    if (slotOf(node) != kNoSlot) continue;
    VR_CHECK(!free_.empty(), "brick atlas has no free slot (N + M slots should always suffice)");
    const std::uint32_t slot = free_.back();
    free_.pop_back();
    const VkDeviceSize offset = region + brick_bytes_ * pending.size();
    auto* out = reinterpret_cast<Scalar*>(staging + offset);
    if (summary_) {
      if (worker_ && host.empty()) host = worker_->takeBuffer();
      host.resize(store_.brickSamples());
    }
    Scalar* read_to = summary_ ? host.data() : out;
    status = readBrick(node, read_to);
    if (status && summary_) std::memcpy(out, read_to, brick_bytes_);
    if (!status) {
      free_.push_back(slot);
      break;
    }
    setSlot(node, slot);
    node_of_slot_[slot] = node;
    summary_of_slot_[slot] = summary_ ? stageSummary(slot, host) : 0;
    pending.push_back({slot, offset});
  }
  if (worker_ && !samples.empty()) worker_->giveBack(std::move(samples));
  for (std::uint32_t node : cut)
    if (slotOf(node) != kNoSlot) summary_stats_.pending += summary_pending_[slotOf(node)];
  summary_stats_.deferred = static_cast<std::uint32_t>(deferred_.size());
  clear_marks();
  resident_cut_.assign(cut.begin(), cut.end());
  slot_of_node_.sweep();  // free the pages of nodes that left the cut
  in_cut_.sweep();
  if (!status) return status.error();
  return static_cast<std::uint32_t>(pending.size());
}

void BrickAtlas::recordUploads(VkCommandBuffer cmd, std::uint32_t frame_slot) const {
  const auto& pending = pending_[frame_slot];
  if (pending.empty()) return;
  // The copies write slots no in-flight frame samples (retire queues), but the layout and the
  // memory still need ordering against earlier dispatches on this queue.
  imageBarrier(cmd, image_.get(), VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, VK_ACCESS_SHADER_READ_BIT,
               VK_IMAGE_LAYOUT_GENERAL, VK_PIPELINE_STAGE_TRANSFER_BIT, VK_ACCESS_TRANSFER_WRITE_BIT,
               VK_IMAGE_LAYOUT_GENERAL);
  const std::uint32_t b = store_.layout().brickSize();
  std::vector<VkBufferImageCopy> regions;
  regions.reserve(pending.size());
  for (const PendingCopy& p : pending) {
    const glm::uvec3 t = slotTexel(p.slot);
    regions.push_back({.bufferOffset = p.staging_offset,
                       .imageSubresource = {VK_IMAGE_ASPECT_COLOR_BIT, 0, 0, 1},
                       .imageOffset = {static_cast<std::int32_t>(t.x), static_cast<std::int32_t>(t.y),
                                       static_cast<std::int32_t>(t.z)},
                       .imageExtent = {b, b, b}});
  }
  vkCmdCopyBufferToImage(cmd, staging_.get(), image_.get(), VK_IMAGE_LAYOUT_GENERAL,
                         static_cast<std::uint32_t>(regions.size()), regions.data());
  imageBarrier(cmd, image_.get(), VK_PIPELINE_STAGE_TRANSFER_BIT, VK_ACCESS_TRANSFER_WRITE_BIT,
               VK_IMAGE_LAYOUT_GENERAL, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT,
               VK_ACCESS_SHADER_READ_BIT, VK_IMAGE_LAYOUT_GENERAL);
}

}  // namespace volroam
