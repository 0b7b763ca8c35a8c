#!/usr/bin/python3
"""Regenerates the small reader test files of tests/data/mesh/ (run from this folder).

  gmsh -3 cube.geo -format msh22 -o cube_msh22_ascii.msh        (and -bin, and -format msh41)
  /usr/bin/python3 make_test_meshes.py                           (needs meshio + numpy)

Writes the legacy VTK and VTU variants of the same cube with meshio, and a VTU with raw appended
data (meshio does not write that variant) by hand, so every reader sees the same 45 points and
100 tetrahedra + 84 triangles.
"""
import struct

import meshio
import numpy as np

m = meshio.read("cube_msh22_binary.msh")
tets = np.concatenate([c.data for c in m.cells if c.type == "tetra"])
tris = np.concatenate([c.data for c in m.cells if c.type == "triangle"])
points = m.points
cells = [("tetra", tets), ("triangle", tris)]
out = meshio.Mesh(points, cells)
meshio.vtk.write("cube_vtk42_ascii.vtk", out, binary=False, fmt_version="4.2")
meshio.vtk.write("cube_vtk42_binary.vtk", out, binary=True, fmt_version="4.2")
meshio.vtk.write("cube_vtk51_ascii.vtk", out, binary=False, fmt_version="5.1")
meshio.vtu.write("cube_ascii.vtu", out, binary=False)
meshio.vtu.write("cube_base64.vtu", out, binary=True, compression=None, header_type="UInt32")
meshio.vtu.write("cube_base64_uint64.vtu", out, binary=True, compression=None, header_type="UInt64")

# Raw appended VTU: UInt64 headers, connectivity before offsets as VTK itself writes them.
conn = np.concatenate([tets.ravel(), tris.ravel()]).astype("<i8")
offsets = np.concatenate([4 * np.arange(1, len(tets) + 1), 4 * len(tets) + 3 * np.arange(1, len(tris) + 1)]).astype("<i8")
types = np.concatenate([np.full(len(tets), 10), np.full(len(tris), 5)]).astype("u1")
blocks = [points.astype("<f8").tobytes(), conn.tobytes(), offsets.tobytes(), types.tobytes()]
offs, pos = [], 0
for b in blocks:
    offs.append(pos)
    pos += 8 + len(b)
xml = f"""<?xml version="1.0"?>
<VTKFile type="UnstructuredGrid" version="1.0" byte_order="LittleEndian" header_type="UInt64">
  <UnstructuredGrid>
    <Piece NumberOfPoints="{len(points)}" NumberOfCells="{len(tets) + len(tris)}">
      <Points>
        <DataArray type="Float64" Name="Points" NumberOfComponents="3" format="appended" offset="{offs[0]}"/>
      </Points>
      <Cells>
        <DataArray type="Int64" Name="connectivity" format="appended" offset="{offs[1]}"/>
        <DataArray type="Int64" Name="offsets" format="appended" offset="{offs[2]}"/>
        <DataArray type="UInt8" Name="types" format="appended" offset="{offs[3]}"/>
      </Cells>
    </Piece>
  </UnstructuredGrid>
  <AppendedData encoding="raw">
   _"""
with open("cube_appended_raw.vtu", "wb") as f:
    f.write(xml.encode())
    for b in blocks:
        f.write(struct.pack("<Q", len(b)))
        f.write(b)
    f.write(b"\n  </AppendedData>\n</VTKFile>\n")
