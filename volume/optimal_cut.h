// The exact optimal cut (ALGORITHMS.md section 5), the benchmark the greedy updates are
// measured against: minimum sum of E(b) over a cut with at most N bricks and at most M uploads
// (cut nodes not resident). Tree dynamic programming over tables indexed by (bricks, uploads),
// merged child by child with a (min,+) convolution and reconstructed from back-pointers.
//
// Table bounds that make it practical: a subtree's table has k <= min(N, visible leaves,
// M + resident nodes in the subtree) (every brick is resident or an upload) and
// u in [max(0, k - resident), min(M, k, non-resident)]. Below the previous cut nothing is
// resident, so those tables are one entry per k (k = u <= M). See docs/BENCHMARKS.md for times.
#pragma once

#include <cstdint>
#include <vector>

#include "volume/cut_tree.h"
#include "volume/cut_update.h"

namespace volroam {

struct OptimalCut {
  std::vector<std::uint32_t> cut;
  double error = 0.0;  // sum of E(b) over the cut / total voxels
  std::uint32_t bricks = 0, uploads = 0;
  std::uint64_t table_entries = 0;   // summed over all merge results (a cost measure)
  std::uint64_t merge_operations = 0;  // inner (min,+) steps
};

// An error when no cut fits both budgets (e.g. M below the uploads any cut needs).
// Limits: N < 2^20, M < 4096.
Expected<OptimalCut> optimalCut(const CutTree& tree, const Importance& imp, const CutBudgets& budgets);

}  // namespace volroam
