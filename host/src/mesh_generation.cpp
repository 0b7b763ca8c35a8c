// Surface cleaning, gmsh-driven tetrahedral meshing, box surfaces and skin patches
// (see mesh_generation.hpp).
#include "isoneedle/host/mesh_generation.hpp"

#include <fmt/format.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <limits>
#include <map>
#include <random>
#include <sstream>
#include <system_error>
#include <thread>

#include <Eigen/SparseCholesky>

#include "child_process.hpp"
#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/error.hpp"
#include "isoneedle/core/mesh_check.hpp"
#include "isoneedle/host/mesh_reader.hpp"
#include "isoneedle/host/mesh_writer.hpp"

namespace isoneedle::host {
namespace {

double bounding_diagonal(const Positions& v) {
  if (v.rows() == 0) return 0.0;
  return (v.colwise().maxCoeff() - v.colwise().minCoeff()).norm();
}

/// A fresh directory under the system temp dir, unique per process and call.
std::filesystem::path make_work_dir() {
  static std::atomic<unsigned> counter{0};
  std::random_device rd;
  for (int attempt = 0; attempt < 100; ++attempt) {
    const auto dir = std::filesystem::temp_directory_path() /
                     fmt::format("isoneedle-gmsh-{}-{}-{:08x}", ::getpid(), counter++, rd());
    std::error_code ec;
    if (std::filesystem::create_directory(dir, ec)) return dir;
  }
  throw Error("cannot create a temporary directory for gmsh under " + std::filesystem::temp_directory_path().string());
}

/// The work folder of make_tetrahedral_mesh: removed when this object goes, on every exit path
/// (return or exception), unless kept (--keep-temp). A process killed by a signal runs no
/// destructor: the CLI turns SIGINT, SIGTERM and SIGHUP into TetMeshOptions::stop for that.
class WorkFolder {
public:
  WorkFolder(std::filesystem::path dir, bool keep) : m_dir(std::move(dir)), m_keep(keep) {}
  ~WorkFolder() {
    std::error_code ec;
    if (!m_keep) std::filesystem::remove_all(m_dir, ec);
  }
  WorkFolder(const WorkFolder&) = delete;
  WorkFolder& operator=(const WorkFolder&) = delete;
  const std::filesystem::path& path() const { return m_dir; }

private:
  std::filesystem::path m_dir;
  bool m_keep;
};

/// The first few "Error" lines of a gmsh log (gmsh prints "Error   : ...").
std::string gmsh_errors(const std::string& log) {
  std::istringstream in(log);
  std::string line, errors;
  int n = 0;
  while (std::getline(in, line) && n < 4) {
    if (line.rfind("Error", 0) == 0) {
      if (!errors.empty()) errors += " | ";
      errors += line;
      ++n;
    }
  }
  return errors.empty() ? "no error message in gmsh's log" : errors;
}

}  // namespace

Index remove_unused_vertices(Mesh& mesh) {
  const Index nv = mesh.vertices.rows();
  std::vector<int> map(static_cast<std::size_t>(nv), -1);
  auto mark = [&](const auto& cells) {
    for (Index i = 0; i < cells.rows(); ++i)
      for (Index k = 0; k < cells.cols(); ++k) map[static_cast<std::size_t>(cells(i, k))] = 0;
  };
  mark(mesh.tetrahedra);
  mark(mesh.triangles);
  mark(mesh.edges);
  int next = 0;
  for (auto& m : map)
    if (m == 0) m = next++;
  if (next == nv) return 0;
  Positions kept(next, 3);
  for (Index i = 0; i < nv; ++i)
    if (map[static_cast<std::size_t>(i)] >= 0) kept.row(map[static_cast<std::size_t>(i)]) = mesh.vertices.row(i);
  auto renumber = [&](auto& cells) {
    for (Index i = 0; i < cells.rows(); ++i)
      for (Index k = 0; k < cells.cols(); ++k) cells(i, k) = map[static_cast<std::size_t>(cells(i, k))];
  };
  renumber(mesh.tetrahedra);
  renumber(mesh.triangles);
  renumber(mesh.edges);
  mesh.vertices = std::move(kept);
  return nv - next;
}

Mesh clean_closed_surface(const Mesh& surface, SurfaceCleaning* cleaning) {
  SurfaceCleaning c;
  const std::string where = surface.source;
  c.input_vertices = surface.vertices.rows();
  c.input_triangles = surface.triangles.rows();
  // Repeated vertices within a triangle are dropped below, so only range and finiteness are checked here.
  if (!surface.vertices.allFinite()) throw InputError(where, "the surface has non-finite coordinates");
  for (Index f = 0; f < surface.triangles.rows(); ++f)
    for (int k = 0; k < 3; ++k)
      if (surface.triangles(f, k) < 0 || surface.triangles(f, k) >= surface.vertices.rows())
        throw InputError(where, fmt::format("triangle {} references vertex {}, the surface has {} vertices", f,
                                            surface.triangles(f, k), surface.vertices.rows()));
  if (surface.triangles.rows() == 0) throw InputError(where, "the file has no triangles: a closed surface is needed");

  // 1. Weld vertices with bit-identical coordinates (files often repeat them per facet).
  std::map<std::array<double, 3>, int> first_of;
  std::vector<int> weld(static_cast<std::size_t>(surface.vertices.rows()));
  for (Index i = 0; i < surface.vertices.rows(); ++i) {
    const std::array<double, 3> key{surface.vertices(i, 0), surface.vertices(i, 1), surface.vertices(i, 2)};
    const auto [it, inserted] = first_of.emplace(key, static_cast<int>(i));
    weld[static_cast<std::size_t>(i)] = it->second;
    if (!inserted) ++c.merged_vertices;
  }
  if (c.merged_vertices > 0) c.log.push_back(fmt::format("merged {} duplicate vertices", c.merged_vertices));

  // 2. Drop degenerate triangles (repeated vertex, or area <= 1e-14 h², h the bounding-box diagonal).
  const double h = bounding_diagonal(surface.vertices);
  const double min_double_area = 2e-14 * h * h;
  std::vector<Eigen::RowVector3i> kept;
  kept.reserve(static_cast<std::size_t>(surface.triangles.rows()));
  for (Index f = 0; f < surface.triangles.rows(); ++f) {
    Eigen::RowVector3i t;
    for (int k = 0; k < 3; ++k) t(k) = weld[static_cast<std::size_t>(surface.triangles(f, k))];
    const Vec3 a = surface.vertices.row(t(0)).transpose(), b = surface.vertices.row(t(1)).transpose(),
               cc = surface.vertices.row(t(2)).transpose();
    if (t(0) == t(1) || t(1) == t(2) || t(0) == t(2) || (b - a).cross(cc - a).norm() <= min_double_area) {
      ++c.degenerate_triangles;
      continue;
    }
    kept.push_back(t);
  }
  if (c.degenerate_triangles > 0) c.log.push_back(fmt::format("dropped {} degenerate triangles", c.degenerate_triangles));
  if (kept.empty()) throw InputError(where, "every triangle is degenerate: no surface left");
  Triangles triangles(static_cast<Index>(kept.size()), 3);
  for (std::size_t f = 0; f < kept.size(); ++f) triangles.row(static_cast<Index>(f)) = kept[f];

  // 3. Keep the largest edge-connected component (triangle count, then |volume|).
  const std::vector<int> component = surface_components(triangles);
  const int n_components = component.empty() ? 0 : *std::max_element(component.begin(), component.end()) + 1;
  c.components = n_components;
  std::vector<Index> count(static_cast<std::size_t>(n_components), 0);
  std::vector<double> volume(static_cast<std::size_t>(n_components), 0.0);
  for (Index f = 0; f < triangles.rows(); ++f) {
    const auto k = static_cast<std::size_t>(component[static_cast<std::size_t>(f)]);
    ++count[k];
    const Vec3 a = surface.vertices.row(triangles(f, 0)).transpose(), b = surface.vertices.row(triangles(f, 1)).transpose(),
               cc = surface.vertices.row(triangles(f, 2)).transpose();
    volume[k] += a.dot(b.cross(cc)) / 6.0;
  }
  int best = 0;
  for (int k = 1; k < n_components; ++k) {
    const auto ks = static_cast<std::size_t>(k), bs = static_cast<std::size_t>(best);
    if (count[ks] > count[bs] || (count[ks] == count[bs] && std::abs(volume[ks]) > std::abs(volume[bs]))) best = k;
  }
  Mesh out;
  out.source = surface.source;
  out.vertices = surface.vertices;
  out.triangles.resize(count[static_cast<std::size_t>(best)], 3);
  Index row = 0;
  for (Index f = 0; f < triangles.rows(); ++f)
    if (component[static_cast<std::size_t>(f)] == best) out.triangles.row(row++) = triangles.row(f);
  c.dropped_triangles = triangles.rows() - out.triangles.rows();
  if (n_components > 1)
    c.log.push_back(fmt::format("kept the largest of {} components ({} triangles), dropped {} triangles", n_components,
                                out.triangles.rows(), c.dropped_triangles));
  out.triangle_regions.assign(static_cast<std::size_t>(out.triangles.rows()), 0);
  remove_unused_vertices(out);

  // 4. Closed, consistently oriented manifold, enclosing a positive volume.
  const SurfaceReport report = check_surface(out.vertices, out.triangles);
  if (!report.closed() || !report.consistently_oriented())
    throw InputError(where, fmt::format("the surface to mesh (largest component, {} triangles) is not a closed, "
                                        "consistently oriented manifold: {} boundary edges, {} non-manifold edges, "
                                        "{} inconsistently oriented edges",
                                        out.triangles.rows(), report.boundary_edges, report.non_manifold_edges,
                                        report.inconsistent_edges));
  const double h_out = bounding_diagonal(out.vertices);
  if (std::abs(report.signed_volume) <= 1e-12 * h_out * h_out * h_out)
    throw InputError(where, fmt::format("the closed surface encloses no volume ({:g})", report.signed_volume));
  c.signed_volume = report.signed_volume;
  if (report.signed_volume < 0) {
    out.triangles.col(1).swap(out.triangles.col(2));
    c.flipped = true;
    c.signed_volume = -report.signed_volume;
    c.log.push_back("flipped the orientation (normals pointed inward)");
  }
  c.output_vertices = out.vertices.rows();
  c.output_triangles = out.triangles.rows();
  c.log.push_back(fmt::format("closed outward surface: {} vertices, {} triangles, volume {:.6g}", c.output_vertices,
                              c.output_triangles, c.signed_volume));
  if (cleaning) *cleaning = std::move(c);
  return out;
}

namespace {

/// The faces used by exactly one of the (positively oriented) tetrahedra, oriented outward. gmsh's
/// own boundary triangles follow each CAD patch's parametrisation, so some come out reversed.
Triangles boundary_triangles(const Tetrahedra& tets) {
  // Outward faces of a positive tetrahedron (0, 1, 2, 3), right-hand rule.
  static constexpr int faces[4][3] = {{0, 2, 1}, {0, 1, 3}, {0, 3, 2}, {1, 2, 3}};
  std::map<std::array<int, 3>, std::pair<int, Eigen::RowVector3i>> seen;
  std::vector<std::array<int, 3>> order;
  for (Index t = 0; t < tets.rows(); ++t)
    for (const auto& f : faces) {
      const Eigen::RowVector3i tri(tets(t, f[0]), tets(t, f[1]), tets(t, f[2]));
      std::array<int, 3> key{tri(0), tri(1), tri(2)};
      std::sort(key.begin(), key.end());
      auto [it, inserted] = seen.try_emplace(key, 0, tri);
      if (inserted) order.push_back(key);
      ++it->second.first;
    }
  std::vector<Eigen::RowVector3i> kept;
  for (const auto& key : order)
    if (const auto& [count, tri] = seen.at(key); count == 1) kept.push_back(tri);
  Triangles out(static_cast<Index>(kept.size()), 3);
  for (std::size_t i = 0; i < kept.size(); ++i) out.row(static_cast<Index>(i)) = kept[i];
  return out;
}

/// One gmsh run at mesh size `s`; fills `run` and returns the (compacted, re-oriented) mesh.
Mesh run_gmsh(const std::filesystem::path& dir, const TetMeshOptions& options, double s, int index, GmshRun& run,
              Index& reoriented) {
  run.mesh_size = s;
  const auto geo = dir / fmt::format("mesh_{:02d}.geo", index);
  const auto msh = dir / fmt::format("mesh_{:02d}.msh", index);
  const auto log = dir / fmt::format("gmsh_{:02d}.log", index);
  {
    std::ofstream g(geo);
    g << "// written by isoneedle mesh make\n"
      << "Merge \"surface.stl\";\n"
      << fmt::format("ClassifySurfaces{{{} * Pi / 180, 1, 1, Pi}};\n", options.feature_angle_deg)
      << "CreateGeometry;\n"
      << "Surface Loop(1) = Surface{:};\n"
      << "Volume(1) = {1};\n"
      << "Physical Volume(1) = {1};\n"
      << "Physical Surface(2) = Surface{:};\n"
      << fmt::format("Mesh.MeshSizeMin = {};\nMesh.MeshSizeMax = {};\n", s, s);
    if (options.seed != 0) g << fmt::format("Mesh.RandomSeed = {};\n", options.seed);
    if (!g) throw Error("cannot write " + geo.string());
  }
  detail::ChildRun child;
  child.args = {options.gmsh, geo.string(), "-3", "-nt", "1", "-format", "msh22", "-o", msh.string()};
  child.log = log;
  child.timeout_s = options.run_timeout_s;
  child.max_log_bytes = options.max_log_bytes;
  child.stop = options.stop;
  child.name = "gmsh";
  child.hint = ": install Debian's gmsh package";
  child.interrupted = "mesh generation interrupted (stop requested): gmsh stopped";
  const detail::ChildEnd end = detail::run_child(child);
  if (end.kind == detail::ChildEnd::Kind::timed_out) {
    run.error = fmt::format("gmsh ran longer than {} s (killed)", options.run_timeout_s);
    run.hopeless = true;
    return {};
  }
  if (end.kind == detail::ChildEnd::Kind::log_overflow) {
    run.error = fmt::format("gmsh wrote more than {} MiB of log (killed: it loops on this surface; try another --feature-angle): {}",
                            options.max_log_bytes >> 20, gmsh_errors(detail::read_log_head(log)));
    run.hopeless = true;
    return {};
  }
  if (end.kind == detail::ChildEnd::Kind::signaled) {
    run.error = fmt::format("gmsh was killed by signal {} ({}): {}", end.value, strsignal(end.value), gmsh_errors(detail::read_log_head(log)));
    return {};
  }
  if (end.value == 127 || end.value == 126)  // e.g. a wrapper script whose interpreter or command is missing
    throw Error(fmt::format("cannot run gmsh ('{}', exit code {}): install Debian's gmsh package", options.gmsh, end.value));
  if (end.value != 0 || !std::filesystem::exists(msh)) {
    run.error = gmsh_errors(detail::read_log_head(log));
    return {};
  }
  Mesh mesh;
  try {
    mesh = read_msh(msh);
  } catch (const InputError& e) {
    run.error = std::string("cannot read gmsh's output: ") + e.what();
    return {};
  }
  mesh.edges.resize(0, 2);
  mesh.edge_regions.clear();
  if (mesh.tetrahedra.rows() == 0) {
    run.error = "gmsh produced no tetrahedra: " + gmsh_errors(detail::read_log_head(log));
    return {};
  }
  remove_unused_vertices(mesh);
  try {
    reoriented = require_valid_volume_mesh(mesh, true);
  } catch (const InputError& e) {
    run.error = std::string("gmsh's mesh has a degenerate tetrahedron: ") + e.what();
    return {};
  }
  mesh.triangles = boundary_triangles(mesh.tetrahedra);
  mesh.triangle_regions.assign(static_cast<std::size_t>(mesh.triangles.rows()), 2);
  run.ok = true;
  run.vertices = mesh.vertices.rows();
  run.tetrahedra = mesh.tetrahedra.rows();
  return mesh;
}

}  // namespace

void check_tet_mesh_options(const TetMeshOptions& options) {
  if (options.target_vertices < 10) throw InputError("--vertices", fmt::format("target vertex count {} is below 10", options.target_vertices));
  if (options.target_vertices > max_target_vertices)
    throw InputError("--vertices", fmt::format("target vertex count {} is above the limit of {}", options.target_vertices, max_target_vertices));
  if (!(options.tolerance > 0 && options.tolerance < 1))
    throw InputError("--tolerance", fmt::format("expected a relative tolerance in (0, 1), got {}", options.tolerance));
  if (options.max_runs < 1 || options.max_runs > 100)
    throw InputError("--max-runs", fmt::format("expected 1 to 100 gmsh runs, got {}", options.max_runs));
  if (!(options.feature_angle_deg >= 0 && options.feature_angle_deg <= 180))
    throw InputError("--feature-angle", fmt::format("expected an angle in [0, 180] degrees, got {}", options.feature_angle_deg));
  if (!(std::isfinite(options.initial_size) && options.initial_size >= 0))
    throw InputError("--initial-size", fmt::format("expected a finite mesh size > 0 (or 0 for the automatic one), got {}", options.initial_size));
  if (options.run_timeout_s < 1) throw InputError("--run-timeout", fmt::format("expected at least 1 s, got {}", options.run_timeout_s));
  if (options.max_log_bytes < 4096)
    throw InputError("TetMeshOptions.max_log_bytes", fmt::format("expected at least 4096 bytes, got {}", options.max_log_bytes));
}

Mesh make_tetrahedral_mesh(const Mesh& surface, const TetMeshOptions& options, TetMeshReport* report) {
  check_tet_mesh_options(options);
  TetMeshReport r;
  Mesh clean = clean_closed_surface(surface, &r.cleaning);
  const WorkFolder work(make_work_dir(), options.keep_temporary);  // removed on every exit path unless kept
  r.work_dir = work.path();
  write_stl_ascii(r.work_dir / "surface.stl", clean);

  const double n_target = static_cast<double>(options.target_vertices);
  double s = options.initial_size > 0 ? options.initial_size : std::cbrt(2.0 * r.cleaning.signed_volume / n_target);
  double s_fine = 0.0;                                       // largest size known to give too many vertices
  double s_coarse = std::numeric_limits<double>::infinity();  // smallest size known to give too few (or fail)
  Mesh best;
  double best_error = std::numeric_limits<double>::infinity();
  const GmshRun* previous_ok = nullptr;
  int failures_in_a_row = 0;
  constexpr int max_failures_in_a_row = 3;
  r.runs.reserve(static_cast<std::size_t>(options.max_runs));
  for (int k = 0; k < options.max_runs; ++k) {
    if (options.stop != nullptr && options.stop->load()) throw Error("mesh generation interrupted (stop requested)");
    r.runs.emplace_back();
    GmshRun& run = r.runs.back();
    Index reoriented = 0;
    Mesh mesh = run_gmsh(r.work_dir, options, s, k, run, reoriented);
    if (options.on_run) options.on_run(run, k);
    double next;
    if (run.ok) {
      const double n = static_cast<double>(run.vertices);
      const double error = std::abs(n - n_target) / n_target;
      if (error < best_error) {
        best_error = error;
        best = std::move(mesh);
        r.mesh_size = s;
        r.reoriented = reoriented;
      }
      if (error <= options.tolerance) break;
      if (n > n_target)
        s_fine = std::max(s_fine, s);
      else
        s_coarse = std::min(s_coarse, s);
      // Secant step on log #V = log C - b log s, from the last two successful runs.
      double b = 2.5;
      if (previous_ok && previous_ok->mesh_size != s && previous_ok->vertices != run.vertices)
        b = -(std::log(static_cast<double>(previous_ok->vertices)) - std::log(n)) / (std::log(previous_ok->mesh_size) - std::log(s));
      b = std::clamp(std::isfinite(b) ? b : 2.5, 1.0, 4.0);
      next = s * std::pow(n / n_target, 1.0 / b);
      previous_ok = &run;
      failures_in_a_row = 0;
    } else {
      // A run killed for its time or its log would only run longer at a finer size; a few
      // failures in a row say the surface does not mesh: both end the search with the reasons.
      if (run.hopeless || ++failures_in_a_row >= max_failures_in_a_row) break;
      s_coarse = std::min(s_coarse, s);
      next = s / 1.5;  // a failed run is treated as "too coarse"
    }
    // Safeguard: stay strictly inside the bracket [s_fine, s_coarse]; bisect (geometrically) otherwise.
    if (s_fine > 0 && std::isfinite(s_coarse)) {
      if (s_coarse / s_fine < 1.002) break;  // bracket collapsed: the count jumps over the target here
      if (!(next > s_fine * 1.001 && next < s_coarse / 1.001)) next = std::sqrt(s_fine * s_coarse);
    } else if (s_fine > 0 && next <= s_fine) {
      next = s_fine * 1.25;
    } else if (std::isfinite(s_coarse) && next >= s_coarse) {
      next = s_coarse / 1.25;
    }
    s = next;
  }
  if (best.tetrahedra.rows() == 0) {
    std::string errors;
    for (const auto& run : r.runs) errors += fmt::format("\n  size {:.6g}: {}", run.mesh_size, run.error);
    errors += options.keep_temporary ? fmt::format("\n  gmsh files kept in {}", r.work_dir.string())
                                     : std::string("\n  (--keep-temp keeps gmsh's logs)");
    if (options.feature_angle_deg < 180)
      errors += fmt::format("\n  hint: the surface was cut into patches at dihedral angles above {} degrees; a larger "
                            "--feature-angle (up to 180: one patch) often meshes where gmsh reports a wrong topology",
                            options.feature_angle_deg);
    throw Error(fmt::format("gmsh produced no usable mesh of {} in {} runs:{}", surface.source, r.runs.size(), errors));
  }
  r.within_tolerance = best_error <= options.tolerance;
  best.source = surface.source + " (meshed by gmsh)";
  if (report) *report = std::move(r);
  return best;
}

Mesh box_surface(const Vec3& lo, const Vec3& hi) {
  if (!lo.allFinite() || !hi.allFinite())
    throw InputError("box", fmt::format("expected finite corners, got lo = {} {} {}, hi = {} {} {}", lo.x(), lo.y(), lo.z(),
                                        hi.x(), hi.y(), hi.z()));
  if (!(hi.array() > lo.array()).all())
    throw InputError("box", fmt::format("the box needs hi > lo in every coordinate (lo = {} {} {}, hi = {} {} {})", lo.x(),
                                        lo.y(), lo.z(), hi.x(), hi.y(), hi.z()));
  Mesh m;
  m.source = "box";
  m.vertices.resize(8, 3);
  for (int i = 0; i < 8; ++i)
    m.vertices.row(i) << ((i & 1) ? hi.x() : lo.x()), ((i & 2) ? hi.y() : lo.y()), ((i & 4) ? hi.z() : lo.z());
  // Two triangles per face, counter-clockwise seen from outside (vertex i has bits x=1, y=2, z=4).
  m.triangles.resize(12, 3);
  m.triangles << 0, 2, 3, 0, 3, 1,  // z = lo
      4, 5, 7, 4, 7, 6,             // z = hi
      0, 1, 5, 0, 5, 4,             // y = lo
      2, 6, 7, 2, 7, 3,             // y = hi
      0, 4, 6, 0, 6, 2,             // x = lo
      1, 3, 7, 1, 7, 5;             // x = hi
  m.triangle_regions.assign(12, 0);
  return m;
}

void check_skin_patch_options(const SkinPatchOptions& options) {
  if (options.cells_u < 1 || options.cells_u > max_skin_cells)
    throw InputError("--cells-u", fmt::format("expected 1 to {} grid cells, got {}", max_skin_cells, options.cells_u));
  if (options.cells_v < 1 || options.cells_v > max_skin_cells)
    throw InputError("--cells-v", fmt::format("expected 1 to {} grid cells, got {}", max_skin_cells, options.cells_v));
  if (!options.side.allFinite() || !(options.side.norm() > 0))
    throw InputError("--side", fmt::format("expected a finite, non-zero direction, got {} {} {}", options.side.x(),
                                           options.side.y(), options.side.z()));
  if (!(std::isfinite(options.offset) && options.offset >= 0))
    throw InputError("--offset", fmt::format("expected a finite clearance >= 0 (file units), got {}", options.offset));
  if (!(std::isfinite(options.margin) && options.margin >= 0))
    throw InputError("--margin", fmt::format("expected a finite margin >= 0 (file units), got {}", options.margin));
  if (options.smoothing < 0 || options.smoothing > max_skin_smoothing)
    throw InputError("--smoothing", fmt::format("expected 0 to {} smoothing sweeps, got {}", max_skin_smoothing, options.smoothing));
}

Mesh make_skin_patch(const Mesh& organ, const SkinPatchOptions& options) {
  if (organ.triangles.rows() == 0) throw InputError(organ.source, "the organ has no triangles to drape a skin over");
  check_skin_patch_options(options);
  const Vec3 d = options.side.normalized();
  // In-plane axes: u from the coordinate axis least aligned with d, v = d × u (so u × v = d).
  Index axis = 0;
  d.cwiseAbs().minCoeff(&axis);
  Vec3 u = Vec3::Unit(axis) - d * d(axis);
  u.normalize();
  Vec3 v = d.cross(u);
  const Eigen::Matrix<double, Eigen::Dynamic, 3>& p = organ.vertices;
  auto extent = [&](const Vec3& a) { const VectorX t = p * a; return std::pair{t.minCoeff(), t.maxCoeff()}; };
  if (extent(v).second - extent(v).first > extent(u).second - extent(u).first) {
    const Vec3 old_u = u;
    u = v;
    v = -old_u;  // keeps u × v = d
  }
  const auto [u0, u1] = extent(u);
  const auto [v0, v1] = extent(v);
  const double ulo = u0 - options.margin, uhi = u1 + options.margin, vlo = v0 - options.margin, vhi = v1 + options.margin;
  const int nu = options.cells_u + 1, nv = options.cells_v + 1;
  const double du = (uhi - ulo) / options.cells_u, dv = (vhi - vlo) / options.cells_v;
  auto id = [nu](int i, int j) { return i + nu * j; };

  // Draped height: the outermost organ point along d above each grid point (2D point-in-triangle).
  const double none = -std::numeric_limits<double>::infinity();
  std::vector<double> hit(static_cast<std::size_t>(nu * nv), none);
  for (Index f = 0; f < organ.triangles.rows(); ++f) {
    Eigen::Vector2d q[3];
    double hq[3];
    for (int k = 0; k < 3; ++k) {
      const Vec3 x = p.row(organ.triangles(f, k)).transpose();
      q[k] = {x.dot(u), x.dot(v)};
      hq[k] = x.dot(d);
    }
    const double det = (q[1] - q[0]).x() * (q[2] - q[0]).y() - (q[1] - q[0]).y() * (q[2] - q[0]).x();
    if (std::abs(det) < 1e-300) continue;  // seen edge-on: its neighbours cover the height
    const int i0 = std::max(0, static_cast<int>(std::ceil((std::min({q[0].x(), q[1].x(), q[2].x()}) - ulo) / du)));
    const int i1 = std::min(nu - 1, static_cast<int>(std::floor((std::max({q[0].x(), q[1].x(), q[2].x()}) - ulo) / du)));
    const int j0 = std::max(0, static_cast<int>(std::ceil((std::min({q[0].y(), q[1].y(), q[2].y()}) - vlo) / dv)));
    const int j1 = std::min(nv - 1, static_cast<int>(std::floor((std::max({q[0].y(), q[1].y(), q[2].y()}) - vlo) / dv)));
    for (int j = j0; j <= j1; ++j)
      for (int i = i0; i <= i1; ++i) {
        const Eigen::Vector2d g{ulo + i * du, vlo + j * dv};
        const Eigen::Vector2d e = g - q[0];
        const double b1 = (e.x() * (q[2] - q[0]).y() - e.y() * (q[2] - q[0]).x()) / det;
        const double b2 = ((q[1] - q[0]).x() * e.y() - (q[1] - q[0]).y() * e.x()) / det;
        const double b0 = 1.0 - b1 - b2;
        if (b0 < -1e-12 || b1 < -1e-12 || b2 < -1e-12) continue;
        double& h = hit[static_cast<std::size_t>(id(i, j))];
        h = std::max(h, b0 * hq[0] + b1 * hq[1] + b2 * hq[2]);
      }
  }
  double mean = 0.0;
  int hits = 0;
  for (double h : hit)
    if (h > none) {
      mean += h;
      ++hits;
    }
  if (hits == 0) throw InputError(organ.source, "the skin grid does not see the organ");
  mean /= hits;

  // Harmonic extension outside the silhouette: the grid Laplacian's Dirichlet problem with the hit
  // heights fixed, solved directly (the limit of Jacobi sweeps, at the cost of one sparse
  // factorization instead of a number of sweeps that grows with the grid). Every free node reaches
  // a hit through the grid, so the system is positive definite.
  std::vector<double> height(hit.size());
  for (std::size_t k = 0; k < hit.size(); ++k) height[k] = hit[k] > none ? hit[k] + options.offset : mean + options.offset;
  auto for_each_neighbour = [&](int i, int j, auto&& f) {
    if (i > 0) f(id(i - 1, j));
    if (i + 1 < nu) f(id(i + 1, j));
    if (j > 0) f(id(i, j - 1));
    if (j + 1 < nv) f(id(i, j + 1));
  };
  std::vector<int> unknown(hit.size(), -1);
  int n_free = 0;
  for (std::size_t k = 0; k < hit.size(); ++k)
    if (!(hit[k] > none)) unknown[k] = n_free++;
  if (n_free > 0) {
    std::vector<Eigen::Triplet<double>> triplets;
    triplets.reserve(static_cast<std::size_t>(5 * n_free));
    VectorX rhs = VectorX::Zero(n_free);
    for (int j = 0; j < nv; ++j)
      for (int i = 0; i < nu; ++i) {
        const int row = unknown[static_cast<std::size_t>(id(i, j))];
        if (row < 0) continue;
        int degree = 0;
        for_each_neighbour(i, j, [&](int nb) {
          ++degree;
          const int col = unknown[static_cast<std::size_t>(nb)];
          if (col >= 0)
            triplets.emplace_back(row, col, -1.0);
          else
            rhs(row) += height[static_cast<std::size_t>(nb)];
        });
        triplets.emplace_back(row, row, static_cast<double>(degree));
      }
    Eigen::SparseMatrix<double> laplacian(n_free, n_free);
    laplacian.setFromTriplets(triplets.begin(), triplets.end());
    const Eigen::SimplicialLDLT<Eigen::SparseMatrix<double>> solver(laplacian);
    if (solver.info() != Eigen::Success) throw Error("mesh skin: the height field's harmonic extension could not be factorized");
    const VectorX free_height = solver.solve(rhs);
    for (std::size_t k = 0; k < hit.size(); ++k)
      if (unknown[k] >= 0) height[k] = free_height(unknown[k]);
  }
  // Jacobi smoothing that keeps the clearance: linear in the grid per sweep, a bounded count.
  auto sweep = [&] {
    std::vector<double> next = height;
    for (int j = 0; j < nv; ++j)
      for (int i = 0; i < nu; ++i) {
        const auto k = static_cast<std::size_t>(id(i, j));
        double sum = 0.0;
        int n = 0;
        for_each_neighbour(i, j, [&](int nb) {
          sum += height[static_cast<std::size_t>(nb)];
          ++n;
        });
        next[k] = sum / n;
        if (hit[k] > none) next[k] = std::max(next[k], hit[k] + options.offset);
      }
    height.swap(next);
  };
  for (int it = 0; it < options.smoothing; ++it) sweep();

  Mesh skin;
  skin.source = organ.source + " (skin patch)";
  skin.vertices.resize(nu * nv, 3);
  for (int j = 0; j < nv; ++j)
    for (int i = 0; i < nu; ++i) {
      const Vec3 x = (ulo + i * du) * u + (vlo + j * dv) * v + height[static_cast<std::size_t>(id(i, j))] * d;
      skin.vertices.row(id(i, j)) = x.transpose();
    }
  skin.triangles.resize(2 * options.cells_u * options.cells_v, 3);
  Index f = 0;
  for (int j = 0; j < options.cells_v; ++j)
    for (int i = 0; i < options.cells_u; ++i) {
      // u × v = d, so counter-clockwise in (u, v) means normals along +d.
      skin.triangles.row(f++) << id(i, j), id(i + 1, j), id(i + 1, j + 1);
      skin.triangles.row(f++) << id(i, j), id(i + 1, j + 1), id(i, j + 1);
    }
  skin.triangle_regions.assign(static_cast<std::size_t>(skin.triangles.rows()), 3);
  return skin;
}

}  // namespace isoneedle::host
