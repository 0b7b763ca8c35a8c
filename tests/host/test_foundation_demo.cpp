// The foundation demo end to end: files written, and both objects settle to their static references.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "isoneedle/core/error.hpp"
#include "isoneedle/host/foundation_demo.hpp"

namespace isoneedle::host {
namespace {

TEST(FoundationDemo, SettlesToTheStaticReferencesAndWritesItsResults) {
  const auto dir = std::filesystem::path(ISONEEDLE_BINARY_DIR) / "test_output" / "foundation_demo";
  std::filesystem::remove_all(dir);
  FoundationDemoOptions options;
  options.duration = 0.6;
  options.write_frames = false;
  const nlohmann::json s = run_foundation_demo(dir, options);
  EXPECT_EQ(s["steps"].get<int>(), 30);
  // Backward Euler damps the first modes (ωh > 2) within a few steps; lumped gravity loads leave
  // a small discretisation difference against the distributed-load formulas.
  EXPECT_NEAR(s["needle"]["relative_difference"].get<double>(), 0.0, 0.01);
  EXPECT_NEAR(s["tissue"]["relative_difference"].get<double>(), 0.0, 0.01);
  for (const char* f : {"needle.csv", "tissue.csv", "summary.json"}) EXPECT_TRUE(std::filesystem::exists(dir / f)) << f;
  std::ifstream csv(dir / "needle.csv");
  int lines = 0;
  for (std::string line; std::getline(csv, line);) ++lines;
  EXPECT_EQ(lines, 31);  // header + one row per step
}

TEST(FoundationDemo, RejectsANonPositiveDuration) {
  FoundationDemoOptions options;
  options.duration = 0.0;
  EXPECT_THROW(run_foundation_demo(std::filesystem::temp_directory_path() / "isoneedle_bad_demo", options), InputError);
}

}  // namespace
}  // namespace isoneedle::host
