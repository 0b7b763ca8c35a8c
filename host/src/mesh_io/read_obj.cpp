// Wavefront OBJ reader: vertices and faces (fan-triangulated), polylines as edges.
// Format: "Object Files (.obj)", Wavefront Advanced Visualizer manual, appendix B1.
#include <charconv>
#include <limits>

#include "read_cursor.hpp"

namespace isoneedle::host::detail {
namespace {

// Resolves one face/line corner "v", "v/vt", "v//vn" or "v/vt/vn" to a 0-based vertex index.
int corner_index(ReadCursor& c, std::string_view corner, const MeshAssembly& nodes, long long element) {
  const std::string_view v = corner.substr(0, corner.find('/'));
  long long index = 0;
  const auto [end, ec] = std::from_chars(v.data(), v.data() + v.size(), index);
  if (v.empty() || ec != std::errc() || end != v.data() + v.size()) {
    c.fail_line(cat("expected a vertex index (v, v/vt, v//vn or v/vt/vn), found ", quote(corner)));
  }
  const auto n = static_cast<long long>(nodes.node_count());
  if (index == 0) c.fail_line(cat("face index 0 in element ", element, ": OBJ indices are 1-based (or negative)"));
  const long long resolved = index > 0 ? index - 1 : n + index;
  if (resolved < 0 || resolved >= n) {
    c.fail_line(cat("vertex index ", index, " in element ", element, " is out of range: ", n,
                    " vertices defined so far"));
  }
  return static_cast<int>(resolved);
}

}  // namespace

Mesh parse_obj(std::string_view bytes, const std::string& name, MeshReadInfo& info) {
  ReadCursor c(bytes, name);
  MeshAssembly mesh;
  long long element = 0;  // 1-based count of f/l statements, for messages
  std::vector<int> corners;
  info.format = "OBJ";
  while (!c.eof_ahead()) {
    const std::string_view keyword = c.try_token();
    if (keyword == "v") {
      const double x = c.coordinate();
      const double y = c.coordinate();
      const double z = c.coordinate();
      if (!c.at_line_end() && c.peek_token().front() != '#') (void)c.real("the optional w of a vertex");
      if (!c.at_line_end() && c.peek_token().front() == '#') c.skip_to_line_end();
      c.expect_line_end("a vertex");
      if (mesh.node_count() >= static_cast<std::size_t>(std::numeric_limits<int>::max())) c.fail_line("too many vertices");
      mesh.add_dense_node(x, y, z);
    } else if (keyword == "f" || keyword == "l") {
      ++element;
      corners.clear();
      while (!c.at_line_end() && c.peek_token().front() != '#') corners.push_back(corner_index(c, c.try_token(), mesh, element));
      if (!c.at_line_end()) c.skip_to_line_end();  // a trailing comment
      if (keyword == "f") {
        if (corners.size() < 3) c.fail_line(cat("face ", element, " has ", corners.size(), " vertices, expected at least 3"));
        for (std::size_t i = 1; i + 1 < corners.size(); ++i) mesh.add_triangle(corners[0], corners[i], corners[i + 1], 0);
      } else {
        if (corners.size() < 2) c.fail_line(cat("line ", element, " has ", corners.size(), " vertices, expected at least 2"));
        for (std::size_t i = 0; i + 1 < corners.size(); ++i) mesh.add_edge(corners[i], corners[i + 1], 0);
      }
    } else {
      // vn, vt, vp, g, o, s, usemtl, mtllib, comments (#...) and anything else: not geometry we keep.
      c.skip_line();
    }
  }
  return mesh.finish(name);
}

}  // namespace isoneedle::host::detail
