#pragma once
// Small helpers shared by the benchmark programs (bench/bench_*.cpp).
#include <algorithm>
#include <chrono>
#include <cmath>
#include <vector>

namespace isoneedle::bench {

using Clock = std::chrono::steady_clock;

/// Median and minimum of a sample (non-finite values dropped; NaN when empty).
struct Stat {
  double median = NAN, min = NAN;
};

inline Stat stat(std::vector<double> v) {
  v.erase(std::remove_if(v.begin(), v.end(), [](double x) { return !std::isfinite(x); }), v.end());
  if (v.empty()) return {};
  std::sort(v.begin(), v.end());
  const std::size_t h = v.size() / 2;
  return {v.size() % 2 ? v[h] : 0.5 * (v[h - 1] + v[h]), v.front()};
}

inline double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

}  // namespace isoneedle::bench
