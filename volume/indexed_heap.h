// A binary heap of handles (node ids, or dense slots such as cut positions) whose positions are
// indexed by handle (an array that grows to the largest handle pushed), so contains/remove/update
// are O(1)/O(log n). With dense slots as handles that array is as long as the slots, not the tree
// (docs/BENCHMARKS.md, Streaming, memory), and a frame only touches its first |heap| entries.
#pragma once

#include <algorithm>
#include <cstdint>
#include <utility>
#include <vector>

#include "volume/check.h"
#include "volume/octree.h"

namespace volroam {

// kMax: the largest key on top (the cut S); otherwise the smallest (the collapsible set C).
template <bool kMax>
class IndexedHeap {
 public:
  struct Entry {
    double key;
    std::uint32_t id;
  };

  // Empties the heap; `handles`: room for handles below it (more grow on push).
  void reset(std::uint32_t handles) {
    pos_.assign(handles, kNoNode);
    items_.clear();
  }
  bool contains(std::uint32_t id) const { return id < pos_.size() && pos_[id] != kNoNode; }
  std::size_t handleCapacity() const { return pos_.capacity(); }
  bool empty() const { return items_.empty(); }
  std::size_t size() const { return items_.size(); }
  std::uint32_t top() const { return items_.front().id; }
  double topKey() const { return items_.front().key; }
  double key(std::uint32_t id) const { return items_[pos_[id]].key; }
  const std::vector<Entry>& entries() const { return items_; }

  void push(std::uint32_t id, double key) {
    VR_CHECK(!contains(id), "IndexedHeap::push: id already held");
    room(id);
    items_.push_back({key, id});
    pos_[id] = static_cast<std::uint32_t>(items_.size() - 1);
    siftUp(items_.size() - 1);
  }
  void remove(std::uint32_t id) {
    const std::uint32_t i = at(id);
    VR_CHECK(i != kNoNode, "IndexedHeap::remove: id not held");
    pos_[id] = kNoNode;
    if (i + 1 == items_.size()) {
      items_.pop_back();
      return;
    }
    items_[i] = items_.back();
    items_.pop_back();
    pos_[items_[i].id] = i;
    fix(i);
  }
  void pop() { remove(top()); }
  void update(std::uint32_t id, double key) {
    const std::uint32_t i = at(id);
    VR_CHECK(i != kNoNode, "IndexedHeap::update: id not held");
    items_[i].key = key;
    fix(i);
  }
  // The entry held under `from` goes by `to` from now on (its owner moved to another dense slot).
  void rename(std::uint32_t from, std::uint32_t to) {
    const std::uint32_t i = at(from);
    room(to);
    VR_CHECK(i != kNoNode && pos_[to] == kNoNode, "IndexedHeap::rename: bad handles");
    pos_[from] = kNoNode;
    pos_[to] = i;
    items_[i].id = to;
  }
  void clear() {
    for (const Entry& e : items_) pos_[e.id] = kNoNode;
    items_.clear();
  }
  // The heap becomes exactly `entries` (ids held before are dropped), then one O(n) heapify.
  void assign(const std::vector<Entry>& entries) {
    clear();
    items_ = entries;
    for (std::size_t i = 0; i < items_.size(); ++i) {
      room(items_[i].id);
      VR_CHECK(pos_[items_[i].id] == kNoNode, "IndexedHeap::assign: id given twice");
      pos_[items_[i].id] = static_cast<std::uint32_t>(i);
    }
    heapify();
  }
  // Adds entries whose ids are not held, then one O(n) heapify.
  void pushAll(const std::vector<Entry>& entries) {
    for (const Entry& e : entries) {
      VR_CHECK(!contains(e.id), "IndexedHeap::pushAll: id already held");
      room(e.id);
      pos_[e.id] = static_cast<std::uint32_t>(items_.size());
      items_.push_back(e);
    }
    heapify();
  }
  // New keys for every held id, then one O(n) heapify.
  template <class KeyFn>
  void rekeyAll(KeyFn&& key_of) {
    for (Entry& e : items_) e.key = key_of(e.id);
    heapify();
  }

 private:
  static bool above(double a, double b) { return kMax ? a > b : a < b; }
  std::uint32_t at(std::uint32_t id) const { return id < pos_.size() ? pos_[id] : kNoNode; }
  void room(std::uint32_t id) {
    if (id >= pos_.size()) pos_.resize(std::max<std::size_t>(std::size_t(id) + 1, 2 * pos_.size()), kNoNode);
  }
  void heapify() {
    if (items_.size() < 2) return;
    for (std::size_t i = items_.size() / 2; i-- > 0;) siftDown(i);
  }
  void place(std::size_t i, const Entry& e) {
    items_[i] = e;
    pos_[e.id] = static_cast<std::uint32_t>(i);
  }
  void fix(std::size_t i) {
    if (i > 0 && above(items_[i].key, items_[(i - 1) / 2].key)) siftUp(i);
    else siftDown(i);
  }
  void siftUp(std::size_t i) {
    const Entry e = items_[i];
    while (i > 0) {
      const std::size_t parent = (i - 1) / 2;
      if (!above(e.key, items_[parent].key)) break;
      place(i, items_[parent]);
      i = parent;
    }
    place(i, e);
  }
  void siftDown(std::size_t i) {
    const Entry e = items_[i];
    const std::size_t n = items_.size();
    while (true) {
      std::size_t best = 2 * i + 1;
      if (best >= n) break;
      // The child to follow, without a branch: which one wins is the data's, so a branch here
      // mispredicts about half the time (the same comparison, the same heap).
      if (best + 1 < n) best += static_cast<std::size_t>(above(items_[best + 1].key, items_[best].key));
      if (!above(items_[best].key, e.key)) break;
      place(i, items_[best]);
      i = best;
    }
    place(i, e);
  }

  std::vector<Entry> items_;
  std::vector<std::uint32_t> pos_;
};

}  // namespace volroam
