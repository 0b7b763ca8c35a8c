#pragma once
/// The interface every internal-force model implements (SOFA's four force-field methods).
#include "isoneedle/core/state.hpp"
#include "isoneedle/core/types.hpp"

namespace isoneedle {

/// An internal-force model over the nodes of one object (tetrahedra, membrane, beams).
///
/// Sign conventions: `add_force` adds the internal force f(x) = −∂E/∂x; `add_stiffness` adds
/// `scale`·K with K the tangent stiffness ≈ −∂f/∂x (symmetric positive semi-definite; see each
/// model for whether it is the exact or the corotational approximation). For 6-DOF objects the
/// rotational "position" derivative is taken w.r.t. world-frame rotation-vector increments.
/// Entries are appended to `K` as (row, col, value) with DOF numbering from ObjectState; the order
/// of appended entries depends only on the topology, never on the state, so an assembler may
/// cache the mapping from entry index to matrix slot (fixed sparsity pattern).
class ForceField {
public:
  virtual ~ForceField() = default;
  /// Elastic potential energy at `state`, J.
  virtual double potential_energy(const ObjectState& state) const = 0;
  /// f += internal force at `state`: `state.dof_count()` entries, N and N·m.
  virtual void add_force(const ObjectState& state, Eigen::Ref<VectorX> f) const = 0;
  /// Appends scale·K at `state` (N/m, N, N·m/rad) to `K`.
  virtual void add_stiffness(const ObjectState& state, double scale, Triplets& K) const = 0;
  /// add_force(state, f) and add_stiffness(state, scale, K) in one pass, for models whose force
  /// and tangent share per-element work (e.g. the polar decomposition of corotational elements).
  /// Must give exactly what the two calls give; the default makes them.
  virtual void add_force_and_stiffness(const ObjectState& state, double scale, Eigen::Ref<VectorX> f,
                                       Triplets& K) const {
    add_stiffness(state, scale, K);
    add_force(state, f);
  }
  /// Element-parallel assembly (ImplicitEulerSystem::set_task_runner). A model whose elements
  /// each append the same number of stiffness entries, in element order, may return its element
  /// count here (0: not offered) ...
  virtual Index parallel_element_count() const { return 0; }
  /// ... that number of entries per element ...
  virtual int entries_per_element() const { return 0; }
  /// ... and assemble elements [begin, end) alone: their force added into `f` (`#dofs`), their
  /// entries written to K[0 .. (end − begin) · entries_per_element()), exactly as
  /// add_force_and_stiffness() gives them. Called concurrently for disjoint ranges, each with its
  /// own `f`: must not write shared state.
  virtual void add_force_and_stiffness_elements(const ObjectState& /*state*/, double /*scale*/, Index /*begin*/,
                                                Index /*end*/, Eigen::Ref<VectorX> /*f*/, Triplet* /*K*/) const {}
  /// ... and, for the matrix-free right-hand side (ImplicitEulerSystem::assemble_right_hand_side),
  /// add the internal force of elements [begin, end) alone into `f` (`#dofs`), exactly as
  /// add_force() gives it for them; called concurrently for disjoint ranges, each with its own `f`.
  virtual void add_force_elements(const ObjectState& /*state*/, Index /*begin*/, Index /*end*/,
                                  Eigen::Ref<VectorX> /*f*/) const {}
  /// m += lumped (diagonal) mass: kg for translations, kg·m² for rotations.
  virtual void add_lumped_mass(Eigen::Ref<VectorX> m) const = 0;
};

}  // namespace isoneedle
