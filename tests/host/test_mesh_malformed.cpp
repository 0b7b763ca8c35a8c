// Hand-made malformed mesh files (tests/data/malformed/) and byte-level corruptions of good ones:
// each must raise isoneedle::InputError with its own message and position, never crash.
#include <gtest/gtest.h>

#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>

#include "isoneedle/core/error.hpp"
#include "isoneedle/core/mesh_check.hpp"
#include "isoneedle/host/mesh_reader.hpp"

namespace isoneedle::host {
namespace {

const std::filesystem::path k_malformed = std::filesystem::path(ISONEEDLE_SOURCE_DIR) / "tests/data/malformed";
const std::filesystem::path k_data = std::filesystem::path(ISONEEDLE_SOURCE_DIR) / "tests/data/mesh";

std::string slurp(const std::filesystem::path& p) {
  std::ifstream in(p, std::ios::binary);
  EXPECT_TRUE(in.good()) << p;
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

struct Case {
  const char* file;
  const char* where_suffix;  // where() == full path + this
  const char* message;       // substring of what()
};

void PrintTo(const Case& c, std::ostream* os) { *os << c.file; }

class MalformedFile : public ::testing::TestWithParam<Case> {};

TEST_P(MalformedFile, ThrowsItsSpecificInputError) {
  const Case& c = GetParam();
  const std::filesystem::path path = k_malformed / c.file;
  ASSERT_TRUE(std::filesystem::exists(path)) << path;
  try {
    (void)read_mesh(path);
    FAIL() << "no error for " << c.file;
  } catch (const InputError& e) {
    EXPECT_EQ(e.where(), path.string() + c.where_suffix) << e.what();
    EXPECT_NE(std::string(e.what()).find(c.message), std::string::npos) << "message: " << e.what();
  }
}

INSTANTIATE_TEST_SUITE_P(
    Files, MalformedFile,
    ::testing::Values(
        Case{"bad_header.msh", ":1", "expected $MeshFormat (MSH 2/4) or $NOD (MSH 1) at the start of a Gmsh file, found '$MeshFormt'"},
        Case{"unsupported_version.msh", ":2", "MSH version '3.0' is not supported"},
        Case{"nodes_count_too_many.msh", ":6", "expected 5 nodes, the section ends ('$ENDNOD') after 3"},
        Case{"nodes_file_ends.msh", ":6", "expected 5 nodes, file ends after 3"},
        Case{"nodes_count_too_few.msh", ":5", "expected $ENDNOD after 2 nodes, found '3'"},
        Case{"element_node_missing.msh", ":14", "node id 999 referenced by element 12 does not exist"},
        Case{"nan_coordinate.msh", ":7", "coordinate is NaN"},
        Case{"non_numeric.msh", ":7", "expected a coordinate (a number), found 'abc'"},
        Case{"negative_count.msh", ":5", "expected the number of nodes >= 0, found -3"},
        Case{"duplicate_node.msh", ":5", "duplicate node id 2"},
        Case{"missing_endnodes.msh", ":9", "expected $EndNodes after 3 nodes, found '$Elements'"},
        Case{"higher_order.msh", ":10", "10-node tetrahedron (gmsh type 11): higher-order elements are not supported"},
        Case{"unclosed_section.msh", ":4", "section '$PhysicalNames' is never closed by $EndPhysicalNames"},
        Case{"unknown_section.vtk", ":7", "unknown or misplaced section 'FOO'"},
        Case{"index_out_of_range.vtk", ":8", "point index 7 referenced by cell 0 is out of range [0, 3)"},
        Case{"cells_size_lies.vtk", ":8", "CELLS cell 0 has 4 points, but only 3 of the 4 values remain"},
        Case{"bad_vtk_header.vtk", ":1", "expected '# vtk DataFile Version x.y' on the first line"},
        Case{"face_index_zero.obj", ":4", "face index 0 in element 1"},
        Case{"face_index_out_of_range.obj", ":5", "vertex index 9 in element 2 is out of range: 3 vertices defined so far"},
        Case{"inf_coordinate.obj", ":2", "coordinate is infinite"},
        Case{"vtu_compressed.vtu", ":2", "zlib-compressed VTU not supported"},
        Case{"vtu_offset_past_end.vtu", ":5", "appended data offset 99999 of the points is past the end"}));

TEST(MalformedBytes, VtuBadBase64NamesTheByte) {
  const std::filesystem::path path = k_malformed / "vtu_bad_base64.vtu";
  const std::string bytes = slurp(path);
  try {
    (void)read_mesh(path);
    FAIL();
  } catch (const InputError& e) {
    EXPECT_EQ(e.where(), path.string() + "@byte " + std::to_string(bytes.find('*')));
    EXPECT_NE(std::string(e.what()).find("bad base64 character '*'"), std::string::npos) << e.what();
  }
}

// Expects InputError with where() == "name@byte <at>" and `message` in what().
void expect_binary_error(const std::string& bytes, MeshFormat format, std::size_t at, const std::string& message) {
  try {
    (void)read_mesh_from_memory(bytes, format, "mem");
    FAIL() << "no error, expected: " << message;
  } catch (const InputError& e) {
    EXPECT_EQ(e.where(), "mem@byte " + std::to_string(at)) << e.what();
    EXPECT_NE(std::string(e.what()).find(message), std::string::npos) << e.what();
  }
}

TEST(MalformedBytes, TruncatedBinaryMsh22) {
  std::string bytes = slurp(k_data / "cube_msh22_binary.msh");
  const std::size_t data = bytes.find("$Nodes\n45\n") + std::strlen("$Nodes\n45\n");
  bytes.resize(data + 45 * 28 / 2);
  expect_binary_error(bytes, MeshFormat::msh, data, "expected 45 nodes of 28 bytes, only 630 bytes remain");
}

TEST(MalformedBytes, WrongEndiannessMsh) {
  std::string bytes = slurp(k_data / "cube_msh22_binary.msh");
  const std::size_t at = bytes.find("2.2 1 8\n") + 8;
  std::swap(bytes[at], bytes[at + 3]);
  std::swap(bytes[at + 1], bytes[at + 2]);
  expect_binary_error(bytes, MeshFormat::msh, at,
                      "binary MSH endianness check failed: expected 1, read 16777216 (byte-swapped file?)");
}

TEST(MalformedBytes, LyingBlockCountMsh41Binary) {
  std::string bytes = slurp(k_data / "cube_msh41_binary.msh");
  const std::size_t at = bytes.find("$Nodes\n") + 7;
  const std::uint64_t lie = std::uint64_t{1} << 40;
  std::memcpy(&bytes[at], &lie, 8);  // numEntityBlocks, little-endian as written on this machine
  expect_binary_error(bytes, MeshFormat::msh, at, "expected the number of node blocks <= ");
}

TEST(MalformedBytes, TruncatedBinaryVtk) {
  const std::filesystem::path liver = std::filesystem::path(ISONEEDLE_SOURCE_DIR) / "tests/data/sofa/liver.vtk";
  ASSERT_TRUE(std::filesystem::exists(liver)) << liver << " (SOFA's liver.vtk, shipped in tests/data/sofa/)";
  std::string bytes = slurp(liver);
  const std::size_t data = bytes.find("POINTS 5008 float\n") + std::strlen("POINTS 5008 float\n");
  bytes.resize(1000);
  expect_binary_error(bytes, MeshFormat::vtk, data, "expected 5008 points of 12 bytes");
}

TEST(MalformedBytes, EveryPrefixOfABinaryFileFailsCleanly) {
  // Truncation anywhere must be an InputError, never a crash or a silently shorter mesh.
  const std::string bytes = slurp(k_data / "cube_msh41_binary.msh");
  const std::size_t end = bytes.rfind("$EndElements");
  for (std::size_t n = 0; n < end; n += 7) {
    EXPECT_THROW((void)read_mesh_from_memory(bytes.substr(0, n), MeshFormat::msh, "mem"), InputError) << n;
  }
}

TEST(MalformedBytes, FuzzFoundObjVerticalTabAtLineEnd) {
  // libFuzzer found this: a \v before the end of an `l` line made the corner loop read past the end.
  const std::string obj = "v 0 0 0\nv 1 0 0\nl 1 2\v";
  const Mesh m = read_mesh_from_memory(obj, MeshFormat::obj, "mem");
  EXPECT_EQ(m.edges.rows(), 1);
  EXPECT_THROW((void)read_mesh_from_memory("v 0 0 0\nf 1 1\v\f", MeshFormat::obj, "mem"), InputError);
}

TEST(MalformedMesh, ZeroVolumeTetrahedronIsNamed) {
  const std::filesystem::path path = k_malformed / "zero_volume_tet.msh";
  Mesh m = read_mesh(path);  // structurally fine
  try {
    require_valid_volume_mesh(m);
    FAIL();
  } catch (const InputError& e) {
    EXPECT_EQ(e.where(), path.string() + " tetrahedron 1");
    EXPECT_NE(std::string(e.what()).find("degenerate (zero-volume) tetrahedron"), std::string::npos) << e.what();
  }
  EXPECT_THROW(require_valid_volume_mesh(m, true), InputError);  // re-orientation cannot fix it
}

TEST(MalformedMesh, InvertedTetrahedronIsNamedUnlessReoriented) {
  const std::filesystem::path path = k_malformed / "inverted_tet.msh";
  Mesh m = read_mesh(path);
  try {
    require_valid_volume_mesh(m);
    FAIL();
  } catch (const InputError& e) {
    EXPECT_EQ(e.where(), path.string() + " tetrahedron 1");
    EXPECT_NE(std::string(e.what()).find("inverted tetrahedron"), std::string::npos) << e.what();
  }
  EXPECT_EQ(require_valid_volume_mesh(m, true), 1);
  EXPECT_NO_THROW(require_valid_volume_mesh(m));
  EXPECT_GT(check_tetrahedra(m).signed_volumes(1), 0.0);
}

}  // namespace
}  // namespace isoneedle::host
