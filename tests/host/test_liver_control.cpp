// Closed-loop control in the breathing liver under the skin (scenarios/liver_straight.jsonc with the
// controller switched on in code): iso and reprojection give the same Jacobian once the needle is
// in the liver, and the direct/inverse replica steers it like the in-step controller.
#include <gtest/gtest.h>

#include <cstdio>
#include <filesystem>

#include <Eigen/LU>

#include "isoneedle/core/collision/polyline.hpp"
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

/// The tetrahedron of `mesh` holding `p` (by brute force, independent of the simulation's
/// locator) and p's barycentric coordinates in it.
std::pair<Index, Eigen::Vector4d> brute_force_locate(const Mesh& mesh, const Vec3& p) {
  for (Index e = 0; e < mesh.tetrahedra.rows(); ++e) {
    Mat3 D;
    const Vec3 a = mesh.vertices.row(mesh.tetrahedra(e, 0)).transpose();
    for (int c = 0; c < 3; ++c) D.col(c) = mesh.vertices.row(mesh.tetrahedra(e, c + 1)).transpose() - a;
    const Vec3 b = D.inverse() * (p - a);
    if (b.minCoeff() >= -1e-12 && b.sum() <= 1 + 1e-12) return {e, Eigen::Vector4d(1 - b.sum(), b[0], b[1], b[2])};
  }
  return {-1, Eigen::Vector4d::Zero()};
}

TEST(LiverControl, TheMovingPathIsPinnedAtTheEntryAndAtTheBreathingTumour) {
  // Respiration moves the liver, and the tumour in it, by up to 12 mm; the planned path must keep
  // passing through the fixed entry point on the skin and through the tumour's current position,
  // and the target must sit on it at the arc fraction it has reached.
  Scenario s = liver_controlled(ControlMethod::iso);
  s.trajectory->target_speed = 0.0045;  // the target moving along the path (liver_500.jsonc's speed)
  InsertionSimulation sim(s);
  const TrajectorySpec& tr = *s.trajectory;
  const auto [tet, bary] = brute_force_locate(sim.tissue_mesh(0), tr.points.back());
  ASSERT_GE(tet, 0) << "the planned end must lie in the liver";
  const double length = (tr.points.back() - tr.points.front()).norm();
  double moved = 0;
  for (int k = 0; k < 100; ++k) {
    const StepReport& r = sim.step();
    const Positions& x = sim.tissue(0).state().positions;
    Vec3 tumour = Vec3::Zero();
    for (int c = 0; c < 4; ++c) tumour += bary[c] * x.row(sim.tissue_mesh(0).tetrahedra(tet, c)).transpose();
    moved = std::max(moved, (tumour - tr.points.back()).norm());
    const Positions path = sim.current_path();
    ASSERT_EQ(path.rows(), static_cast<Index>(tr.points.size()));
    EXPECT_LT((path.row(0).transpose() - tr.points.front()).norm(), 1e-9) << "step " << r.step;
    EXPECT_LT((path.row(path.rows() - 1).transpose() - tumour).norm(), 1e-9) << "step " << r.step;
    const double f = tr.target_speed > 0 ? std::min(1.0, tr.target_speed * r.time / length) : 1.0;
    EXPECT_LT((r.target - (tr.points.front() + f * (tumour - tr.points.front()))).norm(), 1e-9) << "step " << r.step;
  }
  EXPECT_GT(moved, 3e-3) << "respiration must have moved the tumour for the test to mean anything";
}

TEST(LiverControl, EachMethodSteersTheReplicaIntoTheBreathingLiver) {
  // The direct simulation (the world, with respiration) steps with the command that its replica
  // computes, for each method.
  for (ControlMethod method : {ControlMethod::iso, ControlMethod::virtual_rows, ControlMethod::linearized,
                               ControlMethod::reprojection}) {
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
    // Independent references: the robot can close at most v_max h per step, and an open-loop push
    // at the scenario's insertion speed would close 5 mm/s × 0.44 s = 2.2 mm; the controller must use
    // at least 80 % of the rate limit, and keep the tip on the breathing path (entry → tumour, as
    // the world has it now) to within 0.5 mm.
    const double steps = 22, max_close = steps * s.robot.max_linear_speed * h;
    EXPECT_GT(first - last.tip_target_distance, 0.8 * max_close) << to_string(method);
    const Positions path = replica.direct().current_path();
    const double off_path = closest_point_on_polyline(path, last.tip).distance;
    EXPECT_LT(off_path, 0.5e-3) << to_string(method) << ": the tip left the path";
    std::printf("%s: tip-target %.2f mm -> %.2f mm in %d steps (at most %.1f mm), %.3f mm off the path\n", to_string(method),
                1e3 * first, 1e3 * last.tip_target_distance, last.step, 1e3 * max_close, 1e3 * off_path);
  }
}

}  // namespace
}  // namespace isoneedle::host
