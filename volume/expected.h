// Expected failures (bad files, bad flags, missing devices) travel as values, not exceptions:
// Expected<T> holds either a T or an Error whose message is the one line the user sees.
#pragma once

#include <algorithm>
#include <string>
#include <utility>
#include <variant>

#include "volume/check.h"

namespace volroam {

struct Error {
  std::string message;  // "what: where: problem", one line, no trailing newline
};

template <class T>
class [[nodiscard]] Expected {
 public:
  Expected(T value) : v_(std::move(value)) {}  // NOLINT: implicit by design
  Expected(Error error) : v_(std::move(error)) {}  // NOLINT
  bool ok() const { return v_.index() == 0; }
  explicit operator bool() const { return ok(); }
  T& value() & {
    VR_CHECK(ok(), "Expected::value() on an error");
    return std::get<0>(v_);
  }
  const T& value() const& {
    VR_CHECK(ok(), "Expected::value() on an error");
    return std::get<0>(v_);
  }
  T&& value() && {
    VR_CHECK(ok(), "Expected::value() on an error");
    return std::get<0>(std::move(v_));
  }
  T* operator->() { return &value(); }
  const T* operator->() const { return &value(); }
  T& operator*() & { return value(); }
  const Error& error() const {
    VR_CHECK(!ok(), "Expected::error() on a value");
    return std::get<1>(v_);
  }

 private:
  std::variant<T, Error> v_;
};

// For operations that return nothing on success.
struct Ok {};
using Status = Expected<Ok>;

inline Error makeError(std::string message) { return Error{std::move(message)}; }

// Joins a library's multi-line message into one line ("a; b; c"): the user sees one line per
// failure (tinygltf's and OpenColorIO's messages span several).
inline std::string oneLine(const std::string& text) {
  std::string out, line;
  for (std::size_t start = 0; start <= text.size();) {
    const std::size_t end = std::min(text.find('\n', start), text.size());
    line = text.substr(start, end - start);
    while (!line.empty() && (line.back() == '\r' || line.back() == ' ')) line.pop_back();
    if (!line.empty()) out += (out.empty() ? "" : "; ") + line;
    start = end + 1;
  }
  return out;
}

}  // namespace volroam

// Propagate an error from an Expected-returning call: VR_TRY(auto x, f()); or VR_TRY_STATUS(g());
#define VR_CONCAT_INNER(a, b) a##b
#define VR_CONCAT(a, b) VR_CONCAT_INNER(a, b)
#define VR_TRY_STATUS(expr)                              \
  do {                                                   \
    auto vr_try_status_ = (expr);                        \
    if (!vr_try_status_.ok()) return vr_try_status_.error(); \
  } while (0)
#define VR_TRY_IMPL(tmp, decl, expr)            \
  auto tmp = (expr);                            \
  if (!tmp.ok()) return tmp.error();            \
  decl = std::move(tmp).value()
#define VR_TRY(decl, expr) VR_TRY_IMPL(VR_CONCAT(vr_try_, __LINE__), decl, expr)
