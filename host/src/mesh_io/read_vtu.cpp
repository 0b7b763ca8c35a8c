// VTK XML UnstructuredGrid (.vtu) reader: ascii, inline base64 and appended (raw or base64) data,
// no compression. A minimal tag/attribute scanner stands in for an XML library (none is a
// dependency): comments, processing instructions and the tags VTK writes are enough.
// Format: "VTK File Formats", VTK User's Guide 4th ed. (Kitware 2006), §19.3 "XML File Formats".
#include <algorithm>
#include <charconv>
#include <cstring>
#include <set>
#include <cmath>
#include <cstdint>
#include <limits>
#include <map>
#include <optional>

#include "read_cursor.hpp"
#include "vtk_cells.hpp"

namespace isoneedle::host::detail {
namespace {

struct Tag {
  std::string name;  // without '/', e.g. "DataArray"
  std::map<std::string, std::string, std::less<>> attributes;
  bool closing = false;       // </name>
  bool self_closing = false;  // <name ... />
  std::size_t begin = 0;      // byte of '<'
  std::size_t end = 0;        // byte after '>'
  std::string attribute(std::string_view key) const {
    const auto it = attributes.find(key);
    return it == attributes.end() ? std::string() : it->second;
  }
  bool has(std::string_view key) const { return attributes.find(key) != attributes.end(); }
};

bool xml_space(char ch) { return ch == ' ' || ch == '\t' || ch == '\r' || ch == '\n'; }

// Scans the tags of xml[0, limit) in order.
class TagScanner {
public:
  TagScanner(const ReadCursor& c, std::size_t limit) : m_c(c), m_xml(c.data().substr(0, limit)) {}

  std::optional<Tag> next() {
    for (;;) {
      const std::size_t lt = m_xml.find('<', m_pos);
      if (lt == std::string_view::npos) return std::nullopt;
      if (m_xml.compare(lt, 4, "<!--") == 0) {
        const std::size_t e = m_xml.find("-->", lt + 4);
        if (e == std::string_view::npos) fail(lt, "XML comment is never closed");
        m_pos = e + 3;
        continue;
      }
      if (m_xml.compare(lt, 2, "<?") == 0 || m_xml.compare(lt, 2, "<!") == 0) {
        const std::size_t e = m_xml.find('>', lt);
        if (e == std::string_view::npos) fail(lt, "XML declaration is never closed");
        m_pos = e + 1;
        continue;
      }
      return parse(lt);
    }
  }
  [[noreturn]] void fail(std::size_t pos, const std::string& message) const { throw InputError(m_c.where_line_at(pos), message); }
  std::size_t pos() const { return m_pos; }

private:
  Tag parse(std::size_t lt) {
    Tag tag;
    tag.begin = lt;
    std::size_t p = lt + 1;
    if (p < m_xml.size() && m_xml[p] == '/') {
      tag.closing = true;
      ++p;
    }
    const std::size_t name_begin = p;
    while (p < m_xml.size() && !xml_space(m_xml[p]) && m_xml[p] != '>' && m_xml[p] != '/') ++p;
    tag.name = std::string(m_xml.substr(name_begin, p - name_begin));
    if (tag.name.empty()) fail(lt, "expected an XML tag name after '<'");
    for (;;) {
      while (p < m_xml.size() && xml_space(m_xml[p])) ++p;
      if (p >= m_xml.size()) fail(lt, cat("XML tag <", tag.name, "> is never closed by '>'"));
      if (m_xml[p] == '>') {
        ++p;
        break;
      }
      if (m_xml[p] == '/') {
        if (p + 1 >= m_xml.size() || m_xml[p + 1] != '>') fail(p, cat("expected '/>' in tag <", tag.name, ">"));
        tag.self_closing = true;
        p += 2;
        break;
      }
      const std::size_t key_begin = p;
      while (p < m_xml.size() && m_xml[p] != '=' && !xml_space(m_xml[p]) && m_xml[p] != '>' && m_xml[p] != '/') ++p;
      const std::string key(m_xml.substr(key_begin, p - key_begin));
      while (p < m_xml.size() && xml_space(m_xml[p])) ++p;
      if (key.empty() || p >= m_xml.size() || m_xml[p] != '=') fail(key_begin, cat("expected key=\"value\" in tag <", tag.name, ">"));
      ++p;
      while (p < m_xml.size() && xml_space(m_xml[p])) ++p;
      if (p >= m_xml.size() || (m_xml[p] != '"' && m_xml[p] != '\'')) {
        fail(p, cat("expected a quoted value for attribute ", key, " of <", tag.name, ">"));
      }
      const char q = m_xml[p++];
      const std::size_t close = m_xml.find(q, p);
      if (close == std::string_view::npos) fail(p, cat("attribute ", key, " of <", tag.name, "> is never closed"));
      tag.attributes[key] = std::string(m_xml.substr(p, close - p));
      p = close + 1;
    }
    tag.end = p;
    m_pos = p;
    return tag;
  }

  const ReadCursor& m_c;
  std::string_view m_xml;
  std::size_t m_pos = 0;
};

struct ScalarType {
  std::size_t bytes = 0;
  bool is_float = false;
  bool is_signed = false;
};

std::optional<ScalarType> scalar_type(std::string_view t) {
  if (t == "Int8") return ScalarType{1, false, true};
  if (t == "UInt8") return ScalarType{1, false, false};
  if (t == "Int16") return ScalarType{2, false, true};
  if (t == "UInt16") return ScalarType{2, false, false};
  if (t == "Int32") return ScalarType{4, false, true};
  if (t == "UInt32") return ScalarType{4, false, false};
  if (t == "Int64") return ScalarType{8, false, true};
  if (t == "UInt64") return ScalarType{8, false, false};
  if (t == "Float32") return ScalarType{4, true, true};
  if (t == "Float64") return ScalarType{8, true, true};
  return std::nullopt;
}

int base64_value(unsigned char ch) {
  if (ch >= 'A' && ch <= 'Z') return ch - 'A';
  if (ch >= 'a' && ch <= 'z') return ch - 'a' + 26;
  if (ch >= '0' && ch <= '9') return ch - '0' + 52;
  if (ch == '+') return 62;
  if (ch == '/') return 63;
  return -1;
}

// Decodes base64 text[0, end), skipping whitespace. Each 4-character group is decoded on its own, so
// a header and data encoded separately (padding in the middle, as meshio writes) decode like one
// stream (as VTK writes). Stops once `max_bytes` are out (appended data holds every array).
std::string decode_base64(const ReadCursor& c, std::size_t begin, std::size_t end, std::size_t max_bytes) {
  std::string out;
  const std::string_view text = c.data();
  int group[4];
  int filled = 0;
  std::size_t group_begin = begin;
  for (std::size_t p = begin; p < end && out.size() < max_bytes; ++p) {
    const auto ch = static_cast<unsigned char>(text[p]);
    if (xml_space(static_cast<char>(ch))) continue;
    if (filled == 0) group_begin = p;
    if (ch == '=') {
      if (filled < 2) throw InputError(c.where_byte_at(p), "bad base64: '=' padding too early in a group");
      group[filled++] = -2;
    } else {
      const int v = base64_value(ch);
      if (v < 0) throw InputError(c.where_byte_at(p), cat("bad base64 character ", quote(std::string_view(text.data() + p, 1))));
      if (filled > 0 && group[filled - 1] == -2) throw InputError(c.where_byte_at(p), "bad base64: data after '=' padding");
      group[filled++] = v;
    }
    if (filled == 4) {
      const int n = group[3] != -2 ? 3 : (group[2] != -2 ? 2 : 1);
      const std::uint32_t bits = (static_cast<std::uint32_t>(group[0]) << 18) | (static_cast<std::uint32_t>(group[1]) << 12) |
                                 (static_cast<std::uint32_t>(std::max(group[2], 0)) << 6) |
                                 static_cast<std::uint32_t>(std::max(group[3], 0));
      out += static_cast<char>((bits >> 16) & 0xff);
      if (n > 1) out += static_cast<char>((bits >> 8) & 0xff);
      if (n > 2) out += static_cast<char>(bits & 0xff);
      filled = 0;
    }
  }
  if (filled != 0 && out.size() < max_bytes) {
    throw InputError(c.where_byte_at(group_begin), "bad base64: the text ends inside a 4-character group");
  }
  return out;
}

// The file as parsed: byte order, header type, appended data block.
struct VtuContext {
  const ReadCursor& c;
  bool big_endian = false;
  std::size_t header_bytes = 4;
  std::size_t appended_begin = std::string_view::npos;  // byte after '_'
  std::size_t appended_end = 0;
  bool appended_base64 = false;
};

// The values of one DataArray, as doubles (coordinates) or integers (cells): `content_begin`/`end`
// delimit the text between <DataArray ...> and </DataArray>.
struct ArrayValues {
  std::vector<double> reals;
  std::vector<long long> integers;
  std::size_t pos = 0;  // file position for messages
  bool binary = false;
};

template <class T>
T load(const char* p, bool big_endian) {
  unsigned char bytes[sizeof(T)];
  std::memcpy(bytes, p, sizeof(T));
  if (big_endian != ReadCursor::host_is_big_endian()) std::reverse(bytes, bytes + sizeof(T));
  T v;
  std::memcpy(&v, bytes, sizeof(T));
  return v;
}

ArrayValues read_array(const VtuContext& ctx, const Tag& tag, std::size_t content_end, bool want_reals,
                       std::size_t expected, std::string_view what) {
  const ReadCursor& c = ctx.c;
  const std::string type_name = tag.attribute("type");
  const auto type = scalar_type(type_name);
  if (!type) throw InputError(c.where_line_at(tag.begin), cat("unknown DataArray type ", quote(type_name), " for ", what));
  const std::string format = tag.attribute("format");
  ArrayValues out;
  out.pos = tag.begin;
  if (format == "ascii") {
    ReadCursor text(c.data().substr(0, content_end), c.name());
    text.seek(tag.end);
    for (std::size_t i = 0; i < expected; ++i) {
      if (text.eof_ahead()) text.fail_line(cat("expected ", expected, " values of ", what, ", the DataArray ends after ", i));
      if (want_reals) {
        out.reals.push_back(text.coordinate());
      } else {
        out.integers.push_back(text.integer(cat("an integer of ", what)));
      }
    }
    if (!text.eof_ahead()) {
      (void)text.try_token();
      text.fail_line(cat("expected ", expected, " values of ", what, ", the DataArray holds more"));
    }
    return out;
  }
  std::string bytes;
  std::size_t data_pos = 0;
  if (format == "binary") {
    bytes = decode_base64(c, tag.end, content_end, std::numeric_limits<std::size_t>::max());
    data_pos = tag.end;
  } else if (format == "appended") {
    if (ctx.appended_begin == std::string_view::npos) {
      throw InputError(c.where_line_at(tag.begin), cat("DataArray ", what, " is appended but the file has no <AppendedData>"));
    }
    long long offset = -1;
    const std::string o = tag.attribute("offset");
    const auto [e, ec] = std::from_chars(o.data(), o.data() + o.size(), offset);
    if (o.empty() || ec != std::errc() || e != o.data() + o.size() || offset < 0) {
      throw InputError(c.where_line_at(tag.begin), cat("expected a non-negative offset attribute for ", what, ", found ", quote(o)));
    }
    const std::size_t available = ctx.appended_end - ctx.appended_begin;
    if (static_cast<unsigned long long>(offset) >= available) {
      throw InputError(c.where_line_at(tag.begin), cat("appended data offset ", offset, " of ", what, " is past the end of the ",
                                                       available, " bytes of <AppendedData>"));
    }
    data_pos = ctx.appended_begin + static_cast<std::size_t>(offset);
    if (ctx.appended_base64) {
      bytes = decode_base64(c, data_pos, ctx.appended_end, std::numeric_limits<std::size_t>::max());
    } else {
      bytes = std::string(c.data().substr(data_pos, ctx.appended_end - data_pos));
    }
  } else {
    throw InputError(c.where_line_at(tag.begin), cat("expected DataArray format ascii, binary or appended, found ", quote(format)));
  }
  out.binary = true;
  out.pos = data_pos;
  if (bytes.size() < ctx.header_bytes) {
    throw InputError(c.where_byte_at(data_pos), cat("expected a ", ctx.header_bytes, "-byte size header for ", what, ", only ",
                                                    bytes.size(), " bytes"));
  }
  const std::uint64_t nbytes = ctx.header_bytes == 4 ? load<std::uint32_t>(bytes.data(), ctx.big_endian)
                                                     : load<std::uint64_t>(bytes.data(), ctx.big_endian);
  if (nbytes > bytes.size() - ctx.header_bytes) {
    throw InputError(c.where_byte_at(data_pos), cat("data block of ", what, " declares ", nbytes, " bytes, only ",
                                                    bytes.size() - ctx.header_bytes, " follow"));
  }
  if (expected > nbytes / type->bytes || nbytes != expected * type->bytes) {
    throw InputError(c.where_byte_at(data_pos), cat("expected ", expected, " values of ", what, " (", expected * type->bytes,
                                                    " bytes of ", type_name, "), the data block holds ", nbytes, " bytes"));
  }
  const char* p = bytes.data() + ctx.header_bytes;
  for (std::size_t i = 0; i < expected; ++i, p += type->bytes) {
    double real = 0.0;
    long long integer = 0;
    switch (type->bytes) {
      case 1: integer = type->is_signed ? load<std::int8_t>(p, false) : load<std::uint8_t>(p, false); break;
      case 2: integer = type->is_signed ? load<std::int16_t>(p, ctx.big_endian) : load<std::uint16_t>(p, ctx.big_endian); break;
      case 4:
        if (type->is_float) {
          real = load<float>(p, ctx.big_endian);
        } else {
          integer = type->is_signed ? load<std::int32_t>(p, ctx.big_endian) : load<std::uint32_t>(p, ctx.big_endian);
        }
        break;
      default:
        if (type->is_float) {
          real = load<double>(p, ctx.big_endian);
        } else if (type->is_signed) {
          integer = load<std::int64_t>(p, ctx.big_endian);
        } else {
          const auto u = load<std::uint64_t>(p, ctx.big_endian);
          integer = u > static_cast<std::uint64_t>(std::numeric_limits<long long>::max()) ? -1 : static_cast<long long>(u);
        }
    }
    if (want_reals) {
      if (!type->is_float) real = static_cast<double>(integer);
      if (std::isnan(real)) throw InputError(c.where_byte_at(data_pos), cat(what, " value ", i, ": coordinate is NaN"));
      if (std::isinf(real)) throw InputError(c.where_byte_at(data_pos), cat(what, " value ", i, ": coordinate is infinite"));
      out.reals.push_back(real);
    } else {
      if (type->is_float) throw InputError(c.where_line_at(tag.begin), cat("expected an integer DataArray type for ", what, ", found ", type_name));
      out.integers.push_back(integer);
    }
  }
  return out;
}

std::size_t count_attribute(const ReadCursor& c, const Tag& tag, std::string_view key) {
  const std::string v = tag.attribute(key);
  long long n = -1;
  const auto [e, ec] = std::from_chars(v.data(), v.data() + v.size(), n);
  if (v.empty() || ec != std::errc() || e != v.data() + v.size() || n < 0) {
    throw InputError(c.where_line_at(tag.begin), cat("expected a non-negative integer ", key, " in <", tag.name, ">, found ", quote(v)));
  }
  // Every point or cell takes at least one byte of the file: a larger count is a lie.
  if (static_cast<unsigned long long>(n) > c.size()) {
    throw InputError(c.where_line_at(tag.begin), cat(key, "=", n, " is more than the file (", c.size(), " bytes) can hold"));
  }
  return static_cast<std::size_t>(n);
}

}  // namespace

Mesh parse_vtu(std::string_view bytes, const std::string& name, MeshReadInfo& info) {
  ReadCursor c(bytes, name);
  VtuContext ctx{c};
  // Raw appended data may hold any byte: the XML ends at <AppendedData.
  std::size_t xml_end = bytes.size();
  const std::size_t appended_tag = bytes.find("<AppendedData");
  if (appended_tag != std::string_view::npos) {
    xml_end = appended_tag;
    TagScanner scanner(c, bytes.size());
    for (auto t = scanner.next(); t; t = scanner.next()) {
      if (t->begin == appended_tag) {
        const std::string encoding = t->attribute("encoding");
        if (encoding != "raw" && encoding != "base64") {
          throw InputError(c.where_line_at(t->begin), cat("expected AppendedData encoding raw or base64, found ", quote(encoding)));
        }
        ctx.appended_base64 = encoding == "base64";
        const std::size_t underscore = bytes.find('_', t->end);
        if (underscore == std::string_view::npos) {
          throw InputError(c.where_line_at(t->begin), "expected the '_' marker that starts the appended data");
        }
        ctx.appended_begin = underscore + 1;
        // The data ends at the closing tag; raw bytes may contain it by chance, so take the last one.
        const std::size_t close = bytes.rfind("</AppendedData>");
        ctx.appended_end = close == std::string_view::npos || close < ctx.appended_begin ? bytes.size() : close;
        break;
      }
      if (t->begin > appended_tag) break;
    }
  }
  TagScanner scanner(c, xml_end);
  std::optional<Tag> tag = scanner.next();
  if (!tag || tag->name != "VTKFile" || tag->closing) {
    throw InputError(c.where_line_at(tag ? tag->begin : 0), "expected a <VTKFile> root element");
  }
  if (tag->attribute("type") != "UnstructuredGrid") {
    throw InputError(c.where_line_at(tag->begin), cat("expected VTKFile type=\"UnstructuredGrid\", found ", quote(tag->attribute("type"))));
  }
  if (tag->has("compressor") && !tag->attribute("compressor").empty()) {
    throw InputError(c.where_line_at(tag->begin), cat("zlib-compressed VTU not supported (compressor=",
                                                      quote(tag->attribute("compressor")), "); write it uncompressed"));
  }
  const std::string order = tag->has("byte_order") ? tag->attribute("byte_order") : "LittleEndian";
  if (order != "LittleEndian" && order != "BigEndian") {
    throw InputError(c.where_line_at(tag->begin), cat("expected byte_order LittleEndian or BigEndian, found ", quote(order)));
  }
  ctx.big_endian = order == "BigEndian";
  const std::string header = tag->has("header_type") ? tag->attribute("header_type") : "UInt32";
  if (header != "UInt32" && header != "UInt64") {
    throw InputError(c.where_line_at(tag->begin), cat("expected header_type UInt32 or UInt64, found ", quote(header)));
  }
  ctx.header_bytes = header == "UInt32" ? 4 : 8;
  info.format = cat("VTU (", order, ", header ", header, ")");

  MeshAssembly mesh;
  bool any_piece = false;
  bool piece_open = false;
  std::string section;  // the enclosing Points / Cells / PointData / CellData element
  std::size_t piece_points = 0, piece_cells = 0, node_offset = 0;
  bool have_points = false;
  std::optional<ArrayValues> connectivity, offsets, types;
  std::set<std::string> formats;
  auto content_end_of = [&](const Tag& t) {
    if (t.self_closing) return t.end;
    const std::size_t close = bytes.find("</DataArray>", t.end);
    if (close == std::string_view::npos || close > xml_end) scanner.fail(t.begin, "<DataArray> is never closed by </DataArray>");
    return close;
  };
  auto finish_piece = [&](std::size_t at) {
    if (!have_points) throw InputError(c.where_line_at(at), "the Piece has no <Points> DataArray");
    if (piece_cells > 0 && (!connectivity || !offsets || !types)) {
      throw InputError(c.where_line_at(at), "the Piece's <Cells> need connectivity, offsets and types DataArrays");
    }
    if (piece_cells > 0) {
      CellList cells;
      std::size_t previous = 0;
      for (std::size_t i = 0; i < piece_cells; ++i) {
        const long long e = offsets->integers[i];
        if (e < static_cast<long long>(previous) || static_cast<unsigned long long>(e) > connectivity->integers.size()) {
          throw InputError(offsets->binary ? c.where_byte_at(offsets->pos) : c.where_line_at(offsets->pos),
                           cat("cell offset ", i, " = ", e, " is not within [", previous, ", ", connectivity->integers.size(), "]"));
        }
        cells.begin.push_back(previous);
        cells.pos.push_back(connectivity->pos);
        previous = static_cast<std::size_t>(e);
      }
      cells.end = previous;
      cells.conn = std::move(connectivity->integers);
      for (long long& v : cells.conn) {
        if (v < 0 || static_cast<std::size_t>(v) >= piece_points) {
          throw InputError(connectivity->binary ? c.where_byte_at(connectivity->pos) : c.where_line_at(connectivity->pos),
                           cat("point index ", v, " in the connectivity is out of range [0, ", piece_points, ")"));
        }
        v += static_cast<long long>(node_offset);
      }
      const bool binary = connectivity->binary;
      add_vtk_cells(mesh, info, cells, types->integers,
                    [&](std::size_t pos) { return binary ? c.where_byte_at(pos) : c.where_line_at(pos); });
    }
    connectivity.reset();
    offsets.reset();
    types.reset();
    have_points = false;
  };
  for (tag = scanner.next(); tag; tag = scanner.next()) {
    const Tag& t = *tag;
    if (t.name == "Piece") {
      if (t.closing) {
        if (!piece_open) scanner.fail(t.begin, "</Piece> without <Piece>");
        finish_piece(t.begin);
        piece_open = false;
        continue;
      }
      if (piece_open) scanner.fail(t.begin, "<Piece> inside a <Piece>");
      any_piece = true;
      node_offset = mesh.node_count();
      piece_points = count_attribute(c, t, "NumberOfPoints");
      piece_cells = count_attribute(c, t, "NumberOfCells");
      piece_open = true;
      if (t.self_closing) {
        finish_piece(t.begin);
        piece_open = false;
      }
    } else if (t.name == "Points" || t.name == "Cells" || t.name == "PointData" || t.name == "CellData") {
      section = t.closing || t.self_closing ? std::string() : t.name;
    } else if (t.name == "DataArray" && !t.closing) {
      const std::size_t content_end = content_end_of(t);
      formats.insert(t.attribute("format"));
      if (section == "Points") {
        if (t.attribute("NumberOfComponents") != "3") {
          scanner.fail(t.begin, cat("expected NumberOfComponents=\"3\" for the points, found ", quote(t.attribute("NumberOfComponents"))));
        }
        ArrayValues points = read_array(ctx, t, content_end, true, 3 * piece_points, "the points");
        mesh.reserve_nodes(mesh.node_count() + piece_points);
        for (std::size_t i = 0; i < piece_points; ++i) {
          mesh.add_dense_node(points.reals[3 * i], points.reals[3 * i + 1], points.reals[3 * i + 2]);
        }
        have_points = true;
      } else if (section == "Cells") {
        const std::string array = t.attribute("Name");
        if (array == "offsets") {
          offsets = read_array(ctx, t, content_end, false, piece_cells, "the cell offsets");
        } else if (array == "types") {
          types = read_array(ctx, t, content_end, false, piece_cells, "the cell types");
        } else if (array == "connectivity") {
          if (!offsets) {
            // Connectivity comes first in VTK's files; its length is the last offset. Read the
            // offsets ahead (the next DataArray named "offsets" in this Cells element).
            TagScanner ahead(c, xml_end);
            for (auto a = ahead.next(); a; a = ahead.next()) {
              if (a->begin <= t.begin) continue;
              if (a->name == "Cells" && a->closing) break;
              if (a->name == "DataArray" && !a->closing && a->attribute("Name") == "offsets") {
                offsets = read_array(ctx, *a, content_end_of(*a), false, piece_cells, "the cell offsets");
                break;
              }
            }
            if (!offsets) scanner.fail(t.begin, "<Cells> has no DataArray named offsets");
          }
          const long long last = piece_cells == 0 ? 0 : offsets->integers.back();
          if (last < 0 || static_cast<unsigned long long>(last) > c.size()) {
            scanner.fail(t.begin, cat("the last cell offset ", last, " is not a connectivity length this file can hold"));
          }
          connectivity = read_array(ctx, t, content_end, false, static_cast<std::size_t>(last), "the connectivity");
        }
      }
      // PointData / CellData arrays (and unknown ones) are not geometry: skipped.
    }
  }
  if (piece_open) throw InputError(c.where_line_at(xml_end), "a <Piece> is never closed by </Piece>");
  if (!any_piece) throw InputError(c.where_line_at(0), "no <Piece> in the UnstructuredGrid");
  for (const std::string& f : formats) info.format += " " + f;
  return mesh.finish(name);
}

}  // namespace isoneedle::host::detail
