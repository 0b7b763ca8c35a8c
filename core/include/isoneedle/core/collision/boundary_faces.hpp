#pragma once
/// Boundary surface of a tetrahedral mesh: the organ or phantom surface the needle tip is tested
/// against before puncture (docs/design.md §4.4, issue 4 step 2).
#include <vector>

#include "isoneedle/core/types.hpp"

namespace isoneedle {

/// Faces used by exactly one tetrahedron of `tetrahedra` (`#T by 4`, 0-based node indices), each
/// oriented so that its normal (x_b − x_a) × (x_c − x_a) points away from the fourth vertex of its
/// tetrahedron, i.e. outward. Topology only: assumes positively oriented tetrahedra
/// (det[x1−x0, x2−x0, x3−x0] > 0, the convention of box_tetrahedra and CorotationalTetrahedra);
/// the local faces used are (1,2,3), (0,3,2), (0,1,3), (0,2,1) opposite vertices 0..3.
/// Returns `#B by 3` triangles in increasing (tetrahedron, local face) order, deterministic.
/// `boundary_face_tetrahedron`, when given, receives the tetrahedron of every face (`#B`).
/// Throws InputError for a negative node index, a tetrahedron repeating a node ("tetrahedron e"),
/// or a face shared by more than two tetrahedra (non-manifold, "tetrahedra e1, e2, e3").
/// O(#T log #T).
Triangles boundary_faces(const Tetrahedra& tetrahedra, std::vector<Index>* boundary_face_tetrahedron = nullptr);

/// As above, but orients each face from the geometry: a face of a negatively oriented tetrahedron
/// is flipped, so the normal points away from that tetrahedron's fourth vertex whatever the
/// orientation convention of the input. `positions`: `#V by 3`; throws InputError also for a node
/// index ≥ #V.
Triangles boundary_faces(const Positions& positions, const Tetrahedra& tetrahedra,
                         std::vector<Index>* boundary_face_tetrahedron = nullptr);

}  // namespace isoneedle
