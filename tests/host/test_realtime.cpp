// Real-time hygiene of the step (issue #8): heap allocations per control period after warm-up.
//
// This executable replaces the process's allocator entry points with counting versions:
//  - malloc/calloc/realloc/free/posix_memalign/aligned_alloc/memalign (interposed; forwarded to
//    glibc's __libc_* functions) — counts every heap allocation, including Eigen's (Eigen calls
//    std::malloc directly, not operator new);
//  - the global operator new/delete (all forms) — counts C++ allocations (std::vector, std::string,
//    std::function, make_unique, …);
//  - SuiteSparse_config.{malloc,calloc,realloc}_func — counts CHOLMOD's own allocations. The
//    library's SuiteSparse memory pool (suitesparse_memory_pool.hpp), installed by the first
//    CholmodFactorization, keeps these hooks as its upstream: they then count the pool's misses,
//    i.e. CHOLMOD's real heap allocations.
// A step's count in each class is reported. ISONEEDLE_ALLOC_TRACE=1 prints a backtrace of every
// allocation made in a counted step (resolve the "exe(+0x…)" frames with `addr2line -f -C -e exe`).
#include <dlfcn.h>
#include <gtest/gtest.h>

#include <SuiteSparse_config.h>
#include <execinfo.h>

#include <Eigen/QR>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <new>
#include <numeric>
#include <vector>

#include "isoneedle/host/control_loop.hpp"
#include "isoneedle/host/insertion_simulation.hpp"
#include "isoneedle/host/suitesparse_memory_pool.hpp"
#include "support/insertion_scenarios.hpp"
#include "support/seeded.hpp"

extern "C" {
void* __libc_malloc(std::size_t);
void* __libc_calloc(std::size_t, std::size_t);
void* __libc_realloc(void*, std::size_t);
void* __libc_memalign(std::size_t, std::size_t);
void __libc_free(void*);
}

namespace {

struct Counters {
  std::atomic<bool> on{false};
  std::atomic<long> heap{0};         // every malloc-family allocation (incl. the two below)
  std::atomic<long> cxx{0};          // operator new
  std::atomic<long> suitesparse{0};  // SuiteSparse_config malloc/calloc/realloc
  bool trace = false;
};
Counters g_count;
thread_local bool t_in_trace = false;

void note_heap() {
  if (!g_count.on.load(std::memory_order_relaxed)) return;
  g_count.heap.fetch_add(1, std::memory_order_relaxed);
  if (g_count.trace && !t_in_trace) {
    t_in_trace = true;
    void* frames[24];
    const int n = backtrace(frames, 24);
    static const char line[] = "---- allocation in a counted step:\n";
    fputs(line, stderr);
    backtrace_symbols_fd(frames, n, 2);  // writes to fd 2 without allocating
    t_in_trace = false;
  }
}

void* counted_new(std::size_t n) {
  if (g_count.on.load(std::memory_order_relaxed)) g_count.cxx.fetch_add(1, std::memory_order_relaxed);
  void* p = std::malloc(n ? n : 1);
  if (!p) throw std::bad_alloc();
  return p;
}
void* counted_new_aligned(std::size_t n, std::align_val_t a) {
  if (g_count.on.load(std::memory_order_relaxed)) g_count.cxx.fetch_add(1, std::memory_order_relaxed);
  void* p = nullptr;
  if (posix_memalign(&p, std::max(static_cast<std::size_t>(a), sizeof(void*)), n ? n : 1) != 0) throw std::bad_alloc();
  return p;
}

void* ss_malloc(std::size_t n) {
  if (g_count.on.load(std::memory_order_relaxed)) g_count.suitesparse.fetch_add(1, std::memory_order_relaxed);
  return std::malloc(n);
}
void* ss_calloc(std::size_t n, std::size_t size) {
  if (g_count.on.load(std::memory_order_relaxed)) g_count.suitesparse.fetch_add(1, std::memory_order_relaxed);
  return std::calloc(n, size);
}
void* ss_realloc(void* p, std::size_t n) {
  if (g_count.on.load(std::memory_order_relaxed)) g_count.suitesparse.fetch_add(1, std::memory_order_relaxed);
  return std::realloc(p, n);
}
void ss_free(void* p) { std::free(p); }

/// Installs the SuiteSparse hooks before any test runs (CHOLMOD reads the pointers on each call).
const bool g_hooks_installed = [] {
  SuiteSparse_config.malloc_func = ss_malloc;
  SuiteSparse_config.calloc_func = ss_calloc;
  SuiteSparse_config.realloc_func = ss_realloc;
  SuiteSparse_config.free_func = ss_free;
  const char* trace = std::getenv("ISONEEDLE_ALLOC_TRACE");
  g_count.trace = trace && trace[0] == '1';
  return true;
}();

}  // namespace

// ---- interposed C allocator ------------------------------------------------------------------------
extern "C" {
void* malloc(std::size_t n) {
  note_heap();
  return __libc_malloc(n);
}
void* calloc(std::size_t n, std::size_t size) {
  note_heap();
  return __libc_calloc(n, size);
}
void* realloc(void* p, std::size_t n) {
  note_heap();
  return __libc_realloc(p, n);
}
void free(void* p) { __libc_free(p); }
int posix_memalign(void** out, std::size_t alignment, std::size_t n) {
  note_heap();
  void* p = __libc_memalign(alignment, n);
  if (!p) return 12;  // ENOMEM
  *out = p;
  return 0;
}
void* aligned_alloc(std::size_t alignment, std::size_t n) {
  note_heap();
  return __libc_memalign(alignment, n);
}
void* memalign(std::size_t alignment, std::size_t n) {
  note_heap();
  return __libc_memalign(alignment, n);
}
}

// ---- replaced global operator new/delete -------------------------------------------------------------
void* operator new(std::size_t n) { return counted_new(n); }
void* operator new[](std::size_t n) { return counted_new(n); }
void* operator new(std::size_t n, const std::nothrow_t&) noexcept {
  try {
    return counted_new(n);
  } catch (...) {
    return nullptr;
  }
}
void* operator new[](std::size_t n, const std::nothrow_t&) noexcept {
  try {
    return counted_new(n);
  } catch (...) {
    return nullptr;
  }
}
void* operator new(std::size_t n, std::align_val_t a) { return counted_new_aligned(n, a); }
void* operator new[](std::size_t n, std::align_val_t a) { return counted_new_aligned(n, a); }
void operator delete(void* p) noexcept { std::free(p); }
void operator delete[](void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }
void operator delete[](void* p, std::size_t) noexcept { std::free(p); }
void operator delete(void* p, std::align_val_t) noexcept { std::free(p); }
void operator delete[](void* p, std::align_val_t) noexcept { std::free(p); }
void operator delete(void* p, std::size_t, std::align_val_t) noexcept { std::free(p); }
void operator delete[](void* p, std::size_t, std::align_val_t) noexcept { std::free(p); }

namespace isoneedle::host {
namespace {

struct StepCount {
  long heap = 0, cxx = 0, suitesparse = 0;
};

template <class F>
StepCount count_allocations(F&& f) {
  g_count.heap = 0;
  g_count.cxx = 0;
  g_count.suitesparse = 0;
  g_count.on = true;
  f();
  g_count.on = false;
  return {g_count.heap.load(), g_count.cxx.load(), g_count.suitesparse.load()};
}

/// The block scenario under inverse control (iso) with a static target carried by the gel: small
/// (729 tissue nodes, 14 needle nodes), punctured after a few steps. `factorization`: the CHOLMOD
/// factor of every object (simplicial: the allocation-free configuration).
Scenario closed_loop_scenario(const std::string& name, FactorKind factorization = FactorKind::simplicial_ldlt) {
  Scenario s = test::block_scenario(test::scratch_dir(name));
  s.control.method = ControlMethod::iso;
  s.trajectory->points = {Vec3(0, 0, 0), Vec3(0.6e-3, 0, -0.012)};
  s.trajectory->target_speed = 0;
  s.trajectory->target_tissue = "gel";
  s.factorization = factorization;
  s.free_motion_threads = 1;  // one thread: see FreeMotionThreadsAddNoAllocation for two
  return s;
}

void print_counts(const char* what, const std::vector<StepCount>& counts) {
  long heap = 0, cxx = 0, ss = 0, heap_max = 0;
  for (const auto& c : counts) {
    heap += c.heap;
    cxx += c.cxx;
    ss += c.suitesparse;
    heap_max = std::max(heap_max, c.heap);
  }
  const double n = static_cast<double>(counts.size());
  std::printf("%s: per step (mean over %zu steps) heap %.1f (max %ld), of which operator new %.1f, SuiteSparse %.1f\n",
              what, counts.size(), heap / n, heap_max, cxx / n, ss / n);
}

TEST(Realtime, CountersSeeEveryAllocatorThisTestHooks) {
  // The counters must work, or the zero-allocation assertions below would pass vacuously.
  trim_suitesparse_memory_pool();  // an installed pool must not serve the probe below from its cache
  const StepCount c = count_allocations([] {
    auto* v = new std::vector<double>(100);  // operator new x2 (vector object and its buffer)
    Eigen::VectorXd x(1000);                 // Eigen: std::malloc
    x.setOnes();
    EXPECT_EQ(x.sum(), 1000.0);
    void* p = SuiteSparse_malloc(10, 8);     // SuiteSparse_config.malloc_func (or the pool's upstream)
    SuiteSparse_free(p);
    delete v;
  });
  EXPECT_EQ(c.cxx, 2);
  EXPECT_EQ(c.suitesparse, 1);
  EXPECT_GE(c.heap, 4);  // 2 operator new + Eigen + SuiteSparse, all through malloc
}

TEST(Realtime, SuiteSparsePoolServesRepeatedRequestsFromItsCache) {
  CholmodFactorization installs_the_pool;  // the constructor installs it (idempotent)
  ASSERT_TRUE(suitesparse_memory_pool_statistics().installed);
  // A first request of each size may miss; once freed, the same sizes are served from the cache.
  const std::vector<std::size_t> sizes{1, 24, 100, 4096, 70000, 1 << 20};
  for (std::size_t n : sizes) SuiteSparse_free(SuiteSparse_malloc(n, 8));
  const SuiteSparsePoolStatistics before = suitesparse_memory_pool_statistics();
  const StepCount c = count_allocations([&] {
    std::vector<void*> blocks;  // (its own buffer: one operator new, counted below)
    blocks.reserve(sizes.size());
    for (std::size_t n : sizes) blocks.push_back(SuiteSparse_calloc(n, 8));
    for (std::size_t k = 0; k < sizes.size(); ++k) {
      const auto* bytes = static_cast<const unsigned char*>(blocks[k]);
      EXPECT_TRUE(std::all_of(bytes, bytes + 8 * sizes[k], [](unsigned char b) { return b == 0; }))
          << "calloc from the cache must zero the block";
    }
    int ok = 0;
    blocks[0] = SuiteSparse_realloc(3, 1, 8, blocks[0], &ok);  // 24 bytes fit the 32-byte class: kept
    EXPECT_EQ(ok, 1);
    for (void* p : blocks) SuiteSparse_free(p);
  });
  EXPECT_EQ(c.suitesparse, 0) << "every request was a repeat: none may reach the heap";
  EXPECT_EQ(c.heap, 1);  // only the std::vector of pointers above
  const SuiteSparsePoolStatistics after = suitesparse_memory_pool_statistics();
  EXPECT_EQ(after.hits - before.hits, sizes.size());
  EXPECT_EQ(after.misses, before.misses);
  EXPECT_EQ(after.live_blocks, before.live_blocks);
  // A block from before the pool (no header) is released by the upstream allocator.
  void* foreign = std::malloc(64);
  SuiteSparse_config.free_func(foreign);
  EXPECT_GT(trim_suitesparse_memory_pool(), 0u);
  EXPECT_EQ(suitesparse_memory_pool_statistics().cached_blocks, 0u);
}

/// Steps of `step` after a warm-up, split into steady steps (the same constraint row count as the
/// step before: the sizes of W, λ, W_O and every workspace are unchanged) and the others.
template <class Step, class Rows>
std::vector<StepCount> steady_step_counts(Step&& step, Rows&& rows, int warm_up, int steps) {
  for (int k = 0; k < warm_up; ++k) step();
  std::vector<StepCount> counts;
  for (int k = 0; k < steps; ++k) {
    const Index rows_before = rows();
    const StepCount c = count_allocations([&] { step(); });
    if (rows() != rows_before) continue;  // a new coupling point: new rows, new sizes (may allocate)
    counts.push_back(c);
  }
  return counts;
}

TEST(Realtime, WorkspaceDampedStepMatchesEigensSolve) {
  // The allocation-free overload applies Qᵀ reflector by reflector: the same ΔX up to rounding,
  // for full-rank J (α > 0) and for a rank-deficient J with α = 0 (the Z* branch).
  SEEDED_RNG(rng);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  InverseStepWorkspace ws;
  for (int trial = 0; trial < 20; ++trial) {
    const Index m = 1 + trial % 8;
    MatrixX J(m, 6);
    VectorX e(m);
    for (Index i = 0; i < m; ++i) {
      e[i] = u(rng);
      for (int j = 0; j < 6; ++j) J(i, j) = u(rng);
    }
    InverseParameters p;
    p.damping = trial % 2 ? 1e-3 : 0.0;
    if (trial % 3 == 0) p.objective_weights = VectorX::Constant(m, 2.0);
    // Reference: Eigen's complete orthogonal decomposition solve of the stacked system, directly.
    const VectorX we = p.objective_weights.size() ? p.objective_weights : VectorX::Ones(m);
    MatrixX A = MatrixX::Zero(m + 6, 6);
    A.topRows(m) = we.asDiagonal() * J * p.command_weights.cwiseInverse().asDiagonal();
    A.bottomRows(6).diagonal().setConstant(std::sqrt(p.damping));
    VectorX rhs = VectorX::Zero(m + 6);
    rhs.head(m) = -(we.asDiagonal() * e);
    const Vec6 reference = Vec6(Eigen::CompleteOrthogonalDecomposition<MatrixX>(A).solve(rhs)).cwiseQuotient(p.command_weights);
    const Vec6 pooled = damped_least_squares_step(J, e, p, ws);
    EXPECT_LE((pooled - reference).norm(), 1e-12 * (1.0 + reference.norm())) << "trial " << trial << ", m = " << m;
  }
  // Reused at a constant size, it does not allocate.
  const MatrixX J = MatrixX::Identity(4, 6);
  const VectorX e = VectorX::Ones(4);
  InverseParameters p;
  p.damping = 1e-3;
  p.objective_weights = VectorX::Ones(4);
  damped_least_squares_step(J, e, p, ws);
  const StepCount c = count_allocations([&] { EXPECT_TRUE(damped_least_squares_step(J, e, p, ws).allFinite()); });
  EXPECT_EQ(c.heap, 0);
}

// After a warm-up (puncture, first coupling points), a closed-loop step (iso, CPU backend,
// simplicial factors) with the same constraint row count as the step before makes NO heap
// allocation of any kind: not in our code (workspaces sized once, reused), not in CHOLMOD (its
// temporaries come from the SuiteSparse pool's cache), not in OpenMP (the simplicial factor does
// not enter CHOLMOD's parallel supernodal kernels). Steps whose row count changes (a coupling point
// added or dropped, a puncture) resize W, λ, W_O and the solver's matrices and may allocate; so
// may a step with an event (its StepReport::events string) or with record_system.
TEST(Realtime, ClosedLoopStepMakesNoAllocationAfterWarmUp) {
  InsertionSimulation sim(closed_loop_scenario("realtime_step"));
  const auto counts = steady_step_counts([&] { sim.step(); }, [&] { return sim.last_report().constraint_count; }, 40, 12);
  ASSERT_GE(counts.size(), 5u) << "the row count changed on most steps: not a steady state";
  ASSERT_GT(sim.last_report().constraint_count, 0) << "no constraint rows: the loop was not exercised";
  ASSERT_GT(sim.last_report().objective_jacobian.size(), 0) << "the inverse loop did not run";
  print_counts("InsertionSimulation::step (simplicial)", counts);
  for (const auto& c : counts) {
    EXPECT_EQ(c.heap, 0) << "run with ISONEEDLE_ALLOC_TRACE=1 for a backtrace of each allocation";
    EXPECT_EQ(c.cxx, 0);
    EXPECT_EQ(c.suitesparse, 0) << "CHOLMOD: the pool should serve every temporary once warm";
  }
}

TEST(Realtime, ControlLoopUpdateMakesNoAllocationAfterWarmUp) {
  ControlLoopOptions options;
  options.method = ControlMethod::iso;
  ControlLoop loop(closed_loop_scenario("realtime_update"), options);
  const double h = loop.simulation().scenario().integration.time_step;
  double t = 0;
  auto update = [&] {
    Measurement m;
    m.time = (t += h);
    m.end_effector = loop.last_output().command;  // the robot reached the pose it was commanded
    m.target = loop.simulation().scenario().trajectory->points.back();  // a tracked, static target
    loop.update(m);
  };
  const auto counts = steady_step_counts(update, [&] { return loop.last_report().constraint_count; }, 40, 12);
  ASSERT_GE(counts.size(), 5u);
  print_counts("ControlLoop::update (simplicial)", counts);
  for (const auto& c : counts) {
    EXPECT_EQ(c.heap, 0) << "the facade must add no allocation to the step's";
    EXPECT_EQ(c.suitesparse, 0);
  }
  // The timing statistics are read without allocating.
  const StepCount stats = count_allocations([&] { EXPECT_GT(loop.timing().steps, 0u); });
  EXPECT_EQ(stats.heap, 0);
}

// Supernodal factors (CHOLMOD's choice for the tissue with "auto"): with CHOLMOD's OpenMP regions
// inline (the default, CholmodOptions::openmp = false) the step is allocation-free as well, with a
// single-threaded BLAS: OpenBLAS's threaded dgemm allocates per call (ctest sets
// OPENBLAS_NUM_THREADS=1; set here too for a direct run of this binary).
TEST(Realtime, SupernodalStepMakesNoAllocationAfterWarmUp) {
  using SetThreads = void (*)(int);
  if (auto set = reinterpret_cast<SetThreads>(dlsym(RTLD_DEFAULT, "openblas_set_num_threads"))) set(1);
  InsertionSimulation sim(closed_loop_scenario("realtime_supernodal", FactorKind::supernodal_llt));
  const auto counts = steady_step_counts([&] { sim.step(); }, [&] { return sim.last_report().constraint_count; }, 40, 6);
  ASSERT_FALSE(counts.empty());
  ASSERT_TRUE(cholmod_factorization(sim.tissue(0)).is_supernodal());
  EXPECT_GT(cholmod_factorization(sim.tissue(0)).inlined_parallel_regions(), 0);
  print_counts("InsertionSimulation::step (supernodal)", counts);
  for (const auto& c : counts) {
    EXPECT_EQ(c.heap, 0) << "run with ISONEEDLE_ALLOC_TRACE=1 for a backtrace of each allocation";
    EXPECT_EQ(c.suitesparse, 0);
  }
}

// The free motions of the needle and the gel on two threads (WorkerPool): the dispatch adds no
// allocation, and nothing but CHOLMOD's temporaries may allocate. Those come from the SuiteSparse
// pool, whose cache holds the peak of the blocks live at once; with two factorizations running
// concurrently that peak depends on how they interleave, so a step that overlaps them more than
// any step before may still miss the cache (counted and reported, not asserted).
TEST(Realtime, FreeMotionThreadsAddNoAllocation) {
  using SetThreads = void (*)(int);
  if (auto set = reinterpret_cast<SetThreads>(dlsym(RTLD_DEFAULT, "openblas_set_num_threads"))) set(1);
  for (FactorKind kind : {FactorKind::simplicial_ldlt, FactorKind::supernodal_llt}) {
    Scenario scenario = closed_loop_scenario("realtime_threads", kind);
    scenario.free_motion_threads = 2;
    InsertionSimulation sim(scenario);
    const auto counts = steady_step_counts([&] { sim.step(); }, [&] { return sim.last_report().constraint_count; }, 40, 6);
    ASSERT_FALSE(counts.empty());
    print_counts(kind == FactorKind::supernodal_llt ? "InsertionSimulation::step (supernodal, 2 threads)"
                                                    : "InsertionSimulation::step (simplicial, 2 threads)",
                 counts);
    for (const auto& c : counts) {
      EXPECT_EQ(c.cxx, 0) << "run with ISONEEDLE_ALLOC_TRACE=1 for a backtrace of each allocation";
      EXPECT_EQ(c.heap - c.suitesparse, 0) << "an allocation outside CHOLMOD's temporaries";
    }
  }
}

// The asynchronous factor update (docs/factorization.md "Asynchronous factor update"): the step's
// CG, the hand-over of the factor and the worker's factorization and factor view add no
// allocation; nor does `ahead`'s hand-over of the state a step ended at. The worker's CHOLMOD
// temporaries come from the SuiteSparse pool while the step's own factorization of the needle
// runs: as with two free-motion threads, how the two interleave sets the pool's peak, so a cache
// miss is counted and reported, not asserted.
TEST(Realtime, AsyncFactorUpdateAddsNoAllocation) {
  using SetThreads = void (*)(int);
  if (auto set = reinterpret_cast<SetThreads>(dlsym(RTLD_DEFAULT, "openblas_set_num_threads"))) set(1);
  struct Case {
    FactorUpdateOptions update;
    const char* name;
  };
  for (const Case& k : {Case{{.mode = FactorUpdateMode::async, .lag = 1}, "InsertionSimulation::step (async, lag 1)"},
                        Case{{.mode = FactorUpdateMode::async, .lag = -1}, "InsertionSimulation::step (async, latest factor)"},
                        Case{{.mode = FactorUpdateMode::ahead}, "InsertionSimulation::step (ahead)"}}) {
    Scenario scenario = closed_loop_scenario("realtime_async", FactorKind::supernodal_llt);
    scenario.factor_update = k.update;
    InsertionSimulation sim(scenario);
    int stale = 0, made_in_step = 0;
    const auto counts = steady_step_counts(
        [&] {
          sim.step();
          stale += sim.last_report().factor_age > 0;
          made_in_step += sim.last_report().factor_degraded;
        },
        [&] { return sim.last_report().constraint_count; }, 40, 8);
    ASSERT_FALSE(counts.empty());
    if (k.update.mode == FactorUpdateMode::async) {
      EXPECT_GT(stale, 0) << "no step used a stale factor: the CG path was not exercised";
    } else {
      EXPECT_EQ(stale, 0);
      EXPECT_EQ(made_in_step, 1) << "a step after the first did not take the worker's factor";
    }
    print_counts(k.name, counts);
    for (const auto& c : counts) {
      EXPECT_EQ(c.cxx, 0) << k.name << ": run with ISONEEDLE_ALLOC_TRACE=1 for a backtrace of each allocation";
      EXPECT_EQ(c.heap - c.suitesparse, 0) << k.name << ": an allocation outside CHOLMOD's temporaries";
    }
  }
}

// Reported, not asserted: with "factorization_openmp": true, libgomp allocates a thread team for
// every parallel region of cholmod_super_numeric (~1000 allocations per step on this block).
TEST(Realtime, OpenMPTeamsStepAllocationsAreReported) {
  Scenario scenario = closed_loop_scenario("realtime_openmp", FactorKind::supernodal_llt);
  scenario.factorization_openmp = true;
  InsertionSimulation sim(scenario);
  const auto counts = steady_step_counts([&] { sim.step(); }, [&] { return sim.last_report().constraint_count; }, 40, 6);
  ASSERT_FALSE(counts.empty());
  EXPECT_EQ(cholmod_factorization(sim.tissue(0)).inlined_parallel_regions(), 0);
  print_counts("InsertionSimulation::step (supernodal, OpenMP teams)", counts);
  for (const auto& c : counts) EXPECT_EQ(c.suitesparse, 0) << "the pool serves CHOLMOD's own temporaries either way";
}

}  // namespace
}  // namespace isoneedle::host
