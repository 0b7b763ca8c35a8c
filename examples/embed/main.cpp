// A 50 Hz robot control loop embedding isoneedle's inverse controller (docs/api.md, "Control loop").
// Usage: embed [scenario.jsonc] [periods] [method: iso|virtual|linearized|reprojection] [factor update: async|sync]
// Without arguments: the shipped quickstart scenario (4 s, 200 periods: contact at once, the gel
// punctured at 0.76 s, a curved path), a few seconds of wall time.
//
// The factor update defaults to `async` (docs/factorization.md): the tissue's refactorization runs
// beside the loop, off its critical path; its accuracy against `sync` is in docs/BENCHMARKS.md
// ("Accuracy guard").
//
// Each 20 ms period: the simulated robot reports its measured end-effector (EE) pose, the solver
// computes the pose to command (isolated objective constraints, paper Algorithm 1), and the command
// goes to the robot, which reaches it only through its own rate limits and a transport latency —
// so the next measurement differs from the command, and the loop is closed on the measurement.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <deque>
#include <exception>
#include <string>

#include "isoneedle/core/error.hpp"
#include "isoneedle/host/control_loop.hpp"
#include "isoneedle/host/scenario.hpp"

namespace {

using isoneedle::Quat;
using isoneedle::Vec3;
using isoneedle::host::EndEffectorPose;

/// A robot arm as the controller sees it: commands arrive `latency` periods late, and the arm moves
/// towards the latest one at most `max_speed` (m/s) and `max_angular_speed` (rad/s).
class SimulatedRobot {
public:
  SimulatedRobot(const EndEffectorPose& start, int latency, double max_speed, double max_angular_speed)
      : m_pose(start), m_goal(start), m_latency(latency), m_speed(max_speed), m_angular_speed(max_angular_speed) {}

  void send(const EndEffectorPose& command) { m_in_flight.push_back(command); }

  /// Advances the arm by one period of `dt` seconds.
  void advance(double dt) {
    while (static_cast<int>(m_in_flight.size()) > m_latency) {
      m_goal = m_in_flight.front();
      m_in_flight.pop_front();
    }
    const Vec3 d = m_goal.position - m_pose.position;
    const double step = std::min(d.norm(), m_speed * dt);
    if (step > 0) m_pose.position += step * d.normalized();
    const double angle = m_pose.orientation.angularDistance(m_goal.orientation);
    const double turn = std::min(angle, m_angular_speed * dt);
    if (angle > 0) m_pose.orientation = m_pose.orientation.slerp(turn / angle, m_goal.orientation).normalized();
  }

  const EndEffectorPose& measured() const { return m_pose; }

private:
  EndEffectorPose m_pose, m_goal;
  std::deque<EndEffectorPose> m_in_flight;
  int m_latency;
  double m_speed, m_angular_speed;
};

}  // namespace

int main(int argc, char** argv) {
  using namespace isoneedle;
  try {
    host::Scenario scenario = host::load_scenario(argc > 1 ? argv[1] : EMBED_DEFAULT_SCENARIO);
    scenario.factor_update.mode = host::factor_update_mode_from_string(argc > 4 ? argv[4] : "async", "factor update");
    const double period = scenario.integration.time_step;  // s (0.02: 50 Hz)
    const int periods = argc > 2 ? std::stoi(argv[2]) : static_cast<int>(scenario.duration / period);

    host::ControlLoopOptions options;
    options.backend = "cpu";
    options.method = host::control_method_from_string(argc > 3 ? argv[3] : "iso", "method");
    options.deadline_ms = 1e3 * period;  // the control period
    options.workspace.max_distance = 0.15;  // m around the initial EE position
    host::ControlLoop loop(scenario, options);
    std::printf("factor update: %s\n", host::to_string(scenario.factor_update.mode));

    // The arm: one period of latency, 80 % of the speed the solver plans with.
    SimulatedRobot robot(loop.last_output().command, 1, 0.8 * scenario.robot.max_linear_speed,
                         0.8 * scenario.robot.max_angular_speed);
    const Vec3 axis = scenario.needle.direction.normalized();
    const Vec3 tip0 = loop.last_output().tip;
    double first_error = -1;
    int unsafe = 0, late_after_first_second = 0;
    for (int k = 0; k < periods; ++k) {
      host::Measurement m;  // 1. measure
      m.time = (k + 1) * period;
      m.end_effector = robot.measured();
      const host::ControlOutput& out = loop.update(m);  // 2. solve: the pose to command
      robot.send(out.command);                          // 3. command the robot
      robot.advance(period);                            // (a real program waits for the next tick)
      if (first_error < 0) first_error = out.tip_target_distance;
      unsafe += out.degraded.unsafe();  // numerics not to be trusted: a real program holds the robot
      late_after_first_second += out.degraded.late() && out.time > 1.0;
      if (k % 10 == 0 || k + 1 == periods)
        std::printf("t=%6.2f s  tip-target=%7.2f mm  angle=%6.3f rad  rows=%3d  solver=%s%s  update=%6.2f ms\n",
                    out.time, 1e3 * out.tip_target_distance, out.tip_angle, static_cast<int>(out.constraint_count),
                    std::string(to_string(out.solver_status)).c_str(),
                    out.degraded.unsafe() ? " (unsafe)" : out.degraded.late() ? " (late)" : "",
                    out.update_ms);
    }
    const host::ControlOutput& last = loop.last_output();
    const host::TimingStatistics t = loop.timing();
    std::printf("update time p50 %.2f ms, p99 %.2f ms, max %.2f ms; %zu of %zu over the %.0f ms deadline (%d after the "
                "first second); %d unsafe\n",
                t.p50_ms, t.p99_ms, t.max_ms, t.overruns, t.steps, t.deadline_ms, late_after_first_second, unsafe);
    std::printf("tip-target error %.2f mm -> %.2f mm\n", 1e3 * first_error, 1e3 * last.tip_target_distance);
    const double advance = (last.tip - tip0).dot(axis);
    std::printf("tip advanced %.2f mm in %d periods\n", 1e3 * advance, periods);
    return advance > 1e-3 && std::isfinite(last.tip_target_distance) ? 0 : 1;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "embed: %s\n", e.what());
    return 2;
  }
}
