// The cut the renderer draws, kept by the split-and-collapse updater (volume/cut_update.h) over a
// brick store under a transfer function, with the point of interest taken from the head pose.
// Each step() is one frame's update under N and M; the renderer then uploads that frame's bricks.
#pragma once

#include <algorithm>
#include <memory>
#include <vector>

#include "renderer/stereo_view.h"
#include "volume/brick_cache.h"
#include "volume/brick_store.h"
#include "volume/cut_update.h"
#include "volume/transfer_function.h"

namespace volroam {

// The renderer's cut update: the lagrangian method, the closest to the optimal reduction of the
// methods that meet the per-frame time budget (docs/BENCHMARKS.md, "Cut update: Table 3").
inline CutUpdateOptions rendererCutOptions() {
  CutUpdateOptions o;
  o.priority = CutPriority::Lagrangian;
  return o;
}

class CutSession {
 public:
  CutSession(const BrickStore& store, const TransferFunction& tf, CutBudgets budgets,
             CutUpdateOptions options = rendererCutOptions());
  // From a tree already built for `store` (its D and transparency under the session's TF), taken
  // over: a copy or a moved tree keeps sharing its topology with the other copies, e.g. the one a
  // BrickCache made from it (the frame loop's streaming session: one topology, D computed once).
  CutSession(const BrickStore& store, CutTree tree, CutBudgets budgets,
             CutUpdateOptions options = rendererCutOptions());

  // One frame of split-and-collapse with the PI in front of `head`.
  CutDelta step(const Pose& head);
  // The same, and nodes outside both eyes' frusta are not split this frame (I(b) = 0 there).
  CutDelta step(const Pose& head, const StereoView& view);
  // The same with the PI given (finest-voxel coordinates), e.g. OpaqueHitFinder's.
  CutDelta stepAt(const glm::dvec3& pi, const StereoView& view);
  // This frame's upload allowance (the governor's), at most the M given at construction.
  void setUploadAllowance(std::uint32_t uploads) { budgets_.max_uploads = std::min(uploads, max_uploads_); }
  // Streaming (volume/brick_cache.h): from now on the cut only splits into bricks the cache holds
  // in RAM, and each step hands its PI to the cache's loader. The cache must outlive the session.
  void attachCache(BrickCache* cache);
  // The cache's side of the last step (misses, render-thread stall); zeros without a cache.
  const CacheFrameStats& lastCacheStats() const { return cache_stats_; }
  const std::vector<std::uint32_t>& cut() const { return updater_->cut(); }
  const CutUpdater& updater() const { return *updater_; }
  const CutTree& tree() const { return *tree_; }
  const CutBudgets& budgets() const { return budgets_; }

 private:
  CutDelta update(const Importance& imp);

  const BrickStore& store_;
  BrickCache* cache_ = nullptr;
  CacheFrameStats cache_stats_;
  CutBudgets budgets_;
  std::uint32_t max_uploads_ = 0;
  std::unique_ptr<CutTree> tree_;  // the updater keeps a reference: stable address
  std::unique_ptr<CutUpdater> updater_;
};

// The eye's view frustum in the volume's finest-voxel coordinates (Vulkan clip space: x, y in
// [-w, w], depth in [0, w]); `view` uses the renderer's world (worldFromVoxel).
Frustum frustumInVoxels(const EyeView& eye, const VolumeInfo& info);

// Cuts built directly from the octree (tests, benchmarks): every visible node of one level
// (each finest brick whose subtree the TF leaves visible is covered by exactly one of them).
std::vector<std::uint32_t> levelCut(const OctreeLayout& layout, const CutTree& tree, int level);

}  // namespace volroam
