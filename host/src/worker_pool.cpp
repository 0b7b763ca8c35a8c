#include "worker_pool.hpp"

#include "isoneedle/core/assert.hpp"

namespace isoneedle::host {

WorkerPool::WorkerPool(int threads) {
  ISONEEDLE_ASSERT(threads >= 1, "a worker pool needs at least one thread");
  m_workers.reserve(static_cast<std::size_t>(threads - 1));
  for (int t = 1; t < threads; ++t) m_workers.emplace_back([this] { work(); });
}

WorkerPool::~WorkerPool() {
  if (m_fork.forked()) {  // the workers stayed in the parent: nothing to wake or join here
    for (std::thread& t : m_workers) t.detach();
    (void)m_signals.release();  // see Signals
    return;
  }
  {
    std::lock_guard lock(m_mutex);
    m_stop = true;
  }
  m_wake.notify_all();
  for (std::thread& t : m_workers) t.join();
}

void WorkerPool::drain() {
  for (;;) {
    const int i = m_next.fetch_add(1, std::memory_order_relaxed);
    if (i >= m_count) return;
    try {
      m_task(m_context, i);
    } catch (...) {
      std::lock_guard lock(m_mutex);
      if (!m_error || i < m_error_index) {
        m_error = std::current_exception();
        m_error_index = i;
      }
    }
  }
}

void WorkerPool::work() {
  std::uint64_t seen = 0;
  for (;;) {
    {
      std::unique_lock lock(m_mutex);
      m_wake.wait(lock, [&] { return m_stop || m_generation != seen; });
      if (m_stop) return;
      seen = m_generation;
    }
    drain();
    bool last = false;
    {
      std::lock_guard lock(m_mutex);
      last = --m_running == 0;
    }
    if (last) m_done.notify_one();
  }
}

void WorkerPool::run_tasks(int count, void (*task)(void*, int), void* context) {
  if (count <= 0) return;
  if (!m_workers.empty()) m_fork.check("this thread pool (free motion or assembly threads)");
  {
    // The mutex orders these writes before any worker's reads (workers read them after waking).
    std::lock_guard lock(m_mutex);
    m_task = task;
    m_context = context;
    m_count = count;
    m_next.store(0, std::memory_order_relaxed);
    m_error = nullptr;
    m_running = static_cast<int>(m_workers.size());
    ++m_generation;
  }
  if (!m_workers.empty()) m_wake.notify_all();
  drain();
  std::exception_ptr error;
  {
    std::unique_lock lock(m_mutex);
    m_done.wait(lock, [&] { return m_running == 0; });
    error = std::move(m_error);
    m_error = nullptr;
  }
  if (error) std::rethrow_exception(error);
}

}  // namespace isoneedle::host
