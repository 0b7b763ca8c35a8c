// WorkerPool (host/src/worker_pool.hpp, private to the host library; the free motion of the
// objects of a step runs on it): every task exactly once per run, tasks really concurrent, the
// lowest-index exception rethrown on the caller after all tasks ran, the pool reusable afterwards.
#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "../../host/src/worker_pool.hpp"

namespace isoneedle::host {
namespace {

TEST(WorkerPool, RunsEveryTaskExactlyOncePerRun) {
  for (int threads : {1, 2, 4}) {
    WorkerPool pool(threads);
    EXPECT_EQ(pool.threads(), threads);
    std::vector<std::atomic<int>> hits(7);
    std::vector<int> expected(7, 0);
    for (int run = 0; run < 2000; ++run) {
      const int count = 1 + run % 7;
      auto task = [&](int i) { hits[static_cast<std::size_t>(i)].fetch_add(1); };
      pool.run(count, task);
      for (int i = 0; i < count; ++i) ++expected[static_cast<std::size_t>(i)];
      // run() returns only after every task returned: the counts are complete here.
      for (int i = 0; i < 7; ++i)
        ASSERT_EQ(hits[static_cast<std::size_t>(i)].load(), expected[static_cast<std::size_t>(i)])
            << threads << " threads, run " << run << ", task " << i;
    }
  }
}

TEST(WorkerPool, TasksRunConcurrently) {
  // Each of 3 tasks waits until all 3 have started: only possible with 3 threads at once.
  WorkerPool pool(3);
  std::atomic<int> started{0};
  std::atomic<bool> all_met{true};
  auto task = [&](int) {
    started.fetch_add(1);
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(10);
    while (started.load() < 3)
      if (std::chrono::steady_clock::now() > deadline) {
        all_met = false;
        return;
      } else {
        std::this_thread::yield();
      }
  };
  for (int run = 0; run < 20; ++run) {
    started = 0;
    pool.run(3, task);
    ASSERT_TRUE(all_met.load()) << "run " << run << ": the 3 tasks did not run at the same time";
  }
}

TEST(WorkerPool, RethrowsTheLowestIndexExceptionAfterAllTasksRan) {
  WorkerPool pool(3);
  std::atomic<int> ran{0};
  auto task = [&](int i) {
    ran.fetch_add(1);
    if (i == 2 || i == 4) throw std::runtime_error("task " + std::to_string(i));
  };
  for (int run = 0; run < 50; ++run) {
    ran = 0;
    try {
      pool.run(6, task);
      FAIL() << "run() must rethrow";
    } catch (const std::runtime_error& e) {
      EXPECT_STREQ(e.what(), "task 2") << "run " << run;
    }
    EXPECT_EQ(ran.load(), 6) << "every task runs although some threw";
  }
  // The pool is usable after an exception.
  std::atomic<int> sum{0};
  auto add = [&](int i) { sum.fetch_add(i); };
  pool.run(5, add);
  EXPECT_EQ(sum.load(), 0 + 1 + 2 + 3 + 4);
}

TEST(WorkerPool, ZeroTasksReturnsAtOnce) {
  WorkerPool pool(2);
  int calls = 0;
  auto task = [&](int) { ++calls; };
  pool.run(0, task);
  EXPECT_EQ(calls, 0);
}

}  // namespace
}  // namespace isoneedle::host
