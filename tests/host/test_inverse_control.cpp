// Inverse control inside the step (paper Algorithm 1): iso vs reprojection vs virtual Jacobians,
// a closed loop on a static target, saturation at the robot's rate limits.
#include <gtest/gtest.h>

#include <cmath>

#include "isoneedle/host/insertion_simulation.hpp"
#include "support/insertion_scenarios.hpp"

namespace isoneedle::host {
namespace {

using test::block_scenario;
using test::scratch_dir;

/// The block scenario with a controller: the target is 12 mm deep on the axis, off-centre so the
/// angles are not at their non-differentiable zero, carried by the gel.
Scenario controlled(const std::string& name, ControlMethod method, double lateral = 0.6e-3) {
  Scenario s = block_scenario(scratch_dir(name));
  s.control.method = method;
  s.trajectory->points = {Vec3(0, 0, 0), Vec3(lateral, 0, -0.012)};
  s.trajectory->target_speed = 0;
  s.trajectory->target_tissue = "gel";
  return s;
}

TEST(InverseControl, IsolatedObjectivesGiveTheReprojectionJacobian) {
  // x_iso = x_free,O + W_O λ is exact: the paper's method and [16]'s full correction over all DOFs
  // must give the same Jacobian to rounding, on the same state (every step of a closed loop,
  // before and after puncture, with contact, tip and shaft rows).
  Scenario s = controlled("jacobian", ControlMethod::iso);
  s.control.cross_check = ControlMethod::reprojection;
  InsertionSimulation sim(s);
  int compared = 0;
  for (int k = 0; k < 60; ++k) {
    const StepReport& r = sim.step();
    ASSERT_EQ(r.objective_jacobian.rows(), 8);
    const MatrixX& iso = r.objective_jacobian;
    const MatrixX& full = r.cross_check_jacobian;
    ASSERT_GT(full.norm(), 0);
    EXPECT_LT((iso - full).norm(), 1e-9 * full.norm()) << "step " << r.step << " with " << r.constraint_count << " rows";
    compared += r.constraint_count > 2;
  }
  EXPECT_GT(compared, 20) << "the comparison must include steps with tissue constraints";
}

TEST(InverseControl, VirtualObjectivesDifferOnlyByTheirLinearization) {
  Scenario s = controlled("virtual", ControlMethod::iso);
  s.control.cross_check = ControlMethod::virtual_rows;
  InsertionSimulation sim(s);
  double angle_difference = 0;
  for (int k = 0; k < 60; ++k) {
    const StepReport& r = sim.step();
    const MatrixX& Ja = r.objective_jacobian;
    const MatrixX& Jb = r.cross_check_jacobian;
    // e_p is linear in the positions: equal to rounding.
    EXPECT_LT((Ja.topRows(3) - Jb.topRows(3)).norm(), 1e-9 * Ja.topRows(3).norm()) << "step " << r.step;
    angle_difference = std::max(angle_difference, (Ja.middleRows(3, 2) - Jb.middleRows(3, 2)).norm() /
                                                      Ja.middleRows(3, 2).norm());
  }
  // The angles are linearized by [15]: their Jacobian carries the linearization error.
  EXPECT_GT(angle_difference, 1e-6);
}

TEST(InverseControl, ClosedLoopReachesAStaticTargetWithinHalfAMillimetre) {
  Scenario s = controlled("closed_loop", ControlMethod::iso);
  InsertionSimulation sim(s);
  double first = -1;
  const double h = s.integration.time_step;
  for (int k = 0; k < 100; ++k) {
    const StepReport& r = sim.step();
    if (first < 0) first = r.tip_target_distance;
    ASSERT_TRUE(r.command.allFinite()) << "step " << r.step;
    EXPECT_LE(r.command.head<3>().norm(), s.robot.max_linear_speed * h * (1 + 1e-12));
    EXPECT_LE(r.command.tail<3>().norm(), s.robot.max_angular_speed * h * (1 + 1e-12));
  }
  EXPECT_TRUE(sim.tissue_punctured(0));
  EXPECT_GT(first, 0.01);
  EXPECT_LT(sim.last_report().tip_target_distance, 0.5e-3);
}

TEST(InverseControl, AnUnreachableTargetSaturatesWithoutNaN) {
  Scenario s = controlled("unreachable", ControlMethod::iso);
  s.trajectory->points = {Vec3(0, 0, 0), Vec3(0.5, 0.0, -0.3)};  // half a metre away, outside the block
  s.trajectory->target_tissue.clear();
  InsertionSimulation sim(s);
  int saturated = 0;
  for (int k = 0; k < 30; ++k) {
    const StepReport& r = sim.step();
    ASSERT_TRUE(r.command.allFinite() && r.objectives.allFinite()) << "step " << r.step;
    EXPECT_LE(r.command.head<3>().norm(), s.robot.max_linear_speed * s.integration.time_step * (1 + 1e-12));
    saturated += r.command_saturated;
  }
  EXPECT_GT(saturated, 25) << "the command should sit at the rate limit and say so";
}

}  // namespace
}  // namespace isoneedle::host
