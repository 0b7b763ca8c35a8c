#pragma once
/// Pure geometric and topological checks of a Mesh. Each check returns a report (a value) instead of
/// throwing, so `isoneedle mesh info` can list every problem; require_valid_volume_mesh is the one
/// that throws, for code that builds a simulation from a mesh.
#include <string>
#include <vector>

#include "isoneedle/core/mesh.hpp"
#include "isoneedle/core/types.hpp"

namespace isoneedle {

/// Structural problems: indices out of range or repeated within an element, non-finite coordinates,
/// region vectors whose length differs from the element count.
struct MeshStructureReport {
  std::vector<std::string> problems;  ///< one line per problem, first ones only (see max_problems)
  Index problem_count = 0;            ///< all problems found, including those not listed
  bool ok() const { return problem_count == 0; }
};

/// Checks that every index of `mesh` lies in [0, #V), that no element repeats a vertex, that every
/// coordinate is finite and that each region vector has one entry per element. Lists at most
/// `max_problems` messages (e.g. "tetrahedron 12 references vertex 999, mesh has 181 vertices").
MeshStructureReport check_mesh_structure(const Mesh& mesh, Index max_problems = 20);

/// Signed volume of tetrahedron (a, b, c, d), positions in any length unit L, result in L^3:
/// V = (b - a) · ((c - a) × (d - a)) / 6; positive when (b, c, d) turn counter-clockwise seen from
/// outside the face opposite a, i.e. the Gmsh/VTK positive orientation.
double tetrahedron_signed_volume(const Vec3& a, const Vec3& b, const Vec3& c, const Vec3& d);

/// Mean-ratio quality of tetrahedron (a, b, c, d) in [0, 1]: q = 12 (3|V|)^(2/3) / Σ l_ij², 1 for the
/// regular tetrahedron, 0 for a degenerate one (Liu & Joe 1994, "Relationship between tetrahedron
/// shape measures", BIT 34). Orientation-blind (uses |V|); non-finite input gives 0.
double tetrahedron_mean_ratio(const Vec3& a, const Vec3& b, const Vec3& c, const Vec3& d);

/// Volume and quality of every tetrahedron of a mesh whose structure is valid.
struct TetrahedronReport {
  VectorX signed_volumes;            ///< `#T`, file units cubed
  VectorX qualities;                 ///< `#T`, mean ratio in [0, 1]
  std::vector<Index> inverted;       ///< tets with V < -tolerance
  std::vector<Index> degenerate;     ///< tets with |V| <= tolerance
  double total_volume = 0.0;         ///< Σ V (signed)
  double tolerance = 0.0;            ///< the volume threshold used, file units cubed
  bool ok() const { return inverted.empty() && degenerate.empty(); }
};

/// Signed volumes and mean ratios of all tetrahedra of `mesh`. A tetrahedron is degenerate when
/// |V| <= relative_tolerance · h³, h the bounding-box diagonal of the mesh, and inverted when
/// V < -that. Precondition (ISONEEDLE_ASSERT): check_mesh_structure(mesh).ok().
TetrahedronReport check_tetrahedra(const Mesh& mesh, double relative_tolerance = 1e-12);

/// Closedness, manifoldness and orientation of a triangle surface.
struct SurfaceReport {
  Index triangle_count = 0;
  Index boundary_edges = 0;       ///< edges used by exactly one triangle
  Index non_manifold_edges = 0;   ///< edges used by three or more triangles
  Index inconsistent_edges = 0;   ///< two-triangle edges traversed in the same direction by both
  Index components = 0;           ///< edge-connected components of the triangles
  std::vector<int> component_of;  ///< `#F` component index of each triangle, 0-based
  double signed_volume = 0.0;     ///< enclosed volume (divergence theorem); < 0 for inward normals
  bool closed() const { return boundary_edges == 0 && non_manifold_edges == 0; }
  bool consistently_oriented() const { return inconsistent_edges == 0 && non_manifold_edges == 0; }
};

/// Checks the triangles `triangles` (`#F by 3` indices into `vertices`, `#V by 3`): every edge must be
/// shared by exactly two triangles traversing it in opposite directions for a closed, consistently
/// oriented 2-manifold. signed_volume = Σ a · (b × c) / 6 over triangles (a, b, c), positive when the
/// normals (right hand rule) point outward. Precondition: indices in range.
SurfaceReport check_surface(const Positions& vertices, const Triangles& triangles);

/// Edge-connected components of `triangles`: the component index of each triangle (0-based, in order
/// of first appearance). Triangles sharing only a vertex are in different components.
std::vector<int> surface_components(const Triangles& triangles);

/// Enclosed signed volume of a closed triangle surface, Σ a · (b × c) / 6 (divergence theorem),
/// file units cubed. Positive for outward normals.
double surface_signed_volume(const Positions& vertices, const Triangles& triangles);

/// Throws isoneedle::InputError unless `mesh` is a usable volume mesh: valid structure (first
/// problem named), at least one tetrahedron, and no degenerate or inverted tetrahedron; where() is
/// "<source> tetrahedron <i>" with i the 0-based tetrahedron index, the message gives its volume.
void require_valid_volume_mesh(const Mesh& mesh);

/// As above, but when `reorient` is true inverted tetrahedra are repaired in place by swapping their
/// last two vertices (V -> -V) instead of being an error; degenerate ones remain errors. Returns the
/// number of tetrahedra re-oriented.
Index require_valid_volume_mesh(Mesh& mesh, bool reorient);

}  // namespace isoneedle
