#include "app/inspection.h"

#include <string>
#include <vector>

namespace volroam::app {

void printInspection(std::FILE* out, const BrickStore& store, const TransferFunction* tf,
                     const std::string& tf_name) {
  const VolumeInfo& info = store.info();
  const OctreeLayout& layout = store.layout();
  const StoreNodeRanges& root = store.record(0);
  const std::string unit = info.mapping.unit.empty() ? "" : " " + info.mapping.unit;
  std::fprintf(out, "store       %s (%.1f MB)\n", store.path().c_str(), double(store.fileBytes()) / 1e6);
  std::fprintf(out, "source      %s\n", info.description.c_str());
  std::fprintf(out, "dims        %u x %u x %u voxels, spacing %g x %g x %g\n", info.dims.x, info.dims.y,
               info.dims.z, info.spacing.x, info.spacing.y, info.spacing.z);
  std::fprintf(out, "values      %g .. %g%s (internal %u .. %u; data = %g + %g * internal)\n",
               info.mapping.toData(root.subtree_min), info.mapping.toData(root.subtree_max), unit.c_str(),
               root.subtree_min, root.subtree_max, info.mapping.offset, info.mapping.scale);
  std::fprintf(out, "bricks      %u^3 samples (%u^3 interior + 1-sample apron), %zu KB each\n",
               layout.brickSize(), layout.interior(), store.brickBytes() / 1024);
  std::fprintf(out, "histograms  %u x %u bins over internal %u .. %u\n", store.binning().bins,
               store.binning().bins, store.binning().lo, store.binning().hi);
  std::vector<std::uint8_t> transparent;
  if (tf) transparent = store.transparency(*tf);
  std::fprintf(out, "levels      %d (0 = root, %d = original voxels)\n", layout.levelCount(), layout.finest());
  std::fprintf(out, "  level  voxel/sample  bricks grid      nodes%s\n",
               tf ? ("   transparent (" + tf_name + ")").c_str() : "");
  std::size_t total_transparent = 0;
  for (int l = 0; l < layout.levelCount(); ++l) {
    const glm::u32vec3 nb = layout.levelBricks(l);
    const std::uint32_t begin = layout.levelBegin(l), end = layout.levelBegin(l + 1);
    std::fprintf(out, "  %5d  %12u  %4u x %4u x %4u %8u", l, layout.scale(l), nb.x, nb.y, nb.z, end - begin);
    if (tf) {
      std::size_t t = 0;
      for (std::uint32_t id = begin; id < end; ++id) t += transparent[id];
      total_transparent += t;
      std::fprintf(out, "   %8zu (%5.1f%%)", t, 100.0 * double(t) / double(end - begin));
    }
    std::fprintf(out, "\n");
  }
  std::fprintf(out, "  total nodes %zu", layout.nodeCount());
  if (tf)
    std::fprintf(out, ", transparent %zu (%.1f%%)", total_transparent,
                 100.0 * double(total_transparent) / double(layout.nodeCount()));
  std::fprintf(out, "\n");
}

}  // namespace volroam::app
