// The upload governor: learns the frame's base cost and per-upload cost from GPU timestamps and
// allows what fits in the budget, within [1, M]; fixed mode is constant.
#include <gtest/gtest.h>

#include "renderer/governor.h"

namespace volroam {
namespace {

TEST(UploadGovernor, AllowsMUntilItHasMeasuredAnUpload) {
  UploadGovernor g({.budget_ms = 10.0, .max_uploads = 32});
  EXPECT_EQ(g.allowance(), 32u);
  g.observe(5.0, 0.0, 0);
  EXPECT_EQ(g.allowance(), 32u);
}

TEST(UploadGovernor, HoldsATightBudget) {
  // A simulated GPU: 6 ms of ray casting plus 0.5 ms per upload; budget 10 ms, M = 64.
  UploadGovernor g({.budget_ms = 10.0, .max_uploads = 64, .min_uploads = 1});
  double worst_late = 0.0;
  for (int frame = 0; frame < 60; ++frame) {
    const std::uint32_t uploads = g.allowance();
    const double upload_ms = 0.5 * uploads, frame_ms = 6.0 + upload_ms;
    if (frame > 5) worst_late = std::max(worst_late, frame_ms - 10.0);
    g.observe(frame_ms, upload_ms, uploads);
  }
  EXPECT_LE(worst_late, 0.0) << "frames over budget after the governor settled";
  EXPECT_EQ(g.allowance(), 6u);  // floor((0.9 * 10 - 6) / 0.5)
  EXPECT_NEAR(g.perUploadMs(), 0.5, 1e-9);
}

TEST(UploadGovernor, NeverBelowOneSiblingGroupNorAboveM) {
  UploadGovernor slow({.budget_ms = 10.0, .max_uploads = 16});
  for (int i = 0; i < 10; ++i) slow.observe(40.0, 4.0, 4);  // ray casting alone is over budget
  EXPECT_EQ(slow.allowance(), 8u);  // one split's children still fit
  UploadGovernor small({.budget_ms = 10.0, .max_uploads = 4});
  for (int i = 0; i < 10; ++i) small.observe(40.0, 4.0, 4);
  EXPECT_EQ(small.allowance(), 4u);
  UploadGovernor fast({.budget_ms = 100.0, .max_uploads = 16});
  for (int i = 0; i < 10; ++i) fast.observe(2.0, 0.1, 10);
  EXPECT_EQ(fast.allowance(), 16u);
}

TEST(UploadGovernor, FixedAllowanceIgnoresMeasurements) {
  UploadGovernor g({.budget_ms = 10.0, .max_uploads = 16, .fixed = 5u});
  g.observe(100.0, 90.0, 5);
  EXPECT_EQ(g.allowance(), 5u);
}

}  // namespace
}  // namespace volroam
