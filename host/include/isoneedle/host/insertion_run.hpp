#pragma once
/// Running a scenario to completion with outputs: per-step CSV, summary JSON, VTU/PVD frames,
/// and the exported matrices of one step.
#include <filesystem>
#include <functional>

#include <nlohmann/json_fwd.hpp>

#include "isoneedle/host/backend_factory.hpp"
#include "isoneedle/host/insertion_simulation.hpp"

namespace isoneedle::host {

struct RunOptions {
  std::filesystem::path out_dir;
  bool write_frames = false;  ///< VTU/PVD frames (also on when the scenario's output.vtu is set)
  double duration = -1;       ///< s; < 0: the scenario's duration
  /// Called after every step (e.g. a progress bar); may be empty.
  std::function<void(const StepReport&, int total_steps)> on_step;
  /// The backends the simulation was made with, reported in summary.json ("backends": per object,
  /// the worst Vulkan-vs-CPU differences of `checked`, the reason of a fallback); may be null.
  const BackendSet* backends = nullptr;
  /// If set, called instead of simulation.step() (e.g. DirectInverseSimulation::step, whose direct
  /// simulation is the `simulation` passed to run_insertion); may be empty.
  std::function<const StepReport&()> step;
};

/// Runs `simulation` for the duration and writes into `out_dir`:
/// steps.csv (time_s, tip_x_m, tip_y_m, tip_z_m, distance_mm, angle_rad, mean_von_mises_Pa,
/// constraints, solver_iterations, solver_status, contact_force_N, free_motion_ms, collision_ms, compliance_ms,
/// solve_ms, correction_ms, total_ms), summary.json, vtu/*.pvd when frames are on.
/// Returns the summary. Throws InputError if `out_dir` cannot be written.
nlohmann::json run_insertion(InsertionSimulation& simulation, const RunOptions& options);

/// Steps `simulation` to step `step` (≥ 1) and writes that step's A (per object), H (per object),
/// δ, W and λ as Matrix Market files into `out_dir`, with index.json describing them
/// (conventions: W = Σ H_n A_n⁻¹ H_nᵀ, W λ = δ, dx = dx_free + A⁻¹ Hᵀ λ).
nlohmann::json export_system(InsertionSimulation& simulation, int step, const std::filesystem::path& out_dir);

/// Writes a sparse matrix in Matrix Market coordinate format (real general, 1-based, %.17g).
void write_matrix_market(const std::filesystem::path& file, const SparseMatrix& matrix);
/// Writes a dense matrix or vector in Matrix Market array format (column-major, %.17g).
void write_matrix_market(const std::filesystem::path& file, const MatrixX& matrix);

}  // namespace isoneedle::host
