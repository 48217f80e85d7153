#include "volume/optimal_cut.h"

#include <algorithm>
#include <limits>

namespace volroam {
namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr std::uint32_t kUploadBits = 12;
constexpr std::uint32_t kUploadMask = (1u << kUploadBits) - 1;

// What bounds a (partial) subtree's table: its visible leaves, resident and non-resident nodes.
struct Bounds {
  std::uint64_t leaves = 0, resident = 0, nonresident = 0;
  Bounds operator+(const Bounds& o) const {
    return {leaves + o.leaves, resident + o.resident, nonresident + o.nonresident};
  }
};

// Rows k in [kmin, kmax]; row k holds u in [ulo[k - kmin], ulo + len).
struct Layout {
  std::uint32_t kmin = 1, kmax = 0;
  std::vector<std::uint32_t> ulo, len;
  std::vector<std::uint64_t> off;
  std::uint64_t entries = 0;

  bool hasRow(std::uint32_t k) const { return k >= kmin && k <= kmax; }
  std::uint64_t index(std::uint32_t k, std::uint32_t u) const {
    return off[k - kmin] + (u - ulo[k - kmin]);
  }
};

Layout makeLayout(std::uint32_t kmin, const Bounds& b, const CutBudgets& budgets) {
  Layout l;
  l.kmin = kmin;
  const std::uint64_t kmax = std::min<std::uint64_t>(
      {budgets.max_bricks, b.leaves, std::uint64_t(budgets.max_uploads) + b.resident});
  l.kmax = static_cast<std::uint32_t>(kmax);
  for (std::uint64_t k = kmin; k <= kmax; ++k) {
    const std::uint64_t lo = k > b.resident ? k - b.resident : 0;
    const std::uint64_t hi = std::min<std::uint64_t>({budgets.max_uploads, k, b.nonresident});
    l.ulo.push_back(static_cast<std::uint32_t>(lo));
    l.len.push_back(hi >= lo ? static_cast<std::uint32_t>(hi - lo + 1) : 0);
    l.off.push_back(l.entries);
    l.entries += l.ulo.size() ? l.len.back() : 0;
  }
  return l;
}

struct Table {
  Layout layout;
  std::vector<double> val;
  Bounds bounds;
};

// One child merge at a node: the result's layout and, per entry, the child's (k, u).
struct Step {
  std::uint32_t child = kNoNode;
  Layout layout;
  std::vector<std::uint32_t> choice;
};

struct NodeRecord {
  std::vector<Step> steps;       // merges 2..m (child 1 is the starting table)
  std::uint32_t first_child = kNoNode;
  bool self_wins = false;        // entry (1, u_self) is b itself
};

class Solver {
 public:
  Solver(const CutTree& tree, const Importance& imp, const CutBudgets& budgets)
      : tree_(tree), budgets_(budgets), err_(tree.size(), 0.0), records_(tree.size()) {
    for (std::uint32_t b = 0; b < tree.size(); ++b)
      if (!tree.transparent(b)) err_[b] = tree.error(b, imp);
  }

  Expected<OptimalCut> run() {
    OptimalCut out;
    if (tree_.size() == 0 || tree_.transparent(tree_.root())) return out;
    std::vector<Table> tables(tree_.size());
    for (std::uint32_t b = tree_.size(); b-- > 0;) {
      if (tree_.transparent(b)) continue;
      tables[b] = solveNode(b, tables);
    }
    const Table& root = tables[tree_.root()];
    double best = kInf;
    std::uint32_t bk = 0, bu = 0;
    for (std::uint32_t k = root.layout.kmin; k <= root.layout.kmax; ++k) {
      const std::uint32_t r = k - root.layout.kmin;
      for (std::uint32_t i = 0; i < root.layout.len[r]; ++i) {
        const double v = root.val[root.layout.off[r] + i];
        if (v < best) best = v, bk = k, bu = root.layout.ulo[r] + i;
      }
    }
    if (!(best < kInf))
      return makeError("no cut fits " + std::to_string(budgets_.max_bricks) + " bricks and " +
                       std::to_string(budgets_.max_uploads) + " uploads");
    reconstruct(tree_.root(), bk, bu, out.cut);
    double sum = 0.0;
    for (std::uint32_t b : out.cut) sum += err_[b];
    out.error = tree_.totalVoxels() > 0 ? sum / static_cast<double>(tree_.totalVoxels()) : sum;
    out.bricks = static_cast<std::uint32_t>(out.cut.size());
    out.uploads = cutUploads(tree_, out.cut);
    out.table_entries = entries_;
    out.merge_operations = operations_;
    return out;
  }

 private:
  Table solveNode(std::uint32_t b, std::vector<Table>& tables) {
    NodeRecord& rec = records_[b];
    const Bounds self{0, tree_.resident(b) ? 1u : 0u, tree_.resident(b) ? 0u : 1u};
    const std::uint32_t u_self = tree_.resident(b) ? 0 : 1;
    Table partial;
    bool have = false;
    std::uint32_t merged = 0;
    for (std::uint32_t i = 0; i < tree_.childCount(b); ++i) {
      const std::uint32_t c = tree_.firstChild(b) + i;
      if (tree_.transparent(c)) continue;
      ++merged;
      if (!have) {
        partial = std::move(tables[c]);
        rec.first_child = c;
        have = true;
      } else {
        partial = merge(partial, tables[c], merged, c, rec);
      }
      tables[c] = Table{};
    }
    Table t;
    t.bounds = have ? partial.bounds + self : Bounds{1, self.resident, self.nonresident};
    t.layout = makeLayout(1, t.bounds, budgets_);
    t.val.assign(t.layout.entries, kInf);
    entries_ += t.layout.entries;
    if (have) {
      for (std::uint32_t k = partial.layout.kmin; k <= partial.layout.kmax; ++k) {
        if (!t.layout.hasRow(k)) break;
        const std::uint32_t r = k - partial.layout.kmin;
        for (std::uint32_t i = 0; i < partial.layout.len[r]; ++i) {
          const std::uint32_t u = partial.layout.ulo[r] + i;
          t.val[t.layout.index(k, u)] = partial.val[partial.layout.off[r] + i];
        }
      }
    }
    if (t.layout.hasRow(1) && u_self <= budgets_.max_uploads) {
      double& v = t.val[t.layout.index(1, u_self)];
      if (err_[b] <= v) {
        v = err_[b];
        rec.self_wins = true;
      }
    }
    return t;
  }

  // (min,+) convolution of the partial table A (children merged so far) with child c's table B.
  Table merge(const Table& a, const Table& bt, std::uint32_t merged, std::uint32_t c, NodeRecord& rec) {
    Table r;
    r.bounds = a.bounds + bt.bounds;
    r.layout = makeLayout(merged, r.bounds, budgets_);
    r.val.assign(r.layout.entries, kInf);
    Step step;
    step.child = c;
    step.choice.assign(r.layout.entries, 0);
    entries_ += r.layout.entries;
    const Layout& la = a.layout;
    const Layout& lb = bt.layout;
    for (std::uint32_t ka = la.kmin; ka <= la.kmax; ++ka) {
      const std::uint32_t ra = ka - la.kmin;
      for (std::uint32_t kb = lb.kmin; kb <= lb.kmax; ++kb) {
        const std::uint32_t k = ka + kb;
        if (k > r.layout.kmax) break;
        const std::uint32_t rr = k - r.layout.kmin;
        const std::uint32_t rlo = r.layout.ulo[rr], rhi = rlo + r.layout.len[rr];  // [rlo, rhi)
        const std::uint32_t rb = kb - lb.kmin;
        const double* bv = bt.val.data() + lb.off[rb];
        const std::uint32_t blo = lb.ulo[rb], bhi = blo + lb.len[rb];
        double* out = r.val.data() + r.layout.off[rr];
        std::uint32_t* choice = step.choice.data() + r.layout.off[rr];
        for (std::uint32_t ia = 0; ia < la.len[ra]; ++ia) {
          const double av = a.val[la.off[ra] + ia];
          if (!(av < kInf)) continue;
          const std::uint32_t ua = la.ulo[ra] + ia;
          const std::uint32_t lo = std::max(blo, rlo > ua ? rlo - ua : 0u);
          const std::uint32_t hi = std::min(bhi, rhi > ua ? rhi - ua : 0u);
          for (std::uint32_t ub = lo; ub < hi; ++ub) {
            const double v = av + bv[ub - blo];
            const std::uint32_t at = ua + ub - rlo;
            if (v < out[at]) {
              out[at] = v;
              choice[at] = (kb << kUploadBits) | ub;
            }
          }
          operations_ += hi > lo ? hi - lo : 0;
        }
      }
    }
    step.layout = r.layout;
    rec.steps.push_back(std::move(step));
    return r;
  }

  void reconstruct(std::uint32_t b, std::uint32_t k, std::uint32_t u, std::vector<std::uint32_t>& cut) const {
    const NodeRecord& rec = records_[b];
    if (k == 1 && u == (tree_.resident(b) ? 0u : 1u) && rec.self_wins) {
      cut.push_back(b);
      return;
    }
    VR_CHECK(rec.first_child != kNoNode, "optimal cut: back-pointer into a leaf");
    for (std::size_t s = rec.steps.size(); s-- > 0;) {
      const Step& step = rec.steps[s];
      const std::uint32_t packed = step.choice[step.layout.index(k, u)];
      const std::uint32_t kc = packed >> kUploadBits, uc = packed & kUploadMask;
      reconstruct(step.child, kc, uc, cut);
      k -= kc;
      u -= uc;
    }
    reconstruct(rec.first_child, k, u, cut);
  }

  const CutTree& tree_;
  CutBudgets budgets_;
  std::vector<double> err_;
  std::vector<NodeRecord> records_;
  std::uint64_t entries_ = 0, operations_ = 0;
};

}  // namespace

Expected<OptimalCut> optimalCut(const CutTree& tree, const Importance& imp, const CutBudgets& budgets) {
  if (budgets.max_bricks >= (1u << 20)) return makeError("optimal cut: N must be below 2^20");
  if (budgets.max_uploads > kUploadMask) return makeError("optimal cut: M must be below 4096");
  if (budgets.max_bricks == 0 && !tree.transparent(tree.root()))
    return makeError("no cut fits 0 bricks");
  Solver solver(tree, imp, budgets);
  return solver.run();
}

}  // namespace volroam
