// VulkanComplianceBackend on the shipped liver meshes (data/meshes/liver_{500,1000}.msh): W = H A⁻¹ Hᵀ
// and W_O = H_O A⁻¹ Hᵀ (docs/design.md §5, paper eq. (2)) with A the backward-Euler system of the
// corotational tissue (ImplicitEulerSystem, Dirichlet rows of the fixed nodes included), factorized
// by CHOLMOD (supernodal LLᵀ and simplicial LDLᵀ), against CpuComplianceBackend: relative max
// difference ≤ 1e-10. Constraint rows are needle–tissue couplings (docs/design.md §4.4): barycentric
// weights over the 4 nodes of a tetrahedron times a unit direction (12 nonzeros per row), some of
// them on fixed nodes; H_O selects 10 DOFs. Validation layer on, zero validation errors required.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <random>
#include <string>

#include "isoneedle/core/checked_compliance_backend.hpp"
#include "isoneedle/core/compliance_plan.hpp"
#include "isoneedle/gpu/vulkan_compliance_backend.hpp"
#include "isoneedle/core/cpu_compliance_backend.hpp"
#include "isoneedle/host/mesh_reader.hpp"
#include "isoneedle/host/cholmod_factorization.hpp"
#include "isoneedle/host/cholmod_system_solver.hpp"
#include "support/liver_workload.hpp"
#include "support/seeded.hpp"

namespace isoneedle::gpu {
namespace {

using test::coupling_rows;
using test::selector;

bool cpu_only() {
  const char* v = std::getenv("ISONEEDLE_CPU_ONLY");
  return v != nullptr && std::strcmp(v, "1") == 0;
}

struct LiverCase {
  int vertices;
  host::FactorKind kind;
  int rows;
  StagingMode staging = StagingMode::automatic;
};

class VulkanLiver : public ::testing::TestWithParam<LiverCase> {
protected:
  void SetUp() override {
    if (cpu_only()) GTEST_SKIP() << "ISONEEDLE_CPU_ONLY=1: no Vulkan device expected";
    ContextOptions o;
    o.validation = true;
    m_context = std::make_shared<VulkanContext>(o);
  }
  void TearDown() override {
    if (!m_context) return;
    EXPECT_EQ(m_context->validation_error_count(), 0u) << [&] {
      std::string all;
      for (const auto& msg : m_context->validation_error_messages()) all += msg + "\n";
      return all;
    }();
  }
  std::shared_ptr<VulkanContext> m_context;
};

TEST_P(VulkanLiver, MatchesCpuReferenceOverSteps) {
  const LiverCase c = GetParam();
  SEEDED_RNG(rng);
  const Mesh mesh = host::read_mesh(std::string(ISONEEDLE_SOURCE_DIR) + "/data/meshes/liver_" + std::to_string(c.vertices) + ".msh");
  host::CholmodOptions factor_options;
  factor_options.kind = c.kind;
  auto object = test::liver_object(mesh, factor_options);
  object->compute_free_motion();
  const Index n = object->state().dof_count();
  ASSERT_GT(n, 3 * c.vertices / 2);
  int fixed = 0;
  for (Index d = 0; d < n; ++d) fixed += object->system().is_fixed(d) ? 1 : 0;
  ASSERT_GT(fixed, 0) << "the system must contain Dirichlet rows";

  VulkanBackendOptions options;
  options.staging = c.staging;
  options.solve_schedule = SolveSchedule::levels;  // the one-dispatch schedule is checked against it below
  VulkanComplianceBackend gpu(m_context, options);
  EXPECT_EQ(gpu.stats().staging, c.staging == StagingMode::always || (c.staging == StagingMode::automatic &&
                                                                     m_context->device_info().type == "discrete"));
  CpuComplianceBackend cpu;
  MatrixX W_gpu, W_O_gpu, W_cpu, W_O_cpu;
  // Two steps: the second moves the tissue (new factor values, same pattern) and changes the
  // constraint set (new pattern), as an insertion does.
  for (int step = 0; step < 2; ++step) {
    const SparseFactor& f = object->factor_view();
    if (c.kind == host::FactorKind::simplicial_ldlt) {
      EXPECT_TRUE(f.is_ldlt());
    }
    if (c.kind == host::FactorKind::supernodal_llt) {
      EXPECT_FALSE(f.is_ldlt());
    }
    const SparseMatrix H = coupling_rows(mesh.tetrahedra, n, c.rows + 7 * step, rng,
                                         test::tetrahedra_with_fixed_node(*object, mesh.tetrahedra));
    const SparseMatrix H_O = selector(n, 10, rng);
    gpu.set_factor(f);
    cpu.set_factor(f);
    if (c.kind == host::FactorKind::supernodal_llt) {
      EXPECT_LT(gpu.stats().panels, static_cast<std::size_t>(f.n) / 2) << "supernodes must be detected as panels";
    }
    gpu.compute(H, H_O, W_gpu, W_O_gpu);
    cpu.compute(H, H_O, W_cpu, W_O_cpu);
    // The level schedule: fewer levels than active panels (panels of one level run together).
    EXPECT_GT(gpu.stats().schedule.levels, 1u);
    EXPECT_LT(gpu.stats().schedule.levels, gpu.stats().schedule.active_panels);
    EXPECT_LE(gpu.stats().schedule.active_panels, gpu.stats().panels);
    ASSERT_EQ(W_gpu.rows(), c.rows + 7 * step);
    ASSERT_EQ(W_O_gpu.rows(), 10);
    const PrecisionReport pw = compare(W_gpu, W_cpu);
    const PrecisionReport po = compare(W_O_gpu, W_O_cpu);
    EXPECT_LE(pw.max_relative, 1e-10) << "step " << step << ", max |W| " << W_cpu.cwiseAbs().maxCoeff();
    EXPECT_LE(po.max_relative, 1e-10) << "step " << step;
    EXPECT_GT(W_cpu.diagonal().minCoeff(), 0.0);  // SPD compliance: a meaningful comparison
    EXPECT_EQ((W_gpu - W_gpu.transpose()).cwiseAbs().maxCoeff(), 0.0);

    // The correction A⁻¹ Hᵀ λ on the device, against CHOLMOD's own solve with the same factor.
    {
      VectorX lambda(H.rows());
      for (Index i = 0; i < lambda.size(); ++i) lambda[i] = std::sin(1.0 + static_cast<double>(i));
      VectorX dx, expected(n);
      gpu.device_correction(lambda, dx);
      host::cholmod_factorization(*object).solve(VectorX(H.transpose() * lambda), expected);
      if (c.kind == host::FactorKind::supernodal_llt) {
        // The backward solve's paths are taken: a panel of more columns than a block of the
        // shader (8) and a column of more rows than a column's lanes (32).
        const FactorPlan plan(f, 128);
        std::uint32_t widest = 0;
        int tallest = 0;
        for (const FactorPanel& p : plan.panels) widest = std::max(widest, p.size);
        for (int j = 0; j < f.n; ++j) tallest = std::max(tallest, f.col_ptr[j + 1] - f.col_ptr[j]);
        EXPECT_GT(widest, 8u);
        EXPECT_GT(tallest, 32);
      }
      EXPECT_LE((dx - expected).cwiseAbs().maxCoeff() / expected.cwiseAbs().maxCoeff(), 1e-10) << "step " << step;
    }

    // Other schedules on the same factor and rows: the same W as the CPU (`what` names the variant).
    auto variant = [&](const VulkanBackendOptions& o, const char* what) {
      auto other = std::make_unique<VulkanComplianceBackend>(m_context, o);
      other->set_factor(f);
      MatrixX W_other, W_O_other;
      other->compute(H, H_O, W_other, W_O_other);
      EXPECT_LE(compare(W_other, W_cpu).max_relative, 1e-10) << what << ", step " << step;
      EXPECT_LE(compare(W_O_other, W_O_cpu).max_relative, 1e-10) << what << ", step " << step;
      return other;
    };
    // Every level in one dispatch (SolveSchedule::dataflow): the same sums in the same order, so the same bits;
    // the liver's tree has slow and fast branches, so its chain of waits is shorter than the levels'.
    {
      VulkanBackendOptions one_options = options;
      one_options.solve_schedule = SolveSchedule::dataflow;
      VulkanComplianceBackend one(m_context, one_options);
      one.set_factor(f);
      MatrixX W_one, W_O_one;
      one.compute(H, H_O, W_one, W_O_one);
      EXPECT_TRUE((W_one.array() == W_gpu.array()).all()) << "step " << step;
      EXPECT_TRUE((W_O_one.array() == W_O_gpu.array()).all()) << "step " << step;
      EXPECT_LT(one.stats().schedule.dataflow_critical_path, one.stats().schedule.critical_path) << "step " << step;
    }
    // The rows in their given order (docs/gpu.md "The level schedule", step 0): more traffic, since
    // the chunks of random tetrahedra's rows share less of their elimination-tree reach.
    VulkanBackendOptions given_options = options;
    given_options.column_order = SolveColumnOrder::given;
    EXPECT_LT(gpu.stats().schedule.bytes, variant(given_options, "given order")->stats().schedule.bytes) << "step " << step;
    // Panels' rows in task blocks of 16 (the default; docs/gpu.md "The level schedule") against whole
    // panels: more, smaller tasks; the updates of a target are cut by its rows, so no two tasks write one row.
    VulkanBackendOptions rows_options = options;
    rows_options.solve_task_rows = 128;
    EXPECT_LT(variant(rows_options, "whole panels per task")->stats().schedule.tasks, gpu.stats().schedule.tasks) << "step " << step;

    // Same pattern and values again: no reanalysis, identical result.
    const std::size_t analyses = gpu.stats().pattern_analyses;
    MatrixX W2, W_O2;
    gpu.compute(H, H_O, W2, W_O2);
    EXPECT_EQ(gpu.stats().pattern_analyses, analyses);
    EXPECT_EQ((W2 - W_gpu).cwiseAbs().maxCoeff(), 0.0);

    VectorX force = VectorX::Zero(n);
    for (Index d = 2; d < n; d += 3) force[d] = -0.05;  // push down: the corotated tangent changes
    object->finish_step();
    object->compute_free_motion(force);
  }
}

INSTANTIATE_TEST_SUITE_P(Liver, VulkanLiver,
                         ::testing::Values(LiverCase{500, host::FactorKind::supernodal_llt, 100},
                                           LiverCase{500, host::FactorKind::supernodal_llt, 50, StagingMode::always},
                                           LiverCase{500, host::FactorKind::simplicial_ldlt, 40},
                                           LiverCase{1000, host::FactorKind::supernodal_llt, 60},
                                           LiverCase{1000, host::FactorKind::simplicial_ldlt, 20}),
                         [](const ::testing::TestParamInfo<LiverCase>& i) {
                           return "liver" + std::to_string(i.param.vertices) + "_" +
                                  (i.param.kind == host::FactorKind::supernodal_llt ? "supernodal_llt" : "simplicial_ldlt") +
                                  "_m" + std::to_string(i.param.rows) +
                                  (i.param.staging == StagingMode::always ? "_staged" : "");
                         });

}  // namespace
}  // namespace isoneedle::gpu
