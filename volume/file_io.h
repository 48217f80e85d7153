// Positioned whole reads and writes on a file descriptor (pread/pwrite may transfer less than
// asked, and EINTR retries), shared by the raw reader, the brick builder and the brick store.
#pragma once

#include <cstddef>
#include <cstdint>

#include "volume/expected.h"

namespace volroam {

// Errors say what failed ("read failed: <errno text>", "file ended at byte N"), without a
// path: callers prefix the file's name.
Status readExactly(int fd, void* out, std::size_t bytes, std::uint64_t offset);
Status writeExactly(int fd, const void* data, std::size_t bytes, std::uint64_t offset);

}  // namespace volroam
