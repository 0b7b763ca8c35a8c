#include "isoneedle/core/mesh_check.hpp"

#include <algorithm>
#include <cstdint>
#include <cmath>
#include <numeric>
#include <sstream>
#include <unordered_map>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/error.hpp"

namespace isoneedle {
namespace {

template <class Matrix>
void check_elements(const Matrix& elements, const char* kind, Index n_vertices, MeshStructureReport& report,
                    Index max_problems) {
  auto add = [&](const std::string& message) {
    if (report.problem_count < max_problems) report.problems.push_back(message);
    ++report.problem_count;
  };
  for (Index e = 0; e < elements.rows(); ++e) {
    for (Index k = 0; k < elements.cols(); ++k) {
      const int v = elements(e, k);
      if (v < 0 || v >= n_vertices) {
        std::ostringstream s;
        s << kind << ' ' << e << " references vertex " << v << ", mesh has " << n_vertices << " vertices";
        add(s.str());
      }
      for (Index j = 0; j < k; ++j) {
        if (elements(e, j) == v) {
          std::ostringstream s;
          s << kind << ' ' << e << " repeats vertex " << v;
          add(s.str());
        }
      }
    }
  }
}

// Union-find with path halving, for the edge-connected components.
int find_root(std::vector<int>& parent, int i) {
  while (parent[static_cast<std::size_t>(i)] != i) {
    parent[static_cast<std::size_t>(i)] = parent[static_cast<std::size_t>(parent[static_cast<std::size_t>(i)])];
    i = parent[static_cast<std::size_t>(i)];
  }
  return i;
}

std::uint64_t edge_key(int a, int b) {
  const auto lo = static_cast<std::uint32_t>(std::min(a, b));
  const auto hi = static_cast<std::uint32_t>(std::max(a, b));
  return (static_cast<std::uint64_t>(lo) << 32) | hi;
}

std::string tet_where(const Mesh& mesh, Index t) {
  return (mesh.source.empty() ? std::string() : mesh.source + " ") + "tetrahedron " + std::to_string(t);
}

}  // namespace

MeshStructureReport check_mesh_structure(const Mesh& mesh, Index max_problems) {
  MeshStructureReport report;
  const Index nv = mesh.vertices.rows();
  for (Index i = 0; i < nv; ++i) {
    for (Index k = 0; k < 3; ++k) {
      if (!std::isfinite(mesh.vertices(i, k))) {
        if (report.problem_count < max_problems) {
          report.problems.push_back("vertex " + std::to_string(i) + " has a non-finite coordinate (" +
                                    (std::isnan(mesh.vertices(i, k)) ? "NaN" : "inf") + ")");
        }
        ++report.problem_count;
        break;
      }
    }
  }
  check_elements(mesh.tetrahedra, "tetrahedron", nv, report, max_problems);
  check_elements(mesh.triangles, "triangle", nv, report, max_problems);
  check_elements(mesh.edges, "edge", nv, report, max_problems);
  auto check_regions = [&](std::size_t regions, Index elements, const char* what) {
    if (static_cast<Index>(regions) != elements) {
      if (report.problem_count < max_problems) {
        report.problems.push_back(std::string(what) + " has " + std::to_string(regions) + " entries for " +
                                  std::to_string(elements) + " elements");
      }
      ++report.problem_count;
    }
  };
  check_regions(mesh.tetrahedron_regions.size(), mesh.tetrahedra.rows(), "tetrahedron_regions");
  check_regions(mesh.triangle_regions.size(), mesh.triangles.rows(), "triangle_regions");
  check_regions(mesh.edge_regions.size(), mesh.edges.rows(), "edge_regions");
  return report;
}

double tetrahedron_signed_volume(const Vec3& a, const Vec3& b, const Vec3& c, const Vec3& d) {
  return (b - a).dot((c - a).cross(d - a)) / 6.0;
}

double tetrahedron_mean_ratio(const Vec3& a, const Vec3& b, const Vec3& c, const Vec3& d) {
  const double v = std::abs(tetrahedron_signed_volume(a, b, c, d));
  const double sum_l2 = (b - a).squaredNorm() + (c - a).squaredNorm() + (d - a).squaredNorm() +
                        (c - b).squaredNorm() + (d - b).squaredNorm() + (d - c).squaredNorm();
  if (!(sum_l2 > 0.0) || !std::isfinite(sum_l2) || !std::isfinite(v)) return 0.0;
  const double q = 12.0 * std::cbrt(3.0 * v * 3.0 * v) / sum_l2;
  return std::clamp(q, 0.0, 1.0);  // rounding can exceed 1 by an ulp for the regular tetrahedron
}

TetrahedronReport check_tetrahedra(const Mesh& mesh, double relative_tolerance) {
  ISONEEDLE_ASSERT(check_mesh_structure(mesh, 1).ok(), "check_tetrahedra needs a structurally valid mesh");
  TetrahedronReport report;
  const Index nt = mesh.tetrahedra.rows();
  report.signed_volumes.resize(nt);
  report.qualities.resize(nt);
  double h = 0.0;
  if (mesh.vertices.rows() > 0) {
    h = (mesh.vertices.colwise().maxCoeff() - mesh.vertices.colwise().minCoeff()).norm();
  }
  report.tolerance = relative_tolerance * h * h * h;
  for (Index t = 0; t < nt; ++t) {
    const Vec3 a = mesh.vertices.row(mesh.tetrahedra(t, 0)).transpose();
    const Vec3 b = mesh.vertices.row(mesh.tetrahedra(t, 1)).transpose();
    const Vec3 c = mesh.vertices.row(mesh.tetrahedra(t, 2)).transpose();
    const Vec3 d = mesh.vertices.row(mesh.tetrahedra(t, 3)).transpose();
    const double v = tetrahedron_signed_volume(a, b, c, d);
    report.signed_volumes(t) = v;
    report.qualities(t) = tetrahedron_mean_ratio(a, b, c, d);
    report.total_volume += v;
    if (std::abs(v) <= report.tolerance) {
      report.degenerate.push_back(t);
    } else if (v < 0.0) {
      report.inverted.push_back(t);
    }
  }
  return report;
}

std::vector<int> surface_components(const Triangles& triangles) {
  const Index nf = triangles.rows();
  std::vector<int> parent(static_cast<std::size_t>(nf));
  std::iota(parent.begin(), parent.end(), 0);
  std::unordered_map<std::uint64_t, int> first_triangle_of_edge;
  first_triangle_of_edge.reserve(static_cast<std::size_t>(nf) * 2);
  for (Index f = 0; f < nf; ++f) {
    for (int k = 0; k < 3; ++k) {
      const auto key = edge_key(triangles(f, k), triangles(f, (k + 1) % 3));
      const auto [it, inserted] = first_triangle_of_edge.emplace(key, static_cast<int>(f));
      if (!inserted) {
        const int ra = find_root(parent, it->second);
        const int rb = find_root(parent, static_cast<int>(f));
        if (ra != rb) parent[static_cast<std::size_t>(std::max(ra, rb))] = std::min(ra, rb);
      }
    }
  }
  std::vector<int> component(static_cast<std::size_t>(nf), -1);
  std::unordered_map<int, int> id_of_root;
  for (Index f = 0; f < nf; ++f) {
    const int root = find_root(parent, static_cast<int>(f));
    const auto [it, inserted] = id_of_root.emplace(root, static_cast<int>(id_of_root.size()));
    component[static_cast<std::size_t>(f)] = it->second;
  }
  return component;
}

double surface_signed_volume(const Positions& vertices, const Triangles& triangles) {
  double volume = 0.0;
  for (Index f = 0; f < triangles.rows(); ++f) {
    const Vec3 a = vertices.row(triangles(f, 0)).transpose();
    const Vec3 b = vertices.row(triangles(f, 1)).transpose();
    const Vec3 c = vertices.row(triangles(f, 2)).transpose();
    volume += a.dot(b.cross(c));
  }
  return volume / 6.0;
}

SurfaceReport check_surface(const Positions& vertices, const Triangles& triangles) {
  SurfaceReport report;
  report.triangle_count = triangles.rows();
  // For each undirected edge: number of uses and the sum of directions (+1 for lo->hi, -1 for hi->lo).
  struct EdgeUse {
    int uses = 0;
    int direction = 0;
  };
  std::unordered_map<std::uint64_t, EdgeUse> uses;
  uses.reserve(static_cast<std::size_t>(triangles.rows()) * 2);
  for (Index f = 0; f < triangles.rows(); ++f) {
    for (int k = 0; k < 3; ++k) {
      const int a = triangles(f, k);
      const int b = triangles(f, (k + 1) % 3);
      EdgeUse& use = uses[edge_key(a, b)];
      ++use.uses;
      use.direction += a < b ? 1 : -1;
    }
  }
  for (const auto& [key, use] : uses) {
    if (use.uses == 1) {
      ++report.boundary_edges;
    } else if (use.uses > 2) {
      ++report.non_manifold_edges;
    } else if (use.direction != 0) {
      ++report.inconsistent_edges;
    }
  }
  report.component_of = surface_components(triangles);
  report.components = report.component_of.empty()
                          ? 0
                          : *std::max_element(report.component_of.begin(), report.component_of.end()) + 1;
  report.signed_volume = surface_signed_volume(vertices, triangles);
  return report;
}

void require_valid_volume_mesh(const Mesh& mesh) {
  const MeshStructureReport structure = check_mesh_structure(mesh, 1);
  if (!structure.ok()) throw InputError(mesh.source, structure.problems.front());
  if (mesh.tetrahedra.rows() == 0) throw InputError(mesh.source, "expected a volume mesh, found no tetrahedra");
  const TetrahedronReport tets = check_tetrahedra(mesh);
  auto volume_text = [&](Index t) {
    std::ostringstream s;
    s.precision(6);
    s << tets.signed_volumes(t);
    return s.str();
  };
  if (!tets.degenerate.empty()) {
    const Index t = tets.degenerate.front();
    throw InputError(tet_where(mesh, t), "degenerate (zero-volume) tetrahedron: signed volume " + volume_text(t) +
                                             " (" + std::to_string(tets.degenerate.size()) + " such)");
  }
  if (!tets.inverted.empty()) {
    const Index t = tets.inverted.front();
    throw InputError(tet_where(mesh, t), "inverted tetrahedron: signed volume " + volume_text(t) + " (" +
                                             std::to_string(tets.inverted.size()) +
                                             " such; re-orientation was not requested)");
  }
}

Index require_valid_volume_mesh(Mesh& mesh, bool reorient) {
  if (!reorient) {
    require_valid_volume_mesh(static_cast<const Mesh&>(mesh));
    return 0;
  }
  const MeshStructureReport structure = check_mesh_structure(mesh, 1);
  if (!structure.ok()) throw InputError(mesh.source, structure.problems.front());
  if (mesh.tetrahedra.rows() == 0) throw InputError(mesh.source, "expected a volume mesh, found no tetrahedra");
  const TetrahedronReport tets = check_tetrahedra(mesh);
  for (const Index t : tets.inverted) std::swap(mesh.tetrahedra(t, 2), mesh.tetrahedra(t, 3));
  require_valid_volume_mesh(static_cast<const Mesh&>(mesh));  // degenerate ones still throw
  return static_cast<Index>(tets.inverted.size());
}

}  // namespace isoneedle
