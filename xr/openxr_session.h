// OpenXR on a headset (Debian's loader 1.0.20, XR_KHR_vulkan_enable2): instance, HMD system, the
// Vulkan instance and device created through the runtime, a session on a stereo view
// configuration with one colour (and, with XR_KHR_composition_layer_depth, one depth) swapchain
// per eye, the session state machine (xr/session_state.h), views located at the predicted display
// time (xr/tracked_pose.h) and frames ended with a projection layer. Knows Vulkan handles, not the
// renderer: the caller renders or copies into the swapchain images this class hands out.
// OpenXR itself stays inside openxr_session.cpp.
#pragma once

#include <array>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <vulkan/vulkan.h>

#include "xr/pose_source.h"
#include "xr/session_state.h"
#include "xr/tracked_pose.h"

namespace volroam::xr {

struct OpenXrOptions {
  ProjectionSettings projection;  // near/far of the clip_from_eye the views get (and the depth layer)
  Pose world_from_space;          // where the LOCAL reference space sits in the scene's world
  bool depth_layer = true;        // submit depth when XR_KHR_composition_layer_depth is offered
  // Colour swapchain formats by preference, the first the runtime offers is used: 8-bit sRGB
  // first (the compositor decodes it; fewer bands in the darks than linear 8 bits), then UNORM,
  // which the compositor takes as linear.
  std::vector<VkFormat> colour_formats{VK_FORMAT_R8G8B8A8_SRGB, VK_FORMAT_B8G8R8A8_SRGB, VK_FORMAT_R8G8B8A8_UNORM,
                                       VK_FORMAT_B8G8R8A8_UNORM};
  std::function<void(const std::string&)> log;  // one line per event; default: stderr
};

// This frame's swapchain images, acquired and waited for, in COLOR_ATTACHMENT_OPTIMAL (colour) and
// DEPTH_STENCIL_ATTACHMENT_OPTIMAL (depth); the caller fills them (its commands submitted to the
// session's queue before endFrame) and leaves them in those layouts.
struct SwapchainTargets {
  std::array<VkImage, 2> colour{};
  std::array<VkImage, 2> depth{};  // VK_NULL_HANDLE without a depth layer
  VkFormat colour_format = VK_FORMAT_UNDEFINED, depth_format = VK_FORMAT_UNDEFINED;
  std::uint32_t width = 0, height = 0;
};

struct OpenXrStats {
  std::uint64_t frames_waited = 0;     // xrWaitFrame returned
  std::uint64_t frames_submitted = 0;  // xrEndFrame with the projection layer
  std::uint64_t frames_skipped = 0;    // xrEndFrame without layers (shouldRender false)
  std::uint64_t frames_dropped = 0;    // display periods missed between consecutive frames
  std::uint64_t invalid_poses = 0;     // frames that kept the last valid pose
  double display_period_ms = 0.0;      // the latest predicted display period
};

class OpenXrSession {
 public:
  // Instance, HMD system and the runtime's Vulkan requirements. The error is one line naming the
  // cause: no runtime (XR_ERROR_RUNTIME_UNAVAILABLE), no XR_KHR_vulkan_enable2, no headset
  // (XR_ERROR_FORM_FACTOR_UNAVAILABLE), ...
  static Expected<std::unique_ptr<OpenXrSession>> create(const OpenXrOptions& options);
  ~OpenXrSession();
  OpenXrSession(const OpenXrSession&) = delete;
  OpenXrSession& operator=(const OpenXrSession&) = delete;

  // "Monado 21.0.0 / Simulated HMD, 2 views, recommended 1280x1440 per eye, depth layer".
  std::string describe() const;
  std::pair<std::uint32_t, std::uint32_t> recommendedSize() const;

  // XR_KHR_vulkan_enable2: the runtime creates the instance and the device (adding what it needs)
  // and names the physical device attached to the headset. For renderer/context.h's hooks.
  Expected<VkInstance> createVulkanInstance(const VkInstanceCreateInfo& info);
  Expected<VkPhysicalDevice> vulkanPhysicalDevice(VkInstance instance);
  Expected<VkDevice> createVulkanDevice(VkPhysicalDevice physical, const VkDeviceCreateInfo& info);

  // The session on that device (queue index 0 of `queue_family`) and swapchains of
  // width x height per eye (clamped to the runtime's maximum).
  Status start(VkInstance instance, VkPhysicalDevice physical, VkDevice device, std::uint32_t queue_family,
               std::uint32_t width, std::uint32_t height);

  // Processes events, then waits for and begins the next frame and locates the views at its
  // predicted display time. Empty when the session ended (exit requested, runtime stopping,
  // session lost); each cause is logged on one line.
  Expected<std::optional<FrameViews>> beginFrame();
  // True when the runtime will show this frame (else endFrame submits no layer).
  bool shouldRender() const;
  // Acquires this frame's images (only when shouldRender()).
  Expected<SwapchainTargets> acquire();
  // Releases the images (if acquired) and ends the frame: the projection layer (with depth) when
  // the images were filled, no layers otherwise.
  Status endFrame();
  // Asks the runtime to end the session and processes events until it has (bounded wait).
  void finish();

  const OpenXrStats& stats() const { return stats_; }
  const SessionStateMachine& state() const;
  bool lost() const;

 private:
  struct Impl;
  explicit OpenXrSession(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
  OpenXrStats stats_;
};

// The PoseSource of a live headset: each next() begins an OpenXR frame; the frame sink ends it.
class XrPoseSource final : public PoseSource {
 public:
  explicit XrPoseSource(OpenXrSession& session) : session_(session) {}
  Expected<std::optional<FrameViews>> next() override { return session_.beginFrame(); }
  std::string describe() const override { return "OpenXR " + session_.describe(); }

 private:
  OpenXrSession& session_;
};

}  // namespace volroam::xr
