#pragma once
// A fixed team of threads for the independent per-object work of a step (the free motion of the
// needle, the tissues and the skin: paper Algorithm 1 line 1, one factorization per object).
// Private to the host library.
#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <exception>
#include <memory>
#include <mutex>
#include <thread>
#include <vector>

#include "fork_guard.hpp"
#include "isoneedle/core/task_runner.hpp"

namespace isoneedle::host {

/// `threads()` threads in all: the caller of run() and threads() − 1 workers started by the
/// constructor, which sleep between runs. run(count, task) calls task(i) once for every i in
/// [0, count), each i claimed by whichever thread is free next in increasing order, and returns
/// when all have returned. A dispatch allocates nothing (a function pointer and a context), so a
/// real-time step stays allocation-free. If tasks throw, every task still runs and run() rethrows
/// the exception of the lowest index, on the caller's thread. run() is not reentrant and must be
/// called from one thread at a time. In a process forked after the pool was made, run() throws
/// ContractViolation and the destructor leaves the (absent) workers alone.
class WorkerPool final : public TaskRunner {
public:
  /// threads ≥ 1 (1: run() calls the tasks in order on the caller's thread, no worker).
  explicit WorkerPool(int threads);
  ~WorkerPool();
  WorkerPool(const WorkerPool&) = delete;
  WorkerPool& operator=(const WorkerPool&) = delete;

  int threads() const override { return static_cast<int>(m_workers.size()) + 1; }
  /// TaskRunner: as run(count, task) (e.g. the element-parallel assembly of one object).
  void run(int count, void (*task)(void*, int), void* context) override { run_tasks(count, task, context); }

  template <class Task>
  void run(int count, Task& task) {
    run_tasks(count, [](void* context, int i) { (*static_cast<Task*>(context))(i); }, &task);
  }

private:
  void run_tasks(int count, void (*task)(void*, int), void* context);
  void drain();
  void work();

  detail::ForkGuard m_fork;
  std::vector<std::thread> m_workers;
  std::mutex m_mutex;
  // On the heap so that a forked child can leave them undestroyed: the parent's workers wait on
  // them, and destroying a condition variable waits for its waiters (forever, in the child).
  struct Signals {
    std::condition_variable wake, done;
  };
  std::unique_ptr<Signals> m_signals = std::make_unique<Signals>();
  std::condition_variable& m_wake = m_signals->wake;
  std::condition_variable& m_done = m_signals->done;
  std::uint64_t m_generation = 0;  // incremented by every run(); workers wake on a change
  bool m_stop = false;
  int m_running = 0;  // workers not yet finished with the current run
  void (*m_task)(void*, int) = nullptr;
  void* m_context = nullptr;
  int m_count = 0;
  std::atomic<int> m_next{0};
  std::exception_ptr m_error;
  int m_error_index = 0;
};

}  // namespace isoneedle::host
