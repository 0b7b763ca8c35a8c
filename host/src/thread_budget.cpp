#include "isoneedle/host/thread_budget.hpp"

#include <sched.h>

#include <algorithm>
#include <cstdlib>
#include <thread>

#include "isoneedle/host/blas.hpp"
#include "isoneedle/host/scenario.hpp"

namespace isoneedle::host {
namespace {

/// A positive whole number in environment variable `name`, or 0.
int environment_threads(const char* name) {
  const char* value = std::getenv(name);
  if (value == nullptr || *value == '\0') return 0;
  char* end = nullptr;
  const long n = std::strtol(value, &end, 10);
  return (*end == '\0' && n >= 1 && n <= 4096) ? static_cast<int>(n) : 0;
}

}  // namespace

int available_cpus() {
  cpu_set_t set;
  CPU_ZERO(&set);
  if (sched_getaffinity(0, sizeof(set), &set) == 0) {
    const int n = CPU_COUNT(&set);
    if (n >= 1) return n;
  }
  return std::max(1, static_cast<int>(std::thread::hardware_concurrency()));
}

ThreadBudget thread_budget(const Scenario& scenario, int cpus) {
  ThreadBudget b;
  b.cpus = std::max(1, cpus);
  // The tissues' workers of `async` and `ahead` (the skin's `ahead` worker factorizes a small
  // membrane once a step, between steps: not counted).
  const bool async = scenario.factor_update.mode != FactorUpdateMode::sync;
  b.workers = async ? static_cast<int>(scenario.tissues.size()) : 0;
  b.skin_ahead = scenario.skin && (scenario.factor_update.mode == FactorUpdateMode::ahead ||
                                   (async && b.cpus - b.workers >= 1));

  if (scenario.blas_threads > 0) {
    b.blas = scenario.blas_threads;
    b.blas_source = "scenario";
  } else {
    for (const char* name : {"OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS"})
      if (const int n = environment_threads(name); n > 0) {
        b.blas = n;
        b.blas_source = name;
        break;
      }
  }

  const int objects = 1 + static_cast<int>(scenario.tissues.size()) + (scenario.skin ? 1 : 0);
  const int left = std::max(1, b.cpus - b.workers);
  if (scenario.free_motion_threads > 0) b.free_motion = scenario.free_motion_threads;
  else b.free_motion = left >= 4 ? std::min(objects, 3) : 1;
  b.free_motion = std::min(b.free_motion, objects);

  if (scenario.assembly_threads > 0) b.assembly = scenario.assembly_threads;
  else if (async) b.assembly = std::clamp(left - (b.free_motion - 1), 1, 8);
  else b.assembly = 1;
  return b;
}

int apply_blas_threads(const ThreadBudget& budget) {
  if (budget.blas_source != "automatic" && budget.blas_source != "scenario") return -1;  // the environment's
  if (blas_threads() == budget.blas) return -1;
  return set_blas_threads(budget.blas);
}

}  // namespace isoneedle::host
