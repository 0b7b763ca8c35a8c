// Geometric and topological mesh checks on small hand-made meshes with known answers.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>

#include "isoneedle/core/error.hpp"
#include "isoneedle/core/mesh_check.hpp"
#include "support/seeded.hpp"

namespace isoneedle {
namespace {

// The unit right tetrahedron (0, e1, e2, e3) and its four boundary triangles, normals outward.
Mesh unit_tetrahedron() {
  Mesh m;
  m.vertices.resize(4, 3);
  m.vertices << 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1;
  m.tetrahedra.resize(1, 4);
  m.tetrahedra << 0, 1, 2, 3;
  m.triangles.resize(4, 3);
  m.triangles << 0, 2, 1, 0, 1, 3, 0, 3, 2, 1, 2, 3;
  m.tetrahedron_regions = {0};
  m.triangle_regions = {0, 0, 0, 0};
  return m;
}

TEST(MeshCheck, SignedVolumeAndOrientation) {
  const Vec3 a(0, 0, 0), b(1, 0, 0), c(0, 1, 0), d(0, 0, 1);
  EXPECT_DOUBLE_EQ(tetrahedron_signed_volume(a, b, c, d), 1.0 / 6.0);
  EXPECT_DOUBLE_EQ(tetrahedron_signed_volume(a, c, b, d), -1.0 / 6.0);
  EXPECT_EQ(tetrahedron_signed_volume(a, b, c, Vec3(0.3, 0.3, 0.0)), 0.0);
}

TEST(MeshCheck, MeanRatioIsOneForRegularZeroForFlatAndInvariant) {
  const Vec3 a(1, 1, 1), b(1, -1, -1), c(-1, 1, -1), d(-1, -1, 1);  // regular
  EXPECT_NEAR(tetrahedron_mean_ratio(a, b, c, d), 1.0, 1e-14);
  EXPECT_LT(tetrahedron_mean_ratio(a, b, c, (a + b + c) / 3.0), 1e-9);  // flat up to rounding
  EXPECT_EQ(tetrahedron_mean_ratio(a, b, c, Vec3(std::nan(""), 0, 0)), 0.0);
  SEEDED_RNG(rng);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  for (int trial = 0; trial < 20; ++trial) {
    const Vec3 p[4] = {Vec3(u(rng), u(rng), u(rng)), Vec3(u(rng), u(rng), u(rng)), Vec3(u(rng), u(rng), u(rng)),
                       Vec3(u(rng), u(rng), u(rng))};
    const double q = tetrahedron_mean_ratio(p[0], p[1], p[2], p[3]);
    EXPECT_GE(q, 0.0);
    EXPECT_LE(q, 1.0);
    const Mat3 r = Quat(u(rng), u(rng), u(rng), u(rng)).normalized().toRotationMatrix();
    const double s = 0.1 + std::abs(u(rng)) * 10.0;
    const Vec3 t(u(rng), u(rng), u(rng));
    auto map = [&](const Vec3& x) -> Vec3 { return s * (r * x) + t; };
    EXPECT_NEAR(tetrahedron_mean_ratio(map(p[0]), map(p[1]), map(p[2]), map(p[3])), q, 1e-9);
    EXPECT_NEAR(tetrahedron_mean_ratio(p[1], p[0], p[2], p[3]), q, 1e-12);  // orientation-blind
  }
}

TEST(MeshCheck, StructureFindsIndexNanRepeatAndRegionProblems) {
  Mesh m = unit_tetrahedron();
  EXPECT_TRUE(check_mesh_structure(m).ok());
  m.tetrahedra(0, 3) = 4;
  m.triangles(1, 2) = 0;
  m.vertices(2, 1) = std::numeric_limits<double>::quiet_NaN();
  m.triangle_regions.pop_back();
  const MeshStructureReport r = check_mesh_structure(m);
  EXPECT_EQ(r.problem_count, 4);
  ASSERT_EQ(r.problems.size(), 4u);
  EXPECT_EQ(r.problems[0], "vertex 2 has a non-finite coordinate (NaN)");
  EXPECT_EQ(r.problems[1], "tetrahedron 0 references vertex 4, mesh has 4 vertices");
  EXPECT_EQ(r.problems[2], "triangle 1 repeats vertex 0");
  EXPECT_EQ(check_mesh_structure(m, 1).problems.size(), 1u);
  EXPECT_EQ(check_mesh_structure(m, 1).problem_count, 4);
}

TEST(MeshCheck, TetrahedraReportInvertedAndDegenerate) {
  Mesh m = unit_tetrahedron();
  m.vertices.conservativeResize(5, 3);
  m.vertices.row(4) << 1, 1, 0;
  m.tetrahedra.resize(3, 4);
  m.tetrahedra << 0, 1, 2, 3, 0, 2, 1, 3, 0, 1, 4, 2;
  m.tetrahedron_regions = {0, 0, 0};
  const TetrahedronReport r = check_tetrahedra(m);
  EXPECT_EQ(r.inverted, std::vector<Index>{1});
  EXPECT_EQ(r.degenerate, std::vector<Index>{2});
  EXPECT_DOUBLE_EQ(r.signed_volumes(0), 1.0 / 6.0);
  EXPECT_EQ(r.qualities(2), 0.0);
  EXPECT_FALSE(r.ok());
  EXPECT_THROW(require_valid_volume_mesh(m), InputError);
}

TEST(MeshCheck, ClosedSurfaceOfATetrahedron) {
  const Mesh m = unit_tetrahedron();
  const SurfaceReport s = check_surface(m.vertices, m.triangles);
  EXPECT_TRUE(s.closed());
  EXPECT_TRUE(s.consistently_oriented());
  EXPECT_EQ(s.components, 1);
  EXPECT_DOUBLE_EQ(s.signed_volume, 1.0 / 6.0);
}

TEST(MeshCheck, SurfaceDefects) {
  Mesh m = unit_tetrahedron();
  Triangles flipped = m.triangles;
  std::swap(flipped(0, 1), flipped(0, 2));
  const SurfaceReport f = check_surface(m.vertices, flipped);
  EXPECT_TRUE(f.closed());
  EXPECT_EQ(f.inconsistent_edges, 3);
  EXPECT_FALSE(f.consistently_oriented());

  const Triangles open = m.triangles.topRows(3);
  const SurfaceReport o = check_surface(m.vertices, open);
  EXPECT_EQ(o.boundary_edges, 3);
  EXPECT_FALSE(o.closed());

  Triangles fin(5, 3);
  fin << m.triangles, 0, 1, 2;  // a fifth triangle on edge (0, 1): three triangles share edges
  const SurfaceReport n = check_surface(m.vertices, fin);
  EXPECT_GT(n.non_manifold_edges, 0);
  EXPECT_FALSE(n.closed());

  // Inward normals: negative enclosed volume.
  Triangles inward = m.triangles;
  inward.col(1).swap(inward.col(2));
  EXPECT_DOUBLE_EQ(surface_signed_volume(m.vertices, inward), -1.0 / 6.0);
}

TEST(MeshCheck, ComponentsOfTwoDisjointShells) {
  Mesh m = unit_tetrahedron();
  Positions v(8, 3);
  v << m.vertices, m.vertices.rowwise() + Eigen::RowVector3d(5, 0, 0);
  Triangles t(8, 3);
  t << m.triangles, m.triangles.array() + 4;
  const SurfaceReport s = check_surface(v, t);
  EXPECT_EQ(s.components, 2);
  EXPECT_EQ(s.component_of, (std::vector<int>{0, 0, 0, 0, 1, 1, 1, 1}));
  EXPECT_DOUBLE_EQ(s.signed_volume, 2.0 / 6.0);
}

TEST(MeshCheck, RequireValidVolumeMesh) {
  Mesh m = unit_tetrahedron();
  m.source = "t.msh";
  EXPECT_NO_THROW(require_valid_volume_mesh(m));
  std::swap(m.tetrahedra(0, 0), m.tetrahedra(0, 1));
  try {
    require_valid_volume_mesh(m);
    FAIL();
  } catch (const InputError& e) {
    EXPECT_EQ(e.where(), "t.msh tetrahedron 0");
  }
  EXPECT_EQ(require_valid_volume_mesh(m, true), 1);
  EXPECT_GT(check_tetrahedra(m).signed_volumes(0), 0.0);
  Mesh empty;
  EXPECT_THROW(require_valid_volume_mesh(empty), InputError);
  m.tetrahedra(0, 0) = 9;
  EXPECT_THROW(require_valid_volume_mesh(m, true), InputError);
}

}  // namespace
}  // namespace isoneedle
