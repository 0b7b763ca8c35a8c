// Mesh writers (MSH 2.2 ASCII/binary, legacy VTK) round-tripped through the readers, and VTU/PVD
// output checked with an independent reader: Python's meshio (Debian python3-meshio).
#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <random>
#include <sstream>
#include <string>

#include "isoneedle/core/error.hpp"
#include "isoneedle/host/mesh_reader.hpp"
#include "isoneedle/host/mesh_writer.hpp"
#include "isoneedle/host/vtu_series.hpp"
#include "support/file_size_limit.hpp"
#include "support/seeded.hpp"

namespace fs = std::filesystem;
using namespace isoneedle;

namespace {

fs::path scratch(const std::string& name) {
  const fs::path dir = fs::path(ISONEEDLE_BINARY_DIR) / "test_scratch" / "mesh_writer";
  fs::create_directories(dir);
  return dir / name;
}

/// A small mixed mesh with awkward coordinates (random doubles: every bit matters) and regions.
Mesh random_mesh(std::mt19937& rng) {
  std::uniform_real_distribution<double> x(-1e3, 1e3);
  Mesh m;
  m.vertices.resize(9, 3);
  for (Index i = 0; i < m.vertices.rows(); ++i)
    for (int k = 0; k < 3; ++k) m.vertices(i, k) = x(rng) / 3.0 * std::pow(10.0, static_cast<double>(i % 5) - 2.0);
  m.tetrahedra.resize(3, 4);
  m.tetrahedra << 0, 1, 2, 3, 1, 2, 3, 4, 5, 6, 7, 8;
  m.tetrahedron_regions = {1, 7, 1};
  m.triangles.resize(2, 3);
  m.triangles << 0, 1, 2, 6, 7, 8;
  m.triangle_regions = {2, 3};
  m.edges.resize(2, 2);
  m.edges << 0, 8, 4, 5;
  m.edge_regions = {5, 0};
  return m;
}

void expect_same_geometry(const Mesh& a, const Mesh& b) {
  ASSERT_EQ(a.vertices.rows(), b.vertices.rows());
  for (Index i = 0; i < a.vertices.rows(); ++i)
    for (int k = 0; k < 3; ++k) EXPECT_EQ(a.vertices(i, k), b.vertices(i, k)) << "vertex " << i << " coordinate " << k;
  EXPECT_EQ(a.tetrahedra, b.tetrahedra);
  EXPECT_EQ(a.triangles, b.triangles);
  EXPECT_EQ(a.edges, b.edges);
}

/// Runs `/usr/bin/python3 -c script` and returns its stdout; the test fails if python or meshio is
/// missing (they are installed by the README's apt command).
std::string run_python(const std::string& script) {
  // One script per test: ctest runs the tests of this file in parallel processes.
  const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
  const fs::path script_file = scratch(std::string("check_") + info->name() + ".py");
  std::ofstream(script_file) << script;
  const std::string command = "/usr/bin/python3 '" + script_file.string() + "' 2>&1";
  FILE* pipe = popen(command.c_str(), "r");
  if (!pipe) {
    ADD_FAILURE() << "cannot start /usr/bin/python3";
    return {};
  }
  std::string out;
  std::array<char, 4096> buffer{};
  while (std::fgets(buffer.data(), static_cast<int>(buffer.size()), pipe)) out += buffer.data();
  const int status = pclose(pipe);
  EXPECT_EQ(status, 0) << "python failed (is python3-meshio installed?):\n" << out;
  return out;
}

host::VtuPiece sample_tissue() {
  Positions rest(5, 3);
  rest << 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1, 1, 1, 1;
  Positions current = rest;
  current(1, 2) = 0.125;  // displacement (0, 0, 0.125) at point 1
  current(4, 0) = 1.5;
  Tetrahedra tets(2, 4);
  tets << 0, 1, 2, 3, 1, 2, 3, 4;
  VectorX von_mises(2);
  von_mises << 1234.5, 0.1 + 0.2;  // 0.30000000000000004: needs all 17 digits
  return host::tissue_piece(rest, current, tets, von_mises);
}

}  // namespace

TEST(MeshWriter, Msh22AsciiRoundTripIsBitExact) {
  SEEDED_RNG(rng);
  Mesh m = random_mesh(rng);
  const fs::path p = scratch("round_trip_ascii.msh");
  host::write_msh22(p, m);
  const Mesh r = host::read_mesh(p);
  expect_same_geometry(m, r);
  EXPECT_EQ(r.tetrahedron_regions, m.tetrahedron_regions);
  EXPECT_EQ(r.triangle_regions, m.triangle_regions);
  EXPECT_EQ(r.edge_regions, m.edge_regions);
}

TEST(MeshWriter, Msh22BinaryRoundTripIsBitExact) {
  SEEDED_RNG(rng);
  Mesh m = random_mesh(rng);
  const fs::path p = scratch("round_trip_binary.msh");
  host::write_msh22(p, m, /*binary=*/true);
  host::MeshReadInfo info;
  const Mesh r = host::read_mesh(p, &info);
  EXPECT_NE(info.format.find("binary"), std::string::npos) << info.format;
  expect_same_geometry(m, r);
  EXPECT_EQ(r.tetrahedron_regions, m.tetrahedron_regions);
  EXPECT_EQ(r.triangle_regions, m.triangle_regions);
  EXPECT_EQ(r.edge_regions, m.edge_regions);
}

TEST(MeshWriter, VtkLegacyRoundTripIsBitExact) {
  SEEDED_RNG(rng);
  Mesh m = random_mesh(rng);
  const fs::path p = scratch("round_trip.vtk");
  host::write_vtk_legacy(p, m);
  const Mesh r = host::read_mesh(p);
  // The legacy VTK reader keeps no regions (it stops at CELL_DATA): geometry and counts only.
  expect_same_geometry(m, r);
}

// A write that fails (the file may not grow: RLIMIT_FSIZE, SIGXFSZ ignored — a full disk,
// injected) is an error naming the file, and leaves neither the file nor a temporary; a link at
// the output's name is replaced by the file, never written through.
TEST(MeshWriter, AFailedWriteLeavesNoFileAndALinkIsNotWrittenThrough) {
  SEEDED_RNG(rng);
  const Mesh m = random_mesh(rng);
  const fs::path dir = scratch("failed_write");
  fs::remove_all(dir);
  fs::create_directories(dir);
  for (const char* name : {"full.msh", "full.vtk", "full.stl"}) {
    std::string where;
    {
      const test::FileSizeLimit full(64);  // every format of this mesh is longer
      try {
        host::write_mesh(dir / name, m);
        ADD_FAILURE() << name << ": a failed write reported success";
      } catch (const InputError& e) {
        where = e.where();
      }
    }
    EXPECT_EQ(where, (dir / name).string());
    EXPECT_FALSE(fs::exists(dir / name)) << name;
  }
  EXPECT_TRUE(fs::is_empty(dir)) << "no temporary may be left";
  const fs::path victim = dir / "victim.txt";
  std::ofstream(victim) << "precious";
  fs::create_symlink(victim, dir / "linked.stl");
  host::write_mesh(dir / "linked.stl", m);
  EXPECT_TRUE(fs::is_regular_file(fs::symlink_status(dir / "linked.stl")));
  EXPECT_EQ(fs::file_size(victim), 8u) << "the link's target must be untouched";
}

TEST(MeshWriter, WriteMeshRejectsUnknownExtension) {
  Mesh m;
  EXPECT_THROW(host::write_mesh(scratch("mesh.xyz"), m), InputError);
}

TEST(MeshWriter, VtuFramesOpenInMeshio) {
  for (const auto encoding : {host::VtuEncoding::ascii, host::VtuEncoding::base64}) {
    const fs::path p = scratch(encoding == host::VtuEncoding::ascii ? "tissue_ascii.vtu" : "tissue_base64.vtu");
    host::VtuPiece piece = sample_tissue();
    piece.point_data.emplace_back("temperature", VectorX::LinSpaced(5, 10.0, 14.0));
    host::write_vtu(p, piece, encoding);
    const std::string out = run_python(
        "import meshio\n"
        "m = meshio.read('" + p.string() + "')\n"
        "print(len(m.points), sum(len(c.data) for c in m.cells), m.cells[0].type)\n"
        "print(repr(float(m.point_data['displacement'][1][2])), repr(float(m.cell_data['von_mises'][0][1])))\n"
        "print(repr(float(m.point_data['temperature'][4])), repr(float(m.points[4][0])))\n");
    EXPECT_EQ(out, "5 2 tetra\n0.125 0.30000000000000004\n14.0 1.5\n") << p;
    // And our own VTU reader gets the same geometry back.
    const Mesh r = host::read_mesh(p);
    EXPECT_EQ(r.vertices, piece.points);
    EXPECT_EQ(r.tetrahedra, piece.tetrahedra);
  }
}

TEST(MeshWriter, NeedleAndConstraintPiecesOpenInMeshio) {
  Positions nodes(4, 3);
  nodes << 0, 0, 0, 0, 0, 1, 0, 0.1, 2, 0, 0.3, 3;
  std::vector<Quat> q(4, Quat::Identity());
  q[2] = Quat(Eigen::AngleAxisd(0.5 * M_PI, Vec3::UnitZ()));  // frame_x of node 2 becomes +y
  const fs::path needle = scratch("needle.vtu");
  host::write_vtu(needle, host::needle_piece(nodes, q));
  const fs::path points = scratch("constraints.vtu");
  host::write_vtu(points, host::point_cloud_piece(nodes.topRows(2)));
  const std::string out = run_python(
      "import meshio\n"
      "n = meshio.read('" + needle.string() + "')\n"
      "print(n.cells[0].type, len(n.cells[0].data), round(float(n.point_data['frame_x'][2][1]), 12),"
      " round(float(n.point_data['frame_z'][0][2]), 12))\n"
      "c = meshio.read('" + points.string() + "')\n"
      "print(c.cells[0].type, len(c.cells[0].data), len(c.points))\n");
  EXPECT_EQ(out, "line 3 1.0 1.0\nvertex 2 2\n");
}

TEST(MeshWriter, PvdSeriesListsEveryFrameAndIsValidXml) {
  const fs::path dir = scratch("series");
  fs::remove_all(dir);
  host::VtuSeries series(dir, "tissue");
  EXPECT_TRUE(fs::exists(series.pvd_path()));  // an empty collection exists before the first frame
  for (int k = 0; k < 3; ++k) {
    host::VtuPiece piece = sample_tissue();
    piece.points *= 1.0 + k;
    const fs::path frame = series.add_frame(0.25 * k, piece);
    EXPECT_EQ(frame, dir / "tissue" / ("frame_0000" + std::to_string(k) + ".vtu"));
  }
  EXPECT_EQ(series.frame_count(), 3);
  const std::string out = run_python(
      "import xml.etree.ElementTree as ET, meshio, os\n"
      "root = ET.parse('" + series.pvd_path().string() + "').getroot()\n"
      "sets = root.find('Collection').findall('DataSet')\n"
      "print(root.get('type'), len(sets), ' '.join(s.get('timestep') for s in sets))\n"
      "last = meshio.read(os.path.join('" + dir.string() + "', sets[-1].get('file')))\n"
      "print(float(last.points[1][0]))\n");
  EXPECT_EQ(out, "Collection 3 0 0.25 0.5\n3.0\n");
}

// `mesh convert` reads what it writes: STL (its triangles, vertices welded) and VTU (every cell
// kind, the regions as cell data "region").
TEST(MeshWriter, StlAndVtuRoundTrips) {
  SEEDED_RNG(rng);
  Mesh m = random_mesh(rng);
  const fs::path vtu = scratch("round_trip.vtu");
  host::write_mesh(vtu, m);
  const Mesh r = host::read_mesh(vtu);
  expect_same_geometry(m, r);
  // STL keeps triangles only, with 17 significant digits: the triangles' vertices come back, each once.
  const fs::path stl = scratch("round_trip.stl");
  host::write_mesh(stl, m);
  host::MeshReadInfo info;
  const Mesh s = host::read_mesh(stl, &info);
  EXPECT_EQ(info.format, "STL ASCII");
  ASSERT_EQ(s.triangles.rows(), m.triangles.rows());
  EXPECT_EQ(s.tetrahedra.rows(), 0);
  for (Index f = 0; f < m.triangles.rows(); ++f)
    for (int k = 0; k < 3; ++k)
      EXPECT_EQ(s.vertices.row(s.triangles(f, k)), m.vertices.row(m.triangles(f, k))) << "triangle " << f << " corner " << k;
  std::vector<int> used(m.triangles.data(), m.triangles.data() + m.triangles.size());
  std::sort(used.begin(), used.end());
  EXPECT_EQ(s.vertices.rows(), std::unique(used.begin(), used.end()) - used.begin()) << "shared vertices welded";
}

namespace {

/// A binary STL of the unit tetrahedron's four faces (normals zero, as many exporters write).
std::string binary_stl_tetrahedron(std::uint32_t declared_facets, const std::string& header = "solid but binary") {
  const std::array<std::array<float, 3>, 4> p{{{0, 0, 0}, {1, 0, 0}, {0, 1, 0}, {0, 0, 1}}};
  const std::array<std::array<int, 3>, 4> faces{{{0, 2, 1}, {0, 1, 3}, {0, 3, 2}, {1, 2, 3}}};
  std::string out = header;
  out.resize(80, ' ');
  auto put = [&out](const auto& v) { out.append(reinterpret_cast<const char*>(&v), sizeof(v)); };
  put(declared_facets);
  for (const auto& f : faces) {
    for (int k = 0; k < 3; ++k) put(0.0f);
    for (const int v : f)
      for (const float x : p[static_cast<std::size_t>(v)]) put(x);
    put(std::uint16_t{0});
  }
  return out;
}

}  // namespace

TEST(MeshReader, BinaryStlIsReadAndItsVerticesWelded) {
  host::MeshReadInfo info;
  const std::string bytes = binary_stl_tetrahedron(4);
  const Mesh m = host::read_mesh_from_memory(bytes, host::MeshFormat::stl, "tet.stl", &info);
  EXPECT_EQ(info.format, "STL binary");
  EXPECT_EQ(m.vertices.rows(), 4);
  EXPECT_EQ(m.triangles.rows(), 4);
  EXPECT_EQ(m.vertices.row(3), Eigen::RowVector3d(0, 0, 1));
}

TEST(MeshReader, MalformedStlNamesThePlace) {
  auto where = [](const std::string& bytes) {
    try {
      (void)host::read_mesh_from_memory(bytes, host::MeshFormat::stl, "bad.stl");
    } catch (const InputError& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  // A binary file whose facet count does not match its size.
  EXPECT_NE(where(binary_stl_tetrahedron(5, "exported")).find("bad.stl@byte 84: a binary STL file of 5 facets has 84 + 50 x 5 = 334 bytes, this one 284"),
            std::string::npos)
      << where(binary_stl_tetrahedron(5, "exported"));
  EXPECT_NE(where("exported").find("expected 84 bytes"), std::string::npos) << where("exported");
  const std::string facet = "facet normal 0 0 1\n outer loop\n  vertex 0 0 0\n  vertex 1 0 0\n  vertex 0 1 0\n endloop\nendfacet\n";
  EXPECT_EQ(where("solid s\n" + facet + "endsolid s\n"), "no error");  // one triangle: an open surface is still a mesh
  EXPECT_NE(where("solid s\n" + facet).find("expected 'facet' or 'endsolid', file ends"), std::string::npos);
  std::string four = facet;
  four.replace(four.find(" endloop"), 0, "  vertex 1 1 0\n");
  EXPECT_NE(where("solid s\n" + four + "endsolid\n").find("bad.stl:7: expected endloop in facet 1 (a facet has 3 vertices)"),
            std::string::npos)
      << where("solid s\n" + four + "endsolid\n");
  std::string nan = facet;
  nan.replace(nan.find("vertex 1 0 0"), 12, "vertex nan 0 0");
  EXPECT_NE(where("solid s\n" + nan + "endsolid\n").find("bad.stl:5: coordinate is NaN"), std::string::npos) << where("solid s\n" + nan + "endsolid\n");
}
