#include "isoneedle/core/inverse_controller.hpp"

#include <algorithm>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/error.hpp"

namespace isoneedle {
namespace {

/// The priority level of each entry of `set` (control.priority), or empty without priorities.
std::vector<int> priority_levels(const ControlSpec& control, const ObjectiveSet& set) {
  std::vector<int> levels;
  if (control.priority.empty()) return levels;
  for (const ObjectiveGroup g : objective_groups(set))
    for (const auto& [group, level] : control.priority)
      if (group == g) levels.push_back(level);
  return levels;
}

}  // namespace

void check_causal_control(const ControlSpec& control, const std::string& latency_where, const std::string& gain_where) {
  if (control.latency_steps < 0 || control.latency_steps > max_latency_steps)
    throw InputError(latency_where, "expected 0 to " + std::to_string(max_latency_steps) + " steps, got " +
                                        std::to_string(control.latency_steps));
  if (!(control.gain > 0.0 && control.gain <= 1.0))
    throw InputError(gain_where, "expected a gain in (0, 1], got " + std::to_string(control.gain));
}

void BaseResponse::compute(SimulatedObject& needle, const ConstraintRows& rows) {
  const Index n = needle.state().dof_count();
  m_G.resize(n, 6);
  m_response.resize(n);
  for (int k = 0; k < 6; ++k) {
    needle.system().prescribed_response(k, m_response);
    needle.solver().solve(m_response, m_G.col(k));
  }
  rows.jacobian(0, m_H_needle);
  m_HG.noalias() = m_H_needle * m_G;
}

void BaseResponse::apply(SimulatedObject& needle, ConstraintRows& rows, const Vec6& command) {
  m_dx.noalias() = m_G * command;
  needle.adjust_free_motion(m_dx);
  m_delta = rows.violations();
  m_delta.noalias() -= m_HG * command;
  for (Index r = 0; r < rows.size(); ++r) rows.set_violation(r, m_delta[r]);
  for (int k = 0; k < 6; ++k) needle.system().set_prescribed_increment(k, command[k]);
}

std::vector<SparseMatrix> InverseController::objective_selectors(const std::vector<SimulatedObject*>& objects,
                                                                 const std::optional<TumourPoint>& tumour) {
  std::vector<SparseMatrix> H_O;
  for (const SimulatedObject* o : objects) H_O.emplace_back(0, o->state().dof_count());
  const Index nodes = objects[0]->state().node_count();
  const int d = objects[0]->state().dofs_per_node();
  Triplets t;
  for (Index i = 0; i < nodes; ++i)
    for (int k = 0; k < 3; ++k) t.emplace_back(static_cast<int>(3 * i + k), static_cast<int>(d * i + k), 1.0);
  H_O[0].resize(3 * nodes, objects[0]->state().dof_count());
  H_O[0].setFromTriplets(t.begin(), t.end());
  if (tumour) {
    t.clear();
    for (int c = 0; c < 4; ++c)
      for (int k = 0; k < 3; ++k)
        t.emplace_back(k, static_cast<int>(3 * tumour->point.nodes[static_cast<std::size_t>(c)] + k), tumour->point.barycentric[c]);
    SparseMatrix& H = H_O[static_cast<std::size_t>(tumour->object)];
    H.resize(3, objects[static_cast<std::size_t>(tumour->object)]->state().dof_count());
    H.setFromTriplets(t.begin(), t.end());
  }
  return H_O;
}

InverseController::InverseController(const ControlSpec& control, const TrajectorySpec& trajectory,
                                     const std::vector<SimulatedObject*>& objects, std::optional<TumourPoint> tumour,
                                     const RateLimits& limits, double time_step, const ConstraintSolverOptions& solver,
                                     const std::string& where)
    : m_control(control),
      m_trajectory(trajectory),
      m_path(trajectory.points, where),
      m_entry(trajectory.points.front()),
      m_tumour(tumour),
      m_limits(limits),
      m_h(time_step),
      m_solver_options(solver) {
  const Positions& x = objects[0]->state().positions;
  m_path_chord = (x.row(x.rows() - 1) - x.row(x.rows() - 2)).norm();  // the tip element's rest length
  m_priority_levels = priority_levels(control, control.objectives);
  PredictorSpec spec;
  spec.objectives = control.objectives;
  spec.parameters = control.parameters;
  if (spec.parameters.objective_weights.size() == 0)
    spec.parameters.objective_weights = default_objective_weights(control.objectives);
  spec.virtual_method = control.virtual_method;
  spec.tumour = m_tumour;
  if (m_tumour) spec.tumour_selector = objective_selectors(objects, m_tumour)[static_cast<std::size_t>(m_tumour->object)];
  spec.object_count = objects.size();
  m_predictor = make_predictor(control.method, spec);
  if (control.cross_check != control.method) m_cross_check = make_predictor(control.cross_check, spec);
  ISONEEDLE_ASSERT(!(m_predictor && m_cross_check && m_predictor->has_objective_rows() && m_cross_check->has_objective_rows()),
                   "InverseController: objective rows of one predictor at most");
}

void InverseController::set_measured_target(const Vec3& target) {
  if (!target.allFinite()) throw InputError("measured target", "position must be finite (m)");
  // The path is pinned at the entry point and at the target (MovingPath): they must be apart.
  if ((target - m_entry).norm() < 1e-6)
    throw InputError("measured target", "expected a position at least 1e-6 m from the trajectory's entry point (the path "
                                        "runs from the entry to the target)");
  m_measured_target = target;
}

Vec3 InverseController::tumour_position(const std::vector<SimulatedObject*>& objects) const {
  if (!m_tumour) return Vec3::Zero();
  return tetrahedron_point_position(objects[static_cast<std::size_t>(m_tumour->object)]->state().positions, m_tumour->point);
}

Vec3 InverseController::path_end(const std::vector<SimulatedObject*>& objects) const {
  if (m_measured_target) return *m_measured_target;
  if (m_tumour) return tumour_position(objects) + m_tumour->offset;
  return m_path.planned().back();
}

double InverseController::target_arc(double t) const {
  return m_trajectory.target_speed > 0 ? std::min(m_path.length(), m_trajectory.target_speed * t) : m_path.length();
}

PathPoint InverseController::target_at(double t, const std::vector<SimulatedObject*>& objects) const {
  return m_path.at(target_arc(t), m_entry, path_end(objects), m_path_chord);
}

Positions InverseController::current_path(const std::vector<SimulatedObject*>& objects) const {
  const std::vector<Vec3>& planned = m_path.planned();
  const PathMotion motion = m_path.motion(m_entry, path_end(objects));
  Positions out(static_cast<Index>(planned.size()), 3);
  for (std::size_t k = 0; k < planned.size(); ++k)
    out.row(static_cast<Index>(k)) = motion.apply({planned[k], Vec3::UnitZ()}).point.transpose();
  return out;
}

StepTarget InverseController::step_target(const std::vector<SimulatedObject*>& objects, double time) const {
  // The path pinned at the entry and at the tumour; the planned target of the step's end.
  return StepTarget{&m_path, m_entry, path_end(objects), tumour_position(objects),
                    m_path.planned_at(target_arc(time + m_h), m_path_chord)};
}

Predictor* InverseController::cross_checker() const {
  if (m_control.cross_check == ControlMethod::none) return nullptr;
  return m_cross_check ? m_cross_check.get() : m_predictor.get();
}

Predictor* InverseController::rows_owner() const {
  if (m_predictor && m_predictor->has_objective_rows()) return m_predictor.get();
  if (m_cross_check && m_cross_check->has_objective_rows()) return m_cross_check.get();
  return nullptr;
}

bool InverseController::needs_isolated_compliance() const {
  return (m_predictor && m_predictor->needs_isolated_compliance()) || (m_cross_check && m_cross_check->needs_isolated_compliance());
}

void InverseController::build_objective_rows(const std::vector<SimulatedObject*>& objects, double time) {
  if (Predictor* p = rows_owner()) p->build_rows(objects, step_target(objects, time));
}

const SparseMatrix& InverseController::objective_rows(int o) const {
  static const SparseMatrix none;
  const Predictor* p = rows_owner();
  return p ? p->objective_rows(o) : none;
}

MatrixX& InverseController::objective_compliance(int o) {
  Predictor* p = rows_owner();
  if (!p) throw ContractViolation("InverseController::objective_compliance: no objective rows");
  return p->objective_compliance(o);
}

const MatrixX& InverseController::objective_compliance(int o) const {
  const Predictor* p = rows_owner();
  if (!p) throw ContractViolation("InverseController::objective_compliance: no objective rows");
  return p->objective_compliance(o);
}

void InverseController::respond(const ControlStepInputs& in, const BaseResponse& base, const Vec6& dX) {
  Workspace& ws = m_ws;
  const ConstraintRows& rows = *in.rows;
  const Index m = rows.size();
  ws.delta.noalias() = ws.delta0 - base.HG() * dX;  // noalias: no temporary for the product
  VectorX& lambda = ws.response.lambda;
  lambda.setZero(m);
  if (m > 0) {
    m_solver.solve(*in.W, ws.delta, rows.kinds(), rows.normal_rows(), rows.friction_coefficients(), m_solver_options, nullptr,
                   ws.solution);
    lambda = ws.solution.lambda;
  }
  ws.response.dx.noalias() = (*in.objects)[0]->free_motion() + base.G() * dX;
}

Vec6 InverseController::command(const MatrixX& J, const VectorX& e, const InverseParameters& parameters, bool* saturated) {
  Workspace& ws = m_ws;
  const std::vector<int>& levels = m_priority_levels;
  if (levels.empty()) {
    const Vec6 step = damped_least_squares_step(J, e, parameters, ws.step);
    return saturate(step, m_limits, m_h, saturated);
  }
  // By priority (docs/inverse_control.md §8): the steps solving levels 0…k, each with the lower
  // levels' weights set to 0, so that the rate limits cut the lowest levels first.
  const int top = *std::max_element(levels.begin(), levels.end());
  ws.cumulative.clear();
  for (int k = 0; k <= top; ++k) {
    if (std::find(levels.begin(), levels.end(), k) == levels.end()) continue;
    ws.masked = parameters;
    for (std::size_t r = 0; r < levels.size(); ++r)
      if (levels[r] > k) ws.masked.objective_weights[static_cast<Index>(r)] = 0.0;
    ws.cumulative.push_back(prioritized_least_squares_step(J, e, levels, ws.masked, ws.step));
  }
  return saturate_by_priority(ws.cumulative, m_limits, m_h, saturated);
}

void InverseController::step(const ControlStepInputs& in, BaseResponse& base, ControlStepOutputs& out) {
  ISONEEDLE_ASSERT(m_predictor, "InverseController::step: a control method");
  const ControlSpec& control = m_control;
  SimulatedObject& needle = *(*in.objects)[0];
  base.compute(needle, *in.rows);
  m_ws.delta0 = in.rows->violations();
  // What the predictors read of the step: objects, rows, compliance and the step's target on the
  // moving path (pinned at the entry and at the tumour, moved by the tumour's motion within the step).
  const PredictionStep at{in.objects, in.H, in.W_O, in.rows->size(), step_target(*in.objects, in.time), in.tip_location};
  m_predictor->prepare(at);
  if (m_cross_check) m_cross_check->prepare(at);
  Predictor* predictor = m_predictor.get();
  // With a lagged command (control.latency_steps) and control.predictor, E is evaluated as if the
  // commands still pending were applied in this step too: the controller solves for what to add
  // to them (a predictor in the model's own terms). Without latency `pending` is zero.
  const Vec6 pending = in.pending;
  auto objectives_into = [&](const Vec6& dX_step, VectorX& e) {
    respond(in, base, dX_step + pending);           // lines 8–9: δ(ΔX), W λ = δ(ΔX), dx_free(ΔX)
    predictor->predict(at, m_ws.response, e);        // lines 10–11: the positions, E
  };
  const InverseParameters& parameters = m_predictor->parameters();
  objectives_into(Vec6::Zero(), *out.objectives);  // line 5
  if (Predictor* cross_check = cross_checker()) {
    predictor = cross_check;
    central_difference_jacobian(objectives_into, parameters.perturbation, *out.cross_check_jacobian, m_ws.step);
    predictor = m_predictor.get();
  }
  central_difference_jacobian(objectives_into, parameters.perturbation, *out.objective_jacobian, m_ws.step);  // lines 6–12
  out.command = command(*out.objective_jacobian, *out.objectives, parameters, &out.saturated);  // line 13
  if (control.gain != 1.0) out.command *= control.gain;
  // Line 14: send the pose; within the step its effect on the free motion and on δ is linear.
  if (in.apply_command) base.apply(needle, *in.rows, out.command);
}

}  // namespace isoneedle
