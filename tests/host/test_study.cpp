// Studies: trials × methods run in parallel, aggregated per step, with figures.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <limits>
#include <utility>
#include <vector>

#include "isoneedle/core/error.hpp"
#include "isoneedle/host/cholmod_factorization.hpp"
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
  // Two runs at once: OpenBLAS runs single-threaded during the study (set_blas_threads), and
  // gets its thread count back afterwards.
  const int blas_before = set_blas_threads(2);
  const bool openblas = blas_before >= 1;
  int progress_calls = 0;
  options.on_progress = [&](int done, int total) {
    ++progress_calls;
    EXPECT_EQ(total, 4);
    EXPECT_LE(done, total);
    if (openblas) { EXPECT_EQ(blas_threads(), 1) << "OpenBLAS must be single-threaded while runs share the cores"; }
  };
  const nlohmann::json s = run_study(options);
  EXPECT_EQ(progress_calls, 4);
  if (openblas) {
    EXPECT_EQ(blas_threads(), 2) << "the study must restore OpenBLAS's thread count";
    set_blas_threads(blas_before);
  } else {
    EXPECT_NE(blas_vendor(), "OpenBLAS") << "OpenBLAS is loaded but its thread control was not found";
  }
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
  // The gel block's vertex count (Fig. 7's x axis) and the end-of-insertion timing (Table I).
  EXPECT_EQ(s["scenarios"][0]["vertices"].get<int>(), 2048);
  EXPECT_NEAR(s["scenarios"][0]["arrival_s"].get<double>(), 30.0, 0.05) << "75 mm at 2.5 mm/s";
  for (const auto& m : methods) {
    const auto& end = m["step_ms_end_p50"];
    EXPECT_GT(end["MM"].get<double>(), 0.0);
    EXPECT_NEAR(end["total"].get<double>(), end["MM"].get<double>() + end["Inv"].get<double>() + end["FE"].get<double>(),
                0.5 * end["total"].get<double>());
    ASSERT_EQ(m["per_trial"].size(), 2u);
    EXPECT_EQ(m["per_trial"][0]["final_distance_mm"].get<double>(), m["per_trial"][1]["final_distance_mm"].get<double>());
    EXPECT_EQ(m["window_mean_distance_mm"]["std"].get<double>(), 0.0);
    EXPECT_LE(m["window_start_s"]["mean"].get<double>(), m["window_end_s"]["mean"].get<double>());
  }
  for (const char* f : {"summary.json", "timing.png", "timing.csv", "end_errors.png", "gel_curve_errors.png",
                        "runs/gel_curve/iso/trial_1/steps.csv", "runs/gel_curve/virtual/trial_0/summary.json"})
    EXPECT_TRUE(fs::exists(out / f)) << f;
  EXPECT_GT(fs::file_size(out / "timing.png"), 1000u);
}

TEST(Study, CollectionWindowRunsFromAlignmentToArrival) {
  const std::vector<double> time{0.02, 0.04, 0.06, 0.08, 0.10, 0.12};
  const std::vector<double> distance{4.0, 2.0, 0.9, 0.5, 1.5, 0.7};
  // Aligned at the first step within 1 mm (index 2), even if it drifts out again later.
  EXPECT_EQ(collection_window(time, distance, 1.0, 0.09), (std::pair<std::size_t, std::size_t>{2, 3}));
  EXPECT_EQ(collection_window(time, distance, 1.0, std::numeric_limits<double>::infinity()),
            (std::pair<std::size_t, std::size_t>{2, 5}));
  // Never aligned: the whole run; arrival before alignment: the window is the aligned step alone.
  EXPECT_EQ(collection_window(time, distance, 0.1, 1.0), (std::pair<std::size_t, std::size_t>{0, 5}));
  EXPECT_EQ(collection_window(time, distance, 1.0, 0.01), (std::pair<std::size_t, std::size_t>{2, 2}));
  // With the step at which the tip entered the organ, the window starts there, aligned or not.
  EXPECT_EQ(collection_window(time, distance, 1.0, 0.11, 1), (std::pair<std::size_t, std::size_t>{1, 4}));
  EXPECT_EQ(collection_window(time, distance, 1.0, 1.0, 0), (std::pair<std::size_t, std::size_t>{0, 5}));
}

TEST(Study, RejectsBadOptionsBeforeRunning) {
  StudyOptions options;
  options.out_dir = fs::path(ISONEEDLE_BINARY_DIR) / "test_scratch" / "study_bad";
  EXPECT_THROW(run_study(options), InputError);  // no scenario
  options.scenarios = {fs::path(ISONEEDLE_SOURCE_DIR) / "scenarios" / "gel_curve.jsonc"};
  options.trials = 0;
  EXPECT_THROW(run_study(options), InputError);
  options.trials = 1;
  options.end_steps = 0;
  EXPECT_THROW(run_study(options), InputError);
  options.end_steps = 25;
  options.alignment_mm = 0.0;
  EXPECT_THROW(run_study(options), InputError);
  options.alignment_mm = 1.0;
  options.backend = "quantum";
  EXPECT_THROW(run_study(options), InputError);
  EXPECT_FALSE(fs::exists(options.out_dir / "summary.json"));
}

}  // namespace
}  // namespace isoneedle::host
