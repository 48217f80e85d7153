// Small random trees and a brute-force cut enumerator for the cut-update and optimal-cut tests.
#pragma once

#include <algorithm>
#include <cstdint>
#include <limits>
#include <random>
#include <vector>

#include "volume/cut_tree.h"

namespace volroam::test {

struct RandomTreeOptions {
  std::uint32_t max_nodes = 20;
  std::uint32_t max_children = 4;
  double resident_probability = 0.4;
  bool monotone = true;  // E(parent) >= sum E(children)
};

// Breadth-first random tree with random errors and resident flags.
inline CutTree randomTree(std::mt19937_64& rng, const RandomTreeOptions& o = {}) {
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  std::vector<std::uint32_t> parent{kNoNode};
  for (std::uint32_t h = 0; h < parent.size() && parent.size() < o.max_nodes; ++h) {
    // The root always gets children; deeper nodes sometimes stay leaves.
    const bool leaf = h > 0 && unit(rng) < 0.35;
    if (leaf) continue;
    const auto count = static_cast<std::uint32_t>(1 + unit(rng) * o.max_children);
    for (std::uint32_t c = 0; c < std::min(count, o.max_children) && parent.size() < o.max_nodes; ++c)
      parent.push_back(h);
  }
  const std::size_t k = parent.size();
  std::vector<double> err(k, 0.0);
  std::vector<std::uint64_t> voxels(k, 1);
  std::vector<std::uint8_t> resident(k, 0);
  std::vector<std::uint32_t> children(k, 0);
  for (std::size_t b = 1; b < k; ++b) ++children[parent[b]];
  for (std::size_t b = k; b-- > 0;) {
    if (children[b] == 0) {
      err[b] = unit(rng) < 0.6 ? 0.0 : unit(rng);
      voxels[b] = 1 + static_cast<std::uint64_t>(unit(rng) * 8);
    }
    resident[b] = unit(rng) < o.resident_probability ? 1 : 0;
  }
  // Internal errors: sum of children plus a random own part (or anything when not monotone).
  std::vector<double> child_sum(k, 0.0);
  for (std::size_t b = k; b-- > 0;) {
    if (children[b] > 0) err[b] = o.monotone ? child_sum[b] + 3.0 * unit(rng) : 5.0 * unit(rng);
    if (b > 0) child_sum[parent[b]] += err[b];
  }
  return CutTree::fromParents(parent, std::move(err), std::move(voxels), std::move(resident));
}

// Every cut of b's subtree (transparent nodes skipped), as node lists.
inline std::vector<std::vector<std::uint32_t>> allCuts(const CutTree& t, std::uint32_t b) {
  if (t.transparent(b)) return {{}};
  std::vector<std::vector<std::uint32_t>> out{{b}};
  if (t.visibleChildren(b) == 0) return out;
  std::vector<std::vector<std::uint32_t>> acc{{}};
  for (std::uint32_t i = 0; i < t.childCount(b); ++i) {
    const std::uint32_t c = t.firstChild(b) + i;
    if (t.transparent(c)) continue;
    const auto sub = allCuts(t, c);
    std::vector<std::vector<std::uint32_t>> next;
    for (const auto& a : acc)
      for (const auto& s : sub) {
        auto v = a;
        v.insert(v.end(), s.begin(), s.end());
        next.push_back(std::move(v));
      }
    acc = std::move(next);
  }
  out.insert(out.end(), acc.begin(), acc.end());
  return out;
}

struct BruteForce {
  bool feasible = false;
  double error = std::numeric_limits<double>::infinity();  // sum E / total voxels
};

inline BruteForce bruteForceOptimal(const CutTree& t, const Importance& imp, std::uint32_t n,
                                    std::uint32_t m) {
  BruteForce best;
  if (t.transparent(t.root())) return {true, 0.0};
  for (const auto& cut : allCuts(t, t.root())) {
    if (cut.size() > n || cutUploads(t, cut) > m) continue;
    const double e = cutError(t, cut, imp);
    if (e < best.error) best = {true, e};
  }
  return best;
}

// A random valid cut: descend from the root, splitting with probability p.
inline std::vector<std::uint32_t> randomCut(const CutTree& t, std::mt19937_64& rng, double p) {
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  std::vector<std::uint32_t> cut, stack;
  if (!t.transparent(t.root())) stack.push_back(t.root());
  while (!stack.empty()) {
    const std::uint32_t b = stack.back();
    stack.pop_back();
    if (t.visibleChildren(b) > 0 && unit(rng) < p) {
      for (std::uint32_t i = 0; i < t.childCount(b); ++i)
        if (!t.transparent(t.firstChild(b) + i)) stack.push_back(t.firstChild(b) + i);
    } else {
      cut.push_back(b);
    }
  }
  return cut;
}

}  // namespace volroam::test
