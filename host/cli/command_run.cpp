#include <fmt/format.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <memory>
#include <optional>
#include <nlohmann/json.hpp>

#include "commands.hpp"
#include "stop_on_signals.hpp"
#include "isoneedle/core/error.hpp"
#include "isoneedle/host/backend_factory.hpp"
#include "isoneedle/host/direct_inverse.hpp"
#include "isoneedle/host/insertion_run.hpp"
#include "isoneedle/host/run_view.hpp"
#include "isoneedle/host/scenario.hpp"
#include "isoneedle/host/study.hpp"

#include <chrono>
#include <sstream>

namespace isoneedle::cli {
namespace {

/// An explicitly given --duration must be a finite time > 0 (left out, the scenario's is used).
void check_duration_option(const CLI::Option* option, double duration) {
  if (option->count() > 0 && !(std::isfinite(duration) && duration > 0))
    throw InputError("--duration", fmt::format("expected a finite time > 0 s (leave it out for the scenario's), got {}", duration));
}

void progress(const host::StepReport& r, int total) {
  if (!isatty(fileno(stderr))) return;
  const int width = 30, done = total ? width * r.step / total : width;
  std::fprintf(stderr, "\r[%-*s] %d/%d  t=%.2fs  tip-target %.2f mm  %lld rows  %.1f ms/step", width,
               std::string(static_cast<std::size_t>(done), '#').c_str(), r.step, total, r.time,
               1e3 * r.tip_target_distance, static_cast<long long>(r.constraint_count), r.times.total());
  if (r.step == total) std::fprintf(stderr, "\n");
}

/// --latency-steps and --gain (docs/inverse_control.md "Latency"): each, when given, replaces the
/// scenario's control.latency_steps / control.gain.
void add_control_options(CLI::App& cmd, std::optional<int>& latency_steps, std::optional<double>& gain, bool& no_predictor) {
  cmd.add_flag("--no-predictor", no_predictor,
               "With --latency-steps: the plain lagged controller, blind to its pending commands (control.predictor = false)");
  cmd.add_option("--latency-steps", latency_steps,
                 "Steps between the controller's command and its application, 0 to 100 (default: the scenario's control.latency_steps)")
      ->check(CLI::Range(0, host::max_latency_steps));
  cmd.add_option("--gain", gain, "Gain on the controller's command, in (0, 1] (default: the scenario's control.gain)")
      ->check([](const std::string& text) {
        const double g = std::strtod(text.c_str(), nullptr);
        return g > 0.0 && g <= 1.0 ? std::string() : std::string("expected a gain in (0, 1]");
      });
}

void apply_control_options(host::Scenario& scenario, const std::optional<int>& latency_steps, const std::optional<double>& gain,
                           bool no_predictor) {
  if (latency_steps) scenario.control.latency_steps = *latency_steps;
  if (gain) scenario.control.gain = *gain;
  if (no_predictor) scenario.control.predictor = false;
}

/// `isoneedle run SCENARIO`: one run, its steps.csv and summary.json (host::run_insertion).
void add_run_command(CLI::App& app) {
  struct RunArgs {
    std::string scenario, out = "out/run", backend = "cpu", method, inverse_backend, factor_update;
    double duration = -1;
    std::optional<int> latency_steps;
    std::optional<double> gain;
    bool vtu = false, no_priority = false, no_predictor = false, no_view = false;
    std::string replica;  // empty: the controller in the world's step
    std::string python = "/usr/bin/python3";
  };
  auto run = std::make_shared<RunArgs>();
  CLI::App* cmd = app.add_subcommand("run", "Run a scenario (open-loop insertion) and write per-step results");
  cmd->add_option("scenario", run->scenario, "Scenario file (.json/.jsonc)")->required();
  cmd->add_option("--out", run->out, "Output folder")->capture_default_str();
  cmd->add_option("--backend", run->backend, "Compliance backend: cpu|vulkan|auto|checked")->capture_default_str();
  CLI::Option* run_duration = cmd->add_option(
      "--duration", run->duration,
      "Simulated time in s, finite and > 0, at least one time step and at most 10000000 steps (default: the scenario's)");
  cmd->add_option("--factor-update", run->factor_update,
                  "Factor of the tissues: sync (refactorized in every step) | async (a background worker "
                  "refactorizes, the step uses the newest factor) | ahead (a background worker factorizes the next "
                  "step's A between steps; default: the scenario's)");
  cmd->add_flag("--vtu", run->vtu, "Write VTU/PVD frames for ParaView, and the 3D picture view.png");
  cmd->add_flag("--no-view", run->no_view, "With frames: no view.png (isoneedle view draws it later)");
  cmd->add_option("--python", run->python, "The python3 (with matplotlib, numpy and meshio) that draws view.png")
      ->capture_default_str();
  cmd->add_flag("--no-priority", run->no_priority,
                "One weighted least squares over all objectives (the paper's controller) instead of the scenario's control.priority");
  cmd->add_option("--method", run->method, "Inverse controller: none|iso|virtual|linearized|reprojection (default: the scenario's)");
  add_control_options(*cmd, run->latency_steps, run->gain, run->no_predictor);
  cmd->add_flag("--replica{full}", run->replica,
                "Run the controller in a replica of the world (direct/inverse simulation, paper §III) instead of inside its step; "
                "--replica=small: the paper's small replica, the needle and the tissues without the skin");
  cmd->add_option("--inverse-backend", run->inverse_backend,
                  "With --replica: compliance backend of the inverse simulation (default: --backend)");
  cmd->callback([run, run_duration] {
    check_duration_option(run_duration, run->duration);
    host::Scenario scenario = host::load_scenario(run->scenario);
    host::run_step_count(scenario, run->duration, "--duration");  // before the meshes load
    if (!run->factor_update.empty())
      scenario.factor_update.mode = host::factor_update_mode_from_string(run->factor_update, "--factor-update");
    if (run->no_priority) scenario.control.priority.clear();
    if (!run->method.empty()) {
      scenario.control.method = host::control_method_from_string(run->method, "--method");
      if (scenario.control.method != host::ControlMethod::none && !scenario.trajectory)
        throw InputError("--method", "the scenario has no trajectory for the controller to follow");
    }
    apply_control_options(scenario, run->latency_steps, run->gain, run->no_predictor);
    host::BackendSet backends(run->backend);  // fails here, before meshes load, on a bad name or device
    if (!run->inverse_backend.empty() && run->replica.empty()) throw InputError("--inverse-backend", "needs --replica");
    host::BackendSet inverse_backends(run->inverse_backend.empty() ? run->backend : run->inverse_backend);
    std::unique_ptr<host::DirectInverseSimulation> replica;
    std::unique_ptr<host::InsertionSimulation> in_step;
    if (!run->replica.empty())
      replica = std::make_unique<host::DirectInverseSimulation>(scenario, backends.factory(), inverse_backends.factory(),
                                                                host::replica_scope_from_string(run->replica, "--replica"));
    else
      in_step = std::make_unique<host::InsertionSimulation>(scenario, backends.factory());
    host::InsertionSimulation& simulation = replica ? replica->direct() : *in_step;
    host::RunOptions options;
    if (replica) options.step = [&replica]() -> const host::StepReport& { return replica->step(); };
    options.backends = &backends;
    options.out_dir = run->out;
    options.write_frames = run->vtu;
    options.duration = run->duration;
    options.on_step = progress;
    // SIGINT/SIGTERM/SIGHUP end the run after the current step, with its results written; the
    // process then ends by that signal (exit status 128 + n).
    const StopOnSignals signals;
    options.stop = StopOnSignals::flag();
    const host::RunSummary s = host::run_insertion(simulation, options);
    if (s.interrupted())
      std::fprintf(stderr, "isoneedle: interrupted after %d of %d steps; results so far written to %s\n", s.steps,
                   s.planned_steps, run->out.c_str());
    fmt::print("{}: {} steps on {}; final tip-target distance {:.3f} mm, max {} constraint rows, p50 {:.2f} ms/step\n",
               scenario.name, s.steps, s.backend, s.final.distance_mm, s.max_constraints, s.step_ms.p50);
    for (const host::BackendSet::Report& b : backends.reports()) {
      if (b.W && b.W_O)
        fmt::print("  {}: {} max |dW| {:.2e} (relative {:.2e}), max |dW_O| {:.2e} (relative {:.2e})\n", b.object,
                   b.backend, b.W->max_absolute, b.W->max_relative, b.W_O->max_absolute, b.W_O->max_relative);
      if (!b.fallback.empty()) fmt::print("  {}: fell back to the CPU: {}\n", b.object, b.fallback);
    }
    if (replica)
      for (const host::BackendSet::Report& b : inverse_backends.reports()) {
        if (b.W && b.W_O)
          fmt::print("  inverse {}: {} max |dW| {:.2e} (relative {:.2e}), max |dW_O| {:.2e} (relative {:.2e})\n", b.object,
                     b.backend, b.W->max_absolute, b.W->max_relative, b.W_O->max_absolute, b.W_O->max_relative);
        if (!b.fallback.empty()) fmt::print("  inverse {}: fell back to the CPU: {}\n", b.object, b.fallback);
      }
    fmt::print("results written to {}\n", run->out);
    // The picture of a complete run with frames (its results are kept if the drawing fails).
    if ((run->vtu || scenario.output.vtu) && !run->no_view && !s.interrupted()) {
      host::ViewOptions view;
      view.run_dir = run->out;
      view.python = run->python;
      view.stop = options.stop;
      fmt::print("3D picture written to {}\n", host::write_view(view).string());
    }
  });

}

/// `isoneedle study SCENARIO...`: trials x methods, aggregated, with figures (host::run_study).
void add_study_command(CLI::App& app) {
  struct StudyArgs {
    std::vector<std::string> scenarios;
    std::string methods = "iso,virtual", out = "out/study", backend = "cpu", factor_update, python = "/usr/bin/python3", replica;
    std::string sweep, workers = "processes";
    int trials = 1, jobs = 0, end_steps = 25;
    double duration = -1, alignment_mm = 1.0;
    std::optional<int> latency_steps;
    std::optional<double> gain;
    bool no_plots = false, no_priority = false, no_predictor = false, view = false;
  };
  auto study = std::make_shared<StudyArgs>();
  CLI::App* st = app.add_subcommand("study", "Trials x methods x scenarios, aggregated, with figures (the paper's experiments)");
  st->add_option("scenarios", study->scenarios, "Scenario files")->required();
  st->add_option("--methods", study->methods, "Comma-separated: iso,virtual,linearized,reprojection,none")->capture_default_str();
  st->add_option("--trials", study->trials, "Trials per scenario and method (respiration phase 2*pi*k/trials)")->capture_default_str();
  CLI::Option* study_duration = st->add_option(
      "--duration", study->duration, "Simulated time in s, finite and > 0, at least one time step of every scenario (default: each scenario's)");
  st->add_option("--jobs", study->jobs, "Parallel runs, >= 1, or 0 for the number of cores (default 0)");
  st->add_option("--backend", study->backend, "Compliance backend: cpu|vulkan|auto|checked")->capture_default_str();
  st->add_option("--workers", study->workers,
                 "Parallel runs in worker processes (they share nothing) or in threads of this process; processes need "
                 "--backend cpu")
      ->capture_default_str();
  st->add_option("--out", study->out, "Output folder")->capture_default_str();
  st->add_option("--factor-update", study->factor_update, "sync|async|ahead for every run (default: each scenario's)");
  st->add_flag("--no-plots", study->no_plots, "Do not call the plotting script");
  add_control_options(*st, study->latency_steps, study->gain, study->no_predictor);
  st->add_flag("--replica{full}", study->replica,
               "Run each trial's controller in a replica of the world (--replica=small: the needle and the tissues only)");
  st->add_option("--python", study->python, "The python3 (with matplotlib) that draws the figures")->capture_default_str();
  st->add_flag("--view", study->view,
               "Trial 0 of every method writes VTU frames, and the study draws <scenario>_view.png: them side by side in 3D");
  st->add_option("--sweep", study->sweep,
                 "FIELD=v1,v2,...: every scenario once per value of that scenario field (e.g. "
                 "control.model.stiffness_scale=0.5,1,2; names get '~<key>=<value>')");
  st->add_flag("--no-priority", study->no_priority,
               "One weighted least squares over all objectives (the paper's controller) in every run, instead of control.priority");
  st->add_option("--end-steps", study->end_steps, "Steps at the end of each run for the end-of-insertion timing (Table I)")
      ->capture_default_str();
  st->add_option("--alignment-mm", study->alignment_mm, "Data collection starts when the tip is this close to the target (mm)")
      ->capture_default_str();
  st->callback([study, study_duration] {
    check_duration_option(study_duration, study->duration);
    host::StudyOptions options;
    for (const auto& s : study->scenarios) options.scenarios.emplace_back(s);
    options.methods.clear();
    std::stringstream list(study->methods);
    for (std::string m; std::getline(list, m, ',');) options.methods.push_back(host::control_method_from_string(m, "--methods"));
    options.trials = study->trials;
    options.duration = study->duration;
    options.jobs = study->jobs;
    options.backend = study->backend;
    options.workers = host::study_workers_from_string(study->workers, "--workers");
    if (!study->factor_update.empty())
      options.factor_update = host::factor_update_mode_from_string(study->factor_update, "--factor-update");
    options.out_dir = study->out;
    options.plots = !study->no_plots;
    options.view = study->view;
    options.python = study->python;
    options.no_priority = study->no_priority;
    if (study->latency_steps) options.latency_steps = *study->latency_steps;
    if (study->gain) options.gain = *study->gain;
    if (study->no_predictor) options.predictor = false;
    if (!study->replica.empty()) options.replica = host::replica_scope_from_string(study->replica, "--replica");
    if (!study->sweep.empty()) options.sweep = host::parse_sweep(study->sweep, "--sweep");
    options.end_steps = study->end_steps;
    options.alignment_mm = study->alignment_mm;
    const auto start = std::chrono::steady_clock::now();
    options.on_progress = [start](int done, int total) {
      const double elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
      std::fprintf(stderr, "%s[study] %d/%d runs done, ETA %.0f s%s", isatty(fileno(stderr)) ? "\r" : "", done, total,
                   elapsed / done * (total - done), isatty(fileno(stderr)) && done < total ? "" : "\n");
    };
    // SIGINT/SIGTERM/SIGHUP: no new run starts, the runs in flight end after their step; no study
    // summary is written, and the process ends by the signal (exit status 128 + n).
    const StopOnSignals signals;
    options.stop = StopOnSignals::flag();
    const host::StudySummary s = host::run_study(options);
    if (s.interrupted()) {
      std::fprintf(stderr, "isoneedle: study interrupted after %d of %d runs; no summary written, the runs are in %s/runs\n",
                   s.runs_done.value_or(0), s.runs.value_or(0), study->out.c_str());
      return;
    }
    for (const host::ScenarioSummary& sc : s.scenarios)
      for (const host::MethodSummary& m : sc.methods)
        fmt::print("{:<20} {:<13} final distance {:.3f} mm, mean in window {:.3f} mm, final angle {:.4f} rad, "
                   "final stress {:.1f} Pa, end step MM/Inv/FE {:.2f}/{:.3f}/{:.3f} ms\n",
                   sc.name, m.method, m.final_distance_mm.mean, m.window_mean_distance_mm.mean, m.final_angle_rad.mean,
                   m.final_mean_von_mises_Pa.mean, m.step_ms_end_p50.mm, m.step_ms_end_p50.inv, m.step_ms_end_p50.fe);
    fmt::print("results and figures written to {}\n", study->out);
  });

}

/// `isoneedle export-system SCENARIO --step K`: the matrices of one step (host::export_system).
void add_export_command(CLI::App& app) {
  struct ExportArgs {
    std::string scenario, out = "out/system";
    int step = 1;
  };
  auto exp = std::make_shared<ExportArgs>();
  CLI::App* ex = app.add_subcommand("export-system", "Write A, H, delta, W, lambda of one step as Matrix Market");
  ex->add_option("scenario", exp->scenario, "Scenario file")->required();
  ex->add_option("--step", exp->step, "Step number, from 1 to the scenario's step count (duration / time_step)")->capture_default_str();
  ex->add_option("--out", exp->out, "Output folder")->capture_default_str();
  ex->callback([exp] {
    const host::Scenario scenario = host::load_scenario(exp->scenario);
    const int steps = host::run_step_count(scenario);
    if (exp->step < 1 || exp->step > steps)  // before the meshes load (export_system checks it too)
      throw InputError("--step", fmt::format("expected a step number from 1 to {} (the scenario's {} s at {} s per step), got {}",
                                             steps, scenario.duration, scenario.integration.time_step, exp->step));
    host::InsertionSimulation simulation(scenario);
    const nlohmann::json index = host::export_system(simulation, exp->step, exp->out);
    fmt::print("step {}: {} constraint rows; matrices and index.json written to {}\n", exp->step,
               index["constraints"].get<long long>(), exp->out);
  });
}

}  // namespace

void add_run_commands(CLI::App& app) {
  add_run_command(app);
  add_study_command(app);
  add_export_command(app);
}

}  // namespace isoneedle::cli
