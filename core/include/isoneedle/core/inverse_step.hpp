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
  /// The decomposition of `stacked`; derived only to reach Z* (used for a rank-deficient J, α = 0).
  struct Decomposition : Eigen::CompleteOrthogonalDecomposition<MatrixX> {
    using Eigen::CompleteOrthogonalDecomposition<MatrixX>::applyZAdjointOnTheLeftInPlace;
  } decomposition;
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
