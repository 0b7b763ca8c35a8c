#pragma once
/// Preparing the meshes the experiments need: cleaning a closed triangle surface, tetrahedral
/// meshing of it with about N vertices by driving the `gmsh` command-line tool (Geuzaine & Remacle
/// 2009; Debian package gmsh, run as a subprocess, not linked), a box (gel phantom) and a skin patch
/// draped over an organ. Everything stays in file units (the unit of the input surface).
#include <atomic>
#include <filesystem>
#include <functional>
#include <string>
#include <vector>

#include "isoneedle/core/mesh.hpp"

namespace isoneedle::host {

/// What clean_closed_surface did.
struct SurfaceCleaning {
  Index input_vertices = 0;
  Index input_triangles = 0;
  Index merged_vertices = 0;          ///< vertices removed because another had bit-identical coordinates
  Index degenerate_triangles = 0;     ///< triangles dropped: a repeated vertex or area <= 1e-14 h²
  Index components = 0;               ///< edge-connected components after dropping degenerate ones
  Index dropped_triangles = 0;        ///< triangles of the components that were not kept
  bool flipped = false;               ///< orientation reversed because the signed volume was negative
  double signed_volume = 0.0;         ///< of the result (file units cubed), > 0
  Index output_vertices = 0;
  Index output_triangles = 0;
  /// One line per step, for reports ("kept component 3 of 4: 9988 triangles", ...).
  std::vector<std::string> log;
};

/// Makes a closed, outward-oriented surface from the triangles of `surface` (tetrahedra and edges
/// are ignored): merges vertices with bit-identical coordinates, drops degenerate triangles, keeps
/// the largest edge-connected component (by triangle count, ties by |volume|), removes unused
/// vertices, then requires a closed, consistently oriented 2-manifold and flips every triangle if
/// the enclosed volume V = Σ a·(b×c)/6 is negative. Throws InputError (where() = surface.source)
/// when no triangle remains, the kept component is open, non-manifold or inconsistently oriented
/// (counts of bad edges in the message), or encloses no volume.
Mesh clean_closed_surface(const Mesh& surface, SurfaceCleaning* cleaning = nullptr);

/// Largest TetMeshOptions::target_vertices (make_tetrahedral_mesh).
inline constexpr Index max_target_vertices = 100'000'000;

/// Settings of make_tetrahedral_mesh (checked there: InputError naming the CLI option).
struct TetMeshOptions {
  Index target_vertices = 1000;      ///< N, the wanted vertex count of the tetrahedral mesh, 10 to max_target_vertices
  double tolerance = 0.05;           ///< stop once |#V - N| <= tolerance·N; in (0, 1)
  int max_runs = 14;                 ///< gmsh runs at most, 1 to 100
  /// ClassifySurfaces angle: dihedral angles above it stay sharp edges; [0, 180]. 90 keeps a box's
  /// edges and leaves an organ's smooth, dense surface in one piece (a smaller angle cuts it into
  /// patches that gmsh often cannot parametrize: "Wrong topology of boundary mesh").
  double feature_angle_deg = 90.0;
  double initial_size = 0.0;         ///< first mesh size tried, finite; 0 = (2 V / N)^(1/3)
  int seed = 0;                      ///< Mesh.RandomSeed given to gmsh (0 = gmsh's default)
  std::string gmsh = "gmsh";         ///< the executable (a path, or a name looked up in PATH as execvp does; no shell)
  int run_timeout_s = 600;           ///< per gmsh run, >= 1; a run still going then is killed (SIGKILL) and ends the search
  std::uintmax_t max_log_bytes = std::uintmax_t{16} << 20;  ///< per gmsh run, >= 4096; a longer log kills the run and ends the search
  bool keep_temporary = false;       ///< keep the work directory (surface.stl, mesh_NN.geo, gmsh_NN.log); else removed on every exit path
  /// When set and it becomes true (e.g. from a signal handler: a lock-free atomic store is
  /// async-signal-safe), the running gmsh is killed and reaped, the work directory removed (unless
  /// keep_temporary) and make_tetrahedral_mesh throws Error("mesh generation interrupted ...").
  /// The CLI's `mesh make` and `mesh box` set it on SIGINT, SIGTERM and SIGHUP. Polled every 20 ms.
  const std::atomic<bool>* stop = nullptr;
  /// Called after every gmsh run with the run (its size, result or error) and its index from 0:
  /// the CLI prints the search as it goes.
  std::function<void(const struct GmshRun&, int)> on_run;
};

/// Throws InputError, naming the CLI option ("--vertices", "--tolerance", "--max-runs",
/// "--feature-angle", "--initial-size"), for a value out of the ranges above (NaN and ±∞ included);
/// make_tetrahedral_mesh calls it first.
void check_tet_mesh_options(const TetMeshOptions& options);

/// One gmsh run of the size search.
struct GmshRun {
  double mesh_size = 0.0;            ///< MeshSizeMin = MeshSizeMax, file units
  bool ok = false;                   ///< gmsh succeeded and produced tetrahedra
  bool hopeless = false;             ///< killed for its time or its log: a finer size would not do better
  Index vertices = 0;
  Index tetrahedra = 0;
  std::string error;                 ///< first gmsh "Error" lines when !ok
};

/// What make_tetrahedral_mesh did.
struct TetMeshReport {
  SurfaceCleaning cleaning;
  std::vector<GmshRun> runs;
  double mesh_size = 0.0;            ///< of the returned mesh
  bool within_tolerance = false;     ///< |#V - N| <= tolerance·N for the returned mesh
  Index reoriented = 0;              ///< tetrahedra gmsh gave with negative volume, re-oriented
  std::filesystem::path work_dir;    ///< where the gmsh files were (removed unless keep_temporary)
};

/// Tetrahedral mesh of the volume inside `surface` with about N = options.target_vertices vertices.
/// The surface is cleaned (clean_closed_surface), written as STL with a .geo script that re-meshes
/// it (ClassifySurfaces{angle, 1, 1, π}; CreateGeometry; one surface loop and volume;
/// Mesh.MeshSizeMin = Mesh.MeshSizeMax = s) and `gmsh -3 -nt 1 -format msh22` is run. The vertex
/// count behaves like #V(s) ≈ C s^(-b); s is searched by secant steps on log #V vs log s
/// (b clamped to [1, 4], first step b = 2.5) safeguarded by bisection of the bracketing sizes; a
/// failed gmsh run counts as "too coarse"; a run killed for its time or its log, or three failed
/// runs in a row, end the search (with the reasons when no run gave a mesh). Returns the run closest to N (within tolerance unless
/// report->within_tolerance is false). Result: tetrahedra region 1, boundary triangles (the faces of one tetrahedron only, oriented outward) region 2,
/// unused vertices removed, every tetrahedron positively oriented.
/// gmsh runs as a child process (fork + execv, no shell; stdin /dev/null, stdout and stderr into
/// the work directory's gmsh_NN.log) that dies with its parent: the child sets
/// prctl(PR_SET_PDEATHSIG, SIGKILL) before exec, so the kernel kills it when the calling thread
/// ends, the process killed by a signal included; on an exception, a time-out, a log longer than
/// options.max_log_bytes or a stop request it
/// is killed and reaped here. The work directory (a fresh folder isoneedle-gmsh-* under
/// std::filesystem::temp_directory_path(), i.e. $TMPDIR or /tmp) is removed on every return and
/// exception unless options.keep_temporary.
/// Throws InputError for a bad surface (see clean_closed_surface), Error when gmsh cannot be run,
/// no run produced a mesh (the last gmsh errors in the message) or options.stop was set.
Mesh make_tetrahedral_mesh(const Mesh& surface, const TetMeshOptions& options, TetMeshReport* report = nullptr);

/// Closed triangle surface of the axis-aligned box [lo, hi] (8 vertices, 12 outward triangles).
/// Throws InputError unless hi > lo componentwise.
Mesh box_surface(const Vec3& lo, const Vec3& hi);

/// Most grid cells per side of a skin patch (SkinPatchOptions::cells_u, cells_v): the largest
/// patch, smoothed the most, takes seconds (docs/meshes.md).
inline constexpr int max_skin_cells = 1000;
/// Most smoothing sweeps of a skin patch (SkinPatchOptions::smoothing).
inline constexpr int max_skin_smoothing = 1000;

/// Settings of make_skin_patch (checked there: InputError naming the CLI option).
struct SkinPatchOptions {
  Vec3 side = Vec3::UnitY();   ///< outward direction of the insertion side (finite, non-zero; normalised internally)
  int cells_u = 34;            ///< grid cells along the first in-plane axis, 1 to max_skin_cells
  int cells_v = 27;            ///< grid cells along the second; triangles = 2·cells_u·cells_v (1836)
  double offset = 10.0;        ///< clearance above the organ along `side`, file units, finite, >= 0
  double margin = 10.0;        ///< extension of the patch beyond the organ's silhouette, file units, finite, >= 0
  int smoothing = 20;          ///< Jacobi smoothing sweeps of the height field (clearance kept), 0 to max_skin_smoothing
};

/// Throws InputError, naming the CLI option ("--cells-u", "--cells-v", "--side", "--offset", "--margin",
/// "--smoothing"), for a value out of the ranges above (NaN and ±∞ included); make_skin_patch calls it first.
void check_skin_patch_options(const SkinPatchOptions& options);

/// A triangulated skin patch over the side `options.side` of `organ` (its triangles): a regular
/// (cells_u+1)×(cells_v+1) grid on the plane orthogonal to d = side, spanning the organ's projected
/// bounding rectangle plus `margin`, draped at height h(u,v) = max{p·d : p on the organ on the line
/// through (u,v) along d} + offset. Grid points outside the silhouette get the harmonic extension
/// of the heights inside (Jacobi iterations of the 4-neighbour mean); then `smoothing` sweeps of
/// the same mean, never going below the draped height. Triangles are oriented with normals along
/// +d; region 3. Throws InputError if the organ has no triangles or the silhouette misses the grid.
Mesh make_skin_patch(const Mesh& organ, const SkinPatchOptions& options = {});

/// Removes vertices no element references and renumbers the elements (order kept).
/// Returns the number of vertices removed.
Index remove_unused_vertices(Mesh& mesh);

}  // namespace isoneedle::host
