#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "isoneedle/core/collision/primitives.hpp"
#include "support/seeded.hpp"

namespace isoneedle {
namespace {

Vec3 random_vec(std::mt19937& rng, double lo = -1.0, double hi = 1.0) {
  std::uniform_real_distribution<double> u(lo, hi);
  return {u(rng), u(rng), u(rng)};
}

// q is the closest point of the convex hull of {x_k} to p iff (p − q)·(x_k − q) ≤ 0 for every k.
template <class... X>
double max_variational(const Vec3& p, const Vec3& q, const X&... x) {
  double m = -1e300;
  ((m = std::max(m, (p - q).dot(x - q))), ...);
  return m;
}

TEST(CollisionPrimitives, ClosestPointOnTriangleIsOptimalAndConsistent) {
  SEEDED_RNG(rng);
  for (int trial = 0; trial < 2000; ++trial) {
    const Vec3 a = random_vec(rng), b = random_vec(rng), c = random_vec(rng);
    const Vec3 p = random_vec(rng, -2.0, 2.0);
    const TrianglePoint tp = closest_point_on_triangle(p, a, b, c);
    ASSERT_TRUE((tp.barycentric.array() >= 0.0).all() && (tp.barycentric.array() <= 1.0).all()) << trial;
    EXPECT_NEAR(tp.barycentric.sum(), 1.0, 1e-14);
    const Vec3 from_weights = tp.barycentric[0] * a + tp.barycentric[1] * b + tp.barycentric[2] * c;
    EXPECT_LT((from_weights - tp.point).norm(), 1e-12) << trial;
    EXPECT_LT(max_variational(p, tp.point, a, b, c), 1e-12) << trial;
    // Dense sampling of the triangle can never beat the closest point.
    const double d = (p - tp.point).norm();
    constexpr int n = 40;
    for (int i = 0; i <= n; ++i)
      for (int j = 0; i + j <= n; ++j) {
        const double u = double(i) / n, v = double(j) / n;
        const Vec3 s = (1 - u - v) * a + u * b + v * c;
        ASSERT_LE(d, (p - s).norm() + 1e-12) << trial;
      }
  }
}

TEST(CollisionPrimitives, ClosestPointOnTriangleMarksCornerAndEdgeRegionsWithExactZeros) {
  const Vec3 a(0, 0, 0), b(1, 0, 0), c(0, 1, 0);
  EXPECT_EQ(closest_point_on_triangle(Vec3(-1, -1, 0.3), a, b, c).barycentric, Vec3(1, 0, 0));
  EXPECT_EQ(closest_point_on_triangle(Vec3(2, -0.5, 1), a, b, c).barycentric, Vec3(0, 1, 0));
  EXPECT_EQ(closest_point_on_triangle(Vec3(-0.1, 3, -1), a, b, c).barycentric, Vec3(0, 0, 1));
  const TrianglePoint ab = closest_point_on_triangle(Vec3(0.25, -2, 0.5), a, b, c);
  EXPECT_EQ(ab.barycentric[2], 0.0);
  EXPECT_DOUBLE_EQ(ab.barycentric[1], 0.25);
  const TrianglePoint bc = closest_point_on_triangle(Vec3(1, 1, 0), a, b, c);
  EXPECT_EQ(bc.barycentric[0], 0.0);
  EXPECT_NEAR((bc.point - Vec3(0.5, 0.5, 0)).norm(), 0.0, 1e-15);
  const TrianglePoint inside = closest_point_on_triangle(Vec3(0.2, 0.3, -0.7), a, b, c);
  EXPECT_NEAR((inside.point - Vec3(0.2, 0.3, 0)).norm(), 0.0, 1e-15);
  EXPECT_TRUE((inside.barycentric.array() > 0.0).all());
}

TEST(CollisionPrimitives, DegenerateTriangleFallsBackToItsEdges) {
  const Vec3 a(0, 0, 0), b(1, 0, 0), c(2, 0, 0);  // collinear
  const TrianglePoint tp = closest_point_on_triangle(Vec3(1.5, 1, 0), a, b, c);
  EXPECT_TRUE(tp.point.allFinite());
  EXPECT_NEAR((tp.point - Vec3(1.5, 0, 0)).norm(), 0.0, 1e-15);
  EXPECT_NEAR(tp.barycentric.sum(), 1.0, 1e-15);
  EXPECT_EQ(triangle_normal(a, b, c), Vec3::Zero());
  EXPECT_NEAR((triangle_normal(a, b, Vec3(0, 3, 0)) - Vec3(0, 0, 1)).norm(), 0.0, 1e-15);
}

TEST(CollisionPrimitives, TetrahedronBarycentricReproducesThePoint) {
  SEEDED_RNG(rng);
  for (int trial = 0; trial < 1000; ++trial) {
    const Vec3 x0 = random_vec(rng), x1 = random_vec(rng), x2 = random_vec(rng), x3 = random_vec(rng);
    const Vec3 p = random_vec(rng, -2.0, 2.0);
    const Eigen::Vector4d l = tetrahedron_barycentric(p, x0, x1, x2, x3);
    ASSERT_TRUE(l.allFinite());
    const double vol = std::abs((x1 - x0).dot((x2 - x0).cross(x3 - x0)));
    if (vol < 1e-3) continue;  // badly conditioned: reproduction error grows as 1/volume
    EXPECT_NEAR(l.sum(), 1.0, 4e-16 * (1.0 + l.cwiseAbs().sum()));  // rounding of λ0 = 1 − λ1 − λ2 − λ3
    EXPECT_LT((l[0] * x0 + l[1] * x1 + l[2] * x2 + l[3] * x3 - p).norm(), 1e-12) << trial;
  }
  const Vec3 x0(0, 0, 0), x1(1, 0, 0), x2(0, 1, 0), x3(0, 0, 1);
  EXPECT_EQ(tetrahedron_barycentric(x2, x0, x1, x2, x3), Eigen::Vector4d(0, 0, 1, 0));
  EXPECT_EQ(tetrahedron_barycentric(x0, x0, x1, x2, x3), Eigen::Vector4d(1, 0, 0, 0));
  // Inverted orientation gives the same weights.
  const Vec3 p(0.1, 0.2, 0.3);
  EXPECT_LT((tetrahedron_barycentric(p, x0, x2, x1, x3) - Eigen::Vector4d(0.4, 0.2, 0.1, 0.3)).norm(), 1e-15);
  EXPECT_FALSE(tetrahedron_barycentric(p, x0, x1, x2, Vec3(1, 1, 0)).allFinite());  // flat
}

TEST(CollisionPrimitives, ClosestPointInTetrahedronIsOptimal) {
  SEEDED_RNG(rng);
  const Vec3 x0(0, 0, 0), x1(1, 0.1, 0), x2(0.2, 1, 0.1), x3(0.1, 0.2, 1.2);
  int inside = 0;
  for (int trial = 0; trial < 2000; ++trial) {
    const Vec3 p = random_vec(rng, -1.0, 2.0);
    const auto c = closest_point_in_tetrahedron(p, x0, x1, x2, x3);
    ASSERT_TRUE(c.has_value());
    ASSERT_TRUE((c->barycentric.array() >= 0.0).all());
    EXPECT_NEAR(c->barycentric.sum(), 1.0, 1e-14);
    EXPECT_LT((c->barycentric[0] * x0 + c->barycentric[1] * x1 + c->barycentric[2] * x2 +
               c->barycentric[3] * x3 - c->point).norm(), 1e-12);
    EXPECT_NEAR(c->distance, (p - c->point).norm(), 1e-15);
    EXPECT_LT(max_variational(p, c->point, x0, x1, x2, x3), 1e-12) << trial;
    if (c->distance == 0.0) ++inside;
  }
  EXPECT_GT(inside, 0);
  EXPECT_FALSE(closest_point_in_tetrahedron(x0, x0, x1, x2, 0.5 * (x1 + x2)).has_value());
}

TEST(CollisionPrimitives, SegmentTriangleIntersectionFindsConstructedCrossings) {
  SEEDED_RNG(rng);
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  int hits = 0, misses = 0;
  for (int trial = 0; trial < 2000; ++trial) {
    const Vec3 a = random_vec(rng), b = random_vec(rng), c = random_vec(rng);
    const Vec3 n = (b - a).cross(c - a);
    const double u = u01(rng) * 1.4 - 0.2, v = u01(rng) * 1.4 - 0.2, t = u01(rng) * 1.4 - 0.2;
    const Vec3 x = (1 - u - v) * a + u * b + v * c;
    Vec3 d = random_vec(rng);
    if (std::abs(d.normalized().dot(n.normalized())) < 0.2) continue;  // keep away from grazing cases
    const Vec3 p0 = x - t * d, p1 = p0 + d;
    const bool expect = u > 1e-9 && v > 1e-9 && u + v < 1 - 1e-9 && t > 1e-9 && t < 1 - 1e-9;
    const bool expect_miss = u < -1e-9 || v < -1e-9 || u + v > 1 + 1e-9 || t < -1e-9 || t > 1 + 1e-9;
    const auto h = segment_triangle_intersection(p0, p1, a, b, c);
    if (expect) {
      ASSERT_TRUE(h.has_value()) << trial;
      EXPECT_NEAR(h->t, t, 1e-10);
      EXPECT_LT((h->barycentric - Vec3(1 - u - v, u, v)).norm(), 1e-9);
      EXPECT_LT((h->point - x).norm(), 1e-10);
      ++hits;
    } else if (expect_miss) {
      EXPECT_FALSE(h.has_value()) << trial;
      ++misses;
    }
  }
  EXPECT_GT(hits, 200);
  EXPECT_GT(misses, 200);
  // Parallel and zero-length segments never hit.
  const Vec3 a(0, 0, 0), b(1, 0, 0), c(0, 1, 0);
  EXPECT_FALSE(segment_triangle_intersection(Vec3(0.1, 0.1, 0), Vec3(0.3, 0.2, 0), a, b, c).has_value());
  EXPECT_FALSE(segment_triangle_intersection(Vec3(0.1, 0.1, 0), Vec3(0.1, 0.1, 0), a, b, c).has_value());
  // Through a shared edge: the tolerance keeps the crossing on at least one side.
  const auto e = segment_triangle_intersection(Vec3(0.5, 0.5, 1), Vec3(0.5, 0.5, -1), a, b, c, 1e-12);
  ASSERT_TRUE(e.has_value());
  EXPECT_DOUBLE_EQ(e->t, 0.5);
}

TEST(CollisionPrimitives, ClosestPointOnSegmentClamps) {
  const Vec3 a(0, 0, 0), b(2, 0, 0);
  EXPECT_EQ(closest_point_on_segment(Vec3(-1, 1, 0), a, b), 0.0);
  EXPECT_EQ(closest_point_on_segment(Vec3(5, 1, 0), a, b), 1.0);
  EXPECT_DOUBLE_EQ(closest_point_on_segment(Vec3(0.5, 1, 3), a, b), 0.25);
  EXPECT_EQ(closest_point_on_segment(Vec3(0.5, 1, 3), a, a), 0.0);
}

}  // namespace
}  // namespace isoneedle
