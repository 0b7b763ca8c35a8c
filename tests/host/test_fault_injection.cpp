// Faults injected into a running simulation: CHOLMOD running out of memory in the middle of a run
// is a clear NumericalError naming the step, the object and CHOLMOD's status, not a crash, and the
// simulation steps on from where it was once memory is back (bit for bit the run without the fault).
// The allocation failures come from SuiteSparse's allocator hooks, which this test process sets
// before the library installs its memory pool over them (host/suitesparse_memory_pool.hpp).
#include <gtest/gtest.h>

#include <SuiteSparse_config.h>

#include <atomic>
#include <cstdio>
#include <cstddef>
#include <string>

#include "isoneedle/core/error.hpp"
#include "isoneedle/host/insertion_simulation.hpp"
#include "isoneedle/host/scenario.hpp"
#include "support/insertion_scenarios.hpp"

namespace isoneedle::host {
namespace {

using test::block_scenario;
using test::scratch_dir;

std::atomic<bool> g_out_of_memory{false};
std::atomic<long> g_refused{0};
void* (*g_malloc)(std::size_t) = nullptr;
void* (*g_realloc)(void*, std::size_t) = nullptr;

void* failing_malloc(std::size_t n) {
  if (g_out_of_memory) {
    ++g_refused;
    return nullptr;
  }
  return g_malloc(n);
}
void* failing_realloc(void* p, std::size_t n) {
  if (g_out_of_memory) {
    ++g_refused;
    return nullptr;
  }
  return g_realloc(p, n);
}

/// Installs the failing hooks once, before any CHOLMOD object of this process exists.
void install_failing_allocator() {
  if (g_malloc) return;
  g_malloc = SuiteSparse_config.malloc_func;
  g_realloc = SuiteSparse_config.realloc_func;
  SuiteSparse_config.malloc_func = failing_malloc;
  SuiteSparse_config.realloc_func = failing_realloc;
}

TEST(FaultInjection, CholmodOutOfMemoryIsAClearErrorAndTheRunGoesOnOnceMemoryIsBack) {
  install_failing_allocator();
  Scenario scenario = block_scenario(scratch_dir("fault_injection_oom"));
  scenario.free_motion_threads = 1;
  InsertionSimulation faulty(scenario), reference(scenario);
  for (int k = 0; k < 5; ++k) reference.step();
  // The first steps analyse and factorize (allocations the pool has not seen yet): refuse them.
  g_out_of_memory = true;
  try {
    faulty.step();
    g_out_of_memory = false;
    FAIL() << "a step without memory succeeded";
  } catch (const NumericalError& e) {
    g_out_of_memory = false;
    const std::string what = e.what();
    std::printf("the error: %s\n", what.c_str());
    EXPECT_NE(what.find("step 1 "), std::string::npos) << what;
    EXPECT_NE(what.find("object '"), std::string::npos) << what;
    EXPECT_NE(what.find("CHOLMOD_OUT_OF_MEMORY"), std::string::npos) << what;
  }
  EXPECT_GT(g_refused.load(), 0);
  EXPECT_EQ(faulty.step_count(), 0);
  EXPECT_EQ(faulty.time(), 0.0);
  // Memory is back: the run goes on from where it was, as if the failed step had not happened.
  for (int k = 0; k < 5; ++k) faulty.step();
  EXPECT_EQ(faulty.step_count(), 5);
  EXPECT_EQ((faulty.needle().state().positions - reference.needle().state().positions).norm(), 0.0);
  EXPECT_EQ((faulty.tissue(0).state().positions - reference.tissue(0).state().positions).norm(), 0.0);
  EXPECT_EQ(faulty.last_report().insertion_depth, reference.last_report().insertion_depth);
}

}  // namespace
}  // namespace isoneedle::host
