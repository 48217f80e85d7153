// The brick atlas: a pool of brick slots in one 3D texture (R16_UNORM, B^3 texels per slot), the
// staging ring the bricks travel through, and the residency of the cut's nodes. A node that leaves
// the cut frees its slot only when the last frame that could sample it has finished: slots go to
// a per-frame-slot retire queue that empties when that frame slot's fence has signalled.
#pragma once

#include <cstdint>
#include <functional>
#include <span>
#include <string>
#include <vector>

#include <glm/vec3.hpp>

#include "renderer/context.h"
#include "renderer/gpu_resources.h"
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
};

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

  // The fence of frame slot `frame_slot` has signalled: slots retired to it become free.
  void beginFrame(std::uint32_t frame_slot);
  // Makes `cut` resident for a frame in `frame_slot`: nodes that left the previous cut are retired,
  // missing ones are read from the store into this frame slot's staging range. An error when more
  // than M bricks are missing or the cut exceeds N (the atlas is then unchanged), or when a read
  // fails (the bricks read before it stay resident).
  Expected<std::uint32_t> prepare(std::span<const std::uint32_t> cut, std::uint32_t frame_slot);
  // Copies this frame's staged bricks into their slots (with the barriers around them).
  void recordUploads(VkCommandBuffer cmd, std::uint32_t frame_slot) const;

  std::uint32_t slotOf(std::uint32_t node) const { return slot_of_node_[node]; }
  // A summary of each brick's samples, computed by `summary` as the brick is staged and kept with
  // its slot (the renderer's occupied box: ray_caster.cpp, occupiedBox); 0 without a summary.
  void setBrickSummary(std::function<std::uint64_t(const Scalar*)> summary) { summary_ = std::move(summary); }
  std::uint64_t summaryOfSlot(std::uint32_t slot) const { return summary_of_slot_[slot]; }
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
  std::vector<std::uint32_t> slot_of_node_;  // kNoSlot when not resident
  std::vector<std::uint32_t> node_of_slot_;
  std::function<std::uint64_t(const Scalar*)> summary_;
  std::vector<std::uint64_t> summary_of_slot_;
  std::vector<Scalar> scratch_;
  std::vector<std::uint32_t> resident_cut_;   // the cut of the last prepared frame
  std::vector<std::uint8_t> in_cut_;          // scratch, per node
  std::vector<std::uint32_t> retire_[kFramesInFlight];
  std::vector<PendingCopy> pending_[kFramesInFlight];
};

}  // namespace volroam
