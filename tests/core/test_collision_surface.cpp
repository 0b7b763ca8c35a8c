#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "isoneedle/core/box_mesh.hpp"
#include "isoneedle/core/collision/boundary_faces.hpp"
#include "isoneedle/core/collision/primitives.hpp"
#include "isoneedle/core/collision/surface_proximity.hpp"
#include "isoneedle/core/error.hpp"
#include "support/seeded.hpp"

namespace isoneedle {
namespace {

const Vec3 k_lo(0.0, 0.0, 0.0), k_hi(0.04, 0.06, 0.05);  // metres

Vec3 node(const Positions& x, const Triangles& f, Index k, int i) { return x.row(f(k, i)).transpose(); }

struct BoxSurface {
  Mesh mesh;
  Triangles faces;
};

BoxSurface box_surface() {
  BoxSurface s{box_tetrahedra(k_lo, k_hi, 4, 5, 3), {}};
  s.faces = boundary_faces(s.mesh.tetrahedra);
  return s;
}

// The definitions closest_point() and segment_intersection() implement, over all triangles.
std::pair<Index, double> brute_closest(const Positions& x, const Triangles& f, const Vec3& p) {
  Index best = -1;
  double best_d2 = INFINITY;
  for (Index k = 0; k < f.rows(); ++k) {
    const TrianglePoint tp = closest_point_on_triangle(p, node(x, f, k, 0), node(x, f, k, 1), node(x, f, k, 2));
    const double d2 = (p - tp.point).squaredNorm();
    if (d2 < best_d2) {
      best_d2 = d2;
      best = k;
    }
  }
  return {best, std::sqrt(best_d2)};
}

std::optional<std::pair<Index, double>> brute_crossing(const Positions& x, const Triangles& f, const Vec3& p0,
                                                       const Vec3& p1) {
  std::optional<std::pair<Index, double>> best;
  for (Index k = 0; k < f.rows(); ++k) {
    const auto h = segment_triangle_intersection(p0, p1, node(x, f, k, 0), node(x, f, k, 1), node(x, f, k, 2),
                                                 SurfaceProximity::k_crossing_tolerance);
    if (h && (!best || h->t < best->second)) best = std::make_pair(k, h->t);
  }
  return best;
}

double box_signed_distance(const Vec3& p) {
  const Vec3 out = (k_lo - p).cwiseMax(p - k_hi);
  if (out.maxCoeff() > 0.0) return out.cwiseMax(0.0).norm();
  return out.maxCoeff();  // inside: minus the distance to the nearest face
}

Positions smooth_deformation(const Positions& x) {
  Positions y = x;
  for (Index i = 0; i < x.rows(); ++i) {
    const Vec3 p = x.row(i).transpose();
    y(i, 0) += 0.003 * std::sin(50 * p.y());
    y(i, 1) += 0.002 * std::cos(40 * p.x() + 30 * p.z());
    y(i, 2) += 0.004 * std::sin(60 * p.x()) * std::cos(30 * p.y());
  }
  return y;
}

Vec3 random_point(std::mt19937& rng) {
  std::uniform_real_distribution<double> u(-0.3, 1.3);
  return (k_lo.array() + Eigen::Array3d(u(rng), u(rng), u(rng)) * (k_hi - k_lo).array()).matrix();
}

TEST(CollisionSurface, ClosestPointAgreesWithBruteForceAndSignsAreRight) {
  SEEDED_RNG(rng);
  const BoxSurface s = box_surface();
  const SurfaceProximity prox(s.mesh.vertices, s.faces);
  int inside = 0, outside = 0;
  for (int k = 0; k < 3000; ++k) {
    const Vec3 p = random_point(rng);
    const auto got = prox.closest_point(p);
    ASSERT_TRUE(got.has_value());
    const auto [tri, dist] = brute_closest(s.mesh.vertices, s.faces, p);
    EXPECT_EQ(got->triangle, tri) << k;
    EXPECT_EQ(got->distance, dist) << k;
    EXPECT_NEAR(got->normal.norm(), 1.0, 1e-14);
    EXPECT_NEAR(got->face_normal.norm(), 1.0, 1e-14);
    EXPECT_LT((got->barycentric[0] * node(s.mesh.vertices, s.faces, tri, 0) +
               got->barycentric[1] * node(s.mesh.vertices, s.faces, tri, 1) +
               got->barycentric[2] * node(s.mesh.vertices, s.faces, tri, 2) - got->point).norm(), 1e-15);
    // Exact signed distance of the box, including near its edges and corners (pseudo-normals).
    const double sd = box_signed_distance(p);
    EXPECT_NEAR(got->signed_distance, sd, 1e-15) << k;
    if (sd < 0) ++inside;
    if (sd > 0) ++outside;
  }
  EXPECT_GT(inside, 300);
  EXPECT_GT(outside, 1000);
  // Just outside an edge and a corner of the box, where face normals alone would give the wrong sign.
  const auto corner = prox.closest_point(k_hi + Vec3(1e-4, 2e-4, 3e-5));
  ASSERT_TRUE(corner);
  EXPECT_GT(corner->signed_distance, 0.0);
  EXPECT_NEAR((corner->normal - Vec3(1, 1, 1).normalized()).norm(), 0.0, 1e-12);  // equal angles at a box corner
  const auto edge = prox.closest_point(Vec3(0.02, -1e-4, -1e-4));
  ASSERT_TRUE(edge);
  EXPECT_GT(edge->signed_distance, 0.0);
  const auto in = prox.closest_point(Vec3(0.02, 1e-4, 2e-4));
  ASSERT_TRUE(in);
  EXPECT_NEAR(in->signed_distance, -1e-4, 1e-15);
  EXPECT_NEAR((in->normal - Vec3(0, -1, 0)).norm(), 0.0, 1e-15);
  // max_distance bounds the search.
  EXPECT_FALSE(prox.closest_point(Vec3(0.02, -0.01, 0.02), 0.009).has_value());
  EXPECT_TRUE(prox.closest_point(Vec3(0.02, -0.01, 0.02), 0.011).has_value());
}

TEST(CollisionSurface, AgreesWithBruteForceAfterDeformation) {
  SEEDED_RNG(rng);
  const BoxSurface s = box_surface();
  SurfaceProximity prox(s.mesh.vertices, s.faces);
  const Positions y = smooth_deformation(s.mesh.vertices);
  prox.update(y);
  const SurfaceProximity fresh(y, s.faces);
  for (int k = 0; k < 1500; ++k) {
    const Vec3 p = random_point(rng);
    const auto got = prox.closest_point(p);
    ASSERT_TRUE(got.has_value());
    const auto [tri, dist] = brute_closest(y, s.faces, p);
    EXPECT_EQ(got->triangle, tri) << k;
    EXPECT_EQ(got->distance, dist) << k;
    const auto again = fresh.closest_point(p);
    EXPECT_EQ(again->triangle, got->triangle);
    EXPECT_EQ(again->signed_distance, got->signed_distance);
    const Vec3 q = random_point(rng);
    const auto c = prox.segment_intersection(p, q);
    const auto want = brute_crossing(y, s.faces, p, q);
    ASSERT_EQ(c.has_value(), want.has_value()) << k;
    if (c) {
      EXPECT_EQ(c->triangle, want->first) << k;
      EXPECT_EQ(c->t, want->second) << k;
    }
  }
}

TEST(CollisionSurface, SegmentIntersectionFindsTheFirstCrossing) {
  SEEDED_RNG(rng);
  const BoxSurface s = box_surface();
  const SurfaceProximity prox(s.mesh.vertices, s.faces);
  int crossings = 0, entering = 0;
  for (int k = 0; k < 3000; ++k) {
    const Vec3 p0 = random_point(rng), p1 = random_point(rng);
    const auto c = prox.segment_intersection(p0, p1);
    const auto want = brute_crossing(s.mesh.vertices, s.faces, p0, p1);
    ASSERT_EQ(c.has_value(), want.has_value()) << k;
    if (!c) continue;
    ++crossings;
    EXPECT_EQ(c->triangle, want->first) << k;
    EXPECT_EQ(c->t, want->second) << k;
    EXPECT_LT((c->point - (p0 + c->t * (p1 - p0))).norm(), 1e-15);
    EXPECT_NEAR(box_signed_distance(c->point), 0.0, 1e-15) << k;
    // Entering iff p0 is outside the box (the first crossing of a segment starting outside enters).
    const double sd0 = box_signed_distance(p0);
    if (std::abs(sd0) > 1e-9) {
      EXPECT_EQ(c->entering, sd0 > 0) << k;
    }
    if (c->entering) ++entering;
  }
  EXPECT_GT(crossings, 1000);
  EXPECT_GT(entering, 300);
  // A tip moving from outside to inside through the face y = 0.
  const auto tip = prox.segment_intersection(Vec3(0.021, -0.002, 0.013), Vec3(0.021, 0.003, 0.013));
  ASSERT_TRUE(tip);
  EXPECT_TRUE(tip->entering);
  EXPECT_NEAR(tip->t, 0.4, 1e-15);
  EXPECT_NEAR((tip->normal - Vec3(0, -1, 0)).norm(), 0.0, 1e-15);
  EXPECT_FALSE(prox.segment_intersection(Vec3(0.021, -0.002, 0.013), Vec3(0.021, -0.001, 0.013)).has_value());
}

TEST(CollisionSurface, RejectsBadInput) {
  Positions x(3, 3);
  x << 0, 0, 0, 1, 0, 0, 0, 1, 0;
  Triangles f(1, 3);
  f << 0, 1, 3;
  EXPECT_THROW(SurfaceProximity(x, f), InputError);
  f << 0, 1, 2;
  SurfaceProximity prox(x, f);
  Positions bad = x;
  bad(1, 0) = INFINITY;
  EXPECT_THROW(prox.update(bad), NumericalError);
  EXPECT_THROW(prox.update(Positions(4, 3)), ContractViolation);
  const auto c = prox.closest_point(Vec3(0.2, 0.2, 1));
  ASSERT_TRUE(c);
  EXPECT_DOUBLE_EQ(c->signed_distance, 1.0);
  EXPECT_DOUBLE_EQ(prox.closest_point(Vec3(0.2, 0.2, -1))->signed_distance, -1.0);
}

}  // namespace
}  // namespace isoneedle
