#pragma once
// Seeded randomness for tests: ISONEEDLE_SEED=<n> reproduces a failing run; the seed is part of
// every failure message through SCOPED_TRACE.
#include <gtest/gtest.h>

#include <cstdlib>
#include <random>
#include <string>

namespace isoneedle::test {

inline unsigned test_seed(unsigned fallback = 20261214u) {
  if (const char* s = std::getenv("ISONEEDLE_SEED")) return static_cast<unsigned>(std::strtoul(s, nullptr, 10));
  return fallback;
}

/// Use as `SEEDED_RNG(rng);` at the top of a test: declares std::mt19937 rng and traces its seed.
#define SEEDED_RNG(name)                                                                   \
  const unsigned name##_seed = ::isoneedle::test::test_seed();                             \
  SCOPED_TRACE("random seed " + std::to_string(name##_seed) + " (rerun with ISONEEDLE_SEED)"); \
  std::mt19937 name(name##_seed)

}  // namespace isoneedle::test
