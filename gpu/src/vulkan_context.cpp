#include "isoneedle/gpu/vulkan_context.hpp"

#include <algorithm>
#include <atomic>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>

#include "isoneedle/core/error.hpp"
#include "vulkan_context_impl.hpp"

namespace isoneedle::gpu {
namespace {

constexpr const char* k_validation_layer = "VK_LAYER_KHRONOS_validation";

std::string lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return s;
}

bool env_flag(const char* name) {
  const char* v = std::getenv(name);
  return v != nullptr && std::strcmp(v, "") != 0 && std::strcmp(v, "0") != 0;
}

std::string version_string(std::uint32_t v) {
  return std::to_string(VK_API_VERSION_MAJOR(v)) + "." + std::to_string(VK_API_VERSION_MINOR(v)) + "." +
         std::to_string(VK_API_VERSION_PATCH(v));
}

const char* type_name(VkPhysicalDeviceType t) {
  switch (t) {
    case VK_PHYSICAL_DEVICE_TYPE_DISCRETE_GPU: return "discrete";
    case VK_PHYSICAL_DEVICE_TYPE_INTEGRATED_GPU: return "integrated";
    case VK_PHYSICAL_DEVICE_TYPE_VIRTUAL_GPU: return "virtual";
    case VK_PHYSICAL_DEVICE_TYPE_CPU: return "cpu";
    default: return "other";
  }
}

int type_rank(const std::string& type) {
  static const char* order[] = {"discrete", "integrated", "virtual", "cpu", "other"};
  for (int i = 0; i < 5; ++i)
    if (type == order[i]) return i;
  return 5;
}

/// Index of a queue family with compute, preferring one without graphics (async compute).
int compute_queue_family(VkPhysicalDevice physical, std::uint32_t* timestamp_bits) {
  std::uint32_t count = 0;
  vkGetPhysicalDeviceQueueFamilyProperties(physical, &count, nullptr);
  std::vector<VkQueueFamilyProperties> families(count);
  vkGetPhysicalDeviceQueueFamilyProperties(physical, &count, families.data());
  int best = -1;
  for (std::uint32_t i = 0; i < count; ++i) {
    if ((families[i].queueFlags & VK_QUEUE_COMPUTE_BIT) == 0) continue;
    const bool dedicated = (families[i].queueFlags & VK_QUEUE_GRAPHICS_BIT) == 0;
    if (best < 0 || (dedicated && (families[best].queueFlags & VK_QUEUE_GRAPHICS_BIT) != 0)) best = static_cast<int>(i);
  }
  if (best >= 0 && timestamp_bits != nullptr) *timestamp_bits = families[best].timestampValidBits;
  return best;
}

DeviceInfo describe(VkPhysicalDevice physical, int index) {
  DeviceInfo info;
  info.index = index;
  VkPhysicalDeviceSubgroupProperties subgroup{VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_SUBGROUP_PROPERTIES};
  VkPhysicalDeviceProperties2 props{VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_PROPERTIES_2};
  props.pNext = &subgroup;
  vkGetPhysicalDeviceProperties2(physical, &props);
  const auto& p = props.properties;
  info.name = p.deviceName;
  info.type = type_name(p.deviceType);
  info.vendor_id = p.vendorID;
  info.device_id = p.deviceID;
  info.api_version = version_string(p.apiVersion);
  info.max_storage_buffer_range = p.limits.maxStorageBufferRange;
  info.timestamp_period_ns = p.limits.timestampPeriod;
  info.subgroup_size = subgroup.subgroupSize;

  VkPhysicalDeviceMemoryProperties mem{};
  vkGetPhysicalDeviceMemoryProperties(physical, &mem);
  for (std::uint32_t h = 0; h < mem.memoryHeapCount; ++h)
    if (mem.memoryHeaps[h].flags & VK_MEMORY_HEAP_DEVICE_LOCAL_BIT) info.device_local_bytes += mem.memoryHeaps[h].size;

  const bool v12 = p.apiVersion >= VK_API_VERSION_1_2;
  VkPhysicalDeviceVulkan12Features f12{VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_VULKAN_1_2_FEATURES};
  VkPhysicalDeviceFeatures2 features{VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_FEATURES_2};
  if (v12) features.pNext = &f12;
  vkGetPhysicalDeviceFeatures2(physical, &features);
  info.shader_float64 = features.features.shaderFloat64 == VK_TRUE;
  info.buffer_device_address = v12 && f12.bufferDeviceAddress == VK_TRUE;

  if (!v12)
    info.unusable_reason = "device " + info.name + " supports Vulkan " + info.api_version + " < 1.2";
  else if (!info.shader_float64)
    info.unusable_reason = "device " + info.name + " has no shaderFloat64";
  else if (!info.buffer_device_address)
    info.unusable_reason = "device " + info.name + " has no bufferDeviceAddress";
  else if (compute_queue_family(physical, nullptr) < 0)
    info.unusable_reason = "device " + info.name + " has no compute queue";
  info.usable = info.unusable_reason.empty();
  return info;
}

std::atomic<std::size_t> g_process_validation_errors{0};  // all contexts of the process

VKAPI_ATTR VkBool32 VKAPI_CALL on_validation_message(VkDebugUtilsMessageSeverityFlagBitsEXT severity,
                                                     VkDebugUtilsMessageTypeFlagsEXT /*types*/,
                                                     const VkDebugUtilsMessengerCallbackDataEXT* data,
                                                     void* user) {
  auto* counter = static_cast<ValidationCounter*>(user);
  const char* message = (data != nullptr && data->pMessage != nullptr) ? data->pMessage : "(no message)";
  if (severity & VK_DEBUG_UTILS_MESSAGE_SEVERITY_ERROR_BIT_EXT) {
    counter->errors.fetch_add(1);
    g_process_validation_errors.fetch_add(1);
    std::lock_guard lock(counter->mutex);
    if (counter->messages.size() < 64) counter->messages.emplace_back(message);
  } else if (severity & VK_DEBUG_UTILS_MESSAGE_SEVERITY_WARNING_BIT_EXT) {
    counter->warnings.fetch_add(1);
  }
  if (counter->print && (severity & (VK_DEBUG_UTILS_MESSAGE_SEVERITY_ERROR_BIT_EXT |
                                     VK_DEBUG_UTILS_MESSAGE_SEVERITY_WARNING_BIT_EXT)))
    std::fprintf(stderr, "[vulkan validation %s] %s\n",
                 (severity & VK_DEBUG_UTILS_MESSAGE_SEVERITY_ERROR_BIT_EXT) ? "error" : "warning", message);
  return VK_FALSE;  // never abort the call: the counter is the verdict
}

VkDebugUtilsMessengerCreateInfoEXT messenger_info(ValidationCounter* counter) {
  VkDebugUtilsMessengerCreateInfoEXT info{VK_STRUCTURE_TYPE_DEBUG_UTILS_MESSENGER_CREATE_INFO_EXT};
  info.messageSeverity = VK_DEBUG_UTILS_MESSAGE_SEVERITY_WARNING_BIT_EXT | VK_DEBUG_UTILS_MESSAGE_SEVERITY_ERROR_BIT_EXT;
  info.messageType = VK_DEBUG_UTILS_MESSAGE_TYPE_GENERAL_BIT_EXT | VK_DEBUG_UTILS_MESSAGE_TYPE_VALIDATION_BIT_EXT |
                     VK_DEBUG_UTILS_MESSAGE_TYPE_PERFORMANCE_BIT_EXT;
  info.pfnUserCallback = on_validation_message;
  info.pUserData = counter;
  return info;
}

bool layer_available(const char* name) {
  std::uint32_t count = 0;
  detail::check(vkEnumerateInstanceLayerProperties(&count, nullptr), "vkEnumerateInstanceLayerProperties");
  std::vector<VkLayerProperties> layers(count);
  VkResult r = vkEnumerateInstanceLayerProperties(&count, layers.data());
  if (r != VK_SUCCESS && r != VK_INCOMPLETE) detail::check(r, "vkEnumerateInstanceLayerProperties");
  for (std::uint32_t i = 0; i < count; ++i)
    if (std::strcmp(layers[i].layerName, name) == 0) return true;
  return false;
}

/// Creates an instance (Vulkan 1.2), optionally with validation and a messenger in pNext.
detail::UniqueInstance create_instance(bool validation, ValidationCounter* counter) {
  VkApplicationInfo app{VK_STRUCTURE_TYPE_APPLICATION_INFO};
  app.pApplicationName = "isoneedle";
  app.pEngineName = "isoneedle";
  app.apiVersion = VK_API_VERSION_1_2;
  VkInstanceCreateInfo info{VK_STRUCTURE_TYPE_INSTANCE_CREATE_INFO};
  info.pApplicationInfo = &app;
  std::vector<const char*> layers;
  std::vector<const char*> extensions;
  VkDebugUtilsMessengerCreateInfoEXT debug_info{};
  if (validation) {
    if (!layer_available(k_validation_layer))
      throw VulkanError("vkCreateInstance", VK_ERROR_LAYER_NOT_PRESENT,
                        std::string(k_validation_layer) + " requested (ISONEEDLE_VK_VALIDATION or option) but not installed "
                        "(Debian: vulkan-validationlayers)");
    layers.push_back(k_validation_layer);
    extensions.push_back(VK_EXT_DEBUG_UTILS_EXTENSION_NAME);
    debug_info = messenger_info(counter);
    info.pNext = &debug_info;  // also catches errors inside vkCreateInstance/vkDestroyInstance
  }
  info.enabledLayerCount = static_cast<std::uint32_t>(layers.size());
  info.ppEnabledLayerNames = layers.data();
  info.enabledExtensionCount = static_cast<std::uint32_t>(extensions.size());
  info.ppEnabledExtensionNames = extensions.data();
  VkInstance instance = VK_NULL_HANDLE;
  detail::check(vkCreateInstance(&info, nullptr, &instance), "vkCreateInstance");
  return detail::UniqueInstance(instance);
}

std::vector<VkPhysicalDevice> physical_devices(VkInstance instance) {
  std::vector<VkPhysicalDevice> devices;
  for (;;) {
    std::uint32_t count = 0;
    detail::check(vkEnumeratePhysicalDevices(instance, &count, nullptr), "vkEnumeratePhysicalDevices");
    devices.resize(count);
    const VkResult r = vkEnumeratePhysicalDevices(instance, &count, devices.data());
    if (r == VK_INCOMPLETE) continue;  // a device appeared between the calls: ask again
    detail::check(r, "vkEnumeratePhysicalDevices");
    devices.resize(count);
    return devices;
  }
}

}  // namespace

std::vector<DeviceInfo> list_devices() {
  detail::UniqueInstance instance;
  try {
    instance = create_instance(false, nullptr);
  } catch (const VulkanError& e) {
    if (e.code() == VK_ERROR_INCOMPATIBLE_DRIVER || e.code() == VK_ERROR_INITIALIZATION_FAILED) return {};
    throw;
  }
  std::vector<DeviceInfo> out;
  const auto devices = physical_devices(instance.get());
  for (std::size_t i = 0; i < devices.size(); ++i) out.push_back(describe(devices[i], static_cast<int>(i)));
  return out;
}

VulkanContext::VulkanContext(const ContextOptions& options) : m_impl(std::make_unique<Impl>()) {
  Impl& s = *m_impl;
  s.options = options;
  s.fence_timeout = options.fence_timeout;
  if (const char* v = std::getenv("ISONEEDLE_VK_FENCE_TIMEOUT_MS")) {
    // A deadline for a machine whose speed the caller cannot know (the test suite on a loaded
    // machine's software driver sets a generous one).
    char* end = nullptr;
    const double ms = std::strtod(v, &end);
    if (end == v || *end != '\0' || !(ms >= 0) || !std::isfinite(ms))
      throw InputError("ISONEEDLE_VK_FENCE_TIMEOUT_MS", std::string("expected a finite number of milliseconds >= 0, got '") + v + "'");
    s.fence_timeout = std::chrono::nanoseconds(static_cast<std::int64_t>(ms * 1e6));
  }
  s.validation = options.validation || env_flag("ISONEEDLE_VK_VALIDATION");
  s.counter->print = options.print_validation_messages;

  s.instance = create_instance(s.validation, s.counter.get());
  if (s.validation) {
    auto create = reinterpret_cast<PFN_vkCreateDebugUtilsMessengerEXT>(
        vkGetInstanceProcAddr(s.instance.get(), "vkCreateDebugUtilsMessengerEXT"));
    auto destroy = reinterpret_cast<PFN_vkDestroyDebugUtilsMessengerEXT>(
        vkGetInstanceProcAddr(s.instance.get(), "vkDestroyDebugUtilsMessengerEXT"));
    if (create == nullptr || destroy == nullptr)
      throw VulkanError("vkGetInstanceProcAddr", VK_ERROR_EXTENSION_NOT_PRESENT, "vkCreateDebugUtilsMessengerEXT");
    const auto info = messenger_info(s.counter.get());
    VkDebugUtilsMessengerEXT messenger = VK_NULL_HANDLE;
    detail::check(create(s.instance.get(), &info, nullptr, &messenger), "vkCreateDebugUtilsMessengerEXT");
    s.messenger = detail::UniqueDebugMessenger(messenger, {s.instance.get(), destroy});
  }

  const auto devices = physical_devices(s.instance.get());
  if (devices.empty())
    throw VulkanError("vkEnumeratePhysicalDevices", VK_ERROR_INITIALIZATION_FAILED, "no Vulkan device found");
  std::vector<DeviceInfo> infos;
  for (std::size_t i = 0; i < devices.size(); ++i) infos.push_back(describe(devices[i], static_cast<int>(i)));

  std::string selector = options.device;
  if (selector.empty())
    if (const char* env = std::getenv("ISONEEDLE_VK_DEVICE")) selector = env;
  int chosen = -1;
  if (!selector.empty()) {
    const bool numeric = std::all_of(selector.begin(), selector.end(), [](unsigned char c) { return std::isdigit(c); });
    if (numeric) {
      const long idx = std::strtol(selector.c_str(), nullptr, 10);
      if (idx < 0 || idx >= static_cast<long>(infos.size()))
        throw VulkanError("vkEnumeratePhysicalDevices", VK_ERROR_INITIALIZATION_FAILED,
                          "device index " + selector + " out of range (" + std::to_string(infos.size()) + " devices)");
      chosen = static_cast<int>(idx);
    } else {
      for (const auto& d : infos)
        if (lower(d.name).find(lower(selector)) != std::string::npos) {
          chosen = d.index;
          break;
        }
      if (chosen < 0)
        throw VulkanError("vkEnumeratePhysicalDevices", VK_ERROR_INITIALIZATION_FAILED,
                          "no device name contains '" + selector + "'");
    }
    if (!infos[chosen].usable) {
      const VkResult code = infos[chosen].shader_float64 ? VK_ERROR_INCOMPATIBLE_DRIVER : VK_ERROR_FEATURE_NOT_PRESENT;
      throw VulkanError("vkGetPhysicalDeviceFeatures2", code, infos[chosen].unusable_reason);
    }
  } else {
    for (const auto& d : infos)
      if (d.usable && (chosen < 0 || type_rank(d.type) < type_rank(infos[chosen].type))) chosen = d.index;
    if (chosen < 0) {
      const VkResult code = infos[0].shader_float64 ? VK_ERROR_INCOMPATIBLE_DRIVER : VK_ERROR_FEATURE_NOT_PRESENT;
      throw VulkanError("vkGetPhysicalDeviceFeatures2", code, "no usable device: " + infos[0].unusable_reason);
    }
  }
  s.info = infos[chosen];
  s.physical = devices[chosen];
  VkPhysicalDeviceProperties props{};
  vkGetPhysicalDeviceProperties(s.physical, &props);
  s.limits = props.limits;
  s.queue_family = static_cast<std::uint32_t>(compute_queue_family(s.physical, &s.timestamp_valid_bits));

  const float priority = 1.0f;
  VkDeviceQueueCreateInfo queue_info{VK_STRUCTURE_TYPE_DEVICE_QUEUE_CREATE_INFO};
  queue_info.queueFamilyIndex = s.queue_family;
  queue_info.queueCount = 1;
  queue_info.pQueuePriorities = &priority;
  VkPhysicalDeviceVulkan12Features f12{VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_VULKAN_1_2_FEATURES};
  f12.bufferDeviceAddress = VK_TRUE;
  VkPhysicalDeviceFeatures2 features{VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_FEATURES_2};
  features.pNext = &f12;
  features.features.shaderFloat64 = VK_TRUE;
  VkDeviceCreateInfo device_info{VK_STRUCTURE_TYPE_DEVICE_CREATE_INFO};
  device_info.pNext = &features;
  device_info.queueCreateInfoCount = 1;
  device_info.pQueueCreateInfos = &queue_info;
  VkDevice device = VK_NULL_HANDLE;
  detail::check(vkCreateDevice(s.physical, &device_info, nullptr, &device), "vkCreateDevice", s.info.name);
  s.device = detail::UniqueDevice(device);
  vkGetDeviceQueue(device, s.queue_family, 0, &s.queue);
}

VulkanContext::~VulkanContext() {
  if (m_impl && m_impl->device) vkDeviceWaitIdle(m_impl->device.get());  // result irrelevant: tearing down
}

const DeviceInfo& VulkanContext::device_info() const { return m_impl->info; }
bool VulkanContext::validation_enabled() const { return m_impl->validation; }
std::size_t process_validation_error_count() { return g_process_validation_errors.load(); }

std::size_t VulkanContext::validation_error_count() const { return m_impl->counter->errors.load(); }
std::vector<std::string> VulkanContext::validation_error_messages() const {
  std::lock_guard lock(m_impl->counter->mutex);
  return m_impl->counter->messages;
}
std::chrono::nanoseconds VulkanContext::fence_timeout() const { return m_impl->fence_timeout; }
std::uint64_t VulkanContext::submission_count() const { return m_impl->submissions.load(); }
std::size_t VulkanContext::compliance_pipeline_sets() const {
  const std::lock_guard lock(m_impl->pipelines_mutex);
  return m_impl->pipelines.size();
}

std::uint64_t VulkanContext::Impl::timeout_ns() const {
  const auto t = fence_timeout.count();
  return t <= 0 ? 0u : static_cast<std::uint64_t>(t);
}

void VulkanContext::Impl::submit_and_wait(VkCommandBuffer c, VkFence fence, const char* what) {
  submit(c, fence);
  wait(fence, what);
}

void VulkanContext::Impl::submit(VkCommandBuffer c, VkFence fence) {
  detail::check(vkEndCommandBuffer(c), "vkEndCommandBuffer");
  detail::check(vkResetFences(device.get(), 1, &fence), "vkResetFences");
  VkSubmitInfo submit{VK_STRUCTURE_TYPE_SUBMIT_INFO};
  submit.commandBufferCount = 1;
  submit.pCommandBuffers = &c;
  // Host writes to the mapped (coherent) inputs are made visible by the submission itself.
  VkResult sr = VK_SUCCESS;
  {
    const std::lock_guard queue_lock(queue_mutex);
    sr = vkQueueSubmit(queue, 1, &submit, fence);
  }
  detail::check(sr, "vkQueueSubmit");
  submissions.fetch_add(1);
}

void VulkanContext::Impl::wait(VkFence fence, const char* what) {
  const VkResult wr = vkWaitForFences(device.get(), 1, &fence, VK_TRUE, timeout_ns());
  if (wr == VK_SUCCESS) return;
  const double ms = static_cast<double>(fence_timeout.count()) * 1e-6;
  throw VulkanError("vkWaitForFences", wr,
                    wr == VK_TIMEOUT ? std::string(what) + ": fence deadline of " + std::to_string(ms) + " ms passed"
                                     : std::string(what));
}
void VulkanContext::set_fence_timeout(std::chrono::nanoseconds timeout) { m_impl->fence_timeout = timeout; }

void VulkanContext::make_invalid_call_for_test() {
  VkBufferCreateInfo info{VK_STRUCTURE_TYPE_BUFFER_CREATE_INFO};
  info.size = 16;
  info.usage = 0;  // invalid: VUID-VkBufferCreateInfo-usage-requiredbitmask
  info.sharingMode = VK_SHARING_MODE_EXCLUSIVE;
  VkBuffer buffer = VK_NULL_HANDLE;
  const VkResult r = vkCreateBuffer(m_impl->device.get(), &info, nullptr, &buffer);
  if (r == VK_SUCCESS && buffer != VK_NULL_HANDLE) vkDestroyBuffer(m_impl->device.get(), buffer, nullptr);
}

}  // namespace isoneedle::gpu
