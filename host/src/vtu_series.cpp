// VTU frames and the PVD collection (see vtu_series.hpp).
#include "isoneedle/host/vtu_series.hpp"

#include <fmt/format.h>

#include <cstdint>
#include <cstring>
#include <iterator>
#include <system_error>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/error.hpp"
#include "output_files.hpp"

namespace isoneedle::host {
namespace {

constexpr char base64_alphabet[] = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";

/// RFC 4648 base64 of `bytes`, with '=' padding.
void append_base64(std::string& out, const std::string& bytes) {
  const auto* s = reinterpret_cast<const unsigned char*>(bytes.data());
  const std::size_t n = bytes.size();
  std::size_t i = 0;
  for (; i + 2 < n; i += 3) {
    const std::uint32_t v = (std::uint32_t{s[i]} << 16) | (std::uint32_t{s[i + 1]} << 8) | s[i + 2];
    out += base64_alphabet[(v >> 18) & 63];
    out += base64_alphabet[(v >> 12) & 63];
    out += base64_alphabet[(v >> 6) & 63];
    out += base64_alphabet[v & 63];
  }
  if (i < n) {
    std::uint32_t v = std::uint32_t{s[i]} << 16;
    if (i + 1 < n) v |= std::uint32_t{s[i + 1]} << 8;
    out += base64_alphabet[(v >> 18) & 63];
    out += base64_alphabet[(v >> 12) & 63];
    out += i + 1 < n ? base64_alphabet[(v >> 6) & 63] : '=';
    out += '=';
  }
}

template <class T>
void append_raw(std::string& out, T value) {
  char bytes[sizeof(T)];
  std::memcpy(bytes, &value, sizeof(T));
  out.append(bytes, sizeof(T));
}

/// Writes one <DataArray> of `values` (row-major, `components` per tuple).
template <class T>
void append_data_array(std::string& out, const char* vtk_type, const std::string& name, int components,
                       const std::vector<T>& values, VtuEncoding encoding) {
  auto it = std::back_inserter(out);
  fmt::format_to(it, "        <DataArray type=\"{}\" Name=\"{}\"", vtk_type, name);
  if (components != 1) fmt::format_to(it, " NumberOfComponents=\"{}\"", components);
  if (encoding == VtuEncoding::ascii) {
    out += " format=\"ascii\">\n          ";
    for (std::size_t i = 0; i < values.size(); ++i) {
      if constexpr (sizeof(T) == 1)
        fmt::format_to(it, "{}", static_cast<int>(values[i]));
      else
        fmt::format_to(it, "{}", values[i]);
      out += (i + 1) % 12 == 0 ? "\n          " : " ";
    }
  } else {
    out += " format=\"binary\">\n          ";
    // Uncompressed inline binary: one base64 stream of the UInt64 byte count followed by the data.
    std::string bytes;
    bytes.reserve(8 + values.size() * sizeof(T));
    append_raw<std::uint64_t>(bytes, values.size() * sizeof(T));
    for (const T& v : values) append_raw<T>(bytes, v);
    append_base64(out, bytes);
  }
  out += "\n        </DataArray>\n";
}

std::vector<double> row_major(const MatrixX& m) {
  std::vector<double> v(static_cast<std::size_t>(m.size()));
  std::size_t k = 0;
  for (Index i = 0; i < m.rows(); ++i)
    for (Index j = 0; j < m.cols(); ++j) v[k++] = m(i, j);
  return v;
}

}  // namespace

std::string xml_escape(const std::string& s) {
  std::string r;
  for (char c : s) {
    switch (c) {
      case '&': r += "&amp;"; break;
      case '<': r += "&lt;"; break;
      case '>': r += "&gt;"; break;
      case '"': r += "&quot;"; break;
      default: r += c;
    }
  }
  return r;
}


void write_vtu(const std::filesystem::path& path, const VtuPiece& piece, VtuEncoding encoding) {
  const Index np = piece.points.rows();
  const Index nc = piece.cell_count();
  auto in_range = [np](const auto& cells) { return cells.size() == 0 || (cells.minCoeff() >= 0 && cells.maxCoeff() < np); };
  ISONEEDLE_ASSERT(in_range(piece.tetrahedra) && in_range(piece.triangles) && in_range(piece.lines),
                   "VtuPiece cell index out of range");
  for (int v : piece.vertices) ISONEEDLE_ASSERT(v >= 0 && v < np, "VtuPiece vertex index out of range");
  for (const auto& [name, data] : piece.point_data)
    ISONEEDLE_ASSERT(data.rows() == np && data.cols() >= 1, "VtuPiece point_data must have one row per point");
  for (const auto& [name, data] : piece.cell_data)
    ISONEEDLE_ASSERT(data.rows() == nc && data.cols() >= 1, "VtuPiece cell_data must have one row per cell");

  std::vector<std::int64_t> connectivity, offsets;
  std::vector<std::uint8_t> types;
  connectivity.reserve(static_cast<std::size_t>(4 * piece.tetrahedra.rows() + 3 * piece.triangles.rows() +
                                                2 * piece.lines.rows()) + piece.vertices.size());
  auto add_cells = [&](const auto& cells, std::uint8_t vtk_type) {
    for (Index i = 0; i < cells.rows(); ++i) {
      for (Index k = 0; k < cells.cols(); ++k) connectivity.push_back(cells(i, k));
      offsets.push_back(static_cast<std::int64_t>(connectivity.size()));
      types.push_back(vtk_type);
    }
  };
  add_cells(piece.tetrahedra, 10);
  add_cells(piece.triangles, 5);
  add_cells(piece.lines, 3);
  for (int v : piece.vertices) {
    connectivity.push_back(v);
    offsets.push_back(static_cast<std::int64_t>(connectivity.size()));
    types.push_back(1);
  }

  std::string out;
  auto it = std::back_inserter(out);
  out += "<?xml version=\"1.0\"?>\n";
  out += "<VTKFile type=\"UnstructuredGrid\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\">\n";
  out += "  <UnstructuredGrid>\n";
  fmt::format_to(it, "    <Piece NumberOfPoints=\"{}\" NumberOfCells=\"{}\">\n", np, nc);
  out += "      <Points>\n";
  append_data_array(out, "Float64", "Points", 3, row_major(piece.points), encoding);
  out += "      </Points>\n      <Cells>\n";
  append_data_array(out, "Int64", "connectivity", 1, connectivity, encoding);
  append_data_array(out, "Int64", "offsets", 1, offsets, encoding);
  append_data_array(out, "UInt8", "types", 1, types, encoding);
  out += "      </Cells>\n";
  if (!piece.point_data.empty()) {
    out += "      <PointData>\n";
    for (const auto& [name, data] : piece.point_data)
      append_data_array(out, "Float64", xml_escape(name), static_cast<int>(data.cols()), row_major(data), encoding);
    out += "      </PointData>\n";
  }
  if (!piece.cell_data.empty()) {
    out += "      <CellData>\n";
    for (const auto& [name, data] : piece.cell_data)
      append_data_array(out, "Float64", xml_escape(name), static_cast<int>(data.cols()), row_major(data), encoding);
    out += "      </CellData>\n";
  }
  out += "    </Piece>\n  </UnstructuredGrid>\n</VTKFile>\n";
  detail::write_file_atomically(path, out);
}

VtuSeries::VtuSeries(std::filesystem::path dir, std::string name, VtuEncoding encoding)
    : m_dir(std::move(dir)), m_name(std::move(name)), m_encoding(encoding) {
  ISONEEDLE_ASSERT(!m_name.empty() && m_name.find('/') == std::string::npos, "series name must be a plain file name");
  std::error_code ec;
  std::filesystem::create_directories(m_dir / m_name, ec);
  if (ec) throw InputError((m_dir / m_name).string(), "cannot create the output directory: " + ec.message());
  m_pvd_path = m_dir / (m_name + ".pvd");
  write_pvd();
}

std::string VtuSeries::frame_file(Index frame) const { return fmt::format("{}/frame_{:05d}.vtu", m_name, frame); }

std::filesystem::path VtuSeries::add_frame(double time, const VtuPiece& piece) {
  const std::filesystem::path path = m_dir / frame_file(static_cast<Index>(m_times.size()));
  write_vtu(path, piece, m_encoding);
  m_times.push_back(time);
  write_pvd();
  return path;
}

void VtuSeries::write_pvd() const {
  std::string out;
  auto it = std::back_inserter(out);
  out += "<?xml version=\"1.0\"?>\n<VTKFile type=\"Collection\" version=\"0.1\" byte_order=\"LittleEndian\">\n";
  out += "  <Collection>\n";
  for (std::size_t i = 0; i < m_times.size(); ++i)
    fmt::format_to(it, "    <DataSet timestep=\"{}\" group=\"\" part=\"0\" file=\"{}\"/>\n", m_times[i],
                   xml_escape(frame_file(static_cast<Index>(i))));
  out += "  </Collection>\n</VTKFile>\n";
  // Written beside the target and renamed: a reader never sees a half-written collection.
  detail::write_file_atomically(m_pvd_path, out);
}

VtuPiece tissue_piece(const Positions& rest, const Positions& current, const Tetrahedra& tetrahedra,
                      const VectorX& von_mises) {
  ISONEEDLE_ASSERT(rest.rows() == current.rows(), "rest and current positions must have the same node count");
  ISONEEDLE_ASSERT(von_mises.size() == tetrahedra.rows(), "von_mises must have one entry per tetrahedron");
  VtuPiece piece;
  piece.points = current;
  piece.tetrahedra = tetrahedra;
  piece.point_data.emplace_back("displacement", MatrixX(current - rest));
  piece.cell_data.emplace_back("von_mises", MatrixX(von_mises));
  return piece;
}

VtuPiece needle_piece(const Positions& nodes, const std::vector<Quat>& orientations) {
  ISONEEDLE_ASSERT(static_cast<Index>(orientations.size()) == nodes.rows(), "one orientation per needle node");
  const Index n = nodes.rows();
  VtuPiece piece;
  piece.points = nodes;
  piece.lines.resize(std::max<Index>(n - 1, 0), 2);
  for (Index i = 0; i + 1 < n; ++i) piece.lines.row(i) << static_cast<int>(i), static_cast<int>(i + 1);
  MatrixX fx(n, 3), fy(n, 3), fz(n, 3);
  for (Index i = 0; i < n; ++i) {
    const Mat3 r = orientations[static_cast<std::size_t>(i)].normalized().toRotationMatrix();
    fx.row(i) = r.col(0).transpose();
    fy.row(i) = r.col(1).transpose();
    fz.row(i) = r.col(2).transpose();
  }
  piece.point_data.emplace_back("frame_x", std::move(fx));
  piece.point_data.emplace_back("frame_y", std::move(fy));
  piece.point_data.emplace_back("frame_z", std::move(fz));
  return piece;
}

VtuPiece point_cloud_piece(const Positions& points) {
  VtuPiece piece;
  piece.points = points;
  piece.vertices.resize(static_cast<std::size_t>(points.rows()));
  for (Index i = 0; i < points.rows(); ++i) piece.vertices[static_cast<std::size_t>(i)] = static_cast<int>(i);
  return piece;
}

}  // namespace isoneedle::host
