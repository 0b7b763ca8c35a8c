#pragma once
/// Mesh readers: Gmsh MSH (v1, v2.2, v4.1; ASCII and binary), legacy VTK (2.0-5.1; ASCII and
/// big-endian BINARY; UNSTRUCTURED_GRID and POLYDATA), VTU (XML UnstructuredGrid; ascii, inline
/// base64, raw appended; no compression) and Wavefront OBJ surfaces. Every reader produces the one
/// mesh model isoneedle::Mesh: vertices in file units (no unit is stored), 0-based indices, 4-node
/// tetrahedra, 3-node triangles and 2-node lines, and a region per element (0 where none).
///
/// Bad input never crashes: every malformed, truncated or lying file throws isoneedle::InputError
/// whose where() is "file:line" (text) or "file@byte N" (binary data) and whose message says what
/// was expected. Sizes read from a file are bounded by the bytes that remain before anything is
/// allocated. Each reader checks indices and finiteness (check_mesh_structure); orientation,
/// quality and closedness are the caller's choice (core/mesh_check.hpp).
/// The file readers read only regular files (symbolic links followed) of at most
/// max_mesh_file_bytes: a directory, FIFO, device or socket is rejected from its type before it
/// is opened (InputError "not a regular file (a FIFO (named pipe)); expected a mesh file").
/// Supported variants and limitations: docs/mesh_formats.md.
#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <map>
#include <string>
#include <string_view>

#include "isoneedle/core/mesh.hpp"

namespace isoneedle::host {

/// The largest mesh file the file readers read: 2 GiB. The environment variable
/// ISONEEDLE_MAX_INPUT_BYTES (a whole number of bytes >= 1), when set, replaces this limit and
/// that of scenario files (max_scenario_file_bytes, scenario.hpp). A larger file is an InputError
/// naming its size, the limit and the variable.
inline constexpr std::uint64_t max_mesh_file_bytes = std::uint64_t{2} << 30;

/// The file formats the readers understand.
enum class MeshFormat { msh, vtk, vtu, obj, stl };

/// What a reader saw besides the mesh: the exact variant and the elements it skipped.
struct MeshReadInfo {
  std::string format;                          ///< e.g. "MSH 4.1 binary", "VTK 3.0 BINARY POLYDATA"
  std::map<std::string, std::size_t> skipped;  ///< element kind (e.g. "gmsh type 15 (point)") -> count
  std::size_t skipped_total() const {
    std::size_t n = 0;
    for (const auto& [kind, count] : skipped) n += count;
    return n;
  }
};

/// The format of `file` from its extension (.msh, .vtk, .vtu, .obj, .stl; case-insensitive).
/// Throws InputError (where() = the file name) for any other extension.
MeshFormat mesh_format_from_extension(const std::filesystem::path& file);

/// Reads `file`, choosing the reader by extension (mesh_format_from_extension). `info`, when not
/// null, receives the variant read and the skipped elements. Throws InputError when the file is not
/// a regular file, is larger than max_mesh_file_bytes, cannot be opened (where() = the file, the
/// message with the system's reason, e.g. "Permission denied") or is malformed (where() =
/// "file:line" or "file@byte N").
Mesh read_mesh(const std::filesystem::path& file, MeshReadInfo* info = nullptr);

/// Gmsh MSH v1 ($NOD/$ELM, as SOFA ships), v2.2 and v4.1, ASCII and binary (data size 8; the
/// endianness check int 1 must read 1). Sparse 1-based node ids are remapped to dense 0-based
/// indices in file order. Keeps gmsh types 4 (tetrahedron), 2 (triangle), 1 (line); skips and counts
/// points, quadrangles, hexahedra, prisms, pyramids and higher-order lines; rejects second- and
/// higher-order triangles and tetrahedra (a volume mesh would silently vanish). Regions: v1 the
/// reg-phys field, v2 the first tag, v4 the first physical tag of the element's entity ($Entities).
/// Format: Gmsh reference manual §9 "File formats" (Geuzaine & Remacle 2009).
Mesh read_msh(const std::filesystem::path& file, MeshReadInfo* info = nullptr);

/// Legacy VTK 2.0-5.1, ASCII or BINARY (big-endian), DATASET UNSTRUCTURED_GRID (cell types 10 tet,
/// 5 triangle, 3 line, 4 polyline split into lines; others skipped and counted) or POLYDATA
/// (POLYGONS fan-triangulated, TRIANGLE_STRIPS split into triangles, LINES split into segments,
/// VERTICES ignored). POINTS float or double. CELLS in the classic "n size" layout or the 5.1
/// OFFSETS/CONNECTIVITY layout. FIELD and METADATA blocks are skipped; reading stops at
/// POINT_DATA/CELL_DATA. Regions are 0. Format: "VTK File Formats", VTK User's Guide 4th ed., ch. 19.
Mesh read_vtk(const std::filesystem::path& file, MeshReadInfo* info = nullptr);

/// VTK XML UnstructuredGrid (.vtu): DataArrays format="ascii", "binary" (inline base64, header
/// UInt32 or UInt64 per header_type) or "appended" (<AppendedData encoding="raw"> after the '_'
/// marker, or encoding="base64"); LittleEndian or BigEndian. A compressor attribute is rejected
/// ("zlib-compressed VTU not supported"). All Pieces are merged. Cell types as read_vtk. Regions 0.
Mesh read_vtu(const std::filesystem::path& file, MeshReadInfo* info = nullptr);

/// Wavefront OBJ: `v x y z [w]` and `f` with v, v/vt, v//vn, v/vt/vn (negative indices relative to
/// the vertices so far); polygons are fan-triangulated (v0, vi, vi+1); `l` polylines become edges.
/// vn, vt, vp, g, o, s, usemtl, mtllib, comments and unknown statements are ignored. Regions 0.
Mesh read_obj(const std::filesystem::path& file, MeshReadInfo* info = nullptr);

/// Parses `bytes` as `format`; `name` is used in where() and stored as Mesh::source. For fuzzers and
/// tests that need no file. Throws InputError exactly as the file readers do.
Mesh read_mesh_from_memory(std::string_view bytes, MeshFormat format, std::string name,
                           MeshReadInfo* info = nullptr);

}  // namespace isoneedle::host
