#include "isoneedle/host/insertion_simulation.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <numbers>
#include <optional>
#include <thread>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/collision/boundary_faces.hpp"
#include "isoneedle/core/collision/polyline.hpp"
#include "isoneedle/core/collision/surface_proximity.hpp"
#include "isoneedle/core/collision/tetrahedron_locator.hpp"
#include "isoneedle/core/corotational_membrane.hpp"
#include "isoneedle/core/corotational_tetrahedra.hpp"
#include "isoneedle/core/error.hpp"
#include "isoneedle/core/inverse_step.hpp"
#include "isoneedle/core/moving_path.hpp"
#include "isoneedle/core/objectives.hpp"
#include "isoneedle/core/cpu_compliance_backend.hpp"
#include "isoneedle/host/mesh_reader.hpp"
#include "worker_pool.hpp"

namespace isoneedle::host {
namespace {

/// The scenario's "free_motion_threads": 0 means one per hardware thread.
int free_motion_thread_count(int requested) {
  if (requested > 0) return requested;
  return std::max(1, static_cast<int>(std::thread::hardware_concurrency()));
}

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }

/// Free positions x + dx_free (translations only), `#N by 3`.
void free_positions(const SimulatedObject& object, Positions& out) {
  const int d = object.state().dofs_per_node();
  out = object.state().positions;
  for (Index i = 0; i < out.rows(); ++i) out.row(i) += object.free_motion().segment<3>(i * d).transpose();
}

/// Resets `r` to a default StepReport for a new step, except for the members that own heap storage:
/// solution.λ, objectives, objective_jacobian and cross_check_jacobian keep their storage and last
/// values (every step that uses them overwrites them: the solve always, the inverse loop on every
/// step of a controlled scenario), events is emptied keeping its capacity. So a steady-state step
/// allocates nothing for its report.
void begin_report(StepReport& r) {
  StepReport fresh;  // no allocation: empty Eigen objects and vectors
  fresh.solution.lambda.swap(r.solution.lambda);
  fresh.objectives.swap(r.objectives);
  fresh.objective_jacobian.swap(r.objective_jacobian);
  fresh.cross_check_jacobian.swap(r.cross_check_jacobian);
  r.events.clear();
  fresh.events.swap(r.events);
  r = std::move(fresh);
}

/// The objective inputs (core/objectives.hpp) of a needle configuration, the target (and its
/// tangent) and the RCM point. Reuses in.needle_nodes' storage.
void fill_objective_inputs(const Positions& needle_nodes, const PathPoint& target, const Vec3& entry, ObjectiveInputs& in) {
  const Index nodes = needle_nodes.rows();
  in.needle_nodes = needle_nodes;
  in.tip = needle_nodes.row(nodes - 1).transpose();
  in.tip_previous = needle_nodes.row(nodes - 2).transpose();
  in.base = needle_nodes.row(0).transpose();
  in.base_next = needle_nodes.row(1).transpose();
  in.target = target.point;
  in.target_tangent = target.tangent;
  in.entry_point = entry;
  in.entry_tissue_point.reset();
}

ConstraintSolverOptions solver_options(const ConstraintSolverSpec& spec) {
  ConstraintSolverOptions options;
  options.max_iterations = spec.max_iterations;
  options.tolerance = spec.tolerance;
  options.time_limit_ms = spec.time_limit_ms;
  return options;
}

/// Weights for the rows of `set` taken group by group from `weights` given for the rows of `from`
/// (the first weight of each group; an angle's one weight serves both signed components). Empty
/// `weights`: default_objective_weights(set).
VectorX weights_by_group(const ObjectiveSet& set, const ObjectiveSet& from, const VectorX& weights) {
  if (weights.size() == 0) return default_objective_weights(set);
  const std::vector<ObjectiveGroup> to_groups = objective_groups(set), from_groups = objective_groups(from);
  VectorX out = default_objective_weights(set);
  for (std::size_t r = 0; r < to_groups.size(); ++r)
    for (std::size_t q = 0; q < from_groups.size(); ++q)
      if (from_groups[q] == to_groups[r]) {
        out[static_cast<Index>(r)] = weights[static_cast<Index>(q)];
        break;
      }
  return out;
}

}  // namespace

Positions place_vertices(const Positions& file_vertices, const MeshPlacement& p) {
  Positions out(file_vertices.rows(), 3);
  const Mat3 R = p.rotation.toRotationMatrix();
  for (Index i = 0; i < file_vertices.rows(); ++i)
    out.row(i) = (R * (p.scale * p.unit * file_vertices.row(i).transpose()) + p.translation).transpose();
  return out;
}

std::vector<Index> select_nodes(const NodeSelector& selector, const Positions& positions, const Mesh& mesh,
                                const std::string& where) {
  std::vector<Index> nodes;
  switch (selector.kind) {
    case NodeSelector::Kind::none:
      return nodes;
    case NodeSelector::Kind::box:
      for (Index i = 0; i < positions.rows(); ++i) {
        const Vec3 p = positions.row(i).transpose();
        if ((p.array() >= selector.box_min.array()).all() && (p.array() <= selector.box_max.array()).all())
          nodes.push_back(i);
      }
      break;
    case NodeSelector::Kind::region: {
      std::vector<char> used(static_cast<std::size_t>(positions.rows()), 0);
      for (Index t = 0; t < mesh.tetrahedra.rows(); ++t)
        if (mesh.tetrahedron_regions[static_cast<std::size_t>(t)] == selector.region)
          for (int c = 0; c < 4; ++c) used[static_cast<std::size_t>(mesh.tetrahedra(t, c))] = 1;
      for (Index f = 0; f < mesh.triangles.rows(); ++f)
        if (mesh.triangle_regions[static_cast<std::size_t>(f)] == selector.region)
          for (int c = 0; c < 3; ++c) used[static_cast<std::size_t>(mesh.triangles(f, c))] = 1;
      for (Index i = 0; i < positions.rows(); ++i)
        if (used[static_cast<std::size_t>(i)]) nodes.push_back(i);
      break;
    }
    case NodeSelector::Kind::nodes:
      for (Index i : selector.nodes) {
        if (i < 0 || i >= positions.rows())
          throw InputError(where, "node " + std::to_string(i) + " does not exist (mesh has " +
                                      std::to_string(positions.rows()) + " nodes)");
        nodes.push_back(i);
      }
      break;
  }
  if (nodes.empty()) throw InputError(where, "the selector selects no node of the mesh");
  return nodes;
}

/// A tissue: its object, world mesh, boundary surface, locator and insertion bookkeeping.
struct TissueRuntime {
  std::string name;
  Mesh mesh;  // world, m
  const CorotationalTetrahedra* tetrahedra = nullptr;
  std::unique_ptr<SimulatedObject> object;
  Triangles surface;
  std::unique_ptr<SurfaceProximity> proximity;
  std::unique_ptr<TetrahedronLocator> locator;
  std::unique_ptr<ComplianceBackend> backend;
  std::unique_ptr<WorkerPool> assembly;  // the scenario's assembly_threads > 1: element-parallel assembly
  std::vector<Index> respiration_nodes;
  std::optional<Respiration> respiration;
  bool punctured = false;
  std::vector<PointInTetrahedron> couplings;
  std::optional<PointInTetrahedron> tip_anchor;  // material point at the tip, start of step
  double travel_since_coupling = 0;
  Positions free;  // scratch
  VectorX von_mises;  // scratch, `#T` (Pa), for the step's mean stress
};

struct SkinRuntime {
  Mesh mesh;
  std::unique_ptr<SimulatedObject> object;
  std::unique_ptr<SurfaceProximity> proximity;
  std::unique_ptr<ComplianceBackend> backend;
  bool punctured = false;
  std::optional<PointOnTriangle> entry;
  Positions free;
};

struct InsertionSimulation::Impl {
  std::unique_ptr<SimulatedObject> needle;
  std::unique_ptr<ComplianceBackend> needle_backend;
  std::vector<std::unique_ptr<TissueRuntime>> tissues;
  std::unique_ptr<SkinRuntime> skin;
  ConstraintRows rows{std::vector<Index>{}};
  ConstraintSolver solver;
  Vec3 insertion_axis;
  double inserted = 0;  // m of open-loop insertion so far
  std::optional<std::pair<Vec3, Vec3>> command;  // next step's EE increment (translation, rotation)
  std::optional<Vec6> in_step_command;           // next step's EE increment, applied as Algorithm 1 line 14
  std::optional<std::pair<Vec3, Vec3>> measured;  // next step's measured EE increment (not rate-limited)
  std::optional<Vec3> measured_target;            // next step's measured target (replaces the planned one)
  Positions needle_free;
  std::vector<SparseMatrix> H;
  VectorX lambda_warm;
  // Contact rows of this step: (row, surface id: -1 skin, i tissue i, triangle point).
  struct ContactRow {
    Index row;
    int surface;
    PointOnTriangle point;
  };
  std::vector<ContactRow> contacts;
  // Inverse control (Algorithm 1).
  SparseMatrix H_needle_full;          // needle rows including the base DOFs (for the base response)
  MatrixX G;                           // ∂dx_free,needle/∂ΔX (`#needle dofs by 6`)
  MatrixX HG;                          // H_needle_full · G (`m by 6`)
  std::vector<SparseMatrix> H_O;       // per object, the isolated objective selector
  std::vector<MatrixX> W_O;            // per object, H_O A⁻¹ Hᵀ
  std::optional<PointInTetrahedron> tumour;  // material point carrying the trajectory, if any
  int tumour_object = -1;
  Vec3 tumour_offset = Vec3::Zero();  // planned end − the material point's rest position (0 inside the tissue)
  VectorX scratch_r;
  // Per-step workspaces, sized on first use and reused (real-time hygiene, docs/factorization.md
  // "Allocation-free steps"): W and one object's H A⁻¹ Hᵀ (`m by m`), g after the correction
  // (`m`), and per object an empty objective selector (`0 by #dofs`), Hᵀλ and A⁻¹Hᵀλ (`#dofs`).
  MatrixX W, W_n;
  VectorX g_after;
  std::vector<SparseMatrix> no_objectives;
  std::vector<VectorX> constraint_force, correction;
  // The inverse loop's (run_inverse_loop): sized on first use, reused by its 13 evaluations.
  struct InverseWorkspace {
    VectorX delta0, delta, lambda, dx, needle_iso, tumour_iso;
    VectorX needle_dx, needle_force, needle_correction, tissue_dx, tissue_force, tissue_correction;
    Positions needle_after, tissue_positions;
    ObjectiveInputs at_start, moved;
    ConstraintSolution solution;
    InverseStepWorkspace step;
    std::vector<Vec6> cumulative;  // by priority: the steps of levels 0…k
    InverseParameters masked;      // by priority: the weights of levels ≤ k
  } inverse;
  InverseParameters inverse_parameters;  // the scenario's, with default objective weights filled in
  std::vector<int> priority_levels;      // per entry of T: its level (control.priority), or empty
  // The faithful [15] (method `virtual`, docs/inverse_control.md "The faithful [15] baseline"): the
  // objectives linearized at collision detection into rows H_E over the DOFs, carried through the
  // compliance (W_E = H_E A⁻¹ Hᵀ, in the same backend call as W) and read from the constraint solve.
  struct VirtualObjectives {
    bool needed = false;                 // the method or the cross-check is `virtual`
    ObjectiveSet set;                    // the scenario's objectives, angles signed as control.virtual_method says
    std::vector<ObjectiveGroup> groups;  // per entry of `set`
    VectorX weights;                     // per entry of `set`, before this step's subset
    InverseParameters parameters;        // with this step's weights (0 outside the subset)
    std::vector<int> priority_levels;    // per entry of `set` (control.priority), or empty
    std::vector<SparseMatrix> H;         // per object, this step's rows (0 rows: none)
    std::vector<MatrixX> W;              // per object, H_E A⁻¹ Hᵀ
    VectorX free;                        // E(at) + Σ_tissues H_E,o · dx_free,o
    MatrixX W_total;                     // Σ_o W[o]
    ObjectiveInputs at;
  } virtual_objectives;
  std::vector<SparseMatrix> H_stacked;   // per object, [H_O; H_E] when both are needed
  std::vector<MatrixX> W_stacked;
  // The free motion of the objects, largest first, on `free_motion_workers` (null: in order on
  // the caller's thread). The objects share nothing until the constraint rows, so the result does
  // not depend on the thread count.
  std::vector<int> free_motion_order;
  std::unique_ptr<WorkerPool> free_motion_workers;

  /// The planned trajectory as a moving path (core/moving_path.hpp): pinned at its entry point (the
  /// RCM point, trajectory.points.front()) and at its end: the measured target when one was given for
  /// this step (set_measured_target), else the tumour's material point when the trajectory belongs
  /// to a tissue, else its planned end.
  std::optional<MovingPath> path;
  double path_chord = 0;  // m: θ₁'s path tangent is the chord of the needle's tip element length
  Vec3 path_end(const Vec3& tumour_now) const {
    if (measured_target) return *measured_target;
    if (tumour) return tumour_now + tumour_offset;
    return path->planned().back();
  }
  /// The target's arc length on the planned path at time `t` (moving at target_speed from the entry).
  double target_arc(const TrajectorySpec& tr, double t) const {
    return tr.target_speed > 0 ? std::min(path->length(), tr.target_speed * t) : path->length();
  }
  /// The target at time `t` with its tangent, on the path whose end is at `end`.
  PathPoint target_at(const TrajectorySpec& tr, double t, const Vec3& end) const {
    return path->at(target_arc(tr, t), path->planned().front(), end, path_chord);
  }
  Vec3 tumour_position() const {
    return tumour ? tetrahedron_point_position(object(tumour_object).state().positions, *tumour) : Vec3::Zero();
  }

  /// Where the tip is, for ObjectiveSubset::tip_location: 0 outside the body (skin, or without a
  /// skin every tissue, unpunctured), 1 in the body, 2 in the target tissue (without one: in any tissue).
  int tip_location() const {
    bool any_tissue = false;
    for (const auto& t : tissues) any_tissue |= t->punctured;
    const bool in_body = skin ? skin->punctured : any_tissue;
    const bool in_target = tumour ? tissues[static_cast<std::size_t>(tumour_object - 1)]->punctured : any_tissue;
    return in_target ? 2 : in_body ? 1 : 0;
  }
  /// The needle's free motion is linear in the base increment ΔX within the step (A does not
  /// depend on it): dx_free(ΔX) = dx_free + G ΔX, G = A⁻¹ [∂b/∂u_k] (the base node's prescribed DOFs
  /// 0..5), and the rows see it through HG = H_needle G (with the base columns: coupling rows see the
  /// base move).
  void compute_base_response() {
    for (int k = 0; k < 6; ++k) {
      needle->system().prescribed_response(k, scratch_r);
      needle->solver().solve(scratch_r, G.col(k));
    }
    rows.jacobian(0, H_needle_full);
    HG.noalias() = H_needle_full * G;
  }
  /// Algorithm 1 line 14: the EE increment ΔX applied within the step (compute_base_response first):
  /// dx_free += G ΔX, δ −= HG ΔX, the base's prescribed increment.
  void apply_base_increment(const Vec6& command) {
    inverse.dx.noalias() = G * command;
    needle->adjust_free_motion(inverse.dx);
    inverse.delta = rows.violations();
    inverse.delta.noalias() -= HG * command;
    for (Index r = 0; r < rows.size(); ++r) rows.set_violation(r, inverse.delta[r]);
    for (int k = 0; k < 6; ++k) needle->system().set_prescribed_increment(k, command[k]);
    inserted += command.head<3>().dot(insertion_axis);
  }
  int skin_object() const { return 1 + static_cast<int>(tissues.size()); }
  int object_count() const { return 1 + static_cast<int>(tissues.size()) + (skin ? 1 : 0); }
  SimulatedObject& object(int o) {
    if (o == 0) return *needle;
    if (o <= static_cast<int>(tissues.size())) return *tissues[static_cast<std::size_t>(o - 1)]->object;
    return *skin->object;
  }
  const SimulatedObject& object(int o) const { return const_cast<Impl&>(*this).object(o); }
  ComplianceBackend& backend(int o) {
    if (o == 0) return *needle_backend;
    if (o <= static_cast<int>(tissues.size())) return *tissues[static_cast<std::size_t>(o - 1)]->backend;
    return *skin->backend;
  }
};

InsertionSimulation::InsertionSimulation(const Scenario& scenario, ComplianceBackendFactory backends)
    : m_impl(std::make_unique<Impl>()), m_scenario(scenario) {
  if (!backends) backends = [](const std::string&) { return std::make_unique<CpuComplianceBackend>(); };
  Impl& s = *m_impl;
  const ImplicitEulerParameters& integration = scenario.integration;

  // Needle, base node held by the end effector (6 prescribed DOFs).
  const NeedleSpec& ns = scenario.needle;
  ObjectState needle_rest = straight_needle_state(ns.base, ns.direction, ns.parameters);
  s.insertion_axis = ns.direction.normalized();
  std::vector<std::unique_ptr<ForceField>> needle_fields;
  needle_fields.push_back(std::make_unique<CorotationalBeams>(needle_beams(needle_rest, ns.parameters)));
  const CholmodOptions factor_options{.kind = scenario.factorization, .openmp = scenario.factorization_openmp};
  s.needle = make_simulated_object("needle", needle_rest, std::move(needle_fields), integration, factor_options);
  s.needle->system().fix_node(0);
  s.needle_backend = backends("needle");

  for (std::size_t i = 0; i < scenario.tissues.size(); ++i) {
    const TissueSpec& ts = scenario.tissues[i];
    const std::string where = scenario.source.filename().string() + ":/tissues/" + std::to_string(i);
    auto t = std::make_unique<TissueRuntime>();
    t->name = ts.name;
    t->mesh = read_mesh(ts.mesh.file);
    if (t->mesh.tetrahedra.rows() == 0) throw InputError(ts.mesh.file.string(), "expected a tetrahedral mesh, found no tetrahedra");
    t->mesh.vertices = place_vertices(t->mesh.vertices, ts.mesh);
    if (ts.mesh.rotation.toRotationMatrix().determinant() < 0) throw InputError(where + "/mesh", "rotation must be proper");
    ObjectState rest;
    rest.positions = t->mesh.vertices;
    auto tets = std::make_unique<CorotationalTetrahedra>(t->mesh.vertices, t->mesh.tetrahedra, ts.material);
    t->tetrahedra = tets.get();
    std::vector<std::unique_ptr<ForceField>> fields;
    fields.push_back(std::move(tets));
    t->object = make_simulated_object(ts.name, rest, std::move(fields), integration, factor_options, scenario.factor_update);
    const int assembly_threads = scenario.assembly_threads > 0 ? scenario.assembly_threads : free_motion_thread_count(0);
    if (assembly_threads > 1) {
      t->assembly = std::make_unique<WorkerPool>(assembly_threads);
      t->object->system().set_task_runner(t->assembly.get());
    }
    for (Index n : select_nodes(ts.fixed, t->mesh.vertices, t->mesh, where + "/fixed")) t->object->system().fix_node(n);
    if (ts.respiration) {
      t->respiration = ts.respiration;
      t->respiration_nodes = select_nodes(ts.respiration->nodes, t->mesh.vertices, t->mesh, where + "/respiration/nodes");
      for (Index n : t->respiration_nodes) t->object->system().fix_node(n);
    }
    t->surface = boundary_faces(t->mesh.vertices, t->mesh.tetrahedra);
    t->proximity = std::make_unique<SurfaceProximity>(t->mesh.vertices, t->surface);
    t->locator = std::make_unique<TetrahedronLocator>(t->mesh.vertices, t->mesh.tetrahedra);
    t->backend = backends(ts.name);
    s.tissues.push_back(std::move(t));
  }

  if (scenario.skin) {
    const SkinSpec& ks = *scenario.skin;
    auto k = std::make_unique<SkinRuntime>();
    k->mesh = read_mesh(ks.mesh.file);
    if (k->mesh.triangles.rows() == 0) throw InputError(ks.mesh.file.string(), "expected a triangle surface for the skin, found no triangles");
    k->mesh.vertices = place_vertices(k->mesh.vertices, ks.mesh);
    ObjectState rest;
    rest.positions = k->mesh.vertices;
    std::vector<std::unique_ptr<ForceField>> fields;
    fields.push_back(std::make_unique<CorotationalMembrane>(k->mesh.vertices, k->mesh.triangles, ks.material));
    // The skin's factor is always refreshed in the step (docs/factorization.md "Asynchronous
    // factor update": a membrane has no stiffness normal to its plane, a stale factor is a poor
    // model of its A).
    k->object = make_simulated_object("skin", rest, std::move(fields), integration, factor_options);
    for (Index n : select_nodes(ks.fixed, k->mesh.vertices, k->mesh, scenario.source.filename().string() + ":/skin/fixed"))
      k->object->system().fix_node(n);
    k->proximity = std::make_unique<SurfaceProximity>(k->mesh.vertices, k->mesh.triangles);
    k->backend = backends("skin");
    s.skin = std::move(k);
  }

  if (scenario.trajectory) {
    s.path.emplace(scenario.trajectory->points, scenario.source.filename().string() + ":/trajectory/points");
    const Positions& x = s.needle->state().positions;
    s.path_chord = (x.row(x.rows() - 1) - x.row(x.rows() - 2)).norm();  // the tip element's rest length
  }
  if (scenario.trajectory && !scenario.trajectory->target_tissue.empty()) {
    for (std::size_t i = 0; i < s.tissues.size(); ++i) {
      if (s.tissues[i]->name != scenario.trajectory->target_tissue) continue;
      const Vec3 target = scenario.trajectory->points.back();
      const auto at = s.tissues[i]->locator->locate_nearest(target);
      if (!at || at->distance > 1e-3)
        throw InputError(scenario.source.filename().string() + ":/trajectory/points",
                         "the last point (the target) is not inside tissue '" + s.tissues[i]->name + "'");
      PointInTetrahedron p{at->tetrahedron, at->barycentric, {}};
      for (int c = 0; c < 4; ++c) p.nodes[static_cast<std::size_t>(c)] = s.tissues[i]->mesh.tetrahedra(at->tetrahedron, c);
      s.tumour = p;
      s.tumour_object = 1 + static_cast<int>(i);
      s.tumour_offset = target - tetrahedron_point_position(s.tissues[i]->mesh.vertices, p);
    }
  }

  std::vector<Index> dofs;
  for (int o = 0; o < s.object_count(); ++o) dofs.push_back(s.object(o).state().dof_count());
  // Isolated objective constraints (paper §III-B): H_O selects the translations of every needle node
  // (tip, base and the shaft for the RCM projection) and the tumour's material point.
  s.H_O.resize(static_cast<std::size_t>(s.object_count()));
  s.W_O.resize(static_cast<std::size_t>(s.object_count()));
  for (int o = 0; o < s.object_count(); ++o) s.H_O[static_cast<std::size_t>(o)].resize(0, dofs[static_cast<std::size_t>(o)]);
  {
    const Index nodes = s.needle->state().node_count();
    Triplets t;
    for (Index i = 0; i < nodes; ++i)
      for (int k = 0; k < 3; ++k) t.emplace_back(static_cast<int>(3 * i + k), static_cast<int>(6 * i + k), 1.0);
    s.H_O[0].resize(3 * nodes, dofs[0]);
    s.H_O[0].setFromTriplets(t.begin(), t.end());
  }
  if (s.tumour) {
    Triplets t;
    for (int c = 0; c < 4; ++c)
      for (int k = 0; k < 3; ++k)
        t.emplace_back(k, static_cast<int>(3 * s.tumour->nodes[static_cast<std::size_t>(c)] + k), s.tumour->barycentric[c]);
    SparseMatrix& H = s.H_O[static_cast<std::size_t>(s.tumour_object)];
    H.resize(3, dofs[static_cast<std::size_t>(s.tumour_object)]);
    H.setFromTriplets(t.begin(), t.end());
  }
  for (int o = 0; o < s.object_count(); ++o) s.free_motion_order.push_back(o);
  std::stable_sort(s.free_motion_order.begin(), s.free_motion_order.end(),
                   [&](int a, int b) { return dofs[static_cast<std::size_t>(a)] > dofs[static_cast<std::size_t>(b)]; });
  const int threads = std::min(s.object_count(), free_motion_thread_count(scenario.free_motion_threads));
  if (threads > 1) s.free_motion_workers = std::make_unique<WorkerPool>(threads);
  s.G.resize(dofs[0], 6);
  s.scratch_r.resize(dofs[0]);
  s.rows = ConstraintRows(dofs);
  s.H.resize(static_cast<std::size_t>(s.object_count()));
  for (int o = 0; o < s.object_count(); ++o) {
    s.no_objectives.emplace_back(0, dofs[static_cast<std::size_t>(o)]);
    s.constraint_force.emplace_back(dofs[static_cast<std::size_t>(o)]);
    s.correction.emplace_back(dofs[static_cast<std::size_t>(o)]);
  }
  for (auto& t : s.tissues) t->von_mises.resize(t->mesh.tetrahedra.rows());
  s.inverse_parameters = scenario.control.parameters;
  if (s.inverse_parameters.objective_weights.size() == 0)
    s.inverse_parameters.objective_weights = default_objective_weights(scenario.control.objectives);
  Impl::VirtualObjectives& v = s.virtual_objectives;
  v.needed = scenario.control.method == ControlMethod::virtual_rows || scenario.control.cross_check == ControlMethod::virtual_rows;
  v.set = scenario.control.objectives;
  v.set.signed_angles = scenario.control.virtual_method.signed_angles;
  v.groups = objective_groups(v.set);
  v.weights = weights_by_group(v.set, scenario.control.objectives, scenario.control.parameters.objective_weights);
  v.parameters = scenario.control.parameters;
  v.parameters.objective_weights = v.weights;
  const auto levels_of = [&](const ObjectiveSet& set) {
    std::vector<int> levels;
    if (scenario.control.priority.empty()) return levels;
    for (const ObjectiveGroup g : objective_groups(set))
      for (const auto& [group, level] : scenario.control.priority)
        if (group == g) levels.push_back(level);
    return levels;
  };
  s.priority_levels = levels_of(scenario.control.objectives);
  v.priority_levels = levels_of(v.set);
  v.H.assign(static_cast<std::size_t>(s.object_count()), SparseMatrix());
  v.W.resize(static_cast<std::size_t>(s.object_count()));
  s.H_stacked.resize(static_cast<std::size_t>(s.object_count()));
  s.W_stacked.resize(static_cast<std::size_t>(s.object_count()));
}

InsertionSimulation::~InsertionSimulation() = default;

void InsertionSimulation::command_end_effector_in_step(const Vec3& translation, const Vec3& rotation) {
  if (!translation.allFinite()) throw InputError("end-effector command", "translation must be finite (m)");
  if (!rotation.allFinite()) throw InputError("end-effector command", "rotation vector must be finite (rad)");
  Vec6 command;
  command << translation, rotation;
  m_impl->in_step_command = command;
}

EndEffectorPose InsertionSimulation::end_effector_pose() const {
  const ObjectState& state = m_impl->needle->state();
  return EndEffectorPose{state.positions.row(0).transpose(), state.orientations.front()};
}

void InsertionSimulation::set_measured_target(const Vec3& target) {
  if (!target.allFinite()) throw InputError("measured target", "position must be finite (m)");
  // The path is pinned at the entry point and at the target (MovingPath): they must be apart.
  if (m_impl->path && (target - m_impl->path->planned().front()).norm() < 1e-6)
    throw InputError("measured target", "expected a position at least 1e-6 m from the trajectory's entry point (the path "
                                        "runs from the entry to the target)");
  m_impl->measured_target = target;
}

void InsertionSimulation::set_end_effector_pose(const EndEffectorPose& measured) {
  if (!measured.position.allFinite()) throw InputError("end-effector pose", "position must be finite (m)");
  if (!measured.orientation.coeffs().allFinite()) throw InputError("end-effector pose", "orientation must be finite");
  const double norm = measured.orientation.norm();
  if (std::abs(norm - 1.0) > 1e-6)
    throw InputError("end-effector pose", "orientation must be a unit quaternion (|q| = " + std::to_string(norm) + ")");
  const EndEffectorPose now = end_effector_pose();
  // World-frame increment: q_m = exp(dθ) q (the state's convention, core/state.hpp).
  const Vec3 rotation = quaternion_to_rotation_vector(measured.orientation.normalized() * now.orientation.conjugate());
  m_impl->measured = std::make_pair(Vec3(measured.position - now.position), rotation);
}

void InsertionSimulation::copy_state_from(const InsertionSimulation& direct) {
  if (&direct == this) return;
  Impl& s = *m_impl;
  const Impl& d = *direct.m_impl;
  // Check the structure first: nothing is changed if the two are not replicas of one scene.
  auto mismatch = [](const std::string& what) {
    throw InputError("copy_state_from", "the simulations are not built from the same scene: " + what);
  };
  if (s.object_count() != d.object_count() || s.tissues.size() != d.tissues.size() || !s.skin != !d.skin)
    mismatch("different objects");
  for (int o = 0; o < s.object_count(); ++o) {
    const ObjectState& a = s.object(o).state();
    const ObjectState& b = d.object(o).state();
    if (a.node_count() != b.node_count() || a.dofs_per_node() != b.dofs_per_node())
      mismatch("object '" + s.object(o).name() + "' has " + std::to_string(a.node_count()) + " nodes here and " +
               std::to_string(b.node_count()) + " in the source");
  }
  for (int o = 0; o < s.object_count(); ++o) s.object(o).state() = d.object(o).state();
  for (std::size_t i = 0; i < s.tissues.size(); ++i) {
    TissueRuntime& t = *s.tissues[i];
    const TissueRuntime& u = *d.tissues[i];
    t.punctured = u.punctured;
    t.couplings = u.couplings;
    t.tip_anchor = u.tip_anchor;
    t.travel_since_coupling = u.travel_since_coupling;
  }
  if (s.skin) {
    s.skin->punctured = d.skin->punctured;
    s.skin->entry = d.skin->entry;
  }
  s.inserted = d.inserted;
  s.command = d.command;
  s.in_step_command = d.in_step_command;
  s.measured = d.measured;
  s.measured_target = d.measured_target;
  s.lambda_warm = d.lambda_warm;
  m_time = direct.m_time;
  m_step = direct.m_step;
  m_report = direct.m_report;
}

void InsertionSimulation::command_end_effector(const Vec3& translation, const Vec3& rotation) {
  // Checked at the boundary: a bad command is refused and the simulation state stays as it was.
  if (!translation.allFinite()) throw InputError("end-effector command", "translation must be finite (m)");
  if (!rotation.allFinite()) throw InputError("end-effector command", "rotation vector must be finite (rad)");
  m_impl->command = std::make_pair(translation, rotation);
}

const StepReport& InsertionSimulation::step(StepSystem* system) {
  Impl& s = *m_impl;
  const double h = m_scenario.integration.time_step;
  const RobotSpec& robot = m_scenario.robot;
  const InteractionSpec& law = m_scenario.interaction;
  // The report is rebuilt in place: its storage (λ, ē, J, events) is kept from the last step, so a
  // step allocates nothing for it (real-time hygiene). If the step throws, it is left partial.
  StepReport& report = m_report;
  begin_report(report);
  report.step = m_step + 1;
  report.time = m_time + h;

  // ---- 1. Prescribed motions and free motion (Algorithm 1 line 1) ----------------------------------
  auto t0 = Clock::now();
  Vec3 ee_translation = Vec3::Zero(), ee_rotation = Vec3::Zero();
  if (s.command) {
    std::tie(ee_translation, ee_rotation) = *s.command;
    s.command.reset();
  } else if (m_scenario.control.method == ControlMethod::none && !s.in_step_command && m_time + 0.5 * h >= robot.start_time &&
             s.inserted < robot.insertion_depth) {
    const double advance = std::min(robot.insertion_speed * h, robot.insertion_depth - s.inserted);
    ee_translation = advance * s.insertion_axis;
  }
  // Rate limits of the robot (paper: 50 mm/s, 0.2 rad/s): one saturation for every command
  // (core saturate: scaled as a whole, never a change of direction).
  const RateLimits limits{robot.max_linear_speed, robot.max_angular_speed};
  if (!ee_translation.isZero() || !ee_rotation.isZero()) {
    Vec6 ee;
    ee << ee_translation, ee_rotation;
    ee = saturate(ee, limits, h);
    ee_translation = ee.head<3>(), ee_rotation = ee.tail<3>();
  }
  if (s.measured) {
    // A measured pose is where the robot is: applied as is (no rate limit), composed with the command.
    ee_translation += s.measured->first;
    ee_rotation = quaternion_to_rotation_vector(rotation_vector_to_quaternion(ee_rotation) *
                                                rotation_vector_to_quaternion(s.measured->second));
    s.measured.reset();
  }
  s.inserted += ee_translation.dot(s.insertion_axis);
  for (int k = 0; k < 3; ++k) {
    s.needle->system().set_prescribed_increment(k, ee_translation[k]);
    s.needle->system().set_prescribed_increment(3 + k, ee_rotation[k]);
  }
  for (auto& t : s.tissues) {
    if (!t->respiration) continue;
    const Respiration& r = *t->respiration;
    auto u = [&](double time) { return 0.5 * (1.0 - std::cos(2.0 * std::numbers::pi * time / r.period + r.phase)); };
    const Vec3 du = (u(m_time + h) - u(m_time)) * r.amplitude;
    for (Index n : t->respiration_nodes)
      for (int k = 0; k < 3; ++k) t->object->system().set_prescribed_increment(3 * n + k, du[k]);
  }
  auto free_motion = [&s](int k) { s.object(s.free_motion_order[static_cast<std::size_t>(k)]).compute_free_motion(); };
  try {
    if (s.free_motion_workers) s.free_motion_workers->run(s.object_count(), free_motion);
    else
      for (int k = 0; k < s.object_count(); ++k) free_motion(k);
  } catch (const NumericalError& e) {
    throw NumericalError("step " + std::to_string(report.step) + " (t = " + std::to_string(report.time) + " s): " + e.what());
  }
  for (int o = 0; o < s.object_count(); ++o) {
    const FactorUpdateReport& u = s.object(o).factor_update_report();
    report.factor_age = std::max(report.factor_age, u.factor_age);
    report.cg_iterations += u.cg_iterations;
    report.factor_degraded = report.factor_degraded || u.degraded;
  }
  report.times.free_motion = ms_since(t0);

  // ---- 2. Collision, proximity and constraint rows (line 2) -----------------------------------------
  t0 = Clock::now();
  s.rows.clear();
  s.contacts.clear();
  free_positions(*s.needle, s.needle_free);
  const Index tip_node = s.needle_free.rows() - 1;
  const PointOnNeedle tip_point{tip_node - 1, 1.0};
  const Vec3 tip_free = s.needle_free.row(tip_node).transpose();
  const Vec3 tip_axis = (s.needle->state().positions.row(tip_node) - s.needle->state().positions.row(tip_node - 1)).transpose().normalized();
  auto lateral = [](const Vec3& axis) {
    const auto [a, b] = orthonormal_complement(axis);
    return std::array<Vec3, 2>{a, b};
  };
  // Tip against a surface not yet punctured: unilateral contact g = n·(tip − q) ≥ 0.
  auto contact = [&](SurfaceProximity& proximity, const Positions& free, int object, int surface_id) {
    proximity.update(free);
    const auto q = proximity.closest_point(tip_free, law.contact_distance + 0.05);
    if (!q || q->signed_distance > law.contact_distance) return;
    // Beyond the surface by more than a few mm: the tip is not at this surface (e.g. it passed it
    // elsewhere); no contact.
    if (q->signed_distance < -0.01) return;
    // The needle pushes along its axis: the contact normal is the tip axis (reversed), not the
    // normal of whichever face of the dimple is closest, which would push the tip sideways and
    // break the symmetry of a straight insertion.
    const Vec3 n = -tip_axis;
    PointOnTriangle p{q->triangle, q->barycentric, {}};
    for (int c = 0; c < 3; ++c) p.nodes[static_cast<std::size_t>(c)] = proximity.triangles()(q->triangle, c);
    const Index row = s.rows.add_point_pair_row(RowKind::unilateral, 0, tip_point, tip_free, object, p, q->point, n);
    s.contacts.push_back({row, surface_id, p});
    ++report.contact_rows;
  };
  if (s.skin) {
    free_positions(*s.skin->object, s.skin->free);
    if (!s.skin->punctured) contact(*s.skin->proximity, s.skin->free, s.skin_object(), -1);
  }
  for (std::size_t i = 0; i < s.tissues.size(); ++i) {
    TissueRuntime& t = *s.tissues[i];
    const int object = 1 + static_cast<int>(i);
    free_positions(*t.object, t.free);
    if (!t.punctured) {
      if (!s.skin || s.skin->punctured) contact(*t.proximity, t.free, object, static_cast<int>(i));
      continue;
    }
    // Tip cutting: laterally, the tip follows the material point it is cutting into.
    if (t.tip_anchor) {
      const auto dirs = lateral(tip_axis);
      s.rows.add_point_coincidence_rows(0, tip_point, tip_free, object, *t.tip_anchor,
                                        tetrahedron_point_position(t.free, *t.tip_anchor), dirs);
      report.tip_rows += 2;
    }
    // Shaft coupling points: the needle slides through them, 2 rows orthogonal to the needle.
    for (const PointInTetrahedron& c : t.couplings) {
      const Vec3 p = tetrahedron_point_position(t.free, c);
      const PolylinePoint q = closest_point_on_polyline(s.needle_free, p);
      if (q.segment == tip_node - 1 && q.s >= 1.0 - 1e-9) continue;  // behind the tip: handled by the tip rows
      const Vec3 axis = (s.needle_free.row(q.segment + 1) - s.needle_free.row(q.segment)).transpose().normalized();
      const auto dirs = lateral(axis);
      s.rows.add_point_coincidence_rows(0, PointOnNeedle{q.segment, q.s}, q.point, object, c, p, dirs);
      report.shaft_rows += 2;
      if (law.friction > 0) {
        // Axial friction: the needle material point that faced the coupling point at the start of
        // the step may slip along the axis only once the axial force reaches the bound (Tresca:
        // a constant bound in N per coupling point; docs/constraints.md).
        const PolylinePoint q0 = closest_point_on_polyline(s.needle->state().positions,
                                                           tetrahedron_point_position(t.object->state().positions, c));
        const PointOnNeedle start{q0.segment, q0.s};
        s.rows.add_point_pair_row(RowKind::friction, 0, start, needle_point_position(s.needle_free, start), object, c, p,
                                  axis, -1, law.friction);
        ++report.shaft_rows;
      }
    }
  }
  if (s.skin && s.skin->entry) {
    const Vec3 p = triangle_point_position(s.skin->free, *s.skin->entry);
    const PolylinePoint q = closest_point_on_polyline(s.needle_free, p);
    const Vec3 axis = (s.needle_free.row(q.segment + 1) - s.needle_free.row(q.segment)).transpose().normalized();
    const auto dirs = lateral(axis);
    s.rows.add_point_coincidence_rows(0, PointOnNeedle{q.segment, q.s}, q.point, s.skin_object(), *s.skin->entry, p, dirs);
    report.skin_rows += 2;
  }
  report.times.collision = ms_since(t0);

  // ---- 3. Compliance W = Σ H_n A_n⁻¹ H_nᵀ (line 3) --------------------------------------------------
  t0 = Clock::now();
  const Index m = s.rows.size();
  MatrixX& W = s.W;
  W.setZero(m, m);  // reallocates only when m differs from the last step's
  Impl::VirtualObjectives& v = s.virtual_objectives;
  if (v.needed) build_virtual_rows();
  const auto uses_isolated = [](ControlMethod c) { return c == ControlMethod::iso || c == ControlMethod::linearized; };
  const bool isolate_any = uses_isolated(m_scenario.control.method) || uses_isolated(m_scenario.control.cross_check) ||
                           system != nullptr;
  for (int o = 0; o < s.object_count(); ++o) {
    const auto u = static_cast<std::size_t>(o);
    SparseMatrix& H = s.H[u];
    s.rows.jacobian(o, H);
    // A prescribed DOF cannot be moved by a constraint force.
    const ImplicitEulerSystem& sys = s.object(o).system();
    H.prune([&](Index, Index col, double) { return !sys.is_fixed(col); });
    const SparseMatrix& H_O = isolate_any && s.H_O[u].rows() > 0 ? s.H_O[u] : s.no_objectives[u];
    const SparseMatrix& H_E = v.needed && v.H[u].rows() > 0 ? v.H[u] : s.no_objectives[u];
    s.W_O[u].setZero(s.H_O[u].rows(), m);
    if (v.needed) v.W[u].setZero(v.H[u].rows(), m);
    if (m == 0 || H.nonZeros() == 0) continue;
    ComplianceBackend& backend = s.backend(o);
    backend.set_factor(s.object(o).factor_view());
    // W and (Algorithm 1 line 4) W_O = H_O A⁻¹ Hᵀ in one pass over the factor; with [15]'s rows,
    // the extended compliance W_E = H_E A⁻¹ Hᵀ in the same pass (the rows stacked under H_O).
    if (H_E.rows() == 0) {
      backend.compute(H, H_O, s.W_n, s.W_O[u]);
    } else {
      SparseMatrix& stacked = s.H_stacked[u];
      if (H_O.rows() == 0) {
        backend.compute(H, H_E, s.W_n, v.W[u]);
      } else {
        Triplets t;
        for (const SparseMatrix* block : {&H_O, &H_E})
          for (Index c = 0; c < block->outerSize(); ++c)
            for (SparseMatrix::InnerIterator it(*block, c); it; ++it)
              t.emplace_back(static_cast<int>(it.row() + (block == &H_E ? H_O.rows() : 0)), static_cast<int>(c), it.value());
        stacked.resize(H_O.rows() + H_E.rows(), H.cols());
        stacked.setFromTriplets(t.begin(), t.end());
        backend.compute(H, stacked, s.W_n, s.W_stacked[u]);
        s.W_O[u] = s.W_stacked[u].topRows(H_O.rows());
        v.W[u] = s.W_stacked[u].bottomRows(H_E.rows());
      }
    }
    W += s.W_n;
  }
  if (v.needed) {
    v.W_total.setZero(objective_count(v.set), m);
    for (const MatrixX& part : v.W)
      if (part.rows() > 0) v.W_total += part;
  }
  report.times.compliance = ms_since(t0);

  if (m_scenario.control.method != ControlMethod::none) {
    t0 = Clock::now();
    run_inverse_loop(W, report);
    report.times.inverse = ms_since(t0);
  }
  if (s.in_step_command) {
    // A command received for this step (the direct simulation of DirectInverseSimulation): applied
    // exactly as Algorithm 1 line 14 applies the controller's command, see the header.
    // A command the controller already saturated is applied bit for bit (its limits met to rounding).
    const Vec6& received = *s.in_step_command;
    const bool within = received.head<3>().norm() <= limits.linear * h * (1 + 1e-12) &&
                        received.tail<3>().norm() <= limits.angular * h * (1 + 1e-12);
    const Vec6 command = within ? received : saturate(received, limits, h);
    s.in_step_command.reset();
    s.compute_base_response();
    s.apply_base_increment(command);
    report.command = command;
  }

  // ---- 4. Solve W λ = δ (line 16) ---------------------------------------------------------------------
  t0 = Clock::now();
  const ConstraintSolverOptions options = solver_options(m_scenario.solver);
  if (m > 0) {
    s.solver.solve(W, s.rows.violations(), s.rows.kinds(), s.rows.normal_rows(), s.rows.friction_coefficients(),
                   options, nullptr, report.solution);
  } else {
    report.solution = ConstraintSolution{};
    report.solution.lambda.resize(0);
    report.solution.status = SolveStatus::converged;  // nothing to solve
    report.solution.iterations = 0;
    report.solution.residual = 0;
  }
  report.times.solve = ms_since(t0);
  report.constraint_count = m;
  if (m > 0) {
    VectorX& g_after = s.g_after;  // linearized g after correction
    g_after.noalias() = W * report.solution.lambda;
    g_after -= s.rows.violations();
    for (Index r = 0; r < m; ++r)
      if (s.rows.kinds()[static_cast<std::size_t>(r)] == RowKind::bilateral)
        report.max_bilateral_violation = std::max(report.max_bilateral_violation, std::abs(g_after[r]));
  }
  if (system) {
    system->object_names.clear();
    system->A.clear();
    system->H.clear();
    for (int o = 0; o < s.object_count(); ++o) {
      system->object_names.push_back(s.object(o).name());
      system->A.push_back(s.object(o).system_matrix());
      system->H.push_back(s.H[static_cast<std::size_t>(o)]);
    }
    system->delta = s.rows.violations();
    system->W = W;
    system->lambda = report.solution.lambda;
    system->H_O = s.H_O;
    system->W_O = s.W_O;
  }

  // ---- 5. Correction dx = dx_free + A⁻¹ Hᵀ λ (line 17) and integration -------------------------------
  t0 = Clock::now();
  for (int o = 0; o < s.object_count(); ++o) {
    SimulatedObject& object = s.object(o);
    const SparseMatrix& H = s.H[static_cast<std::size_t>(o)];
    if (m == 0 || H.nonZeros() == 0 || report.solution.lambda.size() != m) {
      object.finish_step();
      continue;
    }
    VectorX& force = s.constraint_force[static_cast<std::size_t>(o)];
    force.noalias() = H.transpose() * report.solution.lambda;
    VectorX& correction = s.correction[static_cast<std::size_t>(o)];
    // The factor W was built from (with `async`, L_k, possibly steps old): the constraint solve and
    // the correction see one operator (docs/factorization.md "Asynchronous factor update").
    object.solver().solve(force, correction);
    object.finish_step(correction);
  }
  report.times.correction = ms_since(t0);
  // A diverged step (non-finite forces, an overflowing load) must not be reported as converged:
  // O(#nodes) per object, a few microseconds.
  for (int o = 0; o < s.object_count(); ++o) {
    const Positions& x = s.object(o).state().positions;
    if (x.allFinite()) continue;
    Index node = 0;
    while (node < x.rows() && x.row(node).allFinite()) ++node;
    throw NumericalError("step " + std::to_string(report.step) + " (t = " + std::to_string(report.time) +
                         " s): object '" + s.object(o).name() + "' has a non-finite position at node " +
                         std::to_string(node) + " after the correction: the simulation diverged");
  }
  if (!report.solution.lambda.allFinite())
    throw NumericalError("step " + std::to_string(report.step) + ": a constraint force (lambda) is not finite");

  // ---- Bookkeeping: puncture, tip anchor, coupling points ----------------------------------------------
  for (const auto& c : s.contacts) {
    const double force = report.solution.lambda.size() > c.row ? report.solution.lambda[c.row] : 0.0;
    report.contact_force = std::max(report.contact_force, force);
    const double threshold = c.surface < 0 && m_scenario.skin->puncture_force ? *m_scenario.skin->puncture_force : law.puncture_force;
    if (force < threshold) continue;
    if (c.surface < 0) {
      s.skin->punctured = true;
      s.skin->entry = c.point;
      report.events.push_back("puncture skin");
    } else {
      s.tissues[static_cast<std::size_t>(c.surface)]->punctured = true;
      report.events.push_back("puncture " + s.tissues[static_cast<std::size_t>(c.surface)]->name);
    }
  }
  const Vec3 tip = s.needle->state().positions.row(tip_node).transpose();
  for (auto& tp : s.tissues) {
    TissueRuntime& t = *tp;
    if (!t.punctured) continue;
    t.locator->update(t.object->state().positions);
    const auto at_tip = t.locator->locate(tip, 1e-9);
    if (!at_tip) {
      t.tip_anchor.reset();
      continue;
    }
    PointInTetrahedron anchor{at_tip->tetrahedron, at_tip->barycentric, {}};
    for (int c = 0; c < 4; ++c) anchor.nodes[static_cast<std::size_t>(c)] = t.mesh.tetrahedra(at_tip->tetrahedron, c);
    const double travel = t.tip_anchor ? (tip - tetrahedron_point_position(t.object->state().positions, *t.tip_anchor)).dot(tip_axis) : 0.0;
    t.travel_since_coupling += std::max(0.0, travel);
    if (t.couplings.empty() || t.travel_since_coupling >= law.constraint_spacing) {
      t.couplings.push_back(anchor);
      t.travel_since_coupling = 0.0;
      report.events.push_back("coupling point " + std::to_string(t.couplings.size()) + " in " + t.name);
    }
    t.tip_anchor = anchor;
  }

  // ---- Metrics -------------------------------------------------------------------------------------------
  report.tip = tip;
  report.tip_direction = (tip - s.needle->state().positions.row(tip_node - 1).transpose()).normalized();
  report.target = tip;
  if (m_scenario.trajectory) {
    const PathPoint target = s.target_at(*m_scenario.trajectory, report.time, s.path_end(s.tumour_position()));
    report.target = target.point;
    report.tip_angle = angle_between(target.tangent, report.tip_direction);
    report.rcm_distance = closest_point_on_polyline(s.needle->state().positions, m_scenario.trajectory->points.front()).distance;
  }
  report.tip_target_distance = (report.tip - report.target).norm();
  s.measured_target.reset();  // a measurement holds for its step only
  double stress_sum = 0;
  Index tets = 0;
  for (const auto& t : s.tissues) {
    t->tetrahedra->element_von_mises(t->object->state(), t->von_mises);  // = tissue_von_mises(i), in place
    stress_sum += t->von_mises.sum();
    tets += t->mesh.tetrahedra.rows();
  }
  report.mean_von_mises = tets ? stress_sum / static_cast<double>(tets) : 0.0;
  report.insertion_depth = s.inserted;

  m_time = report.time;
  m_step = report.step;
  return m_report;
}

void InsertionSimulation::build_virtual_rows() {
  Impl& s = *m_impl;
  Impl::VirtualObjectives& v = s.virtual_objectives;
  const TrajectorySpec& trajectory = *m_scenario.trajectory;
  // Linearized at collision detection: the needle at the start of the step, the target of the step's end.
  const Vec3 entry = trajectory.points.front();
  const Vec3 end = s.path_end(s.tumour_position());
  const PathPoint planned = s.path->planned_at(s.target_arc(trajectory, m_time + m_scenario.integration.time_step), s.path_chord);
  fill_objective_inputs(s.needle->state().positions, s.path->motion(entry, end).apply(planned), entry, v.at);
  VirtualObjectiveRows rows = virtual_objective_rows(v.at, v.set, 6);
  v.H[0] = std::move(rows.needle);
  v.free = std::move(rows.value);
  if (s.tumour) {
    // The target rides on the tumour's material point: ∂q_target/∂q_tumour (central differences of
    // the path's motion; exact for a translation-only dependence), then its barycentric selector.
    Mat3 M;
    constexpr double d = 1e-6;  // m
    for (int k = 0; k < 3; ++k)
      M.col(k) = (s.path->motion(entry, end + d * Vec3::Unit(k)).apply(planned).point -
                  s.path->motion(entry, end - d * Vec3::Unit(k)).apply(planned).point) / (2 * d);
    const MatrixX through = rows.target * M;
    v.H[static_cast<std::size_t>(s.tumour_object)] =
        SparseMatrix(through.sparseView()) * s.H_O[static_cast<std::size_t>(s.tumour_object)];
  }
  // The RCM point is the fixed initial entry: rows.rcm_point has no DOFs to act on.
}

void InsertionSimulation::run_inverse_loop(const MatrixX& W, StepReport& report) {
  Impl& s = *m_impl;
  Impl::InverseWorkspace& ws = s.inverse;  // every vector below is reused from step to step
  const ControlSpec& control = m_scenario.control;
  const TrajectorySpec& trajectory = *m_scenario.trajectory;
  const double h = m_scenario.integration.time_step;
  const Index m = s.rows.size();
  const Index nodes = s.needle->state().node_count();

  s.compute_base_response();
  ws.delta0 = s.rows.violations();
  const VectorX& delta0 = ws.delta0;

  // Objective inputs: needle nodes, target on the moving path (pinned at the entry and at the
  // tumour, moved by the tumour's motion within the step too), entry point.
  const Vec3 tumour_now = s.tumour_position();
  const Vec3 end_now = s.path_end(tumour_now);
  const PathPoint planned_target = s.path->planned_at(s.target_arc(trajectory, m_time + h), s.path_chord);
  const Vec3 entry = trajectory.points.front();
  const Positions& x = s.needle->state().positions;
  const VectorX& dx_free = s.needle->free_motion();
  auto inputs_from = [&](const Positions& needle_nodes, const Vec3& tumour, ObjectiveInputs& in) {
    fill_objective_inputs(needle_nodes, s.path->motion(entry, end_now + (tumour - tumour_now)).apply(planned_target), entry, in);
  };
  inputs_from(x, tumour_now, ws.at_start);
  const ObjectiveInputs& at_start = ws.at_start;

  const ConstraintSolverOptions options = solver_options(m_scenario.solver);
  ConstraintSolution& solution = ws.solution;
  Positions& needle_after = ws.needle_after;
  needle_after.resize(nodes, 3);
  VectorX& delta = ws.delta;
  ControlMethod method = control.method;
  auto objectives_into = [&](const Vec6& dX, VectorX& out) {
    // Algorithm 1 lines 8–11: violation, constraint solve, positions of the isolated DOFs, E.
    delta.noalias() = delta0 - s.HG * dX;  // noalias: no temporary for the product
    VectorX& lambda = ws.lambda;
    lambda.setZero(m);
    if (m > 0) {
      s.solver.solve(W, delta, s.rows.kinds(), s.rows.normal_rows(), s.rows.friction_coefficients(), options, nullptr, solution);
      lambda = solution.lambda;
    }
    VectorX& dx = ws.dx;
    dx.noalias() = dx_free + s.G * dX;
    if (method == ControlMethod::virtual_rows) {
      // [15]: E read from the extended constraint space, E(at) + H_E (dx_free(ΔX) + A⁻¹ Hᵀ λ).
      const Impl::VirtualObjectives& v = s.virtual_objectives;
      out = v.free;
      out.noalias() += v.H[0] * dx;
      if (m > 0) out.noalias() += v.W_total * lambda;
      return;
    }
    Vec3 tumour = tumour_now;
    if (method == ControlMethod::reprojection) {
      // [16]: the full correction over all DOFs of every object, then E.
      VectorX& needle_dx = ws.needle_dx;
      needle_dx = dx;
      if (m > 0 && s.H[0].nonZeros() > 0) {
        ws.needle_force.noalias() = s.H[0].transpose() * lambda;
        ws.needle_correction.resize(dx.size());
        s.needle->solver().solve(ws.needle_force, ws.needle_correction);
        needle_dx += ws.needle_correction;
      }
      for (Index i = 0; i < nodes; ++i) needle_after.row(i) = x.row(i) + needle_dx.segment<3>(6 * i).transpose();
      if (s.tumour) {
        SimulatedObject& t = s.object(s.tumour_object);
        VectorX& tissue_dx = ws.tissue_dx;
        tissue_dx = t.free_motion();
        const SparseMatrix& H = s.H[static_cast<std::size_t>(s.tumour_object)];
        if (m > 0 && H.nonZeros() > 0) {
          ws.tissue_force.noalias() = H.transpose() * lambda;
          ws.tissue_correction.resize(tissue_dx.size());
          t.solver().solve(ws.tissue_force, ws.tissue_correction);
          tissue_dx += ws.tissue_correction;
        }
        Positions& moved = ws.tissue_positions;
        moved = t.state().positions;
        for (Index i = 0; i < moved.rows(); ++i) moved.row(i) += tissue_dx.segment<3>(3 * i).transpose();
        tumour = tetrahedron_point_position(moved, *s.tumour);
      }
    } else {
      // The paper (eq. (8)): x_iso = x_free,O + W_O λ on the isolated DOFs only.
      VectorX& needle_iso = ws.needle_iso;
      needle_iso.noalias() = s.W_O[0] * lambda;
      for (Index i = 0; i < nodes; ++i)
        needle_after.row(i) = x.row(i) + dx.segment<3>(6 * i).transpose() + needle_iso.segment<3>(3 * i).transpose();
      if (s.tumour) {
        const SimulatedObject& t = s.object(s.tumour_object);
        Positions& free = ws.tissue_positions;
        free = t.state().positions;
        for (Index i = 0; i < free.rows(); ++i) free.row(i) += t.free_motion().segment<3>(3 * i).transpose();
        ws.tumour_iso.noalias() = s.W_O[static_cast<std::size_t>(s.tumour_object)] * lambda;
        tumour = tetrahedron_point_position(free, *s.tumour) + ws.tumour_iso;
      }
    }
    inputs_from(needle_after, tumour, ws.moved);
    if (method == ControlMethod::linearized)
      out = evaluate_linearized(at_start, ws.moved, control.objectives);  // first-order objectives (allocates)
    else
      evaluate_objectives(ws.moved, control.objectives, out);
  };

  if (s.virtual_objectives.needed) {
    Impl::VirtualObjectives& v = s.virtual_objectives;
    for (int o = 1; o < s.object_count(); ++o)
      if (v.H[static_cast<std::size_t>(o)].rows() > 0) v.free.noalias() += v.H[static_cast<std::size_t>(o)] * s.object(o).free_motion();
    // This step's subset of T by the tip's location (ObjectiveSubset::tip_location).
    const int location = s.tip_location();
    for (std::size_t r = 0; r < v.groups.size(); ++r) {
      const ObjectiveGroup g = v.groups[r];
      const bool active = control.virtual_method.objective_subset == ObjectiveSubset::all || location == 2 ||
                          g == ObjectiveGroup::position || (location == 1 && g == ObjectiveGroup::rcm);
      v.parameters.objective_weights[static_cast<Index>(r)] = active ? v.weights[static_cast<Index>(r)] : 0.0;
    }
  }
  const InverseParameters& parameters =
      control.method == ControlMethod::virtual_rows ? s.virtual_objectives.parameters : s.inverse_parameters;
  objectives_into(Vec6::Zero(), report.objectives);                                                          // line 5
  if (control.cross_check != ControlMethod::none) {
    method = control.cross_check;
    central_difference_jacobian(objectives_into, parameters.perturbation, report.cross_check_jacobian, ws.step);
    method = control.method;
  }
  central_difference_jacobian(objectives_into, parameters.perturbation, report.objective_jacobian, ws.step);  // lines 6–12
  const std::vector<int>& levels =
      control.method == ControlMethod::virtual_rows ? s.virtual_objectives.priority_levels : s.priority_levels;
  const RateLimits limits{m_scenario.robot.max_linear_speed, m_scenario.robot.max_angular_speed};
  if (levels.empty()) {
    const Vec6 step = damped_least_squares_step(report.objective_jacobian, report.objectives, parameters, ws.step);  // line 13
    report.command = saturate(step, limits, h, &report.command_saturated);
  } else {
    // By priority (docs/inverse_control.md §8): the steps solving levels 0…k, each with the lower
    // levels' weights set to 0, so that the rate limits cut the lowest levels first.
    const int top = *std::max_element(levels.begin(), levels.end());
    ws.cumulative.clear();
    for (int k = 0; k <= top; ++k) {
      if (std::find(levels.begin(), levels.end(), k) == levels.end()) continue;
      ws.masked = parameters;
      for (std::size_t r = 0; r < levels.size(); ++r)
        if (levels[r] > k) ws.masked.objective_weights[static_cast<Index>(r)] = 0.0;
      ws.cumulative.push_back(prioritized_least_squares_step(report.objective_jacobian, report.objectives, levels, ws.masked, ws.step));
    }
    report.command = saturate_by_priority(ws.cumulative, limits, h, &report.command_saturated);
  }

  // Line 14: send the pose; within the step its effect on the free motion and on δ is linear.
  s.apply_base_increment(report.command);
}

const SimulatedObject& InsertionSimulation::needle() const { return *m_impl->needle; }
std::size_t InsertionSimulation::tissue_count() const { return m_impl->tissues.size(); }
const SimulatedObject& InsertionSimulation::tissue(std::size_t i) const { return *m_impl->tissues.at(i)->object; }
const Mesh& InsertionSimulation::tissue_mesh(std::size_t i) const { return m_impl->tissues.at(i)->mesh; }
VectorX InsertionSimulation::tissue_von_mises(std::size_t i) const {
  const TissueRuntime& t = *m_impl->tissues.at(i);
  return t.tetrahedra->element_von_mises(t.object->state());
}
const SimulatedObject* InsertionSimulation::skin() const { return m_impl->skin ? m_impl->skin->object.get() : nullptr; }
const Mesh* InsertionSimulation::skin_mesh() const { return m_impl->skin ? &m_impl->skin->mesh : nullptr; }
bool InsertionSimulation::skin_punctured() const { return m_impl->skin && m_impl->skin->punctured; }
bool InsertionSimulation::tissue_punctured(std::size_t i) const { return m_impl->tissues.at(i)->punctured; }
std::string InsertionSimulation::backend_name() const { return m_impl->needle_backend->name(); }

Positions InsertionSimulation::current_path() const {
  const Impl& s = *m_impl;
  if (!s.path) return Positions(0, 3);
  const std::vector<Vec3>& planned = s.path->planned();
  const PathMotion motion = s.path->motion(planned.front(), s.path_end(s.tumour_position()));
  Positions out(static_cast<Index>(planned.size()), 3);
  for (std::size_t k = 0; k < planned.size(); ++k) out.row(static_cast<Index>(k)) = motion.apply({planned[k], Vec3::UnitZ()}).point.transpose();

  return out;
}

Positions InsertionSimulation::coupling_points() const {
  std::vector<Vec3> points;
  for (const auto& t : m_impl->tissues)
    for (const auto& c : t->couplings) points.push_back(tetrahedron_point_position(t->object->state().positions, c));
  if (m_impl->skin && m_impl->skin->entry)
    points.push_back(triangle_point_position(m_impl->skin->object->state().positions, *m_impl->skin->entry));
  Positions out(static_cast<Index>(points.size()), 3);
  for (std::size_t k = 0; k < points.size(); ++k) out.row(static_cast<Index>(k)) = points[k].transpose();
  return out;
}

}  // namespace isoneedle::host
