#include "isoneedle/host/insertion_run.hpp"

#include <fmt/format.h>
#include <fmt/os.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>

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

nlohmann::json run_insertion(InsertionSimulation& simulation, const RunOptions& options) {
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
  csv << "time_s,tip_x_m,tip_y_m,tip_z_m,distance_mm,angle_rad,mean_von_mises_Pa,constraints,solver_iterations,"
         "solver_status,contact_force_N,free_motion_ms,collision_ms,compliance_ms,solve_ms,correction_ms,total_ms,"
         "inverse_ms,command_dx_m,command_dy_m,command_dz_m,command_rx_rad,command_ry_rad,command_rz_rad,command_saturated,"
         "factor_age,cg_iterations,rcm_mm\n";

  std::unique_ptr<detail::RunFrames> run_frames;
  if (frames) run_frames = std::make_unique<detail::RunFrames>(simulation, options.out_dir / "vtu");

  nlohmann::json events = nlohmann::json::array();
  std::vector<double> totals;
  double distance_sum = 0;
  int degraded = 0, max_constraints = 0, max_factor_age = 0, factor_degraded = 0;
  long cg_iterations = 0;
  int done = steps;  // steps made (fewer when stopped)
  for (int k = 0; k < steps; ++k) {
    const StepReport& r = options.step ? options.step() : simulation.step();
    const PhaseTimes& t = r.times;
    csv << fmt::format("{:.4f},{:.9e},{:.9e},{:.9e},{:.6f},{:.6f},{:.6e},{},{},{},{:.6f},{:.3f},{:.3f},{:.3f},{:.3f},{:.3f},{:.3f},{:.3f},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:d},{},{},{:.6f}\n",
                       r.time, r.tip.x(), r.tip.y(), r.tip.z(), 1e3 * r.tip_target_distance, r.tip_angle,
                       r.mean_von_mises, r.constraint_count, r.solution.iterations, to_string(r.solution.status), r.contact_force,
                       t.free_motion, t.collision, t.compliance, t.solve, t.correction, t.total(), t.inverse, r.command[0],
                       r.command[1], r.command[2], r.command[3], r.command[4], r.command[5], r.command_saturated ? 1 : 0,
                       r.factor_age, r.cg_iterations, 1e3 * r.rcm_distance);
    detail::check_output_file(csv, csv_path);  // a full disk stops the run at once, not at its end
    for (const auto& e : r.events) events.push_back({{"time_s", r.time}, {"step", r.step}, {"event", e.text()}});
    totals.push_back(t.total());
    distance_sum += r.tip_target_distance;
    degraded += r.constraint_count > 0 && r.solution.degraded();
    max_constraints = std::max<int>(max_constraints, static_cast<int>(r.constraint_count));
    max_factor_age = std::max(max_factor_age, r.factor_age);
    cg_iterations += r.cg_iterations;
    factor_degraded += r.factor_degraded;
    const bool frame_now = frames && (k % std::max(1, scenario.output.frames_every) == 0 || k + 1 == steps);
    if (frame_now) run_frames->add(simulation, r);
    if (options.on_step) options.on_step(r, steps);
    if (options.stop && options.stop->load()) {
      done = k + 1;
      break;
    }
  }
  detail::close_output_file(csv, csv_path);
  const StepReport& last = simulation.last_report();
  auto number_or_null = [](double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(nullptr); };
  nlohmann::json summary = {
      {"scenario", scenario.name},
      {"status", done < steps ? "interrupted" : "complete"},
      {"steps", done},
      {"planned_steps", steps},
      {"time_step_s", scenario.integration.time_step},
      {"backend", simulation.backend_name()},
      {"final",
       {{"tip_m", {last.tip.x(), last.tip.y(), last.tip.z()}},
        {"distance_mm", 1e3 * last.tip_target_distance},
        {"angle_rad", last.tip_angle},
        {"rcm_mm", 1e3 * last.rcm_distance},
        {"mean_von_mises_Pa", last.mean_von_mises},
        {"mean_von_mises_net_Pa", number_or_null(last.mean_von_mises_net)},
        {"mean_von_mises_reference_Pa", number_or_null(last.mean_von_mises_reference)},
        {"constraints", last.constraint_count},
        {"insertion_depth_mm", 1e3 * last.insertion_depth}}},
      {"mean_distance_mm", done ? 1e3 * distance_sum / done : 0.0},
      {"max_constraints", max_constraints},
      {"degraded_solves", degraded},
      {"step_ms", {{"p50", percentile(totals, 0.5)}, {"p99", percentile(totals, 0.99)}, {"max", percentile(totals, 1.0)}}},
      {"factor_update",
       {{"mode", to_string(scenario.factor_update.mode)},
        {"lag", scenario.factor_update.lag},
        {"max_factor_age", max_factor_age},
        {"cg_iterations", cg_iterations},
        {"degraded_steps", factor_degraded}}},
      {"skin_punctured", simulation.skin_punctured()},
      {"events", events},
  };
  if (options.backends) {
    nlohmann::json backends = nlohmann::json::array();
    const auto precision = [](const PrecisionReport& p) {
      return nlohmann::json{{"max_absolute", p.max_absolute}, {"max_relative", p.max_relative}};
    };
    for (const BackendSet::Report& b : options.backends->reports()) {
      nlohmann::json entry = {{"object", b.object}, {"backend", b.backend}};
      if (b.W) entry["W"] = precision(*b.W);
      if (b.W_O) entry["W_O"] = precision(*b.W_O);
      if (!b.fallback.empty()) entry["fallback"] = b.fallback;
      backends.push_back(entry);
    }
    summary["backends"] = backends;
  }
  detail::write_file_atomically(summary_path, summary.dump(2) + '\n');  // last: it marks a complete run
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
