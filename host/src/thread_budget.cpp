#include "isoneedle/host/thread_budget.hpp"

#include <sched.h>

#include <algorithm>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <string>
#include <thread>

#include "isoneedle/host/blas.hpp"
#include "isoneedle/host/scenario.hpp"

namespace isoneedle::host {
namespace {

namespace fs = std::filesystem;

/// A positive whole number in environment variable `name`, or 0.
int environment_threads(const char* name) {
  const char* value = std::getenv(name);
  if (value == nullptr || *value == '\0') return 0;
  char* end = nullptr;
  const long n = std::strtol(value, &end, 10);
  return (*end == '\0' && n >= 1 && n <= 4096) ? static_cast<int>(n) : 0;
}

/// At most `limit` bytes of `file` ("" where it cannot be read): the cgroup files are one line.
std::string read_small_file(const fs::path& file, std::size_t limit = 64) {
  std::ifstream in(file, std::ios::binary);
  if (!in) return {};
  std::string text(limit, '\0');
  in.read(text.data(), static_cast<std::streamsize>(limit));
  text.resize(static_cast<std::size_t>(in.gcount()));
  return text;
}

/// The whole number that `text` starts with (after blanks), or −1.
long long parse_count(const std::string& text) {
  std::istringstream in(text);
  long long v = -1;
  return in >> v ? v : -1;
}

}  // namespace

int cgroup_cpu_limit(const fs::path& cgroup_root, std::string_view self_cgroup) {
  int tightest = 0;
  auto consider = [&](long long quota, long long period) {
    if (quota <= 0 || period <= 0) return;
    const long long cpus = std::clamp<long long>((quota + period - 1) / period, 1, 1 << 16);
    if (tightest == 0 || cpus < tightest) tightest = static_cast<int>(cpus);
  };
  // The cgroup's directory under `top` (a controller's root) and each parent up to `top`.
  auto walk_up = [](const fs::path& top, std::string_view path, auto&& at) {
    fs::path relative = fs::path(std::string(path)).lexically_normal().relative_path();
    for (;;) {
      at(top / relative);
      if (relative.empty()) break;
      relative = relative.parent_path();
    }
  };
  std::size_t start = 0;
  while (start < self_cgroup.size()) {
    std::size_t end = self_cgroup.find('\n', start);
    if (end == std::string_view::npos) end = self_cgroup.size();
    const std::string_view line = self_cgroup.substr(start, end - start);
    start = end + 1;
    // "<id>:<controllers>:<path>"
    const std::size_t a = line.find(':'), b = a == std::string_view::npos ? a : line.find(':', a + 1);
    if (b == std::string_view::npos) continue;
    const std::string_view controllers = line.substr(a + 1, b - a - 1), path = line.substr(b + 1);
    if (path.empty() || path.front() != '/') continue;
    if (controllers.empty()) {  // cgroup v2: cpu.max
      walk_up(cgroup_root, path, [&](const fs::path& dir) {
        std::istringstream in(read_small_file(dir / "cpu.max"));
        std::string quota;
        long long period = 0;
        if (in >> quota >> period && quota != "max") consider(parse_count(quota), period);
      });
      continue;
    }
    bool cpu = false;  // v1: is "cpu" one of the line's controllers?
    for (std::size_t c = 0; c <= controllers.size();) {
      std::size_t e = controllers.find(',', c);
      if (e == std::string_view::npos) e = controllers.size();
      cpu = cpu || controllers.substr(c, e - c) == "cpu";
      c = e + 1;
    }
    if (!cpu) continue;
    for (const std::string_view mount : {controllers, std::string_view("cpu")})
      walk_up(cgroup_root / std::string(mount), path, [&](const fs::path& dir) {
        consider(parse_count(read_small_file(dir / "cpu.cfs_quota_us")), parse_count(read_small_file(dir / "cpu.cfs_period_us")));
      });
  }
  return tightest;
}

int available_cpus() {
  int cpus = std::max(1, static_cast<int>(std::thread::hardware_concurrency()));
  cpu_set_t set;
  CPU_ZERO(&set);
  if (sched_getaffinity(0, sizeof(set), &set) == 0 && CPU_COUNT(&set) >= 1) cpus = CPU_COUNT(&set);
  const int limit = cgroup_cpu_limit("/sys/fs/cgroup", read_small_file("/proc/self/cgroup", 4096));
  return limit > 0 ? std::min(cpus, limit) : cpus;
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
