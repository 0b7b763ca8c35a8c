#pragma once
// Private to the mesh readers: a bounds-checked cursor over a whole file held in memory, with both
// text (whitespace tokens, lines) and binary (fixed-size little/big-endian values) access, and the
// error helpers that turn a position into "file:line" or "file@byte N".
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <limits>
#include <string>
#include <string_view>
#include <type_traits>
#include <unordered_map>
#include <vector>

#include "isoneedle/core/error.hpp"
#include "isoneedle/core/mesh.hpp"
#include "isoneedle/host/mesh_reader.hpp"

namespace isoneedle::host::detail {

/// Concatenates printable pieces into a message.
template <class... Parts>
std::string cat(const Parts&... parts) {
  std::string out;
  auto append = [&out](const auto& p) {
    using P = std::decay_t<decltype(p)>;
    if constexpr (std::is_arithmetic_v<P> && !std::is_same_v<P, char>) {
      out += std::to_string(p);
    } else {
      out += p;
    }
  };
  (append(parts), ...);
  return out;
}

/// Shortens a token for quoting in an error message (fuzzed input can be huge or binary).
std::string quote(std::string_view token);

class ReadCursor {
public:
  ReadCursor(std::string_view data, std::string name) : m_data(data), m_name(std::move(name)) {}

  const std::string& name() const { return m_name; }
  std::string_view data() const { return m_data; }
  std::size_t pos() const { return m_pos; }
  std::size_t size() const { return m_data.size(); }
  std::size_t remaining() const { return m_data.size() - m_pos; }
  void seek(std::size_t pos) { m_pos = pos < m_data.size() ? pos : m_data.size(); }

  // ---- text ----
  /// Skips spaces, tabs, CR and LF; true when the file ends there.
  bool eof_ahead();
  /// Skips spaces, tabs and CR (not LF); true when a line end or the file end follows.
  bool at_line_end();
  /// The next whitespace-delimited token; throws "expected <what>, file ends" at the end.
  std::string_view token(std::string_view what);
  /// The next token or an empty view at the end of the file (does not throw).
  std::string_view try_token();
  /// The next token without consuming it (empty at the end).
  std::string_view peek_token();
  /// The rest of the current line (without CR/LF); moves past the LF.
  std::string_view rest_of_line();
  /// Throws unless the current line has nothing more than blanks.
  void expect_line_end(std::string_view after);
  /// Moves up to (not past) the next LF, e.g. over a trailing comment.
  void skip_to_line_end() {
    while (m_pos < m_data.size() && m_data[m_pos] != '\n') ++m_pos;
  }
  /// Moves just past the next LF (or to the end).
  void skip_line() { (void)rest_of_line(); }
  /// A token parsed as an integer; throws naming `what` for a non-numeric token.
  long long integer(std::string_view what);
  /// A token parsed as a non-negative count, at most `max`; throws naming `what` otherwise.
  std::size_t count(std::string_view what, std::size_t max);
  /// A token parsed as a double (any value, including NaN).
  double real(std::string_view what);
  /// A token parsed as a finite double; "coordinate is NaN" / "coordinate is infinite" otherwise.
  double coordinate();
  /// Throws unless the next token equals `keyword`.
  void expect_keyword(std::string_view keyword, std::string_view context);

  // ---- binary ----
  /// Throws "expected <n> bytes of <what>, only <r> remain" unless n bytes remain.
  void need_bytes(std::size_t n, std::string_view what) const;
  /// n bytes needed for `count` records of `record_size` bytes, overflow-safe.
  void need_records(std::size_t count, std::size_t record_size, std::string_view what) const;
  template <class T>
  T binary(bool big_endian, std::string_view what) {
    need_bytes(sizeof(T), what);
    unsigned char bytes[sizeof(T)];
    std::memcpy(bytes, m_data.data() + m_pos, sizeof(T));
    if (big_endian != host_is_big_endian()) {
      for (std::size_t i = 0; i < sizeof(T) / 2; ++i) std::swap(bytes[i], bytes[sizeof(T) - 1 - i]);
    }
    T value;
    std::memcpy(&value, bytes, sizeof(T));
    m_pos += sizeof(T);
    return value;
  }
  static bool host_is_big_endian() {
    const std::uint16_t one = 1;
    unsigned char first;
    std::memcpy(&first, &one, 1);
    return first == 0;
  }

  // ---- errors ----
  /// 1-based line of byte `pos`.
  std::size_t line_of(std::size_t pos) const;
  std::string where_line() const { return cat(m_name, ":", line_of(m_token_start)); }
  std::string where_line_at(std::size_t pos) const { return cat(m_name, ":", line_of(pos)); }
  std::string where_byte() const { return cat(m_name, "@byte ", m_pos); }
  std::string where_byte_at(std::size_t pos) const { return cat(m_name, "@byte ", pos); }
  /// Error at the start of the last token read (text).
  [[noreturn]] void fail_line(const std::string& message) const { throw InputError(where_line(), message); }
  /// Error at the current byte (binary).
  [[noreturn]] void fail_byte(const std::string& message) const { throw InputError(where_byte(), message); }
  /// Marks the current position as the place text errors point at.
  void mark() { m_token_start = m_pos; }

private:
  std::string_view m_data;
  std::string m_name;
  std::size_t m_pos = 0;
  std::size_t m_token_start = 0;
};

/// Nodes by their file id (MSH: sparse, 1-based) and the elements kept, turned into a Mesh at the end.
class MeshAssembly {
public:
  /// Adds node `id`; a duplicate id is an error at where() (a callable, evaluated only on error).
  template <class Where>
  void add_node(long long id, double x, double y, double z, const Where& where) {
    if (m_xyz.size() / 3 >= static_cast<std::size_t>(std::numeric_limits<int>::max())) {
      throw InputError(where(), "more nodes than a 32-bit index can address");
    }
    const auto [it, inserted] = m_index_of.emplace(id, static_cast<int>(m_xyz.size() / 3));
    if (!inserted) throw InputError(where(), cat("duplicate node id ", id, " (first defined as node ", it->second, " in file order)"));
    m_xyz.insert(m_xyz.end(), {x, y, z});
  }
  /// The dense index of node `id`; "node id <id> referenced by element <e> does not exist" otherwise.
  template <class Where>
  int node_index(long long id, long long element, const Where& where) const {
    const auto it = m_index_of.find(id);
    if (it == m_index_of.end()) throw InputError(where(), cat("node id ", id, " referenced by element ", element, " does not exist"));
    return it->second;
  }
  /// The dense index `index` (0-based files: VTK, VTU, OBJ) checked against the nodes so far.
  template <class Where>
  int checked_index(long long index, long long element, const Where& where) const {
    if (index < 0 || static_cast<unsigned long long>(index) >= node_count()) {
      throw InputError(where(), cat("point index ", index, " referenced by cell ", element, " is out of range [0, ",
                                    node_count(), ")"));
    }
    return static_cast<int>(index);
  }
  std::size_t node_count() const { return m_xyz.size() / 3; }
  void reserve_nodes(std::size_t n) { m_xyz.reserve(3 * n); m_index_of.reserve(n); }
  /// Adds nodes with ids 0..n-1 (dense formats) without the id table.
  void add_dense_node(double x, double y, double z) { m_xyz.insert(m_xyz.end(), {x, y, z}); m_dense = true; }

  void add_tetrahedron(const int (&v)[4], int region) { m_tets.insert(m_tets.end(), v, v + 4); m_tet_regions.push_back(region); }
  void add_triangle(int a, int b, int c, int region) { m_tris.insert(m_tris.end(), {a, b, c}); m_tri_regions.push_back(region); }
  void add_edge(int a, int b, int region) { m_lines.insert(m_lines.end(), {a, b}); m_line_regions.push_back(region); }

  /// Builds the Mesh and runs check_mesh_structure (throws InputError(source, first problem)).
  Mesh finish(std::string source);

private:
  std::unordered_map<long long, int> m_index_of;
  bool m_dense = false;
  std::vector<double> m_xyz;
  std::vector<int> m_tets, m_tris, m_lines;
  std::vector<int> m_tet_regions, m_tri_regions, m_line_regions;
};

// The per-format parsers (files read_<format>.cpp).
Mesh parse_msh(std::string_view bytes, const std::string& name, MeshReadInfo& info);
Mesh parse_vtk(std::string_view bytes, const std::string& name, MeshReadInfo& info);
Mesh parse_vtu(std::string_view bytes, const std::string& name, MeshReadInfo& info);
Mesh parse_obj(std::string_view bytes, const std::string& name, MeshReadInfo& info);
Mesh parse_stl(std::string_view bytes, const std::string& name, MeshReadInfo& info);

}  // namespace isoneedle::host::detail
