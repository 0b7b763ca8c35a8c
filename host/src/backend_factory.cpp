#include "isoneedle/host/backend_factory.hpp"

#include <chrono>
#include <mutex>
#include <span>
#include <vector>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/checked_compliance_backend.hpp"
#include "isoneedle/core/error.hpp"
#include "isoneedle/core/cpu_compliance_backend.hpp"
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

#ifdef ISONEEDLE_HAVE_GPU
/// One Vulkan context (instance, device, queue) per process, shared by every backend made here
/// while any of them lives: a scene's objects, a study's runs. Backends keep their own pipelines,
/// buffers and command buffers; submissions to the shared queue are serialized by the context.
std::shared_ptr<gpu::VulkanContext> shared_vulkan_context() {
  static std::mutex mutex;
  static std::weak_ptr<gpu::VulkanContext> shared;
  const std::lock_guard lock(mutex);
  if (auto context = shared.lock()) return context;
  auto context = std::make_shared<gpu::VulkanContext>();
  shared = context;
  return context;
}
#endif

/// `auto` on a machine with a device: each object's first steps are computed by both the CPU
/// reference and the Vulkan backend (with its fallback), timed on this machine, and the faster is
/// kept for the rest of the run (docs/gpu.md "Per-object placement"). While measuring, the CPU's
/// W and W_O are returned.
class PlacedComplianceBackend final : public ComplianceBackend {
public:
  static constexpr int k_trials = 4;  ///< timed steps with rows (after one untimed warm-up)

  PlacedComplianceBackend() : m_cpu(std::make_unique<CpuComplianceBackend>()), m_gpu(make_compliance_backend("vulkan")) {}
  std::string name() const override {
    if (!m_chosen) return "auto (measuring: " + m_cpu->name() + " vs " + m_gpu->name() + ")";
    return m_chosen->name();
  }
  void set_factor(const SparseFactor& factor) override {
    if (m_chosen) {
      m_chosen->set_factor(factor);
      return;
    }
    m_cpu_ms += timed([&] { m_cpu->set_factor(factor); });
    m_gpu_ms += timed([&] { m_gpu->set_factor(factor); });
  }
  void compute(const SparseMatrix& H, const SparseMatrix& H_O, MatrixX& W, MatrixX& W_O) override {
    if (m_chosen) {
      m_chosen->compute(H, H_O, W, W_O);
      return;
    }
    m_gpu_ms += timed([&] { m_gpu->compute(H, H_O, m_W, m_W_O); });
    m_cpu_ms += timed([&] { m_cpu->compute(H, H_O, W, W_O); });
    if (m_calls++ == 0) m_cpu_ms = m_gpu_ms = 0;  // the first call warms the GPU up (pipelines, buffers)
    if (m_calls <= k_trials) return;
    if (m_gpu_ms < m_cpu_ms) {
      m_chosen = std::move(m_gpu);
      m_cpu.reset();
    } else {
      m_chosen = std::move(m_cpu);
      m_gpu.reset();  // releases the device memory
    }
  }
  bool begin_correction(const VectorX& lambda) override { return m_chosen && m_chosen->begin_correction(lambda); }
  bool finish_correction(VectorX& dx) override { return m_chosen && m_chosen->finish_correction(dx); }
  /// The chosen backends' corrections of a batch in one begin_corrections() call (none while measuring).
  void begin_correction_all(std::span<CorrectionJob> jobs) override {
    m_inner_corrections.clear();
    for (CorrectionJob& job : jobs) {
      auto& placed = static_cast<PlacedComplianceBackend&>(*job.backend);  // the key is this type's
      job.begun = false;
      if (placed.m_chosen) m_inner_corrections.push_back({placed.m_chosen.get(), job.lambda, job.object});
    }
    begin_corrections(m_inner_corrections);
    for (const CorrectionJob& inner : m_inner_corrections)  // in their batch's order: matched by backend
      for (CorrectionJob& job : jobs)
        if (static_cast<PlacedComplianceBackend&>(*job.backend).m_chosen.get() == inner.backend) job.begun = inner.begun;
  }
  /// The placed backends of a batch: those still measuring compute alone (each is timed); the
  /// chosen ones' jobs go to their backends in one compute_compliance() call.
  const void* batch_key() const override { return &k_batch; }
  void compute_all(std::span<ComplianceJob> jobs) override {
    m_inner.clear();
    for (const ComplianceJob& job : jobs) {
      auto& placed = static_cast<PlacedComplianceBackend&>(*job.backend);  // the key is this type's
      if (placed.m_chosen)
        m_inner.push_back({placed.m_chosen.get(), job.H, job.H_O, job.W, job.W_O});
      else
        placed.compute(*job.H, *job.H_O, *job.W, *job.W_O);
    }
    compute_compliance(m_inner);
  }
  /// The backend kept, null while measuring; the measured totals (ms over the timed steps).
  const ComplianceBackend* chosen() const { return m_chosen.get(); }
  double cpu_ms() const { return m_cpu_ms; }
  double gpu_ms() const { return m_gpu_ms; }

private:
  template <class F>
  static double timed(F&& f) {
    const auto t0 = std::chrono::steady_clock::now();
    f();
    return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  }
  static constexpr char k_batch = 0;
  std::unique_ptr<ComplianceBackend> m_cpu, m_gpu, m_chosen;
  MatrixX m_W, m_W_O;  // the GPU's results while measuring
  std::vector<ComplianceJob> m_inner;  // compute_all()'s jobs for the chosen backends
  std::vector<CorrectionJob> m_inner_corrections;
  int m_calls = 0;
  double m_cpu_ms = 0, m_gpu_ms = 0;
};

}  // namespace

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
  auto vulkan = std::make_unique<gpu::VulkanComplianceBackend>(shared_vulkan_context());
  if (kind == "checked")
    return std::make_unique<CheckedComplianceBackend>(std::move(vulkan), std::make_unique<CpuComplianceBackend>());
  return std::make_unique<FallbackComplianceBackend>(std::move(vulkan), std::make_unique<CpuComplianceBackend>());
#else
  return nullptr;  // unreachable: vulkan_available() is false without the GPU build
#endif
}

// The probe backend is kept: it checks the kind now and keeps the process's shared Vulkan context
// alive for the backends the factory will make.
BackendSet::BackendSet(std::string kind) : m_kind(std::move(kind)), m_probe(make_compliance_backend(m_kind)) {}
BackendSet::~BackendSet() = default;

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
