// `isoneedle mesh info|make|box|skin|convert`: inspect, generate and convert meshes.
#include <fmt/format.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <iostream>
#include <nlohmann/json.hpp>
#include <numeric>
#include <string>
#include <vector>

#include "commands.hpp"
#include "stop_on_signals.hpp"
#include "isoneedle/core/error.hpp"
#include "isoneedle/core/mesh_check.hpp"
#include "isoneedle/host/mesh_generation.hpp"
#include "isoneedle/host/mesh_reader.hpp"
#include "isoneedle/host/mesh_writer.hpp"

namespace isoneedle::cli {
namespace {

int find_root(std::vector<int>& parent, int i) {
  while (parent[static_cast<std::size_t>(i)] != i) {
    parent[static_cast<std::size_t>(i)] = parent[static_cast<std::size_t>(parent[static_cast<std::size_t>(i)])];
    i = parent[static_cast<std::size_t>(i)];
  }
  return i;
}

/// Vertex-connected components of the tetrahedra.
Index tetrahedron_components(const Mesh& mesh) {
  std::vector<int> parent(static_cast<std::size_t>(mesh.vertices.rows()));
  std::iota(parent.begin(), parent.end(), 0);
  for (Index t = 0; t < mesh.tetrahedra.rows(); ++t)
    for (int k = 1; k < 4; ++k) {
      const int a = find_root(parent, mesh.tetrahedra(t, 0)), b = find_root(parent, mesh.tetrahedra(t, k));
      if (a != b) parent[static_cast<std::size_t>(a)] = b;
    }
  std::vector<char> root(parent.size(), 0);
  Index n = 0;
  for (Index t = 0; t < mesh.tetrahedra.rows(); ++t) {
    const int r = find_root(parent, mesh.tetrahedra(t, 0));
    if (!root[static_cast<std::size_t>(r)]) root[static_cast<std::size_t>(r)] = 1, ++n;
  }
  return n;
}

nlohmann::json mesh_info(const std::string& file) {
  host::MeshReadInfo read_info;
  const Mesh mesh = host::read_mesh(file, &read_info);
  nlohmann::json j;
  j["file"] = file;
  j["format"] = read_info.format;
  j["counts"] = {{"vertices", mesh.vertices.rows()},
                 {"tetrahedra", mesh.tetrahedra.rows()},
                 {"triangles", mesh.triangles.rows()},
                 {"edges", mesh.edges.rows()}};
  for (const auto& [kind, count] : read_info.skipped) j["skipped"][kind] = count;
  std::map<int, std::array<Index, 3>> regions;
  for (int r : mesh.tetrahedron_regions) ++regions[r][0];
  for (int r : mesh.triangle_regions) ++regions[r][1];
  for (int r : mesh.edge_regions) ++regions[r][2];
  j["regions"] = nlohmann::json::array();
  for (const auto& [r, n] : regions) j["regions"].push_back({{"region", r}, {"tetrahedra", n[0]}, {"triangles", n[1]}, {"edges", n[2]}});
  std::vector<std::string> problems;
  const MeshStructureReport structure = check_mesh_structure(mesh);
  if (!structure.ok()) {
    for (const auto& p : structure.problems) problems.push_back(p);
    if (structure.problem_count > static_cast<Index>(structure.problems.size()))
      problems.push_back(fmt::format("... {} structural problems in all", structure.problem_count));
    j["problems"] = problems;
    return j;  // indices out of range: no geometry can be checked
  }
  if (mesh.vertices.rows() > 0) {
    const Vec3 lo = mesh.vertices.colwise().minCoeff().transpose(), hi = mesh.vertices.colwise().maxCoeff().transpose();
    j["bounding_box"] = {{"min", {lo.x(), lo.y(), lo.z()}}, {"max", {hi.x(), hi.y(), hi.z()}}, {"size", {hi.x() - lo.x(), hi.y() - lo.y(), hi.z() - lo.z()}}};
  }
  {
    // A vertex no element uses has no mass in a simulation (a run refuses the mesh).
    std::vector<char> used(static_cast<std::size_t>(mesh.vertices.rows()), 0);
    auto mark = [&](const auto& cells) {
      for (Index c = 0; c < cells.rows(); ++c)
        for (Index k = 0; k < cells.cols(); ++k) used[static_cast<std::size_t>(cells(c, k))] = 1;
    };
    mark(mesh.tetrahedra);
    mark(mesh.triangles);
    mark(mesh.edges);
    std::vector<Index> unused;
    for (std::size_t v = 0; v < used.size(); ++v)
      if (!used[v]) unused.push_back(static_cast<Index>(v));
    j["unused_vertices"] = unused.size();
    if (!unused.empty())
      problems.push_back(fmt::format("{} vertices used by no element (first: {}); a simulation needs every node in an element",
                                     unused.size(), unused.front()));
  }
  if (mesh.tetrahedra.rows() > 0) {
    const TetrahedronReport tets = check_tetrahedra(mesh);
    j["volume"] = tets.total_volume;
    std::vector<Index> histogram(10, 0);
    for (Index t = 0; t < tets.qualities.size(); ++t)
      ++histogram[static_cast<std::size_t>(std::clamp(static_cast<int>(tets.qualities(t) * 10.0), 0, 9))];
    j["quality"] = {{"measure", "mean ratio (1 = regular tetrahedron)"},
                    {"min", tets.qualities.minCoeff()},
                    {"mean", tets.qualities.mean()},
                    {"histogram_bins", "[0,0.1) [0.1,0.2) ... [0.9,1]"},
                    {"histogram", histogram}};
    j["inverted_tetrahedra"] = tets.inverted.size();
    j["degenerate_tetrahedra"] = tets.degenerate.size();
    auto list = [](const std::vector<Index>& ids) {
      std::string s;
      for (std::size_t k = 0; k < std::min<std::size_t>(ids.size(), 5); ++k) s += (k ? ", " : "") + std::to_string(ids[k]);
      return s + (ids.size() > 5 ? ", ..." : "");
    };
    if (!tets.inverted.empty()) problems.push_back(fmt::format("{} inverted tetrahedra (first: {})", tets.inverted.size(), list(tets.inverted)));
    if (!tets.degenerate.empty()) problems.push_back(fmt::format("{} degenerate tetrahedra (first: {})", tets.degenerate.size(), list(tets.degenerate)));
    const Index components = tetrahedron_components(mesh);
    j["tetrahedron_components"] = components;
    if (components > 1) problems.push_back(fmt::format("the tetrahedra form {} separate components", components));
  }
  if (mesh.triangles.rows() > 0) {
    const SurfaceReport s = check_surface(mesh.vertices, mesh.triangles);
    j["surface"] = {{"closed", s.closed()},
                    {"consistently_oriented", s.consistently_oriented()},
                    {"boundary_edges", s.boundary_edges},
                    {"non_manifold_edges", s.non_manifold_edges},
                    {"inconsistent_edges", s.inconsistent_edges},
                    {"components", s.components},
                    {"signed_volume", s.signed_volume}};
    if (mesh.tetrahedra.rows() == 0 && s.closed()) j["volume"] = s.signed_volume;
    if (s.boundary_edges > 0) problems.push_back(fmt::format("open surface: {} boundary edges", s.boundary_edges));
    if (s.non_manifold_edges > 0) problems.push_back(fmt::format("non-manifold surface: {} edges with 3+ triangles", s.non_manifold_edges));
    if (s.inconsistent_edges > 0) problems.push_back(fmt::format("inconsistently oriented surface: {} edges", s.inconsistent_edges));
    if (s.components > 1) problems.push_back(fmt::format("the triangles form {} components", s.components));
    if (s.closed() && s.consistently_oriented() && s.signed_volume < 0) problems.push_back("closed surface with inward normals (negative volume)");
  }
  j["problems"] = problems;
  return j;
}

void print_info(const nlohmann::json& j) {
  std::cout << fmt::format("{}: {}\n", j["file"].get<std::string>(), j["format"].get<std::string>());
  const auto& c = j["counts"];
  std::cout << fmt::format("  vertices {}, tetrahedra {}, triangles {}, edges {}\n", c["vertices"].get<Index>(),
                           c["tetrahedra"].get<Index>(), c["triangles"].get<Index>(), c["edges"].get<Index>());
  if (j.contains("skipped"))
    for (const auto& [kind, n] : j["skipped"].items()) std::cout << fmt::format("  skipped {} x {}\n", n.get<Index>(), kind);
  for (const auto& r : j["regions"])
    std::cout << fmt::format("  region {}: {} tetrahedra, {} triangles, {} edges\n", r["region"].get<int>(),
                             r["tetrahedra"].get<Index>(), r["triangles"].get<Index>(), r["edges"].get<Index>());
  if (j.contains("bounding_box")) {
    const auto& b = j["bounding_box"];
    std::cout << fmt::format("  bounding box [{:.6g}, {:.6g}] x [{:.6g}, {:.6g}] x [{:.6g}, {:.6g}] (file units)\n",
                             b["min"][0].get<double>(), b["max"][0].get<double>(), b["min"][1].get<double>(),
                             b["max"][1].get<double>(), b["min"][2].get<double>(), b["max"][2].get<double>());
  }
  if (j.contains("volume")) std::cout << fmt::format("  volume {:.6g} (file units cubed)\n", j["volume"].get<double>());
  if (j.contains("quality")) {
    const auto& q = j["quality"];
    std::cout << fmt::format("  tetrahedron quality (mean ratio): min {:.3f}, mean {:.3f}\n", q["min"].get<double>(), q["mean"].get<double>());
    const auto h = q["histogram"].get<std::vector<Index>>();
    for (std::size_t k = 0; k < h.size(); ++k)
      std::cout << fmt::format("    [{:.1f}, {:.1f}{} {}\n", 0.1 * k, 0.1 * (k + 1), k + 1 == h.size() ? "]" : ")", h[k]);
  }
  if (j.contains("surface")) {
    const auto& s = j["surface"];
    std::cout << fmt::format("  surface: {}, {}, {} components, enclosed volume {:.6g}\n",
                             s["closed"].get<bool>() ? "closed" : "open",
                             s["consistently_oriented"].get<bool>() ? "consistently oriented" : "inconsistently oriented",
                             s["components"].get<Index>(), s["signed_volume"].get<double>());
  }
  const auto problems = j["problems"].get<std::vector<std::string>>();
  if (problems.empty()) std::cout << "  no problems found\n";
  for (const auto& p : problems) std::cout << "  problem: " << p << '\n';
}

/// make_tetrahedral_mesh with SIGINT, SIGTERM and SIGHUP turned into its stop request, printing
/// each gmsh run as it ends (a search takes minutes on a large surface).
Mesh make_tetrahedral_mesh_interruptibly(const Mesh& surface, host::TetMeshOptions options, host::TetMeshReport& report,
                                         const std::string& unit) {
  const StopOnSignals signals;
  options.stop = StopOnSignals::flag();
  options.on_run = [&unit](const host::GmshRun& run, int k) {
    if (run.ok)
      std::cout << fmt::format("  gmsh run {}, size {:.6g} {}: {} vertices, {} tetrahedra", k + 1, run.mesh_size, unit,
                               run.vertices, run.tetrahedra)
                << std::endl;
    else
      std::cout << fmt::format("  gmsh run {}, size {:.6g} {}: failed: {}", k + 1, run.mesh_size, unit, run.error) << std::endl;
  };
  return host::make_tetrahedral_mesh(surface, options, &report);
}

Vec3 parse_vec3(const std::vector<double>& v, const char* option) {
  if (v.size() != 3) throw InputError(option, fmt::format("expected three numbers x,y,z, got {}", v.size()));
  return {v[0], v[1], v[2]};
}

void check_unit(const std::string& unit) {
  if (unit != "m" && unit != "cm" && unit != "mm") throw InputError("--unit", "expected m, cm or mm, got '" + unit + "'");
}

void print_make_report(const host::TetMeshReport& r, const Mesh& mesh, Index target, const std::string& unit) {
  for (const auto& line : r.cleaning.log) std::cout << "  cleaning: " << line << '\n';
  std::cout << fmt::format("  result: size {:.6g} {}, {} vertices (target {}, {:+.1f} %), {} tetrahedra, {} boundary triangles{}\n",
                           r.mesh_size, unit, mesh.vertices.rows(), target,
                           100.0 * (static_cast<double>(mesh.vertices.rows()) - static_cast<double>(target)) / static_cast<double>(target),
                           mesh.tetrahedra.rows(), mesh.triangles.rows(),
                           r.reoriented > 0 ? fmt::format(", {} tetrahedra re-oriented", r.reoriented) : "");
  if (!r.within_tolerance) std::cerr << "isoneedle: warning: the vertex count is outside the tolerance; the closest mesh was written\n";
}

}  // namespace

void add_mesh_commands(CLI::App& app) {
  CLI::App* mesh = app.add_subcommand("mesh", "Inspect, generate and convert meshes (files are unitless; scenarios declare the unit)");
  mesh->require_subcommand(1);

  // --- info ---
  auto* info = mesh->add_subcommand("info", "Counts, bounding box, volume, element quality and problems of a mesh file");
  auto info_file = std::make_shared<std::string>();
  auto info_json = std::make_shared<bool>(false);
  info->add_option("FILE", *info_file, "mesh file (.msh, .vtk, .vtu, .obj, .stl)")->required();
  info->add_flag("--json", *info_json, "print JSON instead of text");
  info->callback([info_file, info_json] {
    const nlohmann::json j = mesh_info(*info_file);
    if (*info_json)
      std::cout << j.dump(2) << '\n';
    else
      print_info(j);
  });

  // --- make ---
  struct MakeArgs {
    std::string input, out, unit = "mm";
    Index vertices = 0;
    bool binary = false;
    host::TetMeshOptions options;
  };
  auto make_args = std::make_shared<MakeArgs>();
  auto* make = mesh->add_subcommand("make", "Tetrahedral mesh of about N vertices inside a closed surface, by running gmsh");
  make->add_option("INPUT", make_args->input, "closed triangle surface (.vtk, .vtu, .obj, .stl, .msh)")->required();
  make->add_option("--vertices,-n", make_args->vertices, "target vertex count N")->required();
  make->add_option("--out,-o", make_args->out, "output mesh (.msh = MSH 2.2, .vtk = legacy VTK, .vtu = VTK XML)")->required();
  make->add_option("--unit", make_args->unit, "unit of the input coordinates, for the report only (m, cm, mm); the output keeps them");
  make->add_option("--seed", make_args->options.seed, "gmsh Mesh.RandomSeed (0 = gmsh's default)");
  make->add_option("--tolerance", make_args->options.tolerance, "relative tolerance on the vertex count, in (0, 1) (default 0.05)");
  make->add_option("--max-runs", make_args->options.max_runs, "gmsh runs at most, 1 to 100 (default 14)");
  make->add_option("--feature-angle", make_args->options.feature_angle_deg, "gmsh ClassifySurfaces angle in degrees, 0 to 180 (default 90)");
  make->add_option("--initial-size", make_args->options.initial_size, "first mesh size tried, file units, > 0 (default (2V/N)^(1/3))");
  make->add_option("--gmsh", make_args->options.gmsh, "gmsh executable (default: gmsh on PATH)");
  make->add_option("--run-timeout", make_args->options.run_timeout_s, "seconds per gmsh run, >= 1 (default 600); a run killed for it ends the search");
  make->add_flag("--binary", make_args->binary, "write MSH 2.2 binary instead of ASCII");
  make->add_flag("--keep-temp", make_args->options.keep_temporary, "keep gmsh's work directory (surface.stl, .geo, logs)");
  make->callback([make_args] {
    check_unit(make_args->unit);
    if (make_args->vertices < 10) throw InputError("--vertices", "expected at least 10 vertices");
    make_args->options.target_vertices = make_args->vertices;
    host::check_tet_mesh_options(make_args->options);  // before reading the surface
    host::check_mesh_output(make_args->out, "--out");  // before meshing
    const Mesh surface = host::read_mesh(make_args->input);
    host::TetMeshReport report;
    const Mesh result = make_tetrahedral_mesh_interruptibly(surface, make_args->options, report, make_args->unit);
    host::write_mesh(make_args->out, result, make_args->binary);
    std::cout << fmt::format("{} -> {}\n", make_args->input, make_args->out);
    print_make_report(report, result, make_args->vertices, make_args->unit);
    if (make_args->options.keep_temporary) std::cout << "  gmsh files kept in " << report.work_dir.string() << '\n';
  });

  // --- box ---
  struct BoxArgs {
    std::vector<double> lo, hi;
    std::string out, unit = "mm";
    Index vertices = 0;
    bool binary = false;
    host::TetMeshOptions options;
  };
  auto box_args = std::make_shared<BoxArgs>();
  auto* box = mesh->add_subcommand("box", "Tetrahedral mesh of about N vertices of the box [lo, hi], by running gmsh");
  box->add_option("--lo", box_args->lo, "corner x,y,z")->required()->delimiter(',');
  box->add_option("--hi", box_args->hi, "opposite corner x,y,z")->required()->delimiter(',');
  box->add_option("--vertices,-n", box_args->vertices, "target vertex count N")->required();
  box->add_option("--out,-o", box_args->out, "output mesh (.msh or .vtk)")->required();
  box->add_option("--unit", box_args->unit, "unit of lo/hi, for the report only");
  box->add_option("--seed", box_args->options.seed, "gmsh Mesh.RandomSeed");
  box->add_option("--tolerance", box_args->options.tolerance, "relative tolerance on the vertex count, in (0, 1) (default 0.05)");
  box->add_option("--gmsh", box_args->options.gmsh, "gmsh executable (default: gmsh on PATH)");
  box->add_flag("--binary", box_args->binary, "write MSH 2.2 binary");
  box->add_flag("--keep-temp", box_args->options.keep_temporary, "keep gmsh's work directory (surface.stl, .geo, logs)");
  box->callback([box_args] {
    check_unit(box_args->unit);
    if (box_args->vertices < 10) throw InputError("--vertices", "expected at least 10 vertices");
    box_args->options.target_vertices = box_args->vertices;
    // A box's faces meet at exactly 90 degrees: below that angle its edges stay sharp and its faces
    // planar (at the organ surfaces' default of 90 they would be rounded off).
    box_args->options.feature_angle_deg = 40.0;
    host::check_tet_mesh_options(box_args->options);
    host::check_mesh_output(box_args->out, "--out");
    const Mesh surface = host::box_surface(parse_vec3(box_args->lo, "--lo"), parse_vec3(box_args->hi, "--hi"));
    host::TetMeshReport report;
    const Mesh result = make_tetrahedral_mesh_interruptibly(surface, box_args->options, report, box_args->unit);
    host::write_mesh(box_args->out, result, box_args->binary);
    std::cout << fmt::format("box -> {}\n", box_args->out);
    print_make_report(report, result, box_args->vertices, box_args->unit);
    if (box_args->options.keep_temporary) std::cout << "  gmsh files kept in " << report.work_dir.string() << '\n';
  });

  // --- skin ---
  struct SkinArgs {
    std::string organ, out;
    std::vector<double> side{0.0, 1.0, 0.0};
    bool binary = false;
    host::SkinPatchOptions options;
  };
  auto skin_args = std::make_shared<SkinArgs>();
  auto* skin = mesh->add_subcommand("skin", "Triangulated skin patch draped over one side of an organ surface");
  skin->add_option("ORGAN", skin_args->organ, "organ surface or volume mesh (its triangles are used)")->required();
  skin->add_option("--out,-o", skin_args->out, "output surface (.msh, .vtk or .stl)")->required();
  skin->add_option("--side", skin_args->side, "outward direction x,y,z of the insertion side (default 0,1,0)")->delimiter(',');
  skin->add_option("--cells-u", skin_args->options.cells_u, "grid cells along the organ's longer in-plane extent, 1 to 1000 (default 34)");
  skin->add_option("--cells-v", skin_args->options.cells_v, "grid cells along the shorter, 1 to 1000 (default 27; triangles = 2 u v)");
  skin->add_option("--offset", skin_args->options.offset, "clearance above the organ, file units, finite, >= 0 (default 10)");
  skin->add_option("--margin", skin_args->options.margin, "extension beyond the organ's silhouette, file units, finite, >= 0 (default 10)");
  skin->add_option("--smoothing", skin_args->options.smoothing, "smoothing sweeps of the height field, 0 to 1000 (default 20)");
  skin->add_flag("--binary", skin_args->binary, "write MSH 2.2 binary");
  skin->callback([skin_args] {
    skin_args->options.side = parse_vec3(skin_args->side, "--side");
    host::check_skin_patch_options(skin_args->options);  // before reading the organ
    host::check_mesh_output(skin_args->out, "--out");
    Mesh organ = host::read_mesh(skin_args->organ);
    organ.edges.resize(0, 2);
    organ.edge_regions.clear();
    const Mesh patch = host::make_skin_patch(organ, skin_args->options);
    host::write_mesh(skin_args->out, patch, skin_args->binary);
    std::cout << fmt::format("{} -> {}: {} vertices, {} triangles\n", skin_args->organ, skin_args->out,
                             patch.vertices.rows(), patch.triangles.rows());
  });

  // --- convert ---
  struct ConvertArgs {
    std::string input, out, out_option;
    bool binary = false;
  };
  auto convert_args = std::make_shared<ConvertArgs>();
  auto* convert = mesh->add_subcommand("convert", "Convert a mesh between formats (coordinates unchanged)");
  convert->add_option("INPUT", convert_args->input, "mesh file (.msh, .vtk, .vtu, .obj, .stl)")->required();
  convert->add_option("OUTPUT", convert_args->out, "output (.msh, .vtk, .vtu or .stl), or give it with --out");
  convert->add_option("--out,-o", convert_args->out_option, "output (.msh, .vtk, .vtu or .stl), as every mesh command takes it");
  convert->add_flag("--binary", convert_args->binary, "write MSH 2.2 binary");
  convert->callback([convert_args] {
    if (convert_args->out.empty() == convert_args->out_option.empty())
      throw InputError("OUTPUT", "expected the output once: as the second argument or with --out/-o");
    const char* option = convert_args->out.empty() ? "--out" : "OUTPUT";
    if (convert_args->out.empty()) convert_args->out = convert_args->out_option;
    host::check_mesh_output(convert_args->out, option);
    const Mesh m = host::read_mesh(convert_args->input);
    host::write_mesh(convert_args->out, m, convert_args->binary);
    std::cout << fmt::format("{} -> {}: {} vertices, {} tetrahedra, {} triangles, {} edges\n", convert_args->input,
                             convert_args->out, m.vertices.rows(), m.tetrahedra.rows(), m.triangles.rows(), m.edges.rows());
  });
}

}  // namespace isoneedle::cli
