#include "isoneedle/host/study.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <mutex>
#include <numbers>
#include <thread>

#include "isoneedle/core/error.hpp"
#include "isoneedle/host/backend_factory.hpp"
#include "isoneedle/host/insertion_run.hpp"
#include "isoneedle/host/scenario.hpp"
#include "output_files.hpp"
#include "plot_script.hpp"

namespace isoneedle::host {
namespace {

/// Per-step series of one run.
struct Series {
  std::vector<double> time, distance_mm, angle, stress, mm, inv, fe;
};

/// Algorithm 1's split (paper Table I): MM = lines 1–4 (free motion, rows, W and W_O),
/// Inv = lines 6–12 (the perturbation loop), FE = lines 15–17 (solve and correction).
void split(const PhaseTimes& t, double& mm, double& inv, double& fe) {
  mm = t.free_motion + t.collision + t.compliance;
  inv = t.inverse;
  fe = t.solve + t.correction;
}

double median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2), v.end());
  return v[v.size() / 2];
}

}  // namespace

nlohmann::json run_study(const StudyOptions& options) {
  if (options.scenarios.empty()) throw InputError("study", "expected at least one scenario");
  if (options.methods.empty()) throw InputError("--methods", "expected at least one method");
  if (options.trials < 1) throw InputError("--trials", "expected at least one trial");
  std::vector<Scenario> scenarios;
  for (const auto& file : options.scenarios) {
    Scenario s = load_scenario(file);
    for (ControlMethod m : options.methods)
      if (m != ControlMethod::none && !s.trajectory)
        throw InputError(file.string(), std::string("method ") + to_string(m) + " needs a trajectory in the scenario");
    scenarios.push_back(std::move(s));
  }
  make_compliance_backend(options.backend);  // a bad backend fails here, not in a worker
  detail::create_output_folder(options.out_dir);

  struct Job {
    std::size_t scenario;
    ControlMethod method;
    int trial;
    Series series;
    nlohmann::json summary;
    std::string error;
  };
  std::vector<Job> jobs;
  for (std::size_t s = 0; s < scenarios.size(); ++s)
    for (ControlMethod m : options.methods)
      for (int k = 0; k < options.trials; ++k) jobs.push_back({s, m, k, {}, {}, {}});

  std::atomic<std::size_t> next{0};
  std::atomic<int> done{0};
  std::mutex progress_mutex;
  auto worker = [&] {
    for (std::size_t j = next++; j < jobs.size(); j = next++) {
      Job& job = jobs[j];
      try {
        Scenario scenario = scenarios[job.scenario];
        scenario.control.method = job.method;
        for (TissueSpec& t : scenario.tissues)  // trials differ by the phase of respiration
          if (t.respiration) t.respiration->phase += 2.0 * std::numbers::pi * job.trial / options.trials;
        const std::string backend = options.backend;
        InsertionSimulation simulation(scenario, [backend](const std::string&) { return make_compliance_backend(backend); });
        RunOptions run;
        run.out_dir = options.out_dir / "runs" / scenario.name / to_string(job.method) / fmt::format("trial_{}", job.trial);
        run.duration = options.duration;
        run.on_step = [&job](const StepReport& r, int) {
          double mm, inv, fe;
          split(r.times, mm, inv, fe);
          job.series.time.push_back(r.time);
          job.series.distance_mm.push_back(1e3 * r.tip_target_distance);
          job.series.angle.push_back(r.tip_angle);
          job.series.stress.push_back(r.mean_von_mises);
          job.series.mm.push_back(mm);
          job.series.inv.push_back(inv);
          job.series.fe.push_back(fe);
        };
        job.summary = run_insertion(simulation, run);
      } catch (const std::exception& e) {
        job.error = e.what();
      }
      const int finished = ++done;
      if (options.on_progress) {
        std::lock_guard<std::mutex> lock(progress_mutex);
        options.on_progress(finished, static_cast<int>(jobs.size()));
      }
    }
  };
  const int threads = std::clamp(options.jobs > 0 ? options.jobs : static_cast<int>(std::thread::hardware_concurrency()), 1,
                                 static_cast<int>(jobs.size()));
  std::vector<std::thread> pool;
  for (int t = 0; t < threads; ++t) pool.emplace_back(worker);
  for (auto& t : pool) t.join();
  for (const Job& job : jobs)
    if (!job.error.empty())
      throw Error(fmt::format("study run {} / {} / trial {} failed: {}", scenarios[job.scenario].name, to_string(job.method),
                              job.trial, job.error));

  nlohmann::json summary = {{"trials", options.trials}, {"backend", options.backend}, {"scenarios", nlohmann::json::array()}};
  for (std::size_t s = 0; s < scenarios.size(); ++s) {
    nlohmann::json methods = nlohmann::json::array();
    for (ControlMethod m : options.methods) {
      std::vector<const Job*> trials;
      for (const Job& job : jobs)
        if (job.scenario == s && job.method == m) trials.push_back(&job);
      const std::size_t steps = trials.front()->series.time.size();
      const std::string csv_name = fmt::format("{}_{}.csv", scenarios[s].name, to_string(m));
      std::ofstream csv = detail::open_output_file(options.out_dir / csv_name);
      csv << "time_s,distance_mm_mean,distance_mm_std,angle_rad_mean,angle_rad_std,mean_von_mises_Pa_mean,"
             "mean_von_mises_Pa_std,MM_ms_mean,Inv_ms_mean,FE_ms_mean\n";
      auto stats = [&](std::vector<double> Series::*member, std::size_t k) {
        double mean = 0, sq = 0;
        for (const Job* t : trials) mean += (t->series.*member)[k];
        mean /= static_cast<double>(trials.size());
        for (const Job* t : trials) sq += std::pow((t->series.*member)[k] - mean, 2);
        return std::pair<double, double>{mean, trials.size() > 1 ? std::sqrt(sq / static_cast<double>(trials.size() - 1)) : 0.0};
      };
      double distance_sum = 0;
      std::vector<double> all_mm, all_inv, all_fe, finals;
      for (std::size_t k = 0; k < steps; ++k) {
        const auto d = stats(&Series::distance_mm, k), a = stats(&Series::angle, k), v = stats(&Series::stress, k);
        const auto mm = stats(&Series::mm, k), inv = stats(&Series::inv, k), fe = stats(&Series::fe, k);
        csv << fmt::format("{:.4f},{:.6f},{:.6f},{:.6f},{:.6f},{:.6e},{:.6e},{:.3f},{:.3f},{:.3f}\n", trials.front()->series.time[k],
                           d.first, d.second, a.first, a.second, v.first, v.second, mm.first, inv.first, fe.first);
        distance_sum += d.first;
      }
      for (const Job* t : trials) {
        all_mm.insert(all_mm.end(), t->series.mm.begin(), t->series.mm.end());
        all_inv.insert(all_inv.end(), t->series.inv.begin(), t->series.inv.end());
        all_fe.insert(all_fe.end(), t->series.fe.begin(), t->series.fe.end());
        finals.push_back(t->series.distance_mm.back());
      }
      const auto final_angle = stats(&Series::angle, steps - 1), final_stress = stats(&Series::stress, steps - 1);
      const auto final_distance = stats(&Series::distance_mm, steps - 1);
      methods.push_back({{"method", to_string(m)},
                         {"aggregate_csv", csv_name},
                         {"steps", steps},
                         {"final_distance_mm", {{"mean", final_distance.first}, {"std", final_distance.second}}},
                         {"mean_distance_mm", steps ? distance_sum / static_cast<double>(steps) : 0.0},
                         {"final_angle_rad", {{"mean", final_angle.first}, {"std", final_angle.second}}},
                         {"final_mean_von_mises_Pa", {{"mean", final_stress.first}, {"std", final_stress.second}}},
                         {"step_ms_p50", {{"MM", median(all_mm)}, {"Inv", median(all_inv)}, {"FE", median(all_fe)}}}});
    }
    summary["scenarios"].push_back({{"name", scenarios[s].name}, {"file", options.scenarios[s].string()}, {"methods", methods}});
  }
  std::ofstream(options.out_dir / "summary.json") << summary.dump(2) << '\n';

  if (options.plots) {
    const auto script = options.out_dir / "plot_study.py";
    detail::open_output_file(script) << detail::plot_study_script;
    const std::string command = fmt::format("/usr/bin/python3 '{}' '{}' > '{}' 2>&1", script.string(), options.out_dir.string(),
                                            (options.out_dir / "plot_study.log").string());
    if (std::system(command.c_str()) != 0)
      throw Error("plotting failed (needs /usr/bin/python3 with matplotlib): see " + (options.out_dir / "plot_study.log").string());
    summary["figures"] = {"timing.png"};
    for (const Scenario& s : scenarios) summary["figures"].push_back(s.name + "_errors.png");
    std::ofstream(options.out_dir / "summary.json") << summary.dump(2) << '\n';
  }
  return summary;
}

}  // namespace isoneedle::host
