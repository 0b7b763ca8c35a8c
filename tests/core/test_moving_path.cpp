// The moving path (core/moving_path.hpp): pinned at both ends, shape kept, chord tangents, bad input.
#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <string>

#include "isoneedle/core/error.hpp"
#include "isoneedle/core/moving_path.hpp"
#include "support/seeded.hpp"

namespace isoneedle {
namespace {

/// An arc of radius R and length L in the x-z plane from the origin, downwards, as polyline points.
std::vector<Vec3> arc(double R, double L, int segments) {
  std::vector<Vec3> p;
  for (int k = 0; k <= segments; ++k) {
    const double phi = L / R * k / segments;
    p.emplace_back(R * (1 - std::cos(phi)), 0.0, -R * std::sin(phi));
  }
  return p;
}

Vec3 random_vec(std::mt19937& rng, double scale) {
  std::uniform_real_distribution<double> u(-scale, scale);
  return {u(rng), u(rng), u(rng)};
}

TEST(MovingPath, AStraightPathBecomesTheSegmentFromEntryToEnd) {
  const MovingPath path({Vec3(0, 0, 0), Vec3(0, 0, -0.06)}, "t");
  const Vec3 start(0.001, 0.0, 0.0005), end(0.004, 0.012, -0.058);
  for (const double s : {0.0, 0.01, 0.03, 0.06, 0.09}) {
    const PathPoint p = path.at(s, start, end);
    const double f = std::min(s, 0.06) / 0.06;
    EXPECT_LT((p.point - (start + f * (end - start))).norm(), 1e-15) << "s " << s;
    EXPECT_LT((p.tangent - (end - start).normalized()).norm(), 1e-15) << "s " << s;
  }
}

TEST(MovingPath, PassesThroughBothEndsAndKeepsItsShape) {
  SEEDED_RNG(rng);
  const std::vector<Vec3> planned = arc(0.3, 0.075, 15);
  const MovingPath path(planned, "t");
  EXPECT_NEAR(path.length(), 15 * 2 * 0.3 * std::sin(0.075 / 0.3 / 30), 1e-15);
  for (int trial = 0; trial < 50; ++trial) {
    const Vec3 start = planned.front() + random_vec(rng, 0.01);
    const Vec3 end = planned.back() + random_vec(rng, 0.02);
    EXPECT_LT((path.at(0, start, end).point - start).norm(), 1e-15);
    EXPECT_LT((path.at(path.length(), start, end).point - end).norm(), 1e-15);
    // A similarity: every distance scales by the same σ, tangents stay unit and turn rigidly.
    const double sigma = (end - start).norm() / (planned.back() - planned.front()).norm();
    const PathMotion m = path.motion(start, end);
    for (std::size_t k = 1; k < planned.size(); ++k) {
      const Vec3 a = m.apply({planned[k - 1], Vec3::UnitX()}).point, b = m.apply({planned[k], Vec3::UnitX()}).point;
      EXPECT_NEAR((b - a).norm(), sigma * (planned[k] - planned[k - 1]).norm(), 1e-15);
      const Vec3 c = m.apply({planned[0], Vec3::UnitX()}).point;
      EXPECT_NEAR((b - c).norm(), sigma * (planned[k] - planned[0]).norm(), 1e-15);
    }
    const PathPoint mid = path.at(0.03, start, end);
    EXPECT_NEAR(mid.tangent.norm(), 1.0, 1e-15);
  }
}

TEST(MovingPath, ChordTangentMatchesAnElementLyingOnThePath) {
  // On an arc sampled finely, the chord tangent over ℓ ending at s is the direction of the arc's
  // chord, which a straight element of length ℓ lying on the arc has; the segment tangent is not.
  const double R = 0.3, ell = 0.0115;
  const MovingPath path(arc(R, 0.075, 750), "t");  // 0.1 mm segments: the polyline is the arc
  const double s = 0.05;
  const auto on_arc = [&](double u) { return Vec3(R * (1 - std::cos(u / R)), 0, -R * std::sin(u / R)); };
  const Vec3 element = (on_arc(s) - on_arc(s - ell)).normalized();
  const PathPoint chord = path.planned_at(s, ell), segment = path.planned_at(s);
  EXPECT_LT(std::acos(std::min(1.0, chord.tangent.dot(element))), 1e-6);
  EXPECT_NEAR(std::acos(segment.tangent.dot(element)), ell / (2 * R), 2e-4);  // half the turn over ℓ
  // Before the entry the path is extended along its first segment.
  const MovingPath straight({Vec3(0, 0, 0), Vec3(0.01, 0, -0.02), Vec3(0.02, 0, -0.03)}, "t");
  EXPECT_LT((straight.planned_at(0.002, 0.01).tangent - Vec3(0.01, 0, -0.02).normalized()).norm(), 1e-15);
}

TEST(MovingPath, BadInputNamesThePoint) {
  auto message = [](std::vector<Vec3> points) {
    try {
      MovingPath p(std::move(points), "s.jsonc:/trajectory/points");
    } catch (const InputError& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  EXPECT_NE(message({Vec3::Zero()}).find("expected at least 2 points, got 1"), std::string::npos);
  EXPECT_NE(message({Vec3::Zero(), Vec3::Zero()}).find("/trajectory/points/1"), std::string::npos);
  EXPECT_NE(message({Vec3::Zero(), Vec3(0, 0, std::nan(""))}).find("/trajectory/points/1: expected a finite point"), std::string::npos);
  EXPECT_NE(message({Vec3::Zero(), Vec3(0, 0, 1), Vec3::Zero()}).find("last point to differ from the first"), std::string::npos);
  const MovingPath path({Vec3::Zero(), Vec3(0, 0, -0.05)}, "t");
  EXPECT_THROW(path.motion(Vec3(0, 0, 0.01), Vec3(0, 0, 0.01)), NumericalError);
}

}  // namespace
}  // namespace isoneedle
