// The one checking macro for Vulkan calls: a failure names the call, the file and line and the
// result, and travels as a VulkanError (caught where a command prints its one line). Results a
// call is expected to return besides VK_SUCCESS are handled at that call, not by VK_CHECK.
#pragma once

#include <stdexcept>
#include <string>

#include <vulkan/vulkan.h>

namespace volroam {

class VulkanError : public std::runtime_error {
 public:
  VulkanError(const std::string& message, VkResult result)
      : std::runtime_error(message), result_(result) {}
  VkResult result() const { return result_; }

 private:
  VkResult result_;
};

const char* vkResultName(VkResult result);
[[noreturn]] void throwVulkanError(const char* call, const char* file, int line, VkResult result);

}  // namespace volroam

#define VK_CHECK(call)                                                                  \
  do {                                                                                  \
    const VkResult vk_check_result_ = (call);                                           \
    if (vk_check_result_ != VK_SUCCESS)                                                 \
      ::volroam::throwVulkanError(#call, __FILE__, __LINE__, vk_check_result_);         \
  } while (0)
