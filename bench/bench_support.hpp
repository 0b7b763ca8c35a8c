#pragma once
// Small helpers shared by the benchmark programs (bench/bench_*.cpp).
#include <CLI/CLI.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdlib>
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

/// The q-quantile (q in [0, 1]) of a sample, linearly interpolated between order statistics (NaN
/// when empty): 0.5 the median, 1 the maximum.
inline double percentile(std::vector<double> v, double q) {
  if (v.empty()) return NAN;
  std::sort(v.begin(), v.end());
  const double at = q * static_cast<double>(v.size() - 1);
  const auto lo = static_cast<std::size_t>(std::floor(at));
  const auto hi = std::min(lo + 1, v.size() - 1);
  return v[lo] + (at - static_cast<double>(lo)) * (v[hi] - v[lo]);
}

/// Parses the command line into `app`'s options (CLI11, as the isoneedle CLI): --help prints the
/// usage and exits 0; a bad or unknown option prints CLI11's message and exits 2 (bad input).
inline void parse_command_line(CLI::App& app, int argc, char** argv) {
  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp& e) {
    std::exit(app.exit(e));
  } catch (const CLI::ParseError& e) {
    app.exit(e);
    std::exit(2);
  }
}

inline double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

}  // namespace isoneedle::bench
