#pragma once
// Private to the VTK and VTU readers: cell lists and their conversion to tetrahedra, triangles and
// edges (VTK cell types 10 tetra, 5 triangle, 3 line, 4 polyline, 6 triangle strip, 7 polygon).
#include <cstddef>
#include <functional>
#include <string>
#include <vector>

#include "read_cursor.hpp"

namespace isoneedle::host::detail {

/// Cells as one connectivity array; cell i is conn[begin[i], begin[i+1]) (the last ends at `end`);
/// pos[i] is the file position of the cell's first value, for error messages.
struct CellList {
  std::vector<long long> conn;
  std::vector<std::size_t> begin;
  std::vector<std::size_t> pos;
  std::size_t end = 0;
  std::size_t size() const { return begin.size(); }
  std::size_t cell_end(std::size_t i) const { return i + 1 < begin.size() ? begin[i + 1] : end; }
};

using WhereAt = std::function<std::string(std::size_t)>;

/// Adds the cells of an unstructured grid by VTK cell type; unsupported types are counted in
/// info.skipped ("VTK cell type N"). Indices are checked against mesh's nodes.
inline void add_vtk_cells(MeshAssembly& mesh, MeshReadInfo& info, const CellList& cells,
                          const std::vector<long long>& types, const WhereAt& where) {
  std::vector<int> v;
  for (std::size_t i = 0; i < cells.size(); ++i) {
    const std::size_t b = cells.begin[i], e = cells.cell_end(i);
    const long long type = types[i];
    const std::size_t n = e - b;
    auto expect = [&](std::size_t points, const char* kind) {
      if (n != points) {
        throw InputError(where(cells.pos[i]), cat("cell ", i, " of type ", type, " (", kind, ") has ", n,
                                                  " points, expected ", points));
      }
    };
    if (type == 10) expect(4, "tetra");
    if (type == 5) expect(3, "triangle");
    if (type == 3) expect(2, "line");
    if (type != 10 && type != 5 && type != 3 && type != 4 && type != 6 && type != 7) {
      info.skipped[cat("VTK cell type ", type)] += 1;
      continue;
    }
    v.clear();
    for (std::size_t k = b; k < e; ++k) v.push_back(mesh.checked_index(cells.conn[k], static_cast<long long>(i), [&] { return where(cells.pos[i]); }));
    switch (type) {
      case 10: {
        const int t[4] = {v[0], v[1], v[2], v[3]};
        mesh.add_tetrahedron(t, 0);
        break;
      }
      case 5: mesh.add_triangle(v[0], v[1], v[2], 0); break;
      case 3: mesh.add_edge(v[0], v[1], 0); break;
      case 4:
        for (std::size_t k = 0; k + 1 < v.size(); ++k) mesh.add_edge(v[k], v[k + 1], 0);
        break;
      case 6:  // strip: (k, k+1, k+2), every other one flipped to keep a consistent orientation
        for (std::size_t k = 0; k + 2 < v.size(); ++k) {
          if (k % 2 == 0) {
            mesh.add_triangle(v[k], v[k + 1], v[k + 2], 0);
          } else {
            mesh.add_triangle(v[k + 1], v[k], v[k + 2], 0);
          }
        }
        break;
      case 7:  // polygon: fan from the first vertex
        if (v.size() < 3) throw InputError(where(cells.pos[i]), cat("polygon cell ", i, " has ", v.size(), " points, expected >= 3"));
        for (std::size_t k = 1; k + 1 < v.size(); ++k) mesh.add_triangle(v[0], v[k], v[k + 1], 0);
        break;
      default: break;
    }
  }
}

/// Adds POLYDATA lines (polylines split into segments), polygons (fan-triangulated) and strips.
inline void add_vtk_polydata(MeshAssembly& mesh, const CellList& lines, const CellList& polygons,
                             const CellList& strips, const WhereAt& where) {
  MeshReadInfo unused;
  std::vector<long long> types;
  types.assign(lines.size(), 4);
  add_vtk_cells(mesh, unused, lines, types, where);
  for (std::size_t i = 0; i < polygons.size(); ++i) {
    if (polygons.cell_end(i) - polygons.begin[i] < 3) {
      throw InputError(where(polygons.pos[i]), cat("polygon ", i, " has ", polygons.cell_end(i) - polygons.begin[i],
                                                   " points, expected >= 3"));
    }
  }
  types.assign(polygons.size(), 7);
  add_vtk_cells(mesh, unused, polygons, types, where);
  types.assign(strips.size(), 6);
  add_vtk_cells(mesh, unused, strips, types, where);
}

}  // namespace isoneedle::host::detail
