#pragma once
// A TaskRunner on real threads for the core tests: one std::thread per task (the runtime's pool
// reuses its threads). `threads_reported` is what threads() says, so ranges are split that many
// ways; `runs` counts the calls of run().
#include <thread>
#include <vector>

#include "isoneedle/core/task_runner.hpp"

namespace isoneedle::test {

class ThreadPerTask final : public TaskRunner {
public:
  explicit ThreadPerTask(int threads_reported) : m_threads(threads_reported) {}
  int threads() const override { return m_threads; }
  void run(int count, void (*task)(void*, int), void* context) override {
    std::vector<std::thread> team;
    for (int i = 0; i < count; ++i) team.emplace_back([=] { task(context, i); });
    for (auto& t : team) t.join();
    ++runs;
  }
  int runs = 0;

private:
  int m_threads;
};

}  // namespace isoneedle::test
