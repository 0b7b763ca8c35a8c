#include "isoneedle/core/predictor.hpp"

#include <utility>

#include "isoneedle/core/assert.hpp"

namespace isoneedle {

void StepTarget::objective_inputs(const Positions& needle_nodes, const Vec3& tumour_moved, ObjectiveInputs& in) const {
  const PathPoint target = following(tumour_moved);
  needle_objective_inputs(needle_nodes, target.point, target.tangent, entry, in);
}

// ---- Predictor ----------------------------------------------------------------------------------

Predictor::Predictor(PredictorSpec spec) : m_spec(std::move(spec)) {}

void Predictor::build_rows(const std::vector<SimulatedObject*>&, const StepTarget&) {}

const SparseMatrix& Predictor::objective_rows(int) const {
  static const SparseMatrix none;
  return none;
}

MatrixX& Predictor::objective_compliance(int) {
  throw ContractViolation("Predictor::objective_compliance: the method has no objective rows");
}

const MatrixX& Predictor::objective_compliance(int) const {
  throw ContractViolation("Predictor::objective_compliance: the method has no objective rows");
}

void Predictor::prepare(const PredictionStep&) {}

// ---- The paper: isolated objective constraints --------------------------------------------------

void IsoPredictor::predict(const PredictionStep& step, const ConstraintResponse& response, VectorX& e) {
  const std::vector<SimulatedObject*>& objects = *step.objects;
  const std::vector<MatrixX>& W_O = *step.W_O;
  const ObjectState& needle = objects[0]->state();
  const Positions& x = needle.positions;
  const Index nodes = needle.node_count();
  const int d = needle.dofs_per_node();
  // Eq. (8): x_iso = x_free,O + W_O λ on the isolated DOFs only.
  m_needle_iso.noalias() = W_O[0] * response.lambda;
  m_needle_after.resize(nodes, 3);
  for (Index i = 0; i < nodes; ++i)
    m_needle_after.row(i) = x.row(i) + response.dx.segment<3>(d * i).transpose() + m_needle_iso.segment<3>(3 * i).transpose();
  Vec3 tumour = step.target.tumour;
  if (const std::optional<TumourPoint>& t = spec().tumour) {
    const auto o = static_cast<std::size_t>(t->object);
    free_positions(*objects[o], m_tissue_free);
    m_tumour_iso.noalias() = W_O[o] * response.lambda;
    tumour = tetrahedron_point_position(m_tissue_free, t->point) + m_tumour_iso;
  }
  step.target.objective_inputs(m_needle_after, tumour, m_moved);
  evaluate(m_moved, e);
}

void IsoPredictor::evaluate(const ObjectiveInputs& moved, VectorX& e) const {
  evaluate_objectives(moved, spec().objectives, e);
}

void LinearizedPredictor::prepare(const PredictionStep& step) {
  step.target.objective_inputs((*step.objects)[0]->state().positions, step.target.tumour, m_at_start);
}

void LinearizedPredictor::evaluate(const ObjectiveInputs& moved, VectorX& e) const {
  e = evaluate_linearized(m_at_start, moved, spec().objectives);  // first-order objectives (allocates)
}

// ---- [16]: the full correction ------------------------------------------------------------------

void ReprojectionPredictor::predict(const PredictionStep& step, const ConstraintResponse& response, VectorX& e) {
  const std::vector<SimulatedObject*>& objects = *step.objects;
  const std::vector<SparseMatrix>& H = *step.H;
  SimulatedObject& needle = *objects[0];
  const Positions& x = needle.state().positions;
  const Index nodes = needle.state().node_count();
  const int d = needle.state().dofs_per_node();
  // The full correction over all DOFs of the needle, then E.
  m_needle_dx = response.dx;
  if (step.rows > 0 && H[0].nonZeros() > 0) {
    m_needle_force.noalias() = H[0].transpose() * response.lambda;
    m_needle_correction.resize(m_needle_dx.size());
    needle.solver().solve(m_needle_force, m_needle_correction);
    m_needle_dx += m_needle_correction;
  }
  m_needle_after.resize(nodes, 3);
  for (Index i = 0; i < nodes; ++i) m_needle_after.row(i) = x.row(i) + m_needle_dx.segment<3>(d * i).transpose();
  const Vec3 tumour = spec().tumour ? corrected_tumour(step, response.lambda) : step.target.tumour;
  step.target.objective_inputs(m_needle_after, tumour, m_moved);
  evaluate_objectives(m_moved, spec().objectives, e);
}

Vec3 ReprojectionPredictor::corrected_tumour(const PredictionStep& step, const VectorX& lambda) {
  const TumourPoint& tumour = *spec().tumour;
  const auto o = static_cast<std::size_t>(tumour.object);
  SimulatedObject& t = *(*step.objects)[o];
  m_tissue_dx = t.free_motion();
  const SparseMatrix& H_t = (*step.H)[o];
  if (step.rows > 0 && H_t.nonZeros() > 0) {
    m_tissue_force.noalias() = H_t.transpose() * lambda;
    m_tissue_correction.resize(m_tissue_dx.size());
    t.solver().solve(m_tissue_force, m_tissue_correction);
    m_tissue_dx += m_tissue_correction;
  }
  m_tissue_positions = t.state().positions;
  for (Index i = 0; i < m_tissue_positions.rows(); ++i) m_tissue_positions.row(i) += m_tissue_dx.segment<3>(3 * i).transpose();
  return tetrahedron_point_position(m_tissue_positions, tumour.point);
}

// ---- [15]: the objectives as constraint rows ----------------------------------------------------

VirtualPredictor::VirtualPredictor(PredictorSpec spec)
    : Predictor(std::move(spec)),
      m_H(this->spec().object_count),
      m_W(this->spec().object_count),
      m_groups(objective_groups(this->spec().objectives)),
      m_parameters(this->spec().parameters) {}

void VirtualPredictor::build_rows(const std::vector<SimulatedObject*>& objects, const StepTarget& target) {
  const PathPoint q = target.with_end(target.end);
  needle_objective_inputs(objects[0]->state().positions, q.point, q.tangent, target.entry, m_at);
  VirtualObjectiveRows rows = virtual_objective_rows(m_at, spec().objectives, objects[0]->state().dofs_per_node());
  m_H[0] = std::move(rows.needle);
  m_free = std::move(rows.value);
  if (const std::optional<TumourPoint>& tumour = spec().tumour) {
    // The target rides on the tumour's material point: ∂q_target/∂q_tumour (central differences of
    // the path's motion; exact for a translation-only dependence), then its barycentric selector.
    Mat3 M;
    constexpr double d = 1e-6;  // m
    for (int k = 0; k < 3; ++k)
      M.col(k) = (target.with_end(target.end + d * Vec3::Unit(k)).point - target.with_end(target.end - d * Vec3::Unit(k)).point) /
                 (2 * d);
    const MatrixX through = rows.target * M;
    m_H[static_cast<std::size_t>(tumour->object)] = SparseMatrix(through.sparseView()) * spec().tumour_selector;
  }
}

void VirtualPredictor::prepare(const PredictionStep& step) {
  const std::vector<SimulatedObject*>& objects = *step.objects;
  m_W_total.setZero(objective_count(spec().objectives), step.rows);
  for (const MatrixX& part : m_W)
    if (part.rows() > 0) m_W_total += part;
  for (std::size_t o = 1; o < objects.size(); ++o)
    if (m_H[o].rows() > 0) m_free.noalias() += m_H[o] * objects[o]->free_motion();
  // This step's subset of T by the tip's location (ObjectiveSubset::tip_location).
  const VectorX& weights = spec().parameters.objective_weights;
  for (std::size_t r = 0; r < m_groups.size(); ++r) {
    const ObjectiveGroup g = m_groups[r];
    const bool active = spec().virtual_method.objective_subset == ObjectiveSubset::all || step.tip_location == 2 ||
                        g == ObjectiveGroup::position || (step.tip_location == 1 && g == ObjectiveGroup::rcm);
    m_parameters.objective_weights[static_cast<Index>(r)] = active ? weights[static_cast<Index>(r)] : 0.0;
  }
}

void VirtualPredictor::predict(const PredictionStep& step, const ConstraintResponse& response, VectorX& e) {
  // E read from the extended constraint space: E(at) + H_E (dx_free(ΔX) + A⁻¹ Hᵀ λ).
  e = m_free;
  e.noalias() += m_H[0] * response.dx;
  if (step.rows > 0) e.noalias() += m_W_total * response.lambda;
}

// ---- The factory --------------------------------------------------------------------------------

std::unique_ptr<Predictor> make_predictor(ControlMethod method, const PredictorSpec& spec) {
  switch (method) {
    case ControlMethod::none: return nullptr;
    case ControlMethod::iso: return std::make_unique<IsoPredictor>(spec);
    case ControlMethod::linearized: return std::make_unique<LinearizedPredictor>(spec);
    case ControlMethod::reprojection: return std::make_unique<ReprojectionPredictor>(spec);
    case ControlMethod::virtual_rows: return std::make_unique<VirtualPredictor>(spec);
  }
  return nullptr;
}

}  // namespace isoneedle
