#include "isoneedle/core/simulated_object.hpp"

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/error.hpp"

namespace isoneedle {
namespace {
std::vector<const ForceField*> borrow(const std::vector<std::unique_ptr<ForceField>>& owned) {
  std::vector<const ForceField*> raw;
  raw.reserve(owned.size());
  for (const auto& f : owned) raw.push_back(f.get());
  return raw;
}
}  // namespace

SimulatedObject::SimulatedObject(std::string name, ObjectState state,
                                 std::vector<std::unique_ptr<ForceField>> force_fields,
                                 const ImplicitEulerParameters& parameters, std::unique_ptr<SystemSolver> solver)
    : m_name(std::move(name)),
      m_state(std::move(state)),
      m_force_fields(std::move(force_fields)),
      m_system(borrow(m_force_fields), m_state.dof_count(), m_state.dofs_per_node(), parameters),
      m_solver(solver ? std::move(solver) : std::make_unique<SimplicialSystemSolver>()),
      m_free_motion(VectorX::Zero(m_state.dof_count())),
      m_increment(m_state.dof_count()) {
  if (m_state.velocity.size() != m_state.dof_count()) m_state.velocity = VectorX::Zero(m_state.dof_count());
}

void SimulatedObject::compute_free_motion(const Eigen::Ref<const VectorX>& external_force) {
  try {
    if (m_solver->assembles_matrix()) {
      // Matrix-free step: the solver's worker assembles and factorizes A; here only b.
      if (!m_system.has_pattern()) m_system.prepare_pattern(m_state);
      const MatrixAssembly& matrix = m_solver->begin_step(m_system, m_state, m_factor_report);
      m_system.assemble_right_hand_side(m_state, external_force, matrix, m_b);
      m_free_motion.resize(m_b.size());  // no-op after the first step
      m_solver->solve(m_b, m_free_motion);
      m_step_matrix = &matrix.A;
    } else {
      m_system.assemble(m_state, external_force, m_A, m_b);
      m_solver->solve_free_motion(m_A, m_b, m_free_motion, m_factor_report);
    }
  } catch (const NumericalError& e) {
    throw NumericalError("object '" + m_name + "': " + e.what());
  }
  m_free_motion_ready = true;
}

void SimulatedObject::adjust_free_motion(const Eigen::Ref<const VectorX>& delta) {
  ISONEEDLE_ASSERT(m_free_motion_ready && delta.size() == m_free_motion.size(), "adjust_free_motion() outside a step");
  m_free_motion += delta;
}

const SparseFactor& SimulatedObject::factor_view() { return m_solver->factor_view(); }

void SimulatedObject::finish_step(const Eigen::Ref<const VectorX>& correction) {
  ISONEEDLE_ASSERT(m_free_motion_ready, "finish_step() before compute_free_motion()");
  ISONEEDLE_ASSERT(correction.size() == 0 || correction.size() == m_state.dof_count(),
                   "correction must be empty or #dofs");
  m_increment = m_free_motion;
  if (correction.size() != 0) m_increment += correction;
  m_state.velocity = m_increment / m_system.parameters().time_step;
  apply_increment(m_state, m_increment);
  m_free_motion_ready = false;
}

void SimulatedObject::end_step() {
  if (m_solver->assembles_matrix()) m_solver->end_step(m_system, m_state);
}

void free_positions(const SimulatedObject& object, Positions& out) {
  const int d = object.state().dofs_per_node();
  out = object.state().positions;
  for (Index i = 0; i < out.rows(); ++i) out.row(i) += object.free_motion().segment<3>(i * d).transpose();
}

}  // namespace isoneedle
