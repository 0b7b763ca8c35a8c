#pragma once
/// Typed results: a step's row of steps.csv (StepRecord), a run's summary.json (RunSummary,
/// run_insertion) and a study's (StudySummary, run_study / aggregate_study). Plain structs whose
/// one field list each (result_fields.hpp) gives the JSON keys, the CSV columns and the Python
/// attributes; `nlohmann::json j = summary;` is the file's content. Keys and units: docs/outputs.md.
#include <array>
#include <optional>
#include <string>
#include <tuple>
#include <vector>

#include <nlohmann/json.hpp>

#include "isoneedle/core/coupled_step.hpp"
#include "isoneedle/host/result_fields.hpp"

namespace isoneedle::host {

/// One row of steps.csv: a StepReport in the file's units (mm, ms), columns in this order.
struct StepRecord {
  double time_s = 0;
  double tip_x_m = 0, tip_y_m = 0, tip_z_m = 0;
  double distance_mm = 0;  ///< 10³ · tip_target_distance
  double angle_rad = 0;
  double mean_von_mises_Pa = 0;
  Index constraints = 0;
  int solver_iterations = 0;
  std::string solver_status;
  double contact_force_N = 0;
  double free_motion_ms = 0, collision_ms = 0, compliance_ms = 0, solve_ms = 0, correction_ms = 0;
  double total_ms = 0;  ///< PhaseTimes::total(), inverse_ms included
  double inverse_ms = 0;
  double command_dx_m = 0, command_dy_m = 0, command_dz_m = 0;
  double command_rx_rad = 0, command_ry_rad = 0, command_rz_rad = 0;
  bool command_saturated = false;  ///< 0 / 1 in the CSV
  int factor_age = 0;
  int cg_iterations = 0;
  double rcm_mm = 0;  ///< 10³ · rcm_distance

  static StepRecord from(const StepReport& report);

  static constexpr auto fields() {
    using R = StepRecord;
    return std::tuple{
        field("time_s", "s", &R::time_s, "{:.4f}"),
        field("tip_x_m", "m", &R::tip_x_m, "{:.9e}"),
        field("tip_y_m", "m", &R::tip_y_m, "{:.9e}"),
        field("tip_z_m", "m", &R::tip_z_m, "{:.9e}"),
        field("distance_mm", "mm", &R::distance_mm, "{:.6f}"),
        field("angle_rad", "rad", &R::angle_rad, "{:.6f}"),
        field("mean_von_mises_Pa", "Pa", &R::mean_von_mises_Pa, "{:.6e}"),
        field("constraints", "", &R::constraints),
        field("solver_iterations", "", &R::solver_iterations),
        field("solver_status", "", &R::solver_status),
        field("contact_force_N", "N", &R::contact_force_N, "{:.6f}"),
        field("free_motion_ms", "ms", &R::free_motion_ms, "{:.3f}"),
        field("collision_ms", "ms", &R::collision_ms, "{:.3f}"),
        field("compliance_ms", "ms", &R::compliance_ms, "{:.3f}"),
        field("solve_ms", "ms", &R::solve_ms, "{:.3f}"),
        field("correction_ms", "ms", &R::correction_ms, "{:.3f}"),
        field("total_ms", "ms", &R::total_ms, "{:.3f}"),
        field("inverse_ms", "ms", &R::inverse_ms, "{:.3f}"),
        field("command_dx_m", "m", &R::command_dx_m, "{:.6e}"),
        field("command_dy_m", "m", &R::command_dy_m, "{:.6e}"),
        field("command_dz_m", "m", &R::command_dz_m, "{:.6e}"),
        field("command_rx_rad", "rad", &R::command_rx_rad, "{:.6e}"),
        field("command_ry_rad", "rad", &R::command_ry_rad, "{:.6e}"),
        field("command_rz_rad", "rad", &R::command_rz_rad, "{:.6e}"),
        field("command_saturated", "", &R::command_saturated, "{:d}"),
        field("factor_age", "steps", &R::factor_age),
        field("cg_iterations", "", &R::cg_iterations),
        field("rcm_mm", "mm", &R::rcm_mm, "{:.6f}"),
    };
  }
};

/// The header line of steps.csv (the names of StepRecord's fields, comma-separated, with '\n').
std::string steps_csv_header();
/// One row of steps.csv (each field in its format), with '\n'.
std::string steps_csv_row(const StepRecord& record);

// ---- a run's summary.json ----------------------------------------------------------------------

/// The state after the last step made.
struct FinalState {
  std::array<double, 3> tip_m{};
  double distance_mm = 0, angle_rad = 0, rcm_mm = 0, mean_von_mises_Pa = 0;
  std::optional<double> mean_von_mises_net_Pa, mean_von_mises_reference_Pa;  ///< null without output.net_stress
  Index constraints = 0;
  double insertion_depth_mm = 0;

  static constexpr auto fields() {
    using R = FinalState;
    return std::tuple{field("tip_m", "m", &R::tip_m),
                      field("distance_mm", "mm", &R::distance_mm),
                      field("angle_rad", "rad", &R::angle_rad),
                      field("rcm_mm", "mm", &R::rcm_mm),
                      field("mean_von_mises_Pa", "Pa", &R::mean_von_mises_Pa),
                      field("mean_von_mises_net_Pa", "Pa", &R::mean_von_mises_net_Pa),
                      field("mean_von_mises_reference_Pa", "Pa", &R::mean_von_mises_reference_Pa),
                      field("constraints", "", &R::constraints),
                      field("insertion_depth_mm", "mm", &R::insertion_depth_mm)};
  }
};

/// Percentiles of total_ms over the steps made (the sorted value at index ⌊p·(n−1)⌋).
struct StepTimePercentiles {
  double p50 = 0, p99 = 0, max = 0;

  static constexpr auto fields() {
    using R = StepTimePercentiles;
    return std::tuple{field("p50", "ms", &R::p50), field("p99", "ms", &R::p99), field("max", "ms", &R::max)};
  }
};

struct FactorUpdateSummary {
  std::string mode;  ///< "sync" / "async"
  int lag = -1;
  int max_factor_age = 0;
  long cg_iterations = 0;  ///< summed over the steps
  int degraded_steps = 0;

  static constexpr auto fields() {
    using R = FactorUpdateSummary;
    return std::tuple{field("mode", "", &R::mode), field("lag", "steps", &R::lag),
                      field("max_factor_age", "steps", &R::max_factor_age), field("cg_iterations", "", &R::cg_iterations),
                      field("degraded_steps", "steps", &R::degraded_steps)};
  }
};

struct RunEvent {
  double time_s = 0;
  int step = 0;
  std::string event;  ///< e.g. "puncture skin", "coupling point 3 in liver"

  static constexpr auto fields() {
    using R = RunEvent;
    return std::tuple{field("time_s", "s", &R::time_s), field("step", "", &R::step), field("event", "", &R::event)};
  }
};

/// The worst Vulkan-vs-CPU differences of a `checked` backend.
struct BackendPrecision {
  double max_absolute = 0, max_relative = 0;

  static constexpr auto fields() {
    using R = BackendPrecision;
    return std::tuple{field("max_absolute", "m/N", &R::max_absolute), field("max_relative", "", &R::max_relative)};
  }
};

/// One object's compliance backend (BackendSet::Report).
struct BackendSummary {
  std::string object, backend;
  std::optional<BackendPrecision> W, W_O;  ///< `checked` only
  std::string fallback;                    ///< why it fell back to the CPU; left out when empty

  static constexpr auto fields() {
    using R = BackendSummary;
    return std::tuple{field("object", "", &R::object), field("backend", "", &R::backend), field_when_set("W", "", &R::W),
                      field_when_set("W_O", "", &R::W_O), field_when_set("fallback", "", &R::fallback)};
  }
};

/// A run's summary.json (run_insertion).
struct RunSummary {
  std::string scenario;
  std::string status;  ///< "complete" / "interrupted"
  int steps = 0;       ///< made
  int planned_steps = 0;
  double time_step_s = 0;
  std::string backend;  ///< the needle's backend, by its name()
  FinalState final;
  double mean_distance_mm = 0;
  int max_constraints = 0;
  int degraded_solves = 0;
  StepTimePercentiles step_ms;
  FactorUpdateSummary factor_update;
  bool skin_punctured = false;
  std::vector<RunEvent> events;
  std::optional<std::vector<BackendSummary>> backends;  ///< with RunOptions::backends only

  bool interrupted() const { return status == "interrupted"; }

  static constexpr auto fields() {
    using R = RunSummary;
    return std::tuple{field("scenario", "", &R::scenario),
                      field("status", "", &R::status),
                      field("steps", "", &R::steps),
                      field("planned_steps", "", &R::planned_steps),
                      field("time_step_s", "s", &R::time_step_s),
                      field("backend", "", &R::backend),
                      field("final", "", &R::final),
                      field("mean_distance_mm", "mm", &R::mean_distance_mm),
                      field("max_constraints", "", &R::max_constraints),
                      field("degraded_solves", "steps", &R::degraded_solves),
                      field("step_ms", "ms", &R::step_ms),
                      field("factor_update", "", &R::factor_update),
                      field("skin_punctured", "", &R::skin_punctured),
                      field("events", "", &R::events),
                      field_when_set("backends", "", &R::backends)};
  }
};

// ---- a study's summary.json --------------------------------------------------------------------

/// Mean and sample standard deviation over trials (0 for one trial).
struct MeanStd {
  double mean = 0, std = 0;

  static constexpr auto fields() {
    using R = MeanStd;
    return std::tuple{field("mean", "", &R::mean), field("std", "", &R::std)};
  }
};

/// Algorithm 1's split of the step (paper Table I), p50, ms.
struct PhaseSplit {
  double mm = 0, inv = 0, fe = 0;

  static constexpr auto fields() {
    using R = PhaseSplit;
    return std::tuple{field("MM", "ms", &R::mm), field("Inv", "ms", &R::inv), field("FE", "ms", &R::fe)};
  }
};

/// The same over the last StudyOptions::end_steps steps of every trial ("end of insertion").
struct EndOfInsertion {
  double mm = 0, inv = 0, fe = 0, total = 0;
  double constraints = 0;  ///< p50 of the constraint count

  static constexpr auto fields() {
    using R = EndOfInsertion;
    return std::tuple{field("MM", "ms", &R::mm), field("Inv", "ms", &R::inv), field("FE", "ms", &R::fe),
                      field("total", "ms", &R::total), field("constraints", "", &R::constraints)};
  }
};

/// One trial of a method.
struct TrialResult {
  int trial = 0;
  double final_distance_mm = 0, final_angle_rad = 0, final_mean_von_mises_Pa = 0;
  std::optional<double> final_mean_von_mises_net_Pa;  ///< null without output.net_stress
  std::array<double, 2> window_s{};                   ///< the data-collection window (collection_window)
  double window_mean_distance_mm = 0, window_mean_angle_rad = 0;
  double final_rcm_mm = 0, window_mean_rcm_mm = 0, max_rcm_mm_in_window = 0, max_distance_mm_in_window = 0;

  static constexpr auto fields() {
    using R = TrialResult;
    return std::tuple{field("trial", "", &R::trial),
                      field("final_distance_mm", "mm", &R::final_distance_mm),
                      field("final_angle_rad", "rad", &R::final_angle_rad),
                      field("final_mean_von_mises_Pa", "Pa", &R::final_mean_von_mises_Pa),
                      field("final_mean_von_mises_net_Pa", "Pa", &R::final_mean_von_mises_net_Pa),
                      field("window_s", "s", &R::window_s),
                      field("window_mean_distance_mm", "mm", &R::window_mean_distance_mm),
                      field("window_mean_angle_rad", "rad", &R::window_mean_angle_rad),
                      field("final_rcm_mm", "mm", &R::final_rcm_mm),
                      field("window_mean_rcm_mm", "mm", &R::window_mean_rcm_mm),
                      field("max_rcm_mm_in_window", "mm", &R::max_rcm_mm_in_window),
                      field("max_distance_mm_in_window", "mm", &R::max_distance_mm_in_window)};
  }
};

/// One method of a scenario: means and standard deviations over its trials that succeeded.
struct MethodSummary {
  std::string method;
  std::string aggregate_csv;  ///< <scenario>_<method>.csv
  std::size_t steps = 0;
  MeanStd final_distance_mm;
  double mean_distance_mm = 0;
  MeanStd window_mean_distance_mm, window_mean_angle_rad, window_mean_rcm_mm, max_rcm_mm_in_window, final_rcm_mm;
  MeanStd window_start_s, window_end_s, final_angle_rad, final_mean_von_mises_Pa;
  std::optional<MeanStd> final_mean_von_mises_net_Pa;  ///< null unless every trial has it
  PhaseSplit step_ms_p50;                              ///< over all steps
  EndOfInsertion step_ms_end_p50;
  std::vector<TrialResult> per_trial;

  static constexpr auto fields() {
    using R = MethodSummary;
    return std::tuple{field("method", "", &R::method),
                      field("aggregate_csv", "", &R::aggregate_csv),
                      field("steps", "", &R::steps),
                      field("final_distance_mm", "mm", &R::final_distance_mm),
                      field("mean_distance_mm", "mm", &R::mean_distance_mm),
                      field("window_mean_distance_mm", "mm", &R::window_mean_distance_mm),
                      field("window_mean_angle_rad", "rad", &R::window_mean_angle_rad),
                      field("window_mean_rcm_mm", "mm", &R::window_mean_rcm_mm),
                      field("max_rcm_mm_in_window", "mm", &R::max_rcm_mm_in_window),
                      field("final_rcm_mm", "mm", &R::final_rcm_mm),
                      field("window_start_s", "s", &R::window_start_s),
                      field("window_end_s", "s", &R::window_end_s),
                      field("final_angle_rad", "rad", &R::final_angle_rad),
                      field("final_mean_von_mises_Pa", "Pa", &R::final_mean_von_mises_Pa),
                      field("final_mean_von_mises_net_Pa", "Pa", &R::final_mean_von_mises_net_Pa),
                      field("step_ms_p50", "ms", &R::step_ms_p50),
                      field("step_ms_end_p50", "ms", &R::step_ms_end_p50),
                      field("per_trial", "", &R::per_trial)};
  }
};

struct ScenarioSummary {
  std::string name;
  std::string file;
  Index vertices = 0;  ///< of the tissue carrying the target (else the first tissue)
  int latency_steps = 0;
  double gain = 1;
  bool predictor = true;
  std::optional<double> arrival_s;  ///< when the target reaches the end of its trajectory; null if it does not move
  std::vector<MethodSummary> methods;
  /// With a sweep (StudyOptions::sweep): the field and this scenario's value of it (left out without).
  std::string sweep_field, sweep_value;

  static constexpr auto fields() {
    using R = ScenarioSummary;
    return std::tuple{field("name", "", &R::name),           field("file", "", &R::file),
                      field("vertices", "", &R::vertices),   field("latency_steps", "steps", &R::latency_steps),
                      field("gain", "", &R::gain),           field("predictor", "", &R::predictor),
                      field("arrival_s", "s", &R::arrival_s), field("methods", "", &R::methods),
                      field_when_set("sweep_field", "", &R::sweep_field),
                      field_when_set("sweep_value", "", &R::sweep_value)};
  }
};

/// A trial whose run failed (left out of the aggregates).
struct FailedTrial {
  std::string scenario;  ///< its name
  std::string method;
  std::size_t trial = 0;
  std::string error;

  static constexpr auto fields() {
    using R = FailedTrial;
    return std::tuple{field("scenario", "", &R::scenario), field("method", "", &R::method), field("trial", "", &R::trial),
                      field("error", "", &R::error)};
  }
};

/// The machine the study ran on (timings count only with the machine named).
struct MachineDescription {
  std::string cpu = "unknown";
  unsigned logical_cores = 0;

  static constexpr auto fields() {
    using R = MachineDescription;
    return std::tuple{field("cpu", "", &R::cpu), field("logical_cores", "", &R::logical_cores)};
  }
};

/// A study's summary.json (run_study, aggregate_study). An interrupted study's (status
/// "interrupted", never written to a file) has runs_done and runs set, its other members empty.
struct StudySummary {
  std::string status;  ///< "complete", "incomplete" (failed trials or plot) or "interrupted"
  int trials = 0;
  std::string backend;
  int end_steps = 0;
  double alignment_mm = 0;
  bool priority = true;
  std::string replica;  ///< "none", "small", "full"
  int jobs = 0;
  MachineDescription machine;
  std::vector<ScenarioSummary> scenarios;
  std::vector<FailedTrial> failed_trials;       ///< left out when empty
  std::optional<std::vector<std::string>> figures;  ///< with plots: the figures written
  std::optional<std::string> plot_error;
  std::optional<int> runs_done, runs;  ///< interrupted only
  /// aggregate_study's `extra`: keys written beside these (e.g. "cluster"), never one of theirs.
  nlohmann::json extra = nlohmann::json::object();

  bool interrupted() const { return status == "interrupted"; }
  /// The summary of a study stopped after `runs_done` of its `runs` runs.
  static StudySummary stopped(int runs_done, int runs) {
    StudySummary s;
    s.status = "interrupted";
    s.runs_done = runs_done;
    s.runs = runs;
    return s;
  }

  static constexpr auto fields() {
    using R = StudySummary;
    return std::tuple{field("status", "", &R::status),
                      field("trials", "", &R::trials),
                      field("backend", "", &R::backend),
                      field("end_steps", "steps", &R::end_steps),
                      field("alignment_mm", "mm", &R::alignment_mm),
                      field("priority", "", &R::priority),
                      field("replica", "", &R::replica),
                      field("jobs", "", &R::jobs),
                      field("machine", "", &R::machine),
                      field("scenarios", "", &R::scenarios),
                      field_when_set("failed_trials", "", &R::failed_trials),
                      field_when_set("figures", "", &R::figures),
                      field_when_set("plot_error", "", &R::plot_error),
                      field_when_set("runs_done", "", &R::runs_done),
                      field_when_set("runs", "", &R::runs),
                      field("extra", "", &R::extra)};
  }
};

/// Whether `key` is one of T's own keys (those an `extra` may not take; a merged member has none).
template <Result T>
bool is_field_name(const std::string& key) {
  bool found = false;
  for_each_field<T>([&](const auto& f) {
    if constexpr (!detail::is_merged<std::remove_cvref_t<decltype(std::declval<T>().*(f.member))>>) found = found || key == f.name;
  });
  return found;
}

}  // namespace isoneedle::host
