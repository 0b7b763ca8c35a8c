// The real step, end to end: each scenario run to its end under every (factor update × backend)
// configuration, in one run on one machine, so that the ratios compare (docs/BENCHMARKS.md
// "The real-time step").
//
//   bench_step scenarios/liver_timing_500.jsonc ... [--modes sync,async] [--backends cpu,vulkan]
//              [--end-steps 25] [--duration S] [--idle-ms 0] [--lag K] [--solve direct|cg]
//              [--cg-tolerance T] [--assembly-threads N] [--out FILE.json]
//
// Per scenario and configuration: p50 / p99 / max over the last `end-steps` steps (the end of
// insertion, paper Table I) of the step and of each phase and of the longest wait of an object for
// its worker (StepReport::factor_wait_ms), and per object (`objects`) its wait and its worker's
// time for the factors it took (FactorUpdateReport::work_ms); the median and max CG iterations and
// factor age there;
// degraded steps over the whole run; and the accuracy of the configuration
// against `sync` on the same backend: the largest difference of the tip–target distance and of the
// tip position over all steps. --idle-ms sleeps that long between steps (a 50 Hz loop leaves the
// rest of its 20 ms period idle: the GPU's clocks drop in between, docs/BENCHMARKS.md).
// Writes JSON (--out) and prints a table.
#include <fmt/format.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>
#include <vector>

#include "isoneedle/core/error.hpp"
#include "isoneedle/host/backend_factory.hpp"
#include "isoneedle/host/cholmod_factorization.hpp"
#include "isoneedle/host/insertion_run.hpp"
#include "isoneedle/host/insertion_simulation.hpp"
#include "isoneedle/host/scenario.hpp"
#include "bench_support.hpp"

namespace {

using namespace isoneedle;
using bench::Clock;
using bench::ms_since;
using bench::percentile;

struct Options {
  std::vector<std::string> scenarios;
  std::vector<std::string> modes{"sync", "async"};
  std::vector<std::string> backends{"cpu"};
  int end_steps = 25;
  double duration = -1;
  double idle_ms = 0;
  int lag = -2;               // −2: the scenario's
  double cg_tolerance = -1;   // ≤ 0: the scenario's
  std::string solve;          // empty: the scenario's
  int assembly_threads = -1;  // < 0: the scenario's
  std::string out;
};

Options parse(int argc, char** argv) {
  Options o;
  CLI::App app("bench_step: the step under factor update modes x backends (docs/BENCHMARKS.md)", "bench_step");
  app.add_option("scenarios", o.scenarios, "scenario files (.jsonc)")->required()->check(CLI::ExistingFile);
  app.add_option("--modes", o.modes, "factor update modes, comma-separated")
      ->delimiter(',')
      ->check(CLI::IsMember({"sync", "async", "ahead"}))
      ->capture_default_str();
  app.add_option("--backends", o.backends, "backends, comma-separated (cpu, vulkan, auto, checked)")
      ->delimiter(',')
      ->capture_default_str();
  app.add_option("--end-steps", o.end_steps, "steps at the end of the run to report")->check(CLI::Range(1, 1000000))->capture_default_str();
  app.add_option("--duration", o.duration, "simulated seconds (default: the scenario's)")->check(CLI::PositiveNumber);
  app.add_option("--idle-ms", o.idle_ms, "sleep between steps, ms (a 50 Hz loop's idle time)")->check(CLI::Range(0.0, 1e4))->capture_default_str();
  app.add_option("--lag", o.lag, "a factor exactly K steps old (default: the scenario's)")->check(CLI::Range(-1, 1000));
  app.add_option("--solve", o.solve, "stale free-motion solve (default: the scenario's)")->check(CLI::IsMember({"direct", "cg"}));
  app.add_option("--cg-tolerance", o.cg_tolerance, "CG tolerance (default: the scenario's)")->check(CLI::PositiveNumber);
  app.add_option("--assembly-threads", o.assembly_threads, "assembly threads (default: the scenario's)")->check(CLI::Range(0, 1024));
  app.add_option("--out", o.out, "JSON output file");
  bench::parse_command_line(app, argc, argv);
  return o;
}

nlohmann::json spread(const std::vector<double>& v) {
  return {{"p50", percentile(v, 0.5)}, {"p99", percentile(v, 0.99)}, {"max", percentile(v, 1.0)}};
}

struct Run {
  std::vector<Vec3> tip;
  std::vector<double> distance;
  nlohmann::json result;
};

Run run_one(host::Scenario scenario, const std::string& mode, const std::string& backend, const Options& o) {
  scenario.factor_update.mode = host::factor_update_mode_from_string(mode, "--modes");
  if (o.lag >= -1) scenario.factor_update.lag = o.lag;
  if (o.cg_tolerance > 0) scenario.factor_update.cg_tolerance = o.cg_tolerance;
  if (o.assembly_threads >= 0) scenario.assembly_threads = o.assembly_threads;
  if (o.solve == "direct") scenario.factor_update.solve = host::StaleSolve::direct;
  else if (o.solve == "cg") scenario.factor_update.solve = host::StaleSolve::cg;
  else if (!o.solve.empty()) throw InputError("--solve", "expected direct or cg, got '" + o.solve + "'");
  const int steps = host::run_step_count(scenario, o.duration, "--duration");
  host::BackendSet backends(backend);
  host::InsertionSimulation sim(scenario, backends.factory());
  Run run;
  std::vector<double> total, free_motion, collision, compliance, inverse, solve, correction, wall;
  std::vector<double> cg, age, wait;
  // Per object: its free motion's wait for its factor and its worker's time for the factor taken.
  std::vector<const SimulatedObject*> objects{&sim.needle()};
  for (std::size_t i = 0; i < sim.tissue_count(); ++i) objects.push_back(&sim.tissue(i));
  if (sim.skin()) objects.push_back(sim.skin());
  std::vector<std::vector<double>> object_wait(objects.size()), object_work(objects.size());
  int degraded = 0;
  for (int k = 0; k < steps; ++k) {
    const auto t0 = Clock::now();
    const host::StepReport& r = sim.step();
    const double w = ms_since(t0);
    run.tip.push_back(r.tip);
    run.distance.push_back(r.tip_target_distance);
    degraded += r.factor_degraded;
    if (k >= steps - o.end_steps) {
      wall.push_back(w);
      total.push_back(r.times.total());
      free_motion.push_back(r.times.free_motion);
      collision.push_back(r.times.collision);
      compliance.push_back(r.times.compliance);
      inverse.push_back(r.times.inverse);
      solve.push_back(r.times.solve);
      correction.push_back(r.times.correction);
      cg.push_back(r.cg_iterations);
      age.push_back(r.factor_age);
      wait.push_back(r.factor_wait_ms);
      for (std::size_t i = 0; i < objects.size(); ++i) {
        const FactorUpdateReport& u = objects[i]->factor_update_report();
        object_wait[i].push_back(u.wait_ms);
        if (u.work_ms > 0) object_work[i].push_back(u.work_ms);
      }
    }
    if (o.idle_ms > 0) std::this_thread::sleep_for(std::chrono::duration<double, std::milli>(o.idle_ms));
  }
  const host::StepReport& last = sim.last_report();
  Index vertices = 0;
  for (std::size_t i = 0; i < sim.tissue_count(); ++i) vertices += sim.tissue(i).state().node_count();
  run.result = {{"scenario", scenario.name},
                {"tissue_vertices", vertices},
                {"mode", mode},
                {"lag", scenario.factor_update.lag},
                {"cg_tolerance", scenario.factor_update.cg_tolerance},
                {"solve", host::to_string(scenario.factor_update.solve)},
                {"assembly_threads", sim.threads().assembly},
                {"free_motion_threads", sim.threads().free_motion},
                {"blas_threads", sim.threads().blas},
                {"cpus", sim.threads().cpus},
                {"backend", sim.backend_name()},
                {"steps", steps},
                {"end_constraints", last.constraint_count},
                {"step_ms", spread(wall)},
                {"phases_ms",
                 {{"total", spread(total)},
                  {"free_motion", spread(free_motion)},
                  {"collision", spread(collision)},
                  {"compliance", spread(compliance)},
                  {"inverse", spread(inverse)},
                  {"solve", spread(solve)},
                  {"correction", spread(correction)}}},
                {"cg_iterations", {{"p50", percentile(cg, 0.5)}, {"max", percentile(cg, 1.0)}}},
                {"factor_age", {{"p50", percentile(age, 0.5)}, {"max", percentile(age, 1.0)}}},
                {"factor_wait_ms", spread(wait)},
                {"degraded_steps", degraded},
                {"objects", [&] {
                   nlohmann::json list = nlohmann::json::array();
                   for (std::size_t i = 0; i < objects.size(); ++i)
                     list.push_back({{"name", objects[i]->name()},
                                     {"factor_wait_ms", spread(object_wait[i])},
                                     {"worker_ms", spread(object_work[i])},
                                     {"factors_taken", object_work[i].size()}});
                   return list;
                 }()},
                {"final_distance_mm", 1e3 * last.tip_target_distance}};
  return run;
}

int run(const Options& o) {
  // Every backend is checked before the first run: one that is missing (a machine without its
  // Vulkan device) fails now, not after the runs of the others, whose results would be lost.
  for (const std::string& backend : o.backends) host::BackendSet check(backend);
  nlohmann::json out;
  out["end_steps"] = o.end_steps;
  out["idle_ms"] = o.idle_ms;
  out["blas"] = host::blas_vendor();
  out["hardware_threads"] = std::thread::hardware_concurrency();
  out["cases"] = nlohmann::json::array();
  std::vector<std::string> table;
  for (const std::string& file : o.scenarios) {
    const host::Scenario scenario = host::load_scenario(file);
    for (const std::string& backend : o.backends) {
      std::vector<Run> runs;
      const Run* reference = nullptr;
      for (const std::string& mode : o.modes) {
        std::fprintf(stderr, "[bench_step] %s %s %s\n", scenario.name.c_str(), backend.c_str(), mode.c_str());
        runs.push_back(run_one(scenario, mode, backend, o));
      }
      for (std::size_t i = 0; i < runs.size(); ++i)
        if (o.modes[i] == "sync") reference = &runs[i];
      for (std::size_t i = 0; i < runs.size(); ++i) {
        Run& r = runs[i];
        double d_distance = NAN, d_tip = NAN;
        if (reference) {
          d_distance = d_tip = 0;
          std::size_t worst = 0;
          for (std::size_t k = 0; k < r.tip.size() && k < reference->tip.size(); ++k) {
            d_distance = std::max(d_distance, std::abs(r.distance[k] - reference->distance[k]));
            const double d = (r.tip[k] - reference->tip[k]).norm();
            if (d > d_tip) {
              d_tip = d;
              worst = k;
            }
          }
          const double final_difference = r.distance.back() - reference->distance.back();
          r.result["vs_sync"] = {{"max_distance_difference_mm", 1e3 * d_distance},
                                 {"max_tip_difference_mm", 1e3 * d_tip},
                                 {"max_tip_difference_step", worst + 1},
                                 {"final_distance_difference_mm", 1e3 * final_difference}};
        }
        const nlohmann::json& j = r.result;
        const double sync_p50 = reference ? reference->result["step_ms"]["p50"].get<double>() : NAN;
        table.push_back(fmt::format(
            "{:<18} {:>6} {:<7} {:<6} {:>4} {:>8.2f} {:>8.2f} {:>8.2f} {:>8.2f} {:>8.2f} {:>8.2f} {:>8.2f} {:>5.1f} {:>4.0f} {:>4} {:>7.2f} {:>9.2e}",
            j["scenario"].get<std::string>(), j["tissue_vertices"].get<long>(), backend, j["mode"].get<std::string>(),
            j["end_constraints"].get<long>(), j["step_ms"]["p50"].get<double>(), j["step_ms"]["p99"].get<double>(),
            j["step_ms"]["max"].get<double>(), j["phases_ms"]["free_motion"]["p50"].get<double>(),
            j["factor_wait_ms"]["p50"].get<double>(), j["phases_ms"]["compliance"]["p50"].get<double>(), j["phases_ms"]["inverse"]["p50"].get<double>(),
            j["cg_iterations"]["p50"].get<double>(), j["factor_age"]["max"].get<double>(), j["degraded_steps"].get<int>(),
            sync_p50 / j["step_ms"]["p50"].get<double>(), 1e3 * d_tip));
        out["cases"].push_back(r.result);
      }
    }
  }
  if (!o.out.empty()) {
    std::ofstream f(o.out);
    if (!f) throw InputError(o.out, "cannot open for writing");
    f << out.dump(2) << "\n";
    if (!f) throw InputError(o.out, "cannot write");
  }
  std::printf("step at the end of insertion (last %d steps), ms; BLAS %s, %u hardware threads\n", o.end_steps,
              host::blas_vendor().c_str(), std::thread::hardware_concurrency());
  std::printf("%-18s %6s %-7s %-6s %4s %8s %8s %8s %8s %8s %8s %8s %5s %4s %4s %7s %9s\n", "scenario", "verts", "backend",
              "mode", "rows", "p50", "p99", "max", "free p50", "wait p50", "W p50", "inv p50", "cg", "age", "degr", "sync/x",
              "dtip mm");
  for (const auto& line : table) std::printf("%s\n", line.c_str());
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    return run(parse(argc, argv));
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_step: %s\n", e.what());
    return 2;
  }
}
