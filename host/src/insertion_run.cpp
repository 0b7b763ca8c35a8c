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

namespace isoneedle::host {
namespace {

double percentile(std::vector<double> v, double p) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  return v[static_cast<std::size_t>(std::clamp(p * static_cast<double>(v.size() - 1), 0.0, double(v.size() - 1)))];
}

}  // namespace

void write_matrix_market(const std::filesystem::path& file, const SparseMatrix& matrix) {
  std::ofstream out = detail::open_output_file(file);
  out << "%%MatrixMarket matrix coordinate real general\n";
  out << matrix.rows() << ' ' << matrix.cols() << ' ' << matrix.nonZeros() << '\n';
  for (Index j = 0; j < matrix.outerSize(); ++j)
    for (SparseMatrix::InnerIterator it(matrix, j); it; ++it)
      out << fmt::format("{} {} {:.17g}\n", it.row() + 1, it.col() + 1, it.value());
}

void write_matrix_market(const std::filesystem::path& file, const MatrixX& matrix) {
  std::ofstream out = detail::open_output_file(file);
  out << "%%MatrixMarket matrix array real general\n";
  out << matrix.rows() << ' ' << matrix.cols() << '\n';
  for (Index j = 0; j < matrix.cols(); ++j)
    for (Index i = 0; i < matrix.rows(); ++i) out << fmt::format("{:.17g}\n", matrix(i, j));
}

nlohmann::json run_insertion(InsertionSimulation& simulation, const RunOptions& options) {
  detail::create_output_folder(options.out_dir);
  const Scenario& scenario = simulation.scenario();
  const double duration = options.duration > 0 ? options.duration : scenario.duration;
  const int steps = static_cast<int>(std::lround(duration / scenario.integration.time_step));
  std::ofstream csv = detail::open_output_file(options.out_dir / "steps.csv");
  csv << "time_s,tip_x_m,tip_y_m,tip_z_m,distance_mm,angle_rad,mean_von_mises_Pa,constraints,solver_iterations,"
         "solver_status,contact_force_N,free_motion_ms,collision_ms,compliance_ms,solve_ms,correction_ms,total_ms,"
         "inverse_ms,command_dx_m,command_dy_m,command_dz_m,command_rx_rad,command_ry_rad,command_rz_rad,command_saturated,"
         "factor_age,cg_iterations\n";

  const bool frames = options.write_frames || scenario.output.vtu;
  std::vector<std::unique_ptr<VtuSeries>> tissue_frames;
  std::unique_ptr<VtuSeries> needle_frames, coupling_frames, skin_frames;
  if (frames) {
    for (std::size_t i = 0; i < simulation.tissue_count(); ++i)
      tissue_frames.push_back(std::make_unique<VtuSeries>(options.out_dir / "vtu", scenario.tissues[i].name));
    needle_frames = std::make_unique<VtuSeries>(options.out_dir / "vtu", "needle");
    coupling_frames = std::make_unique<VtuSeries>(options.out_dir / "vtu", "constraint_points");
    if (simulation.skin()) skin_frames = std::make_unique<VtuSeries>(options.out_dir / "vtu", "skin");
  }

  nlohmann::json events = nlohmann::json::array();
  std::vector<double> totals;
  double distance_sum = 0;
  int degraded = 0, max_constraints = 0, max_factor_age = 0, factor_degraded = 0;
  long cg_iterations = 0;
  for (int k = 0; k < steps; ++k) {
    const StepReport& r = options.step ? options.step() : simulation.step();
    const PhaseTimes& t = r.times;
    csv << fmt::format("{:.4f},{:.9e},{:.9e},{:.9e},{:.6f},{:.6f},{:.6e},{},{},{},{:.6f},{:.3f},{:.3f},{:.3f},{:.3f},{:.3f},{:.3f},{:.3f},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:d},{},{}\n",
                       r.time, r.tip.x(), r.tip.y(), r.tip.z(), 1e3 * r.tip_target_distance, r.tip_angle,
                       r.mean_von_mises, r.constraint_count, r.solution.iterations, to_string(r.solution.status), r.contact_force,
                       t.free_motion, t.collision, t.compliance, t.solve, t.correction, t.total(), t.inverse, r.command[0],
                       r.command[1], r.command[2], r.command[3], r.command[4], r.command[5], r.command_saturated ? 1 : 0,
                       r.factor_age, r.cg_iterations);
    for (const auto& e : r.events) events.push_back({{"time_s", r.time}, {"step", r.step}, {"event", e}});
    totals.push_back(t.total());
    distance_sum += r.tip_target_distance;
    degraded += r.constraint_count > 0 && r.solution.degraded();
    max_constraints = std::max<int>(max_constraints, static_cast<int>(r.constraint_count));
    max_factor_age = std::max(max_factor_age, r.factor_age);
    cg_iterations += r.cg_iterations;
    factor_degraded += r.factor_degraded;
    const bool frame_now = frames && (k % std::max(1, scenario.output.frames_every) == 0 || k + 1 == steps);
    if (frame_now) {
      for (std::size_t i = 0; i < simulation.tissue_count(); ++i) {
        const Mesh& mesh = simulation.tissue_mesh(i);
        tissue_frames[i]->add_frame(r.time, tissue_piece(mesh.vertices, simulation.tissue(i).state().positions,
                                                         mesh.tetrahedra, simulation.tissue_von_mises(i)));
      }
      needle_frames->add_frame(r.time, needle_piece(simulation.needle().state().positions, simulation.needle().state().orientations));
      coupling_frames->add_frame(r.time, point_cloud_piece(simulation.coupling_points()));
      if (skin_frames) {
        VtuPiece skin;
        skin.points = simulation.skin()->state().positions;
        skin.triangles = simulation.skin_mesh()->triangles;
        skin.point_data.emplace_back("displacement", MatrixX(skin.points - simulation.skin_mesh()->vertices));
        skin_frames->add_frame(r.time, skin);
      }
    }
    if (options.on_step) options.on_step(r, steps);
  }
  const StepReport& last = simulation.last_report();
  nlohmann::json summary = {
      {"scenario", scenario.name},
      {"steps", steps},
      {"time_step_s", scenario.integration.time_step},
      {"backend", simulation.backend_name()},
      {"final",
       {{"tip_m", {last.tip.x(), last.tip.y(), last.tip.z()}},
        {"distance_mm", 1e3 * last.tip_target_distance},
        {"angle_rad", last.tip_angle},
        {"mean_von_mises_Pa", last.mean_von_mises},
        {"constraints", last.constraint_count},
        {"insertion_depth_mm", 1e3 * last.insertion_depth}}},
      {"mean_distance_mm", steps ? 1e3 * distance_sum / steps : 0.0},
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
  std::ofstream(options.out_dir / "summary.json") << summary.dump(2) << '\n';
  return summary;
}

nlohmann::json export_system(InsertionSimulation& simulation, int step, const std::filesystem::path& out_dir) {
  if (step < 1) throw InputError("--step", "expected a step number >= 1");
  detail::create_output_folder(out_dir);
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
    write_matrix_market(out_dir / ("A_" + name + ".mtx"), system.A[o]);
    write_matrix_market(out_dir / ("H_" + name + ".mtx"), system.H[o]);
    objects.push_back({{"name", name}, {"A", "A_" + name + ".mtx"}, {"H", "H_" + name + ".mtx"}, {"dofs", system.A[o].rows()}});
  }
  index["objects"] = objects;
  write_matrix_market(out_dir / "delta.mtx", MatrixX(system.delta));
  write_matrix_market(out_dir / "W.mtx", system.W);
  write_matrix_market(out_dir / "lambda.mtx", MatrixX(system.lambda));
  std::ofstream(out_dir / "index.json") << index.dump(2) << '\n';
  return index;
}

}  // namespace isoneedle::host
