// The brick atlas: a pool of brick slots in one 3D texture (R16_UNORM, B^3 texels per slot), the
// staging ring the bricks travel through, and the residency of the cut's nodes. A node that leaves
// the cut frees its slot only when the last frame that could sample it has finished: slots go to
// a per-frame-slot retire queue that empties when that frame slot's fence has signalled.
// Each staged brick can carry a summary of its samples (the renderer's occupied box), computed on
// a worker thread off the frame: until it arrives the brick is drawn with a stand-in that
// draws the same image, and a per-slot generation keeps a late result off a slot's next brick.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include <glm/vec3.hpp>

#include "renderer/context.h"
#include "renderer/gpu_resources.h"
#include "volume/paged_array.h"
#include "volume/brick_cache.h"
#include "volume/brick_store.h"

namespace volroam {

inline constexpr std::uint32_t kFramesInFlight = 2;
inline constexpr std::uint32_t kNoSlot = 0xffffffffu;

struct AtlasOptions {
  std::uint32_t max_bricks = 256;  // N: the cut's size limit
  std::uint32_t max_uploads = 32;  // M: bricks uploaded per frame
  // Where uploaded bricks come from: null reads the store; a BrickCache copies from RAM, so the
  // frame never reads the disk (streaming).
  const BrickSource* source = nullptr;
  // Where the brick summaries (setBrickSummary) are computed: on the atlas's worker thread, off
  // the thread that calls prepare (the brick holds the stand-in until a later prepare applies
  // the result), or, false, as each brick is staged, on the calling thread (every frame then has
  // every summary: deterministic sample counts; and the cost as it was, for measuring it).
  bool summary_worker = true;
};

// What happened to the brick summaries at the last prepare.
struct SummaryStats {
  std::uint32_t pending = 0;     // resident bricks that still hold the stand-in
  std::uint32_t applied = 0;     // results from the worker applied to their bricks
  std::uint32_t max_frames = 0;  // of those, the most prepares since their brick was staged,
  std::uint32_t frames_sum = 0;  // and the sum over them (the frames they were drawn without it)
  std::uint32_t computed_inline = 0;  // computed at staging, on the calling thread (no worker)
  std::uint32_t deferred = 0;         // resident bricks waiting for room in the worker's queue
};

// The worker's queue holds at most this many frames' uploads (M each): memory for one brick's
// samples per queued job. A brick staged while it is full keeps the stand-in and waits; a later
// prepare reads it again from the source when the queue has room (a copy from RAM or the page
// cache), so the thread that calls prepare never computes a summary when there is a worker.
inline constexpr std::uint32_t kSummaryQueueFrames = 4;
class SummaryWorker;

// How many brick slots of brick_size^3 R16 samples one atlas image can have on this device: the
// largest slot grid within the 3D image format's extent and resource size, and within the largest
// device-local memory heap. `limit` says which bound applies, for messages.
struct AtlasDeviceLimit {
  std::uint64_t max_slots = 0;
  std::string limit;
};
AtlasDeviceLimit atlasDeviceLimit(const Context& ctx, std::uint32_t brick_size);

class BrickAtlas {
 public:
  // N + M slots: with two frames in flight, the slots the GPU may still read while a frame
  // uploads are the previous frame's cut (<= N) and this frame's uploads (<= M).
  BrickAtlas(const Context& ctx, const BrickStore& store, const AtlasOptions& options);
  // Stops the summary worker: queued summaries are dropped, the one being computed finishes.
  ~BrickAtlas();
  BrickAtlas(const BrickAtlas&) = delete;
  BrickAtlas& operator=(const BrickAtlas&) = delete;

  // The fence of frame slot `frame_slot` has signalled: slots retired to it become free.
  void beginFrame(std::uint32_t frame_slot);
  // Makes `cut` resident for a frame in `frame_slot`: summaries the worker finished are applied to
  // their bricks (if still in the slot they were staged into), nodes that left the previous cut
  // are retired, missing ones are read from the store into this frame slot's staging range (their
  // summaries queued for the worker, the slots holding the stand-in meanwhile). An error when more
  // than M bricks are missing or the cut exceeds N (the atlas is then unchanged), or when a read
  // fails (the bricks read before it stay resident).
  Expected<std::uint32_t> prepare(std::span<const std::uint32_t> cut, std::uint32_t frame_slot);
  // Copies this frame's staged bricks into their slots (with the barriers around them).
  void recordUploads(VkCommandBuffer cmd, std::uint32_t frame_slot) const;

  std::uint32_t slotOf(std::uint32_t node) const { return slot_of_node_[node] - 1; }  // 0 - 1 = kNoSlot
  // Bytes of the per-node arrays (slot by node, the cut's marks): pages near the cut, not the tree.
  std::size_t nodeArrayBytes() const { return slot_of_node_.memoryBytes() + in_cut_.memoryBytes(); }
  std::size_t nodeArrayPages() const { return slot_of_node_.pagesHeld() + in_cut_.pagesHeld(); }
  // A summary of each brick's samples, kept with its slot (the renderer's occupied box:
  // ray_caster.cpp, occupiedBox): computed by `summary` on the worker thread (it must not touch
  // anything the caller changes; it gets a copy of the brick's samples), or at staging without
  // the worker (AtlasOptions::summary_worker). Until its summary arrives a slot holds
  // `stand_in`, which must be a valid summary of any brick. Set before the first prepare.
  // 0 without a summary.
  void setBrickSummary(std::function<std::uint64_t(const Scalar*)> summary, std::uint64_t stand_in);
  std::uint64_t summaryOfSlot(std::uint32_t slot) const { return summary_of_slot_[slot]; }
  const SummaryStats& summaryStats() const { return summary_stats_; }
  // Blocks until the worker has computed every queued summary; the next prepare applies them.
  // For tests and benchmarks (the frame never waits for the worker).
  void waitForSummaries() const;
  // First texel of a slot in the atlas.
  glm::uvec3 slotTexel(std::uint32_t slot) const;
  glm::uvec3 texels() const { return texels_; }
  VkImageView view() const { return image_.view.get(); }
  std::uint32_t capacity() const { return capacity_; }
  std::uint32_t freeSlots() const { return static_cast<std::uint32_t>(free_.size()); }
  std::uint32_t retiredSlots() const;
  const AtlasOptions& options() const { return options_; }

 private:
  struct PendingCopy {
    std::uint32_t slot;
    VkDeviceSize staging_offset;
  };
  const Context& ctx_;
  const BrickStore& store_;
  AtlasOptions options_;
  std::uint32_t capacity_ = 0;
  glm::uvec3 slot_grid_{1}, texels_{1};
  Image image_;
  Buffer staging_;
  VkDeviceSize brick_bytes_ = 0;
  std::vector<std::uint32_t> free_;
  // Per node, in pages held only near the cut (volume/paged_array.h): slot + 1, 0 when not resident.
  PagedArray<std::uint32_t, 10> slot_of_node_;
  void setSlot(std::uint32_t node, std::uint32_t slot) { slot_of_node_[node] = slot + 1; }
  std::vector<std::uint32_t> node_of_slot_;
  void applySummaries();
  void queueDeferredSummaries();
  std::uint64_t stageSummary(std::uint32_t slot, std::vector<Scalar>& samples);
  Status readBrick(std::uint32_t node, Scalar* out) const;

  std::function<std::uint64_t(const Scalar*)> summary_;
  std::uint64_t stand_in_ = 0;
  std::vector<std::uint64_t> summary_of_slot_;
  std::vector<std::uint8_t> summary_pending_;    // per slot: holds the stand-in
  std::vector<std::uint64_t> staged_at_;         // per slot: the prepare that staged its brick
  struct Deferred {
    std::uint32_t slot, generation;
  };
  std::vector<Deferred> deferred_;  // staged while the worker's queue was full, oldest first
  std::uint64_t prepares_ = 0;
  SummaryStats summary_stats_;
  std::vector<Scalar> scratch_;
  std::vector<std::uint32_t> resident_cut_;   // the cut of the last prepared frame
  PagedArray<std::uint8_t, 12> in_cut_;       // scratch, per node (all 0 between prepares)
  std::vector<std::uint32_t> retire_[kFramesInFlight];
  std::vector<PendingCopy> pending_[kFramesInFlight];
  std::unique_ptr<SummaryWorker> worker_;  // last: stopped before the rest goes
};

}  // namespace volroam
