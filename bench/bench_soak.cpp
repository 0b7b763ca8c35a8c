// A long run of the embedding facade (host::ControlLoop) — the soak test of docs/BENCHMARKS.md
// "Soak": what a robot program sees after an hour in its 50 Hz loop.
//
//   bench_soak [scenario.jsonc] [--minutes 60] [--method iso] [--window-s 60] [--out FILE.json]
//
// The loop runs as fast as the machine allows (no sleep between periods: an hour of wall time is
// many hours of simulated breathing), its robot ideal (the measurement is the last command). Per
// window of `window-s` seconds of wall time it records the updates, their wall time p50 / p99 /
// max, the resident set size (VmRSS), the heap in use (glibc mallinfo2: allocated chunks plus mmapped
// blocks), the non-finite outputs and the degraded updates; at the end the growth of both from the
// first window to the last. The bench's own bookkeeping is bounded: a window's update times are
// reduced to their statistics when it closes and the buffer is reused, so what grows is the library's. Writes JSON (--out) and prints a table. Exit
// status 1 if an output was non-finite or an update threw, 0 otherwise (RSS and timing are
// reported, not judged).
#include <fmt/format.h>
#include <malloc.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <exception>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "bench_support.hpp"
#include "isoneedle/core/error.hpp"
#include "isoneedle/host/control_loop.hpp"

namespace {

using namespace isoneedle;
using Clock = std::chrono::steady_clock;

/// The process's resident set size, MiB (Linux /proc/self/status VmRSS; 0 if unreadable).
double rss_mib() {
  std::ifstream status("/proc/self/status");
  std::string key;
  while (status >> key) {
    if (key == "VmRSS:") {
      double kib = 0;
      status >> kib;
      return kib / 1024.0;
    }
    status.ignore(4096, '\n');
  }
  return 0.0;
}

/// The heap in use, MiB: the bytes of allocated chunks and of mmapped blocks (glibc mallinfo2).
/// Unlike the RSS it does not move with the allocator's caching of freed memory.
double heap_in_use_mib() {
  const struct mallinfo2 m = ::mallinfo2();
  return static_cast<double>(m.uordblks + m.hblkhd) / (1024.0 * 1024.0);
}

struct Options {
  std::string scenario = ISONEEDLE_SOURCE_DIR "/scenarios/liver_500.jsonc";
  double minutes = 60;
  std::string method = "iso";
  double window_s = 60;
  std::string out;
};

Options parse(int argc, char** argv) {
  Options o;
  CLI::App app("bench_soak: a long run of host::ControlLoop (docs/BENCHMARKS.md \"Soak\")", "bench_soak");
  app.add_option("scenario", o.scenario, "scenario file (.jsonc)")->check(CLI::ExistingFile)->capture_default_str();
  app.add_option("--minutes", o.minutes, "wall time")->check(CLI::Range(1e-3, 1e5))->capture_default_str();
  app.add_option("--method", o.method, "control method")->capture_default_str();
  app.add_option("--window-s", o.window_s, "seconds of wall time per reported window")->check(CLI::Range(1e-3, 1e7))->capture_default_str();
  app.add_option("--out", o.out, "JSON output file");
  bench::parse_command_line(app, argc, argv);
  return o;
}

struct Window {
  double end_s = 0;  // wall time since the start
  std::size_t updates = 0;
  double p50_ms = 0, p99_ms = 0, max_ms = 0;
  double rss = 0, heap = 0;
  long non_finite = 0, degraded = 0;
  double max_distance_mm = 0;
};

int run(const Options& o) {
  host::ControlLoopOptions options;
  options.method = host::control_method_from_string(o.method, "--method");
  options.deadline_ms = 20.0;
  host::ControlLoop loop(std::filesystem::path(o.scenario), options);
  const double h = loop.simulation().scenario().integration.time_step;
  const double rss_start = rss_mib();
  std::vector<Window> windows;
  windows.reserve(static_cast<std::size_t>(std::ceil(60.0 * o.minutes / o.window_s)) + 2);
  Window w;
  std::vector<double> update_ms;  // this window's, reused
  update_ms.reserve(1 << 16);
  const auto t0 = Clock::now();
  const double total_s = 60.0 * o.minutes;
  long updates = 0, non_finite = 0;
  std::string failure;
  for (;;) {
    const double now = std::chrono::duration<double>(Clock::now() - t0).count();
    if (now >= (static_cast<double>(windows.size()) + 1) * o.window_s || now >= total_s) {
      w.end_s = now;
      w.rss = rss_mib();
      w.heap = heap_in_use_mib();
      w.updates = update_ms.size();
      if (!update_ms.empty()) {
        w.max_ms = *std::max_element(update_ms.begin(), update_ms.end());
        w.p99_ms = bench::percentile(update_ms, 0.99);
        w.p50_ms = bench::percentile(update_ms, 0.5);
      }
      update_ms.clear();
      windows.push_back(w);
      w = Window{};
      std::fprintf(stderr, "soak: %.0f s, %ld updates, RSS %.1f MiB, heap %.3f MiB\n", now, updates, windows.back().rss,
                   windows.back().heap);
      if (now >= total_s) break;
    }
    host::Measurement m;
    m.time = static_cast<double>(updates + 1) * h;
    m.end_effector = loop.last_output().command;  // an ideal robot
    try {
      const host::ControlOutput& out = loop.update(m);
      ++updates;
      update_ms.push_back(out.update_ms);
      const bool finite = out.tip.allFinite() && std::isfinite(out.tip_target_distance) && out.increment.allFinite();
      if (!finite) ++w.non_finite, ++non_finite;
      w.degraded += out.degraded.any();
      w.max_distance_mm = std::max(w.max_distance_mm, 1e3 * out.tip_target_distance);
    } catch (const std::exception& e) {
      failure = fmt::format("update {} (t = {:.2f} s) threw: {}", updates + 1, m.time, e.what());
      break;
    }
  }
  nlohmann::json j;
  j["scenario"] = o.scenario;
  j["method"] = o.method;
  j["minutes"] = o.minutes;
  j["updates"] = updates;
  j["simulated_s"] = static_cast<double>(updates) * h;
  j["rss_start_mib"] = rss_start;
  j["non_finite_outputs"] = non_finite;
  j["failure"] = failure;
  j["windows"] = nlohmann::json::array();
  std::printf("%8s %8s %8s %8s %8s %9s %9s %6s %6s %8s\n", "wall_s", "updates", "p50_ms", "p99_ms", "max_ms", "RSS_MiB",
              "heap_MiB", "nonfin", "degr", "dist_mm");
  for (const Window& x : windows) {
    j["windows"].push_back({{"end_s", x.end_s}, {"updates", x.updates}, {"p50_ms", x.p50_ms}, {"p99_ms", x.p99_ms},
                            {"max_ms", x.max_ms}, {"rss_mib", x.rss}, {"heap_in_use_mib", x.heap},
                            {"non_finite", x.non_finite}, {"degraded", x.degraded}, {"max_distance_mm", x.max_distance_mm}});
    std::printf("%8.0f %8zu %8.2f %8.2f %8.2f %9.1f %9.3f %6ld %6ld %8.3f\n", x.end_s, x.updates, x.p50_ms, x.p99_ms,
                x.max_ms, x.rss, x.heap, x.non_finite, x.degraded, x.max_distance_mm);
  }
  if (!windows.empty()) {
    const Window &first = windows.front(), &last = windows.back();
    j["rss_growth_mib"] = last.rss - first.rss;
    j["heap_growth_mib"] = last.heap - first.heap;
    std::printf("After the first window: RSS %.1f -> %.1f MiB (growth %.2f MiB), heap in use %.3f -> %.3f MiB (growth %.3f "
                "MiB); %ld updates (%.0f s simulated), %ld non-finite\n",
                first.rss, last.rss, last.rss - first.rss, first.heap, last.heap, last.heap - first.heap, updates,
                static_cast<double>(updates) * h, non_finite);
  }
  if (!failure.empty()) std::printf("FAILED: %s\n", failure.c_str());
  if (!o.out.empty()) {
    std::ofstream file(o.out);
    file << j.dump(2) << "\n";
    if (!file.good()) throw InputError(o.out, "cannot write");
  }
  return failure.empty() && non_finite == 0 ? 0 : 1;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    return run(parse(argc, argv));
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_soak: %s\n", e.what());
    return 2;
  }
}
