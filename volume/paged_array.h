// An array indexed by node id whose storage is pages of 2^kPageBits entries, allocated when an
// entry is first written and freed again when a sweep finds every entry of the page back at T{}.
// For per-node state that is non-default only near a cut (CutUpdater::NodeState): its memory is
// O(pages the cut touches) instead of O(tree) (docs/BENCHMARKS.md, Streaming, memory), at one
// page-table load per access. Const access never allocates: an absent page reads as T{}.
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>
#include <vector>

namespace volroam {

template <class T, unsigned kPageBits = 8>
class PagedArray {
 public:
  static constexpr std::size_t kPageSize = std::size_t(1) << kPageBits;

  // n entries, all T{}, no page held.
  void reset(std::size_t n) {
    pages_.clear();
    pages_.resize((n + kPageSize - 1) >> kPageBits);
    live_.clear();
    sweep_ = 0;
    allocated_ = 0;
    idle_calls_ = 0;
    size_ = n;
  }
  std::size_t size() const { return size_; }

  const T& operator[](std::size_t i) const {
    const Page* p = pages_[i >> kPageBits].get();
    return __builtin_expect(p != nullptr, 1) ? p->entries[i & (kPageSize - 1)] : kDefault;
  }
  // Writable entry i: its page is allocated (all T{}) if absent (out of line: the access inlines).
  T& operator[](std::size_t i) {
    Page* p = pages_[i >> kPageBits].get();
    if (__builtin_expect(p == nullptr, 0)) p = allocate(i >> kPageBits);
    return p->entries[i & (kPageSize - 1)];
  }

  // Looks at held pages, round robin, and frees those whose entries are all T{}: twice the pages
  // allocated since the last sweep plus two, so that frees keep up with allocations (held pages stay
  // near the pages in use); when none was allocated, two pages every fourth call only. Returns how
  // many it freed. O(pages * kPageSize).
  std::size_t sweep() {
    if (allocated_ == 0 && (++idle_calls_ & 3u) != 0) return 0;
    const std::size_t pages = 2 + 2 * allocated_;
    allocated_ = 0;
    std::size_t freed = 0;
    for (std::size_t n = 0; n < pages && !live_.empty(); ++n) {
      if (sweep_ >= live_.size()) sweep_ = 0;
      const std::uint32_t page = live_[sweep_];
      bool idle = true;
      for (const T& e : pages_[page]->entries)
        if (!(e == kDefault)) {
          idle = false;
          break;
        }
      if (!idle) {
        ++sweep_;
        continue;
      }
      pages_[page].reset();
      live_[sweep_] = live_.back();
      live_.pop_back();
      ++freed;
    }
    return freed;
  }
  std::size_t pagesHeld() const { return live_.size(); }
  // Bytes held: the pages, the page table and the list of held pages (capacities).
  std::size_t memoryBytes() const {
    return live_.size() * sizeof(Page) + pages_.capacity() * sizeof(std::unique_ptr<Page>) +
           live_.capacity() * sizeof(std::uint32_t);
  }

 private:
  struct Page {
    T entries[kPageSize]{};
  };
  [[gnu::noinline]] Page* allocate(std::size_t page) {
    pages_[page] = std::make_unique<Page>();
    live_.push_back(static_cast<std::uint32_t>(page));
    ++allocated_;
    return pages_[page].get();
  }
  static inline const T kDefault{};
  std::vector<std::unique_ptr<Page>> pages_;
  std::vector<std::uint32_t> live_;  // pages held, in no particular order
  std::size_t sweep_ = 0;            // next index into live_ for sweep()
  std::size_t allocated_ = 0;        // pages allocated since the last sweep()
  std::uint32_t idle_calls_ = 0;     // sweep() calls with nothing allocated
  std::size_t size_ = 0;
};

}  // namespace volroam
