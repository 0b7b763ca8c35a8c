#include "read_cursor.hpp"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <limits>

#include "isoneedle/core/mesh_check.hpp"

namespace isoneedle::host::detail {
namespace {

bool is_space(char c) { return c == ' ' || c == '\t' || c == '\r' || c == '\n' || c == '\f' || c == '\v'; }

}  // namespace

std::string quote(std::string_view token) {
  std::string out = "'";
  const std::size_t n = std::min<std::size_t>(token.size(), 40);
  for (std::size_t i = 0; i < n; ++i) {
    const auto c = static_cast<unsigned char>(token[i]);
    if (c >= 0x20 && c < 0x7f) {
      out += static_cast<char>(c);
    } else {
      static const char* hex = "0123456789abcdef";
      out += "\\x";
      out += hex[c >> 4];
      out += hex[c & 15];
    }
  }
  if (token.size() > n) out += "...";
  out += "'";
  return out;
}

bool ReadCursor::eof_ahead() {
  while (m_pos < m_data.size() && is_space(m_data[m_pos])) ++m_pos;
  if (m_pos >= m_data.size()) m_token_start = m_pos;  // errors about the end point at the end
  return m_pos >= m_data.size();
}

bool ReadCursor::at_line_end() {
  while (m_pos < m_data.size() && m_data[m_pos] != '\n' && is_space(m_data[m_pos])) ++m_pos;
  return m_pos >= m_data.size() || m_data[m_pos] == '\n';
}

std::string_view ReadCursor::try_token() {
  eof_ahead();
  m_token_start = m_pos;
  const std::size_t begin = m_pos;
  while (m_pos < m_data.size() && !is_space(m_data[m_pos])) ++m_pos;
  return m_data.substr(begin, m_pos - begin);
}

std::string_view ReadCursor::token(std::string_view what) {
  const std::string_view t = try_token();
  if (t.empty()) fail_line(cat("expected ", what, ", file ends"));
  return t;
}

std::string_view ReadCursor::peek_token() {
  const std::size_t saved = m_pos;
  const std::size_t saved_start = m_token_start;
  const std::string_view t = try_token();
  m_pos = saved;
  m_token_start = saved_start;
  return t;
}

std::string_view ReadCursor::rest_of_line() {
  m_token_start = m_pos;
  const std::size_t begin = m_pos;
  while (m_pos < m_data.size() && m_data[m_pos] != '\n') ++m_pos;
  std::size_t end = m_pos;
  if (m_pos < m_data.size()) ++m_pos;
  if (end > begin && m_data[end - 1] == '\r') --end;
  return m_data.substr(begin, end - begin);
}

void ReadCursor::expect_line_end(std::string_view after) {
  if (!at_line_end()) {
    const std::string_view t = try_token();
    fail_line(cat("expected the end of the line after ", after, ", found ", quote(t)));
  }
}

long long ReadCursor::integer(std::string_view what) {
  std::string_view t = token(what);
  std::string_view digits = t;
  if (digits.size() > 1 && digits.front() == '+') digits.remove_prefix(1);
  long long value = 0;
  const auto [end, ec] = std::from_chars(digits.data(), digits.data() + digits.size(), value);
  if (ec == std::errc::result_out_of_range) fail_line(cat("expected ", what, ", found ", quote(t), " (out of range)"));
  if (ec != std::errc() || end != digits.data() + digits.size()) {
    fail_line(cat("expected ", what, " (an integer), found ", quote(t)));
  }
  return value;
}

std::size_t ReadCursor::count(std::string_view what, std::size_t max) {
  const long long value = integer(what);
  if (value < 0) fail_line(cat("expected ", what, " >= 0, found ", value));
  if (static_cast<unsigned long long>(value) > max) {
    fail_line(cat("expected ", what, " <= ", max, " (what the rest of the file can hold), found ", value));
  }
  return static_cast<std::size_t>(value);
}

double ReadCursor::real(std::string_view what) {
  const std::string_view t = token(what);
  std::string_view digits = t;
  if (digits.size() > 1 && digits.front() == '+') digits.remove_prefix(1);
  double value = 0.0;
  const auto [end, ec] = std::from_chars(digits.data(), digits.data() + digits.size(), value);
  if (ec == std::errc::result_out_of_range) {
    // from_chars reports overflow and underflow alike; subnormal/overflowing literals are bad input.
    fail_line(cat("expected ", what, ", found ", quote(t), " (out of double range)"));
  }
  if (ec != std::errc() || end != digits.data() + digits.size()) {
    fail_line(cat("expected ", what, " (a number), found ", quote(t)));
  }
  return value;
}

double ReadCursor::coordinate() {
  const double v = real("a coordinate");
  if (std::isnan(v)) fail_line("coordinate is NaN");
  if (std::isinf(v)) fail_line("coordinate is infinite");
  return v;
}

void ReadCursor::expect_keyword(std::string_view keyword, std::string_view context) {
  const std::string_view t = try_token();
  if (t.empty()) fail_line(cat("expected ", keyword, " ", context, ", file ends"));
  if (t != keyword) fail_line(cat("expected ", keyword, " ", context, ", found ", quote(t)));
}

void ReadCursor::need_bytes(std::size_t n, std::string_view what) const {
  if (n > remaining()) fail_byte(cat("expected ", n, " bytes of ", what, ", only ", remaining(), " remain (truncated file?)"));
}

void ReadCursor::need_records(std::size_t count, std::size_t record_size, std::string_view what) const {
  if (record_size != 0 && count > remaining() / record_size) {
    fail_byte(cat("expected ", count, " ", what, " of ", record_size, " bytes, only ", remaining(),
                  " bytes remain (truncated file or a count that lies)"));
  }
}

std::size_t ReadCursor::line_of(std::size_t pos) const {
  pos = std::min(pos, m_data.size());
  return 1 + static_cast<std::size_t>(std::count(m_data.begin(), m_data.begin() + static_cast<std::ptrdiff_t>(pos), '\n'));
}

// ---- MeshAssembly ----

Mesh MeshAssembly::finish(std::string source) {
  Mesh mesh;
  const Index nv = static_cast<Index>(m_xyz.size() / 3);
  mesh.vertices.resize(nv, 3);
  for (Index i = 0; i < nv; ++i) {
    for (Index k = 0; k < 3; ++k) mesh.vertices(i, k) = m_xyz[static_cast<std::size_t>(3 * i + k)];
  }
  auto fill = [](auto& matrix, const std::vector<int>& flat) {
    const Index cols = matrix.cols();
    matrix.resize(static_cast<Index>(flat.size()) / cols, cols);
    for (Index r = 0; r < matrix.rows(); ++r) {
      for (Index c = 0; c < cols; ++c) matrix(r, c) = flat[static_cast<std::size_t>(r * cols + c)];
    }
  };
  fill(mesh.tetrahedra, m_tets);
  fill(mesh.triangles, m_tris);
  fill(mesh.edges, m_lines);
  mesh.tetrahedron_regions = std::move(m_tet_regions);
  mesh.triangle_regions = std::move(m_tri_regions);
  mesh.edge_regions = std::move(m_line_regions);
  mesh.source = std::move(source);
  const MeshStructureReport report = check_mesh_structure(mesh, 1);
  if (!report.ok()) throw InputError(mesh.source, report.problems.front());
  return mesh;
}

}  // namespace isoneedle::host::detail
