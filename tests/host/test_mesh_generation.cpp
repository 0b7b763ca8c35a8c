// Surface cleaning, gmsh-driven tetrahedral meshing (needs Debian's gmsh on PATH), skin patches,
// and the meshes shipped in data/meshes/.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <string>

#include "isoneedle/core/error.hpp"
#include "isoneedle/core/mesh_check.hpp"
#include "isoneedle/host/mesh_generation.hpp"
#include "isoneedle/host/mesh_reader.hpp"

namespace fs = std::filesystem;
using namespace isoneedle;

namespace {

/// An inward-oriented unit box, a zero-volume closed shell (a flattened tetrahedron: four coplanar
/// points, 4 triangles) and one degenerate triangle (repeated vertex).
Mesh dirty_surface() {
  Mesh box = host::box_surface(Vec3::Zero(), Vec3(2, 1, 1));
  box.triangles.col(1).swap(box.triangles.col(2));  // inward normals
  Mesh m;
  m.source = "synthetic";
  m.vertices.resize(12 + 4, 3);
  m.vertices.topRows(8) = box.vertices;
  m.vertices.row(8) << 5, 5, 5;  // used only by the degenerate triangle
  m.vertices.row(9) << 5, 6, 5;
  m.vertices.row(10) << 6, 6, 5;
  m.vertices.row(11) << 6, 5, 5;
  m.vertices.row(12) << 9, 9, 9;  // flat shell: all in the plane z = 9
  m.vertices.row(13) << 10, 9, 9;
  m.vertices.row(14) << 9, 10, 9;
  m.vertices.row(15) << 9.25, 9.25, 9;
  m.triangles.resize(12 + 1 + 4, 3);
  m.triangles.topRows(12) = box.triangles;
  m.triangles.row(12) << 8, 9, 9;
  m.triangles.row(13) << 12, 13, 14;
  m.triangles.row(14) << 12, 15, 13;
  m.triangles.row(15) << 13, 15, 14;
  m.triangles.row(16) << 14, 15, 12;
  return m;
}

fs::path shipped(const std::string& name) { return fs::path(ISONEEDLE_SOURCE_DIR) / "data" / "meshes" / name; }

}  // namespace

TEST(SurfaceCleaning, KeepsLargestComponentOutward) {
  host::SurfaceCleaning c;
  const Mesh clean = host::clean_closed_surface(dirty_surface(), &c);
  EXPECT_EQ(c.degenerate_triangles, 1);
  EXPECT_EQ(c.components, 2);
  EXPECT_EQ(c.dropped_triangles, 4);
  EXPECT_TRUE(c.flipped);
  EXPECT_EQ(clean.vertices.rows(), 8);
  EXPECT_EQ(clean.triangles.rows(), 12);
  EXPECT_NEAR(surface_signed_volume(clean.vertices, clean.triangles), 2.0, 1e-12);
  const SurfaceReport s = check_surface(clean.vertices, clean.triangles);
  EXPECT_TRUE(s.closed());
  EXPECT_TRUE(s.consistently_oriented());
}

TEST(SurfaceCleaning, OutwardSurfaceIsNotFlipped) {
  host::SurfaceCleaning c;
  const Mesh clean = host::clean_closed_surface(host::box_surface(Vec3::Zero(), Vec3::Ones()), &c);
  EXPECT_FALSE(c.flipped);
  EXPECT_EQ(clean.triangles, host::box_surface(Vec3::Zero(), Vec3::Ones()).triangles);
}

TEST(SurfaceCleaning, OpenSurfaceIsAnInputError) {
  Mesh open = host::box_surface(Vec3::Zero(), Vec3::Ones());
  open.source = "open.obj";
  open.triangles.conservativeResize(10, 3);  // remove the x = hi face
  open.triangle_regions.resize(10);
  try {
    host::clean_closed_surface(open);
    FAIL() << "an open surface was accepted";
  } catch (const InputError& e) {
    EXPECT_EQ(e.where(), "open.obj");
    EXPECT_NE(std::string(e.what()).find("4 boundary edges"), std::string::npos) << e.what();
  }
}

TEST(MeshMake, BoxHitsVertexTargetWithPositiveTetrahedra) {
  host::TetMeshOptions options;
  options.target_vertices = 350;  // away from the jump at 4|5 edge segments (~250|~350)
  options.tolerance = 0.1;
  options.feature_angle_deg = 40;  // as `mesh box`: the box's 90-degree edges stay sharp
  host::TetMeshReport report;
  const Mesh m = host::make_tetrahedral_mesh(host::box_surface(Vec3::Zero(), Vec3(2, 1, 1)), options, &report);
  EXPECT_TRUE(report.within_tolerance);
  EXPECT_NEAR(static_cast<double>(m.vertices.rows()), 350.0, 35.0);
  ASSERT_GT(m.tetrahedra.rows(), 0);
  const TetrahedronReport t = check_tetrahedra(m);
  EXPECT_TRUE(t.inverted.empty());
  EXPECT_TRUE(t.degenerate.empty());
  EXPECT_GT(t.signed_volumes.minCoeff(), 0.0);
  EXPECT_NEAR(t.total_volume, 2.0, 1e-9);
  EXPECT_EQ(m.tetrahedron_regions, std::vector<int>(static_cast<std::size_t>(m.tetrahedra.rows()), 1));
  const SurfaceReport s = check_surface(m.vertices, m.triangles);  // boundary triangles, region 2
  EXPECT_TRUE(s.closed());
  EXPECT_TRUE(s.consistently_oriented());
  EXPECT_NEAR(s.signed_volume, 2.0, 1e-9);
  EXPECT_FALSE(fs::exists(report.work_dir));  // temporary files removed
}

TEST(MeshMake, OpenSurfaceIsAnInputError) {
  Mesh open = host::box_surface(Vec3::Zero(), Vec3::Ones());
  open.triangles.conservativeResize(11, 3);
  open.triangle_regions.resize(11);
  host::TetMeshOptions options;
  options.target_vertices = 100;
  EXPECT_THROW(host::make_tetrahedral_mesh(open, options), InputError);
}

TEST(MeshMake, MissingGmshIsAnError) {
  host::TetMeshOptions options;
  options.target_vertices = 100;
  options.gmsh = "/nonexistent/gmsh";
  EXPECT_THROW(host::make_tetrahedral_mesh(host::box_surface(Vec3::Zero(), Vec3::Ones()), options), Error);
}

/// Runs f, expects an InputError whose where() is `option`.
template <class F>
void expect_option_error(F&& f, const std::string& option) {
  try {
    f();
    ADD_FAILURE() << option << ": no error";
  } catch (const InputError& e) {
    EXPECT_EQ(e.where(), option) << e.what();
  }
}

TEST(MeshMake, OptionsOutOfRangeAreInputErrorsNamingTheOption) {
  const Mesh box = host::box_surface(Vec3::Zero(), Vec3::Ones());
  const double nan = std::nan(""), inf = HUGE_VAL;
  auto expect = [&](auto change, const std::string& option) {
    host::TetMeshOptions options;
    options.target_vertices = 100;
    options.gmsh = "/nonexistent/gmsh";  // checked before gmsh would run: an InputError, not "cannot run gmsh"
    change(options);
    expect_option_error([&] { host::make_tetrahedral_mesh(box, options); }, option);
    expect_option_error([&] { host::check_tet_mesh_options(options); }, option);
  };
  expect([](host::TetMeshOptions& o) { o.max_runs = 0; }, "--max-runs");
  expect([](host::TetMeshOptions& o) { o.max_runs = -3; }, "--max-runs");
  expect([](host::TetMeshOptions& o) { o.max_runs = 1000; }, "--max-runs");
  expect([&](host::TetMeshOptions& o) { o.tolerance = nan; }, "--tolerance");
  expect([&](host::TetMeshOptions& o) { o.tolerance = inf; }, "--tolerance");
  expect([](host::TetMeshOptions& o) { o.tolerance = 1.0; }, "--tolerance");
  expect([&](host::TetMeshOptions& o) { o.feature_angle_deg = nan; }, "--feature-angle");
  expect([](host::TetMeshOptions& o) { o.feature_angle_deg = 400; }, "--feature-angle");
  expect([&](host::TetMeshOptions& o) { o.initial_size = inf; }, "--initial-size");
  expect([&](host::TetMeshOptions& o) { o.initial_size = nan; }, "--initial-size");
  expect([](host::TetMeshOptions& o) { o.initial_size = -1; }, "--initial-size");
  expect([](host::TetMeshOptions& o) { o.target_vertices = 5; }, "--vertices");
  expect([](host::TetMeshOptions& o) { o.target_vertices = 1'000'000'000; }, "--vertices");
  EXPECT_THROW(host::box_surface(Vec3::Zero(), Vec3(inf, 1, 1)), InputError);
  EXPECT_THROW(host::box_surface(Vec3(nan, 0, 0), Vec3::Ones()), InputError);
}

TEST(SkinPatch, OptionsOutOfRangeAreInputErrorsNamingTheOption) {
  const Mesh organ = host::box_surface(Vec3(0, 0, 0), Vec3(40, 10, 30));
  const double nan = std::nan(""), inf = HUGE_VAL;
  auto expect = [&](auto change, const std::string& option) {
    host::SkinPatchOptions options;
    change(options);
    expect_option_error([&] { host::make_skin_patch(organ, options); }, option);
  };
  expect([&](host::SkinPatchOptions& o) { o.offset = nan; }, "--offset");
  expect([&](host::SkinPatchOptions& o) { o.offset = inf; }, "--offset");
  expect([](host::SkinPatchOptions& o) { o.offset = -1; }, "--offset");
  expect([&](host::SkinPatchOptions& o) { o.margin = nan; }, "--margin");
  expect([&](host::SkinPatchOptions& o) { o.margin = -inf; }, "--margin");
  expect([](host::SkinPatchOptions& o) { o.smoothing = 100'000'000; }, "--smoothing");
  expect([](host::SkinPatchOptions& o) { o.smoothing = -1; }, "--smoothing");
  expect([](host::SkinPatchOptions& o) { o.cells_u = 0; }, "--cells-u");
  expect([](host::SkinPatchOptions& o) { o.cells_v = 100'000; }, "--cells-v");
  expect([&](host::SkinPatchOptions& o) { o.side = Vec3(nan, 1, 0); }, "--side");
  expect([&](host::SkinPatchOptions& o) { o.side = Vec3(inf, 1, 0); }, "--side");
  expect([](host::SkinPatchOptions& o) { o.side = Vec3::Zero(); }, "--side");
  host::SkinPatchOptions edge;  // the limits themselves are accepted
  edge.smoothing = host::max_skin_smoothing;
  edge.offset = 0;
  edge.margin = 0;
  edge.cells_u = edge.cells_v = 4;
  EXPECT_NO_THROW(host::make_skin_patch(organ, edge));
}

TEST(SkinPatch, DrapedAboveTheOrganWithOutwardNormals) {
  const Mesh organ = host::box_surface(Vec3(0, 0, 0), Vec3(40, 10, 30));
  host::SkinPatchOptions options;
  options.offset = 2.0;
  options.margin = 5.0;
  const Mesh skin = host::make_skin_patch(organ, options);
  EXPECT_EQ(skin.triangles.rows(), 1836);
  EXPECT_EQ(skin.vertices.rows(), 35 * 28);
  // The patch spans the organ's x-z extent plus the margin (x is the longer extent, 34 cells).
  EXPECT_NEAR(skin.vertices.col(0).minCoeff(), -5.0, 1e-9);
  EXPECT_NEAR(skin.vertices.col(0).maxCoeff(), 45.0, 1e-9);
  EXPECT_NEAR(skin.vertices.col(2).maxCoeff() - skin.vertices.col(2).minCoeff(), 40.0, 1e-9);
  // Over a flat top the draped height is exactly top + offset; nowhere below it over the organ.
  for (Index i = 0; i < skin.vertices.rows(); ++i) {
    const double x = skin.vertices(i, 0), z = skin.vertices(i, 2);
    if (x >= 0 && x <= 40 && z >= 0 && z <= 30) { EXPECT_GE(skin.vertices(i, 1), 12.0 - 1e-9) << "vertex " << i; }
  }
  for (Index f = 0; f < skin.triangles.rows(); ++f) {
    const Vec3 a = skin.vertices.row(skin.triangles(f, 0)).transpose(), b = skin.vertices.row(skin.triangles(f, 1)).transpose(),
               c = skin.vertices.row(skin.triangles(f, 2)).transpose();
    EXPECT_GT((b - a).cross(c - a).y(), 0.0) << "triangle " << f;
  }
  const SurfaceReport s = check_surface(skin.vertices, skin.triangles);
  EXPECT_EQ(s.components, 1);
  EXPECT_TRUE(s.consistently_oriented());
  EXPECT_EQ(s.boundary_edges, 2 * (34 + 27));
}

TEST(SkinPatch, OutsideTheSilhouetteTheHeightIsHarmonic) {
  // With no smoothing the heights off the organ solve the grid's Laplace equation exactly: each is
  // the mean of its four (or fewer, at the border) neighbours.
  const Mesh organ = host::box_surface(Vec3(0, 0, 0), Vec3(40, 10, 30));
  host::SkinPatchOptions options;
  options.offset = 2.0;
  options.margin = 15.0;
  options.smoothing = 0;
  options.cells_u = 60;
  options.cells_v = 50;
  const Mesh skin = host::make_skin_patch(organ, options);
  const int nu = options.cells_u + 1, nv = options.cells_v + 1;
  ASSERT_EQ(skin.vertices.rows(), nu * nv);
  auto y = [&](int i, int j) { return skin.vertices(i + nu * j, 1); };
  int free_nodes = 0;
  for (int j = 0; j < nv; ++j)
    for (int i = 0; i < nu; ++i) {
      const double x = skin.vertices(i + nu * j, 0), z = skin.vertices(i + nu * j, 2);
      if (x >= -1 && x <= 41 && z >= -1 && z <= 31) continue;  // over the organ (and its rim): fixed heights
      double sum = 0;
      int n = 0;
      if (i > 0) sum += y(i - 1, j), ++n;
      if (i + 1 < nu) sum += y(i + 1, j), ++n;
      if (j > 0) sum += y(i, j - 1), ++n;
      if (j + 1 < nv) sum += y(i, j + 1), ++n;
      EXPECT_NEAR(y(i, j), sum / n, 1e-9) << "grid node " << i << ", " << j;
      ++free_nodes;
    }
  EXPECT_GT(free_nodes, nu * nv / 4);
  // Between the organ's top (12 with the clearance) and the mean hit height, never outside.
  EXPECT_LE(skin.vertices.col(1).maxCoeff(), 12.0 + 1e-9);
}

TEST(SkinPatch, TheLargestPatchIsBounded) {
  host::SkinPatchOptions options;
  options.cells_u = host::max_skin_cells + 1;
  EXPECT_THROW(host::check_skin_patch_options(options), InputError);
  options.cells_u = host::max_skin_cells;
  options.smoothing = host::max_skin_smoothing + 1;
  EXPECT_THROW(host::check_skin_patch_options(options), InputError);
}

TEST(ShippedMeshes, LiverMeshesHaveTheirVertexCounts) {
  for (const int n : {500, 1000, 1500, 2000, 5000, 10000}) {
    SCOPED_TRACE("liver_" + std::to_string(n));
    const Mesh m = host::read_mesh(shipped("liver_" + std::to_string(n) + ".msh"));
    EXPECT_NEAR(static_cast<double>(m.vertices.rows()), n, 0.1 * n);
    const TetrahedronReport t = check_tetrahedra(m);
    EXPECT_TRUE(t.ok());
    EXPECT_GT(t.signed_volumes.minCoeff(), 0.0);
    // liver.vtk encloses 1.477e6 mm^3; a re-meshed surface loses a little of it.
    EXPECT_NEAR(t.total_volume, 1.477e6, 0.05 * 1.477e6);
    // The boundary triangles close the volume, facing outward.
    const SurfaceReport s = check_surface(m.vertices, m.triangles);
    EXPECT_TRUE(s.closed());
    EXPECT_TRUE(s.consistently_oriented());
    EXPECT_NEAR(s.signed_volume, t.total_volume, 1e-9 * t.total_volume);
    const Vec3 size = (m.vertices.colwise().maxCoeff() - m.vertices.colwise().minCoeff()).transpose();
    EXPECT_NEAR(size.x(), 194.0, 10.0);  // millimetres: a real-scale human liver
  }
}

TEST(ShippedMeshes, GelBlockAndSkinPatch) {
  const Mesh gel = host::read_mesh(shipped("gel_block.msh"));
  EXPECT_NEAR(static_cast<double>(gel.vertices.rows()), 2000.0, 200.0);
  const TetrahedronReport t = check_tetrahedra(gel);
  EXPECT_TRUE(t.ok());
  EXPECT_NEAR(t.total_volume, 100.0 * 60.0 * 60.0, 1e-6 * 100.0 * 60.0 * 60.0);
  const Mesh skin = host::read_mesh(shipped("skin_patch.msh"));
  EXPECT_EQ(skin.triangles.rows(), 1836);
  EXPECT_EQ(skin.tetrahedra.rows(), 0);
  // Above the liver: the skin's lowest point over the liver is above the liver's surface there.
  const Mesh liver = host::read_mesh(shipped("liver_2000.msh"));
  EXPECT_GT(skin.vertices.col(1).maxCoeff(), liver.vertices.col(1).maxCoeff());
}
