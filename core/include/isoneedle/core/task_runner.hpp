#pragma once
/// The one way core code runs independent tasks on several threads: an interface the runtime
/// implements (host's worker pool). Core itself starts no thread.
#include <algorithm>

#include "isoneedle/core/types.hpp"

namespace isoneedle {

/// Runs `count` independent tasks, possibly in parallel.
class TaskRunner {
public:
  virtual ~TaskRunner() = default;
  /// Threads the tasks may run on (1: in order on the caller's thread).
  virtual int threads() const = 0;
  /// Calls task(context, i) once for every i in [0, count) and returns when all have returned;
  /// must not allocate. If tasks throw, rethrows one of their exceptions on the caller's thread.
  virtual void run(int count, void (*task)(void* context, int i), void* context) = 0;

  /// run() for a callable `f(i)`, without a heap allocation.
  template <class F>
  void for_each(int count, F& f) {
    run(count, [](void* c, int i) { (*static_cast<F*>(c))(i); }, &f);
  }
};

/// Per-element work (forces, stiffness, stresses) is split into ranges of at least this many
/// elements: a smaller range costs more to hand out than it saves (measured: docs/BENCHMARKS.md).
inline constexpr Index min_elements_per_task = 1000;

/// How many contiguous ranges `elements` elements are split into on `runner` (null: 1, in order
/// on the caller's thread).
inline int element_task_count(const TaskRunner* runner, Index elements) {
  if (runner == nullptr) return 1;
  return static_cast<int>(std::max<Index>(1, std::min<Index>(runner->threads(), elements / min_elements_per_task)));
}

}  // namespace isoneedle
