#include "isoneedle/host/backend_factory.hpp"

#include <cstdlib>

#include "isoneedle/core/assert.hpp"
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

namespace {

/// `auto` on a machine with a device: the object's first factor decides where its compliance is
/// computed — on the GPU (Vulkan, falling back to the CPU) from auto_gpu_min_factor_nonzeros()
/// entries of L up, else on the CPU, where a small factor's few reach-pruned solves cost less than
/// a GPU submission (docs/gpu.md "Per-object placement").
class PlacedComplianceBackend final : public ComplianceBackend {
public:
  std::string name() const override { return m_chosen ? m_chosen->name() : "auto (no factor yet)"; }
  void set_factor(const SparseFactor& factor) override {
    if (!m_chosen) {
      if (factor.nnz() >= auto_gpu_min_factor_nonzeros()) m_chosen = make_compliance_backend("vulkan");
      else m_chosen = std::make_unique<CpuComplianceBackend>();
    }
    m_chosen->set_factor(factor);
  }
  void compute(const SparseMatrix& H, const SparseMatrix& H_O, MatrixX& W, MatrixX& W_O) override {
    ISONEEDLE_ASSERT(m_chosen, "compute() before set_factor()");
    m_chosen->compute(H, H_O, W, W_O);
  }
  const ComplianceBackend* chosen() const { return m_chosen.get(); }

private:
  std::unique_ptr<ComplianceBackend> m_chosen;
};

}  // namespace

Index auto_gpu_min_factor_nonzeros() {
  if (const char* v = std::getenv("ISONEEDLE_AUTO_GPU_MIN_NNZ")) {
    char* end = nullptr;
    const long long n = std::strtoll(v, &end, 10);
    if (end == v || *end != '\0' || n < 0)
      throw InputError("ISONEEDLE_AUTO_GPU_MIN_NNZ", std::string("expected a non-negative integer, got '") + v + "'");
    return static_cast<Index>(n);
  }
  return 400000;
}

std::unique_ptr<ComplianceBackend> make_compliance_backend(const std::string& kind) {
  if (kind == "cpu") return std::make_unique<CpuComplianceBackend>();
  std::string reason;
  const bool gpu = (kind == "vulkan" || kind == "auto" || kind == "checked") && vulkan_available(&reason);
  if (kind == "auto" && !gpu) return std::make_unique<CpuComplianceBackend>();
  if (kind == "auto") return std::make_unique<PlacedComplianceBackend>();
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
    } else {
      const ComplianceBackend* b = backend;
      if (const auto* placed = dynamic_cast<const PlacedComplianceBackend*>(b)) b = placed->chosen();
      if (const auto* fallback = dynamic_cast<const FallbackComplianceBackend*>(b)) r.fallback = fallback->failure();
    }
    out.push_back(std::move(r));
  }
  return out;
}

}  // namespace isoneedle::host
