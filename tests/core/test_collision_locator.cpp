#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "isoneedle/core/box_mesh.hpp"
#include "isoneedle/core/collision/primitives.hpp"
#include "isoneedle/core/collision/tetrahedron_locator.hpp"
#include "isoneedle/core/error.hpp"
#include "support/seeded.hpp"

namespace isoneedle {
namespace {

Vec3 node(const Positions& x, const Tetrahedra& t, Index e, int i) { return x.row(t(e, i)).transpose(); }

// The definition locate() implements, over all tetrahedra.
std::optional<PointLocation> brute_locate(const Positions& x, const Tetrahedra& t, const Vec3& p, double tol) {
  for (Index e = 0; e < t.rows(); ++e) {
    const Eigen::Vector4d l = tetrahedron_barycentric(p, node(x, t, e, 0), node(x, t, e, 1), node(x, t, e, 2), node(x, t, e, 3));
    if ((l.array() >= -tol).all()) return PointLocation{e, l, 0.0};
  }
  return std::nullopt;
}

std::optional<PointLocation> brute_nearest(const Positions& x, const Tetrahedra& t, const Vec3& p) {
  std::optional<PointLocation> best;
  for (Index e = 0; e < t.rows(); ++e) {
    const auto c = closest_point_in_tetrahedron(p, node(x, t, e, 0), node(x, t, e, 1), node(x, t, e, 2), node(x, t, e, 3));
    if (c && (!best || c->distance < best->distance)) best = PointLocation{e, c->barycentric, c->distance};
  }
  return best;
}

// Points inside, outside, on faces, edges and vertices of the mesh.
std::vector<Vec3> sample_points(std::mt19937& rng, const Positions& x, const Tetrahedra& t, int n) {
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  std::uniform_int_distribution<Index> pick_tet(0, t.rows() - 1);
  const Vec3 lo = x.colwise().minCoeff().transpose(), hi = x.colwise().maxCoeff().transpose();
  std::vector<Vec3> pts;
  for (int k = 0; k < n; ++k) {
    const int kind = k % 4;
    if (kind == 0) {  // anywhere in the box grown by 10 %
      const Vec3 s(u01(rng), u01(rng), u01(rng));
      pts.push_back(lo - 0.1 * (hi - lo) + (1.2 * s.array() * (hi - lo).array()).matrix());
      continue;
    }
    const Index e = pick_tet(rng);
    Eigen::Vector4d w(u01(rng), u01(rng), u01(rng), u01(rng));
    if (kind == 1) w[k % 4] = 0.0;                       // on a face
    if (kind == 2) w.head<2>().setZero();                 // on an edge
    if (kind == 3) w = Eigen::Vector4d::Unit(k % 4);      // at a vertex
    w /= w.sum();
    Vec3 p = Vec3::Zero();
    for (int i = 0; i < 4; ++i) p += w[i] * node(x, t, e, i);
    pts.push_back(p);
  }
  return pts;
}

Mesh jittered_box(std::mt19937& rng, int nx, int ny, int nz) {
  Mesh m = box_tetrahedra(Vec3(0, 0, 0), Vec3(0.06, 0.05, 0.04), nx, ny, nz);  // metres
  std::uniform_real_distribution<double> j(-0.1, 0.1);
  const double h = 0.04 / nz;
  for (Index i = 0; i < m.vertices.rows(); ++i)
    for (int c = 0; c < 3; ++c) m.vertices(i, c) += j(rng) * h;
  return m;
}

Positions smooth_deformation(const Positions& x) {
  Positions y = x;
  for (Index i = 0; i < x.rows(); ++i) {
    const Vec3 p = x.row(i).transpose();
    y(i, 0) += 0.004 * std::sin(40 * p.y()) + 0.002 * p.z() * 10;
    y(i, 1) += 0.003 * std::cos(50 * p.x() + 30 * p.z());
    y(i, 2) += 0.002 * std::sin(60 * p.x()) * std::cos(40 * p.y());
  }
  return y;
}

void expect_positive(const Positions& x, const Tetrahedra& t) {
  for (Index e = 0; e < t.rows(); ++e) {
    const Vec3 x0 = node(x, t, e, 0);
    ASSERT_GT((node(x, t, e, 1) - x0).dot((node(x, t, e, 2) - x0).cross(node(x, t, e, 3) - x0)), 0.0) << e;
  }
}

void expect_agrees_with_brute_force(const TetrahedronLocator& loc, const std::vector<Vec3>& pts, double tol,
                                    int& found) {
  const Positions& x = loc.positions();
  const Tetrahedra& t = loc.tetrahedra();
  for (std::size_t k = 0; k < pts.size(); ++k) {
    const Vec3& p = pts[k];
    const auto got = loc.locate(p, tol);
    const auto want = brute_locate(x, t, p, tol);
    ASSERT_EQ(got.has_value(), want.has_value()) << "point " << k;
    if (!got) continue;
    ++found;
    ASSERT_EQ(got->tetrahedron, want->tetrahedron) << "point " << k;
    EXPECT_EQ(got->barycentric, want->barycentric) << "point " << k;  // bit-identical
    EXPECT_NEAR(got->barycentric.sum(), 1.0, 1e-15);
    EXPECT_LT((loc.point(got->tetrahedron, got->barycentric) - p).norm(), 1e-12) << "point " << k;
  }
}

TEST(CollisionLocator, LocateAgreesWithBruteForceBeforeAndAfterDeformation) {
  SEEDED_RNG(rng);
  const Mesh m = jittered_box(rng, 6, 5, 4);
  expect_positive(m.vertices, m.tetrahedra);
  expect_positive(smooth_deformation(m.vertices), m.tetrahedra);
  TetrahedronLocator loc(m.vertices, m.tetrahedra);
  const std::vector<Vec3> pts = sample_points(rng, m.vertices, m.tetrahedra, 3000);
  for (double tol : {0.0, 1e-10}) {
    int found = 0;
    expect_agrees_with_brute_force(loc, pts, tol, found);
    EXPECT_GT(found, 2000);
  }
  // Points sampled on mesh features are always found with a tolerance.
  for (std::size_t k = 0; k < pts.size(); ++k)
    if (k % 4 != 0) {
      EXPECT_TRUE(loc.locate(pts[k], 1e-10).has_value()) << "point " << k;
    }

  const Positions y = smooth_deformation(m.vertices);
  loc.update(y);
  const std::vector<Vec3> pts2 = sample_points(rng, y, m.tetrahedra, 3000);
  int found = 0;
  expect_agrees_with_brute_force(loc, pts2, 1e-10, found);
  EXPECT_GT(found, 2000);
  // A locator built on the deformed mesh answers identically (the result does not depend on the tree).
  const TetrahedronLocator fresh(y, m.tetrahedra);
  for (const Vec3& p : pts2) {
    const auto a = loc.locate(p, 1e-10), b = fresh.locate(p, 1e-10);
    ASSERT_EQ(a.has_value(), b.has_value());
    if (a) {
      EXPECT_EQ(a->tetrahedron, b->tetrahedron);
      EXPECT_EQ(a->barycentric, b->barycentric);
    }
  }
}

TEST(CollisionLocator, LocateNearestAgreesWithBruteForce) {
  SEEDED_RNG(rng);
  const Mesh m = jittered_box(rng, 5, 4, 4);
  TetrahedronLocator loc(m.vertices, m.tetrahedra);
  loc.update(smooth_deformation(m.vertices));
  std::uniform_real_distribution<double> u(-0.03, 0.09);
  int outside = 0;
  for (int k = 0; k < 600; ++k) {
    const Vec3 p(u(rng), u(rng), u(rng));
    const auto got = loc.locate_nearest(p);
    const auto want = brute_nearest(loc.positions(), loc.tetrahedra(), p);
    ASSERT_TRUE(got && want);
    EXPECT_EQ(got->tetrahedron, want->tetrahedron) << k;
    EXPECT_EQ(got->distance, want->distance) << k;
    EXPECT_TRUE((got->barycentric.array() >= 0.0).all());
    EXPECT_NEAR(got->barycentric.sum(), 1.0, 1e-14);
    EXPECT_NEAR((loc.point(got->tetrahedron, got->barycentric) - p).norm(), got->distance, 1e-12);
    if (got->distance > 0) ++outside;
    // Within max_distance or not at all.
    const auto capped = loc.locate_nearest(p, 0.5 * got->distance);
    EXPECT_EQ(capped.has_value(), got->distance == 0.0) << k;
  }
  EXPECT_GT(outside, 100);
}

TEST(CollisionLocator, LargeBoxAgreesWithBruteForceAndIsDeterministic) {
  SEEDED_RNG(rng);
  const Mesh m = box_tetrahedra(Vec3(0, 0, 0), Vec3(0.1, 0.1, 0.125), 20, 20, 25);
  ASSERT_EQ(m.tetrahedra.rows(), 60000);
  const TetrahedronLocator a(m.vertices, m.tetrahedra), b(m.vertices, m.tetrahedra);
  const std::vector<Vec3> pts = sample_points(rng, m.vertices, m.tetrahedra, 200);
  int found = 0;
  expect_agrees_with_brute_force(a, pts, 1e-10, found);
  EXPECT_GT(found, 150);
  for (const Vec3& p : pts) {
    const auto ra = a.locate(p, 1e-10), rb = b.locate(p, 1e-10);
    ASSERT_EQ(ra.has_value(), rb.has_value());
    if (ra) {
      EXPECT_EQ(ra->tetrahedron, rb->tetrahedron);
      EXPECT_EQ(ra->barycentric, rb->barycentric);
    }
  }
}

TEST(CollisionLocator, RejectsBadInput) {
  Positions x(4, 3);
  x << 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1;
  Tetrahedra t(1, 4);
  t << 0, 1, 2, 4;
  EXPECT_THROW(TetrahedronLocator(x, t), InputError);
  t << 0, 1, 2, 3;
  Positions bad = x;
  bad(2, 1) = std::nan("");
  EXPECT_THROW(TetrahedronLocator(bad, t), InputError);
  TetrahedronLocator loc(x, t);
  EXPECT_THROW(loc.update(bad), NumericalError);
  EXPECT_THROW(loc.update(Positions(3, 3)), ContractViolation);
  EXPECT_FALSE(loc.locate(Vec3(1, 1, 1)).has_value());
  ASSERT_TRUE(loc.locate(Vec3(0.1, 0.1, 0.1)).has_value());
  EXPECT_EQ(loc.locate(Vec3(0.1, 0.1, 0.1))->tetrahedron, 0);
}

}  // namespace
}  // namespace isoneedle
