#pragma once
/// Choosing a compliance backend at run time: `cpu`, `vulkan`, `auto`, `checked`.
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "isoneedle/core/checked_compliance_backend.hpp"
#include "isoneedle/core/compliance_backend.hpp"

namespace isoneedle::host {

/// `cpu`: the CPU reference (reach-pruned sparse solves on the CHOLMOD factor).
/// `vulkan`: the Vulkan backend, falling back to the CPU (with a message) if it fails mid-run.
/// `auto`: the CPU without a usable device; with one, per object, the faster of the CPU and Vulkan
/// (with the fallback) as timed on the object's first steps (docs/gpu.md "Per-object placement");
/// `checked`: both, recording the
/// precision of Vulkan against the CPU (CheckedComplianceBackend).
/// Throws InputError for an unknown name or for `vulkan`/`checked` without a usable device
/// (or in a build without Vulkan), naming the reason.
std::unique_ptr<ComplianceBackend> make_compliance_backend(const std::string& kind);

/// The accepted names, for help texts.
std::vector<std::string> compliance_backend_kinds();

/// The backends of one simulation (one per object), made by the factory it hands out and kept
/// track of, so that a run can say afterwards what they did: for `checked` the worst difference of
/// Vulkan from the CPU reference per output (W, W_O), for `vulkan` whether and why it fell back.
class BackendSet {
public:
  /// Checks `kind` now (InputError for an unknown name or a missing device, before any mesh loads).
  explicit BackendSet(std::string kind);
  ~BackendSet();
  BackendSet(const BackendSet&) = delete;
  BackendSet& operator=(const BackendSet&) = delete;
  const std::string& kind() const { return m_kind; }

  /// A factory for InsertionSimulation (same signature as ComplianceBackendFactory). The simulation
  /// owns what it makes; reports() reads them, so call it while that simulation is alive.
  std::function<std::unique_ptr<ComplianceBackend>(const std::string& object_name)> factory();

  struct Report {
    std::string object;   ///< the simulated object the backend serves
    std::string backend;  ///< its name()
    std::optional<PrecisionReport> W, W_O;  ///< `checked` only: worst over all steps
    std::string fallback;                   ///< `vulkan`/`auto`: why it fell back to the CPU, empty if not
  };
  std::vector<Report> reports() const;

private:
  std::string m_kind;
  std::unique_ptr<ComplianceBackend> m_probe;
  std::vector<std::pair<std::string, ComplianceBackend*>> m_made;
};

/// True if the library was built with the Vulkan backend and a usable device is present.
bool vulkan_available(std::string* reason = nullptr);

}  // namespace isoneedle::host
