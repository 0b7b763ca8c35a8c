#pragma once
/// The foundation demo: a needle cantilever and a tissue block settling under gravity, each
/// compared with its static beam-theory / bar-theory reference.
#include <filesystem>

#include <nlohmann/json_fwd.hpp>

namespace isoneedle::host {

struct FoundationDemoOptions {
  double duration = 1.0;      ///< simulated time, s (50 Hz steps)
  bool write_frames = true;   ///< VTU/PVD series for ParaView
};

/// Runs both objects with backward Euler (h = 0.02 s) and writes into `out_dir`:
/// needle.csv, tissue.csv (one row per step), summary.json, and vtu/*.pvd when asked.
/// Returns the summary (also written). Throws InputError if `out_dir` cannot be written.
///
/// References (static, linear): needle clamped at its base, own weight q = ρAg:
/// δ_tip = qL⁴/8EI + qL²/2κGA (Timoshenko); block of height H fixed at its base, ν = 0, own weight:
/// top settlement ρgH²/2E (uniaxial bar).
nlohmann::json run_foundation_demo(const std::filesystem::path& out_dir, const FoundationDemoOptions& options);

}  // namespace isoneedle::host
