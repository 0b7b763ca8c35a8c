#pragma once
/// Choosing a compliance backend at run time: `cpu`, `vulkan`, `auto`, `checked`.
#include <memory>
#include <string>
#include <vector>

#include "isoneedle/core/compliance_backend.hpp"

namespace isoneedle::host {

/// `cpu`: the CPU reference (reach-pruned sparse solves on the CHOLMOD factor).
/// `vulkan`: the Vulkan backend, falling back to the CPU (with a message) if it fails mid-run.
/// `auto`: Vulkan when a usable device exists, else the CPU; `checked`: both, recording the
/// precision of Vulkan against the CPU (CheckedComplianceBackend).
/// Throws InputError for an unknown name or for `vulkan`/`checked` without a usable device
/// (or in a build without Vulkan), naming the reason.
std::unique_ptr<ComplianceBackend> make_compliance_backend(const std::string& kind);

/// The accepted names, for help texts.
std::vector<std::string> compliance_backend_kinds();

/// True if the library was built with the Vulkan backend and a usable device is present.
bool vulkan_available(std::string* reason = nullptr);

}  // namespace isoneedle::host
