#pragma once
/// Structured tetrahedral meshes of an axis-aligned box (gel phantoms, tests, demos).
#include "isoneedle/core/mesh.hpp"

namespace isoneedle {

/// A box [lo, hi] split into nx·ny·nz hexahedral cells, each cut into 6 tetrahedra around its main
/// diagonal (Kuhn/Freudenthal subdivision, conforming across cells). All tetrahedra are positively
/// oriented (det[x1−x0, x2−x0, x3−x0] > 0). `(nx+1)(ny+1)(nz+1)` vertices, vertex (i,j,k) has index
/// i + (nx+1)(j + (ny+1)k). Units are those of lo/hi. Throws InputError for n < 1 or hi ≤ lo.
Mesh box_tetrahedra(const Vec3& lo, const Vec3& hi, int nx, int ny, int nz);

}  // namespace isoneedle
