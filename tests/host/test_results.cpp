// The typed results (results.hpp): steps.csv's columns come from StepRecord's field list, in the
// formats of the file; a RunSummary is its summary.json, key for key and value for value; absent
// values are null or left out as the field list says.
#include "isoneedle/host/results.hpp"

#include <fmt/format.h>
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <nlohmann/json.hpp>
#include <set>
#include <string>

#include "isoneedle/core/error.hpp"
#include "isoneedle/host/insertion_run.hpp"
#include "isoneedle/host/scenario.hpp"

namespace isoneedle::host {
namespace {

namespace fs = std::filesystem;

/// Every key path of a JSON value ("final/tip_m", "events", …), arrays' elements under "[]".
void key_paths(const nlohmann::json& j, const std::string& prefix, std::set<std::string>& out) {
  if (j.is_object()) {
    for (const auto& [key, value] : j.items()) {
      out.insert(prefix + key);
      key_paths(value, prefix + key + "/", out);
    }
  } else if (j.is_array()) {
    for (const auto& e : j) key_paths(e, prefix + "[]/", out);
  }
}

std::set<std::string> key_paths(const nlohmann::json& j) {
  std::set<std::string> out;
  key_paths(j, "", out);
  return out;
}

TEST(Results, TheStepsCsvHeaderIsStepRecordsFieldList) {
  std::string names;
  int count = 0;
  for_each_field<StepRecord>([&](const auto& f) {
    if (count++) names += ',';
    names += f.name;
  });
  EXPECT_EQ(count, 28);
  EXPECT_EQ(steps_csv_header(), names + "\n");
  // The file's header, as docs/outputs.md §1.1 lists it.
  EXPECT_EQ(steps_csv_header(),
            "time_s,tip_x_m,tip_y_m,tip_z_m,distance_mm,angle_rad,mean_von_mises_Pa,constraints,solver_iterations,"
            "solver_status,contact_force_N,free_motion_ms,collision_ms,compliance_ms,solve_ms,correction_ms,total_ms,"
            "inverse_ms,command_dx_m,command_dy_m,command_dz_m,command_rx_rad,command_ry_rad,command_rz_rad,command_saturated,"
            "factor_age,cg_iterations,rcm_mm\n");
  // A run's steps.csv starts with it.
  const fs::path out = fs::path(ISONEEDLE_BINARY_DIR) / "test_scratch" / "results" / "header";
  fs::remove_all(out);
  InsertionSimulation simulation(load_scenario(fs::path(ISONEEDLE_SOURCE_DIR) / "tests" / "data" / "scenarios" / "minimal.jsonc"));
  RunOptions options;
  options.out_dir = out;
  options.duration = 0.04;
  run_insertion(simulation, options);
  std::string first;
  std::getline(std::ifstream(out / "steps.csv"), first);
  EXPECT_EQ(first + "\n", steps_csv_header());
}

TEST(Results, AStepsCsvRowHasEachColumnsFormat) {
  StepReport r;
  r.time = 0.02;
  r.tip = Vec3(1.5e-3, -2.25e-4, 0.1);
  r.tip_target_distance = 1.2345678e-3;
  r.tip_angle = 0.0123456789;
  r.mean_von_mises = 1234.56789;
  r.constraint_count = 7;
  r.solution.iterations = 3;
  r.solution.status = SolveStatus::converged;
  r.contact_force = 0.25;
  r.times = {1.23456, 0.5, 0.25, 0.125, 0.0626, 2.0};  // free motion, collision, compliance, solve, correction, inverse
  r.command << 1e-5, -2e-5, 3e-5, 4e-4, -5e-4, 6e-4;
  r.command_saturated = true;
  r.factor_age = 2;
  r.cg_iterations = 11;
  r.rcm_distance = 2.5e-6;
  // Each column in the precision steps.csv has always had.
  EXPECT_EQ(steps_csv_row(StepRecord::from(r)),
            "0.0200,1.500000000e-03,-2.250000000e-04,1.000000000e-01,1.234568,0.012346,1.234568e+03,7,3,converged,0.250000,"
            "1.235,0.500,0.250,0.125,0.063,4.172,2.000,1.000000e-05,-2.000000e-05,3.000000e-05,4.000000e-04,-5.000000e-04,"
            "6.000000e-04,1,2,11,0.002500\n");
  r.command_saturated = false;
  const std::string row = steps_csv_row(StepRecord::from(r));
  EXPECT_NE(row.find(",0,2,11,"), std::string::npos) << row;
}

TEST(Results, ARunSummaryIsItsSummaryJsonKeyForKey) {
  const fs::path out = fs::path(ISONEEDLE_BINARY_DIR) / "test_scratch" / "results" / "summary";
  fs::remove_all(out);
  InsertionSimulation simulation(load_scenario(fs::path(ISONEEDLE_SOURCE_DIR) / "tests" / "data" / "scenarios" / "minimal.jsonc"));
  BackendSet backends("cpu");
  RunOptions options;
  options.out_dir = out;
  options.duration = 0.1;
  options.backends = &backends;
  const RunSummary summary = run_insertion(simulation, options);
  const nlohmann::json disk = nlohmann::json::parse(std::ifstream(out / "summary.json"));
  EXPECT_EQ(key_paths(nlohmann::json(summary)), key_paths(disk));
  EXPECT_EQ(nlohmann::json(summary), disk) << "the file is the summary returned";
  // The keys of summary.json (docs/outputs.md §1.2): a field dropped from the list, or one added
  // without the docs, fails here.
  std::set<std::string> top;
  for (const auto& [key, value] : disk.items()) top.insert(key);
  EXPECT_EQ(top, (std::set<std::string>{"backend", "backends", "degraded_solves", "events", "factor_update", "final",
                                        "max_constraints", "mean_distance_mm", "planned_steps", "scenario", "skin_punctured",
                                        "status", "step_ms", "steps", "time_step_s"}));
  EXPECT_EQ(disk["final"].size(), 9u);
  EXPECT_EQ(disk["factor_update"].size(), 5u);
  EXPECT_EQ(summary.steps, 5);
  EXPECT_EQ(summary.status, "complete");
  // Read back: the same summary.
  RunSummary read;
  from_json(disk, read);
  EXPECT_EQ(nlohmann::json(read), disk);
  EXPECT_EQ(read.final.distance_mm, summary.final.distance_mm);
  ASSERT_TRUE(read.backends.has_value());
  EXPECT_EQ(read.backends->size(), summary.backends->size());
}

TEST(Results, AbsentValuesAreNullOrLeftOutAsTheFieldListSays) {
  RunSummary run;
  run.final.mean_von_mises_Pa = std::numeric_limits<double>::quiet_NaN();
  nlohmann::json j = nlohmann::json::parse(nlohmann::json(run).dump());  // as summary.json holds it
  EXPECT_FALSE(j.contains("backends")) << "left out without RunOptions::backends";
  EXPECT_TRUE(j["final"]["mean_von_mises_net_Pa"].is_null()) << "null without output.net_stress";
  EXPECT_TRUE(j["final"]["mean_von_mises_Pa"].is_null()) << "a NaN is written as null";
  EXPECT_TRUE(j["events"].is_array());
  RunSummary back;
  from_json(j, back);
  EXPECT_TRUE(std::isnan(back.final.mean_von_mises_Pa));
  BackendSummary b{"needle", "cpu", std::nullopt, BackendPrecision{1e-12, 2e-13}, ""};
  EXPECT_EQ(nlohmann::json(b), (nlohmann::json{{"object", "needle"}, {"backend", "cpu"},
                                               {"W_O", {{"max_absolute", 1e-12}, {"max_relative", 2e-13}}}}));
  // A study's extra keys are written beside its own, and read back into extra.
  StudySummary study;
  study.extra = {{"cluster", {{"workers", 2}}}};
  j = study;
  EXPECT_EQ(j["cluster"]["workers"], 2);
  EXPECT_FALSE(j.contains("extra"));
  EXPECT_FALSE(j.contains("failed_trials"));
  EXPECT_FALSE(j.contains("figures"));
  study.figures.emplace();
  EXPECT_TRUE(nlohmann::json(study)["figures"].is_array()) << "an empty list once plotted";
  StudySummary read;
  from_json(j, read);
  EXPECT_EQ(read.extra, study.extra);
  EXPECT_TRUE(is_field_name<StudySummary>("failed_trials"));
  EXPECT_FALSE(is_field_name<StudySummary>("extra"));
  EXPECT_FALSE(is_field_name<StudySummary>("cluster"));
  // A key missing, or of another type: an InputError naming it.
  j.erase("status");
  try {
    from_json(j, read);
    ADD_FAILURE() << "a summary without status was read";
  } catch (const InputError& e) {
    EXPECT_EQ(e.where(), "status");
  }
  nlohmann::json wrong = run;
  wrong["steps"] = "five";
  EXPECT_THROW(from_json(wrong, back), InputError);
}

}  // namespace
}  // namespace isoneedle::host
