#pragma once
/// The inverse-problem step of the needle controller (paper §II-A eq. (4)–(5), Algorithm 1 lines
/// 6–13; docs/design.md §6.5; docs/inverse_control.md): the central-difference Jacobian of the objectives
/// w.r.t. the 6 end-effector (EE) pose coordinates, the damped weighted least-squares command
/// ΔX = −J_α⁺ ē, and its saturation to the EE rate limits.
///
/// EE pose increments ΔX are 6-vectors (translation m, rotation vector rad), docs/design.md §2.
#include <Eigen/Core>
#include <Eigen/QR>
#include <functional>
#include <vector>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/objectives.hpp"
#include "isoneedle/core/types.hpp"

namespace isoneedle {

using Vec6 = Eigen::Matrix<double, 6, 1>;
/// `m by 6` objective Jacobian ∂E/∂X (paper eq. (5)).
using ObjectiveJacobian = Eigen::Matrix<double, Eigen::Dynamic, 6>;

/// Default perturbation sizes ΔX_j: 1e-4 m (0.1 mm) for translations, 1e-3 rad for rotations.
Vec6 default_perturbation();
/// Default command weights W_x: 1e3 per m (1 per mm) for translations, 1e2 per rad (1 per 0.01 rad)
/// for rotations — the same "1 mm ≈ 0.01 rad" exchange rate as the objective weights.
Vec6 default_command_weights();

/// Default objective weights W_e for `set` (objective_count(set) entries, order of T): 1e3 per m
/// (1 per mm) for e_p and e_rcm, 1e2 per rad (1 per 0.01 rad) for θ₁, θ₂ (each signed component too).
VectorX default_objective_weights(const ObjectiveSet& set);

/// Parameters of the inverse step. The weights make mm and rad commensurable: with the defaults a
/// weighted unit is 1 mm of position/RCM error, 0.01 rad of angle, 1 mm of EE translation and
/// 0.01 rad of EE rotation (at 100 mm from the needle base, 0.01 rad moves the tip by about 1 mm).
struct InverseParameters {
  /// α ≥ 0, Tikhonov damping in weighted units: min ‖W_e (e + JΔX)‖² + α ‖W_x ΔX‖². 0 gives the
  /// (minimum-‖W_x ΔX‖) Gauss–Newton step; the default keeps the step bounded when J is rank
  /// deficient (e.g. only the 3 position objectives for 6 EE DOFs) at a ~1e-3 relative bias.
  double damping = 1e-3;
  /// ΔX_j of paper eq. (5), each > 0: (m, m, m, rad, rad, rad).
  Vec6 perturbation = default_perturbation();
  /// W_e diagonal, one weight ≥ 0 per active objective (same order as evaluate_objectives), or empty
  /// for all ones. default_objective_weights(ObjectiveSet) in inverse_control.md's defaults:
  /// 1e3 per m for e_p and e_rcm, 1e2 per rad for the angles.
  VectorX objective_weights;
  /// W_x diagonal, each > 0: (per m ×3, per rad ×3).
  Vec6 command_weights = default_command_weights();
};

/// Throws InputError naming the field ("InverseParameters.damping", ".perturbation",
/// ".objective_weights", ".command_weights") for a negative or non-finite damping, a non-positive or
/// non-finite perturbation or command weight, a negative or non-finite objective weight, or
/// objective weights whose size is neither 0 nor `objective_count`.
void validate(const InverseParameters& parameters, Index objective_count);

/// Central-difference objective Jacobian, paper eq. (5) / Algorithm 1 line 12:
///   J_j = (E(X + ΔX_j) − E(X − ΔX_j)) / (2 ‖ΔX_j‖),  ΔX_j = perturbation_j · e_j,  j = 0…5,
/// from 12 calls of `objectives_at(dX)` = E at the pose X ⊕ dX (`m` objectives; the caller composes
/// the pose, e.g. translation + rotation vector, and evaluates E on x_iso, the full correction or the
/// linearized objectives, depending on the method). Calls are made in the order j = 0…5, k = −1, +1.
/// Returns `m by 6`, units of E per m (columns 0–2) and per rad (columns 3–5). Exact for E linear in
/// X; O(‖ΔX_j‖²) for smooth E. InputError "perturbation" for a non-positive/non-finite entry;
/// ContractViolation if the calls return different sizes.
ObjectiveJacobian central_difference_jacobian(const std::function<VectorX(const Vec6& dX)>& objectives_at,
                                              const Vec6& perturbation);

/// Damped weighted least-squares command (Algorithm 1 line 13, ΔX = −J_α⁺ ē):
///   ΔX = argmin ‖W_e (e + J ΔX)‖² + α ‖W_x ΔX‖² = −(Jᵀ W_e² J + α W_x²)⁻¹ Jᵀ W_e² e,
/// J `m by 6` (∂E/∂X), e `m` (E at the current pose). Solved without forming the normal equations:
/// with z = W_x ΔX, the stacked system [W_e J W_x⁻¹; √α I] z = [−W_e e; 0] by complete orthogonal
/// decomposition, which for α = 0 and rank-deficient J gives the minimum-‖W_x ΔX‖ solution (the
/// α → 0 limit of the damped step). m may be 0 (ΔX = 0).
/// Non-finite J or e (a failed simulation upstream) throws NumericalError — the command must never
/// carry NaN to the robot; bad parameters throw InputError (validate); size mismatch of J and e is a
/// ContractViolation.
Vec6 damped_least_squares_step(const MatrixX& J, const VectorX& e, const InverseParameters& parameters);

/// Storage reused by the allocation-free overloads of central_difference_jacobian and
/// damped_least_squares_step (real-time hygiene: sized on the first call, then no heap allocation
/// while the objective count stays the same). One workspace per thread; its contents are scratch.
struct InverseStepWorkspace {
  VectorX minus, plus;  ///< E(X − ΔX_j), E(X + ΔX_j)
  MatrixX stacked;      ///< [W_e J W_x⁻¹; √α I], `(m + 6) by 6`
  VectorX rhs, c;       ///< [−W_e e; 0] and Qᵀ rhs, `m + 6`
  VectorX weights;      ///< W_e diagonal, `m`
  /// The decomposition of `stacked` (derived to reach Z*; Z* is now applied by hand, without the
  /// scratch vector Eigen's applyZAdjointOnTheLeftInPlace allocates).
  struct Decomposition : Eigen::CompleteOrthogonalDecomposition<MatrixX> {
    using Eigen::CompleteOrthogonalDecomposition<MatrixX>::applyZAdjointOnTheLeftInPlace;
  } decomposition;
  /// Scratch of prioritized_least_squares_step for one priority level k (the levels present, in
  /// ascending order); z = W_x ΔX, N the null-space basis of the levels above k (6 by n).
  struct Level {
    std::vector<Index> rows;  ///< the objective rows of the level, ascending (`m_k`)
    MatrixX scaled;           ///< B_k = W_e,k J_k W_x⁻¹, `m_k by 6`
    MatrixX stacked;          ///< [B_k N, 0; √α I], `(m_k + 6) by 6` (the 6 − n last columns of B_k N are 0)
    VectorX rhs, c;           ///< [−W_e,k (e_k + J_k ΔX_{k−1}); 0] and Qᵀ rhs, `m_k + 6`
    Decomposition decomposition;  ///< of `stacked`
    MatrixX reduced;              ///< B_k N triangularized in place (its R: the singular values of B_k N)
  };
  std::vector<Level> levels;
};

/// As central_difference_jacobian above, allocation-free: `objectives_into(dX, out)` writes E at
/// X ⊕ dX into `out` (a VectorX reused from call to call), `J` (`m by 6`) is written in place. (The
/// overload above calls this one.)
template <class ObjectivesInto>
void central_difference_jacobian(ObjectivesInto&& objectives_into, const Vec6& perturbation, MatrixX& J,
                                 InverseStepWorkspace& workspace);

/// As damped_least_squares_step above (which calls this one with a fresh workspace), with its
/// matrices in `workspace`: no heap allocation once the objective count has been seen (Qᵀ of the
/// complete orthogonal decomposition is applied reflector by reflector).
Vec6 damped_least_squares_step(const MatrixX& J, const VectorX& e, const InverseParameters& parameters,
                               InverseStepWorkspace& workspace);

/// Objectives by priority (task-priority / hierarchical least squares; docs/inverse_control.md
/// "Objectives by priority"). `level_of_row[i]` ≥ 0 is the priority level of objective row i
/// (0 = highest; levels need not be contiguous numbers, rows of a level need not be contiguous).
/// With z = W_x ΔX, B_k = W_e,k J_k W_x⁻¹ and r_k = W_e,k e_k (the rows of level k):
///   level 0:  z₀ = argmin ‖r₀ + B₀ z‖² + α ‖z‖²  (damped_least_squares_step on the level-0 rows);
///   level k:  z_k = z_{k−1} + N_{k−1} y,  y = argmin ‖r_k + B_k (z_{k−1} + N_{k−1} y)‖² + α ‖y‖²,
/// where N_{k−1} (orthonormal columns) spans the exact, undamped null space of [B₀; …; B_{k−1}],
/// built level by level: N_k = N_{k−1} V_k, V_k the right singular vectors of B_k N_{k−1} whose
/// singular values are ≤ 1e-9 × its largest (priority_rank_tolerance). A lower level therefore cannot
/// change a higher level's residual (up to that tolerance and rounding); α damps each level's own
/// increment ‖W_x N y‖ = ‖y‖. ΔX = W_x⁻¹ z_last.
/// (Siciliano & Slotine, ICAR 1991; Kanoun, Lamiraux & Wieber, IEEE T-RO 27(4), 2011.)
/// An empty `level_of_row`, or a single level, returns exactly damped_least_squares_step(J, e,
/// parameters, workspace). Errors as damped_least_squares_step; a `level_of_row` of a size other than
/// J's rows, or a negative level, is a ContractViolation. No heap allocation once the shape (the rows of
/// each level) has been seen: the per-level matrices are in `workspace.levels`, sized by the rows (the
/// null-space coordinates are padded to 6 columns), the null-space bases and their SVD (≤ 6 by 6)
/// live on the stack.
Vec6 prioritized_least_squares_step(const MatrixX& J, const VectorX& e, const std::vector<int>& level_of_row,
                                    const InverseParameters& parameters, InverseStepWorkspace& workspace);
/// As above with a fresh workspace.
Vec6 prioritized_least_squares_step(const MatrixX& J, const VectorX& e, const std::vector<int>& level_of_row,
                                    const InverseParameters& parameters);
/// Relative rank tolerance of the null spaces in prioritized_least_squares_step: a singular value
/// σ ≤ priority_rank_tolerance × σ_max (of B_k N_{k−1}) counts as zero.
inline constexpr double priority_rank_tolerance = 1e-9;

/// EE rate limits (paper §IV: 50 mm/s and 0.2 rad/s).
struct RateLimits {
  double linear = 0.05;  ///< m/s, > 0 (+∞: none)
  double angular = 0.2;  ///< rad/s, > 0 (+∞: none)
};

/// Saturates the command to the rate limits over the time step h (s, > 0): ΔX is scaled by
/// c = min(1, linear·h/‖ΔX_t‖, angular·h/‖ΔX_r‖) as a whole, so both parts respect their limit and
/// the 6-D direction of the least-squares step is kept (a shortened Gauss–Newton step still reduces
/// the weighted linearized error, which scaling the two parts separately would not guarantee).
/// *saturated (if not null) is set to c < 1. InputError for bad limits, h or a non-finite ΔX.
Vec6 saturate(const Vec6& dX, const RateLimits& limits, double h, bool* saturated = nullptr);

/// Saturation that keeps the priorities of prioritized_least_squares_step: `cumulative[k]` is the
/// step that solves levels 0…k (the step with the weights of every lower level set to 0; the last
/// entry is the full step). Where the full step exceeds a rate limit, the lowest levels give way
/// first: the result is cumulative[k−1] + c (cumulative[k] − cumulative[k−1]) for the first level k
/// that does not fit, with the largest c ∈ [0, 1] that respects both limits (each limit a norm, so
/// c is the root of a quadratic). If level 0 alone exceeds them it is scaled as a whole (saturate).
/// Scaling the whole step instead lets a large lower-level rotation shrink the higher-level
/// translation with it (measured on gel_curve: the insertion stalled behind the target).
/// *saturated (if not null) is set when the result differs from cumulative.back(). InputError as
/// saturate; ContractViolation for an empty `cumulative`.
Vec6 saturate_by_priority(const std::vector<Vec6>& cumulative, const RateLimits& limits, double h, bool* saturated = nullptr);

// ---- template definitions ------------------------------------------------------------------

/// Throws InputError "perturbation" unless every entry is finite and > 0.
void check_perturbation(const Vec6& perturbation);

template <class ObjectivesInto>
void central_difference_jacobian(ObjectivesInto&& objectives_into, const Vec6& perturbation, MatrixX& J,
                                 InverseStepWorkspace& workspace) {
  check_perturbation(perturbation);
  for (int j = 0; j < 6; ++j) {
    const Vec6 dX = perturbation[j] * Vec6::Unit(j);
    objectives_into(Vec6(-dX), workspace.minus);
    objectives_into(dX, workspace.plus);
    ISONEEDLE_ASSERT(workspace.minus.size() == workspace.plus.size(), "objectives_into returned different sizes");
    if (j == 0) J.resize(workspace.plus.size(), 6);
    ISONEEDLE_ASSERT(workspace.plus.size() == J.rows(), "objectives_into returned different sizes");
    J.col(j) = (workspace.plus - workspace.minus) / (2.0 * perturbation[j]);
  }
}

}  // namespace isoneedle
