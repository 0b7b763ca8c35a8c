#include "isoneedle/host/insertion_run.hpp"

#include <fmt/format.h>
#include <fmt/os.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>

#include "isoneedle/core/error.hpp"
#include "isoneedle/host/vtu_series.hpp"
#include "output_files.hpp"
#include "run_frames.hpp"

namespace isoneedle::host {
namespace {

double percentile(std::vector<double> v, double p) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  return v[static_cast<std::size_t>(std::clamp(p * static_cast<double>(v.size() - 1), 0.0, double(v.size() - 1)))];
}

std::string printable(const std::string& name) {
  std::string out;
  for (const char c : name) {
    const auto u = static_cast<unsigned char>(c);
    if (u < 0x20 || u == 0x7f || c == '\\')
      out += fmt::format("\\x{:02x}", u);
    else
      out += c;
  }
  return out;
}

}  // namespace

int run_step_count(const Scenario& scenario, double duration, const std::string& option) {
  const std::string file = scenario.source.empty() ? scenario.name : scenario.source.string();
  const double time_step = scenario.integration.time_step;
  if (!std::isfinite(time_step) || !(time_step > 0))
    throw InputError(file + ":/time_step", fmt::format("expected a finite time step > 0 s, got {}", time_step));
  const bool explicit_duration = !(duration < 0) || std::isinf(duration);  // NaN and -∞ count as given (and are rejected)
  if (!explicit_duration) duration = scenario.duration;
  const std::string where = explicit_duration ? option : file + ":/duration";
  if (!std::isfinite(duration) || !(duration > 0))
    throw InputError(where, fmt::format("expected a finite duration > 0 s{}, got {}",
                                        explicit_duration ? " (or < 0 for the scenario's)" : "", duration));
  const double steps = duration / time_step;
  if (!(steps < max_run_steps + 0.5))
    throw InputError(where, fmt::format("the duration {} s is {:.0f} time steps of {} s, more than the limit of {} steps per run",
                                        duration, steps, time_step, max_run_steps));
  const long count = std::lround(steps);
  if (count < 1)
    throw InputError(where, fmt::format("the duration {} s is shorter than one time step {} s: the run would make no step",
                                        duration, time_step));
  return static_cast<int>(count);
}

void check_output_name(const std::string& name, const std::string& where) {
  const bool control = std::any_of(name.begin(), name.end(), [](char c) {
    const auto u = static_cast<unsigned char>(c);
    return u < 0x20 || u == 0x7f;
  });
  if (name.empty() || name == "." || name == ".." || name.size() > 200 || control ||
      name.find_first_of("/\\") != std::string::npos)
    throw InputError(where, fmt::format("expected a name usable as an output file or folder name (non-empty, at most 200 "
                                        "bytes, no '/', '\\' or control characters, not '.' or '..'), got '{}'",
                                        printable(name)));
}

std::filesystem::path output_path_inside(const std::filesystem::path& root, const std::filesystem::path& relative) {
  // Lexically, from absolute paths (so that "." and "" roots compare too); a trailing '/' ignored.
  auto normal = [](const std::filesystem::path& p) {
    std::filesystem::path n = std::filesystem::absolute(p).lexically_normal();
    if (!n.has_filename() && n != n.root_path()) n = n.parent_path();
    return n;
  };
  const std::filesystem::path base = normal(root.empty() ? std::filesystem::path(".") : root);
  const std::filesystem::path full = normal((root.empty() ? std::filesystem::path(".") : root) / relative);
  const auto [b, f] = std::mismatch(base.begin(), base.end(), full.begin(), full.end());
  if (relative.is_absolute() || b != base.end() || f == full.end())
    throw InputError((root / relative).lexically_normal().string(),
                     fmt::format("the output path is not inside the output folder {}", root.string()));
  return (root / relative).lexically_normal();
}

void write_matrix_market(const std::filesystem::path& file, const SparseMatrix& matrix) {
  std::ofstream out = detail::open_output_file(file);
  out << "%%MatrixMarket matrix coordinate real general\n";
  out << matrix.rows() << ' ' << matrix.cols() << ' ' << matrix.nonZeros() << '\n';
  for (Index j = 0; j < matrix.outerSize(); ++j)
    for (SparseMatrix::InnerIterator it(matrix, j); it; ++it)
      out << fmt::format("{} {} {:.17g}\n", it.row() + 1, it.col() + 1, it.value());
  detail::close_output_file(out, file);
}

void write_matrix_market(const std::filesystem::path& file, const MatrixX& matrix) {
  std::ofstream out = detail::open_output_file(file);
  out << "%%MatrixMarket matrix array real general\n";
  out << matrix.rows() << ' ' << matrix.cols() << '\n';
  for (Index j = 0; j < matrix.cols(); ++j)
    for (Index i = 0; i < matrix.rows(); ++i) out << fmt::format("{:.17g}\n", matrix(i, j));
  detail::close_output_file(out, file);
}

namespace {

/// What the summary adds up over the steps.
struct RunTally {
  std::vector<RunEvent> events;
  std::vector<double> totals;  ///< total_ms per step
  double distance_sum = 0;     ///< m
  int degraded = 0, max_constraints = 0, max_factor_age = 0, factor_degraded = 0;
  long cg_iterations = 0;

  void add(const StepReport& r) {
    for (const auto& e : r.events) events.push_back({r.time, r.step, e.text()});
    totals.push_back(r.times.total());
    distance_sum += r.tip_target_distance;
    degraded += r.constraint_count > 0 && r.solution.degraded();
    max_constraints = std::max<int>(max_constraints, static_cast<int>(r.constraint_count));
    max_factor_age = std::max(max_factor_age, r.factor_age);
    cg_iterations += r.cg_iterations;
    factor_degraded += r.factor_degraded;
  }
};

std::optional<double> finite_or_none(double v) { return std::isfinite(v) ? std::optional<double>(v) : std::nullopt; }

FinalState final_state(const StepReport& last) {
  FinalState f;
  f.tip_m = {last.tip.x(), last.tip.y(), last.tip.z()};
  f.distance_mm = 1e3 * last.tip_target_distance;
  f.angle_rad = last.tip_angle;
  f.rcm_mm = 1e3 * last.rcm_distance;
  f.mean_von_mises_Pa = last.mean_von_mises;
  f.mean_von_mises_net_Pa = finite_or_none(last.mean_von_mises_net);
  f.mean_von_mises_reference_Pa = finite_or_none(last.mean_von_mises_reference);
  f.constraints = last.constraint_count;
  f.insertion_depth_mm = 1e3 * last.insertion_depth;
  return f;
}

std::vector<BackendSummary> backend_summaries(const BackendSet& set) {
  std::vector<BackendSummary> out;
  const auto precision = [](const std::optional<PrecisionReport>& p) {
    return p ? std::optional<BackendPrecision>(BackendPrecision{p->max_absolute, p->max_relative}) : std::nullopt;
  };
  for (const BackendSet::Report& b : set.reports()) out.push_back({b.object, b.backend, precision(b.W), precision(b.W_O), b.fallback});
  return out;
}

RunSummary make_summary(const InsertionSimulation& simulation, const RunTally& tally, int done, int steps, const BackendSet* backends) {
  const Scenario& scenario = simulation.scenario();
  RunSummary s;
  s.scenario = scenario.name;
  s.status = done < steps ? "interrupted" : "complete";
  s.steps = done;
  s.planned_steps = steps;
  s.time_step_s = scenario.integration.time_step;
  s.backend = simulation.backend_name();
  s.final = final_state(simulation.last_report());
  s.mean_distance_mm = done ? 1e3 * tally.distance_sum / done : 0.0;
  s.max_constraints = tally.max_constraints;
  s.degraded_solves = tally.degraded;
  s.step_ms = {percentile(tally.totals, 0.5), percentile(tally.totals, 0.99), percentile(tally.totals, 1.0)};
  s.factor_update = {to_string(scenario.factor_update.mode), scenario.factor_update.lag, tally.max_factor_age,
                     tally.cg_iterations, tally.factor_degraded};
  s.skin_punctured = simulation.skin_punctured();
  s.events = tally.events;
  if (backends) s.backends = backend_summaries(*backends);
  return s;
}

}  // namespace

RunSummary run_insertion(InsertionSimulation& simulation, const RunOptions& options) {
  const Scenario& scenario = simulation.scenario();
  const int steps = run_step_count(scenario, options.duration);
  const bool frames = options.write_frames || scenario.output.vtu;
  if (frames)
    for (std::size_t i = 0; i < simulation.tissue_count(); ++i)
      check_output_name(scenario.tissues[i].name,
                        fmt::format("{}:/tissues/{}/name", scenario.source.empty() ? scenario.name : scenario.source.string(), i));
  detail::create_output_folder(options.out_dir);
  detail::claim_output_folder(options.out_dir, "run");
  const std::filesystem::path summary_path = options.out_dir / "summary.json";
  detail::remove_stale_output(summary_path);
  detail::remove_stale_frames(options.out_dir / "vtu");
  const std::filesystem::path csv_path = options.out_dir / "steps.csv";
  std::ofstream csv = detail::open_output_file(csv_path);
  csv << steps_csv_header();
  std::optional<detail::RunFrames> run_frames;
  if (frames) run_frames.emplace(simulation, options.out_dir / "vtu");
  RunTally tally;
  int done = steps;  // steps made (fewer when stopped)
  for (int k = 0; k < steps; ++k) {
    const StepReport& r = options.step ? options.step() : simulation.step();
    csv << steps_csv_row(StepRecord::from(r));
    detail::check_output_file(csv, csv_path);  // a full disk stops the run at once, not at its end
    tally.add(r);
    if (frames && (k % std::max(1, scenario.output.frames_every) == 0 || k + 1 == steps)) run_frames->add(simulation, r);
    if (options.on_step) options.on_step(r, steps);
    if (options.stop && options.stop->load()) {
      done = k + 1;
      break;
    }
  }
  detail::close_output_file(csv, csv_path);
  RunSummary summary = make_summary(simulation, tally, done, steps, options.backends);
  // Last: it marks a complete run.
  detail::write_file_atomically(summary_path, nlohmann::json(summary).dump(2) + '\n');
  return summary;
}

nlohmann::json export_system(InsertionSimulation& simulation, int step, const std::filesystem::path& out_dir) {
  const int steps = run_step_count(simulation.scenario());
  if (step < 1 || step > steps)
    throw InputError("--step", fmt::format("expected a step number from 1 to {} (the scenario's {} s at {} s per step), got {}",
                                           steps, simulation.scenario().duration, simulation.scenario().integration.time_step, step));
  detail::create_output_folder(out_dir);
  const std::filesystem::path index_path = out_dir / "index.json";
  detail::remove_stale_output(index_path);
  StepSystem system;
  while (simulation.step_count() < step - 1) simulation.step();
  simulation.step(&system);
  nlohmann::json index = {
      {"step", step},
      {"time_s", simulation.time()},
      {"conventions", "W = sum_n H_n A_n^-1 H_n^T; W lambda = delta; dx_n = dx_free_n + A_n^-1 H_n^T lambda; "
                      "lambda in N; H columns of prescribed DOFs removed"},
      {"delta", "delta.mtx"},
      {"W", "W.mtx"},
      {"lambda", "lambda.mtx"},
      {"constraints", system.delta.size()},
  };
  nlohmann::json objects = nlohmann::json::array();
  for (std::size_t o = 0; o < system.object_names.size(); ++o) {
    const std::string& name = system.object_names[o];
    check_output_name(name, fmt::format("object {} of the step system", o));
    write_matrix_market(output_path_inside(out_dir, "A_" + name + ".mtx"), system.A[o]);
    write_matrix_market(output_path_inside(out_dir, "H_" + name + ".mtx"), system.H[o]);
    objects.push_back({{"name", name}, {"A", "A_" + name + ".mtx"}, {"H", "H_" + name + ".mtx"}, {"dofs", system.A[o].rows()}});
  }
  index["objects"] = objects;
  write_matrix_market(out_dir / "delta.mtx", MatrixX(system.delta));
  write_matrix_market(out_dir / "W.mtx", system.W);
  write_matrix_market(out_dir / "lambda.mtx", MatrixX(system.lambda));
  detail::write_file_atomically(index_path, index.dump(2) + '\n');
  return index;
}

}  // namespace isoneedle::host
