#include "tests/gpu_test_support.h"

#include <memory>

namespace volroam::test {

const Context* sharedVulkanContext(std::string* why) {
  static std::string reason;
  static const std::unique_ptr<Context> ctx = [] {
    auto c = Context::create({.validation = true});
    if (!c) {
      reason = c.error().message;
      return std::unique_ptr<Context>();
    }
    return std::move(c).value();
  }();
  if (why) *why = reason;
  return ctx.get();
}

void GpuTest::SetUp() {
  std::string why;
  ctx_ = sharedVulkanContext(&why);
  if (!ctx_) GTEST_SKIP() << "no Vulkan device: " << why;
  errors_before_ = ctx_->validationErrors();
}

void GpuTest::TearDown() {
  if (!ctx_) return;
  EXPECT_EQ(ctx_->validationErrors(), errors_before_) << "validation errors during the test (see stderr)";
}

}  // namespace volroam::test
