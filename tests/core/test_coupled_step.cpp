// CoupledStep and NeedleTissueInteraction on a scene built in code, without files or CHOLMOD (the
// core reference solver and the CPU compliance backend): an open-loop insertion punctures the gel
// and lays coupling points at the law's spacing; the controller's command phase alone
// (compute_command) gives the command of a full step and leaves the state where it was; the
// compliance phase stacks the predictor's objective rows ([15]) and computes their W_E.
#include <gtest/gtest.h>

#include <algorithm>
#include <limits>
#include <string>
#include <utility>

#include "isoneedle/core/box_mesh.hpp"
#include "isoneedle/core/coupled_step.hpp"
#include "isoneedle/core/cpu_compliance_backend.hpp"
#include "isoneedle/core/error.hpp"
#include "isoneedle/core/needle.hpp"
#include "isoneedle/core/timoshenko_beam.hpp"

namespace isoneedle {
namespace {

/// A force field gone wrong on one DOF, on demand: `*fault` 1 adds NaN to its force (a bad
/// material law, an uninitialized load), 2 adds −10¹² N/m to its stiffness (A indefinite). The
/// stiffness entry is always there, so A keeps its pattern.
enum Fault { no_fault = 0, nan_force = 1, indefinite = 2 };
class FaultWhenArmed final : public ForceField {
public:
  FaultWhenArmed(Index dof, const int* fault) : m_dof(dof), m_fault(fault) {}
  double potential_energy(const ObjectState&) const override { return 0; }
  void add_force(const ObjectState&, Eigen::Ref<VectorX> f) const override {
    if (*m_fault == nan_force) f[m_dof] += std::numeric_limits<double>::quiet_NaN();
  }
  void add_stiffness(const ObjectState&, double scale, Triplets& K) const override {
    K.emplace_back(static_cast<int>(m_dof), static_cast<int>(m_dof), *m_fault == indefinite ? -1e12 * scale : 0.0);
  }
  void add_lumped_mass(Eigen::Ref<VectorX>) const override {}

private:
  Index m_dof;
  const int* m_fault;
};

/// A 40 × 40 × 40 mm gel block (top face at z = 0, bottom fixed) and the paper's needle above it,
/// pointing down, its tip 5 mm above the top face.
struct GelScene {
  std::unique_ptr<SimulatedObject> needle, gel;
  CpuComplianceBackend needle_backend, gel_backend;
  std::unique_ptr<CoupledStep> step;

  /// `gel_compliance`: the gel's backend instead of gel_backend.
  explicit GelScene(ControlMethod method, std::optional<TrajectorySpec> trajectory = {}, const int* fault = nullptr,
                    ControlMethod cross_check = ControlMethod::none, ComplianceBackend* gel_compliance = nullptr) {
    ImplicitEulerParameters integration;
    integration.time_step = 0.02;
    integration.rayleigh_mass = 0.1;
    integration.rayleigh_stiffness = 0.01;
    const NeedleParameters np;
    ObjectState needle_rest = straight_needle_state(Vec3(0, 0, 0.155), Vec3(0, 0, -1), np);
    std::vector<std::unique_ptr<ForceField>> needle_fields;
    needle_fields.push_back(std::make_unique<CorotationalBeams>(needle_beams(needle_rest, np)));
    needle = std::make_unique<SimulatedObject>("needle", needle_rest, std::move(needle_fields), integration);
    needle->system().fix_node(0);

    const Mesh block = box_tetrahedra(Vec3(-0.02, -0.02, -0.04), Vec3(0.02, 0.02, 0.0), 4, 4, 4);
    ObjectState gel_rest;
    gel_rest.positions = block.vertices;
    auto tets = std::make_unique<CorotationalTetrahedra>(block.vertices, block.tetrahedra, TetrahedronMaterial{15e3, 0.45, 1030});
    const CorotationalTetrahedra* tetrahedra = tets.get();
    std::vector<std::unique_ptr<ForceField>> fields;
    fields.push_back(std::move(tets));
    if (fault) fields.push_back(std::make_unique<FaultWhenArmed>(3 * (block.vertices.rows() - 1) + 2, fault));
    gel = std::make_unique<SimulatedObject>("gel", gel_rest, std::move(fields), integration);
    for (Index v = 0; v < block.vertices.rows(); ++v)
      if (block.vertices(v, 2) < -0.04 + 1e-9) gel->system().fix_node(v);

    InteractionLaw law;
    law.puncture_force = 0.5;
    auto interaction = std::make_unique<NeedleTissueInteraction>(law);
    interaction->add_tissue("gel", 1, block.vertices, block.tetrahedra);
    CoupledScene scene;
    scene.objects = {needle.get(), gel.get()};
    scene.backends = {&needle_backend, gel_compliance ? gel_compliance : &gel_backend};
    scene.tissue_elements = {tetrahedra};
    scene.respiration = {std::nullopt};
    scene.insertion_axis = Vec3(0, 0, -1);
    CoupledStepSettings settings;
    settings.time_step = integration.time_step;
    settings.robot.insertion_speed = 0.01;
    settings.robot.insertion_depth = 0.03;
    settings.control.method = method;
    settings.control.cross_check = cross_check;
    settings.control.objectives.tip_angle = false;
    settings.control.objectives.base_angle = false;
    settings.control.objectives.rcm = false;
    settings.trajectory = std::move(trajectory);
    settings.where = "gel scene";
    step = std::make_unique<CoupledStep>(std::move(scene), std::move(interaction), std::move(settings));
  }
};

TEST(CoupledStep, OpenLoopInsertionPuncturesAndLaysCouplingPointsAtTheSpacing) {
  GelScene s(ControlMethod::none);
  std::vector<std::string> events;
  int puncture_step = -1;
  for (int k = 0; k < 175; ++k) {  // 3.5 s: 5 mm to the surface, then 30 mm of base travel
    const StepReport& r = s.step->step();
    for (const StepEvent& e : r.events) {
      events.push_back(e.text());
      if (e.kind == StepEvent::Kind::puncture && e.object == "gel" && puncture_step < 0) puncture_step = r.step;
    }
    ASSERT_TRUE(r.tip.allFinite());
    if (r.constraint_count > 0 && r.solution.status == SolveStatus::converged && r.contact_rows == 0) {
      EXPECT_LT(r.max_bilateral_violation, 1e-6) << "step " << r.step;
    }
  }
  ASSERT_GT(puncture_step, 0) << "the gel was never punctured";
  EXPECT_TRUE(s.step->interaction().tissue_punctured(0));
  // The tip starts 5 mm above the surface and moves at 10 mm/s: no puncture before 0.5 s.
  EXPECT_GE(puncture_step * 0.02, 0.5 - 1e-9);
  const StepReport& last = s.step->last_report();
  EXPECT_NEAR(last.insertion_depth, 0.03, 1e-12);
  // Beyond the surface by most of the 25 mm the base travelled after the contact (the gel yields a little).
  EXPECT_LT(last.tip.z(), -0.015);
  // A coupling point at the puncture and one every 10 mm of tip travel after it: 2 or 3 for ≈ 20–25 mm.
  const long couplings = std::count_if(events.begin(), events.end(),
                                       [](const std::string& e) { return e.rfind("coupling point", 0) == 0; });
  EXPECT_GE(couplings, 2);
  EXPECT_LE(couplings, 3);
  EXPECT_EQ(s.step->coupling_points().rows(), couplings);
  EXPECT_GT(last.shaft_rows, 0);
  EXPECT_EQ(last.tip_rows, 2);
}

TEST(CoupledStep, ComputeCommandGivesTheStepsCommandAndLeavesTheStateAsItWas) {
  TrajectorySpec trajectory;
  trajectory.points = {Vec3(0, 0, 0.0), Vec3(0.004, 0, -0.025)};
  GelScene a(ControlMethod::iso, trajectory), b(ControlMethod::iso, trajectory);
  for (int k = 0; k < 40; ++k) {
    a.step->step();
    b.step->step();
  }
  const double time = a.step->time();
  const Positions tip_before = a.needle->state().positions;
  const Vec6 command = a.step->compute_command().command;
  EXPECT_EQ(a.step->time(), time);
  EXPECT_EQ(a.step->step_count(), 40);
  EXPECT_EQ((a.needle->state().positions - tip_before).norm(), 0.0);
  EXPECT_EQ(a.step->last_report().times.solve, 0.0);
  const Vec6 stepped = b.step->step().command;
  EXPECT_GT(stepped.norm(), 0.0);
  EXPECT_EQ((command - stepped).norm(), 0.0) << "compute_command " << command.transpose() << " vs step " << stepped.transpose();
}

TEST(CoupledStep, ANaNForceIsANumericalErrorNamingTheStepAndTheObject) {
  int fault = no_fault;
  GelScene s(ControlMethod::none, {}, &fault);
  for (int k = 0; k < 10; ++k) s.step->step();
  fault = nan_force;
  try {
    s.step->step();
    FAIL() << "a NaN force was stepped through";
  } catch (const NumericalError& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("step 11"), std::string::npos) << what;
    EXPECT_NE(what.find("'gel'"), std::string::npos) << what;
  }
}

TEST(CoupledStep, AStepThatFailsBeforeTheCorrectionChangesNoState) {
  // The gel's A made indefinite: the step throws in its free motion, before any state changes.
  int fault = no_fault;
  GelScene s(ControlMethod::none, {}, &fault);
  for (int k = 0; k < 30; ++k) s.step->step();  // inserting: a pending open-loop advance every step
  const double depth = s.step->last_report().insertion_depth;
  const double time = s.step->time();
  const Positions before = s.gel->state().positions;
  fault = indefinite;
  EXPECT_THROW(s.step->step(), NumericalError);
  EXPECT_EQ(s.step->time(), time);
  EXPECT_EQ(s.step->step_count(), 30);
  EXPECT_EQ((s.gel->state().positions - before).norm(), 0.0);
  fault = no_fault;
  const StepReport& r = s.step->step();  // the failed step is retried as if it had not happened
  EXPECT_EQ(r.step, 31);
  EXPECT_NEAR(r.insertion_depth - depth, 0.01 * 0.02, 1e-15);
}

/// A = Pᵀ L D Lᵀ P solved with `f` (L in CSC, diagonal first; D = 1 for LLᵀ).
VectorX solve_with(const SparseFactor& f, const VectorX& b) {
  VectorX y(f.n);
  for (int k = 0; k < f.n; ++k) y[k] = b[f.perm[k]];
  for (int j = 0; j < f.n; ++j) {
    y[j] /= f.values[f.col_ptr[j]];
    for (int p = f.col_ptr[j] + 1; p < f.col_ptr[j + 1]; ++p) y[f.row_index[p]] -= f.values[p] * y[j];
  }
  if (f.is_ldlt())
    for (int j = 0; j < f.n; ++j) y[j] /= f.diagonal[j];
  for (int j = f.n; j-- > 0;) {
    for (int p = f.col_ptr[j] + 1; p < f.col_ptr[j + 1]; ++p) y[j] -= f.values[p] * y[f.row_index[p]];
    y[j] /= f.values[f.col_ptr[j]];
  }
  VectorX x(f.n);
  for (int k = 0; k < f.n; ++k) x[f.perm[k]] = y[k];
  return x;
}

/// The CPU backend that also takes the correction, in two halves like a device, and notes what
/// the other objects' corrections did in between: begin_correction() keeps λ and the needle's
/// positions, finish_correction() solves with the factor it was given, or, every `give_up`-th
/// call, gives the correction up (the caller then solves).
class TakingCorrections final : public ComplianceBackend {
public:
  explicit TakingCorrections(int give_up) : m_give_up(give_up) {}
  void watch(const SimulatedObject* needle) { m_needle = needle; }
  std::string name() const override { return "taking corrections"; }
  void set_factor(const SparseFactor& f) override {
    m_factor = f;
    m_inner.set_factor(f);
  }
  void compute(const SparseMatrix& H, const SparseMatrix& H_O, MatrixX& W, MatrixX& W_O) override {
    m_H = H;
    m_inner.compute(H, H_O, W, W_O);
  }
  bool begin_correction(const VectorX& lambda) override {
    m_lambda = lambda;
    m_needle_at_begin = m_needle->state().positions;
    return true;
  }
  bool finish_correction(VectorX& dx) override {
    ++finished;
    if ((m_needle->state().positions - m_needle_at_begin).norm() > 0) ++needle_corrected_meanwhile;
    if (m_give_up > 0 && finished % m_give_up == 0) return false;
    dx = solve_with(m_factor, m_H.transpose() * m_lambda);
    return true;
  }
  int finished = 0, needle_corrected_meanwhile = 0;

private:
  const SimulatedObject* m_needle = nullptr;
  int m_give_up;
  CpuComplianceBackend m_inner;
  SparseFactor m_factor;
  SparseMatrix m_H;
  VectorX m_lambda;
  Positions m_needle_at_begin;
};

// A backend's correction is begun before, and finished after, the CPU's corrections of the other
// objects (the device works while the CPU solves); a taken or given-up correction gives the
// steps of the CPU's own solve to rounding.
TEST(CoupledStep, BegunCorrectionsFinishAfterTheCpuCorrectsTheOtherObjects) {
  for (const int give_up : {0, 3}) {
    SCOPED_TRACE("give up every " + std::to_string(give_up) + "th");
    GelScene reference(ControlMethod::none);
    TakingCorrections taking(give_up);
    GelScene taken(ControlMethod::none, {}, nullptr, ControlMethod::none, &taking);
    taking.watch(taken.needle.get());
    double worst = 0;
    for (int k = 0; k < 120; ++k) {
      const StepReport& a = reference.step->step();
      const StepReport& b = taken.step->step();
      ASSERT_EQ(a.constraint_count, b.constraint_count) << "step " << k;
      worst = std::max(worst, (a.tip - b.tip).norm());
      worst = std::max(worst, (reference.gel->state().positions - taken.gel->state().positions).cwiseAbs().maxCoeff());
    }
    EXPECT_LE(worst, 1e-10);
    EXPECT_GT(taking.finished, 20) << "the gel had constraint rows for most steps";
    EXPECT_EQ(taking.needle_corrected_meanwhile, taking.finished);
  }
}

TEST(CoupledStep, AControllerWithoutATrajectoryIsAnInputError) {
  EXPECT_THROW(GelScene(ControlMethod::iso), InputError);
}

/// A trajectory from the gel's top face down into it, its target moving at 10 mm/s.
TrajectorySpec into_the_gel() {
  TrajectorySpec trajectory;
  trajectory.points = {Vec3(0, 0, 0), Vec3(0.004, 0, -0.025)};
  trajectory.target_speed = 0.01;
  return trajectory;
}

/// rows · A⁻¹ · Hᵀ, dense.
MatrixX through_inverse(const SparseMatrix& rows, const SparseMatrix& A, const SparseMatrix& H) {
  return MatrixX(rows) * MatrixX(A).ldlt().solve(MatrixX(H).transpose());
}

double relative_difference(const MatrixX& a, const MatrixX& b) { return (a - b).norm() / std::max(b.norm(), 1e-300); }

TEST(CoupledStep, TheCompliancePhaseStacksThePredictorsObjectiveRowsUnderTheSelectors) {
  // [15] alone, [15] as the cross-check of iso (its rows stacked under iso's H_O), and iso alone.
  for (const auto& [method, cross_check] : {std::pair{ControlMethod::virtual_rows, ControlMethod::none},
                                            std::pair{ControlMethod::iso, ControlMethod::virtual_rows},
                                            std::pair{ControlMethod::iso, ControlMethod::none}}) {
    SCOPED_TRACE(static_cast<int>(method) * 10 + static_cast<int>(cross_check));
    GelScene scene(method, into_the_gel(), nullptr, cross_check);
    const InverseController& c = *scene.step->controller();
    const bool with_rows = method == ControlMethod::virtual_rows || cross_check == ControlMethod::virtual_rows;
    ASSERT_EQ(c.has_objective_rows(), with_rows);
    const Predictor* rows_owner = method == ControlMethod::virtual_rows ? c.predictor() : c.cross_check_predictor();
    StepSystem system;
    int contact_steps = 0;
    for (int k = 0; k < 60 && contact_steps < 3; ++k) {
      const StepReport& r = scene.step->step(&system);
      if (r.constraint_count == 0) continue;
      ++contact_steps;
      for (int o = 0; o < 2; ++o) {
        const auto u = static_cast<std::size_t>(o);
        if (system.H_O[u].rows() > 0) {
          EXPECT_LT(relative_difference(system.W_O[u], through_inverse(system.H_O[u], system.A[u], system.H[u])), 1e-9);
        }
        if (!with_rows) {
          EXPECT_EQ(c.objective_rows(o).rows(), 0);
          continue;
        }
        // The rows the compliance phase stacks are the predictor's own, and W_E = H_E A⁻¹ Hᵀ.
        const SparseMatrix& H_E = c.objective_rows(o);
        EXPECT_EQ(&H_E, &rows_owner->objective_rows(o));
        EXPECT_EQ(H_E.rows(), o == 0 ? objective_count(c.control().objectives) : 0);
        ASSERT_EQ(c.objective_compliance(o).rows(), H_E.rows());
        ASSERT_EQ(c.objective_compliance(o).cols(), r.constraint_count);
        if (H_E.rows() > 0) {
          EXPECT_LT(relative_difference(c.objective_compliance(o), through_inverse(H_E, system.A[u], system.H[u])), 1e-9);
        }
      }
    }
    EXPECT_EQ(contact_steps, 3);
  }
}

TEST(CoupledStep, ThePredictorsObjectiveComplianceIsTheSameStackedOrAlone) {
  // Exporting the system computes W_O too, so [15]'s rows go stacked under H_O; without, alone.
  GelScene stacked(ControlMethod::virtual_rows, into_the_gel()), alone(ControlMethod::virtual_rows, into_the_gel());
  StepSystem system;
  int contact_steps = 0;
  for (int k = 0; k < 30; ++k) {
    stacked.step->step(&system);
    const StepReport& r = alone.step->step();
    if (r.constraint_count == 0) continue;
    ++contact_steps;
    const MatrixX& W_E = alone.step->controller()->objective_compliance(0);
    EXPECT_GT(W_E.norm(), 0.0);
    EXPECT_LT(relative_difference(W_E, stacked.step->controller()->objective_compliance(0)), 1e-12);
  }
  EXPECT_GT(contact_steps, 0);
}

}  // namespace
}  // namespace isoneedle
