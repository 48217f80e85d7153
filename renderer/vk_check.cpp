#include "renderer/vk_check.h"

#include <cstring>

namespace volroam {

const char* vkResultName(VkResult result) {
  switch (result) {
#define VR_RESULT(name) \
  case name:            \
    return #name;
    VR_RESULT(VK_SUCCESS)
    VR_RESULT(VK_NOT_READY)
    VR_RESULT(VK_TIMEOUT)
    VR_RESULT(VK_EVENT_SET)
    VR_RESULT(VK_EVENT_RESET)
    VR_RESULT(VK_INCOMPLETE)
    VR_RESULT(VK_ERROR_OUT_OF_HOST_MEMORY)
    VR_RESULT(VK_ERROR_OUT_OF_DEVICE_MEMORY)
    VR_RESULT(VK_ERROR_INITIALIZATION_FAILED)
    VR_RESULT(VK_ERROR_DEVICE_LOST)
    VR_RESULT(VK_ERROR_MEMORY_MAP_FAILED)
    VR_RESULT(VK_ERROR_LAYER_NOT_PRESENT)
    VR_RESULT(VK_ERROR_EXTENSION_NOT_PRESENT)
    VR_RESULT(VK_ERROR_FEATURE_NOT_PRESENT)
    VR_RESULT(VK_ERROR_INCOMPATIBLE_DRIVER)
    VR_RESULT(VK_ERROR_TOO_MANY_OBJECTS)
    VR_RESULT(VK_ERROR_FORMAT_NOT_SUPPORTED)
    VR_RESULT(VK_ERROR_FRAGMENTED_POOL)
    VR_RESULT(VK_ERROR_UNKNOWN)
    VR_RESULT(VK_ERROR_OUT_OF_POOL_MEMORY)
    VR_RESULT(VK_ERROR_INVALID_EXTERNAL_HANDLE)
    VR_RESULT(VK_ERROR_FRAGMENTATION)
    VR_RESULT(VK_ERROR_INVALID_OPAQUE_CAPTURE_ADDRESS)
#undef VR_RESULT
    default:
      return "VK_RESULT_UNKNOWN";
  }
}

void throwVulkanError(const char* call, const char* file, int line, VkResult result) {
  const char* leaf = std::strrchr(file, '/');
  throw VulkanError(std::string(call).substr(0, std::string(call).find('(')) + " failed at " +
                        (leaf ? leaf + 1 : file) + ":" + std::to_string(line) + ": " +
                        vkResultName(result) + " (" + std::to_string(result) + ")",
                    result);
}

}  // namespace volroam
