// The matrix-free right-hand side (ImplicitEulerSystem::assemble_right_hand_side) and the matrix
// assembled apart from it (assemble_matrix): together they give assemble()'s A and b, on every force
// field and under fixed and prescribed (Dirichlet) DOFs; a SimulatedObject whose solver assembles A
// itself computes no stiffness in the step.
#include <gtest/gtest.h>

#include <cmath>
#include <thread>
#include <vector>

#include "isoneedle/core/box_mesh.hpp"
#include "isoneedle/core/corotational_membrane.hpp"
#include "isoneedle/core/corotational_tetrahedra.hpp"
#include "isoneedle/core/implicit_euler.hpp"
#include "isoneedle/core/needle.hpp"
#include "isoneedle/core/simulated_object.hpp"
#include "isoneedle/core/state.hpp"
#include "isoneedle/core/timoshenko_beam.hpp"
#include "support/thread_per_task.hpp"

namespace isoneedle {
namespace {

using test::ThreadPerTask;

/// ‖x − y‖∞ / max(‖y‖∞, tiny).
double relative_difference(const VectorX& x, const VectorX& y) {
  return (x - y).lpNorm<Eigen::Infinity>() / std::max(y.lpNorm<Eigen::Infinity>(), 1e-300);
}

bool same_bits(const SparseMatrix& a, const SparseMatrix& b) {
  if (a.rows() != b.rows() || a.nonZeros() != b.nonZeros()) return false;
  for (Index k = 0; k < a.nonZeros(); ++k)
    if (a.valuePtr()[k] != b.valuePtr()[k] || a.innerIndexPtr()[k] != b.innerIndexPtr()[k]) return false;
  return true;
}

/// Checks, for `system` at `state`: assemble_matrix() gives assemble()'s A bit for bit, and
/// assemble_right_hand_side() with that matrix gives assemble()'s b to 1e-12.
void expect_matrix_free_equals_assembled(ImplicitEulerSystem& system, const ObjectState& state, const VectorX& external,
                                         const char* what) {
  SparseMatrix A;
  VectorX b;
  system.assemble(state, external, A, b);
  MatrixAssembly matrix;
  system.assemble_matrix(state, matrix);
  EXPECT_TRUE(same_bits(matrix.A, A)) << what << ": assemble_matrix() differs from assemble()'s A";
  VectorX b_free;
  system.assemble_right_hand_side(state, external, matrix, b_free);
  ASSERT_EQ(b_free.size(), b.size());
  EXPECT_LE(relative_difference(b_free, b), 1e-12) << what;
  // b depends on the state: the check above is not vacuous.
  EXPECT_GT(b.lpNorm<Eigen::Infinity>(), 0.0) << what;
}

struct Block {
  Mesh mesh = box_tetrahedra(Vec3(0, 0, 0), Vec3(0.04, 0.03, 0.05), 8, 6, 10);  // 2880 tetrahedra
  CorotationalTetrahedra tets{mesh.vertices, mesh.tetrahedra, TetrahedronMaterial{12e3, 0.45, 1000.0}};
  ObjectState state;
  Block() {
    state.positions = mesh.vertices;
    for (Index v = 0; v < state.positions.rows(); ++v) {  // every element has its own rotation
      const Vec3 p = mesh.vertices.row(v).transpose();
      const Eigen::AngleAxisd twist(6.0 * p.z(), Vec3::UnitZ());
      state.positions.row(v) = (twist * p + Vec3(0.002 * std::sin(80 * p.x()), 0, 0.001 * p.y())).transpose();
    }
    state.velocity = VectorX::Constant(state.dof_count(), 0.01);
  }
};

TEST(MatrixFreeStep, TetrahedraWithFixedAndPrescribedNodesSequentialAndParallel) {
  Block block;
  const ImplicitEulerParameters parameters;
  for (int threads : {1, 3}) {
    ImplicitEulerSystem system({&block.tets}, block.state.dof_count(), 3, parameters);
    ThreadPerTask runner(threads);
    if (threads > 1) system.set_task_runner(&runner);
    for (Index n = 0; n < block.state.node_count(); n += 7) system.fix_node(n);
    for (Index dof = 0; dof < block.state.dof_count(); dof += 21) system.set_prescribed_increment(dof, 1e-4 * (1 + dof % 5));
    VectorX external = VectorX::LinSpaced(block.state.dof_count(), -0.01, 0.02);
    expect_matrix_free_equals_assembled(system, block.state, external, threads == 1 ? "tetrahedra, 1 thread" : "tetrahedra, 3 threads");
  }
}

TEST(MatrixFreeStep, Membrane) {
  // A 7 × 7 node grid, 5 cm square, two triangles per cell.
  const int k = 7;
  Positions x(k * k, 3);
  for (int i = 0; i < k; ++i)
    for (int j = 0; j < k; ++j) x.row(i * k + j) << 0.05 * i / (k - 1), 0.05 * j / (k - 1), 0.0;
  Triangles triangles(2 * (k - 1) * (k - 1), 3);
  int t = 0;
  for (int i = 0; i + 1 < k; ++i)
    for (int j = 0; j + 1 < k; ++j) {
      const int a = i * k + j;
      triangles.row(t++) << a, a + k, a + 1;
      triangles.row(t++) << a + 1, a + k, a + k + 1;
    }
  CorotationalMembrane membrane(x, triangles, MembraneMaterial{20e3, 0.3, 1e-3, 1100.0});
  ObjectState state;
  state.positions = x;
  for (Index v = 0; v < x.rows(); ++v) state.positions(v, 2) += 0.003 * std::sin(60 * x(v, 0)) * std::cos(40 * x(v, 1));
  state.velocity = VectorX::Constant(state.dof_count(), -0.02);
  ImplicitEulerSystem system({&membrane}, state.dof_count(), 3, ImplicitEulerParameters{});
  for (Index n = 0; n < state.node_count(); n += 5) system.fix_node(n);
  system.set_prescribed_increment(0, 2e-4);
  expect_matrix_free_equals_assembled(system, state, VectorX(), "membrane");
}

TEST(MatrixFreeStep, TimoshenkoNeedleWithItsBaseHeldAndMoved) {
  NeedleParameters p;
  const ObjectState rest = straight_needle_state(Vec3(0, 0, 0.1), Vec3(0.2, 0.1, -1.0), p);
  CorotationalBeams beams = needle_beams(rest, p);
  ObjectState state = rest;
  VectorX bend = VectorX::Zero(state.dof_count());
  for (Index n = 1; n < state.node_count(); ++n) {
    bend(6 * n) = 1e-4 * n * n;
    bend(6 * n + 4) = 2e-3 * n;
  }
  apply_increment(state, bend);
  state.velocity = VectorX::Constant(state.dof_count(), 0.003);
  ImplicitEulerSystem system({&beams}, state.dof_count(), 6, ImplicitEulerParameters{});
  system.fix_node(0);
  for (Index dof = 0; dof < 6; ++dof) system.set_prescribed_increment(dof, 1e-4 * (dof + 1));
  expect_matrix_free_equals_assembled(system, state, VectorX(), "needle");
}

/// A force field that records which threads ask it for stiffness.
class WatchedTetrahedra final : public ForceField {
public:
  explicit WatchedTetrahedra(const CorotationalTetrahedra& inner) : m_inner(inner) {}
  double potential_energy(const ObjectState& s) const override { return m_inner.potential_energy(s); }
  void add_force(const ObjectState& s, Eigen::Ref<VectorX> f) const override { m_inner.add_force(s, f); }
  void add_stiffness(const ObjectState& s, double scale, Triplets& K) const override {
    if (std::this_thread::get_id() == m_step_thread) ++stiffness_on_step_thread;
    m_inner.add_stiffness(s, scale, K);
  }
  void add_lumped_mass(Eigen::Ref<VectorX> m) const override { m_inner.add_lumped_mass(m); }
  mutable int stiffness_on_step_thread = 0;

private:
  const CorotationalTetrahedra& m_inner;
  std::thread::id m_step_thread = std::this_thread::get_id();
};

/// A solver that assembles A itself on its own thread, refactorized every step (a stand-in for
/// the runtime's `async` solver; the test of that one is tests/host/test_async_factor_update.cpp).
class AssemblingSolver final : public SystemSolver {
public:
  bool assembles_matrix() const override { return true; }
  const MatrixAssembly& begin_step(const ImplicitEulerSystem& system, const ObjectState& state,
                                   FactorUpdateReport& report) override {
    std::thread([&] { system.assemble_matrix(state, m_matrix); }).join();
    VectorX unused_b = VectorX::Zero(state.dof_count()), unused_dx;
    m_inner.solve_free_motion(m_matrix.A, unused_b, unused_dx, report);
    ++steps;
    return m_matrix;
  }
  void solve_free_motion(const SparseMatrix&, const VectorX&, VectorX&, FactorUpdateReport&) override {
    ADD_FAILURE() << "an object whose solver assembles A must not pass one";
  }
  void solve(const Eigen::Ref<const VectorX>& rhs, Eigen::Ref<VectorX> x) const override { m_inner.solve(rhs, x); }
  const SparseFactor& factor_view() override { return m_inner.factor_view(); }
  int steps = 0;

private:
  SimplicialSystemSolver m_inner;
  MatrixAssembly m_matrix;
};

TEST(MatrixFreeStep, AnObjectWhoseSolverAssemblesComputesNoStiffnessAndMatchesTheAssembledStep) {
  const Mesh m = box_tetrahedra(Vec3(0, 0, 0), Vec3(0.02, 0.02, 0.04), 2, 2, 4);
  const TetrahedronMaterial material{5e3, 0.4, 1000.0};
  CorotationalTetrahedra tets(m.vertices, m.tetrahedra, material);
  auto make = [&](bool matrix_free, const WatchedTetrahedra** watched) {
    ObjectState rest;
    rest.positions = m.vertices;
    std::vector<std::unique_ptr<ForceField>> fields;
    auto w = std::make_unique<WatchedTetrahedra>(tets);
    *watched = w.get();
    fields.push_back(std::move(w));
    std::unique_ptr<SystemSolver> solver;
    if (matrix_free) solver = std::make_unique<AssemblingSolver>();
    auto object = std::make_unique<SimulatedObject>("block", rest, std::move(fields), ImplicitEulerParameters{}, std::move(solver));
    for (Index n = 0; n < rest.node_count(); ++n)
      if (rest.positions(n, 2) < 1e-9) object->system().fix_node(n);
    return object;
  };
  const WatchedTetrahedra* watched_free = nullptr;
  const WatchedTetrahedra* watched_assembled = nullptr;
  auto free_object = make(true, &watched_free);
  auto assembled = make(false, &watched_assembled);
  for (int step = 0; step < 5; ++step) {
    free_object->compute_free_motion();
    assembled->compute_free_motion();
    // A factor of this very step's A (the stand-in refactorizes every step): the same free motion.
    EXPECT_LE(relative_difference(free_object->free_motion(), assembled->free_motion()), 1e-10) << "step " << step;
    EXPECT_TRUE(same_bits(free_object->system_matrix(), assembled->system_matrix())) << "step " << step;
    free_object->finish_step();
    assembled->finish_step();
  }
  EXPECT_EQ(watched_free->stiffness_on_step_thread, 1) << "only the one pattern pass may compute stiffness in the step";
  EXPECT_EQ(static_cast<const AssemblingSolver&>(free_object->solver()).steps, 5);
  EXPECT_EQ(watched_assembled->stiffness_on_step_thread, 5) << "the assembled path computes stiffness in every step";
}

}  // namespace
}  // namespace isoneedle
