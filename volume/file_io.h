// Positioned whole reads and writes on a file descriptor (pread/pwrite may transfer less than
// asked, and EINTR retries), shared by the raw reader, the brick builder and the brick store;
// and the aligned buffers that O_DIRECT reads need.
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>

#include "volume/expected.h"

namespace volroam {

// Errors say what failed ("read failed: <errno text>", "file ended at byte N"), without a
// path: callers prefix the file's name.
Status readExactly(int fd, void* out, std::size_t bytes, std::uint64_t offset);
Status writeExactly(int fd, const void* data, std::size_t bytes, std::uint64_t offset);

// An O_DIRECT read of [offset, offset + bytes) into `out` (offset, bytes and out aligned as the
// file's direct I/O wants): succeeds once at least `need` bytes arrived, so the aligned span may
// run past the end of the file (a direct read is short there). Errors as readExactly's.
Status readDirect(int fd, void* out, std::size_t bytes, std::size_t need, std::uint64_t offset);

// Heap memory aligned to `align` (a power of two), uninitialised; grows, never shrinks.
class AlignedBuffer {
 public:
  explicit AlignedBuffer(std::size_t align = 4096) : align_(align) {}
  // At least `bytes` bytes (the old contents are not kept when it grows).
  void* reserve(std::size_t bytes);
  void* data() const { return p_.get(); }
  std::size_t size() const { return size_; }
  std::size_t alignment() const { return align_; }

 private:
  struct Free {
    void operator()(void* p) const;
  };
  std::size_t align_;
  std::size_t size_ = 0;
  std::unique_ptr<void, Free> p_;
};

}  // namespace volroam
