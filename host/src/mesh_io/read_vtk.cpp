// Legacy VTK reader (DataFile Version 2.0-5.1), ASCII and BINARY (big-endian),
// DATASET UNSTRUCTURED_GRID and POLYDATA.
// Format: "VTK File Formats", The VTK User's Guide, 4th ed. (Kitware 2006), ch. 19, and the 5.1
// OFFSETS/CONNECTIVITY cell layout of VTK 9.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>

#include "read_cursor.hpp"
#include "vtk_cells.hpp"

namespace isoneedle::host::detail {
namespace {

constexpr std::size_t k_int_max = static_cast<std::size_t>(std::numeric_limits<int>::max());

// Bytes per value of a legacy VTK data type; 0 for a type we cannot skip.
std::size_t vtk_type_size(std::string_view type) {
  if (type == "unsigned_char" || type == "char") return 1;
  if (type == "short" || type == "unsigned_short") return 2;
  if (type == "int" || type == "unsigned_int" || type == "float" || type == "vtkIdType" || type == "vtktypeint32" ||
      type == "vtktypeuint32")
    return 4;  // vtkIdType: VTK's legacy writer stores ids as 32-bit int
  if (type == "long" || type == "unsigned_long" || type == "double" || type == "vtktypeint64" || type == "vtktypeuint64")
    return 8;
  return 0;
}

struct Reader {
  ReadCursor& c;
  bool binary;

  std::string where_at(std::size_t pos) const { return binary ? c.where_byte_at(pos) : c.where_line_at(pos); }

  // Reads one integer value of legacy type `type`: big-endian binary or an ASCII token.
  long long integer(std::string_view type, std::string_view what) {
    if (!binary) return c.integer(what);
    switch (vtk_type_size(type)) {
      case 1: return type == "char" ? c.binary<std::int8_t>(true, what) : c.binary<std::uint8_t>(true, what);
      case 2: return type == "short" ? c.binary<std::int16_t>(true, what) : c.binary<std::uint16_t>(true, what);
      case 4:
        if (type == "float") break;
        return type == "unsigned_int" || type == "vtktypeuint32" ? static_cast<long long>(c.binary<std::uint32_t>(true, what))
                                                                 : c.binary<std::int32_t>(true, what);
      case 8: {
        if (type == "double") break;
        const std::uint64_t u = c.binary<std::uint64_t>(true, what);
        if (u > static_cast<std::uint64_t>(std::numeric_limits<long long>::max())) c.fail_byte(cat(what, " out of range"));
        return static_cast<long long>(u);
      }
      default: break;
    }
    c.fail_byte(cat("expected an integer data type for ", what, ", found ", quote(type)));
  }

  // A cell list in the classic "n size" layout (size values: npts, ids..., npts, ids...) or,
  // when OFFSETS follows, the 5.1 layout (n offsets, size connectivity values).
  CellList cell_list(std::string_view keyword) {
    const std::size_t n = c.count(cat("the number of ", keyword), k_int_max);
    const std::size_t size = c.count(cat("the size of ", keyword), k_int_max);
    CellList list;
    if (c.peek_token() == "OFFSETS") {
      (void)c.token("OFFSETS");
      const std::string type(c.token("the OFFSETS data type"));
      if (vtk_type_size(type) == 0) c.fail_line(cat("unknown data type ", quote(type)));
      std::vector<long long> offsets = values(n, type, "an offset");
      c.expect_keyword("CONNECTIVITY", cat("after the ", keyword, " offsets"));
      const std::string ctype(c.token("the CONNECTIVITY data type"));
      if (vtk_type_size(ctype) == 0) c.fail_line(cat("unknown data type ", quote(ctype)));
      const std::size_t start = binary ? c.pos() : 0;
      std::vector<std::size_t> positions;
      list.conn = values(size, ctype, "a point index", &positions);
      for (std::size_t i = 0; i + 1 < offsets.size(); ++i) {
        const long long a = offsets[i], b = offsets[i + 1];
        if (a < 0 || b < a || static_cast<std::size_t>(b) > size) {
          c.fail_line(cat(keyword, " offset ", i, " range [", a, ", ", b, ") is not within the ", size, " connectivity values"));
        }
        list.begin.push_back(static_cast<std::size_t>(a));
        list.pos.push_back(binary ? start + static_cast<std::size_t>(a) * vtk_type_size(ctype)
                                  : (static_cast<std::size_t>(a) < positions.size() ? positions[static_cast<std::size_t>(a)] : c.pos()));
      }
      if (!offsets.empty()) list.end = static_cast<std::size_t>(offsets.back());
      if (offsets.size() >= 2 && list.begin.front() != 0) c.fail_line(cat(keyword, " offsets must start at 0"));
      return list;
    }
    if (binary) {
      c.skip_line();
      c.need_records(size, 4, cat(keyword, " values"));
    }
    list.conn.reserve(std::min(size, c.remaining() / 2));
    std::size_t consumed = 0;
    for (std::size_t i = 0; i < n; ++i) {
      if (consumed >= size) c.fail_line(cat(keyword, " says ", n, " cells in ", size, " values, values end after cell ", i));
      if (!binary && c.eof_ahead()) c.fail_line(cat("expected ", n, " cells in ", keyword, ", file ends after ", i));
      const std::size_t at = c.pos();
      const long long npts = integer("int", "the number of points of a cell");
      ++consumed;
      if (npts < 0 || static_cast<std::size_t>(npts) > size - consumed) {
        throw InputError(where_at(binary ? at : c.pos()), cat(keyword, " cell ", i, " has ", npts, " points, but only ",
                                                              size - consumed, " of the ", size, " values remain"));
      }
      list.begin.push_back(list.conn.size());
      list.pos.push_back(binary ? at : c.pos());
      for (long long k = 0; k < npts; ++k) list.conn.push_back(integer("int", "a point index"));
      consumed += static_cast<std::size_t>(npts);
    }
    list.end = list.conn.size();
    if (consumed != size) c.fail_line(cat(keyword, " size ", size, " does not match the ", consumed, " values of its ", n, " cells"));
    return list;
  }

  // `n` integer values of `type` (after the keyword line); ASCII token positions into `positions`.
  std::vector<long long> values(std::size_t n, std::string_view type, std::string_view what,
                                std::vector<std::size_t>* positions = nullptr) {
    if (binary) {
      c.skip_line();
      c.need_records(n, vtk_type_size(type), cat(what, " values"));
    }
    std::vector<long long> out;
    out.reserve(std::min(n, c.remaining() / 2 + 1));
    for (std::size_t i = 0; i < n; ++i) {
      if (!binary && c.eof_ahead()) c.fail_line(cat("expected ", n, " values (", what, "), file ends after ", i));
      if (positions != nullptr) positions->push_back(c.pos());
      out.push_back(integer(type, what));
    }
    return out;
  }

  // Skips `n` values of `type` (FIELD arrays).
  void skip_values(std::size_t n, std::string_view type) {
    if (binary) {
      const std::size_t bytes = vtk_type_size(type);
      if (bytes == 0) c.fail_line(cat("cannot skip binary values of type ", quote(type)));
      c.skip_line();
      c.need_records(n, bytes, "FIELD array values");
      c.seek(c.pos() + n * bytes);
      return;
    }
    for (std::size_t i = 0; i < n; ++i) {
      if (c.eof_ahead()) c.fail_line(cat("expected ", n, " FIELD array values, file ends after ", i));
      (void)c.real("a FIELD array value");
    }
  }
};

}  // namespace

Mesh parse_vtk(std::string_view bytes, const std::string& name, MeshReadInfo& info) {
  ReadCursor c(bytes, name);
  MeshAssembly mesh;
  const std::string_view header = c.rest_of_line();
  const std::string_view magic = "# vtk DataFile Version ";
  if (header.substr(0, magic.size()) != magic) {
    c.fail_line(cat("expected '# vtk DataFile Version x.y' on the first line, found ", quote(header)));
  }
  const std::string version(header.substr(magic.size(), 3));
  (void)c.rest_of_line();  // title
  const std::string_view encoding = c.token("ASCII or BINARY");
  if (encoding != "ASCII" && encoding != "BINARY") c.fail_line(cat("expected ASCII or BINARY on line 3, found ", quote(encoding)));
  Reader r{c, encoding == "BINARY"};
  c.expect_keyword("DATASET", "on line 4");
  const std::string_view dataset = c.token("the dataset type");
  const bool grid = dataset == "UNSTRUCTURED_GRID";
  if (!grid && dataset != "POLYDATA") {
    c.fail_line(cat("expected DATASET UNSTRUCTURED_GRID or POLYDATA, found ", quote(dataset)));
  }
  info.format = cat("VTK ", version, " ", std::string(encoding), " ", std::string(dataset));

  bool have_points = false;
  CellList cells, lines, polygons, strips;
  bool have_cells = false;
  std::vector<long long> types;
  bool have_types = false;
  for (std::string_view keyword = c.try_token(); !keyword.empty(); keyword = c.try_token()) {
    if (keyword == "POINTS") {
      if (have_points) c.fail_line("second POINTS section");
      const std::size_t n = c.count("the number of points", k_int_max);
      const std::string type(c.token("the point data type"));
      if (type != "float" && type != "double") c.fail_line(cat("expected point type float or double, found ", quote(type)));
      if (r.binary) {
        c.skip_line();
        c.need_records(n, 3 * vtk_type_size(type), "points");
      }
      mesh.reserve_nodes(std::min(n, c.remaining() / 6));
      for (std::size_t i = 0; i < n; ++i) {
        double xyz[3];
        for (double& x : xyz) {
          if (!r.binary) {
            if (c.eof_ahead()) c.fail_line(cat("expected ", n, " points, file ends after ", i));
            x = c.coordinate();
            continue;
          }
          const std::size_t at = c.pos();
          x = type == "float" ? static_cast<double>(c.binary<float>(true, "a coordinate")) : c.binary<double>(true, "a coordinate");
          if (std::isnan(x)) throw InputError(c.where_byte_at(at), "coordinate is NaN");
          if (std::isinf(x)) throw InputError(c.where_byte_at(at), "coordinate is infinite");
        }
        mesh.add_dense_node(xyz[0], xyz[1], xyz[2]);
      }
      have_points = true;
    } else if (grid && keyword == "CELLS") {
      if (have_cells) c.fail_line("second CELLS section");
      cells = r.cell_list("CELLS");
      have_cells = true;
    } else if (grid && keyword == "CELL_TYPES") {
      const std::size_t n = c.count("the number of cell types", k_int_max);
      types = r.values(n, "int", "a cell type");
      have_types = true;
    } else if (!grid && (keyword == "VERTICES" || keyword == "LINES" || keyword == "POLYGONS" || keyword == "TRIANGLE_STRIPS")) {
      CellList list = r.cell_list(keyword);
      if (keyword == "LINES") lines = std::move(list);
      if (keyword == "POLYGONS") polygons = std::move(list);
      if (keyword == "TRIANGLE_STRIPS") strips = std::move(list);
      if (keyword == "VERTICES") info.skipped["VTK vertices"] += list.size();
    } else if (keyword == "FIELD") {
      (void)c.token("the FIELD name");
      const std::size_t arrays = c.count("the number of FIELD arrays", c.remaining());
      for (std::size_t a = 0; a < arrays; ++a) {
        (void)c.token("a FIELD array name");
        const std::size_t components = c.count("the number of components", k_int_max);
        const std::size_t tuples = c.count("the number of tuples", k_int_max);
        const std::string type(c.token("the FIELD array data type"));
        if (vtk_type_size(type) == 0) c.fail_line(cat("unknown FIELD array data type ", quote(type)));
        r.skip_values(components * tuples, type);
      }
    } else if (keyword == "METADATA") {
      // Informational block (VTK >= 8): it ends at the first empty line.
      c.skip_line();
      while (!c.rest_of_line().empty() && c.remaining() > 0) {
      }
    } else if (keyword == "POINT_DATA" || keyword == "CELL_DATA") {
      break;  // attributes: geometry is complete
    } else {
      c.fail_line(cat("unknown or misplaced section ", quote(keyword), " in a ", std::string(dataset), " file"));
    }
  }
  if (!have_points) c.fail_line("no POINTS section");
  if (grid) {
    if (have_cells != have_types) c.fail_line(have_cells ? "CELLS without CELL_TYPES" : "CELL_TYPES without CELLS");
    if (types.size() != cells.size()) {
      c.fail_line(cat("CELL_TYPES has ", types.size(), " entries for ", cells.size(), " cells"));
    }
    add_vtk_cells(mesh, info, cells, types, [&](std::size_t pos) { return r.where_at(pos); });
  } else {
    add_vtk_polydata(mesh, lines, polygons, strips, [&](std::size_t pos) { return r.where_at(pos); });
  }
  return mesh.finish(name);
}

}  // namespace isoneedle::host::detail
