#include "isoneedle/host/study.hpp"

#include "isoneedle/host/thread_budget.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <fstream>
#include <limits>
#include <map>
#include <memory>
#include <mutex>
#include <numbers>
#include <set>
#include <thread>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/error.hpp"
#include "isoneedle/host/backend_factory.hpp"
#include "isoneedle/host/blas.hpp"
#include "isoneedle/host/insertion_run.hpp"
#include "isoneedle/host/scenario.hpp"
#include "isoneedle/host/thread_budget.hpp"
#include "child_process.hpp"
#include "output_files.hpp"
#include "python_tool.hpp"

namespace isoneedle::host {
namespace {

/// Algorithm 1's split (paper Table I): MM = lines 1–4 (free motion, rows, W and W_O),
/// Inv = lines 6–12 (the perturbation loop), FE = lines 15–17 (solve and correction).
void split(const PhaseTimes& t, double& mm, double& inv, double& fe) {
  mm = t.free_motion + t.collision + t.compliance;
  inv = t.inverse;
  fe = t.solve + t.correction;
}

/// The machine the study ran on, for its reader (timings count only with the machine named).
nlohmann::json machine_description() {
  std::string cpu = "unknown";
  std::ifstream info("/proc/cpuinfo");
  for (std::string line; std::getline(info, line);)
    if (line.rfind("model name", 0) == 0 && line.find(':') != std::string::npos) {
      cpu = line.substr(line.find(':') + 2);
      break;
    }
  return {{"cpu", cpu}, {"logical_cores", std::thread::hardware_concurrency()}};
}

double median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2), v.end());
  return v[v.size() / 2];
}

/// Mean and sample standard deviation (0 for one value).
nlohmann::json mean_std(const std::vector<double>& v) {
  double mean = 0, sq = 0;
  for (double x : v) mean += x;
  mean /= static_cast<double>(std::max<std::size_t>(v.size(), 1));
  for (double x : v) sq += (x - mean) * (x - mean);
  return {{"mean", mean}, {"std", v.size() > 1 ? std::sqrt(sq / static_cast<double>(v.size() - 1)) : 0.0}};
}

double mean_of(const std::vector<double>& v, std::size_t first, std::size_t last) {
  double sum = 0;
  for (std::size_t k = first; k <= last; ++k) sum += v[k];
  return sum / static_cast<double>(last - first + 1);
}

/// Time at which the target reaches the end of the trajectory (s); +∞ when it does not move.
double arrival_time(const Scenario& s) {
  if (!s.trajectory || !(s.trajectory->target_speed > 0)) return std::numeric_limits<double>::infinity();
  double length = 0;
  for (std::size_t k = 0; k + 1 < s.trajectory->points.size(); ++k) length += (s.trajectory->points[k + 1] - s.trajectory->points[k]).norm();
  return length / s.trajectory->target_speed;
}

}  // namespace

std::pair<std::size_t, std::size_t> collection_window(const std::vector<double>& time, const std::vector<double>& distance_mm,
                                                      double alignment_mm, double arrival_s, std::ptrdiff_t organ_entry) {
  ISONEEDLE_ASSERT(!time.empty() && time.size() == distance_mm.size(), "collection_window: one distance per step, ≥ 1 step");
  const std::size_t entry = organ_entry >= 0 ? std::min(static_cast<std::size_t>(organ_entry), time.size() - 1) : 0;
  std::size_t first = entry;
  while (first < distance_mm.size() && distance_mm[first] > alignment_mm) ++first;
  if (first == distance_mm.size()) first = entry;  // never aligned: from the entry (or the whole run)
  std::size_t last = time.size() - 1;
  while (last > first && time[last] > arrival_s + 1e-9) --last;
  return {first, last};
}

std::vector<Scenario> load_study_scenarios(const StudyOptions& options) {
  if (options.scenarios.empty()) throw InputError("study", "expected at least one scenario");
  if (options.methods.empty()) throw InputError("--methods", "expected at least one method");
  for (std::size_t i = 0; i < options.methods.size(); ++i)
    for (std::size_t k = 0; k < i; ++k)
      if (options.methods[i] == options.methods[k])
        throw InputError("--methods", fmt::format("method '{}' is listed twice; expected each method once", to_string(options.methods[i])));
  if (options.trials < 1) throw InputError("--trials", "expected at least one trial");
  const long long runs = static_cast<long long>(options.scenarios.size()) * static_cast<long long>(options.methods.size()) *
                         options.trials;
  if (runs > max_study_runs)
    throw InputError("--trials", fmt::format("{} scenarios x {} methods x {} trials = {} runs; a study has at most {} "
                                             "(split it into several)",
                                             options.scenarios.size(), options.methods.size(), options.trials, runs,
                                             max_study_runs));
  if (options.end_steps < 1) throw InputError("StudyOptions.end_steps", "expected at least one step");
  if (!(options.alignment_mm > 0) || !std::isfinite(options.alignment_mm))
    throw InputError("StudyOptions.alignment_mm", "expected a finite distance > 0 (mm)");
  if (options.jobs < 0)
    throw InputError("--jobs", fmt::format("expected a number of parallel runs >= 1, or 0 for one per core, got {}", options.jobs));
  std::vector<Scenario> scenarios;
  std::map<std::string, std::filesystem::path> names;  // scenario name -> the file that has it
  for (const auto& file : options.scenarios) {
    Scenario s = load_scenario(file);
    // The name becomes part of the output paths (runs/<name>/…, <name>_<method>.csv): it must be
    // one plain path component, and two scenarios must not write into the same place.
    check_output_name(s.name, file.string() + ":/name");
    if (const auto [it, inserted] = names.try_emplace(s.name, file); !inserted)
      throw InputError(file.string() + ":/name",
                       fmt::format("the scenario name '{}' is also the name of {}: their outputs (runs/{}/, {}_<method>.csv) "
                                   "would overwrite each other; give one of them another \"name\"",
                                   s.name, it->second.string(), s.name, s.name));
    run_step_count(s, options.duration, "--duration");  // too short, too long or not a number: before any run
    if (options.factor_update) s.factor_update.mode = *options.factor_update;
    if (options.no_priority) s.control.priority.clear();
    if (options.latency_steps) s.control.latency_steps = *options.latency_steps;
    if (options.gain) s.control.gain = *options.gain;
    if (options.predictor) s.control.predictor = *options.predictor;
    check_causal_control(s.control, "--latency-steps", "--gain");  // the overrides, before any run
    for (ControlMethod m : options.methods)
      if (m != ControlMethod::none && !s.trajectory)
        throw InputError(file.string(), std::string("method ") + to_string(m) + " needs a trajectory in the scenario");
    scenarios.push_back(std::move(s));
  }
  make_compliance_backend(options.backend);  // a bad backend fails here, not in a worker
  return scenarios;
}

std::filesystem::path study_trial_folder(const std::filesystem::path& root, const std::string& scenario, ControlMethod method, int trial) {
  check_output_name(scenario, "scenario name");  // one plain path component (checked at loading, and here for other callers)
  return output_path_inside(root, std::filesystem::path("runs") / scenario / to_string(method) / fmt::format("trial_{}", trial));
}

namespace {

/// Removes the trial folders (runs/<scenario>/<method>/trial_<k>) an earlier study left in `root`
/// that this study does not write, `keep`: a smaller study never lists, or leaves beside its own,
/// an old trial's results marked complete. Only folders named like trials go; links are removed,
/// never followed; a folder left empty by it goes too.
void remove_stale_trials(const std::filesystem::path& root, const std::set<std::filesystem::path>& keep) {
  namespace fs = std::filesystem;
  std::error_code ec;
  const fs::path runs = root / "runs";
  if (!fs::is_directory(fs::symlink_status(runs, ec))) return;
  auto is_trial = [](const std::string& n) {
    if (n.size() <= 6 || n.rfind("trial_", 0) != 0) return false;
    return std::all_of(n.begin() + 6, n.end(), [](char c) { return c >= '0' && c <= '9'; });
  };
  auto subfolders = [&](const fs::path& dir) {
    std::vector<fs::path> out;
    for (const fs::directory_entry& e : fs::directory_iterator(dir, ec))
      if (fs::is_directory(e.symlink_status(ec))) out.push_back(e.path());
    return out;
  };
  for (const fs::path& scenario : subfolders(runs)) {
    for (const fs::path& method : subfolders(scenario)) {
      std::vector<fs::path> stale;
      for (const fs::directory_entry& e : fs::directory_iterator(method, ec))
        if (is_trial(e.path().filename().string()) && !keep.contains(e.path())) stale.push_back(e.path());
      for (const fs::path& t : stale) {
        fs::remove_all(t, ec);
        if (ec) throw InputError(t.string(), "cannot remove an earlier study's trial: " + ec.message());
      }
      if (fs::is_empty(method, ec)) fs::remove(method, ec);
    }
    if (fs::is_empty(scenario, ec)) fs::remove(scenario, ec);
  }
}

}  // namespace

StudyTrial run_study_trial(const Scenario& prepared, std::size_t scenario_index, ControlMethod method, int trial,
                           const StudyOptions& options, const std::filesystem::path& out_root, int parallel_runs) {
  StudyTrial job;
  job.scenario = scenario_index;
  job.method = method;
  job.trial = trial;
  try {
    Scenario scenario = prepared;
    // Parallel runs share the cores: a run's automatic thread counts come from its share.
    if (parallel_runs > 1) {
      const ThreadBudget share = thread_budget(scenario, std::max(1, available_cpus() / parallel_runs));
      scenario.free_motion_threads = share.free_motion;
      scenario.assembly_threads = share.assembly;
    }
    scenario.control.method = method;
    for (TissueSpec& t : scenario.tissues)  // trials differ by the phase of respiration
      if (t.respiration) t.respiration->phase += 2.0 * std::numbers::pi * trial / options.trials;
    const std::string backend = options.backend;
    const ComplianceBackendFactory backends = [backend](const std::string&) { return make_compliance_backend(backend); };
    std::unique_ptr<DirectInverseSimulation> replica;
    std::unique_ptr<InsertionSimulation> in_step;
    if (options.replica && method != ControlMethod::none)
      replica = std::make_unique<DirectInverseSimulation>(scenario, backends, backends, *options.replica);
    else
      in_step = std::make_unique<InsertionSimulation>(scenario, backends);
    InsertionSimulation& simulation = replica ? replica->direct() : *in_step;
    for (std::size_t i = 0; i < scenario.tissues.size(); ++i)
      if (i == 0 || (scenario.trajectory && scenario.tissues[i].name == scenario.trajectory->target_tissue))
        job.vertices = simulation.tissue_mesh(i).vertices.rows();
    RunOptions run;
    run.out_dir = study_trial_folder(out_root, scenario.name, method, trial);
    run.duration = options.duration;
    run.stop = options.stop;
    if (replica) run.step = [&replica]() -> const StepReport& { return replica->step(); };
    const std::string target_tissue = scenario.trajectory ? scenario.trajectory->target_tissue : "";
    run.on_step = [&job, target_tissue](const StepReport& r, int) {
      if (job.organ_entry < 0 && !target_tissue.empty())
        for (const StepEvent& e : r.events)
          if (e.kind == StepEvent::Kind::puncture && e.object == target_tissue)
            job.organ_entry = static_cast<std::ptrdiff_t>(job.series.time.size());
      double mm, inv, fe;
      split(r.times, mm, inv, fe);
      job.series.time.push_back(r.time);
      job.series.distance_mm.push_back(1e3 * r.tip_target_distance);
      job.series.angle.push_back(r.tip_angle);
      job.series.rcm_mm.push_back(1e3 * r.rcm_distance);
      job.series.stress.push_back(r.mean_von_mises);
      job.series.stress_net.push_back(r.mean_von_mises_net);
      job.series.mm.push_back(mm);
      job.series.inv.push_back(inv);
      job.series.fe.push_back(fe);
      job.series.constraints.push_back(static_cast<double>(r.constraint_count));
    };
    job.summary = run_insertion(simulation, run);
    if (job.summary.value("status", "") == "interrupted") {
      job.interrupted = true;
      return job;
    }
    if (job.series.time.empty()) throw Error("the run made no step (duration too short?)");
  } catch (const InputError& e) {
    job.error = e.what();
    job.input_error = true;
  } catch (const std::exception& e) {
    job.error = e.what();
  }
  return job;
}

nlohmann::json run_study(const StudyOptions& options) {
  const std::vector<Scenario> scenarios = load_study_scenarios(options);
  detail::create_output_folder(options.out_dir);
  detail::claim_output_folder(options.out_dir, "study");
  const std::filesystem::path summary_path = options.out_dir / "summary.json";
  detail::remove_stale_output(summary_path);  // summary.json appears only when this study succeeded

  std::vector<StudyTrial> jobs;
  std::set<std::filesystem::path> trial_folders;
  for (std::size_t s = 0; s < scenarios.size(); ++s)
    for (ControlMethod m : options.methods)
      for (int k = 0; k < options.trials; ++k) {
        StudyTrial job;
        job.scenario = s, job.method = m, job.trial = k;
        jobs.push_back(std::move(job));
        trial_folders.insert(study_trial_folder(options.out_dir, scenarios[s].name, m, k));
      }
  remove_stale_trials(options.out_dir, trial_folders);

  const int hardware = std::max(1, static_cast<int>(std::thread::hardware_concurrency()));
  const int threads = std::clamp(options.jobs > 0 ? options.jobs : hardware, 1, static_cast<int>(jobs.size()));

  std::atomic<std::size_t> next{0};
  std::atomic<int> done{0};
  std::mutex progress_mutex;
  auto worker = [&] {
    for (std::size_t j = next++; j < jobs.size(); j = next++) {
      if (options.stop && options.stop->load()) break;  // no new run once a stop is requested
      StudyTrial& job = jobs[j];
      job = run_study_trial(scenarios[job.scenario], job.scenario, job.method, job.trial, options, options.out_dir, threads);
      if (job.interrupted) continue;  // not counted as done
      const int finished = ++done;
      if (options.on_progress) {
        std::lock_guard<std::mutex> lock(progress_mutex);
        options.on_progress(finished, static_cast<int>(jobs.size()));
      }
    }
  };
  // Several simulations at once: OpenBLAS single-threaded while they run (threaded OpenBLAS
  // called from several threads contends for its team, docs/BENCHMARKS.md "Studies").
  struct BlasThreads {
    int previous = -1;
    explicit BlasThreads(bool single) { if (single) previous = set_blas_threads(1); }
    ~BlasThreads() { if (previous >= 1) set_blas_threads(previous); }
  } blas_threads_scope(threads > 1);
  std::vector<std::thread> pool;
  for (int t = 0; t < threads; ++t) pool.emplace_back(worker);
  for (auto& t : pool) t.join();
  if (options.stop && options.stop->load() && done.load() < static_cast<int>(jobs.size()))
    return {{"status", "interrupted"}, {"runs_done", done.load()}, {"runs", static_cast<int>(jobs.size())}};
  for (const StudyTrial& job : jobs)
    if (!job.error.empty()) {
      const std::string run = fmt::format("study run {} / {} / trial {}", scenarios[job.scenario].name, to_string(job.method), job.trial);
      if (job.input_error) throw InputError(run, job.error);  // e.g. a file it could not write: exit 2, as for a single run
      throw Error(fmt::format("{} failed: {}", run, job.error));
    }
  return aggregate_study(options, scenarios, jobs, threads);
}

nlohmann::json aggregate_study(const StudyOptions& options, const std::vector<Scenario>& scenarios,
                               const std::vector<StudyTrial>& all_trials, int jobs, const nlohmann::json& extra) {
  ISONEEDLE_ASSERT(scenarios.size() == options.scenarios.size(), "aggregate_study: one scenario per file of the options");
  if (!extra.is_null() && !extra.is_object()) throw InputError("aggregate_study: extra", "expected an object or null");
  // Every trial exactly once; the aggregates take them per scenario and method in trial order
  // (the sums over trials then add in the same order wherever the trials ran).
  const auto method_index = [&](ControlMethod m) {
    return static_cast<std::size_t>(std::find(options.methods.begin(), options.methods.end(), m) - options.methods.begin());
  };
  const std::size_t method_count = options.methods.size(), trial_count = static_cast<std::size_t>(options.trials);
  std::vector<const StudyTrial*> slots(scenarios.size() * method_count * trial_count, nullptr);
  for (const StudyTrial& t : all_trials) {
    const std::size_t m = method_index(t.method);
    if (t.scenario >= scenarios.size() || m >= method_count || t.trial < 0 || t.trial >= options.trials)
      throw InputError("aggregate_study", fmt::format("trial {} of scenario {} with method {} is not one of the study's",
                                                      t.trial, t.scenario, to_string(t.method)));
    const StudyTrial*& slot = slots[(t.scenario * method_count + m) * trial_count + static_cast<std::size_t>(t.trial)];
    if (slot)
      throw InputError("aggregate_study", fmt::format("trial {} of {} with method {} is given twice", t.trial,
                                                      scenarios[t.scenario].name, to_string(t.method)));
    slot = &t;
  }
  nlohmann::json failed = nlohmann::json::array();
  for (std::size_t i = 0; i < slots.size(); ++i) {
    const std::size_t s = i / (method_count * trial_count), m = i / trial_count % method_count, k = i % trial_count;
    if (!slots[i])
      throw InputError("aggregate_study", fmt::format("trial {} of {} with method {} is missing", k, scenarios[s].name,
                                                      to_string(options.methods[m])));
    if (!slots[i]->error.empty()) {
      failed.push_back({{"scenario", scenarios[s].name}, {"method", to_string(options.methods[m])}, {"trial", k}, {"error", slots[i]->error}});
      continue;
    }
    // A trial record may come from elsewhere (a Dask worker, Python): checked before any index is read.
    const StudyTrial& t = *slots[i];
    const std::string which = fmt::format("trial {} of {} with method {}", k, scenarios[s].name, to_string(options.methods[m]));
    const std::size_t n = t.series.time.size();
    if (n == 0) throw InputError("aggregate_study", which + ": no steps and no error");
    for (const auto& [name, member] : trial_series_members)
      if ((t.series.*member).size() != n)
        throw InputError("aggregate_study", fmt::format("{}: series '{}' has {} entries and 'time' {}; expected one per step",
                                                        which, name, (t.series.*member).size(), n));
    if (t.organ_entry < -1 || t.organ_entry >= static_cast<std::ptrdiff_t>(n))
      throw InputError("aggregate_study", fmt::format("{}: organ_entry {} is not a step of its {} (or -1)", which, t.organ_entry, n));
  }
  const std::filesystem::path summary_path = options.out_dir / "summary.json";

  nlohmann::json summary = {{"status", failed.empty() ? "complete" : "incomplete"},
                            {"trials", options.trials},
                            {"backend", options.backend},
                            {"end_steps", options.end_steps},
                            {"alignment_mm", options.alignment_mm},
                            {"priority", !options.no_priority},
                            {"replica", !options.replica ? "none" : *options.replica == ReplicaScope::small ? "small" : "full"},
                            {"jobs", jobs},
                            {"machine", machine_description()},
                            {"scenarios", nlohmann::json::array()}};
  if (!failed.empty()) summary["failed_trials"] = failed;
  if (extra.is_object())
    for (const auto& [key, value] : extra.items()) {
      // Additions only: a caller's key never replaces what the summary says (its status above all).
      if (summary.contains(key) || key == "figures" || key == "plot_error" || key == "scenarios")
        throw InputError("aggregate_study: extra", fmt::format("key '{}' is the summary's own; expected keys it does not have", key));
      summary[key] = value;
    }
  for (std::size_t s = 0; s < scenarios.size(); ++s) {
    nlohmann::json methods = nlohmann::json::array();
    const double arrival = arrival_time(scenarios[s]);
    Index vertices = 0;
    for (ControlMethod m : options.methods) {
      std::vector<const StudyTrial*> trials;
      for (std::size_t k = 0; k < trial_count; ++k) {
        const StudyTrial* t = slots[(s * method_count + method_index(m)) * trial_count + k];
        if (t->error.empty()) trials.push_back(t);
      }
      if (trials.empty()) continue;  // every trial failed: listed in failed_trials
      vertices = trials.front()->vertices;
      // Every trial of a scenario runs the same number of steps (same duration and time step).
      std::size_t steps = trials.front()->series.time.size();
      for (const StudyTrial* t : trials) steps = std::min(steps, t->series.time.size());
      const std::string csv_name = fmt::format("{}_{}.csv", scenarios[s].name, to_string(m));
      const std::filesystem::path csv_path = output_path_inside(options.out_dir, csv_name);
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
      std::vector<double> all_mm, all_inv, all_fe, end_mm, end_inv, end_fe, end_total, end_constraints;
      std::vector<double> finals, final_angles, final_stresses, final_net_stresses, window_distance, window_angle, window_start, window_end;
      std::vector<double> final_rcm, window_rcm, window_rcm_max;
      nlohmann::json per_trial = nlohmann::json::array();
      for (const StudyTrial* t : trials) {
        const TrialSeries& x = t->series;
        all_mm.insert(all_mm.end(), x.mm.begin(), x.mm.begin() + static_cast<std::ptrdiff_t>(steps));
        all_inv.insert(all_inv.end(), x.inv.begin(), x.inv.begin() + static_cast<std::ptrdiff_t>(steps));
        all_fe.insert(all_fe.end(), x.fe.begin(), x.fe.begin() + static_cast<std::ptrdiff_t>(steps));
        const std::size_t end_first = steps > static_cast<std::size_t>(options.end_steps) ? steps - static_cast<std::size_t>(options.end_steps) : 0;
        for (std::size_t k = end_first; k < steps; ++k) {
          end_mm.push_back(x.mm[k]), end_inv.push_back(x.inv[k]), end_fe.push_back(x.fe[k]);
          end_total.push_back(x.mm[k] + x.inv[k] + x.fe[k]);
          end_constraints.push_back(x.constraints[k]);
        }
        const std::vector<double> time(x.time.begin(), x.time.begin() + static_cast<std::ptrdiff_t>(steps));
        const std::vector<double> distance(x.distance_mm.begin(), x.distance_mm.begin() + static_cast<std::ptrdiff_t>(steps));
        const auto [first, last] = collection_window(time, distance, options.alignment_mm, arrival, t->organ_entry);
        finals.push_back(x.distance_mm[steps - 1]);
        final_angles.push_back(x.angle[steps - 1]);
        final_stresses.push_back(x.stress[steps - 1]);
        final_net_stresses.push_back(x.stress_net[steps - 1]);
        window_distance.push_back(mean_of(x.distance_mm, first, last));
        window_angle.push_back(mean_of(x.angle, first, last));
        final_rcm.push_back(x.rcm_mm[steps - 1]);
        window_rcm.push_back(mean_of(x.rcm_mm, first, last));
        window_rcm_max.push_back(*std::max_element(x.rcm_mm.begin() + static_cast<std::ptrdiff_t>(first),
                                                   x.rcm_mm.begin() + static_cast<std::ptrdiff_t>(last) + 1));
        window_start.push_back(x.time[first]);
        window_end.push_back(x.time[last]);
        per_trial.push_back({{"trial", t->trial},
                             {"final_distance_mm", finals.back()},
                             {"final_angle_rad", final_angles.back()},
                             {"final_mean_von_mises_Pa", final_stresses.back()},
                             {"final_mean_von_mises_net_Pa", std::isfinite(final_net_stresses.back()) ? nlohmann::json(final_net_stresses.back()) : nlohmann::json(nullptr)},
                             {"window_s", {x.time[first], x.time[last]}},
                             {"window_mean_distance_mm", window_distance.back()},
                             {"window_mean_angle_rad", window_angle.back()},
                             {"final_rcm_mm", final_rcm.back()},
                             {"window_mean_rcm_mm", window_rcm.back()},
                             {"max_rcm_mm_in_window", window_rcm_max.back()},
                             {"max_distance_mm_in_window", *std::max_element(x.distance_mm.begin() + static_cast<std::ptrdiff_t>(first),
                                                                              x.distance_mm.begin() + static_cast<std::ptrdiff_t>(last) + 1)}});
      }
      methods.push_back({{"method", to_string(m)},
                         {"aggregate_csv", csv_name},
                         {"steps", steps},
                         {"final_distance_mm", mean_std(finals)},
                         {"mean_distance_mm", steps ? distance_sum / static_cast<double>(steps) : 0.0},
                         {"window_mean_distance_mm", mean_std(window_distance)},
                         {"window_mean_angle_rad", mean_std(window_angle)},
                         {"window_mean_rcm_mm", mean_std(window_rcm)},
                         {"max_rcm_mm_in_window", mean_std(window_rcm_max)},
                         {"final_rcm_mm", mean_std(final_rcm)},
                         {"window_start_s", mean_std(window_start)},
                         {"window_end_s", mean_std(window_end)},
                         {"final_angle_rad", mean_std(final_angles)},
                         {"final_mean_von_mises_Pa", mean_std(final_stresses)},
                         {"final_mean_von_mises_net_Pa",
                          std::all_of(final_net_stresses.begin(), final_net_stresses.end(), [](double v) { return std::isfinite(v); })
                              ? mean_std(final_net_stresses)
                              : nlohmann::json(nullptr)},
                         {"step_ms_p50", {{"MM", median(all_mm)}, {"Inv", median(all_inv)}, {"FE", median(all_fe)}}},
                         {"step_ms_end_p50",
                          {{"MM", median(end_mm)},
                           {"Inv", median(end_inv)},
                           {"FE", median(end_fe)},
                           {"total", median(end_total)},
                           {"constraints", median(end_constraints)}}},
                         {"per_trial", per_trial}});
    }
    summary["scenarios"].push_back({{"name", scenarios[s].name},
                                    {"file", options.scenarios[s].string()},
                                    {"vertices", vertices},
                                    {"latency_steps", scenarios[s].control.latency_steps},
                                    {"gain", scenarios[s].control.gain},
                                    {"predictor", scenarios[s].control.predictor},
                                    {"arrival_s", std::isfinite(arrival) ? nlohmann::json(arrival) : nlohmann::json(nullptr)},
                                    {"methods", methods}});
  }
  // Atomically (summary.json.tmp, flushed, closed, renamed); with plots it is written again, with the
  // figures, after the plotting script (which reads it) succeeded.
  detail::write_file_atomically(summary_path, summary.dump(2) + '\n');

  // A scenario none of whose trials succeeded has no curves to plot (the script needs one method).
  bool plottable = true;
  for (const auto& scenario : summary["scenarios"]) plottable = plottable && !scenario["methods"].empty();
  if (options.plots && !plottable) {
    summary["figures"] = nlohmann::json::array();
    detail::write_file_atomically(summary_path, summary.dump(2) + '\n');
  } else if (options.plots) {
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
      summary["status"] = "incomplete";
      summary["figures"] = nlohmann::json::array();
      summary["plot_error"] = why;
      detail::write_file_atomically(summary_path, summary.dump(2) + '\n');
      throw Error("plotting failed: " + why);
    };
    std::string failure;
    try {
      failure = detail::run_python_tool(plotter);
    } catch (const Error& e) {
      if (options.stop != nullptr && options.stop->load()) {
        detail::remove_stale_output(summary_path);
        const int runs = static_cast<int>(all_trials.size());
        return {{"status", "interrupted"}, {"runs_done", runs}, {"runs", runs}};
      }
      fail(e.what());
    }
    if (!failure.empty()) fail(failure);
    // Only the figures the script wrote.
    summary["figures"] = nlohmann::json::array();
    std::vector<std::string> expected{"timing.png", "end_errors.png"};
    for (const Scenario& s : scenarios) expected.push_back(s.name + "_errors.png");
    for (const std::string& f : expected) {
      std::error_code ec;
      if (std::filesystem::is_regular_file(std::filesystem::symlink_status(options.out_dir / f, ec))) summary["figures"].push_back(f);
    }
    detail::write_file_atomically(summary_path, summary.dump(2) + '\n');
  }
  return summary;
}

}  // namespace isoneedle::host
