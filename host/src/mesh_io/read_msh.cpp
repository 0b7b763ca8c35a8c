// Gmsh MSH reader: v1 ($NOD/$ELM), v2.x and v4.1, ASCII and binary.
// Format: Gmsh reference manual, §9.1 "MSH file format" and §9.2 "legacy formats"
// (C. Geuzaine, J.-F. Remacle, "Gmsh", IJNME 79(11), 2009).
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <map>
#include <string>
#include <utility>

#include "read_cursor.hpp"

namespace isoneedle::host::detail {
namespace {

constexpr std::size_t k_int_max = static_cast<std::size_t>(std::numeric_limits<int>::max());

// Node count and name of a Gmsh element type; 0 nodes for a type we do not know.
struct GmshType {
  int nodes = 0;
  const char* name = "unknown";
  bool rejected = false;  // higher-order triangles/tetrahedra: better an error than a vanished mesh
};

GmshType gmsh_type(long long type) {
  switch (type) {
    case 1: return {2, "line"};
    case 2: return {3, "triangle"};
    case 3: return {4, "quadrangle"};
    case 4: return {4, "tetrahedron"};
    case 5: return {8, "hexahedron"};
    case 6: return {6, "prism"};
    case 7: return {5, "pyramid"};
    case 8: return {3, "3-node line"};
    case 9: return {6, "6-node triangle", true};
    case 10: return {9, "9-node quadrangle"};
    case 11: return {10, "10-node tetrahedron", true};
    case 12: return {27, "27-node hexahedron"};
    case 13: return {18, "18-node prism"};
    case 14: return {14, "14-node pyramid"};
    case 15: return {1, "point"};
    case 16: return {8, "8-node quadrangle"};
    case 17: return {20, "20-node hexahedron"};
    case 18: return {15, "15-node prism"};
    case 19: return {13, "13-node pyramid"};
    case 20: return {9, "9-node triangle", true};
    case 21: return {10, "10-node triangle", true};
    case 22: return {12, "12-node triangle", true};
    case 23: return {15, "15-node triangle", true};
    case 24: return {15, "15-node incomplete triangle", true};
    case 25: return {21, "21-node triangle", true};
    case 26: return {4, "4-node line"};
    case 27: return {5, "5-node line"};
    case 28: return {6, "6-node line"};
    case 29: return {20, "20-node tetrahedron", true};
    case 30: return {35, "35-node tetrahedron", true};
    case 31: return {56, "56-node tetrahedron", true};
    case 92: return {64, "64-node hexahedron"};
    case 93: return {125, "125-node hexahedron"};
    default: return {};
  }
}

std::string type_label(long long type) { return cat("gmsh type ", type, " (", gmsh_type(type).name, ")"); }

// Reads MSH values either as ASCII tokens or as native little-endian binary of fixed sizes
// (int = 4 bytes, size_t = data-size = 8 bytes, double = 8 bytes).
struct Values {
  ReadCursor& c;
  bool binary;
  std::size_t start = 0;  // byte where the current record began (binary error positions)

  void begin_record() {
    if (binary) {
      start = c.pos();
    } else {
      c.eof_ahead();
      c.mark();
    }
  }
  std::string where() const { return binary ? c.where_byte_at(start) : c.where_line(); }
  [[noreturn]] void fail(const std::string& message) const { throw InputError(where(), message); }

  long long int32(std::string_view what) {
    return binary ? static_cast<long long>(c.binary<std::int32_t>(false, what)) : c.integer(what);
  }
  // A size_t field (count or tag); negative ASCII values are errors.
  std::size_t size(std::string_view what, std::size_t max = std::numeric_limits<std::size_t>::max()) {
    if (!binary) return c.count(what, max);
    const std::uint64_t v = c.binary<std::uint64_t>(false, what);
    if (v > max) fail(cat("expected ", what, " <= ", max, ", found ", v));
    return static_cast<std::size_t>(v);
  }
  double real(std::string_view what) { return binary ? c.binary<double>(false, what) : c.real(what); }
  double coordinate() {
    if (!binary) return c.coordinate();
    const std::size_t at = c.pos();
    const double v = c.binary<double>(false, "a coordinate");
    if (std::isnan(v)) throw InputError(c.where_byte_at(at), "coordinate is NaN");
    if (std::isinf(v)) throw InputError(c.where_byte_at(at), "coordinate is infinite");
    return v;
  }
  // Before a loop of `count` records of at least `record_bytes` bytes (binary), fail if they cannot fit.
  void need(std::size_t count, std::size_t record_bytes, std::string_view what) const {
    if (binary) c.need_records(count, record_bytes, what);
  }
};

int region_value(long long tag, const Values& v) {
  if (tag < std::numeric_limits<int>::min() || tag > std::numeric_limits<int>::max()) {
    v.fail(cat("physical tag ", tag, " does not fit a 32-bit int"));
  }
  return static_cast<int>(tag);
}

// Stores one element of a kept type (nodes given as file ids), or counts it as skipped.
void keep_element(MeshAssembly& mesh, MeshReadInfo& info, long long type, const long long* ids, int region,
                  long long element, const Values& v) {
  const GmshType t = gmsh_type(type);
  if (t.rejected) {
    v.fail(cat("element ", element, " is a ", t.name, " (gmsh type ", type,
               "): higher-order elements are not supported; re-mesh with -order 1"));
  }
  const auto where = [&v] { return v.where(); };
  int n[4];
  switch (type) {
    case 4:
      for (int k = 0; k < 4; ++k) n[k] = mesh.node_index(ids[k], element, where);
      mesh.add_tetrahedron(n, region);
      break;
    case 2:
      for (int k = 0; k < 3; ++k) n[k] = mesh.node_index(ids[k], element, where);
      mesh.add_triangle(n[0], n[1], n[2], region);
      break;
    case 1:
      for (int k = 0; k < 2; ++k) n[k] = mesh.node_index(ids[k], element, where);
      mesh.add_edge(n[0], n[1], region);
      break;
    default: info.skipped[type_label(type)] += 1;
  }
}

bool iequals(std::string_view a, std::string_view b) {
  return a.size() == b.size() && std::equal(a.begin(), a.end(), b.begin(), [](char x, char y) {
           return std::tolower(static_cast<unsigned char>(x)) == std::tolower(static_cast<unsigned char>(y));
         });
}

// Skips a section we do not read: everything up to and including "$End<name>" (case-insensitive
// search for the v1 spelling "$ENDNAME" too).
void skip_section(ReadCursor& c, std::string_view section) {
  const std::string end_tag = cat("$End", section.substr(1));
  const std::string_view data = c.data();
  for (std::size_t p = data.find('$', c.pos()); p != std::string_view::npos; p = data.find('$', p + 1)) {
    if (p + end_tag.size() <= data.size() && iequals(data.substr(p, end_tag.size()), end_tag)) {
      c.seek(p + end_tag.size());
      return;
    }
  }
  c.fail_line(cat("section ", quote(section), " is never closed by ", end_tag));
}

void expect_end(ReadCursor& c, std::string_view end_tag, const std::string& after) {
  const std::string_view t = c.try_token();
  if (t.empty()) c.fail_line(cat("expected ", end_tag, " after ", after, ", file ends"));
  if (!iequals(t, end_tag)) c.fail_line(cat("expected ", end_tag, " after ", after, ", found ", quote(t)));
}

// Before record i of n in an ASCII section: the file or the section must not end early.
void expect_more(ReadCursor& c, std::size_t n, std::size_t i, std::string_view what) {
  if (c.eof_ahead()) c.fail_line(cat("expected ", n, " ", what, ", file ends after ", i));
  const std::string_view next = c.peek_token();
  if (next.front() == '$') {
    c.mark();
    c.fail_line(cat("expected ", n, " ", what, ", the section ends (", quote(next), ") after ", i));
  }
}

// ---- MSH v1 (SOFA's liver files): $NOD/$ENDNOD, $ELM/$ENDELM, always ASCII ----

void read_v1_nodes(ReadCursor& c, MeshAssembly& mesh) {
  const std::size_t n = c.count("the number of nodes", k_int_max);
  mesh.reserve_nodes(std::min(n, c.remaining() / 8));
  for (std::size_t i = 0; i < n; ++i) {
    expect_more(c, n, i, "nodes");
    const long long id = c.integer("a node id");
    const double x = c.coordinate(), y = c.coordinate(), z = c.coordinate();
    mesh.add_node(id, x, y, z, [&c] { return c.where_line(); });
  }
  expect_end(c, "$ENDNOD", cat(n, " nodes"));
}

void read_v1_elements(ReadCursor& c, MeshAssembly& mesh, MeshReadInfo& info) {
  const std::size_t n = c.count("the number of elements", k_int_max);
  Values v{c, false};
  for (std::size_t i = 0; i < n; ++i) {
    expect_more(c, n, i, "elements");
    v.begin_record();
    const long long id = c.integer("an element id");
    const long long type = c.integer("an element type");
    const long long reg_phys = c.integer("a physical region");
    (void)c.integer("an elementary region");
    const std::size_t nodes = c.count("the number of nodes of an element", c.remaining() / 2);
    const GmshType t = gmsh_type(type);
    if ((type == 1 || type == 2 || type == 4) && static_cast<int>(nodes) != t.nodes) {
      c.fail_line(cat("element ", id, " of ", type_label(type), " has ", nodes, " nodes, expected ", t.nodes));
    }
    long long ids[4] = {0, 0, 0, 0};
    for (std::size_t k = 0; k < nodes; ++k) {
      const long long node = c.integer("a node id of an element");
      if (k < 4) ids[k] = node;
    }
    keep_element(mesh, info, type, ids, region_value(reg_phys, v), id, v);
  }
  expect_end(c, "$ENDELM", cat(n, " elements"));
}

// ---- MSH v2.x ----

void read_v2_nodes(ReadCursor& c, MeshAssembly& mesh, bool binary) {
  Values v{c, binary};
  const std::size_t n = c.count("the number of nodes", k_int_max);
  if (binary) {
    c.skip_line();
    v.need(n, 4 + 3 * 8, "nodes");
  }
  mesh.reserve_nodes(std::min(n, c.remaining() / 8));
  for (std::size_t i = 0; i < n; ++i) {
    if (!binary) expect_more(c, n, i, "nodes");
    v.begin_record();
    const long long id = v.int32("a node id");
    const double x = v.coordinate(), y = v.coordinate(), z = v.coordinate();
    mesh.add_node(id, x, y, z, [&v] { return v.where(); });
  }
  expect_end(c, "$EndNodes", cat(n, " nodes"));
}

void read_v2_elements(ReadCursor& c, MeshAssembly& mesh, MeshReadInfo& info, bool binary) {
  Values v{c, binary};
  const std::size_t n = c.count("the number of elements", k_int_max);
  std::vector<long long> ids;
  if (!binary) {
    for (std::size_t i = 0; i < n; ++i) {
      expect_more(c, n, i, "elements");
      v.begin_record();
      const long long id = c.integer("an element id");
      const long long type = c.integer("an element type");
      const std::size_t tags = c.count("the number of tags", c.remaining() / 2);
      long long region = 0;
      for (std::size_t k = 0; k < tags; ++k) {
        const long long tag = c.integer("an element tag");
        if (k == 0) region = tag;
      }
      const GmshType t = gmsh_type(type);
      if (t.nodes == 0) {  // unknown type: the rest of the line is its node list
        info.skipped[type_label(type)] += 1;
        c.skip_to_line_end();
        continue;
      }
      ids.assign(static_cast<std::size_t>(t.nodes), 0);
      for (auto& node : ids) node = c.integer(cat("a node id of element ", id, " (", t.name, ")"));
      c.expect_line_end(cat("element ", id, " (", t.name, " with ", t.nodes, " nodes)"));
      keep_element(mesh, info, type, ids.data(), region_value(region, v), id, v);
    }
  } else {
    c.skip_line();
    std::size_t done = 0;
    while (done < n) {
      v.begin_record();
      const long long type = v.int32("an element type");
      const long long count = v.int32("the number of elements in a block");
      const long long tags = v.int32("the number of tags");
      const GmshType t = gmsh_type(type);
      if (t.nodes == 0) v.fail(cat("unknown gmsh element type ", type, " in binary block"));
      if (count <= 0 || static_cast<std::size_t>(count) > n - done) {
        v.fail(cat("element block of ", count, " elements, expected 1..", n - done, " (remaining of ", n, ")"));
      }
      if (tags < 0 || static_cast<std::size_t>(tags) > c.remaining() / 4) v.fail(cat("bad number of tags ", tags));
      const auto ints = static_cast<std::size_t>(1 + tags + t.nodes);
      v.need(static_cast<std::size_t>(count), 4 * ints, "elements");
      ids.assign(static_cast<std::size_t>(t.nodes), 0);
      for (long long e = 0; e < count; ++e) {
        v.begin_record();
        const long long id = v.int32("an element id");
        long long region = 0;
        for (long long k = 0; k < tags; ++k) {
          const long long tag = v.int32("an element tag");
          if (k == 0) region = tag;
        }
        for (auto& node : ids) node = v.int32("a node id");
        keep_element(mesh, info, type, ids.data(), region_value(region, v), id, v);
      }
      done += static_cast<std::size_t>(count);
    }
  }
  expect_end(c, "$EndElements", cat(n, " elements"));
}

// ---- MSH v4.1 ----

using EntityRegions = std::map<std::pair<int, int>, int>;  // (dim, tag) -> first physical tag

void read_v4_entities(ReadCursor& c, EntityRegions& regions, bool binary) {
  Values v{c, binary};
  if (binary) c.skip_line();
  v.begin_record();
  std::size_t counts[4];
  for (auto& n : counts) n = v.size("an entity count", c.remaining());
  for (int dim = 0; dim < 4; ++dim) {
    for (std::size_t i = 0; i < counts[dim]; ++i) {
      v.begin_record();
      if (!binary && c.eof_ahead()) c.fail_line(cat("expected ", counts[dim], " entities of dimension ", dim, ", file ends"));
      const long long tag = v.int32("an entity tag");
      for (int k = 0; k < (dim == 0 ? 3 : 6); ++k) (void)v.real("an entity coordinate");
      const std::size_t phys = v.size("the number of physical tags", c.remaining() / 4);
      int region = 0;
      for (std::size_t k = 0; k < phys; ++k) {
        const long long p = v.int32("a physical tag");
        if (k == 0) region = region_value(p, v);
      }
      if (dim > 0) {
        const std::size_t bounding = v.size("the number of bounding entities", c.remaining() / 4);
        for (std::size_t k = 0; k < bounding; ++k) (void)v.int32("a bounding entity tag");
      }
      regions[{dim, region_value(tag, v)}] = region;
    }
  }
  expect_end(c, "$EndEntities", "the entities");
}

void read_v4_nodes(ReadCursor& c, MeshAssembly& mesh, bool binary) {
  Values v{c, binary};
  if (binary) c.skip_line();
  v.begin_record();
  const std::size_t blocks = v.size("the number of node blocks", c.remaining());
  const std::size_t n = v.size("the number of nodes", k_int_max);
  (void)v.size("the minimum node tag");
  (void)v.size("the maximum node tag");
  mesh.reserve_nodes(std::min(n, c.remaining() / 8));
  std::size_t done = 0;
  std::vector<long long> tags;
  for (std::size_t b = 0; b < blocks; ++b) {
    if (!binary && c.eof_ahead()) c.fail_line(cat("expected ", blocks, " node blocks, file ends after ", b));
    v.begin_record();
    const long long dim = v.int32("an entity dimension");
    (void)v.int32("an entity tag");
    const long long parametric = v.int32("the parametric flag");
    const std::size_t count = v.size("the number of nodes in a block", n - done);
    if (dim < 0 || dim > 3) v.fail(cat("entity dimension ", dim, ", expected 0..3"));
    if (parametric != 0 && parametric != 1) v.fail(cat("parametric flag ", parametric, ", expected 0 or 1"));
    const std::size_t extra = parametric ? static_cast<std::size_t>(dim) : 0;
    v.need(count, 8 + 8 * (3 + extra), "nodes");
    tags.clear();
    tags.reserve(std::min(count, c.remaining() / 2));
    for (std::size_t i = 0; i < count; ++i) {
      if (!binary) expect_more(c, n, done + i, "nodes");
      tags.push_back(static_cast<long long>(v.size("a node tag", static_cast<std::size_t>(std::numeric_limits<long long>::max()))));
    }
    for (std::size_t i = 0; i < count; ++i) {
      if (!binary) expect_more(c, n, done + i, "nodes");
      v.begin_record();
      const double x = v.coordinate(), y = v.coordinate(), z = v.coordinate();
      for (std::size_t k = 0; k < extra; ++k) (void)v.real("a parametric coordinate");
      mesh.add_node(tags[i], x, y, z, [&v] { return v.where(); });
    }
    done += count;
  }
  if (done != n) v.fail(cat("expected ", n, " nodes, the node blocks hold ", done));
  expect_end(c, "$EndNodes", cat(n, " nodes"));
}

void read_v4_elements(ReadCursor& c, MeshAssembly& mesh, MeshReadInfo& info, const EntityRegions& regions,
                      bool binary) {
  Values v{c, binary};
  if (binary) c.skip_line();
  v.begin_record();
  const std::size_t blocks = v.size("the number of element blocks", c.remaining());
  const std::size_t n = v.size("the number of elements", k_int_max);
  (void)v.size("the minimum element tag");
  (void)v.size("the maximum element tag");
  std::size_t done = 0;
  std::vector<long long> ids;
  for (std::size_t b = 0; b < blocks; ++b) {
    if (!binary && c.eof_ahead()) c.fail_line(cat("expected ", blocks, " element blocks, file ends after ", b));
    v.begin_record();
    const long long dim = v.int32("an entity dimension");
    const long long entity = v.int32("an entity tag");
    const long long type = v.int32("an element type");
    const std::size_t count = v.size("the number of elements in a block", n - done);
    const GmshType t = gmsh_type(type);
    if (t.nodes == 0) {
      if (binary) v.fail(cat("unknown gmsh element type ", type, " in a binary element block"));
      for (std::size_t i = 0; i < count; ++i) {  // ASCII: one element per line
        if (c.eof_ahead()) c.fail_line(cat("expected ", n, " elements, file ends after ", done + i));
        c.skip_line();
      }
      info.skipped[type_label(type)] += count;
      done += count;
      continue;
    }
    const auto it = regions.find({static_cast<int>(std::clamp<long long>(dim, -1, 4)),
                                  static_cast<int>(std::clamp<long long>(entity, std::numeric_limits<int>::min(),
                                                                         std::numeric_limits<int>::max()))});
    const int region = it == regions.end() ? 0 : it->second;
    v.need(count, 8 * static_cast<std::size_t>(1 + t.nodes), "elements");
    ids.assign(static_cast<std::size_t>(t.nodes), 0);
    for (std::size_t i = 0; i < count; ++i) {
      if (!binary) expect_more(c, n, done + i, "elements");
      v.begin_record();
      const auto id = static_cast<long long>(v.size("an element tag", static_cast<std::size_t>(std::numeric_limits<long long>::max())));
      for (auto& node : ids) {
        node = static_cast<long long>(v.size("a node tag", static_cast<std::size_t>(std::numeric_limits<long long>::max())));
      }
      if (!binary) c.expect_line_end(cat("element ", id, " (", t.name, " with ", t.nodes, " nodes)"));
      keep_element(mesh, info, type, ids.data(), region, id, v);
    }
    done += count;
  }
  if (done != n) v.fail(cat("expected ", n, " elements, the element blocks hold ", done));
  expect_end(c, "$EndElements", cat(n, " elements"));
}

}  // namespace

Mesh parse_msh(std::string_view bytes, const std::string& name, MeshReadInfo& info) {
  ReadCursor c(bytes, name);
  MeshAssembly mesh;
  const std::string_view first = c.try_token();
  bool have_nodes = false;
  bool have_elements = false;

  if (first == "$NOD") {  // v1
    info.format = "MSH 1 ASCII";
    std::string_view section = first;
    while (!section.empty()) {
      if (section == "$NOD") {
        if (have_nodes) c.fail_line("second $NOD section");
        read_v1_nodes(c, mesh);
        have_nodes = true;
      } else if (section == "$ELM") {
        if (!have_nodes) c.fail_line("$ELM before $NOD: nodes must come first");
        if (have_elements) c.fail_line("second $ELM section");
        read_v1_elements(c, mesh, info);
        have_elements = true;
      } else if (section.front() == '$') {
        skip_section(c, section);
      } else {
        c.fail_line(cat("expected a section ($NOD, $ELM), found ", quote(section)));
      }
      section = c.try_token();
    }
    if (!have_nodes) c.fail_line("no $NOD section");
    return mesh.finish(name);
  }

  if (first != "$MeshFormat") {
    c.fail_line(cat("expected $MeshFormat (MSH 2/4) or $NOD (MSH 1) at the start of a Gmsh file, found ", quote(first)));
  }
  const std::string_view version = c.token("the MSH version");
  int major = 0;
  if (version == "4.1") {
    major = 4;
  } else if (version == "2" || version == "2.0" || version == "2.1" || version == "2.2") {
    major = 2;
  } else {
    c.fail_line(cat("MSH version ", quote(version), " is not supported: expected 2.2 or 4.1 (or v1 $NOD)"));
  }
  const long long file_type = c.integer("the file type (0 ASCII, 1 binary)");
  if (file_type != 0 && file_type != 1) c.fail_line(cat("expected file type 0 (ASCII) or 1 (binary), found ", file_type));
  const long long data_size = c.integer("the data size");
  if (data_size != 8) c.fail_line(cat("expected data size 8, found ", data_size));
  const bool binary = file_type == 1;
  info.format = cat("MSH ", std::string(version), binary ? " binary" : " ASCII");
  if (binary) {
    c.skip_line();
    const std::size_t at = c.pos();
    const auto one = c.binary<std::int32_t>(false, "the endianness check int");
    if (one != 1) {
      throw InputError(c.where_byte_at(at), cat("binary MSH endianness check failed: expected 1, read ", one,
                                                one == 16777216 ? " (byte-swapped file?)" : ""));
    }
  }
  expect_end(c, "$EndMeshFormat", "the format line");

  EntityRegions regions;
  for (std::string_view section = c.try_token(); !section.empty(); section = c.try_token()) {
    if (section == "$Nodes") {
      if (have_nodes) c.fail_line("second $Nodes section");
      if (major == 2) {
        read_v2_nodes(c, mesh, binary);
      } else {
        read_v4_nodes(c, mesh, binary);
      }
      have_nodes = true;
    } else if (section == "$Elements") {
      if (!have_nodes) c.fail_line("$Elements before $Nodes: nodes must come first");
      if (have_elements) c.fail_line("second $Elements section");
      if (major == 2) {
        read_v2_elements(c, mesh, info, binary);
      } else {
        read_v4_elements(c, mesh, info, regions, binary);
      }
      have_elements = true;
    } else if (section == "$Entities" && major == 4) {
      read_v4_entities(c, regions, binary);
    } else if (section == "$PartitionedEntities") {
      c.fail_line("partitioned MSH files are not supported: save the mesh unpartitioned");
    } else if (section.front() == '$' && section.size() > 1 && !iequals(section.substr(0, 4), "$End")) {
      skip_section(c, section);  // $PhysicalNames, $NodeData, $Periodic, ...
    } else {
      c.fail_line(cat("expected a section ($Nodes, $Elements, ...), found ", quote(section)));
    }
  }
  if (!have_nodes) c.fail_line("no $Nodes section");
  return mesh.finish(name);
}

}  // namespace isoneedle::host::detail
