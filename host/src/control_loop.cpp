#include "isoneedle/host/control_loop.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <string>

#include "isoneedle/core/error.hpp"
#include "isoneedle/host/backend_factory.hpp"

namespace isoneedle::host {
namespace {

using Clock = std::chrono::steady_clock;

std::string format_vec(const Vec3& v) {
  return "(" + std::to_string(v.x()) + ", " + std::to_string(v.y()) + ", " + std::to_string(v.z()) + ")";
}

Scenario with_method(Scenario scenario, ControlMethod method) {
  scenario.control.method = method;
  return scenario;
}

/// Nearest-rank percentile of the first `n` values of `v` (reordered), p in (0, 100].
double percentile(std::vector<double>& v, std::size_t n, double p) {
  const auto rank = static_cast<std::size_t>(std::ceil(p / 100.0 * static_cast<double>(n)));
  const std::size_t k = std::clamp<std::size_t>(rank, 1, n) - 1;
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k), v.begin() + static_cast<std::ptrdiff_t>(n));
  return v[k];
}

void check_options(const ControlLoopOptions& o, const Scenario& scenario) {
  const std::string where = "control loop options";
  if (!(o.deadline_ms > 0) || std::isnan(o.deadline_ms))
    throw InputError(where, "deadline_ms must be > 0 (ms), got " + std::to_string(o.deadline_ms));
  if (o.timing_window == 0) throw InputError(where, "timing_window must be > 0 (updates)");
  if (!(o.quaternion_tolerance >= 0) || !std::isfinite(o.quaternion_tolerance))
    throw InputError(where, "quaternion_tolerance must be finite and >= 0");
  const Workspace& w = o.workspace;
  if (!(w.max_distance > 0)) throw InputError(where, "workspace.max_distance must be > 0 (m)");
  if (w.box_min.hasNaN() || w.box_max.hasNaN() || !(w.box_min.array() <= w.box_max.array()).all())
    throw InputError(where, "workspace box must satisfy box_min <= box_max componentwise (m), got min " +
                                format_vec(w.box_min) + ", max " + format_vec(w.box_max));
  if (o.method != ControlMethod::none && (!scenario.trajectory || scenario.trajectory->points.size() < 2))
    throw InputError(where, std::string("method '") + to_string(o.method) +
                                "' steers to a planned trajectory: the scenario has none (trajectory.points, >= 2)");
}

}  // namespace

ControlLoop::ControlLoop(const std::filesystem::path& scenario_file, const ControlLoopOptions& options)
    : ControlLoop(load_scenario(scenario_file), options) {}

ControlLoop::ControlLoop(const Scenario& scenario, const ControlLoopOptions& options) : m_options(options) {
  check_options(m_options, scenario);
  const std::string backend = m_options.backend;
  make_compliance_backend(backend);  // rejects an unknown or unusable backend before reading meshes
  m_simulation = std::make_unique<InsertionSimulation>(
      with_method(scenario, m_options.method),
      [backend](const std::string&) { return make_compliance_backend(backend); });
  const EndEffectorPose start = m_simulation->end_effector_pose();
  m_initial_position = start.position;
  const Workspace& w = m_options.workspace;
  if (!(start.position.array() >= w.box_min.array()).all() || !(start.position.array() <= w.box_max.array()).all())
    throw InputError("control loop options", "the initial end-effector position " + format_vec(start.position) +
                                                 " m is outside the workspace box");
  m_output.command = start;
  m_output.tip = m_simulation->needle().state().positions.bottomRows<1>().transpose();
  m_times.assign(m_options.timing_window, 0.0);
  m_sorted.assign(m_options.timing_window, 0.0);
}

ControlLoop::~ControlLoop() = default;

const StepReport& ControlLoop::last_report() const { return m_simulation->last_report(); }

void ControlLoop::validate(const Measurement& m) const {
  if (!std::isfinite(m.time)) throw InputError("measurement.time", "must be finite (s)");
  if (m_has_time && !(m.time > m_last_time))
    throw InputError("measurement.time", "must increase from one update to the next: got " + std::to_string(m.time) +
                                             " s after " + std::to_string(m_last_time) + " s");
  if (m.end_effector) {
    const EndEffectorPose& p = *m.end_effector;
    if (!p.position.allFinite()) throw InputError("measurement.end_effector.position", "must be finite (m)");
    if (!p.orientation.coeffs().allFinite())
      throw InputError("measurement.end_effector.orientation", "quaternion must be finite");
    const double norm = p.orientation.norm();
    if (std::abs(norm - 1.0) > m_options.quaternion_tolerance)
      throw InputError("measurement.end_effector.orientation",
                       "quaternion must be unit (|‖q‖ − 1| ≤ " + std::to_string(m_options.quaternion_tolerance) +
                           "), got ‖q‖ = " + std::to_string(norm));
    const Workspace& w = m_options.workspace;
    const double distance = (p.position - m_initial_position).norm();
    if (distance > w.max_distance)
      throw InputError("measurement.end_effector.position",
                       "outside the workspace: " + std::to_string(distance) + " m from the initial end-effector position " +
                           format_vec(m_initial_position) + ", at most " + std::to_string(w.max_distance) + " m allowed");
    if (!(p.position.array() >= w.box_min.array()).all() || !(p.position.array() <= w.box_max.array()).all())
      throw InputError("measurement.end_effector.position", "outside the workspace box: " + format_vec(p.position) +
                                                                " m not in [" + format_vec(w.box_min) + ", " +
                                                                format_vec(w.box_max) + "]");
  }
  if (m.target && !m.target->allFinite()) throw InputError("measurement.target", "must be finite (m)");
  const auto& trajectory = m_simulation->scenario().trajectory;
  if (m.target && trajectory && (*m.target - trajectory->points.front()).norm() < 1e-6)
    throw InputError("measurement.target", "must be at least 1e-6 m from the trajectory's entry point " +
                                               format_vec(trajectory->points.front()) + " (the path runs from it to the target)");
}

const ControlOutput& ControlLoop::update(const Measurement& m) {
  const auto t0 = Clock::now();
  validate(m);  // throws with nothing changed
  if (m.end_effector) {
    EndEffectorPose measured = *m.end_effector;
    measured.orientation.normalize();  // within tolerance: make it exactly unit for the simulation
    m_simulation->set_end_effector_pose(measured);
  }
  if (m.target) m_simulation->set_measured_target(*m.target);
  const StepReport& r = m_simulation->step(m_options.record_system ? &m_system : nullptr);
  m_has_time = true;
  m_last_time = m.time;

  ControlOutput& out = m_output;
  out.step = r.step;
  out.time = r.time;
  out.measurement_time = m.time;
  out.command = m_simulation->end_effector_pose();
  out.increment = r.command;
  out.tip = r.tip;
  out.target = r.target;
  out.tip_target_distance = (out.target - out.tip).norm();
  out.tip_angle = r.tip_angle;
  out.solver_status = r.solution.status;
  out.solver_iterations = r.solution.iterations;
  out.solver_residual = r.solution.residual;
  out.constraint_count = r.constraint_count;
  out.degraded.solver = r.solution.degraded();
  out.degraded.regularized = r.solution.regularized;
  out.degraded.command_saturated = r.command_saturated;
  out.times = r.times;
  out.update_ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
  out.degraded.deadline_overrun = out.update_ms > m_options.deadline_ms;
  record_time(out.update_ms);
  return out;
}

void ControlLoop::record_time(double ms) {
  m_times[m_next] = ms;
  m_next = (m_next + 1) % m_times.size();
  ++m_steps;
  m_max_ms = std::max(m_max_ms, ms);
  if (ms > m_options.deadline_ms) ++m_overruns;
}

TimingStatistics ControlLoop::timing() const {
  TimingStatistics t;
  t.steps = m_steps;
  t.window = std::min(m_steps, m_times.size());
  t.max_ms = m_max_ms;
  t.overruns = m_overruns;
  t.deadline_ms = m_options.deadline_ms;
  if (t.window == 0) return t;
  // The window holds the last `window` entries of the ring buffer (all of it once full).
  std::copy(m_times.begin(), m_times.begin() + static_cast<std::ptrdiff_t>(t.window), m_sorted.begin());
  double sum = 0;
  for (std::size_t i = 0; i < t.window; ++i) sum += m_sorted[i];
  t.mean_ms = sum / static_cast<double>(t.window);
  t.p50_ms = percentile(m_sorted, t.window, 50.0);
  t.p99_ms = percentile(m_sorted, t.window, 99.0);
  return t;
}

}  // namespace isoneedle::host
