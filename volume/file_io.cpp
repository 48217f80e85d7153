#include "volume/file_io.h"

#include <cerrno>
#include <cstring>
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

}  // namespace volroam
