#pragma once
/// One deformable object of a simulation: state, force fields, backward-Euler system, factor.
#include <memory>
#include <string>
#include <vector>

#include "isoneedle/core/force_field.hpp"
#include "isoneedle/core/implicit_euler.hpp"
#include "isoneedle/core/state.hpp"
#include "isoneedle/host/cholmod_factorization.hpp"
#include "isoneedle/host/factor_update.hpp"

namespace isoneedle::host {

class AsyncFactor;

/// A simulated object (tissue, skin, needle) with its own system A dx = b (paper eq. (1): one
/// A_i per object). Per step: compute_free_motion() (Algorithm 1 line 1), then the caller may
/// solve constraints with the factor, then finish_step() applies dx = dx_free + A⁻¹Hᵀλ.
/// The symbolic factorization is computed on the first step and reused (fixed sparsity pattern).
/// With FactorUpdateMode::async the numeric factorization runs on a background thread and the step
/// uses the newest finished factor (factorization(), factor_view() and the free motion all use it;
/// docs/factorization.md "Asynchronous factor update").
class SimulatedObject {
public:
  /// Takes ownership of `force_fields`. Throws InputError for bad parameters or massless nodes.
  SimulatedObject(std::string name, ObjectState state, std::vector<std::unique_ptr<ForceField>> force_fields,
                  const ImplicitEulerParameters& parameters, CholmodOptions factor_options = {},
                  FactorUpdateOptions factor_update = {});
  ~SimulatedObject();
  SimulatedObject(const SimulatedObject&) = delete;
  SimulatedObject& operator=(const SimulatedObject&) = delete;

  const std::string& name() const { return m_name; }
  ObjectState& state() { return m_state; }
  const ObjectState& state() const { return m_state; }
  ImplicitEulerSystem& system() { return m_system; }
  const ImplicitEulerSystem& system() const { return m_system; }
  const std::vector<std::unique_ptr<ForceField>>& force_fields() const { return m_force_fields; }

  /// Assembles A and b at the current state, factorizes A and solves dx_free = A⁻¹ b (`async`:
  /// solves with the factor the schedule makes current, FactorUpdateOptions::solve; see
  /// factor_update_report()).
  /// `external_force`: `#dofs` (N, N·m) or empty. Throws NumericalError if A is not SPD.
  void compute_free_motion(const Eigen::Ref<const VectorX>& external_force = VectorX());
  /// Adds `delta` (`#dofs`) to dx_free: a change of prescribed increments within the step, whose
  /// effect on the free motion is linear (ImplicitEulerSystem::prescribed_response), Algorithm 1 line 14.
  void adjust_free_motion(const Eigen::Ref<const VectorX>& delta);
  /// dx_free of the current step (`#dofs`: m, rad).
  const VectorX& free_motion() const { return m_free_motion; }
  /// A of the current step (`#dofs by #dofs`, N/m).
  const SparseMatrix& system_matrix() const { return m_A; }
  /// The factor the current step uses (of this step's A with `sync`; of the A of
  /// factor_update_report().factor_age steps ago with `async`).
  const CholmodFactorization& factorization() const;
  /// The same factor as plain arrays (for the compliance backends). `sync`: extracted on the
  /// first call after compute_free_motion() and cached for the rest of the step; `async`: extracted
  /// by the worker. Its epochs (SparseFactor::values_epoch) tell a backend whether it changed.
  const SparseFactor& factor_view();
  FactorUpdateMode factor_update_mode() const { return m_factor_update.mode; }
  /// Factor age, CG iterations and waits of the last compute_free_motion().
  const FactorUpdateReport& factor_update_report() const { return m_factor_report; }

  /// Ends the step: dx = dx_free + `correction` (`#dofs` or empty), v = dx/h, x ⊕= dx
  /// (rotations by the exponential map). Requires compute_free_motion() first.
  void finish_step(const Eigen::Ref<const VectorX>& correction = VectorX());

private:
  std::string m_name;
  ObjectState m_state;
  std::vector<std::unique_ptr<ForceField>> m_force_fields;
  ImplicitEulerSystem m_system;
  CholmodFactorization m_factor;  // sync
  FactorUpdateOptions m_factor_update;
  std::unique_ptr<AsyncFactor> m_async;  // async
  FactorUpdateReport m_factor_report;
  SparseMatrix m_A;
  VectorX m_b;
  VectorX m_free_motion;
  VectorX m_increment;
  bool m_free_motion_ready = false;
  SparseFactor m_factor_view;
  bool m_factor_view_ready = false;
};

}  // namespace isoneedle::host
