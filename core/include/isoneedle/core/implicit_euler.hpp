#pragma once
/// Linearized backward Euler: the system A dx = b of one object for one time step.
#include <vector>

#include "isoneedle/core/force_field.hpp"
#include "isoneedle/core/task_runner.hpp"
#include "isoneedle/core/state.hpp"
#include "isoneedle/core/types.hpp"

namespace isoneedle {

/// Time-integration parameters (docs/design.md §3.4). Rayleigh damping D = α_M M + α_K K.
struct ImplicitEulerParameters {
  double time_step = 0.02;           ///< h, s (50 Hz control)
  double rayleigh_mass = 0.1;        ///< α_M, 1/s
  double rayleigh_stiffness = 0.01;  ///< α_K, s
  Vec3 gravity{0.0, 0.0, -9.81};     ///< m/s², applied to translational DOFs
};

/// Validates the parameters (finite, h > 0, α ≥ 0); throws InputError naming the field.
void validate(const ImplicitEulerParameters& p);

/// A system matrix assembled apart from its step's right-hand side (ImplicitEulerSystem::
/// assemble_matrix), e.g. by a background factorization from a copy of the state: A with its
/// Dirichlet rows and columns decoupled, and what a right-hand side needs of it.
struct MatrixAssembly {
  SparseMatrix A;  ///< `#dofs by #dofs`, the system's fixed pattern, N/m
  /// The fixed DOFs' columns of A before decoupling, in pattern order (the coupling A_ji u_i that
  /// a right-hand side moves across).
  std::vector<double> fixed_columns;
  Triplets triplets;  ///< scratch: stiffness entries, capacity kept
};

/// Assembles, for one object and one step, the linearized backward-Euler system
///
///   A dx = b,   A = (1/h² + α_M/h) M + (1 + α_K/h) K(x),   b = f(x) + f_ext + M v / h,
///
/// obtained from M (v⁺ − v)/h = f(x + dx) + f_ext − D v⁺ with v⁺ = dx/h and f(x + dx) ≈ f(x) − K dx.
/// dx (`#dofs`: m, and world rotation vectors in rad for 6-DOF nodes) is the increment of the step;
/// afterwards v⁺ = dx/h. A is SPD whenever K is PSD and M > 0 (all force fields' default tangents).
/// Constraint forces enter as A dx = b + Hᵀλ (λ in N; docs/conventions.md).
///
/// Fixed (Dirichlet) DOFs keep their row and column in the pattern: the row and column are zeroed,
/// the diagonal keeps its assembled value d, and b_i = d·u_i for the prescribed increment u_i (the
/// coupling A_ji u_i is moved to the right-hand side), so dx_i = u_i exactly and A stays SPD.
/// The sparsity pattern is built on the first call and reused: later calls write values in place
/// and do not allocate (the symbolic factorization of A can therefore be reused too).
class ImplicitEulerSystem {
public:
  /// `force_fields` are borrowed and must outlive this object; `dof_count` = state.dof_count().
  ImplicitEulerSystem(std::vector<const ForceField*> force_fields, Index dof_count, int dofs_per_node,
                      const ImplicitEulerParameters& parameters);

  /// Marks DOF `dof` as prescribed (Dirichlet); its increment defaults to 0 (fixed).
  void fix_dof(Index dof);
  /// Fixes all DOFs (3 or 6) of node `node`.
  void fix_node(Index node);
  /// Prescribed increment of a fixed DOF for the next assemble(), m or rad.
  void set_prescribed_increment(Index dof, double value);
  bool is_fixed(Index dof) const { return m_fixed[static_cast<std::size_t>(dof)] != 0; }

  /// Runs the per-element work of force fields that offer it (ForceField::parallel_element_count)
  /// on `runner` (borrowed, must outlive this object; null: in order on the caller's thread, the
  /// default). With T > 1 threads the elements are split into T contiguous ranges, each with its
  /// own force vector, summed in range order: bit-identical for a fixed T, equal to the sequential
  /// result up to rounding (docs/factorization.md "Parallel assembly").
  void set_task_runner(TaskRunner* runner) { m_runner = runner; }
  /// The runner of set_task_runner() (null: none), for other per-element work of the object.
  TaskRunner* task_runner() const { return m_runner; }

  /// Assembles A (`#dofs by #dofs`, full symmetric storage) and b (`#dofs`) at `state`.
  /// `external_force` (`#dofs`, N and N·m) is added to b, may be empty. Gravity is added here.
  void assemble(const ObjectState& state, const Eigen::Ref<const VectorX>& external_force, SparseMatrix& A,
                VectorX& b);

  /// True once the sparsity pattern of A exists (after the first assemble() or prepare_pattern()).
  bool has_pattern() const { return m_pattern_built; }
  /// Builds the fixed sparsity pattern of A from the force fields' stiffness topology at `state`,
  /// without assembling values: what assemble_matrix() needs first.
  void prepare_pattern(const ObjectState& state);

  /// A alone at `state` (stiffness and mass, Dirichlet rows and columns decoupled as in
  /// assemble(); bit-identical to assemble()'s A at the same state) into `out`. Const and
  /// sequential: may run on another thread while the step calls assemble_right_hand_side() (it
  /// touches only `out`). Requires has_pattern(); allocates only on `out`'s first use.
  void assemble_matrix(const ObjectState& state, MatrixAssembly& out) const;

  /// b alone at `state`, matrix-free: b = f(x) + f_ext + f_gravity + M v / h with the internal
  /// force f(x) of the force fields (element rotations and forces, no stiffness; element-parallel
  /// on the task runner), and the Dirichlet terms taken from `matrix` — the A the step's factor is
  /// of: b_j −= A(j, i) u_i on free rows j, b_i = A(i, i) u_i on fixed rows i, so that dx_i = u_i
  /// exactly with that factor. With `matrix` assembled at this very state, b equals assemble()'s
  /// up to the rounding of the force summation. `b`: `#dofs`, N. Requires has_pattern().
  void assemble_right_hand_side(const ObjectState& state, const Eigen::Ref<const VectorX>& external_force,
                                const MatrixAssembly& matrix, VectorX& b);

  /// ∂b/∂u_dof of the last assemble(): the right-hand side's response to the prescribed increment
  /// of fixed DOF `dof` (`#dofs`): −A(:, dof) on free rows, the kept diagonal d on row `dof`. The
  /// free motion responds to prescribed increments linearly, dx_free(u) = dx_free + A⁻¹ Σ r_dof u_dof
  /// (how the inverse loop moves the needle base without refactorizing, docs/design.md §6.3).
  void prescribed_response(Index dof, Eigen::Ref<VectorX> r) const;

  /// Lumped mass diagonal (`#dofs`).
  const VectorX& lumped_mass() const { return m_mass; }
  const ImplicitEulerParameters& parameters() const { return m_parameters; }
  /// Total kinetic energy ½ vᵀ M v of `state`, J.
  double kinetic_energy(const ObjectState& state) const;
  /// Sum of the force fields' potential energies, J.
  double potential_energy(const ObjectState& state) const;

private:
  void build_pattern(SparseMatrix& A);
  void add_internal_force(const ObjectState& state);  // m_force += f(x), element-parallel where offered
  void scatter_values(const Triplets& triplets, double* values) const;
  void finish_right_hand_side(const ObjectState& state, const Eigen::Ref<const VectorX>& external_force,
                              const SparseMatrix& A, const double* fixed_columns, VectorX& b) const;
  void decouple_fixed(double* values) const;
  double stiffness_scale() const;

  std::vector<const ForceField*> m_force_fields;
  ImplicitEulerParameters m_parameters;
  Index m_dof_count;
  int m_dofs_per_node;
  VectorX m_mass;
  std::vector<char> m_fixed;
  VectorX m_prescribed;
  VectorX m_force;       // scratch: internal force
  Triplets m_triplets;   // scratch: stiffness entries, capacity kept between steps
  TaskRunner* m_runner = nullptr;
  std::vector<VectorX> m_partial_force;  // scratch: one force vector per parallel range
  std::vector<int> m_pattern_outer, m_pattern_inner;  // A's fixed pattern (CSC), for assemble_matrix()
  std::vector<int> m_slot_of_triplet;  // triplet k -> index into A.valuePtr()
  std::vector<int> m_diagonal_slot;    // dof i -> index of A(i,i)
  std::vector<double> m_fixed_column_values;  // values of fixed columns before decoupling, in pattern order
  std::vector<int> m_fixed_column_start;      // dof -> offset into m_fixed_column_values, -1 if free
  const SparseMatrix* m_last_A = nullptr;
  bool m_pattern_built = false;
};

}  // namespace isoneedle
