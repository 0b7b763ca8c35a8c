#pragma once
/// Objective functions of the inverse needle control (paper §III-A, eq. (6)–(7); docs/design.md §6.1;
/// docs/inverse_control.md). They are evaluated NON-linearly on a handful of positions — the
/// isolated objective-constraint positions x_iso of paper eq. (8) — so the same functions serve the
/// `iso` method (positions from x_iso), the `reprojection` method (positions from the full
/// correction) and, through their first-order expansion (linearized_objective_jacobian), the
/// `virtual` method of Baksic et al. [15].
///
/// Objective vector, in this order (paper eq. (7)):
///   T = (e_x, e_y, e_z, θ₁, θ₂, e_rcm,x, e_rcm,y, e_rcm,z)
/// with each group switchable (ObjectiveSet). With ObjectiveSet::signed_angles each angle becomes
/// two signed components (see there), so T has up to 10 entries.
#include <optional>
#include <string>
#include <vector>

#include "isoneedle/core/collision/polyline.hpp"
#include "isoneedle/core/types.hpp"

namespace isoneedle {

/// Which groups of T (paper eq. (7)) are active. The order of the entries is always that of T.
struct ObjectiveSet {
  bool position = true;    ///< e_p = q_target − q_tip (3 entries, m)
  bool tip_angle = true;   ///< θ₁ = ∠(o, t) (1 entry, rad; 2 with signed_angles)
  bool base_angle = true;  ///< θ₂ = ∠(e, n) (1 entry, rad; 2 with signed_angles)
  bool rcm = true;         ///< e_rcm = p_entry − proj_shaft(p_entry) (3 entries, m)
  /// false (the paper): θ₁, θ₂ are unsigned angles in [0, π]. They are non-differentiable at 0
  /// (a cone |·|), so a central difference across an aligned state gives a biased derivative.
  /// true: each angle is replaced by the two components of the rotation vector that takes the
  /// reference direction to the measured one, on two axes ⟂ the reference (names theta_1_u,
  /// theta_1_v, theta_2_u, theta_2_v). Their Euclidean norm is exactly the unsigned angle, and they
  /// are smooth at 0. See angle_axes() for how the axes are chosen.
  bool signed_angles = false;
  /// false (the paper): the RCM point p_entry is the INITIAL entry point (ObjectiveInputs::entry_point).
  /// true: it is the current position of the tissue material point that carried the entry point
  /// (ObjectiveInputs::entry_tissue_point, then required), so the RCM follows the skin. θ₂ uses the
  /// same point as its "entry point".
  bool rcm_follows_tissue = false;
};

/// Everything E needs. World coordinates, metres; directions are unitless.
struct ObjectiveInputs {
  Vec3 tip = Vec3::Zero();            ///< needle tip node q_tip
  Vec3 tip_previous = Vec3::Zero();   ///< the needle node before the tip: t = normalize(tip − tip_previous)
  Vec3 base = Vec3::Zero();           ///< needle base node (held by the end effector)
  Vec3 base_next = Vec3::Zero();      ///< the node after the base: n = normalize(base_next − base)
  Positions needle_nodes;             ///< `#N by 3` (#N ≥ 2) needle centreline, base first: the shaft for the RCM projection
  Vec3 target = Vec3::Zero();         ///< q_target: the target moving along the planned trajectory
  Vec3 target_tangent = Vec3::UnitZ();  ///< o: trajectory tangent at the target (normalised here; must be non-zero)
  Vec3 entry_point = Vec3::Zero();    ///< the INITIAL entry point on the skin/organ, fixed for the run
  std::optional<Vec3> entry_tissue_point;  ///< current position of the tissue point that carried the entry point
};

/// The inputs of a needle configuration (`needle_nodes`, `#N by 3`, #N ≥ 2, base first), a target
/// with its trajectory tangent, and the RCM point, into `in` (reusing in.needle_nodes' storage;
/// no entry_tissue_point).
void needle_objective_inputs(const Positions& needle_nodes, const Vec3& target, const Vec3& target_tangent,
                             const Vec3& entry_point, ObjectiveInputs& in);

/// Number of entries of T for `set` (0…10).
Index objective_count(const ObjectiveSet& set);

/// Names of the active entries, in the order of evaluate_objectives: "e_x", "e_y", "e_z", "theta_1"
/// (or "theta_1_u", "theta_1_v"), "theta_2" (or "theta_2_u", "theta_2_v"), "e_rcm_x", "e_rcm_y", "e_rcm_z".
std::vector<std::string> objective_names(const ObjectiveSet& set);

/// The four groups of T (paper eq. (7)).
enum class ObjectiveGroup { position, tip_angle, base_angle, rcm };
/// The group of each active entry, in the order of evaluate_objectives (`objective_count(set)`).
std::vector<ObjectiveGroup> objective_groups(const ObjectiveSet& set);

/// Unsigned angle (rad, [0, π]) between the non-zero vectors a and b: atan2(‖a × b‖, a · b).
/// Same value as acos(â · b̂) but accurate near 0 and π, where acos loses half the digits
/// (acos(1 − ε) ≈ √(2ε)).
double angle_between(const Vec3& a, const Vec3& b);

/// The RCM point p_entry used by θ₂ and e_rcm: entry_point, or entry_tissue_point when
/// set.rcm_follows_tissue (InputError "ObjectiveInputs.entry_tissue_point" if missing).
Vec3 rcm_point(const ObjectiveInputs& in, const ObjectiveSet& set);

/// Closest point of the shaft polyline (in.needle_nodes) to rcm_point: the segment and parameter
/// at which e_rcm is measured (collision/polyline.hpp, closest_point_on_polyline).
PolylinePoint rcm_projection(const ObjectiveInputs& in, const ObjectiveSet& set);

/// Two orthonormal axes (u, v) ⟂ the unit `reference` for ObjectiveSet::signed_angles:
/// u = normalize(h − (h·reference) reference), v = reference × u, where the helper h is the world
/// axis least aligned with the trajectory tangent o (`tangent`, unit). h depends only on o, which is
/// constant during one control step, so the axes are a smooth function of `reference` across the
/// ±ΔX perturbations of a central difference. Throws NumericalError if `reference` is within 1e-6
/// of ±h (only possible for θ₂ with the base direction ≥ 54.7° away from the tangent).
std::pair<Vec3, Vec3> angle_axes(const Vec3& reference, const Vec3& tangent);

/// E evaluated non-linearly (paper eq. (6)–(7)). Returns the objective_count(set) active entries in
/// the order of T:
///  - e_p = q_target − q_tip (m, 3);
///  - θ₁ = ∠(o, t), t = normalize(tip − tip_previous), o = normalize(target_tangent) (rad);
///  - θ₂ = ∠(e, n), e = normalize(p_entry − base), n = normalize(base_next − base) (rad);
///  - e_rcm = p_entry − proj(p_entry) (m, 3), proj = closest point on the needle_nodes polyline.
/// Angles use angle_between (atan2 form), not the paper's acos (same value, robust near 0).
/// Signed angles (set.signed_angles): (r·u, r·v) with r = ∠(a, b)·(a × b)/‖a × b‖ the rotation
/// vector taking the reference a (o for θ₁, e for θ₂) to the measured b (t, n), axes from angle_axes.
/// Throws InputError naming the field for non-finite inputs, zero-length directions
/// (tip = tip_previous, base = base_next, p_entry = base, o = 0) or fewer than 2 needle nodes when
/// the RCM is active.
VectorX evaluate_objectives(const ObjectiveInputs& in, const ObjectiveSet& set);
/// Same, into `e` (resized only when its size differs: no allocation per step).
void evaluate_objectives(const ObjectiveInputs& in, const ObjectiveSet& set, VectorX& e);

/// Layout of the input vector y of linearized_objective_jacobian: 9 blocks of 3 (x, y, z), 27 in all.
///   [tip | tip_previous | base | base_next | rcm_a | rcm_b | target | rcm_point | target_tangent]
/// rcm_a, rcm_b are the needle nodes (segment, segment + 1) of the current RCM projection
/// (rcm_projection); rcm_point is p_entry (entry_point, or entry_tissue_point when the RCM follows
/// the tissue); target_tangent is o as given (not normalised): where the planned path follows a
/// moving target, o turns with it within the step, and θ₁ depends on it. The blocks are treated
/// as independent variables: where two blocks are the same node (e.g. base = needle_nodes[0] =
/// rcm_a) the caller adds their columns (chain rule).
enum class ObjectiveBlock : Index {
  tip = 0, tip_previous, base, base_next, rcm_a, rcm_b, target, rcm_point, target_tangent
};
inline constexpr Index objective_block_count = 9;
inline constexpr Index objective_position_size = 3 * objective_block_count;  // 27
/// First column of `block` in y.
constexpr Index block_offset(ObjectiveBlock block) { return 3 * static_cast<Index>(block); }

/// How the RCM error is linearized.
enum class RcmLinearization {
  /// The tangent of the exact e_rcm with the segment fixed and s free (the projection slides):
  /// e_rcm = (I − ℓℓᵀ)(p − a), ℓ = (b − a)/‖b − a‖, so every entry matches evaluate_objectives to
  /// O(‖Δ‖²) while the projection stays on the same segment. Default.
  projected,
  /// Fixed barycentric weights: e_rcm = p − ((1 − s) a + s b) with s frozen at the current
  /// projection — what a constraint row with fixed interpolation weights (an H row, the way [15]
  /// reads objectives from constraint space) gives. Exact in its component ⟂ the moved segment, but
  /// its component along the segment differs from the re-projected value at FIRST order.
  fixed_parameter,
};

/// First-order expansion of E at the current state, ∂E/∂y (`objective_count(set) by 27`) over the
/// input layout above (ObjectiveBlock), for the `virtual` method (Baksic et al. [15]: objectives
/// linearized and read from constraint space).
///  - e_p: −I on tip, +I on target (exact, E is linear).
///  - θ = ∠(a, b) with unit a, b: ∂θ/∂b = −(a − (a·b) b)ᵀ / sin θ, ∂θ/∂a = −(b − (a·b) a)ᵀ / sin θ,
///    chained through ∂(d/‖d‖)/∂d = (I − d̂d̂ᵀ)/‖d‖. At θ = 0 or π (|sin θ| < 1e-12) the unsigned angle
///    has no derivative (a cone); these rows are 0 there (the subgradient at the minimum),
///    documented in docs/inverse_control.md. Signed angles: rows by central differences of the
///    exact function (step 1e-7·‖d‖ per coordinate, relative accuracy ~1e-8). θ₁ depends on o
///    (target_tangent): its reference direction and, signed, the axes ⟂ o; θ₂'s signed axes depend
///    on o only through a discrete choice (angle_axes), so its o columns are 0.
///  - e_rcm: see RcmLinearization. At a clamped projection (s = 0 or 1: the closest point is a node)
///    e_rcm = p − node, so I on rcm_point and −I on that node.
/// Throws as evaluate_objectives.
MatrixX linearized_objective_jacobian(const ObjectiveInputs& in, const ObjectiveSet& set,
                                      RcmLinearization rcm = RcmLinearization::projected);

/// The input vector y (27: positions in m, then the tangent) of `in` in the layout of
/// ObjectiveBlock, with the RCM segment `segment` (nodes segment, segment + 1 of in.needle_nodes;
/// ContractViolation if out of range).
/// Without the RCM (set.rcm false, or fewer than 2 nodes) the rcm_a/rcm_b blocks are 0.
VectorX objective_positions(const ObjectiveInputs& in, const ObjectiveSet& set, Index segment);

/// E(at) + J(at)·(y(moved) − y(at)) (`objective_count(set)`): the linearized objectives of the
/// `linearized` method evaluated on moved inputs (positions and the target tangent), with the RCM
/// segment fixed to that of `at` (`moved.needle_nodes` must have the same number of rows). Equals
/// evaluate_objectives(moved) for e_p exactly, for e_rcm to O(‖Δ‖²) (RcmLinearization::projected,
/// same segment), and differs for the angles by O(‖Δ‖²).
VectorX evaluate_linearized(const ObjectiveInputs& at, const ObjectiveInputs& moved, const ObjectiveSet& set,
                            RcmLinearization rcm = RcmLinearization::projected);

/// The objectives of Baksic et al. [15] as constraint-space rows ("virtual objective functions"):
/// E linearized once per step, at collision detection, into rows over the DOFs, which the extended
/// compliance [W, W_Eᵀ; W_E, ·] then carries through the constraint solve (docs/inverse_control.md
/// "The faithful [15] baseline"). For positions moved by Δ from the linearization point:
///   E ≈ value + needle · Δx_needle + target · Δq_target,
/// equal to evaluate_linearized(at, moved, set, RcmLinearization::fixed_parameter) for moved inputs
/// with at's target tangent — a fixed H row keeps the RCM's interpolation weights fixed and carries
/// positions, not the turn of a path that follows the target, which is what [15] can represent.
struct VirtualObjectiveRows {
  VectorX value;        ///< E(at), `objective_count(set)`
  /// ∂E/∂x over the needle DOFs, `objective_count(set) by dofs_per_node·#N`: the translation of
  /// needle node i is DOFs dofs_per_node·i + (0, 1, 2) (rotations, if any, have no entry).
  SparseMatrix needle;
  Eigen::Matrix<double, Eigen::Dynamic, 3> target;     ///< ∂E/∂q_target, `objective_count(set) by 3`
  Eigen::Matrix<double, Eigen::Dynamic, 3> rcm_point;  ///< ∂E/∂p_entry, `objective_count(set) by 3`
};

/// The rows above at `at` (blocks of linearized_objective_jacobian with the fixed-parameter RCM,
/// chained onto the needle nodes: tip = node #N−1, tip_previous = #N−2, base = 0, base_next = 1,
/// rcm_a/rcm_b = the nodes of the current RCM segment; where two blocks are one node their columns
/// add). dofs_per_node ≥ 3 (6 for the beam needle). Throws as evaluate_objectives, and InputError
/// "ObjectiveInputs.needle_nodes" for fewer than 2 nodes.
VirtualObjectiveRows virtual_objective_rows(const ObjectiveInputs& at, const ObjectiveSet& set, Index dofs_per_node);

}  // namespace isoneedle
