// The scenario's schema (docs/scenario.md): which fields each section has, their types, units,
// ranges and defaults, and the checks across fields. The generic validation (parsing, types,
// ranges, unknown keys) is json_reader.hpp's.
#include "isoneedle/host/scenario.hpp"

#include <fmt/format.h>

#include <cmath>
#include <limits>
#include <numbers>
#include <set>
#include <algorithm>
#include <charconv>
#include <string_view>
#include <unordered_map>

#include "input_file.hpp"
#include "isoneedle/core/error.hpp"
#include "json_reader.hpp"

namespace isoneedle::host {
namespace {

using json_input::child;
using json_input::describe;
using json_input::Json;
using json_input::number_text;
using json_input::parse_json;
using json_input::Range;
using json_input::Reader;
using json_input::Section;

// ---------------------------------------------------------------------------------------------
// Sections.

constexpr std::string_view k_elastic_unit = "Pa";
constexpr std::string_view k_density_unit = "kg/m^3";

// Plausible ranges of the physical fields (docs/scenario.md "Physical ranges"): a value
// outside is a typo or a unit mistake (1e300 Pa, an amplitude in mm given as m), refused with the
// field path instead of a run that "completes" with the tip kilometres away.
const Range k_tissue_modulus{0.0, 1e10, true, false};   // soft tissue 1e2 … 1e6 Pa, bone 2e10 excluded
const Range k_needle_modulus{0.0, 1e13, true, false};   // polymers 1e9, steel 2e11 Pa
const Range k_density{0.0, 1e5, true, false};           // water 1e3, tungsten 1.9e4 kg/m³
const Range k_length{0.0, 10.0, true, false};           // m: no scene is larger than a room
constexpr double k_max_amplitude = 0.2;                 // m per axis: the liver moves 1 … 3 cm
const Range k_period{0.0, 3600.0, true, false};         // s
constexpr double k_max_gravity = 1000.0;                // m/s² per axis: 100 g
const Range k_speed{0.0, 10.0, true, false};            // m/s
const Range k_angular_speed{0.0, 100.0, true, false};   // rad/s
const Range k_force{0.0, 1e4, true, false};             // N

/// Fails at `path` unless every component of `v` is within ±max.
void check_components(const Reader& r, const std::string& path, const Vec3& v, double max, std::string_view unit) {
  for (int a = 0; a < 3; ++a)
    if (!(std::abs(v[a]) <= max))
      r.fail(path, fmt::format("expected every component within ±{} {} (a plausible value), got {} on {}", number_text(max), unit,
                               number_text(v[a]), "xyz"[a]));
}

Quat rotation_from_degrees(const Vec3& degrees) {
  const Vec3 r = degrees * (std::acos(-1.0) / 180.0);
  // Applied x, then y, then z: R = Rz Ry Rx.
  Quat q = Quat(Eigen::AngleAxisd(r.z(), Vec3::UnitZ())) * Quat(Eigen::AngleAxisd(r.y(), Vec3::UnitY())) *
           Quat(Eigen::AngleAxisd(r.x(), Vec3::UnitX()));
  q.normalize();
  return q;
}

MeshPlacement read_mesh(const Reader& r, const Json& j, const std::string& path) {
  const Section s(r, j, path, {"file", "unit", "scale", "rotation_deg", "quaternion_wxyz", "translation"});
  MeshPlacement mesh;

  const std::string file = r.string(s.required("file", "a mesh file path, relative to the scenario file"), s.path("file"));
  std::filesystem::path resolved(file);
  if (resolved.is_relative()) resolved = r.base_dir() / resolved;
  resolved = std::filesystem::absolute(resolved).lexically_normal();
  std::error_code ec;
  const std::filesystem::file_status status = std::filesystem::status(resolved, ec);
  if (status.type() == std::filesystem::file_type::not_found) r.fail(s.path("file"), "mesh file not found: " + resolved.string());
  if (ec) r.fail(s.path("file"), "cannot access the mesh file " + resolved.string() + ": " + ec.message());
  if (status.type() != std::filesystem::file_type::regular)
    r.fail(s.path("file"), "mesh file is not a regular file (" + detail::describe_file_type(status.type()) + "): " + resolved.string());
  mesh.file = resolved;

  const std::string unit = r.string(s.required("unit", "one of m, cm, mm"), s.path("unit"), false);
  if (unit == "m") mesh.unit = 1.0;
  else if (unit == "cm") mesh.unit = 0.01;
  else if (unit == "mm") mesh.unit = 0.001;
  else r.fail(s.path("unit"), "expected one of m, cm, mm, got \"" + unit + "\"");

  s.number("scale", mesh.scale, Range::greater(0.0));
  if (s.has("rotation_deg") && s.has("quaternion_wxyz"))
    r.fail(s.path("quaternion_wxyz"), "expected at most one of rotation_deg, quaternion_wxyz");
  if (s.has("rotation_deg")) mesh.rotation = rotation_from_degrees(r.vec3(s.at("rotation_deg"), s.path("rotation_deg"), "deg"));
  if (s.has("quaternion_wxyz")) {
    const Json& q = s.at("quaternion_wxyz");
    const std::string qpath = s.path("quaternion_wxyz");
    if (!q.is_array() || q.size() != 4)
      r.fail(qpath, "expected an array of 4 numbers [w, x, y, z], got " +
                        (q.is_array() ? "an array of " + std::to_string(q.size()) : describe(q)));
    double c[4];
    for (std::size_t i = 0; i < 4; ++i) c[i] = r.number(q[i], child(qpath, i));
    const Quat quat(c[0], c[1], c[2], c[3]);
    const double norm = quat.norm();
    if (!(std::abs(norm - 1.0) <= 1e-6))
      r.fail(qpath, fmt::format("expected a unit quaternion (|q| = 1 within 1e-6), got |q| = {}; it is not normalised "
                                "silently: normalise it in the file",
                                number_text(norm)));
    mesh.rotation = quat;
  }
  s.vec3("translation", mesh.translation, "m");
  return mesh;
}

NodeSelector read_selector(const Reader& r, const Json& j, const std::string& path) {
  const Section s(r, j, path, {"box", "region", "nodes"});
  const int kinds = int(s.has("box")) + int(s.has("region")) + int(s.has("nodes"));
  if (kinds != 1)
    r.fail(path, fmt::format("expected exactly one of box, region, nodes, got {}", kinds));
  NodeSelector selector;
  if (s.has("box")) {
    const Section box(r, s.at("box"), s.path("box"), {"min", "max"});
    selector.kind = NodeSelector::Kind::box;
    selector.box_min = r.vec3(box.required("min", "an array of 3 numbers (m)"), box.path("min"), "m");
    selector.box_max = r.vec3(box.required("max", "an array of 3 numbers (m)"), box.path("max"), "m");
    for (int a = 0; a < 3; ++a)
      if (!(selector.box_min[a] < selector.box_max[a]))
        r.fail(box.path(), fmt::format("box min must be < max on every axis (axis {}: min {} >= max {})", "xyz"[a],
                                       number_text(selector.box_min[a]), number_text(selector.box_max[a])));
  } else if (s.has("region")) {
    selector.kind = NodeSelector::Kind::region;
    selector.region = static_cast<int>(r.integer(s.at("region"), s.path("region"), 0, std::numeric_limits<int>::max()));
  } else {
    selector.kind = NodeSelector::Kind::nodes;
    const Json& nodes = s.at("nodes");
    if (!nodes.is_array() || nodes.empty())
      r.fail(s.path("nodes"), "expected a non-empty array of 0-based node indices, got " +
                                  (nodes.is_array() ? std::string("an empty array") : describe(nodes)));
    std::set<long long> seen;
    for (std::size_t i = 0; i < nodes.size(); ++i) {
      const long long v = r.integer(nodes[i], child(s.path("nodes"), i), 0, std::numeric_limits<int>::max());
      if (!seen.insert(v).second) r.fail(child(s.path("nodes"), i), fmt::format("duplicate node index {}", v));
      selector.nodes.push_back(static_cast<Index>(v));
    }
  }
  return selector;
}

Respiration read_respiration(const Reader& r, const Json& j, const std::string& path) {
  const Section s(r, j, path, {"nodes", "amplitude", "period", "phase"});
  Respiration resp;
  resp.nodes = read_selector(r, s.required("nodes", "a selector: {\"box\"|\"region\"|\"nodes\": ...}"), s.path("nodes"));
  resp.amplitude = r.vec3(s.required("amplitude", "an array of 3 numbers (m)"), s.path("amplitude"), "m");
  check_components(r, s.path("amplitude"), resp.amplitude, k_max_amplitude, "m");
  s.number("period", resp.period, k_period, "s");
  s.number("phase", resp.phase, Range::any(), "rad");
  return resp;
}

TissueSpec read_tissue(const Reader& r, const Json& j, const std::string& path) {
  const Section s(r, j, path, {"name", "mesh", "material", "fixed", "respiration"});
  TissueSpec tissue;
  tissue.name = r.string(s.required("name", "a non-empty string"), s.path("name"));
  tissue.mesh = read_mesh(r, s.required("mesh", "an object {file, unit, ...}"), s.path("mesh"));
  if (s.has("material")) {
    const Section m(r, s.at("material"), s.path("material"), {"young_modulus", "poisson_ratio", "density"});
    m.number("young_modulus", tissue.material.young_modulus, k_tissue_modulus, k_elastic_unit);
    m.number("poisson_ratio", tissue.material.poisson_ratio, Range::open(-1.0, 0.5));
    m.number("density", tissue.material.density, k_density, k_density_unit);
  }
  validate(tissue.material, r.where(s.path("material")));
  if (s.has("fixed")) tissue.fixed = read_selector(r, s.at("fixed"), s.path("fixed"));
  if (s.has("respiration")) tissue.respiration = read_respiration(r, s.at("respiration"), s.path("respiration"));
  return tissue;
}

SkinSpec read_skin(const Reader& r, const Json& j, const std::string& path) {
  const Section s(r, j, path, {"mesh", "material", "fixed", "puncture_force"});
  SkinSpec skin;
  if (s.has("puncture_force")) {
    double force = 0;
    s.number("puncture_force", force, k_force, "N");
    skin.puncture_force = force;
  }
  skin.mesh = read_mesh(r, s.required("mesh", "an object {file, unit, ...}"), s.path("mesh"));
  if (s.has("material")) {
    const Section m(r, s.at("material"), s.path("material"), {"young_modulus", "poisson_ratio", "thickness", "density"});
    m.number("young_modulus", skin.material.young_modulus, k_tissue_modulus, k_elastic_unit);
    m.number("poisson_ratio", skin.material.poisson_ratio, Range::open(-1.0, 0.5));
    m.number("thickness", skin.material.thickness, k_length, "m");
    m.number("density", skin.material.density, k_density, k_density_unit);
  }
  validate(skin.material, r.where(s.path("material")));
  if (s.has("fixed")) skin.fixed = read_selector(r, s.at("fixed"), s.path("fixed"));
  return skin;
}

NeedleSpec read_needle(const Reader& r, const Json& j, const std::string& path) {
  const Section s(r, j, path,
                  {"length", "edges", "young_modulus", "poisson_ratio", "radius", "density", "base", "direction"});
  NeedleSpec needle;
  NeedleParameters& p = needle.parameters;
  s.number("length", p.length, k_length, "m");
  s.integer("edges", p.edges, 1, 100000);
  s.number("young_modulus", p.section.young_modulus, k_needle_modulus, k_elastic_unit);
  s.number("poisson_ratio", p.section.poisson_ratio, Range::open(-1.0, 0.5));
  s.number("radius", p.section.radius, Range::greater(0.0), "m");
  s.number("density", p.section.density, k_density, k_density_unit);
  if (s.has("radius") || s.has("length"))
    if (!(p.section.radius < 0.5 * p.length))
      r.fail(s.path("radius"), fmt::format("expected a radius < length / 2 ({} m), got {}", number_text(0.5 * p.length),
                                           number_text(p.section.radius)));
  validate(p, r.where(path));
  s.vec3("base", needle.base, "m");
  if (s.has("direction")) {
    const Vec3 d = r.vec3(s.at("direction"), s.path("direction"));
    const double n = d.norm();
    if (!(n > 1e-12) || !std::isfinite(n)) r.fail(s.path("direction"), "expected a non-zero direction vector");
    needle.direction = d / n;
  }
  return needle;
}

RobotSpec read_robot(const Reader& r, const Json& j, const std::string& path) {
  const Section s(r, j, path,
                  {"max_linear_speed", "max_angular_speed", "insertion_speed", "start_time", "insertion_depth"});
  RobotSpec robot;
  s.number("max_linear_speed", robot.max_linear_speed, k_speed, "m/s");
  s.number("max_angular_speed", robot.max_angular_speed, k_angular_speed, "rad/s");
  s.number("insertion_speed", robot.insertion_speed, Range{0.0, 10.0, false, false}, "m/s");
  s.number("start_time", robot.start_time, Range::at_least(0.0), "s");
  s.number("insertion_depth", robot.insertion_depth, Range{0.0, 10.0, false, false}, "m");
  if (robot.insertion_speed > robot.max_linear_speed)
    r.fail(child(path, "insertion_speed"),
           fmt::format("expected an insertion speed <= max_linear_speed ({} m/s), got {}",
                       number_text(robot.max_linear_speed), number_text(robot.insertion_speed)));
  return robot;
}

InteractionSpec read_interaction(const Reader& r, const Json& j, const std::string& path) {
  const Section s(r, j, path, {"constraint_spacing", "coupling_offset", "puncture_force", "friction", "contact_distance"});
  InteractionSpec interaction;
  s.number("constraint_spacing", interaction.constraint_spacing, k_length, "m");
  if (s.has("coupling_offset")) {
    double offset = 0;
    s.number("coupling_offset", offset, Range::closed(0.0, interaction.constraint_spacing), "m");
    interaction.coupling_offset = offset;
  }
  s.number("puncture_force", interaction.puncture_force, Range{0.0, 1e4, false, false}, "N");
  s.number("friction", interaction.friction, Range::at_least(0.0));
  s.number("contact_distance", interaction.contact_distance, k_length, "m");
  return interaction;
}

TrajectorySpec read_trajectory(const Reader& r, const Json& j, const std::string& path) {
  const Section s(r, j, path, {"points", "target_speed", "target_tissue"});
  TrajectorySpec trajectory;
  const Json& points = s.required("points", "an array of at least 2 points [x, y, z] (m)");
  if (!points.is_array()) r.fail(s.path("points"), "expected an array of points [x, y, z] (m), got " + describe(points));
  if (points.size() < 2)
    r.fail(s.path("points"), fmt::format("trajectory needs at least 2 points, got {}", points.size()));
  for (std::size_t i = 0; i < points.size(); ++i) {
    const Vec3 p = r.vec3(points[i], child(s.path("points"), i), "m");
    if (!trajectory.points.empty() && (p - trajectory.points.back()).norm() <= 1e-12)
      r.fail(child(s.path("points"), i), "coincides with the previous point (zero-length segment has no tangent)");
    trajectory.points.push_back(p);
  }
  s.number("target_speed", trajectory.target_speed, Range{0.0, 10.0, false, false}, "m/s");
  s.string("target_tissue", trajectory.target_tissue, false);
  return trajectory;
}

ConstraintSolverSpec read_solver(const Reader& r, const Json& j, const std::string& path) {
  const Section s(r, j, path, {"max_iterations", "tolerance", "time_limit_ms"});
  ConstraintSolverSpec solver;
  s.integer("max_iterations", solver.max_iterations, 1);
  s.number("tolerance", solver.tolerance, Range::greater(0.0));
  s.number("time_limit_ms", solver.time_limit_ms, Range::greater(0.0), "ms");
  return solver;
}

ImagingSpec read_imaging(const Reader& r, const Json& j, const std::string& path) {
  const Section s(r, j, path, {"rate", "latency", "noise", "seed"});
  ImagingSpec imaging;
  imaging.rate = r.number(s.required("rate", "frames per second (Hz), in (0, 1000]"), s.path("rate"), Range{0.0, 1000.0, true, false}, "Hz");
  s.number("latency", imaging.latency, Range::closed(0.0, 2.0), "s");
  s.number("noise", imaging.noise, Range::closed(0.0, 0.01), "m");
  if (s.has("seed"))
    imaging.seed = static_cast<std::uint64_t>(r.integer(s.at("seed"), s.path("seed"), 0, std::numeric_limits<long long>::max()));
  return imaging;
}

ControllerModel read_controller_model(const Reader& r, const Json& j, const std::string& path) {
  const Section s(r, j, path, {"stiffness_scale", "entry_offset", "respiration_scale", "respiration_phase", "imaging"});
  ControllerModel model;
  s.number("stiffness_scale", model.stiffness_scale, Range::closed(0.1, 10.0));
  s.vec3("entry_offset", model.entry_offset, "m");
  check_components(r, s.path("entry_offset"), model.entry_offset, 0.05, "m");
  s.number("respiration_scale", model.respiration_scale, Range::closed(0.0, 2.0));
  s.number("respiration_phase", model.respiration_phase, Range::closed(-2.0 * std::numbers::pi, 2.0 * std::numbers::pi), "rad");
  if (s.has("imaging")) model.imaging = read_imaging(r, s.at("imaging"), s.path("imaging"));
  return model;
}

ControlSpec read_control(const Reader& r, const Json& j, const std::string& path, ControllerModel& model) {
  const Section s(r, j, path, {"method", "objectives", "virtual", "priority", "damping", "perturbation", "objective_weights",
                               "latency_steps", "gain", "predictor", "model"});
  ControlSpec control;
  if (s.has("model")) model = read_controller_model(r, s.at("model"), s.path("model"));
  s.integer("latency_steps", control.latency_steps, 0, max_latency_steps);
  s.number("gain", control.gain, Range{0.0, 1.0, true, false});
  s.boolean("predictor", control.predictor);
  if (s.has("method")) control.method = control_method_from_string(r.string(s.at("method"), s.path("method")), r.where(s.path("method")));
  if (s.has("objectives")) {
    const Section o(r, s.at("objectives"), s.path("objectives"), {"position", "tip_angle", "base_angle", "rcm", "signed_angles"});
    o.boolean("position", control.objectives.position);
    o.boolean("tip_angle", control.objectives.tip_angle);
    o.boolean("base_angle", control.objectives.base_angle);
    o.boolean("rcm", control.objectives.rcm);
    o.boolean("signed_angles", control.objectives.signed_angles);  // smooth angle rows (docs/inverse_control.md §1)
    if (objective_count(control.objectives) == 0) r.fail(s.path("objectives"), "expected at least one active objective");
  }
  if (s.has("virtual")) {
    const Section v(r, s.at("virtual"), s.path("virtual"), {"signed_angles", "objective_subset"});
    if (v.has("signed_angles"))
      r.fail(v.path("signed_angles"), "the angle convention is control.objectives.signed_angles, one setting for every "
                                      "method (so that iso and virtual are compared on the same angles): move it there");
    if (v.has("objective_subset")) {
      const std::string subset = r.string(v.at("objective_subset"), v.path("objective_subset"));
      if (subset == "all") control.virtual_method.objective_subset = ObjectiveSubset::all;
      else if (subset == "tip_location") control.virtual_method.objective_subset = ObjectiveSubset::tip_location;
      else r.fail(v.path("objective_subset"), "unknown objective subset '" + subset + "'; expected one of all, tip_location");
    }
  }
  if (s.has("priority")) {
    // [["position", "rcm"], ["tip_angle", "base_angle"]]: levels of objective groups, highest first;
    // every active group exactly once.
    const Json& levels = s.at("priority");
    const std::string where = s.path("priority");
    if (!levels.is_array() || levels.empty())
      r.fail(where, "expected an array of levels, each an array of objective groups (position, tip_angle, base_angle, rcm)");
    const std::pair<const char*, ObjectiveGroup> names[] = {{"position", ObjectiveGroup::position},
                                                            {"tip_angle", ObjectiveGroup::tip_angle},
                                                            {"base_angle", ObjectiveGroup::base_angle},
                                                            {"rcm", ObjectiveGroup::rcm}};
    for (std::size_t level = 0; level < levels.size(); ++level) {
      const Json& groups = levels[level];
      if (!groups.is_array() || groups.empty()) r.fail(child(where, level), "expected a non-empty array of objective groups");
      for (std::size_t k = 0; k < groups.size(); ++k) {
        const std::string name = r.string(groups[k], child(child(where, level), k));
        const auto it = std::find_if(std::begin(names), std::end(names), [&](const auto& n) { return name == n.first; });
        if (it == std::end(names))
          r.fail(child(child(where, level), k), "unknown objective group '" + name + "'; expected one of position, tip_angle, base_angle, rcm");
        for (const auto& [g, l] : control.priority)
          if (g == it->second) r.fail(child(child(where, level), k), "objective group '" + name + "' is listed twice");
        control.priority.emplace_back(it->second, static_cast<int>(level));
      }
    }
    const ObjectiveSet& o = control.objectives;
    for (const auto& named : names) {
      const ObjectiveGroup group = named.second;
      const bool active = group == ObjectiveGroup::position ? o.position : group == ObjectiveGroup::tip_angle ? o.tip_angle
                          : group == ObjectiveGroup::base_angle ? o.base_angle : o.rcm;
      const bool listed = std::any_of(control.priority.begin(), control.priority.end(), [&](const auto& p) { return p.first == group; });
      if (active && !listed) r.fail(where, std::string("the active objective group '") + named.first + "' has no priority level");
    }
  }
  s.number("damping", control.parameters.damping, Range::at_least(0.0));
  if (s.has("perturbation")) {
    const Json& p = s.at("perturbation");
    if (!p.is_array() || p.size() != 6) r.fail(s.path("perturbation"), "expected 6 numbers: 3 translations (m), 3 rotations (rad)");
    for (std::size_t k = 0; k < 6; ++k)
      control.parameters.perturbation[static_cast<Index>(k)] = r.number(p[k], child(s.path("perturbation"), k), Range::greater(0.0));
  }
  if (s.has("objective_weights")) {
    const Json& w = s.at("objective_weights");
    const Index n = objective_count(control.objectives);
    if (!w.is_array() || static_cast<Index>(w.size()) != n)
      r.fail(s.path("objective_weights"), "expected " + std::to_string(n) + " numbers, one per active objective");
    control.parameters.objective_weights.resize(n);
    for (Index k = 0; k < n; ++k)
      control.parameters.objective_weights[k] = r.number(w[static_cast<std::size_t>(k)], child(s.path("objective_weights"), static_cast<std::size_t>(k)), Range::greater(0.0));
  }
  return control;
}

OutputSpec read_output(const Reader& r, const Json& j, const std::string& path) {
  const Section s(r, j, path, {"vtu", "frames_every", "net_stress"});
  OutputSpec output;
  s.boolean("vtu", output.vtu);
  s.boolean("net_stress", output.net_stress);
  s.integer("frames_every", output.frames_every, 1);
  return output;
}

}  // namespace

Json parse_scenario_json(const std::string& text, const std::string& name) {
  const Reader r(name, {});
  return parse_json(r, text, name);
}

Json read_scenario_json(const std::filesystem::path& file) {
  // A regular file of at most max_scenario_file_bytes (ISONEEDLE_MAX_INPUT_BYTES), checked before it is opened.
  const std::string text = detail::read_input_file(file, "scenario file", max_scenario_file_bytes);
  return parse_scenario_json(text, std::filesystem::absolute(file).lexically_normal().filename().string());
}

Scenario parse_scenario(const std::string& text, const std::string& name, const std::filesystem::path& base_dir) {
  return parse_scenario_document(parse_scenario_json(text, name), name, base_dir);
}

Scenario parse_scenario_document(const Json& root, const std::string& name, const std::filesystem::path& base_dir) {
  const Reader r(name, base_dir);
  const Section s(r, root, "",
                  {"name", "duration", "time_step", "gravity", "integration", "tissues", "skin", "needle", "robot",
                   "interaction", "trajectory", "solver", "control", "output", "factorization",
                   "factorization_openmp", "free_motion_threads", "factor_update", "assembly_threads",
                   "blas_threads"});

  Scenario scenario;
  scenario.source = base_dir / name;
  scenario.name = std::filesystem::path(name).stem().string();
  s.string("name", scenario.name);
  s.number("duration", scenario.duration, Range::greater(0.0), "s");
  s.number("time_step", scenario.integration.time_step, Range::greater(0.0), "s");
  if (scenario.integration.time_step > scenario.duration)
    r.fail(s.path("time_step"), fmt::format("expected a time step <= duration ({} s), got {}",
                                            number_text(scenario.duration), number_text(scenario.integration.time_step)));
  s.vec3("gravity", scenario.integration.gravity, "m/s^2");
  check_components(r, s.path("gravity"), scenario.integration.gravity, k_max_gravity, "m/s^2");
  if (s.has("integration")) {
    const Section in(r, s.at("integration"), s.path("integration"), {"rayleigh_mass", "rayleigh_stiffness"});
    in.number("rayleigh_mass", scenario.integration.rayleigh_mass, Range::at_least(0.0), "1/s");
    in.number("rayleigh_stiffness", scenario.integration.rayleigh_stiffness, Range::at_least(0.0), "s");
  }
  try {
    validate(scenario.integration);
  } catch (const InputError& e) {
    r.fail(s.path(e.where()), e.what());
  }

  if (!s.has("tissues")) r.fail(s.path("tissues"), "at least one tissue is required (missing field 'tissues')");
  const Json& tissues = s.at("tissues");
  if (!tissues.is_array()) r.fail(s.path("tissues"), "expected an array of tissues, got " + describe(tissues));
  if (tissues.empty()) r.fail(s.path("tissues"), "at least one tissue is required");
  std::unordered_map<std::string, std::size_t> first_index;
  for (std::size_t i = 0; i < tissues.size(); ++i) {
    const std::string path = child(s.path("tissues"), i);
    scenario.tissues.push_back(read_tissue(r, tissues[i], path));
    // The objects' names key their outputs (vtu/<name>/, A_<name>.mtx): none may be another's.
    for (const char* reserved : {"needle", "skin", "markers", "path", "run"})
      if (scenario.tissues.back().name == reserved)
        r.fail(child(path, "name"),
               fmt::format("tissue name '{}' is reserved (the needle's, the skin's, the markers', the path's or the "
                           "run's collection of VTU frames uses it); expected another name",
                           reserved));
    const auto [it, inserted] = first_index.emplace(scenario.tissues.back().name, i);
    if (!inserted)
      r.fail(child(path, "name"), fmt::format("duplicate tissue name '{}' (first used by {})", it->first,
                                              child(s.path("tissues"), it->second)));
  }

  if (s.has("skin")) scenario.skin = read_skin(r, s.at("skin"), s.path("skin"));
  if (s.has("needle")) scenario.needle = read_needle(r, s.at("needle"), s.path("needle"));
  if (s.has("robot")) scenario.robot = read_robot(r, s.at("robot"), s.path("robot"));
  if (scenario.robot.insertion_depth > scenario.needle.parameters.length)
    r.fail(s.path("robot") + "/insertion_depth",
           fmt::format("expected an insertion depth <= the needle length ({} m), got {}",
                       number_text(scenario.needle.parameters.length), number_text(scenario.robot.insertion_depth)));
  if (s.has("interaction")) scenario.interaction = read_interaction(r, s.at("interaction"), s.path("interaction"));
  if (s.has("trajectory")) {
    scenario.trajectory = read_trajectory(r, s.at("trajectory"), s.path("trajectory"));
    const std::string& target = scenario.trajectory->target_tissue;
    if (!target.empty() && first_index.count(target) == 0) {
      std::string names;
      for (const TissueSpec& t : scenario.tissues) names += (names.empty() ? "" : ", ") + t.name;
      r.fail(s.path("trajectory") + "/target_tissue",
             fmt::format("target_tissue '{}' is not one of the tissues ({})", target, names));
    }
  }
  if (s.has("solver")) scenario.solver = read_solver(r, s.at("solver"), s.path("solver"));
  if (s.has("control")) scenario.control = read_control(r, s.at("control"), s.path("control"), scenario.controller_model);
  if (scenario.control.method != ControlMethod::none && !scenario.trajectory)
    r.fail(s.path("control"), "a controller needs a trajectory (its target)");
  if (s.has("output")) scenario.output = read_output(r, s.at("output"), s.path("output"));
  if (s.has("factorization")) {
    const std::string kind = r.string(s.at("factorization"), s.path("factorization"));
    if (kind == "auto") scenario.factorization = FactorKind::automatic;
    else if (kind == "simplicial") scenario.factorization = FactorKind::simplicial_ldlt;
    else if (kind == "supernodal") scenario.factorization = FactorKind::supernodal_llt;
    else r.fail(s.path("factorization"), "unknown factorization '" + kind + "'; expected one of auto, simplicial, supernodal");
  }
  if (s.has("factorization_openmp"))
    scenario.factorization_openmp = r.boolean(s.at("factorization_openmp"), s.path("factorization_openmp"));
  s.integer("free_motion_threads", scenario.free_motion_threads, 0, 1024);
  s.integer("assembly_threads", scenario.assembly_threads, 0, 1024);
  s.integer("blas_threads", scenario.blas_threads, 0, 1024);
  if (s.has("factor_update")) {
    // "sync" | "async" | "ahead" | {"mode": "sync" | "async" | "ahead", "lag", "solve", "cg_tolerance", "cg_max_iterations"}.
    const Json& j = s.at("factor_update");
    FactorUpdateOptions& u = scenario.factor_update;
    auto mode = [&](const Json& value, const std::string& path) {
      const std::string text = r.string(value, path);
      u.mode = factor_update_mode_from_string(text, r.where(path));
    };
    if (j.is_object()) {
      const Section f(r, j, s.path("factor_update"), {"mode", "lag", "solve", "cg_tolerance", "cg_max_iterations"});
      if (f.has("mode")) mode(f.at("mode"), f.path("mode"));
      f.integer("lag", u.lag, -1, 1000);
      if (f.has("solve")) {
        const std::string solve = r.string(f.at("solve"), f.path("solve"));
        if (solve == "direct") u.solve = StaleSolve::direct;
        else if (solve == "cg") u.solve = StaleSolve::cg;
        else r.fail(f.path("solve"), "unknown solve '" + solve + "'; expected one of direct, cg");
      }
      f.number("cg_tolerance", u.cg_tolerance, Range::open(0.0, 1.0));
      f.integer("cg_max_iterations", u.cg_max_iterations, 0, 10000);
    } else {
      mode(j, s.path("factor_update"));
    }
  }
  return scenario;
}

Scenario load_scenario(const std::filesystem::path& file) {
  const Json document = read_scenario_json(file);
  const std::filesystem::path absolute = std::filesystem::absolute(file).lexically_normal();
  Scenario scenario = parse_scenario_document(document, absolute.filename().string(), absolute.parent_path());
  scenario.source = absolute;
  return scenario;
}

Scenario load_scenario(const std::filesystem::path& file, const ScenarioEdit& edit) {
  const std::filesystem::path absolute = std::filesystem::absolute(file).lexically_normal();
  const std::string name = absolute.filename().string();
  Json document = read_scenario_json(file);
  // The field's keys, split at '.' or '/'.
  std::vector<std::string> keys;
  std::string key;
  for (const char c : edit.field + ".") {
    if (c != '.' && c != '/') {
      key += c;
      continue;
    }
    if (key.empty()) throw InputError("--sweep", fmt::format("'{}': expected keys separated by '.' or '/', none empty", edit.field));
    keys.push_back(std::exchange(key, {}));
  }
  Json* at = &document;
  std::string path;
  for (const std::string& k : keys) {
    if (at->is_null()) *at = Json::object();  // a missing object on the way
    if (at->is_array()) {
      std::size_t index = 0;
      const auto [end, ec] = std::from_chars(k.data(), k.data() + k.size(), index);
      if (ec != std::errc() || end != k.data() + k.size() || index >= at->size())
        throw InputError(name + ":" + path, fmt::format("--sweep {}: '{}' is not an index of this array of {}", edit.field, k, at->size()));
      at = &(*at)[index];
    } else if (at->is_object()) {
      at = &(*at)[k];
    } else {
      throw InputError(name + ":" + path, fmt::format("--sweep {}: {} has no field '{}'", edit.field, describe(*at), k));
    }
    path = child(path, k);
  }
  // JSON text, or else the word itself as a string ("sync", "iso").
  Json value = Json::parse(edit.value, nullptr, /*allow_exceptions=*/false);
  *at = value.is_discarded() ? Json(edit.value) : std::move(value);
  Scenario scenario = parse_scenario_document(document, name, absolute.parent_path());
  scenario.source = absolute;
  scenario.name += "~" + keys.back() + "=" + edit.value;
  return scenario;
}

const char* to_string(ControlMethod method) {
  switch (method) {
    case ControlMethod::none: return "none";
    case ControlMethod::iso: return "iso";
    case ControlMethod::virtual_rows: return "virtual";
    case ControlMethod::linearized: return "linearized";
    case ControlMethod::reprojection: return "reprojection";
  }
  return "?";
}

const char* to_string(FactorUpdateMode mode) {
  switch (mode) {
    case FactorUpdateMode::sync: return "sync";
    case FactorUpdateMode::async: return "async";
    case FactorUpdateMode::ahead: return "ahead";
  }
  return "?";
}
const char* to_string(StaleSolve solve) { return solve == StaleSolve::direct ? "direct" : "cg"; }

FactorUpdateMode factor_update_mode_from_string(const std::string& name, const std::string& where) {
  for (FactorUpdateMode m : {FactorUpdateMode::sync, FactorUpdateMode::async, FactorUpdateMode::ahead})
    if (name == to_string(m)) return m;
  throw InputError(where, "unknown factor update '" + name + "'; expected one of sync, async, ahead");
}

ControlMethod control_method_from_string(const std::string& name, const std::string& where) {
  for (ControlMethod m : {ControlMethod::none, ControlMethod::iso, ControlMethod::virtual_rows, ControlMethod::linearized,
                          ControlMethod::reprojection})
    if (name == to_string(m)) return m;
  throw InputError(where, "unknown method '" + name + "'; expected one of none, iso, virtual, linearized, reprojection");
}

}  // namespace isoneedle::host
