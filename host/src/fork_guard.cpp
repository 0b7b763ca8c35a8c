// See fork_guard.hpp.
#include "fork_guard.hpp"

#include <pthread.h>

#include <atomic>
#include <string>

#include "isoneedle/core/assert.hpp"

namespace isoneedle::host::detail {
namespace {

std::atomic<unsigned> g_forks{0};  // incremented in every child of a fork()

unsigned fork_generation() {
  // Registered once, before the first guard exists (so before any fork that could matter).
  static const bool registered = [] {
    pthread_atfork(nullptr, nullptr, [] { g_forks.fetch_add(1, std::memory_order_relaxed); });
    return true;
  }();
  (void)registered;
  return g_forks.load(std::memory_order_relaxed);
}

}  // namespace

ForkGuard::ForkGuard() : m_generation(fork_generation()) {}

bool ForkGuard::forked() const { return fork_generation() != m_generation; }

void ForkGuard::check(const char* what) const {
  if (forked())
    throw ContractViolation(std::string(what) +
                            " was made before this process was forked: its threads do not exist in the child. Make "
                            "the simulation in the child process (or start workers with multiprocessing's 'spawn' or "
                            "'forkserver' method)");
}

}  // namespace isoneedle::host::detail
