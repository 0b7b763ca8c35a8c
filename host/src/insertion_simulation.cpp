#include "isoneedle/host/insertion_simulation.hpp"

#include <algorithm>
#include <optional>
#include <set>

#include <fmt/format.h>

#include "isoneedle/core/corotational_membrane.hpp"
#include "isoneedle/core/corotational_tetrahedra.hpp"
#include "isoneedle/core/cpu_compliance_backend.hpp"
#include "isoneedle/core/error.hpp"
#include "isoneedle/host/mesh_reader.hpp"
#include "worker_pool.hpp"

namespace isoneedle::host {
namespace {

/// Runs `build` (the force fields and the system of one object's mesh); an InputError it throws
/// about an element or a node ("element 3: ...", "node 64: ...") is thrown again naming the mesh
/// file and the object, so that the message says where the element is.
template <class Build>
void naming_the_mesh(const std::filesystem::path& file, const std::string& object, Build&& build) {
  try {
    build();
  } catch (const InputError& e) {
    throw InputError(file.string() + " (" + object + ")", e.what());
  }
}

ConstraintSolverOptions solver_options(const ConstraintSolverSpec& spec) {
  ConstraintSolverOptions options;
  options.max_iterations = spec.max_iterations;
  options.tolerance = spec.tolerance;
  options.time_limit_ms = spec.time_limit_ms;
  return options;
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

/// What the scene is built of and owns (the coupled step borrows it): objects, their compliance
/// backends, the world meshes and the thread pools.
struct InsertionSimulation::Impl {
  struct Tissue {
    Mesh mesh;  // world, m
    const CorotationalTetrahedra* tetrahedra = nullptr;
    std::unique_ptr<SimulatedObject> object;
    std::unique_ptr<ComplianceBackend> backend;
    std::unique_ptr<WorkerPool> assembly;  // the scenario's assembly_threads > 1: element-parallel assembly
    std::unique_ptr<SimulatedObject> reference;  // output.net_stress: the needle-free copy
  };
  std::unique_ptr<SimulatedObject> needle;
  std::unique_ptr<ComplianceBackend> needle_backend;
  std::vector<Tissue> tissues;
  std::optional<Mesh> skin_mesh;
  std::unique_ptr<SimulatedObject> skin;
  std::unique_ptr<ComplianceBackend> skin_backend;
  std::unique_ptr<WorkerPool> free_motion_workers;
  std::unique_ptr<CoupledStep> step;  // last: borrows everything above
};

InsertionSimulation::InsertionSimulation(const Scenario& scenario, ComplianceBackendFactory backends)
    : m_impl(std::make_unique<Impl>()), m_scenario(scenario), m_threads(thread_budget(scenario, available_cpus())) {
  const std::string file = scenario.source.filename().string();
  // The controller's own model differs from the world only in a replica (DirectInverseSimulation
  // applies control.model to its inverse simulation): in the world's step it would be the world.
  if (!scenario.controller_model.exact())
    throw InputError(file + ":/control/model",
                     "the controller's model errors and imaging stream need a replica (isoneedle run|study --replica)");
  apply_blas_threads(m_threads);
  if (!backends) backends = [](const std::string&) { return std::make_unique<CpuComplianceBackend>(); };
  Impl& s = *m_impl;
  const ImplicitEulerParameters& integration = scenario.integration;
  CoupledScene scene;
  auto interaction = std::make_unique<NeedleTissueInteraction>(
      scenario.interaction, scenario.skin ? scenario.skin->puncture_force : std::optional<double>{});

  // Needle, base node held by the end effector (6 prescribed DOFs).
  const NeedleSpec& ns = scenario.needle;
  ObjectState needle_rest = straight_needle_state(ns.base, ns.direction, ns.parameters);
  scene.insertion_axis = ns.direction.normalized();
  std::vector<std::unique_ptr<ForceField>> needle_fields;
  needle_fields.push_back(std::make_unique<CorotationalBeams>(needle_beams(needle_rest, ns.parameters)));
  const CholmodOptions factor_options{.kind = scenario.factorization, .openmp = scenario.factorization_openmp};
  s.needle = make_simulated_object("needle", needle_rest, std::move(needle_fields), integration, factor_options);
  s.needle->system().fix_node(0);
  s.needle_backend = backends("needle");
  scene.objects.push_back(s.needle.get());
  scene.backends.push_back(s.needle_backend.get());

  s.tissues.reserve(scenario.tissues.size());
  for (std::size_t i = 0; i < scenario.tissues.size(); ++i) {
    const TissueSpec& ts = scenario.tissues[i];
    const std::string where = file + ":/tissues/" + std::to_string(i);
    Impl::Tissue& t = s.tissues.emplace_back();
    t.mesh = read_mesh(ts.mesh.file);
    if (t.mesh.tetrahedra.rows() == 0) throw InputError(ts.mesh.file.string(), "expected a tetrahedral mesh, found no tetrahedra");
    t.mesh.vertices = place_vertices(t.mesh.vertices, ts.mesh);
    if (ts.mesh.rotation.toRotationMatrix().determinant() < 0) throw InputError(where + "/mesh", "rotation must be proper");
    ObjectState rest;
    rest.positions = t.mesh.vertices;
    auto make_tissue = [&](const std::string& name, const CorotationalTetrahedra** elements) {
      std::unique_ptr<SimulatedObject> object;
      naming_the_mesh(ts.mesh.file, "tissue '" + ts.name + "'", [&] {
        auto tets = std::make_unique<CorotationalTetrahedra>(t.mesh.vertices, t.mesh.tetrahedra, ts.material);
        if (elements) *elements = tets.get();
        std::vector<std::unique_ptr<ForceField>> fields;
        fields.push_back(std::move(tets));
        object = make_simulated_object(name, rest, std::move(fields), integration, factor_options, scenario.factor_update);
      });
      return object;
    };
    t.object = make_tissue(ts.name, &t.tetrahedra);
    if (scenario.output.net_stress) t.reference = make_tissue(ts.name + " (needle-free)", nullptr);
    if (m_threads.assembly > 1) {
      t.assembly = std::make_unique<WorkerPool>(m_threads.assembly);
      t.object->system().set_task_runner(t.assembly.get());
      if (t.reference) t.reference->system().set_task_runner(t.assembly.get());
    }
    const std::vector<Index> fixed = select_nodes(ts.fixed, t.mesh.vertices, t.mesh, where + "/fixed");
    for (Index n : fixed) t.object->system().fix_node(n);
    std::optional<RespirationMotion> respiration;
    if (ts.respiration) {
      const Respiration& r = *ts.respiration;
      respiration = RespirationMotion{select_nodes(r.nodes, t.mesh.vertices, t.mesh, where + "/respiration/nodes"),
                                      r.amplitude, r.period, r.phase};
      // A node is held still or moved by the respiration, not both (which would win is arbitrary).
      const std::set<Index> held(fixed.begin(), fixed.end());
      for (Index n : respiration->nodes)
        if (held.contains(n))
          throw InputError(where + "/respiration/nodes",
                           fmt::format("node {} is also selected by {}/fixed: a node is either fixed or driven by the respiration", n, where));
      for (Index n : respiration->nodes) t.object->system().fix_node(n);
    }
    if (t.reference) {
      for (Index n : fixed) t.reference->system().fix_node(n);
      if (respiration)
        for (Index n : respiration->nodes) t.reference->system().fix_node(n);
      scene.reference_tissues.push_back(t.reference.get());
    }
    t.backend = backends(ts.name);
    interaction->add_tissue(ts.name, 1 + static_cast<int>(i), t.mesh.vertices, t.mesh.tetrahedra);
    scene.objects.push_back(t.object.get());
    scene.backends.push_back(t.backend.get());
    scene.tissue_elements.push_back(t.tetrahedra);
    scene.respiration.push_back(std::move(respiration));
  }

  if (scenario.skin) {
    const SkinSpec& ks = *scenario.skin;
    Mesh& mesh = s.skin_mesh.emplace(read_mesh(ks.mesh.file));
    if (mesh.triangles.rows() == 0) throw InputError(ks.mesh.file.string(), "expected a triangle surface for the skin, found no triangles");
    mesh.vertices = place_vertices(mesh.vertices, ks.mesh);
    ObjectState rest;
    rest.positions = mesh.vertices;
    naming_the_mesh(ks.mesh.file, "the skin", [&] {
      std::vector<std::unique_ptr<ForceField>> fields;
      fields.push_back(std::make_unique<CorotationalMembrane>(mesh.vertices, mesh.triangles, ks.material));
      // The skin's factor is always of the step's own A (docs/factorization.md "Asynchronous
      // factor update": a membrane has no stiffness normal to its plane, a stale factor is a poor
      // model of its A); made between steps (`ahead`) where the thread budget says so.
      FactorUpdateOptions skin_update;
      if (m_threads.skin_ahead) skin_update.mode = FactorUpdateMode::ahead;
      s.skin = make_simulated_object("skin", rest, std::move(fields), integration, factor_options, skin_update);
    });
    for (Index n : select_nodes(ks.fixed, mesh.vertices, mesh, file + ":/skin/fixed")) s.skin->system().fix_node(n);
    s.skin_backend = backends("skin");
    interaction->set_skin(1 + static_cast<int>(s.tissues.size()), mesh.vertices, mesh.triangles);
    scene.objects.push_back(s.skin.get());
    scene.backends.push_back(s.skin_backend.get());
    scene.has_skin = true;
  }

  CoupledStepSettings settings;
  settings.time_step = integration.time_step;
  settings.robot = scenario.robot;
  settings.solver = solver_options(scenario.solver);
  settings.control = scenario.control;
  settings.trajectory = scenario.trajectory;
  settings.where = file;
  if (scenario.trajectory && !scenario.trajectory->target_tissue.empty()) {
    // The trajectory's end rides on a material point of its target tissue (the tumour).
    for (std::size_t i = 0; i < s.tissues.size(); ++i) {
      if (scenario.tissues[i].name != scenario.trajectory->target_tissue) continue;
      const Vec3 target = scenario.trajectory->points.back();
      const auto at = interaction->tissue_locator(i).locate_nearest(target);
      if (!at || at->distance > 1e-3)
        throw InputError(file + ":/trajectory/points",
                         "the last point (the target) is not inside tissue '" + scenario.tissues[i].name + "'");
      PointInTetrahedron p{at->tetrahedron, at->barycentric, {}};
      for (int c = 0; c < 4; ++c) p.nodes[static_cast<std::size_t>(c)] = s.tissues[i].mesh.tetrahedra(at->tetrahedron, c);
      settings.tumour = TumourPoint{1 + static_cast<int>(i), static_cast<int>(i), p,
                                    target - tetrahedron_point_position(s.tissues[i].mesh.vertices, p)};
    }
  }
  const int threads = std::min(static_cast<int>(scene.objects.size()), m_threads.free_motion);
  if (threads > 1) {
    s.free_motion_workers = std::make_unique<WorkerPool>(threads);
    scene.free_motion_runner = s.free_motion_workers.get();
  }
  s.step = std::make_unique<CoupledStep>(std::move(scene), std::move(interaction), std::move(settings));
}

InsertionSimulation::~InsertionSimulation() = default;

const StepReport& InsertionSimulation::step(StepSystem* system) { return m_impl->step->step(system); }
const StepReport& InsertionSimulation::compute_command() { return m_impl->step->compute_command(); }
void InsertionSimulation::command_end_effector(const Vec3& translation, const Vec3& rotation) {
  m_impl->step->command_end_effector(translation, rotation);
}
void InsertionSimulation::command_end_effector_in_step(const Vec3& translation, const Vec3& rotation) {
  m_impl->step->command_end_effector_in_step(translation, rotation);
}
EndEffectorPose InsertionSimulation::end_effector_pose() const { return m_impl->step->end_effector_pose(); }
void InsertionSimulation::set_end_effector_pose(const EndEffectorPose& measured) { m_impl->step->set_end_effector_pose(measured); }
void InsertionSimulation::set_measured_target(const Vec3& target) { m_impl->step->set_measured_target(target); }
void InsertionSimulation::copy_state_from(const InsertionSimulation& direct) {
  if (&direct == this) return;
  m_impl->step->copy_state_from(*direct.m_impl->step);
}

double InsertionSimulation::time() const { return m_impl->step->time(); }
int InsertionSimulation::step_count() const { return m_impl->step->step_count(); }
const StepReport& InsertionSimulation::last_report() const { return m_impl->step->last_report(); }
const CoupledStep& InsertionSimulation::coupled_step() const { return *m_impl->step; }
const SimulatedObject& InsertionSimulation::needle() const { return *m_impl->needle; }
std::size_t InsertionSimulation::tissue_count() const { return m_impl->tissues.size(); }
const SimulatedObject& InsertionSimulation::tissue(std::size_t i) const { return *m_impl->tissues.at(i).object; }
const Mesh& InsertionSimulation::tissue_mesh(std::size_t i) const { return m_impl->tissues.at(i).mesh; }
VectorX InsertionSimulation::tissue_von_mises(std::size_t i) const {
  const Impl::Tissue& t = m_impl->tissues.at(i);
  return t.tetrahedra->element_von_mises(t.object->state());
}
const SimulatedObject* InsertionSimulation::skin() const { return m_impl->skin.get(); }
const Mesh* InsertionSimulation::skin_mesh() const { return m_impl->skin_mesh ? &*m_impl->skin_mesh : nullptr; }
bool InsertionSimulation::skin_punctured() const { return m_impl->step->interaction().skin_punctured(); }
bool InsertionSimulation::tissue_punctured(std::size_t i) const { return m_impl->step->interaction().tissue_punctured(i); }
std::string InsertionSimulation::backend_name() const { return m_impl->needle_backend->name(); }
Positions InsertionSimulation::current_path() const { return m_impl->step->current_path(); }
Positions InsertionSimulation::coupling_points() const { return m_impl->step->coupling_points(); }
Positions InsertionSimulation::coupling_forces() const { return m_impl->step->coupling_forces(); }

}  // namespace isoneedle::host
