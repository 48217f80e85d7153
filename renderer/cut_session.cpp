#include "renderer/cut_session.h"

namespace volroam {

CutSession::CutSession(const BrickStore& store, const TransferFunction& tf, CutBudgets budgets,
                       CutUpdateOptions options)
    : store_(store), budgets_(budgets), max_uploads_(budgets.max_uploads) {
  tree_ = std::make_unique<CutTree>(
      CutTree::fromLayout(store.layout(), store.distortions(tf), store.transparency(tf)));
  updater_ = std::make_unique<CutUpdater>(*tree_, options);
}

CutSession::CutSession(const BrickStore& store, CutTree tree, CutBudgets budgets, CutUpdateOptions options)
    : store_(store), budgets_(budgets), max_uploads_(budgets.max_uploads) {
  VR_CHECK(tree.size() == store.layout().nodeCount(), "CutSession: the tree is not the store's");
  tree_ = std::make_unique<CutTree>(std::move(tree));
  updater_ = std::make_unique<CutUpdater>(*tree_, options);
}

void CutSession::attachCache(BrickCache* cache) {
  cache_ = cache;
  updater_->setHooks(cache ? cache->renderHooks() : CutHooks{});
}

CutDelta CutSession::update(const Importance& imp) {
  if (!cache_) return updater_->update(imp, budgets_);
  cache_->beginFrame(imp);
  CutDelta delta = updater_->update(imp, budgets_);
  cache_stats_ = cache_->endFrame(*updater_, delta);
  return delta;
}

CutDelta CutSession::step(const Pose& head) { return update({pointOfInterest(head, store_.info()), 1.0}); }

CutDelta CutSession::step(const Pose& head, const StereoView& view) {
  return stepAt(pointOfInterest(head, store_.info()), view);
}

CutDelta CutSession::stepAt(const glm::dvec3& pi, const StereoView& view) {
  Importance imp{pi, 1.0};
  for (const EyeView& eye : view.eye) imp.frusta.push_back(frustumInVoxels(eye, store_.info()));
  return update(imp);
}

Frustum frustumInVoxels(const EyeView& eye, const VolumeInfo& info) {
  const glm::dmat4 m = eye.clip_from_eye * eye.eye_from_world * worldFromVoxel(info);
  auto row = [&](int i) { return glm::dvec4(m[0][i], m[1][i], m[2][i], m[3][i]); };
  return {row(3) + row(0), row(3) - row(0), row(3) + row(1), row(3) - row(1), row(2), row(3) - row(2)};
}

std::vector<std::uint32_t> levelCut(const OctreeLayout& layout, const CutTree& tree, int level) {
  std::vector<std::uint32_t> cut;
  for (std::uint32_t id = layout.levelBegin(level); id < layout.levelBegin(level + 1); ++id)
    if (!tree.transparent(id)) cut.push_back(id);
  return cut;
}

}  // namespace volroam
