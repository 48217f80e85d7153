// Move-only owners of Vulkan objects: one owner per object, copying deleted, destruction by the
// matching vkDestroy*/vkFree* call. Created objects are named through Context::name().
#pragma once

#include <utility>

#include <vulkan/vulkan.h>

namespace volroam {

template <typename Handle, auto Destroy>
class DeviceOwner {
 public:
  DeviceOwner() = default;
  DeviceOwner(VkDevice device, Handle handle) : device_(device), handle_(handle) {}
  ~DeviceOwner() { reset(); }
  DeviceOwner(const DeviceOwner&) = delete;
  DeviceOwner& operator=(const DeviceOwner&) = delete;
  DeviceOwner(DeviceOwner&& other) noexcept
      : device_(other.device_), handle_(std::exchange(other.handle_, VK_NULL_HANDLE)) {}
  DeviceOwner& operator=(DeviceOwner&& other) noexcept {
    if (this != &other) {
      reset();
      device_ = other.device_;
      handle_ = std::exchange(other.handle_, VK_NULL_HANDLE);
    }
    return *this;
  }
  void reset() {
    if (handle_ != VK_NULL_HANDLE) Destroy(device_, handle_, nullptr);
    handle_ = VK_NULL_HANDLE;
  }
  Handle get() const { return handle_; }
  explicit operator bool() const { return handle_ != VK_NULL_HANDLE; }

 private:
  VkDevice device_ = VK_NULL_HANDLE;
  Handle handle_ = VK_NULL_HANDLE;
};

using BufferOwner = DeviceOwner<VkBuffer, vkDestroyBuffer>;
using MemoryOwner = DeviceOwner<VkDeviceMemory, vkFreeMemory>;
using ImageOwner = DeviceOwner<VkImage, vkDestroyImage>;
using ImageViewOwner = DeviceOwner<VkImageView, vkDestroyImageView>;
using SamplerOwner = DeviceOwner<VkSampler, vkDestroySampler>;
using FenceOwner = DeviceOwner<VkFence, vkDestroyFence>;
using CommandPoolOwner = DeviceOwner<VkCommandPool, vkDestroyCommandPool>;
using QueryPoolOwner = DeviceOwner<VkQueryPool, vkDestroyQueryPool>;
using ShaderModuleOwner = DeviceOwner<VkShaderModule, vkDestroyShaderModule>;
using PipelineOwner = DeviceOwner<VkPipeline, vkDestroyPipeline>;
using PipelineLayoutOwner = DeviceOwner<VkPipelineLayout, vkDestroyPipelineLayout>;
using DescriptorSetLayoutOwner = DeviceOwner<VkDescriptorSetLayout, vkDestroyDescriptorSetLayout>;
using DescriptorPoolOwner = DeviceOwner<VkDescriptorPool, vkDestroyDescriptorPool>;

}  // namespace volroam
