#include "volume/file_io.h"

#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <new>
#include <string>
#include <unistd.h>

namespace volroam {

Status readExactly(int fd, void* out, std::size_t bytes, std::uint64_t offset) {
  auto* p = static_cast<char*>(out);
  std::size_t done = 0;
  while (done < bytes) {
    const ssize_t n = ::pread(fd, p + done, bytes - done, static_cast<off_t>(offset + done));
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) return makeError(std::string("read failed: ") + std::strerror(errno));
    if (n == 0) return makeError("file ended at byte " + std::to_string(offset + done));
    done += static_cast<std::size_t>(n);
  }
  return Ok{};
}

Status readDirect(int fd, void* out, std::size_t bytes, std::size_t need, std::uint64_t offset) {
  auto* p = static_cast<char*>(out);
  std::size_t done = 0;
  while (done < need) {
    const ssize_t n = ::pread(fd, p + done, bytes - done, static_cast<off_t>(offset + done));
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) return makeError(std::string("direct read failed: ") + std::strerror(errno));
    if (n == 0) return makeError("file ended at byte " + std::to_string(offset + done));
    const bool short_read = static_cast<std::size_t>(n) < bytes - done;
    done += static_cast<std::size_t>(n);
    // A short direct read of a regular file ends at the end of the file (and the next direct read
    // would start at an unaligned offset, which O_DIRECT refuses).
    if (short_read && done < need) return makeError("file ended at byte " + std::to_string(offset + done));
  }
  return Ok{};
}

Status writeExactly(int fd, const void* data, std::size_t bytes, std::uint64_t offset) {
  const auto* p = static_cast<const char*>(data);
  std::size_t done = 0;
  while (done < bytes) {
    const ssize_t n = ::pwrite(fd, p + done, bytes - done, static_cast<off_t>(offset + done));
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) return makeError(std::string("write failed: ") + std::strerror(errno));
    done += static_cast<std::size_t>(n);
  }
  return Ok{};
}

void AlignedBuffer::Free::operator()(void* p) const { std::free(p); }

void* AlignedBuffer::reserve(std::size_t bytes) {
  if (bytes <= size_ && p_) return p_.get();
  const std::size_t rounded = (bytes + align_ - 1) / align_ * align_;
  void* p = std::aligned_alloc(align_, rounded == 0 ? align_ : rounded);
  if (!p) throw std::bad_alloc();
  p_.reset(p);
  size_ = rounded;
  return p;
}

}  // namespace volroam
