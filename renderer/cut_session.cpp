#include "renderer/cut_session.h"

namespace volroam {

CutSession::CutSession(const BrickStore& store, const TransferFunction& tf, CutBudgets budgets)
    : store_(store), budgets_(budgets), max_uploads_(budgets.max_uploads) {
  tree_ = std::make_unique<CutTree>(
      CutTree::fromLayout(store.layout(), store.distortions(tf), store.transparency(tf)));
  updater_ = std::make_unique<CutUpdater>(*tree_);
}

CutDelta CutSession::step(const Pose& head) {
  return updater_->update({pointOfInterest(head, store_.info()), 1.0}, budgets_);
}

std::vector<std::uint32_t> levelCut(const OctreeLayout& layout, const CutTree& tree, int level) {
  std::vector<std::uint32_t> cut;
  for (std::uint32_t id = layout.levelBegin(level); id < layout.levelBegin(level + 1); ++id)
    if (!tree.transparent(id)) cut.push_back(id);
  return cut;
}

}  // namespace volroam
