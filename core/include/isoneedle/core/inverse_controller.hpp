#pragma once
/// The inverse controller inside a step (paper §III, Algorithm 1 lines 4–14; docs/inverse_control.md):
/// the constraint response to a candidate command, the objectives predicted from it by the method's
/// Predictor (core/predictor.hpp: the isolated DOFs x_iso = x_free,O + W_O λ of eq. (8), or one of
/// its predecessors' [15], [16]), their Jacobian in the end-effector pose by 12 perturbations, the
/// damped (or prioritized) least-squares command, one rate saturation, and the command's effect
/// within the step (line 14).
#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "isoneedle/core/constraint_rows.hpp"
#include "isoneedle/core/constraint_solver.hpp"
#include "isoneedle/core/inverse_step.hpp"
#include "isoneedle/core/moving_path.hpp"
#include "isoneedle/core/objectives.hpp"
#include "isoneedle/core/predictor.hpp"
#include "isoneedle/core/simulated_object.hpp"

namespace isoneedle {

/// Most steps of command latency (ControlSpec::latency_steps): 2 s at 50 Hz.
inline constexpr int max_latency_steps = 100;

struct ControlSpec {
  ControlMethod method = ControlMethod::none;
  ObjectiveSet objectives;       ///< which entries of T (paper eq. (7)) are active
  VirtualMethodSpec virtual_method;  ///< settings of the `virtual` method only
  /// Objectives by priority (control.priority; docs/inverse_control.md §8): the priority level of
  /// each group of T (0 first; each level is solved in the null space of the higher ones). Empty:
  /// one weighted least squares over every objective (the paper).
  std::vector<std::pair<ObjectiveGroup, int>> priority;
  InverseParameters parameters;  ///< damping, perturbation sizes, weights (empty: defaults)
  /// The causal controller (docs/inverse_control.md "Latency"): the command computed in step k
  /// (from the state at the end of step k − 1) is applied in step k + latency_steps; 0 applies it
  /// in its own step (Algorithm 1 line 14). The command is the controller's step times `gain`
  /// (in (0, 1]; below 1 it keeps a lagged loop stable).
  int latency_steps = 0;
  double gain = 1.0;
  /// With latency_steps ≥ 1: the controller solves for the increment on top of the commands still
  /// pending, evaluating the objectives as if those were applied (true), or ignores them (false,
  /// the plain lagged loop).
  bool predictor = true;
  /// Research diagnostic (not in the file format): also compute the objective Jacobian with this
  /// method on the same state every step (StepReport::cross_check_jacobian); none: off.
  ControlMethod cross_check = ControlMethod::none;
};

/// Throws InputError, naming `latency_where` or `gain_where`, unless control.latency_steps is in
/// [0, max_latency_steps] and control.gain in (0, 1]: the one check of the causal controller's
/// settings (CoupledStep, and a study's overrides before any run).
void check_causal_control(const ControlSpec& control, const std::string& latency_where, const std::string& gain_where);

/// The planned trajectory (polyline through `points`, m) and its moving target, which advances
/// along it from the first point at `target_speed` (m/s); 0 keeps it at the last point.
struct TrajectorySpec {
  std::vector<Vec3> points;
  double target_speed = 0.0;
  /// Optional: the target is carried by a tissue (material point), e.g. a tumour.
  std::string target_tissue;
};

/// The needle's free motion is linear in the base increment ΔX within the step (A does not depend
/// on it): dx_free(ΔX) = dx_free + G ΔX, G = A⁻¹ [∂b/∂u_k] (the base node's prescribed DOFs 0..5),
/// and the rows see it through HG = H_needle G (with the base columns: coupling rows see the base
/// move). docs/design.md §6.3.
class BaseResponse {
public:
  /// G and HG for this step's free motion and rows (after the needle's compute_free_motion()).
  void compute(SimulatedObject& needle, const ConstraintRows& rows);
  /// Algorithm 1 line 14: dx_free += G ΔX, δ −= HG ΔX, the base's prescribed increment ΔX.
  void apply(SimulatedObject& needle, ConstraintRows& rows, const Vec6& command);
  const MatrixX& G() const { return m_G; }
  const MatrixX& HG() const { return m_HG; }

private:
  MatrixX m_G, m_HG;              // `#needle dofs by 6`, `m by 6`
  SparseMatrix m_H_needle;        // the needle's rows including the base DOFs
  VectorX m_response, m_dx, m_delta;
};

/// What the controller reads of a step after its compliance phase (objects by index, the needle
/// first): the rows and their W, each object's H (fixed DOFs removed) and W_O = H_O A⁻¹ Hᵀ.
struct ControlStepInputs {
  const std::vector<SimulatedObject*>* objects = nullptr;
  ConstraintRows* rows = nullptr;
  const MatrixX* W = nullptr;
  const std::vector<SparseMatrix>* H = nullptr;
  const std::vector<MatrixX>* W_O = nullptr;
  double time = 0;       ///< s, at the start of the step
  int tip_location = 0;  ///< NeedleTissueInteraction::tip_location (the `virtual` method's subset)
  bool apply_command = true;  ///< line 14 in this step; false: the caller applies it later (latency)
  /// The commands computed and not yet applied (their sum, m and rad): E is evaluated at ΔX +
  /// pending (ControlSpec::predictor). Zero without latency.
  Eigen::Matrix<double, 6, 1> pending = Eigen::Matrix<double, 6, 1>::Zero();
};

/// What the controller wrote: the objective values and Jacobian, the command and whether it was saturated.
struct ControlStepOutputs {
  VectorX* objectives = nullptr;
  MatrixX* objective_jacobian = nullptr;
  MatrixX* cross_check_jacobian = nullptr;
  Vec6 command = Vec6::Zero();
  bool saturated = false;
};

/// The controller of one scene. Built once; step() runs once per step, after the compliance phase.
class InverseController {
public:
  /// `objects`: the needle (its tip element's rest length is θ₁'s path chord), tissues and skin;
  /// `tumour`: the trajectory's carrier, if any. Throws InputError (naming `where`) for a trajectory
  /// that is not a path.
  InverseController(const ControlSpec& control, const TrajectorySpec& trajectory, const std::vector<SimulatedObject*>& objects,
                    std::optional<TumourPoint> tumour, const RateLimits& limits, double time_step,
                    const ConstraintSolverOptions& solver, const std::string& where);

  const ControlSpec& control() const { return m_control; }
  /// The per-object selector H_O of the isolated objective DOFs (paper §III-B): the translations
  /// of every needle node (tip, base and the shaft for the RCM projection) and the tumour's
  /// material point; `0 by #dofs` for the other objects.
  static std::vector<SparseMatrix> objective_selectors(const std::vector<SimulatedObject*>& objects,
                                                       const std::optional<TumourPoint>& tumour);

  // ---- The moving path (core/moving_path.hpp) ------------------------------------------------------
  /// A measured target for the next step (set by the caller, cleared by clear_measured_target()).
  void set_measured_target(const Vec3& target);
  void clear_measured_target() { m_measured_target.reset(); }
  const std::optional<Vec3>& measured_target() const { return m_measured_target; }
  /// The tumour's material point now (origin without a tumour).
  Vec3 tumour_position(const std::vector<SimulatedObject*>& objects) const;
  /// The path's end: the measured target, else the tumour's material point, else the planned end.
  Vec3 path_end(const std::vector<SimulatedObject*>& objects) const;
  /// The target at time `t` with its tangent, on the path as it is now.
  PathPoint target_at(double t, const std::vector<SimulatedObject*>& objects) const;
  /// The planned points moved as the path is now, one row per point.
  Positions current_path(const std::vector<SimulatedObject*>& objects) const;
  const MovingPath& path() const { return m_path; }
  const Vec3& entry_point() const { return m_entry; }

  // ---- The predictors (core/predictor.hpp) -------------------------------------------------------
  /// The method's predictor (null for ControlMethod::none).
  const Predictor* predictor() const { return m_predictor.get(); }
  /// The cross-check's (control.cross_check): a second instance, or the method's own when the two
  /// methods are the same; null for none.
  const Predictor* cross_check_predictor() const { return cross_checker(); }
  /// Whether the compliance phase computes W_O = H_O A⁻¹ Hᵀ for the method or the cross-check (line 4).
  bool needs_isolated_compliance() const;
  /// Whether the method or the cross-check has objective rows of its own ([15]): then
  /// build_objective_rows() runs every step, and the compliance phase computes W_E = H_E A⁻¹ Hᵀ for
  /// every object with rows (objective_rows(), objective_compliance()).
  bool has_objective_rows() const { return rows_owner() != nullptr; }
  /// The predictor's objective rows (Predictor::build_rows), from the objects at the start of the
  /// step and the target of its end (`time`: start of the step); nothing without such rows.
  void build_objective_rows(const std::vector<SimulatedObject*>& objects, double time);
  /// H_E of object o this step (0 rows: none; an empty matrix without objective rows).
  const SparseMatrix& objective_rows(int o) const;
  /// W_E of object o (`#H_E rows by m`), written by the compliance phase (ContractViolation
  /// without objective rows).
  MatrixX& objective_compliance(int o);
  const MatrixX& objective_compliance(int o) const;

  /// Algorithm 1 lines 5–14: E at ΔX = 0, J by central differences (12 perturbations), the
  /// damped (or prioritized) least-squares command, its saturation, and its application within the
  /// step through `base` (BaseResponse::apply). `base` is computed here. The method is not none.
  void step(const ControlStepInputs& in, BaseResponse& base, ControlStepOutputs& out);

private:
  struct Workspace {
    VectorX delta0, delta;
    ConstraintSolution solution;
    ConstraintResponse response;
    InverseStepWorkspace step;
    std::vector<Vec6> cumulative;  // by priority: the steps of levels 0…k
    InverseParameters masked;      // by priority: the weights of levels ≤ k
  };
  double target_arc(double t) const;
  /// The step's target (`time`: start of the step) on the path as it is now.
  StepTarget step_target(const std::vector<SimulatedObject*>& objects, double time) const;
  /// The cross-check's predictor (see cross_check_predictor()), or null.
  Predictor* cross_checker() const;
  /// The predictor with objective rows (the method's or the cross-check's), or null.
  Predictor* rows_owner() const;
  /// Lines 8–9 for the candidate ΔX: δ(ΔX) = δ − HG ΔX, W λ = δ(ΔX), dx_free(ΔX) = dx_free + G ΔX,
  /// into m_ws.response.
  void respond(const ControlStepInputs& in, const BaseResponse& base, const Vec6& dX);
  /// Line 13: the damped (or prioritized) least-squares command on J and e, saturated.
  Vec6 command(const MatrixX& J, const VectorX& e, const InverseParameters& parameters, bool* saturated);

  ControlSpec m_control;
  TrajectorySpec m_trajectory;
  MovingPath m_path;
  Vec3 m_entry;
  double m_path_chord = 0;  // m: θ₁'s path tangent is the chord of the needle's tip element length
  std::optional<TumourPoint> m_tumour;
  std::optional<Vec3> m_measured_target;
  RateLimits m_limits;
  double m_h;
  ConstraintSolverOptions m_solver_options;
  ConstraintSolver m_solver;
  std::vector<int> m_priority_levels;  // per entry of T: its level (control.priority), or empty
  std::unique_ptr<Predictor> m_predictor;    // the method's (null for none)
  std::unique_ptr<Predictor> m_cross_check;  // control.cross_check's when it differs from the method
  Workspace m_ws;
};

}  // namespace isoneedle
