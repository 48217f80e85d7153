// What the GPU test suites share: one validated Vulkan context per test process and a base
// fixture that skips without a Vulkan device and fails any test during which the validation
// layers reported an error.
#pragma once

#include <gtest/gtest.h>

#include <cstdint>
#include <string>

#include "renderer/context.h"

namespace volroam::test {

// The process's Vulkan context with validation on, made on first use; nullptr when no Vulkan
// device exists, with the reason in *why.
const Context* sharedVulkanContext(std::string* why = nullptr);

// Base fixture of the GPU suites. A derived SetUp calls GpuTest::SetUp() first and returns when
// IsSkipped(); a derived TearDown releases its GPU objects and then calls GpuTest::TearDown().
class GpuTest : public ::testing::Test {
 protected:
  void SetUp() override;
  void TearDown() override;

  const Context* ctx_ = nullptr;
  std::uint32_t errors_before_ = 0;
};

}  // namespace volroam::test
