// Runs with outputs (insertion_run.hpp): the step count of a run, names and paths of output files,
// and write errors (a run whose files could not be written must not report success).
#include "isoneedle/host/insertion_run.hpp"

#include <fmt/format.h>
#include <gtest/gtest.h>

#include <algorithm>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <limits>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "isoneedle/core/error.hpp"
#include "isoneedle/host/scenario.hpp"
#include "support/file_size_limit.hpp"

namespace isoneedle::host {
namespace {

namespace fs = std::filesystem;

const double nan = std::numeric_limits<double>::quiet_NaN();
const double inf = std::numeric_limits<double>::infinity();

/// One tetrahedron and the default needle: a step takes microseconds.
Scenario minimal_scenario() {
  return load_scenario(fs::path(ISONEEDLE_SOURCE_DIR) / "tests" / "data" / "scenarios" / "minimal.jsonc");
}

fs::path scratch(const std::string& name) {
  const fs::path dir = fs::path(ISONEEDLE_BINARY_DIR) / "test_scratch" / "insertion_run" / name;
  fs::remove_all(dir);
  fs::create_directories(dir);
  return dir;
}

/// The InputError `f` throws (fails the test if it throws nothing or something else).
template <class F>
std::string input_error(F&& f, std::string* where = nullptr) {
  try {
    f();
  } catch (const InputError& e) {
    if (where) *where = e.where();
    return e.what();
  } catch (const std::exception& e) {
    ADD_FAILURE() << "not an InputError: " << e.what();
    return {};
  }
  ADD_FAILURE() << "no error";
  return {};
}

TEST(RunStepCount, IsDurationOverTimeStepWithinOneStepAndTheCap) {
  Scenario s = minimal_scenario();  // 1 s at 0.02 s
  EXPECT_EQ(run_step_count(s), 50);
  EXPECT_EQ(run_step_count(s, -1), 50) << "negative: the scenario's duration";
  EXPECT_EQ(run_step_count(s, 0.1), 5);
  EXPECT_EQ(run_step_count(s, 0.011), 1) << "rounded to the nearest step";
  std::string where;
  EXPECT_NE(input_error([&] { run_step_count(s, 0.001, "--duration"); }, &where)
                .find("the duration 0.001 s is shorter than one time step 0.02 s"),
            std::string::npos);
  EXPECT_EQ(where, "--duration");
  for (double bad : {0.0, nan, inf, -inf}) {
    const std::string message = input_error([&] { run_step_count(s, bad, "--duration"); }, &where);
    EXPECT_EQ(where, "--duration") << bad;
    EXPECT_NE(message.find("finite"), std::string::npos) << message;
  }
  EXPECT_NE(input_error([&] { run_step_count(s, 1e9); }).find("10000000"), std::string::npos);
  EXPECT_EQ(run_step_count(s, max_run_steps * 0.02), max_run_steps);
  // The scenario's own values, when filled in by a program rather than the loader.
  s.integration.time_step = nan;
  input_error([&] { run_step_count(s); }, &where);
  EXPECT_NE(where.find(":/time_step"), std::string::npos) << where;
  s.integration.time_step = 0.02;
  s.duration = 0.0;
  input_error([&] { run_step_count(s); }, &where);
  EXPECT_NE(where.find(":/duration"), std::string::npos) << where;
}

TEST(OutputNames, PlainFileNamesOnly) {
  for (const std::string ok : {"gel_curve", "liver 500", "a.b", "..a", "é"}) EXPECT_NO_THROW(check_output_name(ok, "x")) << ok;
  for (const std::string& bad : std::vector<std::string>{"", ".", "..", "../../x", "/abs/x", "a/b", "a\\b", "tab\there",
                                                         std::string("nul\0x", 5), "bell\x07", "del\x7f", std::string(201, 'a')}) {
    std::string where;
    const std::string message = input_error([&] { check_output_name(bad, "scenario.jsonc:/name"); }, &where);
    EXPECT_EQ(where, "scenario.jsonc:/name") << bad;
    EXPECT_EQ(message.find('\t'), std::string::npos) << "control characters are shown escaped";
    EXPECT_EQ(message.find('\x07'), std::string::npos);
  }
  EXPECT_NE(input_error([&] { check_output_name("tab\there", "w"); }).find("tab\\x09here"), std::string::npos);
}

TEST(OutputPaths, StayInsideTheOutputFolder) {
  EXPECT_EQ(output_path_inside("out", "runs/gel/iso/trial_0"), fs::path("out/runs/gel/iso/trial_0"));
  EXPECT_EQ(output_path_inside("out/", "a/./b/../c.csv"), fs::path("out/a/c.csv"));
  EXPECT_EQ(output_path_inside("", "summary.json"), fs::path("summary.json"));
  EXPECT_EQ(output_path_inside(".", "x.csv"), fs::path("x.csv"));
  EXPECT_NO_THROW(output_path_inside("../elsewhere", "runs/x"));
  for (const char* bad : {"../x", "runs/../../x", "/abs/x", "..", "a/..", "runs/../../out2/x"}) {
    std::string where;
    const std::string message = input_error([&] { output_path_inside("out", bad); }, &where);
    EXPECT_NE(message.find("not inside the output folder out"), std::string::npos) << bad << ": " << message;
  }
  // A sibling folder whose name starts like the output folder's is outside it (components, not characters).
  EXPECT_THROW(output_path_inside("out", "../out2/x"), InputError);
}

TEST(RunInsertion, RejectsARunOfNoStepBeforeWritingAnything) {
  const fs::path out = scratch("no_step") / "out";
  InsertionSimulation simulation(minimal_scenario());
  RunOptions options;
  options.out_dir = out;
  for (double bad : {0.001, 0.0, nan, inf}) {
    options.duration = bad;
    EXPECT_THROW(run_insertion(simulation, options), InputError) << bad;
  }
  EXPECT_FALSE(fs::exists(out));
  EXPECT_EQ(simulation.step_count(), 0);
  options.duration = 0.1;
  const RunSummary summary = run_insertion(simulation, options);
  EXPECT_EQ(summary.steps, 5);
  EXPECT_TRUE(fs::exists(out / "summary.json"));
  EXPECT_FALSE(fs::exists(out / "summary.json.tmp"));
}

TEST(RunInsertion, AShorterRunLeavesNoFrameOfALongerOne) {
  // A longer run with frames, then a shorter one and one without frames into the same folder: the
  // folder holds only the last run's frames, each listed by its collection; a user's file stays.
  const fs::path out = scratch("stale_frames") / "out";
  auto run = [&](double duration, bool frames) {
    InsertionSimulation simulation(minimal_scenario());
    RunOptions options;
    options.out_dir = out;
    options.duration = duration;
    options.write_frames = frames;
    run_insertion(simulation, options);
  };
  auto frames_of = [&](const std::string& series) {
    std::vector<std::string> names;
    if (fs::is_directory(out / "vtu" / series))
      for (const auto& e : fs::directory_iterator(out / "vtu" / series)) names.push_back(e.path().filename().string());
    std::sort(names.begin(), names.end());
    return names;
  };
  run(1.0, true);
  const std::size_t longer = frames_of("needle").size();
  std::ofstream(out / "vtu" / "needle" / "notes.txt") << "a user's file\n";
  run(0.1, true);
  std::vector<std::string> needle = frames_of("needle");
  ASSERT_FALSE(needle.empty());
  EXPECT_EQ(needle.back(), "notes.txt");
  needle.pop_back();
  const std::size_t shorter = needle.size();
  ASSERT_LT(shorter, longer) << "the first run must write more frames for this test to mean something";
  EXPECT_EQ(needle.back(), fmt::format("frame_{:05d}.vtu", shorter - 1)) << "only the shorter run's frames";
  std::ifstream pvd(out / "vtu" / "needle.pvd");
  const std::string collection((std::istreambuf_iterator<char>(pvd)), std::istreambuf_iterator<char>());
  EXPECT_NE(collection.find(fmt::format("frame_{:05d}.vtu", shorter - 1)), std::string::npos);
  EXPECT_EQ(collection.find(fmt::format("frame_{:05d}.vtu", shorter)), std::string::npos);
  run(0.1, false);
  EXPECT_EQ(frames_of("needle"), std::vector<std::string>{"notes.txt"});
  EXPECT_FALSE(fs::exists(out / "vtu" / "needle.pvd"));
  EXPECT_FALSE(fs::exists(out / "vtu" / "markers")) << "an emptied series folder is removed";
}

TEST(InsertionSimulation, AMeshErrorNamesTheFileAndTheObject) {
  // An unused vertex (no mass) and a flat tetrahedron: the message names the mesh file, the tissue
  // and the node or element.
  const fs::path dir = scratch("mesh_errors");
  const std::string header = "$MeshFormat\n2.2 0 8\n$EndMeshFormat\n";
  std::ofstream(dir / "unused.msh") << header << "$Nodes\n5\n1 0 0 0\n2 1 0 0\n3 0 1 0\n4 0 0 1\n5 2 2 2\n$EndNodes\n"
                                    << "$Elements\n1\n1 4 2 1 1 1 2 3 4\n$EndElements\n";
  std::ofstream(dir / "flat.msh") << header << "$Nodes\n4\n1 0 0 0\n2 1 0 0\n3 0 1 0\n4 1 1 0\n$EndNodes\n"
                                  << "$Elements\n1\n1 4 2 1 1 1 2 3 4\n$EndElements\n";
  for (const auto& [file, what] : {std::pair{"unused.msh", "node 4"}, std::pair{"flat.msh", "element 0"}}) {
    Scenario scenario = minimal_scenario();
    scenario.tissues[0].name = "kidney";
    scenario.tissues[0].mesh.file = dir / file;
    std::string where;
    const std::string message = input_error([&] { InsertionSimulation simulation(scenario); }, &where);
    EXPECT_NE(where.find(file), std::string::npos) << message;
    EXPECT_NE(where.find("tissue 'kidney'"), std::string::npos) << message;
    EXPECT_NE(message.find(what), std::string::npos) << message;
  }
}

TEST(InsertionSimulation, ANodeFixedAndDrivenByTheRespirationIsAnInputError) {
  Scenario scenario = minimal_scenario();
  scenario.tissues[0].fixed.kind = NodeSelector::Kind::nodes;
  scenario.tissues[0].fixed.nodes = {0, 1};
  Respiration respiration;
  respiration.nodes.kind = NodeSelector::Kind::nodes;
  respiration.nodes.nodes = {1, 2};
  respiration.amplitude = Vec3(0, 0.01, 0);
  scenario.tissues[0].respiration = respiration;
  std::string where;
  const std::string message = input_error([&] { InsertionSimulation simulation(scenario); }, &where);
  EXPECT_NE(where.find("/tissues/0/respiration/nodes"), std::string::npos) << message;
  EXPECT_NE(message.find("node 1 is also selected by"), std::string::npos) << message;
  scenario.tissues[0].respiration->nodes.nodes = {2, 3};
  EXPECT_NO_THROW(InsertionSimulation{scenario});
}

using test::FileSizeLimit;

TEST(RunInsertion, AFullDiskIsAnInputErrorNamingTheFileAndLeavesNoSummary) {
  const fs::path out = scratch("full_csv");
  std::ofstream(out / "summary.json") << "{\"stale\": true}\n";  // an earlier run's: must not pass for this one's
  InsertionSimulation simulation(minimal_scenario());
  RunOptions options;
  options.out_dir = out;
  options.duration = 0.1;
  std::string where, message;
  {
    const FileSizeLimit full(512);  // the header and a row or two of steps.csv
    message = input_error([&] { run_insertion(simulation, options); }, &where);
  }
  EXPECT_EQ(where, (out / "steps.csv").string()) << message;
  EXPECT_NE(message.find("writing failed"), std::string::npos) << message;
  EXPECT_FALSE(fs::exists(out / "summary.json"));
}

TEST(RunInsertion, PlantedLinksAreNeitherFollowedNorWrittenThrough) {
  const fs::path out = scratch("planted_links");
  const fs::path victim = out.parent_path() / "planted_links_victim.txt";
  std::ofstream(victim) << "precious\n";
  auto victim_intact = [&] {
    std::ifstream in(victim);
    const std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    return text == "precious\n";
  };
  RunOptions options;
  options.out_dir = out;
  options.duration = 0.06;
  // A link at a temporary name the writer once used: ignored, the summary lands beside it.
  fs::create_symlink(victim, out / "summary.json.tmp");
  {
    InsertionSimulation simulation(minimal_scenario());
    run_insertion(simulation, options);
  }
  EXPECT_TRUE(victim_intact());
  EXPECT_TRUE(fs::is_regular_file(fs::symlink_status(out / "summary.json")));
  // A link in place of a streamed output: refused, naming it.
  fs::remove(out / "steps.csv");
  fs::create_symlink(victim, out / "steps.csv");
  InsertionSimulation simulation(minimal_scenario());
  std::string where;
  const std::string message = input_error([&] { run_insertion(simulation, options); }, &where);
  EXPECT_EQ(where, (out / "steps.csv").string()) << message;
  EXPECT_NE(message.find("symbolic link"), std::string::npos) << message;
  EXPECT_TRUE(victim_intact());
}

TEST(RunInsertion, FramesOfATissueWhoseNameIsNoFileNameAreAnInputError) {
  Scenario s = minimal_scenario();
  s.tissues[0].name = "../escape";
  InsertionSimulation simulation(s);
  RunOptions options;
  options.out_dir = scratch("frame_names") / "out";
  options.duration = 0.02;
  options.write_frames = true;
  std::string where;
  input_error([&] { run_insertion(simulation, options); }, &where);
  EXPECT_NE(where.find(":/tissues/0/name"), std::string::npos) << where;
  EXPECT_FALSE(fs::exists(options.out_dir));
}

TEST(ExportSystem, StepMustBeWithinTheScenario) {
  InsertionSimulation simulation(minimal_scenario());  // 50 steps
  const fs::path out = scratch("export") / "system";
  for (int bad : {0, -1, 51, 1'000'000}) {
    std::string where;
    const std::string message = input_error([&] { export_system(simulation, bad, out); }, &where);
    EXPECT_EQ(where, "--step") << bad;
    EXPECT_NE(message.find("from 1 to 50"), std::string::npos) << message;
  }
  EXPECT_EQ(simulation.step_count(), 0);
  const nlohmann::json index = export_system(simulation, 2, out);
  EXPECT_EQ(index["step"].get<int>(), 2);
  EXPECT_TRUE(fs::exists(out / "index.json"));
  EXPECT_TRUE(fs::exists(out / "W.mtx"));
}

TEST(ExportSystem, AFullDiskIsAnInputError) {
  if (!fs::exists("/dev/full")) GTEST_SKIP() << "no /dev/full";
  const fs::path out = scratch("export_full");
  fs::create_symlink("/dev/full", out / "W.mtx");
  InsertionSimulation simulation(minimal_scenario());
  std::string where;
  input_error([&] { export_system(simulation, 1, out); }, &where);
  EXPECT_EQ(where, (out / "W.mtx").string());
  EXPECT_FALSE(fs::exists(out / "index.json"));
}

}  // namespace
}  // namespace isoneedle::host
