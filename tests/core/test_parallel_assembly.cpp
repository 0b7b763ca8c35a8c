// Element-parallel assembly (ImplicitEulerSystem::set_task_runner, ForceField's element ranges):
// the same A and b as the sequential assembly, up to the rounding of the force sums.
#include <gtest/gtest.h>

#include <cmath>
#include <vector>

#include "isoneedle/core/box_mesh.hpp"
#include "isoneedle/core/corotational_tetrahedra.hpp"
#include "isoneedle/core/implicit_euler.hpp"
#include "isoneedle/core/state.hpp"
#include "support/thread_per_task.hpp"

namespace isoneedle {
namespace {

using test::ThreadPerTask;

struct Block {
  Mesh mesh = box_tetrahedra(Vec3(0, 0, 0), Vec3(0.04, 0.03, 0.05), 10, 8, 12);  // 5760 tetrahedra
  CorotationalTetrahedra tets{mesh.vertices, mesh.tetrahedra, TetrahedronMaterial{12e3, 0.45, 1000.0}};
  ObjectState state;
  Block() {
    state.positions = mesh.vertices;
    // A deformed, rotated state: every element has its own rotation.
    for (Index v = 0; v < state.positions.rows(); ++v) {
      const Vec3 p = mesh.vertices.row(v).transpose();
      const Eigen::AngleAxisd twist(6.0 * p.z(), Vec3::UnitZ());
      state.positions.row(v) = (twist * p + Vec3(0.002 * std::sin(80 * p.x()), 0, 0.001 * p.y())).transpose();
    }
    state.velocity = VectorX::Constant(state.dof_count(), 0.01);
  }
};

TEST(ParallelAssembly, EqualsTheSequentialAssemblyAndIsReproducible) {
  Block block;
  ASSERT_GE(block.tets.parallel_element_count(), 2000);
  const ImplicitEulerParameters parameters;
  SparseMatrix A_seq, A_par, A_again;
  VectorX b_seq, b_par, b_again;
  ImplicitEulerSystem sequential({&block.tets}, block.state.dof_count(), 3, parameters);
  sequential.assemble(block.state, VectorX(), A_seq, b_seq);
  for (int threads : {2, 3}) {
    ThreadPerTask runner(threads);
    ImplicitEulerSystem parallel({&block.tets}, block.state.dof_count(), 3, parameters);
    parallel.set_task_runner(&runner);
    parallel.assemble(block.state, VectorX(), A_par, b_par);
    parallel.assemble(block.state, VectorX(), A_again, b_again);
    EXPECT_EQ(runner.runs, 2) << "the ranges did not run on the runner";
    ASSERT_EQ(A_par.nonZeros(), A_seq.nonZeros());
    EXPECT_TRUE(std::equal(A_par.innerIndexPtr(), A_par.innerIndexPtr() + A_par.nonZeros(), A_seq.innerIndexPtr()));
    // The stiffness entries are the same numbers summed in the same order: identical.
    EXPECT_TRUE(std::equal(A_par.valuePtr(), A_par.valuePtr() + A_par.nonZeros(), A_seq.valuePtr())) << threads;
    // The forces are summed per range first: equal up to rounding.
    EXPECT_LE((b_par - b_seq).cwiseAbs().maxCoeff(), 1e-12 * b_seq.cwiseAbs().maxCoeff()) << threads;
    EXPECT_GT((b_seq - block.state.velocity.cwiseProduct(sequential.lumped_mass()) / parameters.time_step).norm(), 0.0);
    EXPECT_TRUE((b_par.array() == b_again.array()).all()) << "not reproducible for a fixed thread count";
  }
}

TEST(ParallelAssembly, SmallModelsStaySequential) {
  const Mesh mesh = box_tetrahedra(Vec3(0, 0, 0), Vec3(0.01, 0.01, 0.01), 2, 2, 2);  // 48 tetrahedra
  CorotationalTetrahedra tets(mesh.vertices, mesh.tetrahedra, TetrahedronMaterial{12e3, 0.45, 1000.0});
  ObjectState state;
  state.positions = mesh.vertices;
  ThreadPerTask runner(4);
  ImplicitEulerSystem system({&tets}, state.dof_count(), 3, ImplicitEulerParameters{});
  system.set_task_runner(&runner);
  SparseMatrix A;
  VectorX b;
  system.assemble(state, VectorX(), A, b);
  EXPECT_EQ(runner.runs, 0) << "a task per 12 elements costs more than it saves";
}

// The stress metric's element values on several threads: each element's own, the same bits.
TEST(ParallelAssembly, ElementVonMisesOnThreadsGivesTheSameBits) {
  Block block;
  VectorX sequential, parallel;
  block.tets.element_von_mises(block.state, sequential);
  ThreadPerTask runner(3);
  block.tets.element_von_mises(block.state, parallel, &runner);
  EXPECT_EQ(runner.runs, 1) << "the elements were not split over the runner";
  ASSERT_EQ(parallel.size(), sequential.size());
  EXPECT_TRUE((parallel.array() == sequential.array()).all());
  EXPECT_GT(sequential.maxCoeff(), 0.0) << "a deformed block is stressed";
}

// The stress pass keeps its rotations (the step's stress metric): the next force pass at the same
// positions takes them — the same bits as decomposing again — and any other positions decompose.
TEST(ParallelAssembly, RotationsKeptByTheStressPassGiveTheSameForcesAndStiffness) {
  Block block;
  const CorotationalTetrahedra fresh{block.mesh.vertices, block.mesh.tetrahedra, block.tets.material()};
  ThreadPerTask runner(3);
  VectorX stress;
  block.tets.element_von_mises(block.state, stress, &runner);
  EXPECT_FALSE(block.tets.remembers_rotations_of(block.state)) << "kept without being asked";
  block.tets.element_von_mises(block.state, stress, &runner, true);
  ASSERT_TRUE(block.tets.remembers_rotations_of(block.state));

  auto same_force_and_stiffness = [&](const ObjectState& state, const char* what) {
    const Index n = state.dof_count();
    VectorX f_kept = VectorX::Zero(n), f_fresh = VectorX::Zero(n), f_range = VectorX::Zero(n);
    block.tets.add_force(state, f_kept);
    fresh.add_force(state, f_fresh);
    EXPECT_TRUE((f_kept.array() == f_fresh.array()).all()) << what;
    const Index elements = block.tets.element_count();
    std::vector<Triplet> K_kept(static_cast<std::size_t>(elements * 144)), K_fresh;
    block.tets.add_force_and_stiffness_elements(state, 1.0, 0, elements, f_range, K_kept.data());
    EXPECT_TRUE((f_range.array() == f_fresh.array()).all()) << what;
    VectorX f_both = VectorX::Zero(n);
    fresh.add_force_and_stiffness(state, 1.0, f_both, K_fresh);
    ASSERT_EQ(K_kept.size(), K_fresh.size());
    bool same = true;
    for (std::size_t k = 0; k < K_kept.size(); ++k) same = same && K_kept[k].value() == K_fresh[k].value();
    EXPECT_TRUE(same) << what;
  };
  same_force_and_stiffness(block.state, "the kept rotations");

  ObjectState moved = block.state;
  moved.positions(7, 1) = std::nextafter(moved.positions(7, 1), 1.0);  // one node, one ulp
  EXPECT_FALSE(block.tets.remembers_rotations_of(moved)) << "rotations of other positions taken";
  same_force_and_stiffness(moved, "positions one ulp away");

  // The reference tissue's pass (no keeping) leaves the kept rotations alone; keeping at other
  // positions replaces them.
  block.tets.element_von_mises(moved, stress, &runner);
  EXPECT_TRUE(block.tets.remembers_rotations_of(block.state));
  block.tets.element_von_mises(moved, stress, &runner, true);
  EXPECT_TRUE(block.tets.remembers_rotations_of(moved));
  EXPECT_FALSE(block.tets.remembers_rotations_of(block.state));
}

}  // namespace
}  // namespace isoneedle
