#include "isoneedle/host/results.hpp"

#include <fmt/format.h>

#include <iterator>

namespace isoneedle::host {

StepRecord StepRecord::from(const StepReport& r) {
  const PhaseTimes& t = r.times;
  StepRecord s;
  s.time_s = r.time;
  s.tip_x_m = r.tip.x(), s.tip_y_m = r.tip.y(), s.tip_z_m = r.tip.z();
  s.distance_mm = 1e3 * r.tip_target_distance;
  s.angle_rad = r.tip_angle;
  s.mean_von_mises_Pa = r.mean_von_mises;
  s.constraints = r.constraint_count;
  s.solver_iterations = r.solution.iterations;
  s.solver_status = to_string(r.solution.status);
  s.contact_force_N = r.contact_force;
  s.free_motion_ms = t.free_motion, s.collision_ms = t.collision, s.compliance_ms = t.compliance;
  s.solve_ms = t.solve, s.correction_ms = t.correction, s.total_ms = t.total(), s.inverse_ms = t.inverse;
  s.command_dx_m = r.command[0], s.command_dy_m = r.command[1], s.command_dz_m = r.command[2];
  s.command_rx_rad = r.command[3], s.command_ry_rad = r.command[4], s.command_rz_rad = r.command[5];
  s.command_saturated = r.command_saturated;
  s.factor_age = r.factor_age;
  s.cg_iterations = r.cg_iterations;
  s.rcm_mm = 1e3 * r.rcm_distance;
  return s;
}

std::string steps_csv_header() {
  std::string line;
  for_each_field<StepRecord>([&](const auto& f) {
    if (!line.empty()) line += ',';
    line += f.name;
  });
  return line + '\n';
}

std::string steps_csv_row(const StepRecord& record) {
  fmt::memory_buffer row;
  bool first = true;
  for_each_field<StepRecord>([&](const auto& f) {
    if (!first) row.push_back(',');
    first = false;
    fmt::format_to(std::back_inserter(row), fmt::runtime(f.format), record.*(f.member));
  });
  row.push_back('\n');
  return fmt::to_string(row);
}

}  // namespace isoneedle::host
