#pragma once
/// The direct simulation of a needle insertion built from a scenario: needle held by the end
/// effector, tissues, skin, and their interaction solved per step by the four-step
/// Lagrange-multiplier method (paper §II, eq. (1)–(2); docs/design.md §4). This class assembles the
/// scene from files (meshes, placement, node selectors, CHOLMOD solvers, compliance backends,
/// threads); the step itself is core's CoupledStep. The laws, their parameters and the sign of λ:
/// docs/constraints.md.
#include <array>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "isoneedle/core/compliance_backend.hpp"
#include "isoneedle/core/coupled_step.hpp"
#include "isoneedle/core/mesh.hpp"
#include "isoneedle/host/scenario.hpp"
#include "isoneedle/host/thread_budget.hpp"
#include "isoneedle/host/cholmod_system_solver.hpp"

namespace isoneedle::host {

// What a step reports and exports, and the end-effector pose: core types (core/coupled_step.hpp).
using isoneedle::EndEffectorPose;
using isoneedle::PhaseTimes;
using isoneedle::StepEvent;
using isoneedle::StepReport;
using isoneedle::StepSystem;

/// Creates a compliance backend for one object (the CPU reference by default).
using ComplianceBackendFactory = std::function<std::unique_ptr<ComplianceBackend>(const std::string& object_name)>;

class InsertionSimulation {
public:
  /// Loads the meshes and builds every object. Throws InputError for bad meshes or selectors
  /// that select nothing.
  explicit InsertionSimulation(const Scenario& scenario, ComplianceBackendFactory backends = {});
  ~InsertionSimulation();
  InsertionSimulation(const InsertionSimulation&) = delete;
  InsertionSimulation& operator=(const InsertionSimulation&) = delete;

  /// One time step: end-effector and respiration motion, free motion, collision and rows,
  /// compliance, constraint solve, correction, puncture and coupling-point bookkeeping.
  /// If `system` is given, the step's matrices are copied into it.
  const StepReport& step(StepSystem* system = nullptr);
  /// Algorithm 1 lines 1–14 only, up to the controller's command (CoupledStep::compute_command):
  /// what the inverse replica of a DirectInverseSimulation runs. The state does not advance.
  const StepReport& compute_command();

  /// The end effector's pose increment for the next step (translation m, rotation vector rad),
  /// saturated to the robot's rate limits (core saturate: scaled as a whole until both fit; the
  /// controller's own commands are saturated the same way, or by priority). Replaces the open-loop
  /// insertion of the scenario for that step. Throws InputError for a non-finite command (nothing is changed then).
  void command_end_effector(const Vec3& translation, const Vec3& rotation);

  /// The end effector's increment for the next step, applied the way Algorithm 1 line 14 applies
  /// the controller's own command: collision and constraint rows are built with the base where it
  /// is at the start of the step, then the free motion and δ are updated linearly,
  /// dx_free += G ΔX, δ −= H G ΔX with G = A⁻¹ ∂b/∂u (docs/design.md §6.3). This is how the direct
  /// simulation receives the inverse simulation's command (DirectInverseSimulation) and reproduces
  /// the in-step controller exactly. Translation m, rotation vector rad (world), rate-limited like
  /// command_end_effector. Throws InputError for a non-finite command (nothing is changed then).
  void command_end_effector_in_step(const Vec3& translation, const Vec3& rotation);

  /// The current end-effector pose (= the needle base node's pose), at the end of the last step.
  EndEffectorPose end_effector_pose() const;

  /// A measured robot pose that replaces the simulated base pose: the increment from the current
  /// pose to `measured` (translation p_m − p, rotation vector log(q_m q⁻¹), world frame) is applied
  /// as the base's prescribed motion of the next step, in addition to any command, and is NOT
  /// rate-limited (it is a measurement, not a request). A later call before the step replaces it.
  /// Throws InputError (state unchanged) for non-finite values or |‖q‖ − 1| > 1e-6.
  void set_end_effector_pose(const EndEffectorPose& measured);

  /// A measured position of the target (the trajectory's last point: tumour or fiducial, m, world)
  /// for the next step: the moving path (pinned at the entry point) ends there instead of at the
  /// modelled tumour; the controller steers to it and the report measures against it. Holds for
  /// one step (give it every period while it is tracked). Throws InputError for a non-finite
  /// position or one within 1e-6 m of the entry point (nothing is changed then).
  void set_measured_target(const Vec3& target);

  /// Makes this simulation the replica of `direct` (paper §III: the inverse simulation is a copy
  /// of the direct one): copies everything that defines the state at the start of a step —
  /// positions, orientations and velocities of every object, puncture flags, coupling points,
  /// tip anchors and travel since the last coupling point, the skin entry point, pending commands
  /// and measured EE increment, open-loop insertion progress, time, step count, the last report and
  /// the warm-start λ. Both must be built from the same scenario geometry (same objects and node
  /// counts; the control section and compliance backends may differ). Throws InputError otherwise
  /// (nothing is changed then).
  void copy_state_from(const InsertionSimulation& direct);

  double time() const;
  int step_count() const;
  const Scenario& scenario() const { return m_scenario; }
  /// The threads this simulation uses (thread_budget() of the scenario on available_cpus(); the
  /// BLAS team is applied process-wide when the simulation is made).
  const ThreadBudget& threads() const { return m_threads; }
  const SimulatedObject& needle() const;
  std::size_t tissue_count() const;
  const SimulatedObject& tissue(std::size_t i) const;
  const Mesh& tissue_mesh(std::size_t i) const;  ///< placed in world coordinates, m
  /// von Mises stress per tetrahedron of tissue i, Pa.
  VectorX tissue_von_mises(std::size_t i) const;
  const SimulatedObject* skin() const;
  /// The skin mesh placed in world coordinates (m), or null without skin.
  const Mesh* skin_mesh() const;
  bool skin_punctured() const;
  bool tissue_punctured(std::size_t i) const;
  /// Coupling points (world positions, m) of all tissues and the skin, for output.
  Positions coupling_points() const;
  /// The force the needle exerts on the tissue at each coupling point in the last step (N, world;
  /// rows as in coupling_points(), zero for a point the last step had no rows for).
  Positions coupling_forces() const;
  /// The planned trajectory as it is now (docs/inverse_control.md "The moving path"): its planned
  /// points moved by the similarity that pins the first at the entry point and the last at the
  /// tumour's material point (a measured target holds for its step only), one row per point; 0 rows
  /// without a trajectory.
  Positions current_path() const;
  const StepReport& last_report() const;
  std::string backend_name() const;

  /// The coupled step (core), e.g. for its interaction and controller.
  const CoupledStep& coupled_step() const;

private:
  struct Impl;
  std::unique_ptr<Impl> m_impl;
  Scenario m_scenario;
  ThreadBudget m_threads;
};

/// Applies a placement (unit, scale, rotation, translation) to file-unit vertices: metres, world frame.
Positions place_vertices(const Positions& file_vertices, const MeshPlacement& placement);

/// 0-based node indices selected by `selector` among `positions` (world, m); `region_nodes` gives
/// the nodes of elements per region tag (for Kind::region). Throws InputError (where = `where`)
/// if the selection is empty or a node index is out of range.
std::vector<Index> select_nodes(const NodeSelector& selector, const Positions& positions, const Mesh& mesh,
                                const std::string& where);

}  // namespace isoneedle::host
