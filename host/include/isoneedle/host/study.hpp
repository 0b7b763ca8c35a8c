#pragma once
/// Simulated insertion studies: scenarios × methods × trials (trials differ by respiration phase),
/// run in parallel, aggregated per time step, plotted (the paper's experiments, §IV–V).
#include <filesystem>
#include <functional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "isoneedle/host/insertion_simulation.hpp"

namespace isoneedle::host {

struct StudyOptions {
  std::vector<std::filesystem::path> scenarios;
  std::vector<ControlMethod> methods{ControlMethod::iso, ControlMethod::virtual_rows};
  int trials = 1;              ///< per scenario and method; trial k shifts every respiration phase by 2πk/trials
  double duration = -1;        ///< s; < 0: each scenario's own
  int jobs = 0;                ///< parallel runs; 0: the number of cores
  std::string backend = "cpu"; ///< compliance backend of every run
  std::filesystem::path out_dir;
  bool plots = true;           ///< call scripts/plot_study.py (Debian python3-matplotlib)
  /// Called (from worker threads, serialized) after each finished run: done, total.
  std::function<void(int done, int total)> on_progress;
};

/// Runs the study and writes into `out_dir`:
///   runs/<scenario>/<method>/trial_<k>/{steps.csv, summary.json}   one run each
///   <scenario>_<method>.csv     mean and standard deviation over trials, per step:
///                               time_s, distance_mm (mean, std), angle_rad, mean_von_mises_Pa,
///                               and the phase times MM / Inv / FE (Algorithm 1 lines 1–4 / 6–12 / 15–17)
///   summary.json                per scenario and method: final and mean errors, stress, step times
///                               and their MM / Inv / FE split (p50 over steps and trials)
///   *.png                       distance / angle / stress vs time per method, timing split (when plots)
/// Returns the summary. Throws InputError for bad options or scenarios (before any run starts).
nlohmann::json run_study(const StudyOptions& options);

}  // namespace isoneedle::host
