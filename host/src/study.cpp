#include "isoneedle/host/study.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <atomic>
#include <cmath>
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
#include "output_files.hpp"
#include "study_processes.hpp"

namespace isoneedle::host {
namespace {

/// Algorithm 1's split (paper Table I): MM = lines 1–4 (free motion, rows, W and W_O),
/// Inv = lines 6–12 (the perturbation loop), FE = lines 15–17 (solve and correction).
void split(const PhaseTimes& t, double& mm, double& inv, double& fe) {
  mm = t.free_motion + t.collision + t.compliance;
  inv = t.inverse;
  fe = t.solve + t.correction;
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
  if (options.sweep && (options.sweep->field.empty() || options.sweep->values.empty()))
    throw InputError("--sweep", "expected a field and at least one value: FIELD=v1,v2,...");
  const long long runs = static_cast<long long>(study_scenario_count(options)) * static_cast<long long>(options.methods.size()) *
                         options.trials;
  if (runs > max_study_runs)
    throw InputError("--trials", fmt::format("{} scenarios x {} methods x {} trials = {} runs; a study has at most {} "
                                             "(split it into several)",
                                             study_scenario_count(options), options.methods.size(), options.trials, runs,
                                             max_study_runs));
  if (options.end_steps < 1) throw InputError("StudyOptions.end_steps", "expected at least one step");
  if (!(options.alignment_mm > 0) || !std::isfinite(options.alignment_mm))
    throw InputError("StudyOptions.alignment_mm", "expected a finite distance > 0 (mm)");
  if (options.jobs < 0)
    throw InputError("--jobs", fmt::format("expected a number of parallel runs >= 1, or 0 for one per core, got {}", options.jobs));
  std::vector<Scenario> scenarios;
  std::map<std::string, std::filesystem::path> names;  // scenario name -> the file that has it
  for (std::size_t index = 0; index < study_scenario_count(options); ++index) {
    const std::filesystem::path& file = study_scenario_file(options, index);
    Scenario s = options.sweep ? load_scenario(file, {options.sweep->field, options.sweep->values[index % options.sweep->values.size()]})
                               : load_scenario(file);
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

const std::filesystem::path& study_scenario_file(const StudyOptions& options, std::size_t s) {
  return options.scenarios.at(options.sweep ? s / options.sweep->values.size() : s);
}

std::size_t study_scenario_count(const StudyOptions& options) {
  return options.scenarios.size() * (options.sweep ? options.sweep->values.size() : 1);
}

StudySweep parse_sweep(const std::string& text, const std::string& where) {
  const std::size_t equals = text.find('=');
  if (equals == std::string::npos || equals == 0 || equals + 1 == text.size())
    throw InputError(where, fmt::format("expected FIELD=v1,v2,... (e.g. control.model.stiffness_scale=0.5,1,2), got '{}'", text));
  StudySweep sweep{text.substr(0, equals), {}};
  std::string value;
  int depth = 0;  // a comma inside [...] or {...} belongs to the value (a vector: [0.002,0,0])
  for (const char c : text.substr(equals + 1) + ",") {
    depth += (c == '[' || c == '{') - (c == ']' || c == '}');
    if (c != ',' || depth > 0) {
      value += c;
      continue;
    }
    if (value.empty()) throw InputError(where, fmt::format("'{}': an empty value", text));
    if (std::find(sweep.values.begin(), sweep.values.end(), value) != sweep.values.end())
      throw InputError(where, fmt::format("'{}': the value {} is listed twice", text, value));
    sweep.values.push_back(std::exchange(value, {}));
  }
  return sweep;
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

StudyWorkers study_workers(const StudyOptions& options) {
  // A GPU backend's device stays in this process: runs on it share it from threads.
  return options.backend == "cpu" ? options.workers : StudyWorkers::threads;
}

StudyWorkers study_workers_from_string(const std::string& name, const std::string& where) {
  if (name == "processes") return StudyWorkers::processes;
  if (name == "threads") return StudyWorkers::threads;
  throw InputError(where, "unknown workers '" + name + "'; expected processes (forked, sharing nothing) or threads (of this process)");
}

Scenario study_trial_scenario(const Scenario& scenario, ControlMethod method, int trial, const StudyOptions& options) {
  Scenario s = scenario;
  s.control.method = method;
  for (TissueSpec& t : s.tissues)  // trials differ by the phase of respiration
    if (t.respiration) t.respiration->phase += 2.0 * std::numbers::pi * trial / options.trials;
  // and by the imaging stream's noise draws (the same for every method: methods stay paired)
  if (s.controller_model.imaging) s.controller_model.imaging->seed += static_cast<std::uint64_t>(trial);
  return s;
}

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
    scenario = study_trial_scenario(scenario, method, trial, options);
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
    run.write_frames = options.view && trial == 0;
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
    if (job.summary.interrupted()) {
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

StudySummary run_study(const StudyOptions& options) {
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

  const int hardware = available_cpus();
  const int threads = std::clamp(options.jobs > 0 ? options.jobs : hardware, 1, static_cast<int>(jobs.size()));

  std::atomic<std::size_t> next{0};
  std::atomic<int> done{0};
  std::mutex progress_mutex;
  auto finished = [&](std::size_t j, StudyTrial&& trial) {
    jobs[j] = std::move(trial);
    if (jobs[j].interrupted) return;  // not counted as done
    const int n = ++done;
    if (options.on_progress) {
      std::lock_guard<std::mutex> lock(progress_mutex);
      options.on_progress(n, static_cast<int>(jobs.size()));
    }
  };
  auto run_job = [&](std::size_t j, const std::atomic<bool>* stop) {
    const StudyTrial& job = jobs[j];
    StudyOptions o = options;  // the child's view of the stop request, or the caller's
    o.stop = stop;
    return run_study_trial(scenarios[job.scenario], job.scenario, job.method, job.trial, o, options.out_dir, threads);
  };
  // Several simulations at once: OpenBLAS single-threaded while they run (threaded OpenBLAS
  // called from several threads contends for its team, docs/BENCHMARKS.md "Studies").
  struct BlasThreads {
    int previous = -1;
    explicit BlasThreads(bool single) { if (single) previous = set_blas_threads(1); }
    ~BlasThreads() { if (previous >= 1) set_blas_threads(previous); }
  } blas_threads_scope(threads > 1);
  if (threads > 1 && study_workers(options) == StudyWorkers::processes) {
    // A job not reported yet still holds its scenario, method and trial.
    detail::run_in_processes(jobs.size(), threads, options.stop, run_job, [&jobs](std::size_t j) { return jobs[j]; },
                             finished);
  } else {
    auto worker = [&] {
      for (std::size_t j = next++; j < jobs.size(); j = next++) {
        if (options.stop && options.stop->load()) break;  // no new run once a stop is requested
        finished(j, run_job(j, options.stop));
      }
    };
    std::vector<std::thread> pool;
    for (int t = 0; t < threads; ++t) pool.emplace_back(worker);
    for (auto& t : pool) t.join();
  }
  if (options.stop && options.stop->load() && done.load() < static_cast<int>(jobs.size()))
    return StudySummary::stopped(done.load(), static_cast<int>(jobs.size()));
  for (const StudyTrial& job : jobs)
    if (!job.error.empty()) {
      const std::string run = fmt::format("study run {} / {} / trial {}", scenarios[job.scenario].name, to_string(job.method), job.trial);
      if (job.input_error) throw InputError(run, job.error);  // e.g. a file it could not write: exit 2, as for a single run
      throw Error(fmt::format("{} failed: {}", run, job.error));
    }
  return aggregate_study(options, scenarios, jobs, threads);
}

}  // namespace isoneedle::host
