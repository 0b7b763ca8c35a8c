#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/collision/polyline.hpp"
#include "support/seeded.hpp"

namespace isoneedle {
namespace {

// A bent needle: 14 nodes on a helix-like arc of about 0.2 m.
Positions bent_needle(std::mt19937& rng) {
  std::uniform_real_distribution<double> j(-0.002, 0.002);
  Positions x(14, 3);
  for (int i = 0; i < 14; ++i) {
    const double s = i / 13.0;
    x.row(i) << 0.2 * s + j(rng), 0.03 * std::sin(3 * s) + j(rng), 0.02 * (1 - std::cos(2 * s)) + j(rng);
  }
  return x;
}

TEST(CollisionPolyline, ClosestPointMatchesDenseSampling) {
  SEEDED_RNG(rng);
  const Positions x = bent_needle(rng);
  std::uniform_real_distribution<double> u(-0.05, 0.25);
  constexpr int samples = 400;
  for (int k = 0; k < 500; ++k) {
    const Vec3 p(u(rng), u(rng) * 0.3, u(rng) * 0.3);
    const PolylinePoint c = closest_point_on_polyline(x, p);
    ASSERT_GE(c.segment, 0);
    ASSERT_LT(c.segment, x.rows() - 1);
    ASSERT_GE(c.s, 0.0);
    ASSERT_LE(c.s, 1.0);
    const Vec3 a = x.row(c.segment).transpose(), b = x.row(c.segment + 1).transpose();
    EXPECT_LT((a + c.s * (b - a) - c.point).norm(), 1e-15);
    EXPECT_NEAR(c.distance, (p - c.point).norm(), 1e-15);
    double sampled = INFINITY, max_step = 0.0;
    for (Index s = 0; s + 1 < x.rows(); ++s) {
      const Vec3 a2 = x.row(s).transpose(), b2 = x.row(s + 1).transpose();
      max_step = std::max(max_step, (b2 - a2).norm() / samples);
      for (int i = 0; i <= samples; ++i) sampled = std::min(sampled, (p - (a2 + (double(i) / samples) * (b2 - a2))).norm());
    }
    EXPECT_LE(c.distance, sampled + 1e-15) << k;
    EXPECT_GE(c.distance, sampled - 0.5 * max_step) << k;
    // Arc length round trip.
    const PolylinePoint back = point_at_arc_length(x, arc_length_of(x, c));
    EXPECT_LT((back.point - c.point).norm(), 1e-13) << k;
  }
}

TEST(CollisionPolyline, ArcLengthOfAStraightNeedleAndClamping) {
  Positions x(5, 3);
  for (int i = 0; i < 5; ++i) x.row(i) << 0.0, 0.0, 0.01 * i;  // nodes every 10 mm along z
  EXPECT_NEAR(polyline_length(x), 0.04, 1e-17);
  const PolylinePoint c = closest_point_on_polyline(x, Vec3(0.003, -0.004, 0.025));
  EXPECT_EQ(c.segment, 2);
  EXPECT_NEAR(c.s, 0.5, 1e-13);
  EXPECT_NEAR(c.distance, 0.005, 1e-17);
  EXPECT_NEAR(arc_length_of(x, c), 0.025, 1e-17);
  // A point closest to an interior node goes to the end of the segment before it.
  const PolylinePoint at_node = closest_point_on_polyline(x, Vec3(0.01, 0, 0.02));
  EXPECT_EQ(at_node.segment, 1);
  EXPECT_EQ(at_node.s, 1.0);
  const PolylinePoint mid = point_at_arc_length(x, 0.02);
  EXPECT_EQ(mid.segment, 1);
  EXPECT_NEAR(mid.s, 1.0, 1e-14);
  const PolylinePoint before = point_at_arc_length(x, -1.0);
  EXPECT_EQ(before.segment, 0);
  EXPECT_EQ(before.s, 0.0);
  const PolylinePoint beyond = point_at_arc_length(x, 1.0);
  EXPECT_EQ(beyond.segment, 3);
  EXPECT_EQ(beyond.s, 1.0);
  EXPECT_EQ(beyond.point, Vec3(0, 0, 0.04));
  // Zero-length segments are skipped by arc length.
  Positions y(4, 3);
  y << 0, 0, 0, 0, 0, 0.01, 0, 0, 0.01, 0, 0, 0.02;
  const PolylinePoint z = point_at_arc_length(y, 0.015);
  EXPECT_EQ(z.segment, 2);
  EXPECT_NEAR(z.s, 0.5, 1e-13);
  EXPECT_THROW(closest_point_on_polyline(Positions(1, 3), Vec3::Zero()), ContractViolation);
}

TEST(CollisionPolyline, Deterministic) {
  SEEDED_RNG(rng);
  const Positions x = bent_needle(rng);
  std::uniform_real_distribution<double> u(-0.05, 0.25);
  for (int k = 0; k < 100; ++k) {
    const Vec3 p(u(rng), u(rng), u(rng));
    const PolylinePoint a = closest_point_on_polyline(x, p), b = closest_point_on_polyline(x, p);
    EXPECT_EQ(a.segment, b.segment);
    EXPECT_EQ(a.s, b.s);
    EXPECT_EQ(a.point, b.point);
    EXPECT_EQ(arc_length_of(x, a), arc_length_of(x, b));
  }
}

}  // namespace
}  // namespace isoneedle
