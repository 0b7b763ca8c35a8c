// Objective functions of the inverse control (paper eq. (6)–(7)): hand-made configurations with
// known values, an independent brute-force RCM projection, rigid-motion invariance, the analytic
// linearization against finite differences, and linearized vs exact evaluation (virtual method [15]).
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <limits>
#include <random>

#include "isoneedle/core/error.hpp"
#include "isoneedle/core/objectives.hpp"
#include "support/seeded.hpp"

namespace isoneedle {
namespace {

constexpr double kPi = 3.14159265358979323846;

Vec3 random_vec(std::mt19937& rng, double scale = 1.0) {
  std::uniform_real_distribution<double> u(-scale, scale);
  return {u(rng), u(rng), u(rng)};
}

/// Inputs read from a needle polyline (base first) as the simulation provides them.
ObjectiveInputs from_needle(const Positions& nodes, const Vec3& target, const Vec3& tangent, const Vec3& entry) {
  ObjectiveInputs in;
  needle_objective_inputs(nodes, target, tangent, entry, in);
  return in;
}

Positions straight_needle(const Vec3& base, const Vec3& dir, double length, int segments) {
  Positions p(segments + 1, 3);
  for (int k = 0; k <= segments; ++k) p.row(k) = (base + dir.normalized() * length * k / segments).transpose();
  return p;
}

/// A generic bent needle: a circular arc of radius R in a random plane, then randomly rotated.
Positions bent_needle(std::mt19937& rng, int segments = 10) {
  std::uniform_real_distribution<double> u(0.0, 1.0);
  const double R = 0.15 + 0.2 * u(rng), length = 0.1;
  Positions p(segments + 1, 3);
  for (int k = 0; k <= segments; ++k) {
    const double phi = length / R * k / segments;
    p.row(k) << R * (1 - std::cos(phi)), 0.0, R * std::sin(phi);
    p.row(k) += 1e-3 * random_vec(rng).transpose();  // not exactly planar
  }
  const Mat3 rot = Quat::UnitRandom().toRotationMatrix();  // Eigen's RNG; seeded below
  return (p * rot.transpose()).rowwise() + random_vec(rng, 0.05).transpose();
}

/// A generic state: bent needle, target near the tip, tangent near the tip direction, entry point
/// near the shaft (projection strictly inside a segment).
ObjectiveInputs generic_inputs(std::mt19937& rng) {
  std::srand(static_cast<unsigned>(rng()));
  for (;;) {  // rejection: keep both angles away from the cone at 0 (curvature ~ 1/θ there)
    const Positions nodes = bent_needle(rng);
    const Vec3 tip = nodes.row(nodes.rows() - 1).transpose();
    const Vec3 t = (tip - nodes.row(nodes.rows() - 2).transpose()).normalized();
    const Vec3 mid = 0.5 * (nodes.row(3) + nodes.row(4)).transpose();
    ObjectiveInputs in = from_needle(nodes, tip + random_vec(rng, 0.005), (t + random_vec(rng, 0.3)).normalized(),
                                     mid + random_vec(rng, 0.003));
    const VectorX angles = evaluate_objectives(in, ObjectiveSet{false, true, true, false});
    if (angles.minCoeff() > 0.03) return in;
  }
}

/// Brute-force closest point on the polyline by dense sampling + local golden-free refinement:
/// independent of closest_point_on_polyline.
Vec3 brute_force_projection(const Positions& nodes, const Vec3& p) {
  Vec3 best = nodes.row(0).transpose();
  double best_d = (best - p).norm();
  for (Index k = 0; k + 1 < nodes.rows(); ++k) {
    const Vec3 a = nodes.row(k).transpose(), b = nodes.row(k + 1).transpose();
    double lo = 0.0, hi = 1.0;
    for (int it = 0; it < 200; ++it) {  // ternary search on the convex distance along the segment
      const double m1 = lo + (hi - lo) / 3, m2 = hi - (hi - lo) / 3;
      if ((a + m1 * (b - a) - p).norm() < (a + m2 * (b - a) - p).norm()) hi = m2;
      else lo = m1;
    }
    const Vec3 q = a + 0.5 * (lo + hi) * (b - a);
    if ((q - p).norm() < best_d) best_d = (q - p).norm(), best = q;
  }
  return best;
}

TEST(Objectives, NamesAndCounts) {
  ObjectiveSet all;
  EXPECT_EQ(objective_count(all), 8);
  EXPECT_EQ(objective_names(all), (std::vector<std::string>{"e_x", "e_y", "e_z", "theta_1", "theta_2", "e_rcm_x",
                                                            "e_rcm_y", "e_rcm_z"}));
  ObjectiveSet s;
  s.signed_angles = true;
  s.rcm = false;
  EXPECT_EQ(objective_count(s), 7);
  EXPECT_EQ(objective_names(s),
            (std::vector<std::string>{"e_x", "e_y", "e_z", "theta_1_u", "theta_1_v", "theta_2_u", "theta_2_v"}));
  using G = ObjectiveGroup;
  EXPECT_EQ(objective_groups(s), (std::vector<G>{G::position, G::position, G::position, G::tip_angle, G::tip_angle,
                                                 G::base_angle, G::base_angle}));
  EXPECT_EQ(objective_groups(all), (std::vector<G>{G::position, G::position, G::position, G::tip_angle, G::base_angle,
                                                   G::rcm, G::rcm, G::rcm}));
  ObjectiveSet none{false, false, false, false};
  EXPECT_EQ(objective_count(none), 0);
  EXPECT_TRUE(objective_names(none).empty());
}

TEST(Objectives, StraightNeedleOnTrajectoryGivesZeros) {
  const Vec3 dir = Vec3(0.2, -0.3, 1.0).normalized();
  const Vec3 base(0.01, 0.02, -0.03);
  const Positions nodes = straight_needle(base, dir, 0.12, 12);
  const ObjectiveInputs in = from_needle(nodes, base + 0.12 * dir, dir, base + 0.047 * dir);
  for (bool signed_angles : {false, true}) {
    ObjectiveSet set;
    set.signed_angles = signed_angles;
    const VectorX e = evaluate_objectives(in, set);
    ASSERT_EQ(e.size(), objective_count(set));
    EXPECT_LT(e.cwiseAbs().maxCoeff(), 1e-15) << e.transpose();
  }
}

TEST(Objectives, PositionErrorIsTargetMinusTip) {
  const Positions nodes = straight_needle(Vec3::Zero(), Vec3::UnitZ(), 0.1, 5);
  const ObjectiveInputs in = from_needle(nodes, Vec3(0.003, -0.002, 0.104), Vec3::UnitZ(), Vec3(0, 0, 0.02));
  const VectorX e = evaluate_objectives(in, ObjectiveSet{true, false, false, false});
  ASSERT_EQ(e.size(), 3);
  EXPECT_DOUBLE_EQ(e[0], 0.003);
  EXPECT_DOUBLE_EQ(e[1], -0.002);
  EXPECT_NEAR(e[2], 0.004, 1e-16);
}

TEST(Objectives, KnownAngles) {
  // Tip direction at 0.3 rad from the tangent, base direction at 0.7 rad from base→entry.
  ObjectiveInputs in;
  in.tip_previous = Vec3(1, 2, 3);
  in.tip = in.tip_previous + 0.01 * Vec3(std::sin(0.3), 0, std::cos(0.3));
  in.target_tangent = 5.0 * Vec3::UnitZ();  // normalised inside
  in.base = Vec3(0.1, 0.0, 0.0);
  in.base_next = in.base + 0.02 * Vec3::UnitX();
  in.entry_point = in.base + 0.05 * Vec3(std::cos(0.7), std::sin(0.7), 0.0);
  const VectorX e = evaluate_objectives(in, ObjectiveSet{false, true, true, false});
  ASSERT_EQ(e.size(), 2);
  EXPECT_NEAR(e[0], 0.3, 1e-14);
  EXPECT_NEAR(e[1], 0.7, 1e-14);

  // Tiny angle: the atan2 form keeps full relative accuracy where acos(1 − ε) would not.
  in.tip_previous = Vec3::Zero();  // exact difference tip − tip_previous
  in.tip = Vec3(1e-9, 0, 1.0);
  const VectorX small = evaluate_objectives(in, ObjectiveSet{false, true, false, false});
  EXPECT_NEAR(small[0], 1e-9, 1e-20);
  EXPECT_EQ(std::acos(Vec3(1e-9, 0, 1.0).normalized().dot(Vec3::UnitZ())), 0.0);  // acos loses it entirely

  // Signed components: norm equals the unsigned angle, sign flips with the deviation.
  ObjectiveSet s{false, true, false, false};
  s.signed_angles = true;
  in.tip = in.tip_previous + 0.01 * Vec3(std::sin(0.3), 0, std::cos(0.3));
  const VectorX plus = evaluate_objectives(in, s);
  in.tip = in.tip_previous + 0.01 * Vec3(-std::sin(0.3), 0, std::cos(0.3));
  const VectorX minus = evaluate_objectives(in, s);
  EXPECT_NEAR(plus.norm(), 0.3, 1e-14);
  EXPECT_NEAR((plus + minus).norm(), 0.0, 1e-13);
}

TEST(Objectives, SignedAnglesAreSmoothAtAlignment) {
  // Unsigned θ is a cone at 0: the central difference across alignment is 0 although the one-sided
  // slope is 1. The signed components have slope ±1 from both sides.
  ObjectiveInputs in;
  in.tip_previous = Vec3::Zero();
  in.target_tangent = Vec3::UnitZ();
  const double h = 1e-4;
  auto at = [&](double x, bool signed_angles) {
    in.tip = Vec3(x, 0.0, 0.01);
    ObjectiveSet s{false, true, false, false};
    s.signed_angles = signed_angles;
    return evaluate_objectives(in, s);
  };
  const double slope = 1.0 / 0.01;  // dθ/dx at alignment
  EXPECT_NEAR((at(h, false)[0] - at(-h, false)[0]) / (2 * h), 0.0, 1e-12);
  EXPECT_NEAR((at(h, false)[0] - at(0.0, false)[0]) / h, slope, 1e-3 * slope);
  const VectorX cd = (at(h, true) - at(-h, true)) / (2 * h);
  EXPECT_NEAR(cd.norm(), slope, 1e-3 * slope);
}

TEST(Objectives, RcmOfBentPolylineByHand) {
  Positions nodes(3, 3);
  nodes << 0, 0, 0, 0, 0, 0.1, 0.05, 0, 0.15;
  ObjectiveInputs in = from_needle(nodes, Vec3(0.05, 0, 0.15), Vec3(1, 0, 1).normalized(), Vec3(0.02, 0.01, 0.05));
  const ObjectiveSet rcm_only{false, false, false, true};
  VectorX e = evaluate_objectives(in, rcm_only);
  EXPECT_NEAR((e - Vec3(0.02, 0.01, 0.0)).norm(), 0.0, 1e-16);
  in.entry_point = Vec3(-0.01, 0, 0.12);  // closer to the second segment than to the bend node
  e = evaluate_objectives(in, rcm_only);
  EXPECT_NEAR((e - Vec3(-0.015, 0.0, 0.015)).norm(), 0.0, 1e-15) << e.transpose();
}

TEST(Objectives, RcmMatchesBruteForceProjection) {
  SEEDED_RNG(rng);
  for (int trial = 0; trial < 20; ++trial) {
    ObjectiveInputs in = generic_inputs(rng);
    in.entry_point += random_vec(rng, 0.03);  // anywhere around, including beyond the ends
    const VectorX e = evaluate_objectives(in, ObjectiveSet{false, false, false, true});
    const Vec3 ref = in.entry_point - brute_force_projection(in.needle_nodes, in.entry_point);
    EXPECT_NEAR(e.norm(), ref.norm(), 1e-12);
    EXPECT_LT((e - ref).norm(), 1e-6) << "trial " << trial;  // ternary search resolution along segments
  }
}

TEST(Objectives, RcmFollowsTissuePoint) {
  const Positions nodes = straight_needle(Vec3::Zero(), Vec3::UnitZ(), 0.1, 5);
  ObjectiveInputs in = from_needle(nodes, Vec3(0, 0, 0.1), Vec3::UnitZ(), Vec3(0, 0, 0.03));
  ObjectiveSet s{false, false, true, true};
  s.rcm_follows_tissue = true;
  EXPECT_THROW(evaluate_objectives(in, s), InputError);
  in.entry_tissue_point = Vec3(0.002, 0.0, 0.03);
  const VectorX e = evaluate_objectives(in, s);
  EXPECT_NEAR(e[0], std::atan2(0.002, 0.03), 1e-15);  // θ₂ uses the same point
  EXPECT_NEAR((e.tail<3>() - Vec3(0.002, 0, 0)).norm(), 0.0, 1e-16);
  s.rcm_follows_tissue = false;
  EXPECT_LT(evaluate_objectives(in, s).cwiseAbs().maxCoeff(), 1e-16);  // initial entry point is on the shaft
}

TEST(Objectives, RigidMotionInvariance) {
  SEEDED_RNG(rng);
  for (int trial = 0; trial < 10; ++trial) {
    const ObjectiveInputs in = generic_inputs(rng);
    const Mat3 R = Quat::UnitRandom().toRotationMatrix();
    const Vec3 t = random_vec(rng, 0.5);
    auto move = [&](const Vec3& x) -> Vec3 { return R * x + t; };
    ObjectiveInputs out = in;
    out.tip = move(in.tip), out.tip_previous = move(in.tip_previous);
    out.base = move(in.base), out.base_next = move(in.base_next);
    out.target = move(in.target), out.entry_point = move(in.entry_point);
    out.target_tangent = R * in.target_tangent;
    out.needle_nodes = (in.needle_nodes * R.transpose()).rowwise() + t.transpose();
    const ObjectiveSet set;
    const VectorX a = evaluate_objectives(in, set), b = evaluate_objectives(out, set);
    EXPECT_LT((b.head<3>() - R * a.head<3>()).norm(), 1e-14);  // e_p rotates
    EXPECT_NEAR(b[3], a[3], 1e-12);                              // θ₁
    EXPECT_NEAR(b[4], a[4], 1e-12);                              // θ₂
    EXPECT_LT((b.tail<3>() - R * a.tail<3>()).norm(), 1e-14);  // e_rcm rotates
    EXPECT_GT(a[3], 1e-3);  // the configuration is not trivial
    ObjectiveSet s;
    s.signed_angles = true;
    const VectorX sa = evaluate_objectives(in, s), sb = evaluate_objectives(out, s);
    EXPECT_NEAR(sb.segment<2>(3).norm(), sa.segment<2>(3).norm(), 1e-12);  // axes are world-bound, norms are not
    EXPECT_NEAR(sb.segment<2>(5).norm(), sa.segment<2>(5).norm(), 1e-12);
  }
}

/// Central differences of evaluate_objectives over the 27 coordinates of y (the RCM nodes moved as
/// needle nodes, tip/base blocks independently, the raw target tangent last).
MatrixX numeric_position_jacobian(const ObjectiveInputs& in, const ObjectiveSet& set, Index segment) {
  const double h = 1e-7;
  MatrixX J(objective_count(set), objective_position_size);
  for (Index c = 0; c < objective_position_size; ++c) {
    auto shifted = [&](double sign) {
      ObjectiveInputs x = in;
      const Index block = c / 3, k = c % 3;
      const double d = sign * h;
      switch (static_cast<ObjectiveBlock>(block)) {
        case ObjectiveBlock::tip: x.tip[k] += d; break;
        case ObjectiveBlock::tip_previous: x.tip_previous[k] += d; break;
        case ObjectiveBlock::base: x.base[k] += d; break;
        case ObjectiveBlock::base_next: x.base_next[k] += d; break;
        case ObjectiveBlock::rcm_a: x.needle_nodes(segment, k) += d; break;
        case ObjectiveBlock::rcm_b: x.needle_nodes(segment + 1, k) += d; break;
        case ObjectiveBlock::target: x.target[k] += d; break;
        case ObjectiveBlock::rcm_point:
          if (set.rcm_follows_tissue) (*x.entry_tissue_point)[k] += d;
          else x.entry_point[k] += d;
          break;
        case ObjectiveBlock::target_tangent: x.target_tangent[k] += d; break;
      }
      return evaluate_objectives(x, set);
    };
    J.col(c) = (shifted(1.0) - shifted(-1.0)) / (2 * h);
  }
  return J;
}

TEST(Objectives, LinearizedJacobianMatchesFiniteDifferences) {
  SEEDED_RNG(rng);
  for (int trial = 0; trial < 10; ++trial) {
    ObjectiveInputs in = generic_inputs(rng);
    for (bool signed_angles : {false, true}) {
      for (bool follows : {false, true}) {
        ObjectiveSet set;
        set.signed_angles = signed_angles;
        set.rcm_follows_tissue = follows;
        if (follows) in.entry_tissue_point = in.entry_point + random_vec(rng, 0.002);
        const Index segment = rcm_projection(in, set).segment;
        const MatrixX J = linearized_objective_jacobian(in, set);
        const MatrixX N = numeric_position_jacobian(in, set, segment);
        ASSERT_EQ(J.rows(), objective_count(set));
        ASSERT_EQ(J.cols(), 27);
        EXPECT_GT(J.middleCols<3>(block_offset(ObjectiveBlock::target_tangent)).norm(), 1e-3)
            << "θ₁ depends on the target tangent";
        EXPECT_LT((J - N).norm(), 1e-6 * N.norm()) << "trial " << trial << " signed " << signed_angles << "\n"
                                                     << J << "\n--\n" << N;
      }
    }
  }
}

TEST(Objectives, UnsignedAngleJacobianIsZeroAtAlignment) {
  const Positions nodes = straight_needle(Vec3::Zero(), Vec3::UnitZ(), 0.1, 5);
  const ObjectiveInputs in = from_needle(nodes, Vec3(0, 0, 0.1), Vec3::UnitZ(), Vec3(0, 0, 0.05));
  const MatrixX J = linearized_objective_jacobian(in, ObjectiveSet{false, true, true, false});
  EXPECT_EQ(J.cwiseAbs().maxCoeff(), 0.0);
  ObjectiveSet s{false, true, true, false};
  s.signed_angles = true;
  EXPECT_GT(linearized_objective_jacobian(in, s).cwiseAbs().maxCoeff(), 1.0);  // slope 1/segment length
}

/// Moves every position of `in` by ε times a fixed random direction (needle nodes, tip/base from them).
ObjectiveInputs moved_inputs(const ObjectiveInputs& in, double eps, const MatrixX& dnodes, const Vec3& dtarget,
                             const Vec3& dentry) {
  ObjectiveInputs m = in;
  m.needle_nodes = in.needle_nodes + eps * dnodes;
  const Index n = m.needle_nodes.rows();
  m.tip = m.needle_nodes.row(n - 1).transpose();
  m.tip_previous = m.needle_nodes.row(n - 2).transpose();
  m.base = m.needle_nodes.row(0).transpose();
  m.base_next = m.needle_nodes.row(1).transpose();
  m.target = in.target + eps * dtarget;
  if (in.entry_tissue_point) m.entry_tissue_point = *in.entry_tissue_point + eps * dentry;
  return m;
}

TEST(Objectives, LinearizedVersusExact) {
  SEEDED_RNG(rng);
  // Orders of convergence are checked on sums over the trials: a single random direction can hit a
  // near-zero quadratic coefficient, where the third-order term still competes at this step.
  const double eps = 1e-5;  // m: in the quadratic regime, the projection stays on its segment
  double angle1 = 0, angle2 = 0, rcm1 = 0, rcm2 = 0, fixed1 = 0, fixed2 = 0;
  for (int trial = 0; trial < 10; ++trial) {
    ObjectiveInputs at = generic_inputs(rng);
    at.entry_tissue_point = at.entry_point;
    ObjectiveSet set;
    set.rcm_follows_tissue = true;
    MatrixX dnodes(at.needle_nodes.rows(), 3);
    for (Index r = 0; r < dnodes.rows(); ++r) dnodes.row(r) = random_vec(rng).transpose();
    const Vec3 dtarget = random_vec(rng), dentry = random_vec(rng);
    auto errors = [&](double step, RcmLinearization mode) {
      const ObjectiveInputs moved = moved_inputs(at, step, dnodes, dtarget, dentry);
      return VectorX(evaluate_linearized(at, moved, set, mode) - evaluate_objectives(moved, set));
    };
    const VectorX e1 = errors(eps, RcmLinearization::projected), e2 = errors(eps / 2, RcmLinearization::projected);
    const VectorX f1 = errors(eps, RcmLinearization::fixed_parameter);
    const VectorX f2 = errors(eps / 2, RcmLinearization::fixed_parameter);
    // e_p: linear, exact.
    EXPECT_LT(e1.head<3>().norm(), 1e-16) << "trial " << trial;
    // The projected RCM linearization error is O(ε²/L): far below a first-order error (~ε). (No
    // per-trial bound for the angles: their curvature grows like 1/θ near the cone at θ = 0.)
    EXPECT_LT(e1.tail<3>().norm(), 1e4 * eps * eps) << "trial " << trial;
    angle1 += e1.segment<2>(3).cwiseAbs().sum(), angle2 += e2.segment<2>(3).cwiseAbs().sum();
    rcm1 += e1.tail<3>().norm(), rcm2 += e2.tail<3>().norm();
    fixed1 += f1.tail<3>().norm(), fixed2 += f2.tail<3>().norm();
  }
  // Angles: a genuine second-order error (non-zero, a quarter at half the step).
  EXPECT_GT(angle1, 1e-8);
  EXPECT_NEAR(angle1 / angle2, 4.0, 0.3);
  // e_rcm projected: second order; fixed barycentric weights: first order along the segment.
  EXPECT_NEAR(rcm1 / rcm2, 4.0, 0.3);
  EXPECT_NEAR(fixed1 / fixed2, 2.0, 0.15);
  EXPECT_GT(fixed1, 10 * rcm1);
}

TEST(Objectives, LinearizedIsExactAtZeroDisplacement) {
  SEEDED_RNG(rng);
  const ObjectiveInputs at = generic_inputs(rng);
  EXPECT_LT((evaluate_linearized(at, at, ObjectiveSet{}) - evaluate_objectives(at, ObjectiveSet{})).norm(), 1e-16);
}

TEST(Objectives, VirtualRowsAreTheFixedParameterLinearizationOverTheNeedleDofs) {
  // [15]'s H rows (6 DOFs per beam node, rotations without entries) applied to a displacement give
  // the fixed-parameter linearization of the objectives, for every objective group, signed or not.
  SEEDED_RNG(rng);
  for (int trial = 0; trial < 20; ++trial) {
    const ObjectiveInputs at = generic_inputs(rng);
    ObjectiveSet set;
    set.signed_angles = trial % 2 == 1;
    const VirtualObjectiveRows rows = virtual_objective_rows(at, set, 6);
    const Index n = at.needle_nodes.rows();
    ASSERT_EQ(rows.needle.rows(), objective_count(set));
    ASSERT_EQ(rows.needle.cols(), 6 * n);
    MatrixX dnodes(n, 3);
    VectorX dx = VectorX::Zero(6 * n);
    for (Index i = 0; i < n; ++i) {
      dnodes.row(i) = random_vec(rng, 1e-4).transpose();
      dx.segment<3>(6 * i) = dnodes.row(i).transpose();
      dx.segment<3>(6 * i + 3) = random_vec(rng);  // rotations: no effect on the rows
    }
    const Vec3 dtarget = random_vec(rng, 1e-4);
    const ObjectiveInputs moved = moved_inputs(at, 1.0, dnodes, dtarget, Vec3::Zero());
    const VectorX from_rows = rows.value + rows.needle * dx + rows.target * dtarget;
    const VectorX expected = evaluate_linearized(at, moved, set, RcmLinearization::fixed_parameter);
    EXPECT_LT((from_rows - expected).norm(), 1e-12 * (1 + expected.norm())) << "trial " << trial;
    // ∂E/∂p_entry: none for e_p, +I for the fixed-parameter e_rcm (θ₂ depends on it too).
    EXPECT_LT(rows.rcm_point.topRows<3>().norm(), 1e-15);
    EXPECT_LT((rows.rcm_point.bottomRows<3>() - Mat3::Identity()).norm(), 1e-15);
  }
}

TEST(Objectives, LinearizationErrorsInClosedForm) {
  // The designed cases where the difference between [15] (linearized E) and iso (exact E) is known.
  // 1) θ₁: turn the tip element by φ about the tip, away from the trajectory tangent, starting at θ₀.
  //    Exact θ₀ + φ; the linearization sees the chord's displacement, whose component normal to the
  //    element is L sin φ (the rest, L(1 − cos φ) along it, is killed by the normalization):
  //    θ₀ + sin φ. Error φ − sin φ.
  const Positions straight = straight_needle(Vec3(0, 0, 0.1), Vec3(0, 0, -1), 0.1, 10);
  const double theta0 = 0.2;
  const Vec3 tangent(std::sin(theta0), 0, -std::cos(theta0));  // θ₁ = θ₀ for the straight needle
  const ObjectiveInputs at = from_needle(straight, Vec3(0, 0, 0), tangent, Vec3(0.0, 0.0, 0.05));
  const ObjectiveSet angle_only{false, true, false, false};
  ASSERT_NEAR(evaluate_objectives(at, angle_only)[0], theta0, 1e-14);
  for (const double phi : {0.01, 0.05, 0.2}) {
    // Rotating the element away from the tangent (about +y through the tip: the previous node moves to +x).
    Positions nodes = straight;
    const Vec3 tip = nodes.row(10).transpose();
    const Vec3 d = nodes.row(9).transpose() - tip;
    nodes.row(9) = (tip + Eigen::AngleAxisd(phi, Vec3::UnitY()) * d).transpose();
    const ObjectiveInputs moved = from_needle(nodes, at.target, tangent, at.entry_point);
    const double exact = evaluate_objectives(moved, angle_only)[0];
    const double linear = evaluate_linearized(at, moved, angle_only)[0];
    ASSERT_NEAR(exact, theta0 + phi, 1e-12) << "phi " << phi;
    EXPECT_NEAR(exact - linear, phi - std::sin(phi), 1e-12 * phi) << "phi " << phi;
  }
  // 2) e_rcm: slide the needle along its axis by a. The exact error does not change (the projection
  //    slides with it); fixed barycentric weights carry the interpolated shaft point along by a:
  //    error a along the shaft. The projected linearization is exact here.
  const ObjectiveSet rcm_only{false, false, false, true};
  const ObjectiveInputs off = from_needle(straight, Vec3(0, 0, 0), Vec3(0, 0, -1), Vec3(0.002, 0.0, 0.055));
  for (const double a : {1e-5, 1e-4, 1e-3}) {
    const Positions slid = straight.rowwise() + Eigen::RowVector3d(0, 0, -a);
    const ObjectiveInputs moved = from_needle(slid, off.target, off.target_tangent, off.entry_point);
    const VectorX exact = evaluate_objectives(moved, rcm_only);
    EXPECT_LT((exact - evaluate_objectives(off, rcm_only)).norm(), 1e-15);
    EXPECT_LT((evaluate_linearized(off, moved, rcm_only, RcmLinearization::projected) - exact).norm(), 1e-15);
    const VectorX fixed = evaluate_linearized(off, moved, rcm_only, RcmLinearization::fixed_parameter);
    EXPECT_LT((fixed - exact - Vec3(0, 0, a)).norm(), 1e-15) << "a " << a;
  }
}

TEST(Objectives, BadInputsNameTheField) {
  const Positions nodes = straight_needle(Vec3::Zero(), Vec3::UnitZ(), 0.1, 5);
  const ObjectiveInputs good = from_needle(nodes, Vec3(0, 0, 0.1), Vec3::UnitZ(), Vec3(0, 0, 0.05));
  auto where = [](const ObjectiveInputs& in, const ObjectiveSet& set) -> std::string {
    try {
      evaluate_objectives(in, set);
    } catch (const InputError& e) {
      return e.where();
    }
    return "";
  };
  ObjectiveInputs in = good;
  in.tip_previous = in.tip;
  EXPECT_NE(where(in, ObjectiveSet{}).find("tip_previous"), std::string::npos);
  EXPECT_EQ(where(in, ObjectiveSet{true, false, true, true}), "");  // θ₁ inactive: no direction needed
  in = good;
  in.target[1] = std::numeric_limits<double>::quiet_NaN();
  EXPECT_EQ(where(in, ObjectiveSet{}), "ObjectiveInputs.target");
  in = good;
  in.target_tangent.setZero();
  EXPECT_NE(where(in, ObjectiveSet{}).find("target_tangent"), std::string::npos);
  in = good;
  in.base_next = in.base;
  EXPECT_NE(where(in, ObjectiveSet{}).find("base_next"), std::string::npos);
  in = good;
  in.entry_point = in.base;
  EXPECT_NE(where(in, ObjectiveSet{}).find("entry_point"), std::string::npos);
  in = good;
  in.needle_nodes.resize(1, 3);
  EXPECT_EQ(where(in, ObjectiveSet{}), "ObjectiveInputs.needle_nodes");
  EXPECT_THROW(linearized_objective_jacobian(in, ObjectiveSet{}), InputError);
  EXPECT_EQ(where(in, ObjectiveSet{true, true, true, false}), "");
}

}  // namespace
}  // namespace isoneedle
