// A simulation made before fork() is used in the child (os.fork(), a multiprocessing 'fork' pool):
// its threads stayed in the parent, so stepping there is a clear error instead of a hang, and so is
// destroying it; the parent goes on.
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <memory>
#include <string>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/host/insertion_simulation.hpp"
#include "support/insertion_scenarios.hpp"

namespace isoneedle::host {
namespace {

/// The child's verdict: 0 the step refused with a message naming the fork, 1 it stepped, 2 another
/// message, 3 another exception. A hang ends the child by SIGALRM.
int step_in_a_child(std::unique_ptr<InsertionSimulation>& simulation) {
  const pid_t pid = fork();
  if (pid == 0) {
    alarm(60);
    int code = 3;
    try {
      simulation->step();
      code = 1;
    } catch (const ContractViolation& e) {
      code = std::string(e.what()).find("forked") != std::string::npos ? 0 : 2;
    } catch (...) {
    }
    simulation.reset();  // must not wait for the parent's threads
    _exit(code);
  }
  int status = 0;
  waitpid(pid, &status, 0);
  if (WIFSIGNALED(status)) return 100 + WTERMSIG(status);
  return WEXITSTATUS(status);
}

TEST(Fork, ASimulationMadeBeforeAForkRefusesToStepInTheChildAndTheParentGoesOn) {
  for (const int free_motion_threads : {2, 1}) {  // the pool is met first, then the async worker
    Scenario s = test::block_scenario(test::scratch_dir("fork_" + std::to_string(free_motion_threads)));
    s.factor_update.mode = FactorUpdateMode::async;
    s.free_motion_threads = free_motion_threads;
    auto simulation = std::make_unique<InsertionSimulation>(s);
    simulation->step();
    EXPECT_EQ(step_in_a_child(simulation), 0) << "free_motion_threads " << free_motion_threads
                                              << " (1: stepped, 2: other message, 3: other error, 100+: signal)";
    EXPECT_NO_THROW(simulation->step()) << "the parent's simulation is untouched";
    EXPECT_EQ(simulation->step_count(), 2);
  }
}

}  // namespace
}  // namespace isoneedle::host
