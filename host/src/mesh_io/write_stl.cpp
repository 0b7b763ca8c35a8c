// ASCII STL writer and the extension dispatch (see mesh_writer.hpp).
#include <fmt/format.h>

#include <iterator>
#include <string>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/error.hpp"
#include "isoneedle/host/mesh_writer.hpp"
#include "isoneedle/host/vtu_series.hpp"
#include "../output_files.hpp"

namespace isoneedle::host {

void write_stl_ascii(const std::filesystem::path& path, const Mesh& mesh) {
  const Index nv = mesh.vertices.rows();
  const Index nf = mesh.triangles.rows();
  ISONEEDLE_ASSERT(nf == 0 || (mesh.triangles.minCoeff() >= 0 && mesh.triangles.maxCoeff() < nv), "triangle index out of range");
  std::string out;
  auto it = std::back_inserter(out);
  out += "solid isoneedle\n";
  for (Index f = 0; f < nf; ++f) {
    const Vec3 a = mesh.vertices.row(mesh.triangles(f, 0)).transpose();
    const Vec3 b = mesh.vertices.row(mesh.triangles(f, 1)).transpose();
    const Vec3 c = mesh.vertices.row(mesh.triangles(f, 2)).transpose();
    Vec3 n = (b - a).cross(c - a);
    if (n.norm() > 0) n.normalize();
    fmt::format_to(it, "facet normal {} {} {}\n outer loop\n", n.x(), n.y(), n.z());
    for (const Vec3* p : {&a, &b, &c}) fmt::format_to(it, "  vertex {} {} {}\n", p->x(), p->y(), p->z());
    out += " endloop\nendfacet\n";
  }
  out += "endsolid isoneedle\n";
  detail::write_file_atomically(path, out);  // checked to the close; no partial file on failure
}

namespace {

/// VTK XML UnstructuredGrid (the VTU frames' writer): tetrahedra, triangles and edges, with each
/// cell's region as cell data "region".
void write_vtu_mesh(const std::filesystem::path& path, const Mesh& mesh) {
  VtuPiece piece;
  piece.points = mesh.vertices;
  piece.tetrahedra = mesh.tetrahedra;
  piece.triangles = mesh.triangles;
  piece.lines = mesh.edges;
  MatrixX region(piece.cell_count(), 1);
  Index k = 0;
  for (const auto* regions : {&mesh.tetrahedron_regions, &mesh.triangle_regions, &mesh.edge_regions})
    for (const int r : *regions) region(k++, 0) = r;
  if (k == region.rows()) piece.cell_data.emplace_back("region", std::move(region));
  write_vtu(path, piece);
}

}  // namespace

void write_mesh(const std::filesystem::path& path, const Mesh& mesh, bool binary) {
  const std::string ext = path.extension().string();
  if (ext == ".vtk") return write_vtk_legacy(path, mesh);
  if (ext == ".msh") return write_msh22(path, mesh, binary);
  if (ext == ".stl") return write_stl_ascii(path, mesh);
  if (ext == ".vtu") return write_vtu_mesh(path, mesh);
  throw InputError(path.string(), "unknown mesh output extension '" + ext + "' (expected .msh, .vtk, .vtu or .stl)");
}

void check_mesh_output(const std::filesystem::path& path, const std::string& option) {
  const std::string ext = path.extension().string();
  if (ext != ".vtk" && ext != ".msh" && ext != ".stl" && ext != ".vtu")
    throw InputError(option,
                     fmt::format("'{}': unknown mesh output extension '{}' (expected .msh, .vtk, .vtu or .stl)", path.string(), ext));
  const std::filesystem::path folder = path.parent_path().empty() ? std::filesystem::path(".") : path.parent_path();
  std::error_code ec;
  if (!std::filesystem::is_directory(folder, ec))
    throw InputError(option, fmt::format("'{}': the folder {} does not exist", path.string(), folder.string()));
  if (std::filesystem::is_directory(path, ec)) throw InputError(option, fmt::format("'{}' is a folder, not a file", path.string()));
}

}  // namespace isoneedle::host
