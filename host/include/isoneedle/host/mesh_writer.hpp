#pragma once
/// Mesh writers: legacy VTK (ASCII UNSTRUCTURED_GRID) and Gmsh MSH 2.2 (ASCII or binary).
/// Files carry no unit: coordinates are written as stored in the Mesh (file units), and a scenario
/// declares the unit where the mesh is used. Readers live in mesh_reader.hpp.
#include <filesystem>

#include "isoneedle/core/mesh.hpp"

namespace isoneedle::host {

/// Writes `mesh` as a legacy VTK 3.0 ASCII UNSTRUCTURED_GRID: POINTS (`#V by 3`, file units,
/// printed with %.17g so reading it back is bit-exact), CELLS with VTK types 10 (tetra),
/// 5 (triangle) and 3 (line), in that order, and the regions as CELL_DATA integer scalars named
/// "region" (tetrahedra, then triangles, then edges, matching the cell order).
/// Format: "VTK File Formats", Kitware, VTK User's Guide 4th ed. (2006), ch. 19.
/// Throws isoneedle::InputError when the file cannot be opened or written.
void write_vtk_legacy(const std::filesystem::path& path, const Mesh& mesh);

/// Writes `mesh` as Gmsh MSH 2.2: $MeshFormat, $Nodes (1-based ids, file units) and $Elements with
/// two tags per element (physical = the element's region, elementary = the region, or 1 where the
/// region is 0): Gmsh types 4 (4-node tetrahedron), 2 (3-node triangle), 1 (2-node line).
/// `binary` selects the binary variant (file-type 1, native little-endian int32/float64 blocks with
/// the endianness marker int 1); otherwise ASCII with %.17g coordinates (bit-exact round trip).
/// Format: Gmsh reference manual, "MSH file format version 2 (legacy)", Geuzaine & Remacle 2009.
/// Throws isoneedle::InputError when the file cannot be opened or written.
void write_msh22(const std::filesystem::path& path, const Mesh& mesh, bool binary = false);

/// Writes the triangles of `mesh` (and its vertices) as an ASCII STL solid, the input format of
/// Gmsh's surface re-meshing; normals are computed per facet from the vertex order (right hand).
/// Throws isoneedle::InputError when the file cannot be written, ContractViolation if a triangle
/// index is out of range.
void write_stl_ascii(const std::filesystem::path& path, const Mesh& mesh);

/// Chooses the writer by extension: ".vtk" -> write_vtk_legacy, ".msh" -> write_msh22 (ASCII unless
/// `binary`), ".stl" -> write_stl_ascii, ".vtu" -> a VTK XML UnstructuredGrid (cell data "region").
/// Throws InputError for any other extension.
void write_mesh(const std::filesystem::path& path, const Mesh& mesh, bool binary = false);

/// Throws InputError (naming `option` and the path) unless write_mesh could write `path`: a known
/// extension and an existing folder. Commands call it before the work whose result goes there.
void check_mesh_output(const std::filesystem::path& path, const std::string& option);

}  // namespace isoneedle::host
