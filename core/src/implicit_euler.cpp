#include "isoneedle/core/implicit_euler.hpp"

#include <algorithm>
#include <cmath>
#include <numeric>
#include <string>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/error.hpp"

namespace isoneedle {

void validate(const ImplicitEulerParameters& p) {
  auto require = [](bool ok, const char* field, const std::string& expected) {
    if (!ok) throw InputError(field, "expected " + expected);
  };
  require(std::isfinite(p.time_step) && p.time_step > 0.0, "time_step", "a finite time step > 0 s");
  require(std::isfinite(p.rayleigh_mass) && p.rayleigh_mass >= 0.0, "rayleigh_mass", "a finite value >= 0");
  require(std::isfinite(p.rayleigh_stiffness) && p.rayleigh_stiffness >= 0.0, "rayleigh_stiffness",
          "a finite value >= 0");
  require(p.gravity.allFinite(), "gravity", "three finite components (m/s^2)");
}

ImplicitEulerSystem::ImplicitEulerSystem(std::vector<const ForceField*> force_fields, Index dof_count,
                                         int dofs_per_node, const ImplicitEulerParameters& parameters)
    : m_force_fields(std::move(force_fields)),
      m_parameters(parameters),
      m_dof_count(dof_count),
      m_dofs_per_node(dofs_per_node),
      m_mass(VectorX::Zero(dof_count)),
      m_fixed(static_cast<std::size_t>(dof_count), 0),
      m_prescribed(VectorX::Zero(dof_count)),
      m_force(dof_count) {
  validate(parameters);
  ISONEEDLE_ASSERT(dofs_per_node == 3 || dofs_per_node == 6, "dofs_per_node must be 3 or 6");
  ISONEEDLE_ASSERT(dof_count % dofs_per_node == 0, "dof_count must be a multiple of dofs_per_node");
  for (const ForceField* f : m_force_fields) {
    ISONEEDLE_ASSERT(f != nullptr, "null force field");
    f->add_lumped_mass(m_mass);
  }
  for (Index i = 0; i < dof_count; ++i)
    if (!(m_mass[i] > 0.0))
      throw InputError("node " + std::to_string(i / dofs_per_node),
                       "has no mass on DOF " + std::to_string(i % dofs_per_node) +
                           " (node not used by any element?); expected a positive lumped mass");
}

void ImplicitEulerSystem::fix_dof(Index dof) {
  ISONEEDLE_ASSERT(dof >= 0 && dof < m_dof_count, "DOF index out of range");
  m_fixed[static_cast<std::size_t>(dof)] = 1;
}

void ImplicitEulerSystem::fix_node(Index node) {
  for (int k = 0; k < m_dofs_per_node; ++k) fix_dof(node * m_dofs_per_node + k);
}

void ImplicitEulerSystem::set_prescribed_increment(Index dof, double value) {
  ISONEEDLE_ASSERT(dof >= 0 && dof < m_dof_count && is_fixed(dof), "prescribed increment on a free DOF");
  m_prescribed[dof] = value;
}

double ImplicitEulerSystem::stiffness_scale() const { return 1.0 + m_parameters.rayleigh_stiffness / m_parameters.time_step; }

void ImplicitEulerSystem::build_pattern(SparseMatrix& A) {
  // The pattern is the union of every stiffness entry and the full diagonal (mass). Entries are
  // sorted once; each triplet remembers its slot so later steps scatter values without searching.
  const int n = static_cast<int>(m_dof_count);
  std::vector<std::pair<long long, int>> keys;  // (col*n + row, triplet index or -1-dof for diagonal)
  keys.reserve(m_triplets.size() + static_cast<std::size_t>(n));
  for (std::size_t k = 0; k < m_triplets.size(); ++k)
    keys.emplace_back(static_cast<long long>(m_triplets[k].col()) * n + m_triplets[k].row(), static_cast<int>(k));
  for (int i = 0; i < n; ++i) keys.emplace_back(static_cast<long long>(i) * n + i, -1 - i);
  std::sort(keys.begin(), keys.end());

  std::vector<int> outer(static_cast<std::size_t>(n) + 1, 0), inner;
  m_slot_of_triplet.assign(m_triplets.size(), -1);
  m_diagonal_slot.assign(static_cast<std::size_t>(n), -1);
  long long previous = -1;
  for (const auto& [key, id] : keys) {
    if (key != previous) {
      inner.push_back(static_cast<int>(key % n));
      ++outer[static_cast<std::size_t>(key / n) + 1];
      previous = key;
    }
    const int slot = static_cast<int>(inner.size()) - 1;
    if (id >= 0)
      m_slot_of_triplet[static_cast<std::size_t>(id)] = slot;
    else
      m_diagonal_slot[static_cast<std::size_t>(-1 - id)] = slot;
  }
  std::partial_sum(outer.begin(), outer.end(), outer.begin());
  A.resize(n, n);
  A.resizeNonZeros(static_cast<Index>(inner.size()));
  std::copy(outer.begin(), outer.end(), A.outerIndexPtr());
  std::copy(inner.begin(), inner.end(), A.innerIndexPtr());
  // Where each fixed DOF's column sits in the copies of fixed columns (m_fixed_column_values,
  // MatrixAssembly::fixed_columns).
  m_fixed_column_start.assign(static_cast<std::size_t>(m_dof_count), -1);
  std::size_t total = 0;
  for (Index j = 0; j < m_dof_count; ++j)
    if (is_fixed(j)) {
      m_fixed_column_start[static_cast<std::size_t>(j)] = static_cast<int>(total);
      total += static_cast<std::size_t>(outer[static_cast<std::size_t>(j) + 1] - outer[static_cast<std::size_t>(j)]);
    }
  m_fixed_column_values.resize(total);
  m_pattern_outer = std::move(outer);
  m_pattern_inner = std::move(inner);
  m_pattern_built = true;
}

void ImplicitEulerSystem::prepare_pattern(const ObjectState& state) {
  ISONEEDLE_ASSERT(state.dof_count() == m_dof_count && state.dofs_per_node() == m_dofs_per_node,
                   "state does not match the system");
  m_triplets.clear();
  for (const ForceField* f : m_force_fields) f->add_stiffness(state, stiffness_scale(), m_triplets);
  SparseMatrix pattern;
  build_pattern(pattern);
}

void ImplicitEulerSystem::scatter_values(const Triplets& triplets, double* values) const {
  ISONEEDLE_ASSERT(m_slot_of_triplet.size() == triplets.size(),
                   "force fields changed their stiffness topology between steps");
  const double h = m_parameters.time_step;
  const double mass_scale = 1.0 / (h * h) + m_parameters.rayleigh_mass / h;
  std::fill(values, values + m_pattern_inner.size(), 0.0);
  for (std::size_t k = 0; k < triplets.size(); ++k) values[m_slot_of_triplet[k]] += triplets[k].value();
  for (Index i = 0; i < m_dof_count; ++i) values[m_diagonal_slot[static_cast<std::size_t>(i)]] += mass_scale * m_mass[i];
}

void ImplicitEulerSystem::decouple_fixed(double* values) const {
  const int* outer = m_pattern_outer.data();
  const int* inner = m_pattern_inner.data();
  for (Index j = 0; j < m_dof_count; ++j) {
    for (int p = outer[j]; p < outer[j + 1]; ++p) {
      const Index i = inner[p];
      if (i != j && (is_fixed(i) || is_fixed(j))) values[p] = 0.0;
    }
  }
}

void ImplicitEulerSystem::finish_right_hand_side(const ObjectState& state, const Eigen::Ref<const VectorX>& external_force,
                                                 const SparseMatrix& A, const double* fixed_columns, VectorX& b) const {
  // b holds f(x): b = f(x) + f_ext + f_gravity + M v / h.
  const double h = m_parameters.time_step;
  if (external_force.size() != 0) b += external_force;
  const int d = m_dofs_per_node;
  for (Index i = 0; i < state.node_count(); ++i) b.segment<3>(i * d) += m_mass.segment<3>(i * d).cwiseProduct(m_parameters.gravity);
  if (state.velocity.size() == m_dof_count) b += m_mass.cwiseProduct(state.velocity) / h;

  // Dirichlet DOFs: the known columns moved to the right-hand side; the kept diagonal on fixed rows.
  const int* outer = A.outerIndexPtr();
  const int* inner = A.innerIndexPtr();
  for (Index j = 0; j < m_dof_count; ++j) {
    if (!is_fixed(j)) continue;
    const double u = m_prescribed[j];
    const double* column = fixed_columns + m_fixed_column_start[static_cast<std::size_t>(j)] - outer[j];
    for (int p = outer[j]; p < outer[j + 1]; ++p)
      if (!is_fixed(inner[p])) b[inner[p]] -= column[p] * u;
  }
  const double* values = A.valuePtr();
  for (Index j = 0; j < m_dof_count; ++j)
    if (is_fixed(j)) b[j] = values[m_diagonal_slot[static_cast<std::size_t>(j)]] * m_prescribed[j];
}

void ImplicitEulerSystem::assemble(const ObjectState& state, const Eigen::Ref<const VectorX>& external_force,
                                   SparseMatrix& A, VectorX& b) {
  ISONEEDLE_ASSERT(state.dof_count() == m_dof_count && state.dofs_per_node() == m_dofs_per_node,
                   "state does not match the system");
  ISONEEDLE_ASSERT(external_force.size() == 0 || external_force.size() == m_dof_count,
                   "external force must be empty or #dofs");
  const double scale = stiffness_scale();

  m_triplets.clear();  // keeps its capacity: no allocation after the first step
  m_force.setZero();
  for (const ForceField* f : m_force_fields) {
    const Index elements = f->parallel_element_count();
    const int tasks = element_task_count(m_runner, elements);
    if (tasks <= 1) {
      f->add_force_and_stiffness(state, scale, m_force, m_triplets);
      continue;
    }
    const Index per = f->entries_per_element();
    const std::size_t at = m_triplets.size();
    m_triplets.resize(at + static_cast<std::size_t>(elements * per));  // within the capacity after the first step
    if (m_partial_force.size() < static_cast<std::size_t>(tasks)) m_partial_force.resize(static_cast<std::size_t>(tasks));
    Triplet* K = m_triplets.data() + at;
    auto range = [&](int t) {
      const Index begin = elements * t / tasks, end = elements * (t + 1) / tasks;
      VectorX& partial = m_partial_force[static_cast<std::size_t>(t)];
      partial.setZero(m_dof_count);
      f->add_force_and_stiffness_elements(state, scale, begin, end, partial, K + begin * per);
    };
    m_runner->for_each(tasks, range);
    for (int t = 0; t < tasks; ++t) m_force += m_partial_force[static_cast<std::size_t>(t)];
  }
  if (!m_pattern_built || A.rows() != m_dof_count || A.nonZeros() == 0) build_pattern(A);

  double* values = A.valuePtr();
  scatter_values(m_triplets, values);
  const int* outer = A.outerIndexPtr();
  for (Index j = 0; j < m_dof_count; ++j)
    if (is_fixed(j))
      std::copy(values + outer[j], values + outer[j + 1],
                m_fixed_column_values.begin() + m_fixed_column_start[static_cast<std::size_t>(j)]);
  m_last_A = &A;
  decouple_fixed(values);
  b = m_force;
  finish_right_hand_side(state, external_force, A, m_fixed_column_values.data(), b);
}

void ImplicitEulerSystem::assemble_matrix(const ObjectState& state, MatrixAssembly& out) const {
  ISONEEDLE_ASSERT(m_pattern_built, "assemble_matrix() needs the pattern (assemble() or prepare_pattern() first)");
  ISONEEDLE_ASSERT(state.dof_count() == m_dof_count && state.dofs_per_node() == m_dofs_per_node,
                   "state does not match the system");
  out.triplets.clear();  // keeps its capacity
  for (const ForceField* f : m_force_fields) f->add_stiffness(state, stiffness_scale(), out.triplets);
  SparseMatrix& A = out.A;
  if (A.rows() != m_dof_count || A.nonZeros() != static_cast<Index>(m_pattern_inner.size())) {  // first use
    A.resize(m_dof_count, m_dof_count);
    A.resizeNonZeros(static_cast<Index>(m_pattern_inner.size()));
    std::copy(m_pattern_outer.begin(), m_pattern_outer.end(), A.outerIndexPtr());
    std::copy(m_pattern_inner.begin(), m_pattern_inner.end(), A.innerIndexPtr());
    out.fixed_columns.resize(m_fixed_column_values.size());
  }
  double* values = A.valuePtr();
  scatter_values(out.triplets, values);
  const int* outer = m_pattern_outer.data();
  for (Index j = 0; j < m_dof_count; ++j)
    if (is_fixed(j))
      std::copy(values + outer[j], values + outer[j + 1],
                out.fixed_columns.begin() + m_fixed_column_start[static_cast<std::size_t>(j)]);
  decouple_fixed(values);
}

void ImplicitEulerSystem::add_internal_force(const ObjectState& state) {
  for (const ForceField* f : m_force_fields) {
    const Index elements = f->parallel_element_count();
    const int tasks = element_task_count(m_runner, elements);
    if (tasks <= 1) {
      f->add_force(state, m_force);
      continue;
    }
    if (m_partial_force.size() < static_cast<std::size_t>(tasks)) m_partial_force.resize(static_cast<std::size_t>(tasks));
    auto range = [&](int t) {
      VectorX& partial = m_partial_force[static_cast<std::size_t>(t)];
      partial.setZero(m_dof_count);
      f->add_force_elements(state, elements * t / tasks, elements * (t + 1) / tasks, partial);
    };
    m_runner->for_each(tasks, range);
    for (int t = 0; t < tasks; ++t) m_force += m_partial_force[static_cast<std::size_t>(t)];
  }
}

void ImplicitEulerSystem::assemble_right_hand_side(const ObjectState& state, const Eigen::Ref<const VectorX>& external_force,
                                                   const MatrixAssembly& matrix, VectorX& b) {
  ISONEEDLE_ASSERT(m_pattern_built, "assemble_right_hand_side() needs the pattern (assemble() or prepare_pattern() first)");
  ISONEEDLE_ASSERT(state.dof_count() == m_dof_count && state.dofs_per_node() == m_dofs_per_node,
                   "state does not match the system");
  ISONEEDLE_ASSERT(external_force.size() == 0 || external_force.size() == m_dof_count,
                   "external force must be empty or #dofs");
  ISONEEDLE_ASSERT(matrix.A.rows() == m_dof_count && matrix.A.nonZeros() == static_cast<Index>(m_pattern_inner.size()) &&
                       matrix.fixed_columns.size() == m_fixed_column_values.size(),
                   "the matrix is not of this system's pattern");
  m_force.setZero();
  add_internal_force(state);
  b = m_force;
  finish_right_hand_side(state, external_force, matrix.A, matrix.fixed_columns.data(), b);
}

void ImplicitEulerSystem::prescribed_response(Index dof, Eigen::Ref<VectorX> r) const {
  ISONEEDLE_ASSERT(m_last_A != nullptr && is_fixed(dof) && r.size() == m_dof_count,
                   "prescribed_response() needs a fixed DOF and a previous assemble()");
  ISONEEDLE_ASSERT(m_fixed_column_start.size() == static_cast<std::size_t>(m_dof_count) &&
                       m_fixed_column_start[static_cast<std::size_t>(dof)] >= 0,
                   "DOF was fixed after the last assemble()");
  r.setZero();
  const int* outer = m_last_A->outerIndexPtr();
  const int* inner = m_last_A->innerIndexPtr();
  const double* column = m_fixed_column_values.data() + m_fixed_column_start[static_cast<std::size_t>(dof)];
  for (int p = outer[dof]; p < outer[dof + 1]; ++p)
    if (!is_fixed(inner[p])) r[inner[p]] = -column[p - outer[dof]];
  r[dof] = m_last_A->valuePtr()[m_diagonal_slot[static_cast<std::size_t>(dof)]];
}

double ImplicitEulerSystem::kinetic_energy(const ObjectState& state) const {
  if (state.velocity.size() != m_dof_count) return 0.0;
  return 0.5 * state.velocity.dot(m_mass.cwiseProduct(state.velocity));
}

double ImplicitEulerSystem::potential_energy(const ObjectState& state) const {
  double e = 0.0;
  for (const ForceField* f : m_force_fields) e += f->potential_energy(state);
  return e;
}

}  // namespace isoneedle
