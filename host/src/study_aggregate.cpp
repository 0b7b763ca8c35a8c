// A study's aggregation (aggregate_study): per-method CSVs, the StudySummary and its figures.
#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <limits>
#include <thread>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/error.hpp"
#include "isoneedle/host/insertion_run.hpp"
#include "isoneedle/host/study.hpp"
#include "output_files.hpp"
#include "python_tool.hpp"

namespace isoneedle::host {
namespace {

/// The machine the study ran on, for its reader (timings count only with the machine named).
MachineDescription machine_description() {
  MachineDescription machine;
  std::ifstream info("/proc/cpuinfo");
  for (std::string line; std::getline(info, line);)
    if (line.rfind("model name", 0) == 0 && line.find(':') != std::string::npos) {
      machine.cpu = line.substr(line.find(':') + 2);
      break;
    }
  machine.logical_cores = std::thread::hardware_concurrency();
  return machine;
}

double median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2), v.end());
  return v[v.size() / 2];
}

/// Mean and sample standard deviation (0 for one value).
MeanStd mean_std(const std::vector<double>& v) {
  double mean = 0, sq = 0;
  for (double x : v) mean += x;
  mean /= static_cast<double>(std::max<std::size_t>(v.size(), 1));
  for (double x : v) sq += (x - mean) * (x - mean);
  return {mean, v.size() > 1 ? std::sqrt(sq / static_cast<double>(v.size() - 1)) : 0.0};
}

double mean_of(const std::vector<double>& v, std::size_t first, std::size_t last) {
  double sum = 0;
  for (std::size_t k = first; k <= last; ++k) sum += v[k];
  return sum / static_cast<double>(last - first + 1);
}

double max_of(const std::vector<double>& v, std::size_t first, std::size_t last) {
  return *std::max_element(v.begin() + static_cast<std::ptrdiff_t>(first), v.begin() + static_cast<std::ptrdiff_t>(last) + 1);
}

/// Time at which the target reaches the end of the trajectory (s); +∞ when it does not move.
double arrival_time(const Scenario& s) {
  if (!s.trajectory || !(s.trajectory->target_speed > 0)) return std::numeric_limits<double>::infinity();
  double length = 0;
  for (std::size_t k = 0; k + 1 < s.trajectory->points.size(); ++k) length += (s.trajectory->points[k + 1] - s.trajectory->points[k]).norm();
  return length / s.trajectory->target_speed;
}

/// The trials of a study in slots (scenario, method, trial), each checked; failed ones into `failed`.
class TrialSlots {
public:
  TrialSlots(const StudyOptions& options, const std::vector<Scenario>& scenarios, const std::vector<StudyTrial>& all_trials,
             std::vector<FailedTrial>& failed)
      : m_options(options), m_methods(options.methods.size()), m_trials(static_cast<std::size_t>(options.trials)),
        m_slots(scenarios.size() * m_methods * m_trials, nullptr) {
    // Every trial exactly once; the aggregates take them per scenario and method in trial order
    // (the sums over trials then add in the same order wherever the trials ran).
    for (const StudyTrial& t : all_trials) {
      const std::size_t m = method_index(t.method);
      if (t.scenario >= scenarios.size() || m >= m_methods || t.trial < 0 || t.trial >= options.trials)
        throw InputError("aggregate_study", fmt::format("trial {} of scenario {} with method {} is not one of the study's",
                                                        t.trial, t.scenario, to_string(t.method)));
      const StudyTrial*& slot = m_slots[(t.scenario * m_methods + m) * m_trials + static_cast<std::size_t>(t.trial)];
      if (slot)
        throw InputError("aggregate_study", fmt::format("trial {} of {} with method {} is given twice", t.trial,
                                                        scenarios[t.scenario].name, to_string(t.method)));
      slot = &t;
    }
    for (std::size_t i = 0; i < m_slots.size(); ++i) {
      const std::size_t s = i / (m_methods * m_trials), m = i / m_trials % m_methods, k = i % m_trials;
      const std::string which = fmt::format("trial {} of {} with method {}", k, scenarios[s].name, to_string(options.methods[m]));
      if (!m_slots[i]) throw InputError("aggregate_study", which + " is missing");
      if (!m_slots[i]->error.empty())
        failed.push_back({scenarios[s].name, to_string(options.methods[m]), k, m_slots[i]->error});
      else
        check(*m_slots[i], which);
    }
  }

  /// The trials of scenario `s` with method `m` that succeeded, in trial order.
  std::vector<const StudyTrial*> succeeded(std::size_t s, ControlMethod m) const {
    std::vector<const StudyTrial*> out;
    for (std::size_t k = 0; k < m_trials; ++k) {
      const StudyTrial* t = m_slots[(s * m_methods + method_index(m)) * m_trials + k];
      if (t->error.empty()) out.push_back(t);
    }
    return out;
  }

private:
  std::size_t method_index(ControlMethod m) const {
    return static_cast<std::size_t>(std::find(m_options.methods.begin(), m_options.methods.end(), m) - m_options.methods.begin());
  }

  /// A trial record may come from elsewhere (a Dask worker, Python): checked before any index is read.
  static void check(const StudyTrial& t, const std::string& which) {
    const std::size_t n = t.series.time.size();
    if (n == 0) throw InputError("aggregate_study", which + ": no steps and no error");
    for (const auto& [name, member] : trial_series_members)
      if ((t.series.*member).size() != n)
        throw InputError("aggregate_study", fmt::format("{}: series '{}' has {} entries and 'time' {}; expected one per step",
                                                        which, name, (t.series.*member).size(), n));
    if (t.organ_entry < -1 || t.organ_entry >= static_cast<std::ptrdiff_t>(n))
      throw InputError("aggregate_study", fmt::format("{}: organ_entry {} is not a step of its {} (or -1)", which, t.organ_entry, n));
  }

  const StudyOptions& m_options;
  std::size_t m_methods, m_trials;
  std::vector<const StudyTrial*> m_slots;
};

/// Writes <scenario>_<method>.csv (mean and std over `trials` per step, the first `steps` steps);
/// returns the mean over steps of the mean distance (mm).
double write_method_csv(const std::filesystem::path& csv_path, const std::vector<const StudyTrial*>& trials, std::size_t steps) {
  std::ofstream csv = detail::open_output_file(csv_path);
  // The net stress (output.net_stress) as two more columns when every trial has it.
  bool net = true;
  for (const StudyTrial* t : trials)
    for (std::size_t k = 0; k < steps && net; ++k) net = std::isfinite(t->series.stress_net[k]);
  csv << "time_s,distance_mm_mean,distance_mm_std,angle_rad_mean,angle_rad_std,mean_von_mises_Pa_mean,"
         "mean_von_mises_Pa_std,MM_ms_mean,Inv_ms_mean,FE_ms_mean,constraints_mean"
      << (net ? ",mean_von_mises_net_Pa_mean,mean_von_mises_net_Pa_std\n" : "\n");
  auto stats = [&](std::vector<double> TrialSeries::*member, std::size_t k) {
    double mean = 0, sq = 0;
    for (const StudyTrial* t : trials) mean += (t->series.*member)[k];
    mean /= static_cast<double>(trials.size());
    for (const StudyTrial* t : trials) sq += std::pow((t->series.*member)[k] - mean, 2);
    return std::pair<double, double>{mean, trials.size() > 1 ? std::sqrt(sq / static_cast<double>(trials.size() - 1)) : 0.0};
  };
  double distance_sum = 0;
  for (std::size_t k = 0; k < steps; ++k) {
    const auto d = stats(&TrialSeries::distance_mm, k), a = stats(&TrialSeries::angle, k), v = stats(&TrialSeries::stress, k);
    const auto mm = stats(&TrialSeries::mm, k), inv = stats(&TrialSeries::inv, k), fe = stats(&TrialSeries::fe, k);
    const auto c = stats(&TrialSeries::constraints, k);
    csv << fmt::format("{:.4f},{:.6f},{:.6f},{:.6f},{:.6f},{:.6e},{:.6e},{:.3f},{:.3f},{:.3f},{:.2f}", trials.front()->series.time[k],
                       d.first, d.second, a.first, a.second, v.first, v.second, mm.first, inv.first, fe.first, c.first);
    if (net) {
      const auto n = stats(&TrialSeries::stress_net, k);
      csv << fmt::format(",{:.6e},{:.6e}", n.first, n.second);
    }
    csv << '\n';
    distance_sum += d.first;
  }
  detail::close_output_file(csv, csv_path);
  return distance_sum;
}

/// One trial's values over its first `steps` steps and its data-collection window.
TrialResult trial_result(const StudyTrial& t, std::size_t steps, const StudyOptions& options, double arrival) {
  const TrialSeries& x = t.series;
  const std::vector<double> time(x.time.begin(), x.time.begin() + static_cast<std::ptrdiff_t>(steps));
  const std::vector<double> distance(x.distance_mm.begin(), x.distance_mm.begin() + static_cast<std::ptrdiff_t>(steps));
  const auto [first, last] = collection_window(time, distance, options.alignment_mm, arrival, t.organ_entry);
  TrialResult r;
  r.trial = t.trial;
  r.final_distance_mm = x.distance_mm[steps - 1];
  r.final_angle_rad = x.angle[steps - 1];
  r.final_mean_von_mises_Pa = x.stress[steps - 1];
  if (std::isfinite(x.stress_net[steps - 1])) r.final_mean_von_mises_net_Pa = x.stress_net[steps - 1];
  r.window_s = {x.time[first], x.time[last]};
  r.window_mean_distance_mm = mean_of(x.distance_mm, first, last);
  r.window_mean_angle_rad = mean_of(x.angle, first, last);
  r.final_rcm_mm = x.rcm_mm[steps - 1];
  r.window_mean_rcm_mm = mean_of(x.rcm_mm, first, last);
  r.max_rcm_mm_in_window = max_of(x.rcm_mm, first, last);
  r.max_distance_mm_in_window = max_of(x.distance_mm, first, last);
  return r;
}

/// The step-time split over all steps and over the last options.end_steps steps of every trial.
void step_times(MethodSummary& method, const std::vector<const StudyTrial*>& trials, std::size_t steps, int end_steps) {
  std::vector<double> all_mm, all_inv, all_fe, end_mm, end_inv, end_fe, end_total, end_constraints;
  const auto upto = static_cast<std::ptrdiff_t>(steps);
  for (const StudyTrial* t : trials) {
    const TrialSeries& x = t->series;
    all_mm.insert(all_mm.end(), x.mm.begin(), x.mm.begin() + upto);
    all_inv.insert(all_inv.end(), x.inv.begin(), x.inv.begin() + upto);
    all_fe.insert(all_fe.end(), x.fe.begin(), x.fe.begin() + upto);
    const std::size_t end_first = steps > static_cast<std::size_t>(end_steps) ? steps - static_cast<std::size_t>(end_steps) : 0;
    for (std::size_t k = end_first; k < steps; ++k) {
      end_mm.push_back(x.mm[k]), end_inv.push_back(x.inv[k]), end_fe.push_back(x.fe[k]);
      end_total.push_back(x.mm[k] + x.inv[k] + x.fe[k]);
      end_constraints.push_back(x.constraints[k]);
    }
  }
  method.step_ms_p50 = {median(all_mm), median(all_inv), median(all_fe)};
  method.step_ms_end_p50 = {median(end_mm), median(end_inv), median(end_fe), median(end_total), median(end_constraints)};
}

/// Aggregates the trials of one scenario and method (at least one): its CSV and its summary.
MethodSummary summarize_method(const StudyOptions& options, const Scenario& scenario, ControlMethod m,
                               const std::vector<const StudyTrial*>& trials) {
  MethodSummary method;
  method.method = to_string(m);
  method.aggregate_csv = fmt::format("{}_{}.csv", scenario.name, to_string(m));
  // Every trial of a scenario runs the same number of steps (same duration and time step).
  std::size_t steps = trials.front()->series.time.size();
  for (const StudyTrial* t : trials) steps = std::min(steps, t->series.time.size());
  method.steps = steps;
  const double distance_sum = write_method_csv(output_path_inside(options.out_dir, method.aggregate_csv), trials, steps);
  method.mean_distance_mm = steps ? distance_sum / static_cast<double>(steps) : 0.0;
  const double arrival = arrival_time(scenario);
  for (const StudyTrial* t : trials) method.per_trial.push_back(trial_result(*t, steps, options, arrival));
  auto over_trials = [&](auto value) {
    std::vector<double> v;
    for (const TrialResult& r : method.per_trial) v.push_back(value(r));
    return mean_std(v);
  };
  method.final_distance_mm = over_trials([](const TrialResult& r) { return r.final_distance_mm; });
  method.window_mean_distance_mm = over_trials([](const TrialResult& r) { return r.window_mean_distance_mm; });
  method.window_mean_angle_rad = over_trials([](const TrialResult& r) { return r.window_mean_angle_rad; });
  method.window_mean_rcm_mm = over_trials([](const TrialResult& r) { return r.window_mean_rcm_mm; });
  method.max_rcm_mm_in_window = over_trials([](const TrialResult& r) { return r.max_rcm_mm_in_window; });
  method.final_rcm_mm = over_trials([](const TrialResult& r) { return r.final_rcm_mm; });
  method.window_start_s = over_trials([](const TrialResult& r) { return r.window_s[0]; });
  method.window_end_s = over_trials([](const TrialResult& r) { return r.window_s[1]; });
  method.final_angle_rad = over_trials([](const TrialResult& r) { return r.final_angle_rad; });
  method.final_mean_von_mises_Pa = over_trials([](const TrialResult& r) { return r.final_mean_von_mises_Pa; });
  const auto has_net = [](const TrialResult& r) { return r.final_mean_von_mises_net_Pa.has_value(); };
  if (std::all_of(method.per_trial.begin(), method.per_trial.end(), has_net))
    method.final_mean_von_mises_net_Pa = over_trials([](const TrialResult& r) { return *r.final_mean_von_mises_net_Pa; });
  step_times(method, trials, steps, options.end_steps);
  return method;
}

void write_summary(const std::filesystem::path& path, const StudySummary& summary) {
  detail::write_file_atomically(path, nlohmann::json(summary).dump(2) + '\n');
}

/// Runs the plotter (the module isoneedle.plot, python_tool.hpp) on the written summary.json and records the figures it wrote (or, on
/// failure, status "incomplete" and plot_error, then throws). Returns false when a stop
/// interrupted it (summary.json removed).
bool plot(const StudyOptions& options, const std::vector<Scenario>& scenarios, StudySummary& summary,
          const std::filesystem::path& summary_path) {
  const std::filesystem::path log = options.out_dir / "plot_study.log";
  detail::PythonToolRun plotter;
  plotter.tool = detail::PythonTool::plot;
  plotter.python = options.python;
  plotter.args = {options.out_dir.string()};
  plotter.log = log;
  plotter.stop = options.stop;
  plotter.name = "the plotter";
  plotter.interrupted = "plotting interrupted (stop requested)";
  // A failed or interrupted plot leaves no summary that says "complete": the failure is written
  // into it (status "incomplete"), an interruption removes it like any interrupted study's.
  auto fail = [&](const std::string& why) {
    summary.status = "incomplete";
    summary.figures.emplace();
    summary.plot_error = why;
    write_summary(summary_path, summary);
    throw Error("plotting failed: " + why);
  };
  // Runs a tool; false when a stop interrupted it (summary.json removed), fail() when it failed.
  auto run = [&](const detail::PythonToolRun& tool) {
    std::string failure;
    try {
      failure = detail::run_python_tool(tool);
    } catch (const Error& e) {
      if (options.stop != nullptr && options.stop->load()) {
        detail::remove_stale_output(summary_path);
        return false;
      }
      fail(e.what());
    }
    if (!failure.empty()) fail(failure);
    return true;
  };
  if (!run(plotter)) return false;
  // With `view`: per scenario, trial 0 of every method side by side (isoneedle.view).
  for (std::size_t s = 0; options.view && s < scenarios.size(); ++s) {
    detail::PythonToolRun view = plotter;
    view.tool = detail::PythonTool::view;
    view.log = options.out_dir / "view.log";
    view.name = "the viewer";
    view.args.clear();
    std::string labels;
    for (const MethodSummary& m : summary.scenarios[s].methods) {
      const std::filesystem::path trial =
          study_trial_folder(options.out_dir, scenarios[s].name, control_method_from_string(m.method, "method"), 0);
      std::error_code ec;
      if (!std::filesystem::is_regular_file(trial / "vtu" / "run.pvd", ec)) continue;  // trial 0 failed
      view.args.push_back(trial.string());
      labels += (labels.empty() ? "" : ",") + m.method;
    }
    if (view.args.empty()) continue;
    view.args.insert(view.args.end(), {"--out", (options.out_dir / (scenarios[s].name + "_view.png")).string(), "--labels", labels});
    if (!run(view)) return false;
  }
  // Only the figures the tools wrote.
  summary.figures.emplace();
  std::vector<std::string> expected{"timing.png", "end_errors.png"};
  for (const Scenario& s : scenarios) {
    expected.push_back(s.name + "_errors.png");
    if (options.view) expected.push_back(s.name + "_view.png");
  }
  for (const std::string& f : expected) {
    std::error_code ec;
    if (std::filesystem::is_regular_file(std::filesystem::symlink_status(options.out_dir / f, ec))) summary.figures->push_back(f);
  }
  write_summary(summary_path, summary);
  return true;
}

}  // namespace

StudySummary aggregate_study(const StudyOptions& options, const std::vector<Scenario>& scenarios,
                             const std::vector<StudyTrial>& all_trials, int jobs, const nlohmann::json& extra) {
  ISONEEDLE_ASSERT(scenarios.size() == study_scenario_count(options),
                   "aggregate_study: one scenario per file (and sweep value) of the options");
  if (!extra.is_null() && !extra.is_object()) throw InputError("aggregate_study: extra", "expected an object or null");
  StudySummary summary;
  const TrialSlots slots(options, scenarios, all_trials, summary.failed_trials);
  summary.status = summary.failed_trials.empty() ? "complete" : "incomplete";
  summary.trials = options.trials;
  summary.backend = options.backend;
  summary.end_steps = options.end_steps;
  summary.alignment_mm = options.alignment_mm;
  summary.priority = !options.no_priority;
  summary.replica = !options.replica ? "none" : *options.replica == ReplicaScope::small ? "small" : "full";
  summary.jobs = jobs;
  summary.machine = machine_description();
  if (extra.is_object())
    for (const auto& [key, value] : extra.items()) {
      // Additions only: a caller's key never replaces what the summary says (its status above all).
      if (is_field_name<StudySummary>(key))
        throw InputError("aggregate_study: extra", fmt::format("key '{}' is the summary's own; expected keys it does not have", key));
      summary.extra[key] = value;
    }
  for (std::size_t s = 0; s < scenarios.size(); ++s) {
    ScenarioSummary scenario;
    for (ControlMethod m : options.methods) {
      const std::vector<const StudyTrial*> trials = slots.succeeded(s, m);
      if (trials.empty()) continue;  // every trial failed: listed in failed_trials
      scenario.vertices = trials.front()->vertices;
      scenario.methods.push_back(summarize_method(options, scenarios[s], m, trials));
    }
    const double arrival = arrival_time(scenarios[s]);
    scenario.name = scenarios[s].name;
    scenario.file = study_scenario_file(options, s).string();
    if (options.sweep) {
      scenario.sweep_field = options.sweep->field;
      scenario.sweep_value = options.sweep->values[s % options.sweep->values.size()];
    }
    scenario.latency_steps = scenarios[s].control.latency_steps;
    scenario.gain = scenarios[s].control.gain;
    scenario.predictor = scenarios[s].control.predictor;
    if (std::isfinite(arrival)) scenario.arrival_s = arrival;
    summary.scenarios.push_back(std::move(scenario));
  }
  // Atomically (summary.json.tmp, flushed, closed, renamed); with plots it is written again, with the
  // figures, after the plotting script (which reads it) succeeded.
  const std::filesystem::path summary_path = options.out_dir / "summary.json";
  write_summary(summary_path, summary);
  if (!options.plots) return summary;
  // A scenario none of whose trials succeeded has no curves to plot (the script needs one method).
  const bool plottable = std::all_of(summary.scenarios.begin(), summary.scenarios.end(),
                                     [](const ScenarioSummary& s) { return !s.methods.empty(); });
  if (!plottable) {
    summary.figures.emplace();
    write_summary(summary_path, summary);
  } else if (!plot(options, scenarios, summary, summary_path)) {
    const int runs = static_cast<int>(all_trials.size());
    return StudySummary::stopped(runs, runs);
  }
  return summary;
}

}  // namespace isoneedle::host
