// STL reader, ASCII and binary: triangles, with vertices welded where their coordinates are equal
// bit for bit (an STL file repeats every vertex in each facet it belongs to).
// Format: "StereoLithography Interface Specification", 3D Systems, 1989 (ASCII: solid / facet normal
// / outer loop / vertex ×3 / endloop / endfacet / endsolid; binary: an 80-byte header, a UInt32
// facet count, then per facet 12 little-endian Float32 (normal, 3 vertices) and a UInt16).
#include <array>
#include <cmath>
#include <map>

#include "read_cursor.hpp"

namespace isoneedle::host::detail {
namespace {

/// Welds equal vertices: the index of (x, y, z), added when new.
class Welder {
public:
  explicit Welder(MeshAssembly& mesh) : m_mesh(mesh) {}
  int index(const std::array<double, 3>& p) {
    const auto [it, inserted] = m_index.emplace(p, static_cast<int>(m_mesh.node_count()));
    if (inserted) m_mesh.add_dense_node(p[0], p[1], p[2]);
    return it->second;
  }

private:
  MeshAssembly& m_mesh;
  std::map<std::array<double, 3>, int> m_index;
};

/// ASCII when the file starts with "solid" (after blanks) and is not exactly 84 + 50 × the facet
/// count of a binary header long (many exporters start a binary header with "solid" too).
bool is_binary(std::string_view bytes) {
  const std::size_t first = bytes.find_first_not_of(" \t\r\n");
  if (first == std::string_view::npos || bytes.substr(first, 5) != "solid") return true;
  if (bytes.size() < 84) return false;
  std::uint32_t facets = 0;
  for (int k = 3; k >= 0; --k) facets = (facets << 8) | static_cast<unsigned char>(bytes[80 + static_cast<std::size_t>(k)]);
  return bytes.size() == 84 + 50 * static_cast<std::uint64_t>(facets);
}

Mesh parse_binary(std::string_view bytes, const std::string& name, MeshReadInfo& info) {
  ReadCursor c(bytes, name);
  info.format = "STL binary";
  c.need_bytes(84, "a binary STL header and facet count (an ASCII STL file starts with 'solid')");
  c.seek(80);
  const std::uint32_t facets = c.binary<std::uint32_t>(false, "the facet count");
  if (c.remaining() != 50 * static_cast<std::uint64_t>(facets))
    c.fail_byte(cat("a binary STL file of ", facets, " facets has 84 + 50 x ", facets, " = ",
                    84 + 50 * static_cast<std::uint64_t>(facets), " bytes, this one ", bytes.size(),
                    " (an ASCII STL file starts with 'solid')"));
  MeshAssembly mesh;
  Welder weld(mesh);
  for (std::uint32_t f = 0; f < facets; ++f) {
    for (int k = 0; k < 3; ++k) (void)c.binary<float>(false, "a facet normal");
    int v[3];
    for (int& corner : v) {
      std::array<double, 3> p{};
      for (double& x : p) {
        x = c.binary<float>(false, "a vertex coordinate");
        if (!std::isfinite(x)) c.fail_byte(cat("facet ", f + 1, " has a non-finite vertex coordinate"));
      }
      corner = weld.index(p);
    }
    (void)c.binary<std::uint16_t>(false, "a facet's attribute byte count");
    mesh.add_triangle(v[0], v[1], v[2], 0);
  }
  return mesh.finish(name);
}

Mesh parse_ascii(std::string_view bytes, const std::string& name, MeshReadInfo& info) {
  ReadCursor c(bytes, name);
  info.format = "STL ASCII";
  c.expect_keyword("solid", "at the start of an ASCII STL file (a binary one has 84 + 50 x facets bytes)");
  c.skip_line();  // the solid's name
  MeshAssembly mesh;
  Welder weld(mesh);
  long long facet = 0;
  while (true) {
    if (c.eof_ahead()) c.fail_line("expected 'facet' or 'endsolid', file ends");
    const std::string_view keyword = c.token("'facet' or 'endsolid'");
    if (keyword == "endsolid") break;
    if (keyword != "facet") c.fail_line(cat("expected 'facet' or 'endsolid', found ", quote(keyword)));
    ++facet;
    c.expect_keyword("normal", cat("in facet ", facet));
    for (int k = 0; k < 3; ++k) (void)c.real("a facet normal component");
    c.expect_keyword("outer", cat("in facet ", facet));
    c.expect_keyword("loop", cat("in facet ", facet));
    int v[3];
    for (int& corner : v) {
      c.expect_keyword("vertex", cat("in facet ", facet));
      const double x = c.coordinate(), y = c.coordinate(), z = c.coordinate();
      corner = weld.index({x, y, z});
    }
    c.expect_keyword("endloop", cat("in facet ", facet, " (a facet has 3 vertices)"));
    c.expect_keyword("endfacet", cat("in facet ", facet));
    mesh.add_triangle(v[0], v[1], v[2], 0);
  }
  return mesh.finish(name);
}

}  // namespace

Mesh parse_stl(std::string_view bytes, const std::string& name, MeshReadInfo& info) {
  return is_binary(bytes) ? parse_binary(bytes, name, info) : parse_ascii(bytes, name, info);
}

}  // namespace isoneedle::host::detail
