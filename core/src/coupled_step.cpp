#include "isoneedle/core/coupled_step.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <numbers>
#include <sstream>
#include <string>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/collision/polyline.hpp"
#include "isoneedle/core/error.hpp"

namespace isoneedle {
namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }

/// Resets `r` to a default StepReport for a new step, except for the members that own heap storage:
/// solution.λ, objectives, objective_jacobian and cross_check_jacobian keep their storage and last
/// values (every step that uses them overwrites them: the solve always, the inverse loop on every
/// step of a controlled scenario), events is emptied keeping its capacity. So a steady-state step
/// allocates nothing for its report.
void begin_report(StepReport& r) {
  StepReport fresh;  // no allocation: empty Eigen objects and vectors
  fresh.solution.lambda.swap(r.solution.lambda);
  fresh.objectives.swap(r.objectives);
  fresh.objective_jacobian.swap(r.objective_jacobian);
  fresh.cross_check_jacobian.swap(r.cross_check_jacobian);
  r.events.clear();
  fresh.events.swap(r.events);
  r = std::move(fresh);
}

void check_finite_command(const Vec3& translation, const Vec3& rotation) {
  if (!translation.allFinite()) throw InputError("end-effector command", "translation must be finite (m)");
  if (!rotation.allFinite()) throw InputError("end-effector command", "rotation vector must be finite (rad)");
}

/// "step 12 (t = 0.240000 s): ", the prefix of a step's NumericalErrors.
std::string step_context(const StepReport& r) {
  return "step " + std::to_string(r.step) + " (t = " + std::to_string(r.time) + " s): ";
}

}  // namespace

CoupledStep::CoupledStep(CoupledScene scene, std::unique_ptr<NeedleTissueInteraction> interaction,
                         CoupledStepSettings settings)
    : m_scene(std::move(scene)), m_interaction(std::move(interaction)), m_settings(std::move(settings)) {
  ISONEEDLE_ASSERT(!m_scene.objects.empty() && m_scene.backends.size() == m_scene.objects.size() && m_interaction,
                   "CoupledStep: a needle, one backend per object and an interaction");
  ISONEEDLE_ASSERT(m_scene.tissue_elements.size() == m_scene.respiration.size() &&
                       1 + m_scene.tissue_elements.size() + (m_scene.has_skin ? 1 : 0) == m_scene.objects.size(),
                   "CoupledStep: objects are the needle, the tissues and the skin");
  const CoupledStepSettings& s = m_settings;
  if (s.control.method != ControlMethod::none && !s.trajectory)
    throw InputError(s.where, "a controller needs a trajectory");
  check_causal_control(s.control, s.where + ":/control/latency_steps", s.where + ":/control/gain");
  m_latency_queue.assign(static_cast<std::size_t>(s.control.latency_steps), Vec6::Zero());
  ISONEEDLE_ASSERT(m_scene.reference_tissues.empty() || m_scene.reference_tissues.size() == m_scene.tissue_elements.size(),
                   "CoupledStep: one reference tissue per tissue, or none");
  if (s.trajectory)
    m_controller.emplace(s.control, *s.trajectory, m_scene.objects, s.tumour,
                         RateLimits{s.robot.max_linear_speed, s.robot.max_angular_speed}, s.time_step, s.solver,
                         s.where + ":/trajectory/points");
  std::vector<Index> dofs;
  for (const SimulatedObject* o : m_scene.objects) dofs.push_back(o->state().dof_count());
  m_rows = ConstraintRows(dofs);
  m_H_O = InverseController::objective_selectors(m_scene.objects, s.tumour);
  const std::size_t n = m_scene.objects.size();
  m_H.resize(n);
  m_W_O.resize(n);
  m_H_stacked.resize(n);
  m_W_stacked.resize(n);
  m_W_n.resize(n);
  m_job_output.assign(n, JobOutput::none);
  m_jobs.reserve(n);
  m_correction_jobs.reserve(n);
  for (Index d : dofs) {
    m_no_objectives.emplace_back(0, d);
    m_constraint_force.emplace_back(d);
    m_correction.emplace_back(d);
    m_on_device.push_back(0);
  }
  for (int o = 0; o < object_count(); ++o) m_free_motion_order.push_back(o);
  for (const SimulatedObject* o : m_scene.objects) {
    const Positions& x = o->state().positions;
    for (Index i = 0; i < x.rows(); ++i) m_scene_bounds.extend(x.row(i).transpose());
  }
  const double margin = 1.0 + 10.0 * m_scene_bounds.diagonal().norm();
  m_scene_bounds.min().array() -= margin;
  m_scene_bounds.max().array() += margin;
  std::stable_sort(m_free_motion_order.begin(), m_free_motion_order.end(),
                   [&](int a, int b) { return dofs[static_cast<std::size_t>(a)] > dofs[static_cast<std::size_t>(b)]; });
  for (const CorotationalTetrahedra* t : m_scene.tissue_elements) m_von_mises.emplace_back(t->element_count());
}

void CoupledStep::command_end_effector(const Vec3& translation, const Vec3& rotation) {
  // Checked at the boundary: a bad command is refused and the state stays as it was.
  check_finite_command(translation, rotation);
  m_command = std::make_pair(translation, rotation);
}

void CoupledStep::command_end_effector_in_step(const Vec3& translation, const Vec3& rotation) {
  check_finite_command(translation, rotation);
  Vec6 command;
  command << translation, rotation;
  m_in_step_command = command;
}

EndEffectorPose CoupledStep::end_effector_pose() const {
  const ObjectState& state = object(0).state();
  return EndEffectorPose{state.positions.row(0).transpose(), state.orientations.front()};
}

void CoupledStep::set_end_effector_pose(const EndEffectorPose& measured) {
  if (!measured.position.allFinite()) throw InputError("end-effector pose", "position must be finite (m)");
  if (!measured.orientation.coeffs().allFinite()) throw InputError("end-effector pose", "orientation must be finite");
  const double norm = measured.orientation.norm();
  if (std::abs(norm - 1.0) > 1e-6)
    throw InputError("end-effector pose", "orientation must be a unit quaternion (|q| = " + std::to_string(norm) + ")");
  const EndEffectorPose now = end_effector_pose();
  // World-frame increment: q_m = exp(dθ) q (the state's convention, core/state.hpp).
  const Vec3 rotation = quaternion_to_rotation_vector(measured.orientation.normalized() * now.orientation.conjugate());
  m_measured = std::make_pair(Vec3(measured.position - now.position), rotation);
}

void CoupledStep::set_measured_target(const Vec3& target) {
  if (!target.allFinite()) throw InputError("measured target", "position must be finite (m)");
  if (m_controller) m_controller->set_measured_target(target);
}

Positions CoupledStep::current_path() const {
  return m_controller ? m_controller->current_path(m_scene.objects) : Positions(0, 3);
}

void CoupledStep::copy_state_from(const CoupledStep& other) {
  if (&other == this) return;
  // Check the structure first: nothing is changed if the two are not replicas of one scene.
  auto mismatch = [](const std::string& what) {
    throw InputError("copy_state_from", "the simulations are not built from the same scene: " + what);
  };
  // A replica without the skin (the paper's small replica) takes the needle and the tissues: the
  // skin is the world's last object.
  const bool small = !m_scene.has_skin && other.m_scene.has_skin;
  if (object_count() + (small ? 1 : 0) != other.object_count() ||
      m_interaction->tissue_count() != other.m_interaction->tissue_count() || (m_scene.has_skin && !other.m_scene.has_skin))
    mismatch("different objects");
  for (int o = 0; o < object_count(); ++o) {
    const ObjectState& a = object(o).state();
    const ObjectState& b = other.object(o).state();
    if (a.node_count() != b.node_count() || a.dofs_per_node() != b.dofs_per_node())
      mismatch("object '" + object(o).name() + "' has " + std::to_string(a.node_count()) + " nodes here and " +
               std::to_string(b.node_count()) + " in the source");
  }
  for (int o = 0; o < object_count(); ++o) object(o).state() = other.object(o).state();
  m_interaction->copy_state_from(*other.m_interaction);
  m_inserted = other.m_inserted;
  m_command = other.m_command;
  m_in_step_command = other.m_in_step_command;
  m_measured = other.m_measured;
  if (m_controller) {
    m_controller->clear_measured_target();
    if (other.m_controller && other.m_controller->measured_target())
      m_controller->set_measured_target(*other.m_controller->measured_target());
  }
  m_time = other.m_time;
  m_step = other.m_step;
  m_report = other.m_report;
}

const StepReport& CoupledStep::step(StepSystem* system) {
  StepReport& report = m_report;
  before_correction(report, [&] {
    lines_1_to_14(report, system != nullptr);
    solve(report);
    if (system) fill_system(*system, report);
  });
  correct(report);
  bookkeeping(report);
  m_time = report.time;
  m_step = report.step;
  // Last, so that factorizations made between steps do not compete with this step's own work.
  for (int o = 0; o < object_count(); ++o) object(o).end_step();
  for (SimulatedObject* reference : m_scene.reference_tissues) reference->end_step();
  return m_report;
}

template <class Phases>
void CoupledStep::before_correction(const StepReport& report, Phases&& phases) {
  // Until the correction no object's state changes: phases that throw (an object's A not SPD,
  // CHOLMOD out of memory, a failed backend) leave the pending commands and the insertion progress
  // as they were, so the caller can step again; a NumericalError is given the step's name.
  const PendingCommands pending{m_inserted, m_command, m_in_step_command, m_measured, m_latency_next,
                                m_latency_queue.empty() ? Vec6::Zero() : m_latency_queue[m_latency_next]};
  auto restore = [&] {
    m_inserted = pending.inserted;
    m_command = pending.command;
    m_in_step_command = pending.in_step_command;
    m_measured = pending.measured;
    m_latency_next = pending.latency_next;
    if (!m_latency_queue.empty()) m_latency_queue[m_latency_next] = pending.latency_slot;
  };
  try {
    phases();
  } catch (const NumericalError& e) {
    restore();
    throw NumericalError(step_context(report) + e.what());
  } catch (...) {
    restore();
    throw;
  }
}

const StepReport& CoupledStep::compute_command() {
  StepReport& report = m_report;
  before_correction(report, [&] { lines_1_to_14(report, false); });
  if (m_controller) m_controller->clear_measured_target();  // a measurement holds for its step only
  return m_report;
}

void CoupledStep::lines_1_to_14(StepReport& report, bool export_system) {
  const double h = m_settings.time_step;
  // The report is rebuilt in place: its storage (λ, ē, J, events) is kept from the last step, so a
  // step allocates nothing for it (real-time hygiene). If the step throws, it is left partial.
  begin_report(report);
  report.step = m_step + 1;
  report.time = m_time + h;

  auto t0 = Clock::now();
  prescribe();
  free_motion(report);
  report.times.free_motion = ms_since(t0);

  t0 = Clock::now();
  InteractionRowCounts counts;
  m_interaction->build_rows(m_scene.objects, m_rows, counts);
  report.contact_rows = counts.contact_rows;
  report.tip_rows = counts.tip_rows;
  report.shaft_rows = counts.shaft_rows;
  report.skin_rows = counts.skin_rows;
  report.times.collision = ms_since(t0);

  t0 = Clock::now();
  const ControlSpec& control = m_settings.control;
  if (m_controller) m_controller->build_objective_rows(m_scene.objects, m_time);
  compliance((m_controller && m_controller->needs_isolated_compliance()) || export_system);
  report.times.compliance = ms_since(t0);

  if (control.method != ControlMethod::none) {
    t0 = Clock::now();
    const bool lagged = !m_latency_queue.empty();
    Vec6 pending = Vec6::Zero();
    if (lagged && control.predictor)
      for (const Vec6& c : m_latency_queue) pending += c;
    const ControlStepInputs in{&m_scene.objects, &m_rows, &m_W, &m_H, &m_W_O, m_time,
                               m_interaction->tip_location(m_settings.tumour ? m_settings.tumour->tissue : -1), !lagged,
                               pending};
    ControlStepOutputs out{&report.objectives, &report.objective_jacobian, &report.cross_check_jacobian};
    m_controller->step(in, m_base, out);
    report.command_computed = out.command;
    if (lagged) {
      // The command of latency_steps steps ago is applied now (line 14, after the controller's
      // base.compute for this step's rows); this step's waits in its place.
      Vec6& slot = m_latency_queue[m_latency_next];
      report.command = slot;
      slot = out.command;
      m_latency_next = (m_latency_next + 1) % m_latency_queue.size();
      m_base.apply(object(0), m_rows, report.command);
    } else {
      report.command = out.command;
    }
    m_inserted += report.command.head<3>().dot(m_scene.insertion_axis);
    report.command_saturated = out.saturated;
    report.times.inverse = ms_since(t0);
  }
  if (m_in_step_command) apply_received_command(report);
}

void CoupledStep::prescribe() {
  const double h = m_settings.time_step;
  const RobotSpec& robot = m_settings.robot;
  SimulatedObject& needle = object(0);
  Vec3 ee_translation = Vec3::Zero(), ee_rotation = Vec3::Zero();
  if (m_command) {
    std::tie(ee_translation, ee_rotation) = *m_command;
    m_command.reset();
  } else if (m_settings.control.method == ControlMethod::none && !m_in_step_command && m_time + 0.5 * h >= robot.start_time &&
             m_inserted < robot.insertion_depth) {
    const double advance = std::min(robot.insertion_speed * h, robot.insertion_depth - m_inserted);
    ee_translation = advance * m_scene.insertion_axis;
  }
  // Rate limits of the robot (paper: 50 mm/s, 0.2 rad/s): one saturation for every command
  // (core saturate: scaled as a whole, never a change of direction).
  const RateLimits limits{robot.max_linear_speed, robot.max_angular_speed};
  if (!ee_translation.isZero() || !ee_rotation.isZero()) {
    Vec6 ee;
    ee << ee_translation, ee_rotation;
    ee = saturate(ee, limits, h);
    ee_translation = ee.head<3>(), ee_rotation = ee.tail<3>();
  }
  if (m_measured) {
    // A measured pose is where the robot is: applied as is (no rate limit), composed with the command.
    ee_translation += m_measured->first;
    ee_rotation = quaternion_to_rotation_vector(rotation_vector_to_quaternion(ee_rotation) *
                                                rotation_vector_to_quaternion(m_measured->second));
    m_measured.reset();
  }
  m_inserted += ee_translation.dot(m_scene.insertion_axis);
  for (int k = 0; k < 3; ++k) {
    needle.system().set_prescribed_increment(k, ee_translation[k]);
    needle.system().set_prescribed_increment(3 + k, ee_rotation[k]);
  }
  for (std::size_t i = 0; i < m_scene.respiration.size(); ++i) prescribe_respiration(i, object(1 + static_cast<int>(i)).system());
}

void CoupledStep::prescribe_respiration(std::size_t tissue, ImplicitEulerSystem& system) const {
  if (!m_scene.respiration[tissue]) return;
  const RespirationMotion& r = *m_scene.respiration[tissue];
  const double h = m_settings.time_step;
  auto u = [&](double time) { return 0.5 * (1.0 - std::cos(2.0 * std::numbers::pi * time / r.period + r.phase)); };
  const Vec3 du = (u(m_time + h) - u(m_time)) * r.amplitude;
  for (Index n : r.nodes)
    for (int k = 0; k < 3; ++k) system.set_prescribed_increment(3 * n + k, du[k]);
}

void CoupledStep::step_reference_tissues(StepReport& report) {
  // The needle-free reference: the same step without constraints (dx = dx_free), after the
  // world's correction, so that a step that throws before it leaves the reference as it was.
  double stress_sum = 0;
  Index tets = 0;
  for (std::size_t i = 0; i < m_scene.reference_tissues.size(); ++i) {
    SimulatedObject& reference = *m_scene.reference_tissues[i];
    prescribe_respiration(i, reference.system());
    reference.compute_free_motion();
    reference.finish_step();
    m_scene.tissue_elements[i]->element_von_mises(reference.state(), m_von_mises[i], reference.system().task_runner());
    stress_sum += m_von_mises[i].sum();
    tets += m_von_mises[i].size();
  }
  report.mean_von_mises_reference = tets ? stress_sum / static_cast<double>(tets) : 0.0;
  report.mean_von_mises_net = report.mean_von_mises - report.mean_von_mises_reference;
}

void CoupledStep::free_motion(StepReport& report) {
  auto task = [this](int k) { object(m_free_motion_order[static_cast<std::size_t>(k)]).compute_free_motion(); };
  if (m_scene.free_motion_runner && m_scene.free_motion_runner->threads() > 1)
    m_scene.free_motion_runner->for_each(object_count(), task);
  else
    for (int k = 0; k < object_count(); ++k) task(k);
  check_within_scene();
  for (int o = 0; o < object_count(); ++o) {
    const FactorUpdateReport& u = object(o).factor_update_report();
    report.factor_age = std::max(report.factor_age, u.factor_age);
    report.cg_iterations += u.cg_iterations;
    report.factor_degraded = report.factor_degraded || u.degraded;
    report.factor_wait_ms = std::max(report.factor_wait_ms, u.wait_ms);
  }
}

void CoupledStep::check_within_scene() const {
  // A free motion that leaves the scene's box by far (10 of its diagonals) is a diverged
  // simulation (an absurd load or material), not a result: the step ends before any state changes.
  for (const SimulatedObject* o : m_scene.objects) {
    const Positions& x = o->state().positions;
    const VectorX& dx = o->free_motion();
    const Index d = o->state().dofs_per_node();
    for (Index i = 0; i < x.rows(); ++i) {
      const Vec3 p = x.row(i).transpose() + dx.segment<3>(i * d);
      if (!m_scene_bounds.contains(p)) {
        std::ostringstream m;
        m << "object '" << o->name() << "' node " << i << " would move to (" << p.x() << ", " << p.y() << ", " << p.z()
          << ") m, far outside the scene (box [" << m_scene_bounds.min().transpose() << "] to [" << m_scene_bounds.max().transpose()
          << "] m): the simulation diverged (check the materials, the loads and the time step)";
        throw NumericalError(m.str());
      }
    }
  }
}

void CoupledStep::compliance(bool isolate) {
  const Index m = m_rows.size();
  m_W.setZero(m, m);  // reallocates only when m differs from the last step's
  InverseController* controller = m_controller ? &*m_controller : nullptr;
  // The predictor's objective rows H_E per object ([15]), if it has any.
  const bool objective_rows = controller && controller->has_objective_rows();
  m_jobs.clear();
  for (int o = 0; o < object_count(); ++o) {
    const auto u = static_cast<std::size_t>(o);
    m_job_output[u] = JobOutput::none;
    SparseMatrix& H = m_H[u];
    m_rows.jacobian(o, H);
    // A prescribed DOF cannot be moved by a constraint force.
    const ImplicitEulerSystem& sys = object(o).system();
    H.prune([&](Index, Index col, double) { return !sys.is_fixed(col); });
    const SparseMatrix& H_O = isolate && m_H_O[u].rows() > 0 ? m_H_O[u] : m_no_objectives[u];
    const SparseMatrix& H_E =
        objective_rows && controller->objective_rows(o).rows() > 0 ? controller->objective_rows(o) : m_no_objectives[u];
    m_W_O[u].setZero(m_H_O[u].rows(), m);
    if (objective_rows) controller->objective_compliance(o).setZero(controller->objective_rows(o).rows(), m);
    if (m == 0 || H.nonZeros() == 0) continue;
    ComplianceBackend& backend = *m_scene.backends[u];
    backend.set_factor(object(o).factor_view());
    // W and (Algorithm 1 line 4) W_O = H_O A⁻¹ Hᵀ in one pass over the factor; with the predictor's
    // objective rows ([15]), the extended compliance W_E = H_E A⁻¹ Hᵀ in the same pass (the rows
    // stacked under H_O).
    if (H_E.rows() == 0) {
      m_jobs.push_back({&backend, &H, &H_O, &m_W_n[u], &m_W_O[u]});
      m_job_output[u] = JobOutput::objectives;
    } else if (H_O.rows() == 0) {
      m_jobs.push_back({&backend, &H, &H_E, &m_W_n[u], &controller->objective_compliance(o)});
      m_job_output[u] = JobOutput::objectives;
    } else {
      SparseMatrix& stacked = m_H_stacked[u];
      Triplets t;
      for (const SparseMatrix* block : {&H_O, &H_E})
        for (Index c = 0; c < block->outerSize(); ++c)
          for (SparseMatrix::InnerIterator it(*block, c); it; ++it)
            t.emplace_back(static_cast<int>(it.row() + (block == &H_E ? H_O.rows() : 0)), static_cast<int>(c), it.value());
      stacked.resize(H_O.rows() + H_E.rows(), H.cols());
      stacked.setFromTriplets(t.begin(), t.end());
      m_jobs.push_back({&backend, &H, &stacked, &m_W_n[u], &m_W_stacked[u]});
      m_job_output[u] = JobOutput::stacked;
    }
  }
  // Every object's W and W_O in one call: the objects on one device in one submission.
  compute_compliance(m_jobs);
  for (int o = 0; o < object_count(); ++o) {
    const auto u = static_cast<std::size_t>(o);
    if (m_job_output[u] == JobOutput::none) continue;
    if (m_job_output[u] == JobOutput::stacked) {
      const Index k = m_H_O[u].rows();
      m_W_O[u] = m_W_stacked[u].topRows(k);
      controller->objective_compliance(o) = m_W_stacked[u].bottomRows(m_W_stacked[u].rows() - k);
    }
    m_W += m_W_n[u];
  }
}

void CoupledStep::apply_received_command(StepReport& report) {
  // A command received for this step (the direct simulation of DirectInverseSimulation): applied
  // exactly as Algorithm 1 line 14 applies the controller's command. A command the controller
  // already saturated is applied bit for bit (its limits met to rounding).
  const double h = m_settings.time_step;
  const RateLimits limits{m_settings.robot.max_linear_speed, m_settings.robot.max_angular_speed};
  const Vec6& received = *m_in_step_command;
  const bool within = received.head<3>().norm() <= limits.linear * h * (1 + 1e-12) &&
                      received.tail<3>().norm() <= limits.angular * h * (1 + 1e-12);
  const Vec6 command = within ? received : saturate(received, limits, h);
  m_in_step_command.reset();
  m_base.compute(object(0), m_rows);
  m_base.apply(object(0), m_rows, command);
  m_inserted += command.head<3>().dot(m_scene.insertion_axis);
  report.command = command;
}

void CoupledStep::solve(StepReport& report) {
  const auto t0 = Clock::now();
  const Index m = m_rows.size();
  if (m > 0) {
    m_solver.solve(m_W, m_rows.violations(), m_rows.kinds(), m_rows.normal_rows(), m_rows.friction_coefficients(),
                   m_settings.solver, nullptr, report.solution);
  } else {
    report.solution = ConstraintSolution{};
    report.solution.lambda.resize(0);
    report.solution.status = SolveStatus::converged;  // nothing to solve
    report.solution.iterations = 0;
    report.solution.residual = 0;
  }
  report.times.solve = ms_since(t0);
  report.constraint_count = m;
  if (m > 0) {
    m_g_after.noalias() = m_W * report.solution.lambda;  // linearized g after correction
    m_g_after -= m_rows.violations();
    for (Index r = 0; r < m; ++r)
      if (m_rows.kinds()[static_cast<std::size_t>(r)] == RowKind::bilateral)
        report.max_bilateral_violation = std::max(report.max_bilateral_violation, std::abs(m_g_after[r]));
  }
}

void CoupledStep::fill_system(StepSystem& system, const StepReport& report) const {
  system.object_names.clear();
  system.A.clear();
  system.H.clear();
  for (int o = 0; o < object_count(); ++o) {
    system.object_names.push_back(object(o).name());
    system.A.push_back(object(o).system_matrix());
    system.H.push_back(m_H[static_cast<std::size_t>(o)]);
  }
  system.delta = m_rows.violations();
  system.W = m_W;
  system.lambda = report.solution.lambda;
  system.H_O = m_H_O;
  system.W_O = m_W_O;
}

void CoupledStep::correct(StepReport& report) {
  const auto t0 = Clock::now();
  const Index m = m_rows.size();
  const VectorX& lambda = report.solution.lambda;
  auto constrained = [&](int o) { return m > 0 && m_H[static_cast<std::size_t>(o)].nonZeros() > 0 && lambda.size() == m; };
  // The factor W was built from (with `async`, L_k, possibly steps old): the constraint solve and
  // the correction see one operator (docs/factorization.md "Asynchronous factor update"). On the
  // device where the backend holds that factor and X, else with the object's solver: the device's
  // corrections are begun first, those of one device in one submission, and run while the CPU
  // solves the others.
  m_correction_jobs.clear();
  for (int o = 0; o < object_count(); ++o) {
    m_on_device[static_cast<std::size_t>(o)] = 0;
    if (constrained(o)) m_correction_jobs.push_back({m_scene.backends[static_cast<std::size_t>(o)], &lambda, o});
  }
  begin_corrections(m_correction_jobs);
  for (const CorrectionJob& job : m_correction_jobs) m_on_device[static_cast<std::size_t>(job.object)] = job.begun;
  auto solve_on_cpu = [&](int o, VectorX& correction) {
    VectorX& force = m_constraint_force[static_cast<std::size_t>(o)];
    force.noalias() = m_H[static_cast<std::size_t>(o)].transpose() * lambda;
    object(o).solver().solve(force, correction);
  };
  for (int o = 0; o < object_count(); ++o) {
    if (m_on_device[static_cast<std::size_t>(o)]) continue;
    if (!constrained(o)) {
      object(o).finish_step();
      continue;
    }
    VectorX& correction = m_correction[static_cast<std::size_t>(o)];
    solve_on_cpu(o, correction);
    object(o).finish_step(correction);
  }
  for (int o = 0; o < object_count(); ++o) {
    if (!m_on_device[static_cast<std::size_t>(o)]) continue;
    VectorX& correction = m_correction[static_cast<std::size_t>(o)];
    if (!m_scene.backends[static_cast<std::size_t>(o)]->finish_correction(correction)) solve_on_cpu(o, correction);
    object(o).finish_step(correction);
  }
  report.times.correction = ms_since(t0);
  // A diverged step (non-finite forces, an overflowing load) must not be reported as converged:
  // O(#nodes) per object, a few microseconds.
  for (int o = 0; o < object_count(); ++o) {
    const Positions& x = object(o).state().positions;
    if (x.allFinite()) continue;
    Index node = 0;
    while (node < x.rows() && x.row(node).allFinite()) ++node;
    throw NumericalError(step_context(report) + "object '" + object(o).name() + "' has a non-finite position at node " +
                         std::to_string(node) + " after the correction: the simulation diverged");
  }
  if (!report.solution.lambda.allFinite())
    throw NumericalError(step_context(report) + "a constraint force (lambda) is not finite");
}

void CoupledStep::bookkeeping(StepReport& report) {
  InteractionUpdate update{0.0, &report.events};
  m_interaction->update(m_scene.objects, report.solution.lambda, update);
  report.contact_force = update.contact_force;

  const Positions& needle = object(0).state().positions;
  const Index tip_node = needle.rows() - 1;
  const Vec3 tip = needle.row(tip_node).transpose();
  report.tip = tip;
  report.tip_direction = (tip - needle.row(tip_node - 1).transpose()).normalized();
  report.target = tip;
  if (m_controller) {
    const PathPoint target = m_controller->target_at(report.time, m_scene.objects);
    report.target = target.point;
    report.tip_angle = angle_between(target.tangent, report.tip_direction);
    report.rcm_distance = closest_point_on_polyline(needle, m_controller->entry_point()).distance;
    m_controller->clear_measured_target();  // a measurement holds for its step only
  }
  report.tip_target_distance = (report.tip - report.target).norm();
  double stress_sum = 0;
  Index tets = 0;
  for (std::size_t i = 0; i < m_scene.tissue_elements.size(); ++i) {
    const CorotationalTetrahedra& elements = *m_scene.tissue_elements[i];
    const SimulatedObject& tissue = object(1 + static_cast<int>(i));
    // Keeps the rotations: the next step's forces are of this state (one decomposition a step).
    elements.element_von_mises(tissue.state(), m_von_mises[i], tissue.system().task_runner(), true);
    stress_sum += m_von_mises[i].sum();
    tets += m_von_mises[i].size();
  }
  report.mean_von_mises = tets ? stress_sum / static_cast<double>(tets) : 0.0;
  if (!m_scene.reference_tissues.empty()) step_reference_tissues(report);
  report.insertion_depth = m_inserted;
}

}  // namespace isoneedle
