// A 50 Hz control loop embedding the isoneedle direct simulation (docs/api.md).
// Usage: embed [scenario.jsonc] [periods]
// Each 20 ms period: read the needle state, command the end effector with a proportional
// controller that pushes the needle along its axis until the scenario's insertion depth, step.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <exception>
#include <string>

#include "isoneedle/core/error.hpp"
#include "isoneedle/host/insertion_simulation.hpp"
#include "isoneedle/host/scenario.hpp"

int main(int argc, char** argv) {
  using namespace isoneedle;
  try {
    const host::Scenario scenario = host::load_scenario(argc > 1 ? argv[1] : EMBED_DEFAULT_SCENARIO);
    const double period = scenario.integration.time_step;  // s (0.02: 50 Hz)
    const int periods = argc > 2 ? std::stoi(argv[2]) : static_cast<int>(scenario.duration / period);
    host::InsertionSimulation sim(scenario);  // CPU compliance backend

    const Vec3 axis = scenario.needle.direction.normalized();  // insertion axis, base -> tip
    const double depth = scenario.robot.insertion_depth;       // m of end-effector travel
    const double gain = 2.0;                                   // 1/s, proportional gain
    const double max_speed = 2.0 * scenario.robot.insertion_speed;  // m/s
    auto tip_of = [&] { const auto& x = sim.needle().state().positions; return Vec3(x.row(x.rows() - 1)); };
    const Vec3 base0 = sim.needle().state().positions.row(0), tip0 = tip_of();

    for (int k = 0; k < periods; ++k) {
      // 1. Measure: the end effector holds the needle base (node 0); the tip is the last node.
      const Vec3 base = sim.needle().state().positions.row(0);
      const double travelled = (base - base0).dot(axis);
      // 2. Control: v = gain * (depth - travelled), saturated; command this period's increment.
      const double speed = std::clamp(gain * (depth - travelled), 0.0, max_speed);
      sim.command_end_effector(speed * period * axis, Vec3::Zero());
      // 3. Step the simulation (a real program would then wait for the next 20 ms tick).
      const auto t0 = std::chrono::steady_clock::now();
      const host::StepReport& r = sim.step();
      const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
      std::printf("t=%6.2f s  depth=%6.2f mm  tip-target=%7.2f mm  rows=%3d  solver=%s  step=%6.2f ms\n", r.time,
                  1e3 * travelled, 1e3 * r.tip_target_distance, static_cast<int>(r.constraint_count),
                  std::string(to_string(r.solution.status)).c_str(), ms);
    }
    const double advance = (tip_of() - tip0).dot(axis);
    std::printf("tip advanced %.2f mm in %d periods\n", 1e3 * advance, periods);
    return advance > 1e-3 ? 0 : 1;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "embed: %s\n", e.what());
    return 2;
  }
}
