#pragma once
/// One deformable object of a simulation: state, force fields, backward-Euler system, the solver
/// of its system.
#include <memory>
#include <string>
#include <vector>

#include "isoneedle/core/force_field.hpp"
#include "isoneedle/core/implicit_euler.hpp"
#include "isoneedle/core/state.hpp"
#include "isoneedle/core/system_solver.hpp"

namespace isoneedle {

/// A simulated object (tissue, skin, needle) with its own system A dx = b (paper eq. (1): one
/// A_i per object). Per step: compute_free_motion() (Algorithm 1 line 1), then the caller may
/// solve constraints with the factor (solver()), then finish_step() applies dx = dx_free + A⁻¹Hᵀλ.
/// Which factor a step uses (this step's A, or an older one factorized in the background) is the
/// solver's (SystemSolver; docs/factorization.md "Asynchronous factor update").
class SimulatedObject {
public:
  /// Takes ownership of `force_fields` and `solver` (null: SimplicialSystemSolver). Throws
  /// InputError for bad parameters or massless nodes.
  SimulatedObject(std::string name, ObjectState state, std::vector<std::unique_ptr<ForceField>> force_fields,
                  const ImplicitEulerParameters& parameters, std::unique_ptr<SystemSolver> solver = nullptr);
  SimulatedObject(const SimulatedObject&) = delete;
  SimulatedObject& operator=(const SimulatedObject&) = delete;

  const std::string& name() const { return m_name; }
  ObjectState& state() { return m_state; }
  const ObjectState& state() const { return m_state; }
  ImplicitEulerSystem& system() { return m_system; }
  const ImplicitEulerSystem& system() const { return m_system; }
  const std::vector<std::unique_ptr<ForceField>>& force_fields() const { return m_force_fields; }

  /// Assembles A and b at the current state and solves dx_free = A⁻¹ b (SystemSolver::
  /// solve_free_motion; see factor_update_report()). With a solver that assembles A itself
  /// (SystemSolver::assembles_matrix(), the runtime's `async`), only b is computed here,
  /// matrix-free, and solved with the factor the solver makes current: the step does no stiffness
  /// assembly. `external_force`: `#dofs` (N, N·m) or empty.
  /// Throws NumericalError naming the object if A is not SPD or the assembly fails.
  void compute_free_motion(const Eigen::Ref<const VectorX>& external_force = VectorX());
  /// Adds `delta` (`#dofs`) to dx_free: a change of prescribed increments within the step, whose
  /// effect on the free motion is linear (ImplicitEulerSystem::prescribed_response), Algorithm 1 line 14.
  void adjust_free_motion(const Eigen::Ref<const VectorX>& delta);
  /// dx_free of the current step (`#dofs`: m, rad).
  const VectorX& free_motion() const { return m_free_motion; }
  /// A of the current step (`#dofs by #dofs`, N/m): the matrix the step's factor is of (with a
  /// solver that assembles A itself, that of an earlier state: factor_update_report().factor_age).
  const SparseMatrix& system_matrix() const { return *m_step_matrix; }
  /// The solver of A, holding the factor the current step uses.
  const SystemSolver& solver() const { return *m_solver; }
  SystemSolver& solver() { return *m_solver; }
  /// solver().factor_view(): the step's factor as plain arrays, for the compliance backends.
  const SparseFactor& factor_view();
  /// Factor age, CG iterations and waits of the last compute_free_motion().
  const FactorUpdateReport& factor_update_report() const { return m_factor_report; }

  /// Ends the step: dx = dx_free + `correction` (`#dofs` or empty), v = dx/h, x ⊕= dx
  /// (rotations by the exponential map). Requires compute_free_motion() first.
  void finish_step(const Eigen::Ref<const VectorX>& correction = VectorX());
  /// The caller is done with this step (its reports and metrics are read): a solver that makes
  /// the next step's factor between steps (SystemSolver::end_step, the runtime's `ahead`) starts
  /// from the state now. Without this call such a solver factorizes in the next step instead.
  void end_step();

private:
  std::string m_name;
  ObjectState m_state;
  std::vector<std::unique_ptr<ForceField>> m_force_fields;
  ImplicitEulerSystem m_system;
  std::unique_ptr<SystemSolver> m_solver;
  FactorUpdateReport m_factor_report;
  SparseMatrix m_A;
  const SparseMatrix* m_step_matrix = &m_A;  // m_A, or the solver's matrix (assembles_matrix())
  VectorX m_b;
  VectorX m_free_motion;
  VectorX m_increment;
  bool m_free_motion_ready = false;
};

/// Free positions x + dx_free (translations only) of `object`, `#N by 3`, into `out`.
void free_positions(const SimulatedObject& object, Positions& out);

}  // namespace isoneedle
