// The asynchronous factor update (FactorUpdateMode::async, docs/factorization.md "Asynchronous
// factor update"): a background worker refactorizes, the step solves by CG preconditioned with the
// newest finished factor, the compliance and the correction use that same factor; and
// FactorUpdateMode::ahead, the worker factorizing the next step's matrix between steps.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>

#include "isoneedle/core/box_mesh.hpp"
#include "isoneedle/core/corotational_tetrahedra.hpp"
#include "isoneedle/core/error.hpp"
#include "isoneedle/host/insertion_simulation.hpp"
#include "isoneedle/host/scenario.hpp"
#include "isoneedle/host/cholmod_system_solver.hpp"
#include "support/insertion_scenarios.hpp"

namespace isoneedle::host {
namespace {

using test::block_scenario;
using test::controlled_block_scenario;
using test::scratch_dir;
namespace fs = std::filesystem;

int steps_of(const Scenario& s) { return static_cast<int>(std::lround(s.duration / s.integration.time_step)); }

/// Adds −k to the diagonal stiffness of one DOF while `*armed`: makes A indefinite on demand. The
/// entry is appended whether armed or not (a fixed pattern).
class IndefiniteWhenArmed final : public ForceField {
public:
  IndefiniteWhenArmed(Index dof, const bool* armed) : m_dof(dof), m_armed(armed) {}
  double potential_energy(const ObjectState&) const override { return 0; }
  void add_force(const ObjectState&, Eigen::Ref<VectorX>) const override {}
  void add_stiffness(const ObjectState&, double scale, Triplets& K) const override {
    K.emplace_back(static_cast<int>(m_dof), static_cast<int>(m_dof), *m_armed ? -1e12 * scale : 0.0);
  }
  void add_lumped_mass(Eigen::Ref<VectorX>) const override {}

private:
  Index m_dof;
  const bool* m_armed;
};

/// A soft 30 mm × 30 mm × 60 mm column fixed at its base whose top face is swung sideways and
/// twisted by prescribed increments: large rotations, so A changes from step to step and a stale
/// factor is not A's own.
struct SwingingColumn {
  std::unique_ptr<SimulatedObject> object;
  std::vector<Index> top;
  Positions rest;

  bool indefinite = false;  // arms IndefiniteWhenArmed on the first free DOF

  SwingingColumn(FactorUpdateOptions update, FactorKind kind = FactorKind::automatic) {
    const Mesh m = box_tetrahedra(Vec3(-0.015, -0.015, 0), Vec3(0.015, 0.015, 0.06), 3, 3, 6);
    rest = m.vertices;
    ObjectState state;
    state.positions = m.vertices;
    std::vector<std::unique_ptr<ForceField>> fields;
    fields.push_back(std::make_unique<CorotationalTetrahedra>(m.vertices, m.tetrahedra, TetrahedronMaterial{5e3, 0.45, 1000.0}));
    Index free_node = 0;
    while (m.vertices(free_node, 2) == 0.0 || m.vertices(free_node, 2) == 0.06) ++free_node;
    fields.push_back(std::make_unique<IndefiniteWhenArmed>(3 * free_node, &indefinite));
    object = make_simulated_object("column", state, std::move(fields), ImplicitEulerParameters{},
                                   CholmodOptions{.kind = kind}, update);
    for (Index v = 0; v < m.vertices.rows(); ++v) {
      if (m.vertices(v, 2) == 0.0) object->system().fix_node(v);
      if (m.vertices(v, 2) == 0.06) {
        object->system().fix_node(v);
        top.push_back(v);
      }
    }
  }
  /// Prescribes the top face's increment of step k: a rotation about the column's base line.
  void prescribe(int k) {
    const double angle = 0.03 * std::sin(0.15 * k);
    const Eigen::AngleAxisd swing(angle, Vec3(0, 1, 0));
    const Eigen::AngleAxisd twist(2 * angle, Vec3(0, 0, 1));
    for (Index v : top) {
      const Vec3 target = (swing * twist) * rest.row(v).transpose();
      const Vec3 now = object->state().positions.row(v).transpose();
      const Vec3 target_now = target - now;
      for (int c = 0; c < 3; ++c) object->system().set_prescribed_increment(3 * v + c, 0.2 * target_now[c]);
    }
  }
};

TEST(AsyncFactorUpdate, AStaleFactorConvergesByCgToTheSyncFreeMotion) {
  // Deterministic lag 3: the factor of step s is started at s and used from s + 3 on.
  FactorUpdateOptions async{
      .mode = FactorUpdateMode::async, .lag = 3, .solve = StaleSolve::cg, .cg_tolerance = 1e-10, .cg_max_iterations = 100};
  SwingingColumn sync({}), stale(async);
  const int expected_age[] = {0, 1, 2, 3, 4, 5, 3, 4, 5, 3, 4, 5, 3, 4, 5, 3, 4, 5, 3, 4, 5, 3, 4, 5};
  int stale_steps = 0, iterations = 0;
  for (int k = 0; k < 24; ++k) {
    sync.prescribe(k);
    stale.prescribe(k);
    sync.object->compute_free_motion();
    stale.object->compute_free_motion();
    const FactorUpdateReport& r = stale.object->factor_update_report();
    EXPECT_EQ(r.factor_age, expected_age[k]) << "step " << k;
    EXPECT_FALSE(r.degraded && k > 0) << "step " << k;
    const VectorX& a = sync.object->free_motion();
    const VectorX& b = stale.object->free_motion();
    if (r.factor_age > 0) {
      ++stale_steps;
      iterations += r.cg_iterations;
      EXPECT_LE(r.cg_residual, 1e-10) << "step " << k;
      EXPECT_GT(r.cg_iterations, 0) << "step " << k << ": a stale factor of a rotating column cannot be exact";
    }
    EXPECT_LE((a - b).norm(), 1e-8 * a.norm()) << "step " << k;
    sync.object->finish_step();
    // The same state for both, so that both assemble the same A next step.
    stale.object->finish_step();
    stale.object->state() = sync.object->state();
  }
  EXPECT_EQ(stale_steps, 23);
  EXPECT_GT(iterations, 23);
}

TEST(AsyncFactorUpdate, TheDirectStaleSolveIsTheSolveWithTheMatrixOfItsAge) {
  // StaleSolve::direct, matrix-free: dx_free = A_{s−age}⁻¹ b_s, with b_s this step's right-hand side
  // whose Dirichlet terms are those of A_{s−age} — checked against a factorization of the matrix
  // the sync twin's system assembles at the state of `age` steps earlier.
  FactorUpdateOptions async{.mode = FactorUpdateMode::async, .lag = 2, .solve = StaleSolve::direct};
  SwingingColumn sync({}), stale(async);
  ASSERT_TRUE(stale.object->solver().assembles_matrix());
  std::vector<MatrixAssembly> history;
  int stale_steps = 0;
  for (int k = 0; k < 12; ++k) {
    sync.prescribe(k);
    stale.prescribe(k);
    sync.object->compute_free_motion();
    stale.object->compute_free_motion();
    sync.object->system().assemble_matrix(sync.object->state(), history.emplace_back());
    const FactorUpdateReport& r = stale.object->factor_update_report();
    ASSERT_LE(r.factor_age, k);
    EXPECT_EQ(r.cg_iterations, 0);
    const MatrixAssembly& of_age = history[static_cast<std::size_t>(k - r.factor_age)];
    EXPECT_TRUE((stale.object->system_matrix().toDense().array() == of_age.A.toDense().array()).all())
        << "step " << k << ": system_matrix() is the matrix the step's factor is of";
    CholmodFactorization reference;
    reference.factorize(of_age.A);
    VectorX b;
    sync.object->system().assemble_right_hand_side(sync.object->state(), VectorX(), of_age, b);
    VectorX expected(b.size());
    reference.solve(b, expected);
    const VectorX& got = stale.object->free_motion();
    EXPECT_LE((got - expected).norm(), 1e-9 * expected.norm()) << "step " << k << ", age " << r.factor_age;
    stale_steps += r.factor_age > 0;
    sync.object->finish_step();
    stale.object->finish_step();
    stale.object->state() = sync.object->state();
  }
  EXPECT_GE(stale_steps, 10);
}

TEST(AsyncFactorUpdate, LagZeroEqualsSyncOnAControlledInsertion) {
  Scenario s = controlled_block_scenario(scratch_dir("async_lag0"), ControlMethod::iso);
  Scenario a = s;
  a.factor_update = {.mode = FactorUpdateMode::async, .lag = 0};
  InsertionSimulation sync(s), async(a);
  int punctured_at = -1;
  for (int k = 0; k < steps_of(s); ++k) {
    sync.step();
    async.step();
    EXPECT_EQ(async.last_report().factor_age, 0);
    EXPECT_EQ(async.last_report().cg_iterations, 0);
    ASSERT_LE((sync.needle().state().positions - async.needle().state().positions).cwiseAbs().maxCoeff(), 1e-12) << "step " << k;
    ASSERT_LE((sync.tissue(0).state().positions - async.tissue(0).state().positions).cwiseAbs().maxCoeff(), 1e-12) << "step " << k;
    if (punctured_at < 0 && sync.tissue_punctured(0)) punctured_at = k;
  }
  EXPECT_GE(punctured_at, 0) << "the needle never entered the gel: no coupled step was compared";
}

TEST(AsyncFactorUpdate, ADeterministicLagIsReproducibleAndTracksSync) {
  Scenario s = controlled_block_scenario(scratch_dir("async_lag2"), ControlMethod::iso);
  Scenario a = s;
  a.factor_update = {.mode = FactorUpdateMode::async, .lag = 2, .cg_tolerance = 1e-10};
  InsertionSimulation sync(s), first(a), second(a);
  double worst = 0;
  int max_age = 0;
  for (int k = 0; k < steps_of(s); ++k) {
    sync.step();
    first.step();
    second.step();
    ASSERT_TRUE((first.needle().state().positions.array() == second.needle().state().positions.array()).all()) << "step " << k;
    ASSERT_TRUE((first.tissue(0).state().positions.array() == second.tissue(0).state().positions.array()).all()) << "step " << k;
    worst = std::max(worst, (sync.last_report().tip - first.last_report().tip).norm());
    max_age = std::max(max_age, first.last_report().factor_age);
  }
  EXPECT_EQ(max_age, 3);  // ages cycle 2, 3
  // A matrix 2–3 steps old: measured on this small, quickly punctured block, the tip left the sync
  // one by 0.26 mm at most and the final tip–target distance differs by 0.051 mm (a divergent
  // update leaves it by metres; docs/BENCHMARKS.md "The real-time step").
  EXPECT_LT(worst, 5e-4) << "m: the tip of the async run left the sync one";
  EXPECT_GT(worst, 0.0) << "a stale factor changes the free motion: the runs cannot be identical";
  EXPECT_NEAR(first.last_report().tip_target_distance, sync.last_report().tip_target_distance, 1e-4)
      << "sync final distance " << sync.last_report().tip_target_distance;
}

TEST(AsyncFactorUpdate, TheLatestFactorModeTracksSync) {
  Scenario s = controlled_block_scenario(scratch_dir("async_latest"), ControlMethod::iso);
  Scenario a = s;
  a.factor_update = {.mode = FactorUpdateMode::async, .lag = -1};
  InsertionSimulation sync(s), async(a);
  double worst = 0;
  for (int k = 0; k < steps_of(s); ++k) {
    sync.step();
    async.step();
    worst = std::max(worst, (sync.last_report().tip - async.last_report().tip).norm());
    EXPECT_GE(async.last_report().factor_age, 0);
  }
  // The newest-factor mode's ages depend on the machine's load (a loaded 2-core CI machine gave
  // 0.55 mm here, an idle one less): the bound is loose; the lag-k tests above bound it exactly.
  EXPECT_LT(worst, 2e-3) << "m";
  EXPECT_NEAR(async.last_report().tip_target_distance, sync.last_report().tip_target_distance, 5e-5)
      << "sync final distance " << sync.last_report().tip_target_distance;
}

TEST(AsyncFactorUpdate, ACgThatCannotConvergeMakesAFreshFactorInTheStep) {
  FactorUpdateOptions async{
      .mode = FactorUpdateMode::async, .lag = 2, .solve = StaleSolve::cg, .cg_tolerance = 1e-14, .cg_max_iterations = 0};
  SwingingColumn sync({}), capped(async);
  for (int k = 0; k < 8; ++k) {
    sync.prescribe(k);
    capped.prescribe(k);
    sync.object->compute_free_motion();
    capped.object->compute_free_motion();
    const FactorUpdateReport& r = capped.object->factor_update_report();
    EXPECT_EQ(r.factor_age, 0) << "step " << k;
    if (k > 0) {
      EXPECT_TRUE(r.degraded) << "step " << k << ": no CG iteration allowed, the step must refactorize";
    }
    EXPECT_TRUE((sync.object->free_motion().array() == capped.object->free_motion().array()).all()) << "step " << k;
    sync.object->finish_step();
    capped.object->finish_step();
  }
}

TEST(AsyncFactorUpdate, AFailedBackgroundFactorizationIsAClearErrorNotAHang) {
  FactorUpdateOptions async{.mode = FactorUpdateMode::async, .lag = 0};
  SwingingColumn column(async, FactorKind::simplicial_ldlt);
  for (int k = 0; k < 3; ++k) {
    column.prescribe(k);
    column.object->compute_free_motion();
    column.object->finish_step();
  }
  column.indefinite = true;
  try {
    column.object->compute_free_motion();
    FAIL() << "an indefinite system matrix was factorized";
  } catch (const NumericalError& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("column"), std::string::npos) << what;
    EXPECT_NE(what.find("background factorization"), std::string::npos) << what;
    EXPECT_NE(what.find("step 4"), std::string::npos) << what;
  }
  // The worker is idle again: the object is destroyed without a hang (the test ends).
}

// `ahead`: the factor of the state a step ended at, made by the worker between steps, is the
// next step's when the state is still that one; a state changed between steps is factorized in
// the step. Either way the free motion is `sync`'s.
TEST(AsyncFactorUpdate, TheAheadFactorIsOfTheStepsOwnState) {
  SwingingColumn sync({}), ahead({.mode = FactorUpdateMode::ahead});
  ASSERT_TRUE(ahead.object->solver().assembles_matrix());
  int degraded = 0;
  for (int k = 0; k < 12; ++k) {
    if (k == 7) {  // the caller moves a node between steps: the worker's factor is not of this state
      for (SwingingColumn* c : {&sync, &ahead}) c->object->state().positions(c->top[0], 0) += 2e-4;
    }
    sync.prescribe(k);
    ahead.prescribe(k);
    sync.object->compute_free_motion();
    ahead.object->compute_free_motion();
    const FactorUpdateReport& r = ahead.object->factor_update_report();
    EXPECT_EQ(r.factor_age, 0) << "step " << k;
    EXPECT_EQ(r.degraded, k == 0 || k == 7 || k == 10)
        << "step " << k << ": the factor was " << (r.degraded ? "made here" : "the worker's");
    degraded += r.degraded;
    const VectorX& expected = sync.object->free_motion();
    EXPECT_LE((ahead.object->free_motion() - expected).cwiseAbs().maxCoeff(), 1e-12 * expected.cwiseAbs().maxCoeff())
        << "step " << k;
    EXPECT_TRUE((ahead.object->system_matrix().toDense().array() == sync.object->system_matrix().toDense().array()).all())
        << "step " << k << ": the factor is of this step's A";
    sync.object->finish_step();
    ahead.object->finish_step();
    if (k != 9) ahead.object->end_step();  // step 10 without the hand-over: made in the step
  }
  EXPECT_EQ(degraded, 3);
}

TEST(AsyncFactorUpdate, AheadEqualsSyncInTheLiverUnderTheSkin) {
  Scenario s = load_scenario(fs::path(ISONEEDLE_SOURCE_DIR) / "scenarios" / "liver_500.jsonc");
  s.duration = 1.2;
  ASSERT_TRUE(s.skin.has_value());
  Scenario a = s;
  a.factor_update.mode = FactorUpdateMode::ahead;
  InsertionSimulation sync(s), ahead(a);
  ASSERT_TRUE(ahead.threads().skin_ahead);
  ASSERT_NE(ahead.skin(), nullptr);
  EXPECT_TRUE(ahead.skin()->solver().assembles_matrix()) << "the skin's factor is made between steps";
  auto worst = [](const SimulatedObject& x, const SimulatedObject& y) {
    return (x.state().positions - y.state().positions).cwiseAbs().maxCoeff();
  };
  for (int k = 0; k < steps_of(s); ++k) {
    sync.step();
    ahead.step();
    EXPECT_EQ(sync.last_report().factor_wait_ms, 0.0) << "sync has no worker to wait for";
    if (k == 0) {
      EXPECT_GT(ahead.last_report().factor_wait_ms, 0.0) << "the first step makes its factors itself";
    }
    EXPECT_EQ(ahead.last_report().factor_age, 0);
    ASSERT_LE(worst(sync.needle(), ahead.needle()), 1e-12) << "step " << k;
    ASSERT_LE(worst(sync.tissue(0), ahead.tissue(0)), 1e-12) << "step " << k;
    ASSERT_LE(worst(*sync.skin(), *ahead.skin()), 1e-12) << "step " << k;
  }
  EXPECT_TRUE(sync.skin_punctured()) << "the needle never went through the skin: no coupled step was compared";

  // Under `async` the skin's factor is made between steps exactly where the budget says so.
  Scenario stale = s;
  stale.factor_update.mode = FactorUpdateMode::async;
  const InsertionSimulation async(stale);
  EXPECT_EQ(async.skin()->solver().assembles_matrix(), async.threads().skin_ahead);
  EXPECT_FALSE(sync.skin()->solver().assembles_matrix()) << "sync: the skin's factor is made in the step";
}

TEST(AsyncFactorUpdate, TheScenarioSelectsAndValidatesTheMode) {
  const fs::path dir = scratch_dir("async_parse");
  block_scenario(dir);  // writes block.msh
  const std::string base = R"({"tissues": [{"name": "gel", "mesh": {"file": "block.msh", "unit": "mm"}}], )";
  Scenario s = parse_scenario(base + R"("factor_update": "async"})", "a.jsonc", dir);
  EXPECT_EQ(s.factor_update.mode, FactorUpdateMode::async);
  EXPECT_EQ(s.factor_update.lag, -1);
  s = parse_scenario(base + R"("factor_update": {"mode": "async", "lag": 2, "cg_tolerance": 1e-8, "cg_max_iterations": 7}})",
                     "a.jsonc", dir);
  EXPECT_EQ(s.factor_update.mode, FactorUpdateMode::async);
  EXPECT_EQ(s.factor_update.lag, 2);
  EXPECT_EQ(s.factor_update.cg_tolerance, 1e-8);
  EXPECT_EQ(s.factor_update.cg_max_iterations, 7);
  EXPECT_EQ(parse_scenario(base + "\"name\": \"x\"}", "a.jsonc", dir).factor_update.mode, FactorUpdateMode::sync);
  EXPECT_EQ(parse_scenario(base + R"("factor_update": "ahead"})", "a.jsonc", dir).factor_update.mode, FactorUpdateMode::ahead);
  auto error = [&](const std::string& field) {
    try {
      parse_scenario(base + "\"factor_update\": " + field + "}", "a.jsonc", dir);
    } catch (const InputError& e) {
      return std::string(e.what());
    }
    return std::string("accepted");
  };
  EXPECT_NE(error(R"("later")").find("expected one of sync, async, ahead"), std::string::npos) << error(R"("later")");
  EXPECT_NE(error(R"({"mode": "async", "lag": -2})").find("lag"), std::string::npos);
  EXPECT_NE(error(R"({"mode": "async", "cg_tolerance": 0})").find("cg_tolerance"), std::string::npos);
  EXPECT_NE(error(R"({"mode": "async", "lags": 1})").find("lags"), std::string::npos);
}

}  // namespace
}  // namespace isoneedle::host
