#pragma once
/// The direct simulation of a needle insertion: needle held by the end effector, tissues, skin, and
/// their interaction solved per step by the four-step Lagrange-multiplier method (paper §II, eq. (1)–(2);
/// docs/design.md §4). The laws, their parameters and the sign of λ: docs/constraints.md.
#include <array>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "isoneedle/core/compliance_backend.hpp"
#include "isoneedle/core/constraint_rows.hpp"
#include "isoneedle/core/constraint_solver.hpp"
#include "isoneedle/core/mesh.hpp"
#include "isoneedle/host/scenario.hpp"
#include "isoneedle/host/cholmod_system_solver.hpp"

namespace isoneedle::host {

/// Wall time of each phase of the last step, ms (steady_clock).
struct PhaseTimes {
  double free_motion = 0;  ///< assemble + factorize + solve, all objects (Algorithm 1 line 1)
  double collision = 0;    ///< proximity queries and constraint rows (line 2)
  double compliance = 0;   ///< W = Σ H A⁻¹ Hᵀ (line 3)
  double solve = 0;        ///< W λ = δ (line 16)
  double correction = 0;   ///< dx = dx_free + A⁻¹ Hᵀ λ and integration (line 17)
  double inverse = 0;      ///< the inverse loop: W_O (line 4) and the 12 perturbations (lines 5–13)
  double total() const { return free_motion + collision + compliance + inverse + solve + correction; }
};

/// What one step did and measured.
struct StepReport {
  int step = 0;
  double time = 0;                 ///< s, at the end of the step
  Vec3 tip = Vec3::Zero();         ///< needle tip position, m
  Vec3 tip_direction = Vec3::Zero();
  Vec3 target = Vec3::Zero();      ///< current target on the trajectory, m (tip if none)
  double tip_target_distance = 0;  ///< m
  double tip_angle = 0;            ///< rad, tip direction vs trajectory tangent at the target
  /// m, distance from the RCM point (the trajectory's entry point) to the needle's centreline: how
  /// far the shaft has left the remote centre of motion (before the tip reaches the entry, the
  /// distance from the tip to it).
  double rcm_distance = 0;
  double mean_von_mises = 0;       ///< Pa, mean over all tetrahedra of all tissues
  Index constraint_count = 0;
  int contact_rows = 0, tip_rows = 0, shaft_rows = 0, skin_rows = 0;
  double contact_force = 0;        ///< N, largest λ of the puncture-contact rows
  ConstraintSolution solution;
  double max_bilateral_violation = 0;  ///< m, |g| of bilateral rows after correction (linearized)
  double insertion_depth = 0;      ///< m travelled by the end effector along the insertion axis
  PhaseTimes times;
  /// Inverse control (when the scenario has a controller): objective values ē at the start of the
  /// step (paper eq. (7), active entries), the objective Jacobian J (`#objectives by 6`, eq. (5)),
  /// and the end-effector command ΔX applied (m, rad), after saturation.
  VectorX objectives;
  MatrixX objective_jacobian;
  MatrixX cross_check_jacobian;  ///< with ControlSpec::cross_check, the same J by that method
  Eigen::Matrix<double, 6, 1> command = Eigen::Matrix<double, 6, 1>::Zero();
  bool command_saturated = false;
  std::vector<std::string> events;  ///< e.g. "puncture skin", "coupling point 3 in liver"
  /// The factor update of the objects (Scenario::factor_update): the oldest factor age in steps,
  /// the CG iterations summed over objects, and whether an object had to wait for (or make) a
  /// fresh factor on the step's thread (`async`; zero / false with `sync`).
  int factor_age = 0;
  int cg_iterations = 0;
  bool factor_degraded = false;
};

/// The matrices of one step, for export and inspection (paper eq. (1)–(2)).
struct StepSystem {
  std::vector<std::string> object_names;
  std::vector<SparseMatrix> A;  ///< per object, `#dofs by #dofs`
  std::vector<SparseMatrix> H;  ///< per object, `m by #dofs` (columns of fixed DOFs removed)
  VectorX delta;                ///< `m`
  MatrixX W;                    ///< `m by m`
  VectorX lambda;               ///< `m`, N
  /// Isolated objective constraints (paper §III-B, eq. (8)): per object, the selector H_O
  /// (`#objective DOFs by #dofs`, 0 rows for an object no objective reads) and W_O = H_O A⁻¹ Hᵀ
  /// (`#objective DOFs by m`, m/N). Filled whenever a system is requested, controller on or off.
  std::vector<SparseMatrix> H_O;
  std::vector<MatrixX> W_O;  ///< per object, H_O A⁻¹ Hᵀ
};

/// The pose of the end effector, which rigidly holds the needle base node (docs/design.md §4.4): the base
/// node's position (m, world) and its frame's orientation (unit quaternion, world ← node frame;
/// the node frame's x axis is the needle axis at the base, core/needle.hpp).
struct EndEffectorPose {
  Vec3 position = Vec3::Zero();
  Quat orientation = Quat::Identity();
};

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

  double time() const { return m_time; }
  int step_count() const { return m_step; }
  const Scenario& scenario() const { return m_scenario; }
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
  /// The planned trajectory as it is now (docs/inverse_control.md "The moving path"): its planned
  /// points moved by the similarity that pins the first at the entry point and the last at the
  /// tumour's material point (a measured target holds for its step only), one row per point; 0 rows
  /// without a trajectory.
  Positions current_path() const;
  const StepReport& last_report() const { return m_report; }
  std::string backend_name() const;

private:
  /// Algorithm 1 lines 5–14 inside the step, after W and W_O: the objective Jacobian by 12
  /// perturbations of the end-effector pose, the damped least-squares command, and its effect on
  /// the needle's free motion and on δ.
  void run_inverse_loop(const MatrixX& W, StepReport& report);
  void build_virtual_rows();  // [15]'s objective rows H_E of this step (method virtual)

  struct Impl;
  std::unique_ptr<Impl> m_impl;
  Scenario m_scenario;
  double m_time = 0;
  int m_step = 0;
  StepReport m_report;
};

/// Applies a placement (unit, scale, rotation, translation) to file-unit vertices: metres, world frame.
Positions place_vertices(const Positions& file_vertices, const MeshPlacement& placement);

/// 0-based node indices selected by `selector` among `positions` (world, m); `region_nodes` gives
/// the nodes of elements per region tag (for Kind::region). Throws InputError (where = `where`)
/// if the selection is empty or a node index is out of range.
std::vector<Index> select_nodes(const NodeSelector& selector, const Positions& positions, const Mesh& mesh,
                                const std::string& where);

}  // namespace isoneedle::host
