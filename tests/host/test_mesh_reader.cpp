// Readers against SOFA's liver files (tests/data/sofa/, counts measured in its NOTICE) and small
// synthetic files for every other format variant (tests/data/mesh/, made with gmsh and meshio).
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>

#include "isoneedle/core/error.hpp"
#include "isoneedle/core/mesh_check.hpp"
#include "isoneedle/host/mesh_reader.hpp"

namespace isoneedle::host {
namespace {

const std::filesystem::path k_liver = std::filesystem::path(ISONEEDLE_SOURCE_DIR) / "tests/data/sofa";
const std::filesystem::path k_data = std::filesystem::path(ISONEEDLE_SOURCE_DIR) / "tests/data/mesh";

// SOFA's liver files, shipped in tests/data/sofa/ (origin and LGPL-2.1 licence: its NOTICE).
std::filesystem::path liver_file(const char* name) { return k_liver / name; }

TEST(MeshReader, LiverMshV1) {
  MeshReadInfo info;
  const Mesh m = read_mesh(liver_file("liver.msh"), &info);
  EXPECT_EQ(info.format, "MSH 1 ASCII");
  EXPECT_EQ(m.vertices.rows(), 181);
  EXPECT_EQ(m.tetrahedra.rows(), 596);
  EXPECT_EQ(m.triangles.rows(), 0);
  EXPECT_EQ(info.skipped_total(), 0u);
  const TetrahedronReport tets = check_tetrahedra(m);
  EXPECT_TRUE(tets.inverted.empty());
  EXPECT_TRUE(tets.degenerate.empty());
  EXPECT_GT(tets.total_volume, 0.0);
  EXPECT_NO_THROW(require_valid_volume_mesh(m));
  // First node of the file, exactly as printed.
  EXPECT_EQ(m.vertices(0, 0), -0.979259);
  EXPECT_EQ(m.vertices(0, 1), 2.23512);
  // First element "1 4 1 1 4 128 141 138 142": ids are 1-based and dense here.
  EXPECT_EQ(m.tetrahedra(0, 0), 127);
  EXPECT_EQ(m.tetrahedra(0, 3), 141);
}

TEST(MeshReader, Liver2MshV1SparseIdsAndRegions) {
  const Mesh m = read_msh(liver_file("liver2.msh"));
  EXPECT_EQ(m.vertices.rows(), 507);
  EXPECT_EQ(m.tetrahedra.rows(), 1493);
  EXPECT_EQ(m.triangles.rows(), 860);
  EXPECT_EQ(m.edges.rows(), 71);
  EXPECT_EQ(std::set<int>(m.tetrahedron_regions.begin(), m.tetrahedron_regions.end()), std::set<int>{2});
  // Node id 2 is the first node: dense index 0, coordinates as printed.
  EXPECT_EQ(m.vertices(0, 0), 0.3708951229648599);
  EXPECT_EQ(m.vertices.rows(), static_cast<Index>(m.vertices.rows()));
  EXPECT_TRUE(check_mesh_structure(m).ok());
}

TEST(MeshReader, LiverSmoothObj) {
  const Mesh m = read_mesh(liver_file("liver-smooth.obj"));
  EXPECT_EQ(m.vertices.rows(), 2194);
  EXPECT_EQ(m.triangles.rows(), 4384);
  const SurfaceReport s = check_surface(m.vertices, m.triangles);
  EXPECT_TRUE(s.closed());
  EXPECT_TRUE(s.consistently_oriented());
  EXPECT_EQ(s.components, 1);
  EXPECT_GT(s.signed_volume, 0.0);  // outward normals
  // First face "f 1//1 2194//2 1375//3".
  EXPECT_EQ(m.triangles(0, 0), 0);
  EXPECT_EQ(m.triangles(0, 1), 2193);
  EXPECT_EQ(m.triangles(0, 2), 1374);
}

TEST(MeshReader, LiverVtkBinaryBigEndianPolydata) {
  MeshReadInfo info;
  const Mesh m = read_mesh(liver_file("liver.vtk"), &info);
  EXPECT_EQ(info.format, "VTK 3.0 BINARY POLYDATA");
  EXPECT_EQ(m.vertices.rows(), 5008);
  EXPECT_EQ(m.triangles.rows(), 10000);
  const SurfaceReport s = check_surface(m.vertices, m.triangles);
  EXPECT_EQ(s.components, 4);  // main shell + 3 degenerate shells
  EXPECT_LT(s.signed_volume, 0.0);  // inward-facing
  const Eigen::RowVector3d extent = m.vertices.colwise().maxCoeff() - m.vertices.colwise().minCoeff();
  EXPECT_NEAR(extent(0), 194.0, 3.0);
  EXPECT_NEAR(extent(1), 154.0, 3.0);
  EXPECT_NEAR(extent(2), 156.0, 3.0);
}


// ---- the synthetic cube in every other variant (tests/data/mesh/make_test_meshes.py) ----

const Mesh& cube_reference() {
  static const Mesh m = read_mesh(k_data / "cube_msh22_binary.msh");
  return m;
}

void expect_same_cube(const Mesh& m, bool bit_exact) {
  const Mesh& ref = cube_reference();
  ASSERT_EQ(m.vertices.rows(), 45);
  ASSERT_EQ(m.tetrahedra.rows(), 100);
  ASSERT_EQ(m.triangles.rows(), 84);
  EXPECT_EQ(m.edges.rows(), 0);
  if (bit_exact) {
    EXPECT_TRUE(m.vertices == ref.vertices);
  } else {
    EXPECT_LT((m.vertices - ref.vertices).cwiseAbs().maxCoeff(), 1e-11);
  }
  EXPECT_TRUE(m.tetrahedra == ref.tetrahedra);
  EXPECT_TRUE(m.triangles == ref.triangles);
  EXPECT_NO_THROW(require_valid_volume_mesh(m));
  const SurfaceReport s = check_surface(m.vertices, m.triangles);
  EXPECT_TRUE(s.closed());
  EXPECT_NEAR(check_tetrahedra(m).total_volume, 1.0, 1e-12);
}

class CubeMsh : public ::testing::TestWithParam<std::pair<const char*, const char*>> {};

TEST_P(CubeMsh, CountsRegionsAndGeometry) {
  MeshReadInfo info;
  const Mesh m = read_mesh(k_data / GetParam().first, &info);
  EXPECT_EQ(info.format, GetParam().second);
  expect_same_cube(m, std::string(GetParam().first).find("binary") != std::string::npos);
  EXPECT_EQ(std::set<int>(m.tetrahedron_regions.begin(), m.tetrahedron_regions.end()), std::set<int>{7});
  EXPECT_EQ(std::set<int>(m.triangle_regions.begin(), m.triangle_regions.end()), std::set<int>{3});
  EXPECT_EQ(info.skipped_total(), 1u);  // the physical point
  EXPECT_EQ(info.skipped.count("gmsh type 15 (point)"), 1u);
}

INSTANTIATE_TEST_SUITE_P(Variants, CubeMsh,
                         ::testing::Values(std::pair{"cube_msh22_ascii.msh", "MSH 2.2 ASCII"},
                                           std::pair{"cube_msh22_binary.msh", "MSH 2.2 binary"},
                                           std::pair{"cube_msh41_ascii.msh", "MSH 4.1 ASCII"},
                                           std::pair{"cube_msh41_binary.msh", "MSH 4.1 binary"}));

class CubeVtk : public ::testing::TestWithParam<std::pair<const char*, const char*>> {};

TEST_P(CubeVtk, SameMeshAsTheMshReference) {
  MeshReadInfo info;
  const Mesh m = read_mesh(k_data / GetParam().first, &info);
  EXPECT_EQ(info.format, GetParam().second);
  // meshio writes legacy ASCII with repr() (shortest round trip, bit-exact) but VTU ascii with
  // 12 significant digits.
  expect_same_cube(m, std::string(GetParam().first) != "cube_ascii.vtu");
  EXPECT_EQ(info.skipped_total(), 0u);
}

INSTANTIATE_TEST_SUITE_P(
    Variants, CubeVtk,
    ::testing::Values(std::pair{"cube_vtk42_ascii.vtk", "VTK 4.2 ASCII UNSTRUCTURED_GRID"},
                      std::pair{"cube_vtk42_binary.vtk", "VTK 4.2 BINARY UNSTRUCTURED_GRID"},
                      std::pair{"cube_vtk51_ascii.vtk", "VTK 5.1 ASCII UNSTRUCTURED_GRID"},
                      std::pair{"cube_ascii.vtu", "VTU (LittleEndian, header UInt32) ascii"},
                      std::pair{"cube_base64.vtu", "VTU (LittleEndian, header UInt32) binary"},
                      std::pair{"cube_base64_uint64.vtu", "VTU (LittleEndian, header UInt64) binary"},
                      std::pair{"cube_appended_raw.vtu", "VTU (LittleEndian, header UInt64) appended"}));

TEST(MeshReader, ExtensionDispatchIsCaseInsensitive) {
  EXPECT_EQ(mesh_format_from_extension("a/B.MSH"), MeshFormat::msh);
  EXPECT_EQ(mesh_format_from_extension("x.Vtu"), MeshFormat::vtu);
  EXPECT_EQ(mesh_format_from_extension("x.OBJ"), MeshFormat::obj);
  EXPECT_EQ(mesh_format_from_extension("x.vtk"), MeshFormat::vtk);
  EXPECT_EQ(mesh_format_from_extension("x.Stl"), MeshFormat::stl);
  EXPECT_THROW(mesh_format_from_extension("x.ply"), InputError);
  EXPECT_THROW(read_mesh(k_data / "does_not_exist.msh"), InputError);
}

TEST(MeshReader, ObjFaceVariantsNegativeIndicesAndFans) {
  const std::string obj =
      "# comment\nmtllib a.mtl\no thing\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0 1.0\nvn 0 0 1\nvt 0 0\n"
      "g grp\ns off\nusemtl m\nf 1 2 3\nf 1/1 3/1 4/1\nf 1//1 2//1 3//1\nf 1/1/1 2/1/1 3/1/1 4/1/1\nf -4 -3 -2 # tail\n"
      "l 1 2 3\n";
  const Mesh m = read_mesh_from_memory(obj, MeshFormat::obj, "mem.obj");
  ASSERT_EQ(m.vertices.rows(), 4);
  ASSERT_EQ(m.triangles.rows(), 6);  // 1 + 1 + 1 + 2 (quad fan) + 1
  EXPECT_EQ(m.triangles.row(1), Eigen::RowVector3i(0, 2, 3));
  EXPECT_EQ(m.triangles.row(3), Eigen::RowVector3i(0, 1, 2));
  EXPECT_EQ(m.triangles.row(4), Eigen::RowVector3i(0, 2, 3));
  EXPECT_EQ(m.triangles.row(5), Eigen::RowVector3i(0, 1, 2));
  EXPECT_EQ(m.edges.rows(), 2);
  EXPECT_EQ(m.source, "mem.obj");
}

TEST(MeshReader, VtkPolydataFieldDataAndPolygonsAscii) {
  const std::string vtk =
      "# vtk DataFile Version 3.0\nquad and line\nASCII\nDATASET POLYDATA\n"
      "FIELD FieldData 2\nTIME 1 1 double\n0.5\nNAMES 2 1 int\n1 2\n"
      "POINTS 5 float\n0 0 0 1 0 0 1 1 0 0 1 0 2 2 2\nVERTICES 1 2\n1 4\n"
      "LINES 1 4\n3 0 1 4\nPOLYGONS 2 9\n4 0 1 2 3\n3 0 2 4\n"
      "POINT_DATA 5\nSCALARS s float 1\nLOOKUP_TABLE default\n0 0 0 0 0\n";
  MeshReadInfo info;
  const Mesh m = read_mesh_from_memory(vtk, MeshFormat::vtk, "mem.vtk", &info);
  EXPECT_EQ(m.vertices.rows(), 5);
  EXPECT_EQ(m.triangles.rows(), 3);
  EXPECT_EQ(m.edges.rows(), 2);
  EXPECT_EQ(m.triangles.row(1), Eigen::RowVector3i(0, 2, 3));
  EXPECT_EQ(info.skipped.at("VTK vertices"), 1u);
}

TEST(MeshReader, VtkUnstructuredSkipsOtherCellTypes) {
  const std::string vtk =
      "# vtk DataFile Version 2.0\nhex\nASCII\nDATASET UNSTRUCTURED_GRID\nPOINTS 8 double\n"
      "0 0 0 1 0 0 1 1 0 0 1 0 0 0 1 1 0 1 1 1 1 0 1 1\nCELLS 3 16\n8 0 1 2 3 4 5 6 7\n4 0 1 3 4\n1 7\n"
      "CELL_TYPES 3\n12\n10\n1\n";
  MeshReadInfo info;
  const Mesh m = read_mesh_from_memory(vtk, MeshFormat::vtk, "mem.vtk", &info);
  EXPECT_EQ(m.tetrahedra.rows(), 1);
  EXPECT_EQ(info.skipped.at("VTK cell type 12"), 1u);
  EXPECT_EQ(info.skipped.at("VTK cell type 1"), 1u);
}

}  // namespace
}  // namespace isoneedle::host
