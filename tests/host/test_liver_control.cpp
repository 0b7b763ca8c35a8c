// Closed-loop control in the breathing liver under the skin (scenarios/liver_straight.jsonc with the
// controller switched on in code): iso and reprojection give the same Jacobian once the needle is
// in the liver, and the direct/inverse replica steers it like the in-step controller.
#include <gtest/gtest.h>

#include <cstdio>
#include <filesystem>

#include "isoneedle/host/direct_inverse.hpp"
#include "isoneedle/host/insertion_simulation.hpp"
#include "isoneedle/host/scenario.hpp"

namespace isoneedle::host {
namespace {

namespace fs = std::filesystem;

/// liver_straight.jsonc (liver_1000 under the skin patch, 12 mm respiration, target 62 mm deep in
/// the liver, carried by it) with a controller switched on in code; the tip starts 5 mm above the
/// skin and, the command saturated at 50 mm/s, reaches the liver after ~19 steps.
Scenario liver_controlled(ControlMethod method) {
  Scenario s = load_scenario(fs::path(ISONEEDLE_SOURCE_DIR) / "scenarios" / "liver_straight.jsonc");
  s.control.method = method;
  s.output.vtu = false;
  return s;
}

TEST(LiverControl, IsoAndReprojectionJacobiansAgreeInTheBreathingLiver) {
  Scenario s = liver_controlled(ControlMethod::iso);
  s.control.cross_check = ControlMethod::reprojection;
  InsertionSimulation sim(s);
  int in_liver = 0, compared = 0;
  for (int k = 0; k < 80 && in_liver < 6; ++k) {
    const StepReport& r = sim.step();
    ASSERT_EQ(r.objective_jacobian.rows(), 8);
    ASSERT_TRUE(r.objective_jacobian.allFinite() && r.command.allFinite()) << "step " << r.step;
    const MatrixX& iso = r.objective_jacobian;
    const MatrixX& full = r.cross_check_jacobian;
    ASSERT_GT(full.norm(), 0);
    const double rel = (iso - full).norm() / full.norm();
    EXPECT_LT(rel, 1e-9) << "step " << r.step << " with " << r.constraint_count << " rows";
    ++compared;
    if (sim.tissue_punctured(0) && r.tip_rows > 0) {
      ++in_liver;
      std::printf("step %d: tip in the liver, %lld rows (%d shaft, %d skin), |J_iso - J_repr|/|J| = %.2e, tip-target %.2f mm\n",
                  r.step, static_cast<long long>(r.constraint_count), r.shaft_rows, r.skin_rows, rel,
                  1e3 * r.tip_target_distance);
    }
  }
  EXPECT_TRUE(sim.skin_punctured());
  EXPECT_GE(in_liver, 6) << "the needle must reach the liver within the steps compared (" << compared << ")";
}

TEST(LiverControl, EachMethodSteersTheReplicaIntoTheBreathingLiver) {
  // The direct simulation (the world, with respiration) steps with the command that its replica
  // computes, for each of the three methods.
  for (ControlMethod method : {ControlMethod::iso, ControlMethod::virtual_rows, ControlMethod::reprojection}) {
    const Scenario s = liver_controlled(method);
    DirectInverseSimulation replica(s);
    const double h = s.integration.time_step;
    double first = -1;
    for (int k = 0; k < 22; ++k) {
      const StepReport& r = replica.step();
      if (first < 0) first = r.tip_target_distance;
      ASSERT_TRUE(r.command.allFinite() && r.objectives.allFinite()) << to_string(method) << " step " << r.step;
      EXPECT_LE(r.command.head<3>().norm(), s.robot.max_linear_speed * h * (1 + 1e-12));
      EXPECT_LE(r.command.tail<3>().norm(), s.robot.max_angular_speed * h * (1 + 1e-12));
    }
    const StepReport& last = replica.last_report();
    EXPECT_TRUE(replica.direct().skin_punctured()) << to_string(method);
    EXPECT_TRUE(replica.direct().tissue_punctured(0)) << to_string(method);
    EXPECT_LT(last.tip_target_distance, first - 0.015) << to_string(method) << ": the tip must approach the target";
    std::printf("%s: tip-target %.2f mm -> %.2f mm in %d steps\n", to_string(method), 1e3 * first,
                1e3 * last.tip_target_distance, last.step);
  }
}

}  // namespace
}  // namespace isoneedle::host
