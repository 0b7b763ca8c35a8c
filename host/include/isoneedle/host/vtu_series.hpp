#pragma once
/// Result output for ParaView: one VTK XML UnstructuredGrid (.vtu) file per frame plus a .pvd
/// collection that lists every frame with its time. The .pvd is rewritten (atomically, via a
/// temporary file and rename) after every frame, so an interrupted run still opens.
/// Format: "VTK File Formats", VTK User's Guide 4th ed. (Kitware 2006), XML formats section.
#include <filesystem>
#include <string>
#include <utility>
#include <vector>

#include "isoneedle/core/types.hpp"

namespace isoneedle::host {

/// One frame of one object: points, cells of any of four kinds (written in the order tetrahedra,
/// triangles, lines, vertices), and named point / cell arrays (one row per point / per cell,
/// one column per component; 1 column = scalar, 3 = vector).
struct VtuPiece {
  Positions points;                   ///< `#P by 3`, in the unit the caller chose (document it)
  Tetrahedra tetrahedra;              ///< `#T by 4`, VTK_TETRA (10)
  Triangles triangles;                ///< `#F by 3`, VTK_TRIANGLE (5)
  Edges lines;                        ///< `#L by 2`, VTK_LINE (3)
  std::vector<int> vertices;          ///< `#W` point indices, one VTK_VERTEX (1) cell each
  std::vector<std::pair<std::string, MatrixX>> point_data;  ///< each `#P by k`
  std::vector<std::pair<std::string, MatrixX>> cell_data;   ///< each `(#T+#F+#L+#W) by k`

  Index cell_count() const { return tetrahedra.rows() + triangles.rows() + lines.rows() + static_cast<Index>(vertices.size()); }
};

/// How the arrays of a .vtu file are stored.
enum class VtuEncoding {
  ascii,   ///< human-readable, shortest round-trip decimals
  base64,  ///< inline binary: base64 of [UInt64 byte count][little-endian data]
};

/// Writes `piece` as one .vtu file (format "UnstructuredGrid", version 1.0, header_type UInt64).
/// Throws ContractViolation if an array has the wrong number of rows or an index is out of
/// range, InputError if the file cannot be written.
void write_vtu(const std::filesystem::path& path, const VtuPiece& piece, VtuEncoding encoding = VtuEncoding::base64);

/// A time series of .vtu frames for one object: `dir/name.pvd` lists `dir/name/frame_%05d.vtu`.
class VtuSeries {
public:
  /// Creates `dir` and `dir/name/` (throws InputError if that fails) and writes an empty .pvd.
  VtuSeries(std::filesystem::path dir, std::string name, VtuEncoding encoding = VtuEncoding::base64);

  /// Writes the next frame (`time` in seconds of simulated time) and rewrites the .pvd.
  /// Returns the path of the written .vtu file.
  std::filesystem::path add_frame(double time, const VtuPiece& piece);

  const std::filesystem::path& pvd_path() const { return m_pvd_path; }
  Index frame_count() const { return static_cast<Index>(m_times.size()); }
  const std::string& name() const { return m_name; }
  /// Frame `frame`'s file, relative to `dir`: "name/frame_%05d.vtu".
  std::string frame_file(Index frame) const;

private:
  void write_pvd() const;

  std::filesystem::path m_dir;
  std::string m_name;
  VtuEncoding m_encoding;
  std::filesystem::path m_pvd_path;
  std::vector<double> m_times;
};

/// `s` with XML's five special characters escaped (&, <, >, ", as entities), for attribute values.
std::string xml_escape(const std::string& s);

/// A deformable tissue frame: current positions `x` (`#V by 3`), tetrahedra (`#T by 4`),
/// point data "displacement" = x - rest (`#V by 3`) and cell data "von_mises" (`#T`, Pa).
/// σ_vM = sqrt(((σ1-σ2)² + (σ2-σ3)² + (σ3-σ1)²)/2) is the caller's to compute.
VtuPiece tissue_piece(const Positions& rest, const Positions& current, const Tetrahedra& tetrahedra,
                      const VectorX& von_mises);

/// A needle frame: the node positions (`#N by 3`) joined by `#N-1` line cells, with point data
/// "frame_x", "frame_y", "frame_z": the columns of each node's rotation R(q_i) (unit vectors).
/// `orientations` must have `#N` entries.
VtuPiece needle_piece(const Positions& nodes, const std::vector<Quat>& orientations);

/// Constraint (or target) points as one VTK_VERTEX cell per point (`#P by 3`).
VtuPiece point_cloud_piece(const Positions& points);

}  // namespace isoneedle::host
