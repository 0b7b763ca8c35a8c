// Legacy VTK ASCII writer (see mesh_writer.hpp).
#include <fmt/format.h>

#include <iterator>
#include <string>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/error.hpp"
#include "isoneedle/host/mesh_writer.hpp"
#include "../output_files.hpp"

namespace isoneedle::host {
namespace {

int region_of(const std::vector<int>& regions, Index i) {
  return regions.empty() ? 0 : regions[static_cast<std::size_t>(i)];
}

void check_regions(const std::vector<int>& regions, Index count, const char* what) {
  ISONEEDLE_ASSERT(regions.empty() || static_cast<Index>(regions.size()) == count, what);
}

}  // namespace

void write_vtk_legacy(const std::filesystem::path& path, const Mesh& mesh) {
  check_regions(mesh.tetrahedron_regions, mesh.tetrahedra.rows(), "tetrahedron_regions must be empty or #T long");
  check_regions(mesh.triangle_regions, mesh.triangles.rows(), "triangle_regions must be empty or #F long");
  check_regions(mesh.edge_regions, mesh.edges.rows(), "edge_regions must be empty or #E long");
  const Index nv = mesh.vertices.rows();
  const Index nt = mesh.tetrahedra.rows(), nf = mesh.triangles.rows(), ne = mesh.edges.rows();
  ISONEEDLE_ASSERT(nt == 0 || (mesh.tetrahedra.minCoeff() >= 0 && mesh.tetrahedra.maxCoeff() < nv), "tetrahedron index out of range");
  ISONEEDLE_ASSERT(nf == 0 || (mesh.triangles.minCoeff() >= 0 && mesh.triangles.maxCoeff() < nv), "triangle index out of range");
  ISONEEDLE_ASSERT(ne == 0 || (mesh.edges.minCoeff() >= 0 && mesh.edges.maxCoeff() < nv), "edge index out of range");

  std::string out;
  auto it = std::back_inserter(out);
  fmt::format_to(it, "# vtk DataFile Version 3.0\nisoneedle mesh (unitless; the scenario declares the unit)\n");
  fmt::format_to(it, "ASCII\nDATASET UNSTRUCTURED_GRID\nPOINTS {} double\n", nv);
  // fmt's "{}" prints the shortest decimal that parses back to the same double (bit-exact round trip).
  for (Index i = 0; i < nv; ++i)
    fmt::format_to(it, "{} {} {}\n", mesh.vertices(i, 0), mesh.vertices(i, 1), mesh.vertices(i, 2));
  const Index cells = nt + nf + ne;
  fmt::format_to(it, "CELLS {} {}\n", cells, 5 * nt + 4 * nf + 3 * ne);
  for (Index i = 0; i < nt; ++i)
    fmt::format_to(it, "4 {} {} {} {}\n", mesh.tetrahedra(i, 0), mesh.tetrahedra(i, 1), mesh.tetrahedra(i, 2), mesh.tetrahedra(i, 3));
  for (Index i = 0; i < nf; ++i)
    fmt::format_to(it, "3 {} {} {}\n", mesh.triangles(i, 0), mesh.triangles(i, 1), mesh.triangles(i, 2));
  for (Index i = 0; i < ne; ++i) fmt::format_to(it, "2 {} {}\n", mesh.edges(i, 0), mesh.edges(i, 1));
  fmt::format_to(it, "CELL_TYPES {}\n", cells);
  for (Index i = 0; i < nt; ++i) out += "10\n";
  for (Index i = 0; i < nf; ++i) out += "5\n";
  for (Index i = 0; i < ne; ++i) out += "3\n";
  if (cells > 0) {
    fmt::format_to(it, "CELL_DATA {}\nSCALARS region int 1\nLOOKUP_TABLE default\n", cells);
    for (Index i = 0; i < nt; ++i) fmt::format_to(it, "{}\n", region_of(mesh.tetrahedron_regions, i));
    for (Index i = 0; i < nf; ++i) fmt::format_to(it, "{}\n", region_of(mesh.triangle_regions, i));
    for (Index i = 0; i < ne; ++i) fmt::format_to(it, "{}\n", region_of(mesh.edge_regions, i));
  }

  detail::write_file_atomically(path, out);  // checked to the close; no partial file on failure
}

}  // namespace isoneedle::host
