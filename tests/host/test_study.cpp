// Studies: trials × methods run in parallel, aggregated per step, with figures.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>

#include "isoneedle/core/error.hpp"
#include "isoneedle/host/study.hpp"

namespace isoneedle::host {
namespace {

namespace fs = std::filesystem;

TEST(Study, RunsTrialsAndMethodsAggregatesAndPlots) {
  const fs::path out = fs::path(ISONEEDLE_BINARY_DIR) / "test_scratch" / "study";
  fs::remove_all(out);
  StudyOptions options;
  options.scenarios = {fs::path(ISONEEDLE_SOURCE_DIR) / "scenarios" / "gel_curve.jsonc"};
  options.methods = {ControlMethod::iso, ControlMethod::virtual_rows};
  options.trials = 2;
  options.duration = 0.2;
  options.jobs = 2;
  options.out_dir = out;
  int progress_calls = 0;
  options.on_progress = [&](int done, int total) {
    ++progress_calls;
    EXPECT_EQ(total, 4);
    EXPECT_LE(done, total);
  };
  const nlohmann::json s = run_study(options);
  EXPECT_EQ(progress_calls, 4);
  ASSERT_EQ(s["scenarios"].size(), 1u);
  const auto& methods = s["scenarios"][0]["methods"];
  ASSERT_EQ(methods.size(), 2u);
  for (const auto& m : methods) {
    EXPECT_EQ(m["steps"].get<int>(), 10);
    // No respiration in the gel: both trials are the same run, bit for bit (deterministic), so the
    // spread over trials is exactly zero.
    EXPECT_EQ(m["final_distance_mm"]["std"].get<double>(), 0.0);
    EXPECT_GT(m["final_distance_mm"]["mean"].get<double>(), 0.0);
    EXPECT_GT(m["step_ms_p50"]["MM"].get<double>(), 0.0);
    std::ifstream csv(out / m["aggregate_csv"].get<std::string>());
    int lines = 0;
    for (std::string line; std::getline(csv, line);) ++lines;
    EXPECT_EQ(lines, 11);
  }
  for (const char* f : {"summary.json", "timing.png", "gel_curve_errors.png", "runs/gel_curve/iso/trial_1/steps.csv",
                        "runs/gel_curve/virtual/trial_0/summary.json"})
    EXPECT_TRUE(fs::exists(out / f)) << f;
  EXPECT_GT(fs::file_size(out / "timing.png"), 1000u);
}

TEST(Study, RejectsBadOptionsBeforeRunning) {
  StudyOptions options;
  options.out_dir = fs::path(ISONEEDLE_BINARY_DIR) / "test_scratch" / "study_bad";
  EXPECT_THROW(run_study(options), InputError);  // no scenario
  options.scenarios = {fs::path(ISONEEDLE_SOURCE_DIR) / "scenarios" / "gel_curve.jsonc"};
  options.trials = 0;
  EXPECT_THROW(run_study(options), InputError);
  options.trials = 1;
  options.backend = "quantum";
  EXPECT_THROW(run_study(options), InputError);
  EXPECT_FALSE(fs::exists(options.out_dir / "summary.json"));
}

}  // namespace
}  // namespace isoneedle::host
