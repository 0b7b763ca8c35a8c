#pragma once
// SIGINT / SIGTERM / SIGHUP as a stop request for the CLI's long commands.
#include <signal.h>

#include <array>
#include <atomic>

namespace isoneedle::cli {

/// While alive, SIGINT, SIGTERM and SIGHUP only set a stop flag (flag()) that long work polls:
/// `mesh make|box` (TetMeshOptions::stop: the library kills gmsh, removes its work folder and
/// throws), `run` (RunOptions::stop: the run ends after the current step and writes a summary
/// marked interrupted). On destruction the previous handlers come back and a caught signal is raised again, so
/// the process still ends by that signal (exit status 128 + n for the shell), with nothing left
/// behind. A signal ignored when this starts (e.g. SIGHUP under nohup) stays ignored.
class StopOnSignals {
public:
  StopOnSignals() {
    static_assert(std::atomic<bool>::is_always_lock_free, "the stop flag is set from a signal handler");
    s_stop.store(false);
    s_signal = 0;
    struct sigaction action {};
    action.sa_handler = &StopOnSignals::handle;
    sigemptyset(&action.sa_mask);
    for (std::size_t i = 0; i < k_signals.size(); ++i) {
      struct sigaction old {};
      sigaction(k_signals[i], nullptr, &old);
      m_installed[i] = old.sa_handler != SIG_IGN && sigaction(k_signals[i], &action, &m_old[i]) == 0;
    }
  }
  ~StopOnSignals() {
    for (std::size_t i = 0; i < k_signals.size(); ++i)
      if (m_installed[i]) sigaction(k_signals[i], &m_old[i], nullptr);
    if (s_signal != 0) ::raise(s_signal);
  }
  StopOnSignals(const StopOnSignals&) = delete;
  StopOnSignals& operator=(const StopOnSignals&) = delete;
  static const std::atomic<bool>* flag() { return &s_stop; }

private:
  static void handle(int signal) {
    s_signal = signal;
    s_stop.store(true);
  }
  static constexpr std::array<int, 3> k_signals{SIGINT, SIGTERM, SIGHUP};
  static inline std::atomic<bool> s_stop{false};
  static inline volatile sig_atomic_t s_signal = 0;
  std::array<struct sigaction, 3> m_old{};
  std::array<bool, 3> m_installed{};
};


}  // namespace isoneedle::cli
