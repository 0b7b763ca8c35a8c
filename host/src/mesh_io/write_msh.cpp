// Gmsh MSH 2.2 writer, ASCII and binary (see mesh_writer.hpp).
#include <fmt/format.h>

#include <cstdint>
#include <cstring>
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

template <class T>
void append_raw(std::string& out, T value) {
  char bytes[sizeof(T)];
  std::memcpy(bytes, &value, sizeof(T));
  out.append(bytes, sizeof(T));
}


template <class Cells>
void append_ascii_block(std::string& out, int gmsh_type, const Cells& cells, const std::vector<int>& regions,
                        Index& next_id) {
  auto it = std::back_inserter(out);
  for (Index i = 0; i < cells.rows(); ++i) {
    const int physical = region_of(regions, i);
    const int elementary = physical != 0 ? physical : 1;
    fmt::format_to(it, "{} {} 2 {} {}", next_id++, gmsh_type, physical, elementary);
    for (Index k = 0; k < cells.cols(); ++k) fmt::format_to(it, " {}", cells(i, k) + 1);
    out += '\n';
  }
}

template <class Cells>
void append_binary_block(std::string& out, int gmsh_type, const Cells& cells, const std::vector<int>& regions,
                         Index& next_id) {
  if (cells.rows() == 0) return;
  // Element header: type, number of elements that follow, number of tags (MSH 2.2 binary).
  append_raw<std::int32_t>(out, gmsh_type);
  append_raw<std::int32_t>(out, static_cast<std::int32_t>(cells.rows()));
  append_raw<std::int32_t>(out, 2);
  for (Index i = 0; i < cells.rows(); ++i) {
    const int physical = region_of(regions, i);
    append_raw<std::int32_t>(out, static_cast<std::int32_t>(next_id++));
    append_raw<std::int32_t>(out, physical);
    append_raw<std::int32_t>(out, physical != 0 ? physical : 1);
    for (Index k = 0; k < cells.cols(); ++k) append_raw<std::int32_t>(out, cells(i, k) + 1);
  }
}

}  // namespace

void write_msh22(const std::filesystem::path& path, const Mesh& mesh, bool binary) {
  const Index nv = mesh.vertices.rows();
  const Index nt = mesh.tetrahedra.rows(), nf = mesh.triangles.rows(), ne = mesh.edges.rows();
  ISONEEDLE_ASSERT(mesh.tetrahedron_regions.empty() || static_cast<Index>(mesh.tetrahedron_regions.size()) == nt,
                   "tetrahedron_regions must be empty or #T long");
  ISONEEDLE_ASSERT(mesh.triangle_regions.empty() || static_cast<Index>(mesh.triangle_regions.size()) == nf,
                   "triangle_regions must be empty or #F long");
  ISONEEDLE_ASSERT(mesh.edge_regions.empty() || static_cast<Index>(mesh.edge_regions.size()) == ne,
                   "edge_regions must be empty or #E long");
  ISONEEDLE_ASSERT(nt == 0 || (mesh.tetrahedra.minCoeff() >= 0 && mesh.tetrahedra.maxCoeff() < nv), "tetrahedron index out of range");
  ISONEEDLE_ASSERT(nf == 0 || (mesh.triangles.minCoeff() >= 0 && mesh.triangles.maxCoeff() < nv), "triangle index out of range");
  ISONEEDLE_ASSERT(ne == 0 || (mesh.edges.minCoeff() >= 0 && mesh.edges.maxCoeff() < nv), "edge index out of range");

  std::string out;
  auto it = std::back_inserter(out);
  if (binary) {
    out += "$MeshFormat\n2.2 1 8\n";
    append_raw<std::int32_t>(out, 1);  // endianness marker: reads back as 1 on a same-endian machine
    out += "\n$EndMeshFormat\n";
  } else {
    out += "$MeshFormat\n2.2 0 8\n$EndMeshFormat\n";
  }
  fmt::format_to(it, "$Nodes\n{}\n", nv);
  for (Index i = 0; i < nv; ++i) {
    if (binary) {
      append_raw<std::int32_t>(out, static_cast<std::int32_t>(i + 1));
      for (int k = 0; k < 3; ++k) append_raw<double>(out, mesh.vertices(i, k));
    } else {
      // Shortest decimal that parses back to the same double: bit-exact round trip.
      fmt::format_to(it, "{} {} {} {}\n", i + 1, mesh.vertices(i, 0), mesh.vertices(i, 1), mesh.vertices(i, 2));
    }
  }
  if (binary) out += '\n';
  fmt::format_to(it, "$EndNodes\n$Elements\n{}\n", nt + nf + ne);
  Index next_id = 1;
  if (binary) {
    append_binary_block(out, 4, mesh.tetrahedra, mesh.tetrahedron_regions, next_id);
    append_binary_block(out, 2, mesh.triangles, mesh.triangle_regions, next_id);
    append_binary_block(out, 1, mesh.edges, mesh.edge_regions, next_id);
    out += '\n';
  } else {
    append_ascii_block(out, 4, mesh.tetrahedra, mesh.tetrahedron_regions, next_id);
    append_ascii_block(out, 2, mesh.triangles, mesh.triangle_regions, next_id);
    append_ascii_block(out, 1, mesh.edges, mesh.edge_regions, next_id);
  }
  out += "$EndElements\n";

  detail::write_file_atomically(path, out);  // checked to the close; no partial file on failure
}

}  // namespace isoneedle::host
