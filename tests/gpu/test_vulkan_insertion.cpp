// An insertion run on the Vulkan backend matches the CPU backend (issue #5 "Done when"): the
// small gel-block scenario of the host tests, closed loop (iso), stepped through run_insertion with
// `--backend checked` (Vulkan W, W_O compared with the CPU reference every step, reported per object
// in summary.json) and with `--backend vulkan` against a CPU-only run of the same scenario.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdint>
#include <cstdio>
#include <limits>
#include <memory>
#include <cstdlib>
#include <cstring>

#include <nlohmann/json.hpp>

#include "isoneedle/core/checked_compliance_backend.hpp"
#include "isoneedle/core/cpu_compliance_backend.hpp"
#include "isoneedle/gpu/vulkan_compliance_backend.hpp"
#include "isoneedle/gpu/vulkan_context.hpp"
#include "isoneedle/host/backend_factory.hpp"
#include "isoneedle/host/insertion_run.hpp"
#include "support/insertion_scenarios.hpp"

namespace isoneedle::host {
namespace {

bool cpu_only() {
  const char* v = std::getenv("ISONEEDLE_CPU_ONLY");
  return v != nullptr && std::strcmp(v, "1") == 0;
}

Scenario closed_loop_block(const std::filesystem::path& dir) {
  Scenario s = test::block_scenario(dir);
  s.duration = 0.8;  // 40 steps: skin contact, puncture, a few coupling points
  s.control.method = ControlMethod::iso;
  return s;
}

TEST(VulkanInsertion, CheckedRunReportsVulkanWithinTolerancePerObject) {
  if (cpu_only()) GTEST_SKIP() << "ISONEEDLE_CPU_ONLY=1: no Vulkan device expected";
  setenv("ISONEEDLE_VK_VALIDATION", "1", 1);
  const auto dir = test::scratch_dir("vulkan_checked");
  BackendSet backends("checked");
  InsertionSimulation simulation(closed_loop_block(dir), backends.factory());
  RunOptions options;
  options.out_dir = dir / "out";
  options.backends = &backends;
  const RunSummary summary = run_insertion(simulation, options);
  ASSERT_TRUE(summary.backends.has_value()) << nlohmann::json(summary).dump(2);
  ASSERT_EQ(summary.backends->size(), 2u) << "needle and gel";
  for (const BackendSummary& b : *summary.backends) {
    ASSERT_TRUE(b.W && b.W_O) << nlohmann::json(b).dump();
    EXPECT_LE(b.W->max_relative, 1e-10) << nlohmann::json(b).dump();
    EXPECT_LE(b.W_O->max_relative, 1e-10) << nlohmann::json(b).dump();
  }
  EXPECT_GT(summary.max_constraints, 4) << "the needle must have entered the block";
  EXPECT_EQ(gpu::process_validation_error_count(), 0u);
}

TEST(VulkanInsertion, VulkanRunFollowsTheCpuRun) {
  if (cpu_only()) GTEST_SKIP() << "ISONEEDLE_CPU_ONLY=1: no Vulkan device expected";
  setenv("ISONEEDLE_VK_VALIDATION", "1", 1);
  const auto dir = test::scratch_dir("vulkan_vs_cpu");
  const Scenario scenario = closed_loop_block(dir);
  BackendSet vulkan("vulkan"), cpu("cpu");
  InsertionSimulation on_gpu(scenario, vulkan.factory()), on_cpu(scenario, cpu.factory());
  double worst = 0;
  int max_rows = 0;
  while (on_cpu.time() < scenario.duration - 1e-9) {
    const StepReport& g = on_gpu.step();
    const StepReport& c = on_cpu.step();
    worst = std::max(worst, (g.tip - c.tip).norm());
    max_rows = std::max(max_rows, static_cast<int>(c.constraint_count));
    ASSERT_EQ(g.constraint_count, c.constraint_count) << "step " << c.step;
  }
  EXPECT_LE(worst, 1e-9) << "m, tip position Vulkan vs CPU";
  EXPECT_GT(max_rows, 4);
  for (const BackendSet::Report& r : vulkan.reports()) EXPECT_TRUE(r.fallback.empty()) << r.object << ": " << r.fallback;
  EXPECT_EQ(gpu::process_validation_error_count(), 0u);
}

/// Counts the corrections its Vulkan backend computed on the device.
class CountingCorrections final : public ComplianceBackend {
public:
  CountingCorrections(std::unique_ptr<ComplianceBackend> inner, int* count) : m_inner(std::move(inner)), m_count(count) {}
  std::string name() const override { return m_inner->name(); }
  void set_factor(const SparseFactor& f) override { m_inner->set_factor(f); }
  void compute(const SparseMatrix& H, const SparseMatrix& H_O, MatrixX& W, MatrixX& W_O) override {
    m_inner->compute(H, H_O, W, W_O);
  }
  bool begin_correction(const VectorX& lambda) override { return m_inner->begin_correction(lambda); }
  bool finish_correction(VectorX& dx) override {
    const bool done = m_inner->finish_correction(dx);
    *m_count += done;
    return done;
  }

private:
  std::unique_ptr<ComplianceBackend> m_inner;
  int* m_count;
};

// The correction A⁻¹Hᵀλ on the device (every factor size) in the step: the run equals the CPU run
// to 1e-10 at every step, and the device did the corrections.
TEST(VulkanInsertion, TheDeviceCorrectionInTheStepFollowsTheCpuStep) {
  if (cpu_only()) GTEST_SKIP() << "ISONEEDLE_CPU_ONLY=1: no Vulkan device expected";
  setenv("ISONEEDLE_VK_VALIDATION", "1", 1);
  const auto dir = test::scratch_dir("vulkan_device_correction");
  const Scenario scenario = closed_loop_block(dir);
  auto context = std::make_shared<gpu::VulkanContext>();
  int on_device = 0;
  gpu::VulkanBackendOptions options;
  options.correction_min_factor_nonzeros = 0;
  auto vulkan = [&](const std::string&) -> std::unique_ptr<ComplianceBackend> {
    return std::make_unique<CountingCorrections>(std::make_unique<gpu::VulkanComplianceBackend>(context, options), &on_device);
  };
  InsertionSimulation on_gpu(scenario, vulkan), on_cpu(scenario);
  double worst = 0, worst_gel = 0;
  while (on_cpu.time() < scenario.duration - 1e-9) {
    const StepReport& g = on_gpu.step();
    const StepReport& c = on_cpu.step();
    ASSERT_EQ(g.constraint_count, c.constraint_count) << "step " << c.step;
    worst = std::max(worst, (on_gpu.needle().state().positions - on_cpu.needle().state().positions).cwiseAbs().maxCoeff());
    worst_gel = std::max(worst_gel, (on_gpu.tissue(0).state().positions - on_cpu.tissue(0).state().positions).cwiseAbs().maxCoeff());
  }
  EXPECT_LE(worst, 1e-10) << "m, needle Vulkan correction vs CPU";
  EXPECT_LE(worst_gel, 1e-10) << "m, gel Vulkan correction vs CPU";
  EXPECT_GT(on_device, 10) << "the corrections must have run on the device";
  EXPECT_EQ(context->validation_error_count(), 0u);
}

// A step with rows submits once for all of its Vulkan objects (the needle and the gel here, each
// behind the CPU fallback as `--backend vulkan` makes them): CoupledStep::compliance makes one
// batched backend call, and the corrections of both, on the device after the constraint solve,
// one more (begin_corrections). With the corrections kept on the CPU, the compliance's alone. The
// run follows the CPU run.
TEST(VulkanInsertion, AStepSubmitsOnceForAllItsVulkanObjects) {
  if (cpu_only()) GTEST_SKIP() << "ISONEEDLE_CPU_ONLY=1: no Vulkan device expected";
  for (const bool device_corrections : {true, false}) {
    SCOPED_TRACE(device_corrections ? "corrections on the device" : "corrections on the CPU");
    const auto dir = test::scratch_dir("vulkan_one_submission");
    const Scenario scenario = closed_loop_block(dir);
    auto context = std::make_shared<gpu::VulkanContext>();
    gpu::VulkanBackendOptions options;
    if (!device_corrections) options.correction_min_factor_nonzeros = std::numeric_limits<std::size_t>::max();
    auto vulkan = [&](const std::string&) -> std::unique_ptr<ComplianceBackend> {
      return std::make_unique<FallbackComplianceBackend>(std::make_unique<gpu::VulkanComplianceBackend>(context, options),
                                                         std::make_unique<CpuComplianceBackend>());
    };
    InsertionSimulation on_gpu(scenario, vulkan), on_cpu(scenario);
    int steps_with_rows = 0;
    double worst = 0;
    while (on_cpu.time() < scenario.duration - 1e-9) {
      const std::uint64_t before = context->submission_count();
      const StepReport& g = on_gpu.step();
      const StepReport& c = on_cpu.step();
      ASSERT_EQ(g.constraint_count, c.constraint_count) << "step " << c.step;
      const std::uint64_t per_step = g.constraint_count > 0 ? (device_corrections ? 2u : 1u) : 0u;
      EXPECT_EQ(context->submission_count() - before, per_step) << "step " << g.step;
      steps_with_rows += g.constraint_count > 0;
      worst = std::max(worst, (g.tip - c.tip).norm());
    }
    EXPECT_GT(steps_with_rows, 10);
    EXPECT_LE(worst, 1e-9) << "m, tip position Vulkan vs CPU";
  }
}

// `auto` times the CPU and the Vulkan backend on each object's first steps and keeps the faster;
// meanwhile it returns the CPU's W, afterwards either's: the run follows the CPU run, and every
// object ends on one named backend.
TEST(VulkanInsertion, AutoPlacesEachObjectOnTheFasterBackendAndFollowsTheCpuRun) {
  if (cpu_only()) GTEST_SKIP() << "ISONEEDLE_CPU_ONLY=1: no Vulkan device expected";
  setenv("ISONEEDLE_VK_VALIDATION", "1", 1);
  const auto dir = test::scratch_dir("vulkan_auto");
  const Scenario scenario = closed_loop_block(dir);
  BackendSet automatic("auto"), cpu("cpu");
  InsertionSimulation placed(scenario, automatic.factory()), on_cpu(scenario, cpu.factory());
  double worst = 0;
  while (on_cpu.time() < scenario.duration - 1e-9) {
    const StepReport& a = placed.step();
    const StepReport& c = on_cpu.step();
    worst = std::max(worst, (a.tip - c.tip).norm());
    ASSERT_EQ(a.constraint_count, c.constraint_count) << "step " << c.step;
  }
  EXPECT_LE(worst, 1e-9) << "m, tip position auto vs CPU";
  const auto reports = automatic.reports();
  ASSERT_EQ(reports.size(), 2u);
  for (const BackendSet::Report& r : reports) {
    const bool decided = r.backend.rfind("cpu", 0) == 0 || r.backend.rfind("vulkan", 0) == 0;
    EXPECT_TRUE(decided) << r.object << " is still on '" << r.backend << "' after " << on_cpu.last_report().step << " steps";
    std::printf("auto placed %s on %s\n", r.object.c_str(), r.backend.c_str());
  }
  EXPECT_EQ(gpu::process_validation_error_count(), 0u);
}

}  // namespace
}  // namespace isoneedle::host
