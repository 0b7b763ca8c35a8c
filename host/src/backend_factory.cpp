#include "isoneedle/host/backend_factory.hpp"

#include "isoneedle/core/checked_compliance_backend.hpp"
#include "isoneedle/core/error.hpp"
#include "isoneedle/host/cpu_compliance_backend.hpp"
#ifdef ISONEEDLE_HAVE_GPU
#include "isoneedle/gpu/vulkan_compliance_backend.hpp"
#include "isoneedle/gpu/vulkan_context.hpp"
#endif

namespace isoneedle::host {

std::vector<std::string> compliance_backend_kinds() { return {"cpu", "vulkan", "auto", "checked"}; }

bool vulkan_available(std::string* reason) {
#ifdef ISONEEDLE_HAVE_GPU
  try {
    for (const auto& d : gpu::list_devices())
      if (d.usable) return true;
    if (reason) *reason = "no usable Vulkan device (fp64 + buffer device address) was found";
  } catch (const Error& e) {
    if (reason) *reason = e.what();
  }
  return false;
#else
  if (reason) *reason = "this build has no Vulkan backend (ISONEEDLE_BUILD_GPU=OFF)";
  return false;
#endif
}

std::unique_ptr<ComplianceBackend> make_compliance_backend(const std::string& kind) {
  if (kind == "cpu") return std::make_unique<CpuComplianceBackend>();
  std::string reason;
  const bool gpu = (kind == "vulkan" || kind == "auto" || kind == "checked") && vulkan_available(&reason);
  if (kind == "auto" && !gpu) return std::make_unique<CpuComplianceBackend>();
  if (kind != "vulkan" && kind != "auto" && kind != "checked")
    throw InputError("--backend", "unknown backend '" + kind + "'; expected one of cpu, vulkan, auto, checked");
  if (!gpu) throw InputError("--backend", kind + " needs a Vulkan device: " + reason);
#ifdef ISONEEDLE_HAVE_GPU
  auto vulkan = std::make_unique<gpu::VulkanComplianceBackend>();
  if (kind == "checked")
    return std::make_unique<CheckedComplianceBackend>(std::move(vulkan), std::make_unique<CpuComplianceBackend>());
  return std::make_unique<FallbackComplianceBackend>(std::move(vulkan), std::make_unique<CpuComplianceBackend>());
#else
  return nullptr;  // unreachable: vulkan_available() is false without the GPU build
#endif
}

BackendSet::BackendSet(std::string kind) : m_kind(std::move(kind)) { make_compliance_backend(m_kind); }

std::function<std::unique_ptr<ComplianceBackend>(const std::string&)> BackendSet::factory() {
  return [this](const std::string& object) {
    auto backend = make_compliance_backend(m_kind);
    m_made.emplace_back(object, backend.get());
    return backend;
  };
}

std::vector<BackendSet::Report> BackendSet::reports() const {
  std::vector<Report> out;
  for (const auto& [object, backend] : m_made) {
    Report r{object, backend->name(), {}, {}, {}};
    if (const auto* checked = dynamic_cast<const CheckedComplianceBackend*>(backend)) {
      r.W = checked->worst_W();
      r.W_O = checked->worst_W_O();
    } else if (const auto* fallback = dynamic_cast<const FallbackComplianceBackend*>(backend)) {
      r.fallback = fallback->failure();
    }
    out.push_back(std::move(r));
  }
  return out;
}

}  // namespace isoneedle::host
