// The thread budget (host/thread_budget.hpp, docs/threads.md): automatic thread counts that never
// exceed the CPUs, explicit ones kept, the user's OPENBLAS_NUM_THREADS kept, and a simulation that
// applies its BLAS team.
#include <gtest/gtest.h>

#include <sched.h>

#include <algorithm>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <optional>
#include <string>
#include <vector>

#include "isoneedle/host/blas.hpp"
#include "isoneedle/host/insertion_simulation.hpp"
#include "isoneedle/host/thread_budget.hpp"
#include "support/insertion_scenarios.hpp"

namespace isoneedle::host {
namespace {

/// Unsets the BLAS thread variables for the test's scope (ctest sets OPENBLAS_NUM_THREADS=1).
class NoBlasEnvironment {
public:
  NoBlasEnvironment() {
    for (const char* name : k_names) {
      const char* v = std::getenv(name);
      m_saved.push_back(v ? std::optional<std::string>(v) : std::nullopt);
      unsetenv(name);
    }
  }
  ~NoBlasEnvironment() {
    for (std::size_t i = 0; i < m_saved.size(); ++i)
      if (m_saved[i]) setenv(k_names[i], m_saved[i]->c_str(), 1);
  }

private:
  static constexpr const char* k_names[] = {"OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS"};
  std::vector<std::optional<std::string>> m_saved;
};

/// Threads a budget may keep busy at once: the stepping thread and its pools, the workers.
int busy_threads(const ThreadBudget& b) { return b.free_motion + (b.assembly - 1) + b.workers; }

Scenario scenario_with(FactorUpdateMode mode, bool skin) {
  // Each test its own folder: ctest runs them in parallel processes.
  const std::string name = ::testing::UnitTest::GetInstance()->current_test_info()->name();
  Scenario s = test::block_scenario(test::scratch_dir("thread_budget_" + name));
  s.factor_update.mode = mode;
  if (skin) s.skin.emplace();  // the budget reads only whether there is one
  else s.skin.reset();
  return s;
}

TEST(ThreadBudget, AutomaticCountsNeverExceedTheCpus) {
  NoBlasEnvironment clean;
  for (FactorUpdateMode mode : {FactorUpdateMode::sync, FactorUpdateMode::async, FactorUpdateMode::ahead})
    for (int cpus : {1, 2, 3, 4, 8, 16, 64}) {
      const ThreadBudget b = thread_budget(scenario_with(mode, false), cpus);
      EXPECT_EQ(b.blas, 1) << cpus;
      EXPECT_EQ(b.blas_source, "automatic");
      EXPECT_GE(b.free_motion, 1);
      EXPECT_GE(b.assembly, 1);
      EXPECT_LE(busy_threads(b), std::max(cpus, 1 + b.workers)) << to_string(mode) << " on " << cpus << " CPUs";
    }
}

TEST(ThreadBudget, TwoCoresRunTheStepOnOneThreadAndSixteenSpreadTheAsyncForces) {
  NoBlasEnvironment clean;
  const ThreadBudget small = thread_budget(scenario_with(FactorUpdateMode::async, false), 2);
  EXPECT_EQ(small.workers, 1);
  EXPECT_EQ(small.free_motion, 1);
  EXPECT_EQ(small.assembly, 1);
  const ThreadBudget big = thread_budget(scenario_with(FactorUpdateMode::async, false), 16);
  EXPECT_EQ(big.free_motion, 2);  // needle and gel
  EXPECT_EQ(big.assembly, 8);
  const ThreadBudget big_sync = thread_budget(scenario_with(FactorUpdateMode::sync, false), 16);
  EXPECT_EQ(big_sync.workers, 0);
  EXPECT_EQ(big_sync.assembly, 1) << "sync keeps the one-thread force sums (results as before)";
}

TEST(ThreadBudget, TheSkinIsFactorizedBetweenStepsBesideTheTissuesWorkers) {
  NoBlasEnvironment clean;
  EXPECT_FALSE(thread_budget(scenario_with(FactorUpdateMode::sync, true), 16).skin_ahead) << "sync stays as it is";
  EXPECT_FALSE(thread_budget(scenario_with(FactorUpdateMode::async, true), 1).skin_ahead)
      << "1 CPU: the gel's worker already shares it with the stepping thread";
  EXPECT_TRUE(thread_budget(scenario_with(FactorUpdateMode::async, true), 2).skin_ahead);
  EXPECT_TRUE(thread_budget(scenario_with(FactorUpdateMode::ahead, true), 2).skin_ahead) << "ahead: every object";
  EXPECT_FALSE(thread_budget(scenario_with(FactorUpdateMode::ahead, false), 16).skin_ahead) << "no skin";
}

TEST(ThreadBudget, ExplicitCountsAndTheUsersEnvironmentAreKept) {
  NoBlasEnvironment clean;
  Scenario s = scenario_with(FactorUpdateMode::async, false);
  s.free_motion_threads = 5;
  s.assembly_threads = 3;
  s.blas_threads = 4;
  ThreadBudget b = thread_budget(s, 2);
  EXPECT_EQ(b.free_motion, 2) << "at most one per object";
  EXPECT_EQ(b.assembly, 3);
  EXPECT_EQ(b.blas, 4);
  EXPECT_EQ(b.blas_source, "scenario");
  s.blas_threads = 0;
  setenv("OPENBLAS_NUM_THREADS", "3", 1);
  b = thread_budget(s, 2);
  EXPECT_EQ(b.blas, 3);
  EXPECT_EQ(b.blas_source, "OPENBLAS_NUM_THREADS");
  EXPECT_EQ(apply_blas_threads(b), -1) << "the environment's team is OpenBLAS's own choice";
  setenv("OPENBLAS_NUM_THREADS", "many", 1);
  EXPECT_EQ(thread_budget(s, 2).blas_source, "automatic") << "a value that is no count is not a choice";
}

TEST(ThreadBudget, TheCpusAreThoseThisProcessMayRunOn) {
  const int cpus = available_cpus();
  EXPECT_GE(cpus, 1);
  cpu_set_t set;
  CPU_ZERO(&set);
  ASSERT_EQ(sched_getaffinity(0, sizeof(set), &set), 0);
  std::ifstream self("/proc/self/cgroup");
  const std::string text((std::istreambuf_iterator<char>(self)), std::istreambuf_iterator<char>());
  const int limit = cgroup_cpu_limit("/sys/fs/cgroup", text);
  EXPECT_EQ(cpus, limit > 0 ? std::min(limit, CPU_COUNT(&set)) : CPU_COUNT(&set));
}

/// Writes `text` to `file`, making its directories.
void write_file(const std::filesystem::path& file, const std::string& text) {
  std::filesystem::create_directories(file.parent_path());
  std::ofstream(file) << text;
}

// A cgroup's CPU bandwidth limit (a container's --cpus) caps the CPUs, the tightest on the path up
// to the root, rounded up; no limit, "max", or unreadable files give 0.
TEST(ThreadBudget, ACgroupCpuLimitCapsTheCpus) {
  const std::filesystem::path root = test::scratch_dir("cgroup_limit");
  // cgroup v2.
  const std::filesystem::path v2 = root / "v2";
  write_file(v2 / "cpu.max", "max 100000\n");
  EXPECT_EQ(cgroup_cpu_limit(v2, "0::/\n"), 0);
  write_file(v2 / "system.slice/box/cpu.max", "250000 100000\n");
  EXPECT_EQ(cgroup_cpu_limit(v2, "0::/system.slice/box\n"), 3) << "2.5 CPUs: 3 threads";
  write_file(v2 / "system.slice/cpu.max", "100000 100000\n");
  EXPECT_EQ(cgroup_cpu_limit(v2, "0::/system.slice/box\n"), 1) << "a parent's tighter limit holds";
  write_file(v2 / "cpu.max", "50000 100000\n");
  EXPECT_EQ(cgroup_cpu_limit(v2, "0::/\n"), 1) << "half a CPU: at least one";
  EXPECT_EQ(cgroup_cpu_limit(v2, "0::/elsewhere\n"), 1) << "a cgroup without its own file: the root's";
  write_file(v2 / "cpu.max", "lots 100000\n");
  EXPECT_EQ(cgroup_cpu_limit(v2, "0::/\n"), 0) << "not a number: no limit read";
  write_file(v2 / "cpu.max", std::string(1 << 20, '9'));
  EXPECT_EQ(cgroup_cpu_limit(v2, "0::/\n"), 0) << "a file without a period: no limit (read to 64 bytes)";
  // cgroup v1: the cpu controller's directory ("cpu,cpuacct" or "cpu"), quota −1 for none.
  const std::filesystem::path v1 = root / "v1";
  write_file(v1 / "cpu,cpuacct/docker/abc/cpu.cfs_quota_us", "-1\n");
  write_file(v1 / "cpu,cpuacct/docker/abc/cpu.cfs_period_us", "100000\n");
  const std::string self = "12:memory:/docker/abc\n4:cpu,cpuacct:/docker/abc\n0::/\n";
  EXPECT_EQ(cgroup_cpu_limit(v1, self), 0);
  write_file(v1 / "cpu,cpuacct/docker/abc/cpu.cfs_quota_us", "400000\n");
  EXPECT_EQ(cgroup_cpu_limit(v1, self), 4);
  EXPECT_EQ(cgroup_cpu_limit(v1, "4:cpuacct:/docker/abc\n"), 0) << "not the cpu controller";
  EXPECT_EQ(cgroup_cpu_limit(v1, "no colons here\n"), 0);
  EXPECT_EQ(cgroup_cpu_limit(root / "absent", self), 0);
}

TEST(ThreadBudget, ASimulationAppliesItsBlasTeam) {
  ASSERT_GE(blas_threads(), 1) << "the project runs on OpenBLAS (scripts/bootstrap.sh installs it)";
  NoBlasEnvironment clean;
  const int before = set_blas_threads(2);
  Scenario s = scenario_with(FactorUpdateMode::async, false);
  {
    InsertionSimulation simulation(s);
    EXPECT_EQ(simulation.threads().blas, 1);
    EXPECT_EQ(blas_threads(), 1) << "the automatic budget runs OpenBLAS on one thread";
  }
  s.blas_threads = 2;
  {
    InsertionSimulation simulation(s);
    EXPECT_EQ(blas_threads(), 2);
  }
  set_blas_threads(before > 0 ? before : 1);
}

}  // namespace
}  // namespace isoneedle::host
