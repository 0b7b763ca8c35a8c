#include <gtest/gtest.h>

#include <map>
#include <utility>

#include "isoneedle/core/box_mesh.hpp"
#include "isoneedle/core/collision/boundary_faces.hpp"
#include "isoneedle/core/error.hpp"

namespace isoneedle {
namespace {

Vec3 row(const Positions& x, int i) { return x.row(i).transpose(); }

// Σ_f (area_f n_f)·centroid_f / 3: the divergence theorem with the field x (div x = 3) gives the volume.
double enclosed_volume(const Positions& x, const Triangles& f) {
  double v = 0.0;
  for (Index k = 0; k < f.rows(); ++k) {
    const Vec3 a = row(x, f(k, 0)), b = row(x, f(k, 1)), c = row(x, f(k, 2));
    v += 0.5 * (b - a).cross(c - a).dot((a + b + c) / 3.0) / 3.0;
  }
  return v;
}

TEST(CollisionBoundaryFaces, BoxSurfaceHasTheRightCountAndIsClosedAndOutward) {
  const int nx = 3, ny = 4, nz = 5;
  const Vec3 lo(-1, 0.5, 2), hi(2, 1.5, 4.5);
  const Mesh m = box_tetrahedra(lo, hi, nx, ny, nz);
  std::vector<Index> owner;
  const Triangles f = boundary_faces(m.tetrahedra, &owner);
  EXPECT_EQ(f.rows(), 4 * (nx * ny + ny * nz + nz * nx));  // 2 triangles per boundary cell face
  ASSERT_EQ(owner.size(), static_cast<std::size_t>(f.rows()));
  // Closed and consistently oriented: every directed edge once, its reverse once.
  std::map<std::pair<int, int>, int> directed;
  for (Index k = 0; k < f.rows(); ++k)
    for (int e = 0; e < 3; ++e) ++directed[{f(k, e), f(k, (e + 1) % 3)}];
  for (const auto& [edge, count] : directed) {
    EXPECT_EQ(count, 1) << edge.first << "->" << edge.second;
    const auto rev = directed.find({edge.second, edge.first});
    ASSERT_NE(rev, directed.end()) << "open edge " << edge.first << "-" << edge.second;
  }
  const double volume = (hi - lo).prod();
  EXPECT_NEAR(enclosed_volume(m.vertices, f), volume, 1e-12 * volume);
  for (Index k = 0; k < f.rows(); ++k) {
    const Vec3 a = row(m.vertices, f(k, 0)), b = row(m.vertices, f(k, 1)), c = row(m.vertices, f(k, 2));
    const Vec3 n = (b - a).cross(c - a);
    // Away from the tetrahedron's fourth vertex, and on the box boundary.
    int fourth = -1;
    for (int i = 0; i < 4; ++i) {
      const int v = m.tetrahedra(owner[static_cast<std::size_t>(k)], i);
      if (v != f(k, 0) && v != f(k, 1) && v != f(k, 2)) fourth = v;
    }
    ASSERT_GE(fourth, 0) << "face " << k << " is not a face of its tetrahedron";
    EXPECT_LT(n.dot(row(m.vertices, fourth) - a), 0.0) << "face " << k;
    const Vec3 centroid = (a + b + c) / 3.0;
    const double to_boundary = std::min((centroid - lo).minCoeff(), (hi - centroid).minCoeff());
    EXPECT_NEAR(to_boundary, 0.0, 1e-12) << "face " << k;
  }
  // Deterministic order: increasing owner tetrahedron.
  for (std::size_t k = 1; k < owner.size(); ++k) EXPECT_LE(owner[k - 1], owner[k]);
}

TEST(CollisionBoundaryFaces, GeometricOrientationHandlesInvertedTetrahedra) {
  const Mesh m = box_tetrahedra(Vec3(0, 0, 0), Vec3(1, 2, 3), 2, 2, 2);
  Tetrahedra flipped = m.tetrahedra;
  for (Index e = 0; e < flipped.rows(); e += 2) std::swap(flipped(e, 1), flipped(e, 2));
  EXPECT_NEAR(enclosed_volume(m.vertices, boundary_faces(m.vertices, flipped)), 6.0, 1e-12);
  EXPECT_NEAR(enclosed_volume(m.vertices, boundary_faces(m.vertices, m.tetrahedra)), 6.0, 1e-12);
  // The topology-only version trusts the positive orientation: all flipped gives an inward surface.
  Tetrahedra all_flipped = m.tetrahedra;
  all_flipped.col(1).swap(all_flipped.col(2));
  EXPECT_NEAR(enclosed_volume(m.vertices, boundary_faces(all_flipped)), -6.0, 1e-12);
}

TEST(CollisionBoundaryFaces, SingleTetrahedronAndBadInput) {
  Tetrahedra one(1, 4);
  one << 0, 1, 2, 3;
  Positions x(4, 3);
  x << 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1;
  const Triangles f = boundary_faces(one);
  ASSERT_EQ(f.rows(), 4);
  EXPECT_NEAR(enclosed_volume(x, f), 1.0 / 6.0, 1e-15);

  Tetrahedra three(3, 4);  // three tetrahedra on face (0, 1, 2)
  three << 0, 1, 2, 3, 0, 2, 1, 4, 0, 1, 2, 5;
  EXPECT_THROW(boundary_faces(three), InputError);
  Tetrahedra repeated(1, 4);
  repeated << 0, 1, 1, 3;
  EXPECT_THROW(boundary_faces(repeated), InputError);
  Tetrahedra negative(1, 4);
  negative << 0, -1, 2, 3;
  EXPECT_THROW(boundary_faces(negative), InputError);
  Tetrahedra too_big(1, 4);
  too_big << 0, 1, 2, 4;
  EXPECT_THROW(boundary_faces(x, too_big), InputError);
  EXPECT_EQ(boundary_faces(Tetrahedra(0, 4)).rows(), 0);
}

}  // namespace
}  // namespace isoneedle
