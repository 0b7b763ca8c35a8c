#pragma once
/// One time step of a needle insertion scene: the four-step Lagrange-multiplier method over the
/// needle, the tissues and the skin (paper §II, eq. (1)–(2); docs/design.md §4), with the inverse
/// controller inside it (Algorithm 1; docs/design.md §6.3 maps each line to its code), as named
/// phases:
///
///   prescribe      end-effector command (rate-limited), measured pose, respiration
///   free_motion    line 1   assemble, factorize (or take the current factor) and solve, per object
///   build_rows     line 2   NeedleTissueInteraction::build_rows
///   compliance     line 3–4 W = Σ H A⁻¹ Hᵀ with W_O = H_O A⁻¹ Hᵀ (and [15]'s W_E) in one backend call per object
///   control        line 5–14 InverseController::step, or a command received for this step
///   solve          line 16  W λ = δ
///   correct        line 17  dx = dx_free + A⁻¹ Hᵀ λ, integration, a check for divergence
///   bookkeeping             NeedleTissueInteraction::update (puncture, coupling points) and metrics
#include <cstdint>
#include <functional>
#include <limits>
#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include <Eigen/Geometry>

#include "isoneedle/core/compliance_backend.hpp"
#include "isoneedle/core/constraint_rows.hpp"
#include "isoneedle/core/constraint_solver.hpp"
#include "isoneedle/core/corotational_tetrahedra.hpp"
#include "isoneedle/core/inverse_controller.hpp"
#include "isoneedle/core/needle_tissue_interaction.hpp"
#include "isoneedle/core/simulated_object.hpp"
#include "isoneedle/core/task_runner.hpp"

namespace isoneedle {

/// Wall time of each phase of the last step, ms (steady_clock).
struct PhaseTimes {
  double free_motion = 0;  ///< assemble + factorize + solve, all objects (Algorithm 1 line 1)
  double collision = 0;    ///< proximity queries and constraint rows (line 2)
  /// W = Σ H A⁻¹ Hᵀ (line 3) and, when the method or the cross-check uses isolated objective
  /// constraints, W_O = Σ H_O A⁻¹ Hᵀ (line 4); the predictor's objective rows ([15]) and their
  /// W_E are built here too.
  double compliance = 0;
  double solve = 0;        ///< W λ = δ (line 16)
  double correction = 0;   ///< dx = dx_free + A⁻¹ Hᵀ λ and integration (line 17)
  /// The controller's step (lines 5–14, docs/design.md §6.3): the base response G, E and its 12
  /// perturbations, the Jacobian, ΔX and its application; W_O is not in it (`compliance`). With a direct/inverse replica, the replica's whole
  /// step (its PhaseTimes::total()).
  double inverse = 0;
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
  /// With a needle-free reference scene (CoupledScene::reference_tissues): the same mean in the
  /// reference (same meshes, gravity, fixed nodes and respiration, no needle) and the net stress,
  /// mean_von_mises − mean_von_mises_reference, the part the needle causes (paper Fig. 9's
  /// quantity without the tissue's own weight). NaN without a reference.
  double mean_von_mises_reference = std::numeric_limits<double>::quiet_NaN();
  double mean_von_mises_net = std::numeric_limits<double>::quiet_NaN();
  Index constraint_count = 0;
  int contact_rows = 0, tip_rows = 0, shaft_rows = 0, skin_rows = 0;
  double contact_force = 0;        ///< N, largest λ of the puncture-contact rows
  ConstraintSolution solution;
  double max_bilateral_violation = 0;  ///< m, |g| of bilateral rows after correction (linearized)
  double insertion_depth = 0;      ///< m travelled by the end effector along the insertion axis
  PhaseTimes times;
  /// Inverse control (when the scenario has a controller): objective values ē at the start of the
  /// step (paper eq. (7), active entries), the objective Jacobian J (`#objectives by 6`, eq. (5)),
  /// and the end-effector command ΔX applied (m, rad), after saturation; `command_computed` is
  /// the controller's command of this step, applied control.latency_steps steps later (the same as
  /// `command` without latency).
  VectorX objectives;
  MatrixX objective_jacobian;
  MatrixX cross_check_jacobian;  ///< with ControlSpec::cross_check, the same J by that method
  Eigen::Matrix<double, 6, 1> command = Eigen::Matrix<double, 6, 1>::Zero();
  Eigen::Matrix<double, 6, 1> command_computed = Eigen::Matrix<double, 6, 1>::Zero();
  bool command_saturated = false;
  std::vector<StepEvent> events;  ///< e.g. puncture of the skin, coupling point 3 in the liver
  /// The factor update of the objects (Scenario::factor_update): the oldest factor age in steps,
  /// the CG iterations summed over objects, and whether an object had to wait for (or make) a
  /// fresh factor on the step's thread (`async`; zero / false with `sync`).
  int factor_age = 0;
  int cg_iterations = 0;
  bool factor_degraded = false;
  /// The longest time one object's free motion waited this step for its background factorization
  /// or made its factor itself (FactorUpdateReport::wait_ms), ms; 0 with `sync`.
  double factor_wait_ms = 0;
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

/// The robot's end effector: rate limits, and the open-loop motion used when no controller runs:
/// insertion along the needle's initial axis at `insertion_speed` from `start_time` until
/// `insertion_depth` has been travelled.
struct RobotSpec {
  double max_linear_speed = 0.05;   ///< m/s (paper: 50 mm/s)
  double max_angular_speed = 0.2;   ///< rad/s (paper: 0.2 rad/s)
  double insertion_speed = 0.005;   ///< m/s
  double start_time = 0.0;          ///< s
  double insertion_depth = 0.05;    ///< m
};

/// Respiration of a tissue: a prescribed periodic displacement of its attachment `nodes`,
/// u(t) = amplitude · ½ (1 − cos(2π t / period + phase)).
struct RespirationMotion {
  std::vector<Index> nodes;
  Vec3 amplitude = Vec3::Zero();  ///< m
  double period = 4.0;            ///< s
  double phase = 0.0;             ///< rad
};

/// The objects of a scene, borrowed (the caller owns them and keeps them alive): the needle first
/// (its base node's 6 DOFs prescribed by the end effector), then the tissues, then the skin if any.
struct CoupledScene {
  std::vector<SimulatedObject*> objects;
  std::vector<ComplianceBackend*> backends;  ///< per object
  std::vector<const CorotationalTetrahedra*> tissue_elements;  ///< per tissue: its von Mises stress
  std::vector<std::optional<RespirationMotion>> respiration;   ///< per tissue
  /// Per tissue, or empty: a copy of it (same mesh, material, fixed nodes, system settings) that
  /// no needle touches, stepped beside it with the same respiration; its stress is the reference
  /// of StepReport::mean_von_mises_net. The caller owns them.
  std::vector<SimulatedObject*> reference_tissues;
  bool has_skin = false;
  Vec3 insertion_axis = Vec3::UnitZ();  ///< the needle's initial axis (open-loop insertion, depth)
  /// The free motion of the objects, largest first, on this runner (null: in order on the caller's
  /// thread). The objects share nothing until the constraint rows, so the result does not depend on it.
  TaskRunner* free_motion_runner = nullptr;
};

/// What a scene's steps follow besides its objects.
struct CoupledStepSettings {
  double time_step = 0.02;  ///< s (the objects' ImplicitEulerParameters::time_step)
  RobotSpec robot;
  ConstraintSolverOptions solver;
  ControlSpec control;
  std::optional<TrajectorySpec> trajectory;
  std::optional<TumourPoint> tumour;  ///< the trajectory's carrier, if any
  std::string where;                  ///< names the scene in errors (e.g. the scenario file)
};

class CoupledStep {
public:
  /// `interaction` must have the scene's tissues and skin. Throws InputError for a bad trajectory
  /// or a controller without one.
  CoupledStep(CoupledScene scene, std::unique_ptr<NeedleTissueInteraction> interaction, CoupledStepSettings settings);

  /// One time step (the phases above). If `system` is given, the step's matrices are copied into it.
  /// Throws NumericalError (naming the step) if an object's system is not SPD or the step diverged.
  /// A throw before the correction (anything but divergence) changes no state: the pending
  /// commands and the insertion progress are restored, time and step count stay.
  const StepReport& step(StepSystem* system = nullptr);
  /// Only what the inverse replica of a direct/inverse pair needs (paper §III): Algorithm 1 lines
  /// 1–14, up to the command, whose report it returns (times.solve and times.correction 0). No
  /// constraint solve, correction, integration or bookkeeping: time, step count, the objects'
  /// states and the interaction stay as they were (the next copy_state_from overwrites them anyway).
  const StepReport& compute_command();

  /// The commands of InsertionSimulation (host/insertion_simulation.hpp documents them).
  void command_end_effector(const Vec3& translation, const Vec3& rotation);
  void command_end_effector_in_step(const Vec3& translation, const Vec3& rotation);
  void set_end_effector_pose(const EndEffectorPose& measured);
  void set_measured_target(const Vec3& target);
  EndEffectorPose end_effector_pose() const;

  /// Copies every piece of state that defines the start of a step (see InsertionSimulation::
  /// copy_state_from) from `other`, a step over the same scene geometry, or over that geometry
  /// less its skin (the small replica: the needle and the tissues are copied). Throws InputError
  /// (nothing changed) if the objects differ otherwise.
  void copy_state_from(const CoupledStep& other);

  double time() const { return m_time; }
  int step_count() const { return m_step; }
  const StepReport& last_report() const { return m_report; }
  const std::vector<SimulatedObject*>& objects() const { return m_scene.objects; }
  const NeedleTissueInteraction& interaction() const { return *m_interaction; }
  /// The controller (with a trajectory), or null.
  const InverseController* controller() const { return m_controller ? &*m_controller : nullptr; }
  Positions coupling_points() const { return m_interaction->coupling_points(m_scene.objects); }
  /// The force the needle exerts on the tissue at each coupling point in the last step (N, rows as in
  /// coupling_points(); NeedleTissueInteraction::coupling_forces).
  Positions coupling_forces() const { return m_interaction->coupling_forces(m_report.solution.lambda); }
  /// The planned trajectory as it is now (0 rows without a trajectory).
  Positions current_path() const;

private:
  struct PendingCommands {
    double inserted;
    std::optional<std::pair<Vec3, Vec3>> command;
    std::optional<Vec6> in_step_command;
    std::optional<std::pair<Vec3, Vec3>> measured;
    std::size_t latency_next;
    Vec6 latency_slot;
  };
  /// Runs `phases` (those before the correction) so that a throw changes no state.
  template <class Phases>
  void before_correction(const StepReport& report, Phases&& phases);
  void lines_1_to_14(StepReport& report, bool export_system);
  void prescribe();
  void free_motion(StepReport& report);
  void compliance(bool isolate);
  void apply_received_command(StepReport& report);
  void solve(StepReport& report);
  void correct(StepReport& report);
  void bookkeeping(StepReport& report);
  void check_within_scene() const;
  void prescribe_respiration(std::size_t tissue, ImplicitEulerSystem& system) const;
  void step_reference_tissues(StepReport& report);
  void fill_system(StepSystem& system, const StepReport& report) const;
  int object_count() const { return static_cast<int>(m_scene.objects.size()); }
  SimulatedObject& object(int o) const { return *m_scene.objects[static_cast<std::size_t>(o)]; }

  CoupledScene m_scene;
  std::unique_ptr<NeedleTissueInteraction> m_interaction;
  CoupledStepSettings m_settings;
  std::optional<InverseController> m_controller;
  ConstraintRows m_rows{std::vector<Index>{}};
  ConstraintSolver m_solver;
  BaseResponse m_base;
  std::vector<int> m_free_motion_order;
  Eigen::AlignedBox3d m_scene_bounds;  // the objects' initial box, widened by 1 m + 10 diagonals
  // Commands computed and not yet applied (control.latency_steps of them, oldest at m_latency_next).
  std::vector<Eigen::Matrix<double, 6, 1>> m_latency_queue;
  std::size_t m_latency_next = 0;
  // State besides the objects' and the interaction's.
  double m_time = 0;
  int m_step = 0;
  double m_inserted = 0;  // m of insertion along the axis so far
  std::optional<std::pair<Vec3, Vec3>> m_command;  // next step's EE increment (translation, rotation)
  std::optional<Vec6> m_in_step_command;           // next step's EE increment, applied as Algorithm 1 line 14
  std::optional<std::pair<Vec3, Vec3>> m_measured;  // next step's measured EE increment (not rate-limited)
  StepReport m_report;
  // Per-step workspaces, sized on first use and reused (real-time hygiene, docs/factorization.md
  // "Allocation-free steps"): per object H, W_O = H_O A⁻¹ Hᵀ, an empty selector (`0 by #dofs`),
  // Hᵀλ, A⁻¹Hᵀλ, its H A⁻¹ Hᵀ (`m by m`) and what its job's second output is; the step's one
  // batch of compliance jobs; W (`m by m`); g after the correction (`m`).
  std::vector<SparseMatrix> m_H, m_H_O, m_no_objectives, m_H_stacked;
  std::vector<MatrixX> m_W_O, m_W_stacked, m_W_n;
  std::vector<VectorX> m_constraint_force, m_correction;
  std::vector<std::uint8_t> m_on_device;  ///< per object: its correction begun on its backend's device
  std::vector<CorrectionJob> m_correction_jobs;  ///< correct()'s jobs (kept: no allocation per step)
  enum class JobOutput : std::uint8_t { none, objectives, stacked };
  std::vector<JobOutput> m_job_output;
  std::vector<ComplianceJob> m_jobs;
  MatrixX m_W;
  VectorX m_g_after;
  std::vector<VectorX> m_von_mises;  // per tissue, `#T` (Pa)
};

}  // namespace isoneedle
