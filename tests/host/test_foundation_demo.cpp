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
  // a small discretisation difference against the distributed-load formulas. The references are
  // computed here, from the demo's documented setup (not read back from its summary):
  //  - the paper's needle (150 mm, r = 0.723 mm, steel E = 200 GPa, ν = 0.3, ρ = 7850) clamped
  //    horizontally: Timoshenko cantilever under its own weight, qL⁴/8EI + qL²/2κGA, with the
  //    circular section's κ = 6(1 + ν)/(7 + 6ν);
  //  - a 40 mm tall gel block (E = 10 kPa, ν = 0, ρ = 1000) on a fixed base: the top of a bar under
  //    its own weight settles ρgH²/2E.
  const double pi = 3.14159265358979323846, g = 9.81;
  const double E = 200e9, nu = 0.3, r = 0.723e-3, rho = 7850, L = 0.15;
  const double A = pi * r * r, I = pi * r * r * r * r / 4, G = E / (2 * (1 + nu)), kappa = 6 * (1 + nu) / (7 + 6 * nu);
  const double q = rho * A * g;
  const double needle_reference = q * L * L * L * L / (8 * E * I) + q * L * L / (2 * kappa * G * A);
  const double tissue_reference = 1000 * g * 0.04 * 0.04 / (2 * 10e3);
  EXPECT_NEAR(1e-3 * s["needle"]["tip_deflection_mm"].get<double>() / needle_reference, 1.0, 0.01)
      << "needle tip " << s["needle"]["tip_deflection_mm"] << " mm, reference " << 1e3 * needle_reference << " mm";
  EXPECT_NEAR(1e-3 * s["tissue"]["top_settlement_mm"].get<double>() / tissue_reference, 1.0, 0.01)
      << "gel top " << s["tissue"]["top_settlement_mm"] << " mm, reference " << 1e3 * tissue_reference << " mm";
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
