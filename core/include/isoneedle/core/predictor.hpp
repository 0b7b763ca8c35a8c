#pragma once
/// The objectives E(ΔX) of one step predicted for a candidate end-effector command ΔX (paper §III,
/// Algorithm 1 lines 8–11; docs/inverse_control.md §6): one Predictor per control method.
///  - IsoPredictor (the paper): x_iso = x_free,O + W_O λ on the isolated DOFs only (eq. (8)), E
///    non-linear.
///  - LinearizedPredictor (an idealized [15]): the same x_iso, E expanded to first order at the start
///    of the step.
///  - ReprojectionPredictor (Adagolodjo et al. [16]): the full correction A⁻¹ Hᵀ λ over every DOF of
///    the needle and of the tumour's tissue, E non-linear.
///  - VirtualPredictor (Baksic et al. [15]): E linearized at collision detection into constraint rows
///    H_E, read from the extended constraint space: E = E(at) + H_E dx + W_E λ.
/// What every method shares — δ(ΔX) = δ − HG ΔX, the constraint solve W λ = δ(ΔX) and the needle's
/// free motion dx_free + G ΔX — is the controller's (InverseController::step): a predictor turns
/// that constraint response into E.
#include <cstddef>
#include <memory>
#include <optional>
#include <vector>

#include "isoneedle/core/constraint_rows.hpp"
#include "isoneedle/core/inverse_step.hpp"
#include "isoneedle/core/moving_path.hpp"
#include "isoneedle/core/objectives.hpp"
#include "isoneedle/core/simulated_object.hpp"

namespace isoneedle {

/// The inverse controller (paper §III, Algorithm 1; docs/inverse_control.md).
enum class ControlMethod {
  none,          ///< open-loop insertion (robot section)
  iso,           ///< isolated objective constraints: x_iso = x_free,O + W_O λ, E non-linear (the paper)
  /// Baksic et al. [15], faithfully: the objectives linearized at collision detection into fixed
  /// constraint rows H_E (fixed-weight RCM), W_E = H_E A⁻¹ Hᵀ extends the compliance, E is read from
  /// the constraint solve; the paper's unsigned angles and a subset of T by the tip's location
  /// (VirtualMethodSpec).
  virtual_rows,
  /// An idealized [15]: iso's exact x_iso positions with the objectives expanded to first order at
  /// the start of the step (re-projected RCM, the scenario's objective set at all times). It
  /// isolates the linearization error of smooth objectives (second order in the step).
  linearized,
  reprojection,  ///< Adagolodjo et al. [16]: full correction over all DOFs per perturbation
};

/// Which entries of T the `virtual` method ([15]) uses at a step (control.virtual.objective_subset).
enum class ObjectiveSubset {
  all,           ///< every active objective, every step
  /// By the tip's location relative to the organs (the paper: "[15] uses a subset of T based on the
  /// tip's location relative to organs"; our rule, docs/inverse_control.md): before the tip enters
  /// the body (the skin, or without a skin any tissue) the position only; in the body but not yet
  /// in the target tissue (without a target tissue: not yet in any tissue) position and RCM; in the
  /// target tissue every active objective.
  tip_location,
};

/// The `virtual` method's own settings (control.virtual in the scenario; docs/scenario.md). The
/// angle convention is not one of them: control.objectives.signed_angles holds for every method,
/// so that the methods are compared on one definition of each objective.
struct VirtualMethodSpec {
  ObjectiveSubset objective_subset = ObjectiveSubset::tip_location;
};

/// The material point of a tissue that carries the trajectory's end (a tumour).
struct TumourPoint {
  int object = -1;            ///< the tissue's object index
  int tissue = -1;            ///< the tissue's index among the tissues
  PointInTetrahedron point;
  /// The planned end − the material point's rest position (0 when the end is inside the tissue).
  Vec3 offset = Vec3::Zero();
};

/// The step's target on the moving path (core/moving_path.hpp): the planned target of the step's
/// end carried by the similarity that pins the path at the entry point and at its end, which rides
/// on the tumour's material point — so a prediction that moves the tumour moves the target too.
struct StepTarget {
  const MovingPath* path = nullptr;
  Vec3 entry = Vec3::Zero();   ///< the path's start: the trajectory's entry point (the RCM point)
  Vec3 end = Vec3::Zero();     ///< the path's end at the start of the step (InverseController::path_end)
  Vec3 tumour = Vec3::Zero();  ///< the tumour's material point at the start of the step (origin without one)
  PathPoint planned;           ///< the planned target of the step's end, with θ₁'s chord tangent

  /// q_target and its tangent o with the path's end at `path_end`.
  PathPoint with_end(const Vec3& path_end) const { return path->motion(entry, path_end).apply(planned); }
  /// q_target and o with the tumour's material point moved to `tumour_moved` (the end moves with it).
  PathPoint following(const Vec3& tumour_moved) const { return with_end(end + (tumour_moved - tumour)); }
  /// The objective inputs of a predicted needle (`#N by 3`, base first) and tumour point, into `in`.
  void objective_inputs(const Positions& needle_nodes, const Vec3& tumour_moved, ObjectiveInputs& in) const;
};

/// What a predictor reads of one step after its compliance phase (objects by index, the needle first).
struct PredictionStep {
  /// Positions x, free motions dx_free and factors (A⁻¹) of the objects.
  const std::vector<SimulatedObject*>* objects = nullptr;
  const std::vector<SparseMatrix>* H = nullptr;  ///< per object, the rows' H (fixed DOFs removed)
  /// Per object, W_O = H_O A⁻¹ Hᵀ (line 4; computed where a predictor needs_isolated_compliance()).
  const std::vector<MatrixX>* W_O = nullptr;
  Index rows = 0;  ///< m, the constraint rows
  StepTarget target;
  int tip_location = 0;  ///< NeedleTissueInteraction::tip_location (the `virtual` method's subset of T)
};

/// The constraints' response to a candidate command ΔX, common to every method (lines 8–9).
struct ConstraintResponse {
  VectorX lambda;  ///< λ solving W λ = δ − HG ΔX (`m`, N)
  VectorX dx;      ///< the needle's free motion at ΔX: dx_free + G ΔX (`#needle dofs`)
};

/// What a predictor is built with, once per scene.
struct PredictorSpec {
  ObjectiveSet objectives;       ///< the active entries of T (control.objectives)
  InverseParameters parameters;  ///< the scenario's, default objective weights filled in
  VirtualMethodSpec virtual_method;
  std::optional<TumourPoint> tumour;  ///< the trajectory's carrier, if any
  SparseMatrix tumour_selector;       ///< H_O of the tumour's object (3 rows): [15]'s target rows
  std::size_t object_count = 0;
};

/// The objectives of one method predicted from the constraint response (see the file comment).
class Predictor {
public:
  explicit Predictor(PredictorSpec spec);
  virtual ~Predictor() = default;
  Predictor(const Predictor&) = delete;
  Predictor& operator=(const Predictor&) = delete;

  virtual ControlMethod method() const = 0;
  /// Whether E reads W_O = H_O A⁻¹ Hᵀ (eq. (8)), which the compliance phase then computes (line 4).
  virtual bool needs_isolated_compliance() const { return false; }

  // ---- The method's own objective rows ([15]'s "virtual objective functions") -------------------
  /// Whether the method has objective rows H_E: the compliance phase stacks them under H_O and
  /// computes W_E = H_E A⁻¹ Hᵀ in the same pass (lines 3–4).
  virtual bool has_objective_rows() const { return false; }
  /// Once per step, after the collision (line 2) and before the compliance phase: the rows, from the
  /// objects at the start of the step and the step's target. Nothing by default.
  virtual void build_rows(const std::vector<SimulatedObject*>& objects, const StepTarget& target);
  /// H_E of object o this step (`#rows by #dofs`, 0 rows: none); an empty matrix by default.
  virtual const SparseMatrix& objective_rows(int o) const;
  /// W_E of object o (`objective_rows(o).rows() by m`), written by the compliance phase.
  /// ContractViolation for a method without rows.
  virtual MatrixX& objective_compliance(int o);
  virtual const MatrixX& objective_compliance(int o) const;

  // ---- Lines 5–13 ---------------------------------------------------------------------------------
  /// Once per step, after the compliance phase and before the first predict(). Nothing by default.
  virtual void prepare(const PredictionStep& step);
  /// E at a candidate command ΔX from the constraint response to it (lines 10–11), into `e`
  /// (`objective_count(objectives)`; resized only when its size differs).
  virtual void predict(const PredictionStep& step, const ConstraintResponse& response, VectorX& e) = 0;
  /// The least-squares parameters of the step's command (line 13): the scenario's; [15]'s weigh
  /// the entries of T outside its subset of this step by 0.
  virtual const InverseParameters& parameters() const { return m_spec.parameters; }

protected:
  const PredictorSpec& spec() const { return m_spec; }

private:
  PredictorSpec m_spec;
};

/// The paper: x_iso = x + dx_free(ΔX) + W_O λ on the needle's nodes and the tumour's material point
/// (eq. (8)), E non-linear (eq. (6)–(7)).
class IsoPredictor : public Predictor {
public:
  using Predictor::Predictor;
  ControlMethod method() const override { return ControlMethod::iso; }
  bool needs_isolated_compliance() const override { return true; }
  void predict(const PredictionStep& step, const ConstraintResponse& response, VectorX& e) override;

protected:
  /// E on the predicted inputs: evaluate_objectives.
  virtual void evaluate(const ObjectiveInputs& moved, VectorX& e) const;

private:
  Positions m_needle_after, m_tissue_free;
  VectorX m_needle_iso, m_tumour_iso;
  ObjectiveInputs m_moved;
};

/// An idealized [15]: iso's x_iso, E expanded to first order at the start of the step
/// (evaluate_linearized, re-projected RCM).
class LinearizedPredictor final : public IsoPredictor {
public:
  using IsoPredictor::IsoPredictor;
  ControlMethod method() const override { return ControlMethod::linearized; }
  /// The expansion point: the needle and the target at the start of the step.
  void prepare(const PredictionStep& step) override;

protected:
  void evaluate(const ObjectiveInputs& moved, VectorX& e) const override;

private:
  ObjectiveInputs m_at_start;
};

/// Adagolodjo et al. [16]: for each candidate the full correction A⁻¹ Hᵀ λ over every DOF of the
/// needle and of the tumour's tissue, then E non-linear on the corrected positions.
class ReprojectionPredictor final : public Predictor {
public:
  using Predictor::Predictor;
  ControlMethod method() const override { return ControlMethod::reprojection; }
  void predict(const PredictionStep& step, const ConstraintResponse& response, VectorX& e) override;

private:
  /// The tumour's material point after the full correction of its tissue.
  Vec3 corrected_tumour(const PredictionStep& step, const VectorX& lambda);

  Positions m_needle_after, m_tissue_positions;
  VectorX m_needle_dx, m_needle_force, m_needle_correction, m_tissue_dx, m_tissue_force, m_tissue_correction;
  ObjectiveInputs m_moved;
};

/// Baksic et al. [15], faithfully (docs/inverse_control.md "The faithful [15] baseline"): E
/// linearized at collision detection into rows H_E over the needle's DOFs (and the tumour's, which
/// carries the target), read from the extended constraint space, E = E(at) + Σ_o H_E,o dx_o + W_E λ
/// with dx_o the free motions (the needle's at ΔX) and W_E = Σ_o H_E,o A_o⁻¹ H_oᵀ; a subset of T by
/// the tip's location (VirtualMethodSpec).
class VirtualPredictor final : public Predictor {
public:
  explicit VirtualPredictor(PredictorSpec spec);
  ControlMethod method() const override { return ControlMethod::virtual_rows; }
  bool has_objective_rows() const override { return true; }
  /// The objectives linearized at collision detection: the needle at the start of the step, the
  /// target of the step's end (the RCM point is the fixed initial entry: no DOFs to act on).
  void build_rows(const std::vector<SimulatedObject*>& objects, const StepTarget& target) override;
  const SparseMatrix& objective_rows(int o) const override { return m_H[static_cast<std::size_t>(o)]; }
  MatrixX& objective_compliance(int o) override { return m_W[static_cast<std::size_t>(o)]; }
  const MatrixX& objective_compliance(int o) const override { return m_W[static_cast<std::size_t>(o)]; }
  /// W_E summed over the objects, the tissues' free motions through their rows, this step's subset.
  void prepare(const PredictionStep& step) override;
  void predict(const PredictionStep& step, const ConstraintResponse& response, VectorX& e) override;
  const InverseParameters& parameters() const override { return m_parameters; }

private:
  std::vector<SparseMatrix> m_H;  // per object, this step's rows (0 rows: none)
  std::vector<MatrixX> m_W;       // per object, H_E A⁻¹ Hᵀ
  VectorX m_free;                 // E(at) + Σ_tissues H_E,o · dx_free,o
  MatrixX m_W_total;              // Σ_o m_W[o]
  std::vector<ObjectiveGroup> m_groups;  // per entry of T
  InverseParameters m_parameters;        // the scenario's, 0 outside this step's subset
  ObjectiveInputs m_at;
};

/// The predictor of `method` (null for ControlMethod::none: nothing to predict).
std::unique_ptr<Predictor> make_predictor(ControlMethod method, const PredictorSpec& spec);

}  // namespace isoneedle
