#pragma once
/// Running a scenario to completion with outputs: per-step CSV, summary JSON, VTU/PVD frames,
/// and the exported matrices of one step.
#include <atomic>
#include <filesystem>
#include <functional>
#include <string>

#include "isoneedle/host/backend_factory.hpp"
#include "isoneedle/host/insertion_simulation.hpp"
#include "isoneedle/host/results.hpp"

namespace isoneedle::host {

struct RunOptions {
  std::filesystem::path out_dir;
  bool write_frames = false;  ///< VTU/PVD frames (also on when the scenario's output.vtu is set)
  /// s; < 0: the scenario's duration; else finite and > 0 (NaN, ±∞ and 0 are rejected), at least
  /// one time step and at most max_run_steps steps (run_step_count).
  double duration = -1;
  /// Called after every step (e.g. a progress bar); may be empty.
  std::function<void(const StepReport&, int total_steps)> on_step;
  /// The backends the simulation was made with, reported in summary.json (RunSummary::backends: per object,
  /// the worst Vulkan-vs-CPU differences of `checked`, the reason of a fallback); may be null.
  const BackendSet* backends = nullptr;
  /// If set, called instead of simulation.step() (e.g. DirectInverseSimulation::step, whose direct
  /// simulation is the `simulation` passed to run_insertion); may be empty.
  std::function<const StepReport&()> step;
  /// If set and true after a step (e.g. from a signal handler), the run ends there: steps.csv and
  /// summary.json hold the steps made, with "status": "interrupted" (else "complete").
  const std::atomic<bool>* stop = nullptr;
};

/// Most steps of one run (run_step_count): 10 000 000, i.e. 55 h of simulated time at 20 ms per step.
inline constexpr int max_run_steps = 10'000'000;

/// The step count of a run of `scenario`: lround(duration / time_step), the duration being
/// `duration` when it is ≥ 0 and the scenario's when it is < 0. Throws InputError, with `where` =
/// `option` (e.g. "--duration") for an explicit duration and `<scenario file>:/duration` or
/// `:/time_step` for the scenario's own, when a duration or time step is NaN or ±∞, when an explicit
/// duration is 0, when the run would make no step ("the duration X s is shorter than one time step
/// Y s") or more than max_run_steps.
int run_step_count(const Scenario& scenario, double duration = -1, const std::string& option = "duration");

/// Checks that `name` can be one component of an output path (a scenario's name in a study's
/// runs/<scenario>/…, a tissue's name in vtu/<tissue>.pvd and A_<tissue>.mtx): non-empty, at most
/// 200 bytes, not "." or "..", without '/', '\\' or control characters (bytes < 0x20 and 0x7f).
/// Throws InputError(where, …) otherwise, with the offending name shown with its control characters escaped.
void check_output_name(const std::string& name, const std::string& where);

/// `root / relative`, lexically normalized (no symbolic link is resolved); throws InputError naming
/// the path when it does not stay inside `root` (an absolute `relative`, or one whose ".." climb out).
std::filesystem::path output_path_inside(const std::filesystem::path& root, const std::filesystem::path& relative);

/// Runs `simulation` for the duration and writes into `out_dir`:
/// steps.csv (one StepRecord per step: steps_csv_header(), steps_csv_row()), summary.json (the
/// RunSummary returned, as JSON), vtu/*.pvd when frames are on.
/// The step count is checked first (run_step_count), and a summary.json left in `out_dir` by an
/// earlier run is removed. steps.csv is checked after every row and after it is closed;
/// summary.json is written last, atomically (summary.json.tmp, flushed, closed, renamed): it exists
/// only after a run whose every output was written.
/// Returns the summary. Throws InputError naming the path if `out_dir` or a file in it cannot be
/// written (disk full included), and for a bad duration or a tissue name unusable in a file name (frames on).
RunSummary run_insertion(InsertionSimulation& simulation, const RunOptions& options);

/// Steps `simulation` to step `step` (1 ≤ step ≤ run_step_count(scenario), else InputError naming
/// "--step") and writes that step's A (per object), H (per object),
/// δ, W and λ as Matrix Market files into `out_dir`, with index.json describing them
/// (conventions: W = Σ H_n A_n⁻¹ H_nᵀ, W λ = δ, dx = dx_free + A⁻¹ Hᵀ λ). index.json is written
/// last and atomically; every file is checked after it is closed (InputError naming it).
nlohmann::json export_system(InsertionSimulation& simulation, int step, const std::filesystem::path& out_dir);

/// Writes a sparse matrix in Matrix Market coordinate format (real general, 1-based, %.17g).
void write_matrix_market(const std::filesystem::path& file, const SparseMatrix& matrix);
/// Writes a dense matrix or vector in Matrix Market array format (column-major, %.17g).
void write_matrix_market(const std::filesystem::path& file, const MatrixX& matrix);

}  // namespace isoneedle::host
