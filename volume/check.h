// Invariant checks that stay on in release builds: a broken invariant is a bug, so it stops
// with the expression, the place and the context instead of running on with corrupt state.
#pragma once

#include <cstdio>
#include <cstdlib>

namespace volroam::detail {
[[noreturn]] inline void invariantFailed(const char* expr, const char* file, int line,
                                         const char* message) {
  std::fprintf(stderr, "volroam: internal error: %s failed at %s:%d: %s\n", expr, file, line,
               message);
  std::abort();
}
}  // namespace volroam::detail

// VR_CHECK(cond, "context"): always evaluated, release builds included.
#define VR_CHECK(cond, message)                                                       \
  do {                                                                                \
    if (!(cond)) ::volroam::detail::invariantFailed(#cond, __FILE__, __LINE__, message); \
  } while (0)
