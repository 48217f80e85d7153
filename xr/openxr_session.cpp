#include "xr/openxr_session.h"

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <thread>
#include <vector>

#define XR_USE_GRAPHICS_API_VULKAN
#include <openxr/openxr.h>
#include <openxr/openxr_platform.h>
#include <openxr/openxr_reflection.h>

namespace volroam::xr {
namespace {

const char* xrResultName(XrResult r) {
  switch (r) {
#define VOLROAM_XR_RESULT_CASE(name, value) \
  case name: return #name;
    XR_LIST_ENUM_XrResult(VOLROAM_XR_RESULT_CASE)
#undef VOLROAM_XR_RESULT_CASE
    default: return "XR_RESULT_UNKNOWN";
  }
}

// The checking macro for OpenXR calls: a failure becomes an Error naming the call, the place and
// the result. Results a call is expected to return (session loss, no runtime) are handled at
// that call before XR_TRY sees them.
std::string xrFailure(const char* call, XrResult r, const char* file, int line) {
  return std::string("OpenXR: ") + call + " failed: " + xrResultName(r) + " (" + file + ":" + std::to_string(line) + ")";
}
#define XR_TRY(call)                                                                   \
  do {                                                                                 \
    const XrResult xr_try_result_ = (call);                                            \
    if (XR_FAILED(xr_try_result_)) return makeError(xrFailure(#call, xr_try_result_, __FILE__, __LINE__)); \
  } while (0)

template <typename Fn>
Fn instanceProc(XrInstance instance, const char* name) {
  PFN_xrVoidFunction fn = nullptr;
  if (XR_FAILED(xrGetInstanceProcAddr(instance, name, &fn))) return nullptr;
  return reinterpret_cast<Fn>(fn);
}

bool sessionGone(XrResult r) { return r == XR_ERROR_SESSION_LOST || r == XR_ERROR_INSTANCE_LOST; }

Pose toPose(const XrPosef& p) {
  return Pose{{p.position.x, p.position.y, p.position.z},
              glm::normalize(glm::dquat(p.orientation.w, p.orientation.x, p.orientation.y, p.orientation.z))};
}

XrPosef toXrPose(const Pose& p) {
  XrPosef out;
  out.orientation = {float(p.orientation.x), float(p.orientation.y), float(p.orientation.z), float(p.orientation.w)};
  out.position = {float(p.position.x), float(p.position.y), float(p.position.z)};
  return out;
}

const char* formatName(VkFormat f) {
  switch (f) {
    case VK_FORMAT_R8G8B8A8_SRGB: return "R8G8B8A8_SRGB";
    case VK_FORMAT_B8G8R8A8_SRGB: return "B8G8R8A8_SRGB";
    case VK_FORMAT_R8G8B8A8_UNORM: return "R8G8B8A8_UNORM";
    case VK_FORMAT_B8G8R8A8_UNORM: return "B8G8R8A8_UNORM";
    case VK_FORMAT_D32_SFLOAT: return "D32_SFLOAT";
    default: return "another format";
  }
}

struct Swapchain {
  XrSwapchain handle = XR_NULL_HANDLE;
  std::vector<XrSwapchainImageVulkan2KHR> images;
  std::optional<std::uint32_t> acquired;
};

}  // namespace

struct OpenXrSession::Impl {
  explicit Impl(const OpenXrOptions& o)
      : options(o), machine(o.log), tracker(o.projection, o.world_from_space, o.log) {}
  ~Impl() { destroySession(); if (instance != XR_NULL_HANDLE) xrDestroyInstance(instance); }

  void destroySession() {
    for (auto* chains : {&colour, &depth})
      for (Swapchain& s : *chains)
        if (s.handle != XR_NULL_HANDLE) {
          xrDestroySwapchain(s.handle);
          s = {};
        }
    if (space != XR_NULL_HANDLE) xrDestroySpace(space);
    space = XR_NULL_HANDLE;
    if (session != XR_NULL_HANDLE) xrDestroySession(session);
    session = XR_NULL_HANDLE;
  }

  OpenXrOptions options;
  SessionStateMachine machine;
  PoseTracker tracker;
  XrInstance instance = XR_NULL_HANDLE;
  XrSystemId system = XR_NULL_SYSTEM_ID;
  XrSession session = XR_NULL_HANDLE;
  XrSpace space = XR_NULL_HANDLE;
  bool depth_offered = false;
  std::string runtime, system_name;
  std::array<XrViewConfigurationView, 2> config_views{};
  XrGraphicsRequirementsVulkan2KHR requirements{XR_TYPE_GRAPHICS_REQUIREMENTS_VULKAN2_KHR};
  PFN_xrCreateVulkanInstanceKHR create_instance = nullptr;
  PFN_xrGetVulkanGraphicsDevice2KHR graphics_device = nullptr;
  PFN_xrCreateVulkanDeviceKHR create_device = nullptr;
  std::array<Swapchain, 2> colour, depth;
  VkFormat colour_format = VK_FORMAT_UNDEFINED, depth_format = VK_FORMAT_UNDEFINED;
  std::uint32_t width = 0, height = 0;
  // This frame.
  XrFrameState frame{XR_TYPE_FRAME_STATE};
  bool frame_begun = false, filled = false;
  std::optional<XrTime> first_time, last_time;
  std::array<XrView, 2> rendered{};  // the views the frame was rendered with (last valid), space coordinates
  bool have_rendered = false;
};

OpenXrSession::OpenXrSession(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
OpenXrSession::~OpenXrSession() = default;

const SessionStateMachine& OpenXrSession::state() const { return impl_->machine; }
bool OpenXrSession::lost() const { return impl_->machine.lost(); }

Expected<std::unique_ptr<OpenXrSession>> OpenXrSession::create(const OpenXrOptions& given) {
  OpenXrOptions options = given;
  if (!options.log) options.log = [](const std::string& line) { std::fprintf(stderr, "volroam: %s\n", line.c_str()); };
  auto impl = std::make_unique<Impl>(options);

  // Debian's loader prints several lines of its own when there is no runtime; the one line returned
  // below says it. XR_LOADER_DEBUG=error (or info) brings the loader's lines back.
  setenv("XR_LOADER_DEBUG", "none", 0);
  std::uint32_t count = 0;
  const XrResult listed = xrEnumerateInstanceExtensionProperties(nullptr, 0, &count, nullptr);
  if (listed == XR_ERROR_RUNTIME_UNAVAILABLE || listed == XR_ERROR_RUNTIME_FAILURE)
    return makeError(std::string("no OpenXR runtime (") + xrResultName(listed) +
                     "): install one, or point XR_RUNTIME_JSON at a runtime's manifest");
  XR_TRY(listed);
  std::vector<XrExtensionProperties> extensions(count, {XR_TYPE_EXTENSION_PROPERTIES});
  XR_TRY(xrEnumerateInstanceExtensionProperties(nullptr, count, &count, extensions.data()));
  bool vulkan2 = false;
  for (const auto& e : extensions) {
    vulkan2 |= std::strcmp(e.extensionName, XR_KHR_VULKAN_ENABLE2_EXTENSION_NAME) == 0;
    impl->depth_offered |= std::strcmp(e.extensionName, XR_KHR_COMPOSITION_LAYER_DEPTH_EXTENSION_NAME) == 0;
  }
  if (!vulkan2) return makeError("the OpenXR runtime does not offer XR_KHR_vulkan_enable2 (Vulkan)");
  impl->depth_offered &= options.depth_layer;
  std::vector<const char*> enabled{XR_KHR_VULKAN_ENABLE2_EXTENSION_NAME};
  if (impl->depth_offered) enabled.push_back(XR_KHR_COMPOSITION_LAYER_DEPTH_EXTENSION_NAME);

  XrInstanceCreateInfo info{XR_TYPE_INSTANCE_CREATE_INFO};
  std::strncpy(info.applicationInfo.applicationName, "volroam", XR_MAX_APPLICATION_NAME_SIZE - 1);
  std::strncpy(info.applicationInfo.engineName, "volroam", XR_MAX_ENGINE_NAME_SIZE - 1);
  info.applicationInfo.applicationVersion = 1;
  info.applicationInfo.apiVersion = XR_CURRENT_API_VERSION;
  info.enabledExtensionCount = static_cast<std::uint32_t>(enabled.size());
  info.enabledExtensionNames = enabled.data();
  const XrResult created = xrCreateInstance(&info, &impl->instance);
  if (created == XR_ERROR_RUNTIME_UNAVAILABLE || created == XR_ERROR_RUNTIME_FAILURE)
    return makeError(std::string("no OpenXR runtime (") + xrResultName(created) +
                     "): install one, or point XR_RUNTIME_JSON at a runtime's manifest");
  XR_TRY(created);
  XrInstanceProperties props{XR_TYPE_INSTANCE_PROPERTIES};
  XR_TRY(xrGetInstanceProperties(impl->instance, &props));
  impl->runtime = std::string(props.runtimeName) + " " + std::to_string(XR_VERSION_MAJOR(props.runtimeVersion)) + "." +
                  std::to_string(XR_VERSION_MINOR(props.runtimeVersion)) + "." +
                  std::to_string(XR_VERSION_PATCH(props.runtimeVersion));

  const XrSystemGetInfo system_info{XR_TYPE_SYSTEM_GET_INFO, nullptr, XR_FORM_FACTOR_HEAD_MOUNTED_DISPLAY};
  const XrResult system = xrGetSystem(impl->instance, &system_info, &impl->system);
  if (system == XR_ERROR_FORM_FACTOR_UNAVAILABLE || system == XR_ERROR_FORM_FACTOR_UNSUPPORTED)
    return makeError("OpenXR runtime " + impl->runtime + " found, but no headset (" + xrResultName(system) + ")");
  XR_TRY(system);
  XrSystemProperties system_props{XR_TYPE_SYSTEM_PROPERTIES};
  XR_TRY(xrGetSystemProperties(impl->instance, impl->system, &system_props));
  impl->system_name = system_props.systemName;

  std::uint32_t views = 0;
  XR_TRY(xrEnumerateViewConfigurationViews(impl->instance, impl->system, XR_VIEW_CONFIGURATION_TYPE_PRIMARY_STEREO, 0,
                                           &views, nullptr));
  if (views != 2) return makeError("the headset's stereo view configuration has " + std::to_string(views) + " views, not 2");
  impl->config_views.fill({XR_TYPE_VIEW_CONFIGURATION_VIEW});
  XR_TRY(xrEnumerateViewConfigurationViews(impl->instance, impl->system, XR_VIEW_CONFIGURATION_TYPE_PRIMARY_STEREO, 2,
                                           &views, impl->config_views.data()));

  auto requirements = instanceProc<PFN_xrGetVulkanGraphicsRequirements2KHR>(impl->instance, "xrGetVulkanGraphicsRequirements2KHR");
  impl->create_instance = instanceProc<PFN_xrCreateVulkanInstanceKHR>(impl->instance, "xrCreateVulkanInstanceKHR");
  impl->graphics_device = instanceProc<PFN_xrGetVulkanGraphicsDevice2KHR>(impl->instance, "xrGetVulkanGraphicsDevice2KHR");
  impl->create_device = instanceProc<PFN_xrCreateVulkanDeviceKHR>(impl->instance, "xrCreateVulkanDeviceKHR");
  if (!requirements || !impl->create_instance || !impl->graphics_device || !impl->create_device)
    return makeError("the OpenXR runtime " + impl->runtime + " lists XR_KHR_vulkan_enable2 but lacks its functions");
  XR_TRY(requirements(impl->instance, impl->system, &impl->requirements));
  const XrVersion wanted = XR_MAKE_VERSION(1, 2, 0);
  if (XR_VERSION_MAJOR(impl->requirements.minApiVersionSupported) > 1 ||
      impl->requirements.minApiVersionSupported > wanted)
    return makeError("the OpenXR runtime needs a newer Vulkan than 1.2");
  options.log("xr: runtime " + impl->runtime + ", system " + impl->system_name +
              (impl->depth_offered ? ", depth layers offered" : ", no depth layers"));
  return std::unique_ptr<OpenXrSession>(new OpenXrSession(std::move(impl)));
}

std::string OpenXrSession::describe() const {
  const auto [w, h] = recommendedSize();
  return impl_->runtime + " / " + impl_->system_name + ", recommended " + std::to_string(w) + "x" + std::to_string(h) +
         " per eye" + (impl_->depth_offered ? ", depth layer" : "");
}

std::pair<std::uint32_t, std::uint32_t> OpenXrSession::recommendedSize() const {
  return {impl_->config_views[0].recommendedImageRectWidth, impl_->config_views[0].recommendedImageRectHeight};
}

Expected<VkInstance> OpenXrSession::createVulkanInstance(const VkInstanceCreateInfo& vk_info) {
  XrVulkanInstanceCreateInfoKHR info{XR_TYPE_VULKAN_INSTANCE_CREATE_INFO_KHR};
  info.systemId = impl_->system;
  info.pfnGetInstanceProcAddr = &vkGetInstanceProcAddr;
  info.vulkanCreateInfo = &vk_info;
  VkInstance instance = VK_NULL_HANDLE;
  VkResult vk = VK_SUCCESS;
  XR_TRY(impl_->create_instance(impl_->instance, &info, &instance, &vk));
  if (vk != VK_SUCCESS)
    return makeError("OpenXR: the runtime could not create the Vulkan instance (VkResult " + std::to_string(vk) + ")");
  return instance;
}

Expected<VkPhysicalDevice> OpenXrSession::vulkanPhysicalDevice(VkInstance instance) {
  XrVulkanGraphicsDeviceGetInfoKHR info{XR_TYPE_VULKAN_GRAPHICS_DEVICE_GET_INFO_KHR};
  info.systemId = impl_->system;
  info.vulkanInstance = instance;
  VkPhysicalDevice device = VK_NULL_HANDLE;
  XR_TRY(impl_->graphics_device(impl_->instance, &info, &device));
  return device;
}

Expected<VkDevice> OpenXrSession::createVulkanDevice(VkPhysicalDevice physical, const VkDeviceCreateInfo& vk_info) {
  XrVulkanDeviceCreateInfoKHR info{XR_TYPE_VULKAN_DEVICE_CREATE_INFO_KHR};
  info.systemId = impl_->system;
  info.pfnGetInstanceProcAddr = &vkGetInstanceProcAddr;
  info.vulkanPhysicalDevice = physical;
  info.vulkanCreateInfo = &vk_info;
  VkDevice device = VK_NULL_HANDLE;
  VkResult vk = VK_SUCCESS;
  XR_TRY(impl_->create_device(impl_->instance, &info, &device, &vk));
  if (vk != VK_SUCCESS)
    return makeError("OpenXR: the runtime could not create the Vulkan device (VkResult " + std::to_string(vk) + ")");
  return device;
}

Status OpenXrSession::start(VkInstance instance, VkPhysicalDevice physical, VkDevice device, std::uint32_t queue_family,
                            std::uint32_t width, std::uint32_t height) {
  Impl& m = *impl_;
  XrGraphicsBindingVulkan2KHR binding{XR_TYPE_GRAPHICS_BINDING_VULKAN2_KHR};
  binding.instance = instance;
  binding.physicalDevice = physical;
  binding.device = device;
  binding.queueFamilyIndex = queue_family;
  binding.queueIndex = 0;
  XrSessionCreateInfo info{XR_TYPE_SESSION_CREATE_INFO, &binding};
  info.systemId = m.system;
  XR_TRY(xrCreateSession(m.instance, &info, &m.session));
  XrReferenceSpaceCreateInfo space{XR_TYPE_REFERENCE_SPACE_CREATE_INFO};
  space.referenceSpaceType = XR_REFERENCE_SPACE_TYPE_LOCAL;
  space.poseInReferenceSpace.orientation.w = 1.0f;
  XR_TRY(xrCreateReferenceSpace(m.session, &space, &m.space));

  std::uint32_t count = 0;
  XR_TRY(xrEnumerateSwapchainFormats(m.session, 0, &count, nullptr));
  std::vector<std::int64_t> formats(count);
  XR_TRY(xrEnumerateSwapchainFormats(m.session, count, &count, formats.data()));
  auto offered = [&](VkFormat f) { return std::find(formats.begin(), formats.end(), std::int64_t(f)) != formats.end(); };
  for (VkFormat f : m.options.colour_formats)
    if (m.colour_format == VK_FORMAT_UNDEFINED && offered(f)) m.colour_format = f;
  if (m.colour_format == VK_FORMAT_UNDEFINED) {
    std::string wanted;
    for (VkFormat f : m.options.colour_formats) wanted += std::string(wanted.empty() ? "" : ", ") + formatName(f);
    return makeError("the OpenXR runtime offers none of the swapchain formats " + wanted);
  }
  if (m.depth_offered) {
    for (VkFormat f : {VK_FORMAT_D32_SFLOAT})
      if (m.depth_format == VK_FORMAT_UNDEFINED && offered(f)) m.depth_format = f;
    if (m.depth_format == VK_FORMAT_UNDEFINED) {
      m.depth_offered = false;
      m.options.log("xr: no 32-bit float depth swapchain format offered: frames go without depth");
    }
  }
  m.width = std::min(width, m.config_views[0].maxImageRectWidth);
  m.height = std::min(height, m.config_views[0].maxImageRectHeight);
  auto make = [&](Swapchain& s, VkFormat format, XrSwapchainUsageFlags usage) -> Status {
    XrSwapchainCreateInfo ci{XR_TYPE_SWAPCHAIN_CREATE_INFO};
    ci.usageFlags = usage | XR_SWAPCHAIN_USAGE_TRANSFER_DST_BIT;
    ci.format = format;
    ci.sampleCount = 1;
    ci.width = m.width;
    ci.height = m.height;
    ci.faceCount = 1;
    ci.arraySize = 1;
    ci.mipCount = 1;
    XR_TRY(xrCreateSwapchain(m.session, &ci, &s.handle));
    std::uint32_t n = 0;
    XR_TRY(xrEnumerateSwapchainImages(s.handle, 0, &n, nullptr));
    s.images.assign(n, {XR_TYPE_SWAPCHAIN_IMAGE_VULKAN2_KHR});
    XR_TRY(xrEnumerateSwapchainImages(s.handle, n, &n, reinterpret_cast<XrSwapchainImageBaseHeader*>(s.images.data())));
    return Ok{};
  };
  for (int e = 0; e < 2; ++e) {
    if (auto s = make(m.colour[e], m.colour_format, XR_SWAPCHAIN_USAGE_COLOR_ATTACHMENT_BIT); !s) return s;
    if (m.depth_offered)
      if (auto s = make(m.depth[e], m.depth_format, XR_SWAPCHAIN_USAGE_DEPTH_STENCIL_ATTACHMENT_BIT); !s) return s;
  }
  m.options.log("xr: session created, swapchains " + std::to_string(m.width) + "x" + std::to_string(m.height) +
                " per eye, " + formatName(m.colour_format) +
                (m.depth_offered ? std::string(" with depth ") + formatName(m.depth_format) : std::string()));
  return Ok{};
}

namespace {

// Applies one state change; returns an error only for a failing xrBeginSession / xrEndSession.
Status applyAction(XrSession session, SessionAction action) {
  if (action == SessionAction::Begin) {
    XrSessionBeginInfo begin{XR_TYPE_SESSION_BEGIN_INFO};
    begin.primaryViewConfigurationType = XR_VIEW_CONFIGURATION_TYPE_PRIMARY_STEREO;
    XR_TRY(xrBeginSession(session, &begin));
  } else if (action == SessionAction::End) {
    XR_TRY(xrEndSession(session));
  }
  return Ok{};
}

Status pollEvents(XrInstance instance, XrSession session, SessionStateMachine& machine) {
  for (;;) {
    XrEventDataBuffer event{XR_TYPE_EVENT_DATA_BUFFER};
    const XrResult r = xrPollEvent(instance, &event);
    if (r == XR_EVENT_UNAVAILABLE) return Ok{};
    XR_TRY(r);
    if (event.type == XR_TYPE_EVENT_DATA_SESSION_STATE_CHANGED) {
      const auto& changed = reinterpret_cast<const XrEventDataSessionStateChanged&>(event);
      const SessionAction action = machine.onStateChanged(static_cast<SessionState>(changed.state));
      if (auto s = applyAction(session, action); !s) return s;
    } else if (event.type == XR_TYPE_EVENT_DATA_INSTANCE_LOSS_PENDING) {
      machine.onInstanceLossPending();
    }
  }
}

}  // namespace

Expected<std::optional<FrameViews>> OpenXrSession::beginFrame() {
  Impl& m = *impl_;
  if (m.session == XR_NULL_HANDLE) return makeError("OpenXR: beginFrame before start");
  // Wait (bounded) for the runtime to make the session READY; leave when it ends.
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(10);
  for (;;) {
    if (auto s = pollEvents(m.instance, m.session, m.machine); !s) return s.error();
    if (m.machine.done()) return std::optional<FrameViews>{};
    if (m.machine.running()) break;
    if (std::chrono::steady_clock::now() > deadline)
      return makeError(std::string("OpenXR: the session stayed ") + sessionStateName(m.machine.state()) +
                       " for 10 s without becoming READY");
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  m.frame = {XR_TYPE_FRAME_STATE};
  const XrFrameWaitInfo wait{XR_TYPE_FRAME_WAIT_INFO};
  XrResult r = xrWaitFrame(m.session, &wait, &m.frame);
  if (sessionGone(r) || r == XR_SESSION_LOSS_PENDING) {
    m.machine.onStateChanged(SessionState::LossPending);
    return std::optional<FrameViews>{};
  }
  XR_TRY(r);
  ++stats_.frames_waited;
  const double period_ms = double(m.frame.predictedDisplayPeriod) * 1e-6;
  stats_.display_period_ms = period_ms;
  if (m.last_time && m.frame.predictedDisplayPeriod > 0) {
    const double periods = double(m.frame.predictedDisplayTime - *m.last_time) / double(m.frame.predictedDisplayPeriod);
    if (periods > 1.5) stats_.frames_dropped += static_cast<std::uint64_t>(periods + 0.5) - 1;
  }
  m.last_time = m.frame.predictedDisplayTime;
  if (!m.first_time) m.first_time = m.frame.predictedDisplayTime;
  const XrFrameBeginInfo begin{XR_TYPE_FRAME_BEGIN_INFO};
  r = xrBeginFrame(m.session, &begin);
  if (sessionGone(r)) {
    m.machine.onStateChanged(SessionState::LossPending);
    return std::optional<FrameViews>{};
  }
  XR_TRY(r);
  m.frame_begun = true;
  m.filled = false;

  XrViewLocateInfo locate{XR_TYPE_VIEW_LOCATE_INFO};
  locate.viewConfigurationType = XR_VIEW_CONFIGURATION_TYPE_PRIMARY_STEREO;
  locate.displayTime = m.frame.predictedDisplayTime;
  locate.space = m.space;
  XrViewState state{XR_TYPE_VIEW_STATE};
  std::array<XrView, 2> views;
  views.fill({XR_TYPE_VIEW});
  std::uint32_t count = 0;
  XR_TRY(xrLocateViews(m.session, &locate, &state, 2, &count, views.data()));
  LocatedViews located;
  located.orientation_valid = (state.viewStateFlags & XR_VIEW_STATE_ORIENTATION_VALID_BIT) != 0;
  located.position_valid = (state.viewStateFlags & XR_VIEW_STATE_POSITION_VALID_BIT) != 0;
  for (int e = 0; e < 2; ++e) {
    located.views[e].pose = toPose(views[e].pose);
    located.views[e].fov = {views[e].fov.angleLeft, views[e].fov.angleRight, views[e].fov.angleUp, views[e].fov.angleDown};
  }
  if (located.orientation_valid && located.position_valid) {
    m.rendered = views;
    m.have_rendered = true;
  }
  const double time = double(m.frame.predictedDisplayTime - *m.first_time) * 1e-9;
  FrameViews out = m.tracker.update(time, located, period_ms > 0.0 ? std::optional<double>(period_ms) : std::nullopt);
  stats_.invalid_poses = m.tracker.invalidFrames();
  return std::optional<FrameViews>(out);
}

bool OpenXrSession::shouldRender() const { return impl_->frame_begun && impl_->frame.shouldRender == XR_TRUE; }

Expected<SwapchainTargets> OpenXrSession::acquire() {
  Impl& m = *impl_;
  SwapchainTargets t;
  t.colour_format = m.colour_format;
  t.depth_format = m.depth_offered ? m.depth_format : VK_FORMAT_UNDEFINED;
  t.width = m.width;
  t.height = m.height;
  auto take = [](Swapchain& s) -> Expected<VkImage> {
    std::uint32_t index = 0;
    const XrSwapchainImageAcquireInfo acquire_info{XR_TYPE_SWAPCHAIN_IMAGE_ACQUIRE_INFO};
    XR_TRY(xrAcquireSwapchainImage(s.handle, &acquire_info, &index));
    s.acquired = index;
    XrSwapchainImageWaitInfo wait{XR_TYPE_SWAPCHAIN_IMAGE_WAIT_INFO};
    wait.timeout = XR_INFINITE_DURATION;
    XR_TRY(xrWaitSwapchainImage(s.handle, &wait));
    return s.images[index].image;
  };
  for (int e = 0; e < 2; ++e) {
    auto c = take(m.colour[e]);
    if (!c) return c.error();
    t.colour[e] = *c;
    if (m.depth_offered) {
      auto d = take(m.depth[e]);
      if (!d) return d.error();
      t.depth[e] = *d;
    }
  }
  m.filled = true;
  return t;
}

Status OpenXrSession::endFrame() {
  Impl& m = *impl_;
  if (!m.frame_begun) return Ok{};
  m.frame_begun = false;
  for (auto* chains : {&m.colour, &m.depth})
    for (Swapchain& s : *chains)
      if (s.acquired) {
        const XrSwapchainImageReleaseInfo release{XR_TYPE_SWAPCHAIN_IMAGE_RELEASE_INFO};
        XR_TRY(xrReleaseSwapchainImage(s.handle, &release));
        s.acquired.reset();
      }
  std::array<XrCompositionLayerProjectionView, 2> views;
  std::array<XrCompositionLayerDepthInfoKHR, 2> depth;
  XrCompositionLayerProjection layer{XR_TYPE_COMPOSITION_LAYER_PROJECTION};
  const XrCompositionLayerBaseHeader* layers[] = {reinterpret_cast<const XrCompositionLayerBaseHeader*>(&layer)};
  const bool submit = m.filled && m.frame.shouldRender == XR_TRUE;
  if (submit) {
    for (int e = 0; e < 2; ++e) {
      views[e] = {XR_TYPE_COMPOSITION_LAYER_PROJECTION_VIEW};
      // The pose the frame was rendered with: the last valid one (or the eye at the origin).
      views[e].pose = m.have_rendered ? m.rendered[e].pose : toXrPose(eyePoseFromHead(Pose{}, e));
      views[e].fov = m.have_rendered ? m.rendered[e].fov
                                     : XrFovf{-0.785398f, 0.785398f, 0.785398f, -0.785398f};
      views[e].subImage.swapchain = m.colour[e].handle;
      views[e].subImage.imageRect = {{0, 0}, {std::int32_t(m.width), std::int32_t(m.height)}};
      if (m.depth_offered) {
        depth[e] = {XR_TYPE_COMPOSITION_LAYER_DEPTH_INFO_KHR};
        depth[e].subImage.swapchain = m.depth[e].handle;
        depth[e].subImage.imageRect = views[e].subImage.imageRect;
        depth[e].minDepth = 0.0f;
        depth[e].maxDepth = 1.0f;
        depth[e].nearZ = float(m.options.projection.near_metres);
        depth[e].farZ = float(m.options.projection.far_metres);
        views[e].next = &depth[e];
      }
    }
    layer.space = m.space;
    layer.viewCount = 2;
    layer.views = views.data();
  }
  XrFrameEndInfo end{XR_TYPE_FRAME_END_INFO};
  end.displayTime = m.frame.predictedDisplayTime;
  end.environmentBlendMode = XR_ENVIRONMENT_BLEND_MODE_OPAQUE;
  end.layerCount = submit ? 1 : 0;
  end.layers = submit ? layers : nullptr;
  const XrResult r = xrEndFrame(m.session, &end);
  if (sessionGone(r)) {
    m.machine.onStateChanged(SessionState::LossPending);
    return Ok{};
  }
  XR_TRY(r);
  ++(submit ? stats_.frames_submitted : stats_.frames_skipped);
  m.filled = false;
  return Ok{};
}

void OpenXrSession::finish() {
  Impl& m = *impl_;
  if (m.session == XR_NULL_HANDLE) return;
  if (m.frame_begun) (void)endFrame();
  if (!m.machine.done() && m.machine.requestExit()) {
    const XrResult r = xrRequestExitSession(m.session);
    if (XR_FAILED(r)) m.options.log(std::string("xr: xrRequestExitSession: ") + xrResultName(r));
  }
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(3);
  while (!m.machine.done() && std::chrono::steady_clock::now() < deadline) {
    if (auto s = pollEvents(m.instance, m.session, m.machine); !s) {
      m.options.log("xr: " + s.error().message);
      break;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  if (!m.machine.done()) m.options.log("xr: the runtime did not end the session within 3 s; destroying it");
  m.destroySession();
}

}  // namespace volroam::xr
