// Reproducibility (docs/api.md "Results and reproducibility"): for a fixed configuration —
// free_motion_threads, assembly_threads, OpenBLAS's thread count, factor_update sync or async with
// a fixed lag >= 0 — two runs of a scenario give bit-identical results. free_motion_threads is
// documented as not changing the result at all, so 1 and 2 threads are also compared.
//
// Each run is a fresh InsertionSimulation of the closed-loop block scenario (iso controller, the
// needle punctures the gel and is steered); a run's trace is the needle and gel positions after
// every step, compared bit for bit (memcmp: -0.0 vs 0.0 and NaN payloads count as differences).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <string>
#include <vector>

#include "isoneedle/host/blas.hpp"
#include "isoneedle/host/insertion_simulation.hpp"
#include "support/insertion_scenarios.hpp"

namespace isoneedle::host {
namespace {

using test::controlled_block_scenario;
using test::scratch_dir;

/// The positions of the needle and of the gel after every step, and whether the gel was punctured.
struct Trace {
  std::vector<double> values;
  bool punctured = false;
};

Trace run(const Scenario& scenario) {
  InsertionSimulation sim(scenario);
  Trace trace;
  const int steps = static_cast<int>(std::lround(scenario.duration / scenario.integration.time_step));
  for (int k = 0; k < steps; ++k) {
    sim.step();
    for (const Positions* p : {&sim.needle().state().positions, &sim.tissue(0).state().positions})
      trace.values.insert(trace.values.end(), p->data(), p->data() + p->size());
  }
  trace.punctured = sim.tissue_punctured(0);
  return trace;
}

bool bit_identical(const Trace& a, const Trace& b) {
  return a.values.size() == b.values.size() &&
         std::memcmp(a.values.data(), b.values.data(), a.values.size() * sizeof(double)) == 0;
}

double max_difference(const Trace& a, const Trace& b) {
  if (a.values.size() != b.values.size()) return HUGE_VAL;
  double worst = 0.0;
  for (std::size_t i = 0; i < a.values.size(); ++i) worst = std::max(worst, std::abs(a.values[i] - b.values[i]));
  return worst;
}

/// The closed-loop block scenario, 1.6 s (80 steps: contact, puncture, steering in the gel).
Scenario scenario(const std::string& name) {
  Scenario s = controlled_block_scenario(scratch_dir("determinism_" + name), ControlMethod::iso);
  s.duration = 1.6;
  s.free_motion_threads = 1;
  s.assembly_threads = 1;
  return s;
}

/// Runs `s` twice and expects bit-identical traces; returns the first.
Trace expect_reproducible(const Scenario& s, const std::string& what) {
  const Trace a = run(s);
  const Trace b = run(s);
  EXPECT_TRUE(a.punctured) << what << ": the needle never entered the gel: the coupled steps were not compared";
  EXPECT_TRUE(bit_identical(a, b)) << what << ": two runs differ, by up to " << max_difference(a, b) << " m";
  return a;
}

/// Sets OpenBLAS's thread count for the scope (process-wide) and restores it.
class ScopedBlasThreads {
public:
  explicit ScopedBlasThreads(int threads) : m_previous(set_blas_threads(threads)) {}
  ~ScopedBlasThreads() {
    if (m_previous > 0) set_blas_threads(m_previous);
  }
  ScopedBlasThreads(const ScopedBlasThreads&) = delete;
  ScopedBlasThreads& operator=(const ScopedBlasThreads&) = delete;
  bool available() const { return m_previous > 0; }

private:
  int m_previous;
};

// OpenBLAS at 1 and at 2 threads, with the supernodal factorization (LLᵀ through BLAS) for every
// object so that the BLAS kernels are on the path. Not compared across thread counts: OpenBLAS's
// split of a kernel may change the order of its sums (the difference is recorded).
TEST(Determinism, FixedOpenBlasThreadCountIsBitIdentical) {
  Scenario s = scenario("blas");
  s.factorization = FactorKind::supernodal_llt;
  std::vector<Trace> first;
  for (int threads : {1, 2}) {
    const ScopedBlasThreads blas(threads);
    if (!blas.available()) GTEST_SKIP() << "the BLAS in this process is " << blas_vendor() << ", not OpenBLAS: no thread count to fix";
    ASSERT_EQ(blas_threads(), threads);
    first.push_back(expect_reproducible(s, "OpenBLAS at " + std::to_string(threads) + " thread(s)"));
  }
  char difference[32];
  std::snprintf(difference, sizeof difference, "%.3g", max_difference(first[0], first[1]));
  RecordProperty("openblas_1_vs_2_max_difference_m", difference);
}

// free_motion_threads 1 and 2: bit-identical within each count, and across them (the objects' free
// motions share nothing; docs/scenario.md: "Results are bit-identical for every value").
TEST(Determinism, FreeMotionThreadsAreBitIdenticalWithinAndAcrossCounts) {
  const ScopedBlasThreads blas(1);
  Scenario s = scenario("free_motion_threads");
  s.free_motion_threads = 1;
  const Trace one = expect_reproducible(s, "free_motion_threads 1");
  s.free_motion_threads = 2;
  const Trace two = expect_reproducible(s, "free_motion_threads 2");
  EXPECT_LE(max_difference(one, two), 1e-12);
  EXPECT_TRUE(bit_identical(one, two)) << "free_motion_threads 1 and 2 differ, by up to " << max_difference(one, two) << " m";
}

// assembly_threads at a fixed count (2) and factor_update async with a fixed lag (0, 1): each is
// reproducible bit for bit (docs/factorization.md "Parallel assembly", "Asynchronous factor update").
TEST(Determinism, FixedAssemblyThreadsAndFixedAsyncLagAreBitIdentical) {
  const ScopedBlasThreads blas(1);
  Scenario s = scenario("assembly_threads");
  s.assembly_threads = 2;
  expect_reproducible(s, "assembly_threads 2");
  for (int lag : {0, 1}) {
    Scenario a = scenario("async_lag" + std::to_string(lag));
    a.factor_update = {.mode = FactorUpdateMode::async, .lag = lag};
    expect_reproducible(a, "factor_update async, lag " + std::to_string(lag));
  }
}

}  // namespace
}  // namespace isoneedle::host
