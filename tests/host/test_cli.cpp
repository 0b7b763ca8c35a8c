// The `isoneedle` command-line tool, run as a process: exit code 2 and a message naming the problem
// for bad input, exit 0 and the result files for a short valid run. ISONEEDLE_CLI is the path of
// the built executable (tests/CMakeLists.txt: $<TARGET_FILE:isoneedle>).
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>
#include <vector>

namespace {

namespace fs = std::filesystem;

struct Result {
  int exit_code = -1;
  std::string output;  ///< stdout and stderr together
};

std::string quoted(const std::string& s) {
  std::string q = "'";
  for (char c : s) q += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return q + "'";
}

/// Runs `isoneedle ARGS` (ARGS already shell-quoted where needed), stderr merged into stdout.
Result run_cli(const std::string& args) {
  const std::string command = quoted(ISONEEDLE_CLI) + " " + args + " 2>&1 < /dev/null";
  Result r;
  FILE* pipe = popen(command.c_str(), "r");
  if (!pipe) {
    ADD_FAILURE() << "cannot run " << command;
    return r;
  }
  std::array<char, 4096> buffer{};
  for (std::size_t n; (n = std::fread(buffer.data(), 1, buffer.size(), pipe)) > 0;) r.output.append(buffer.data(), n);
  const int status = pclose(pipe);
  r.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + (WIFSIGNALED(status) ? WTERMSIG(status) : 0);
  return r;
}

/// Starts `isoneedle ARGS` as a child process (no shell), with TMPDIR set when `tmpdir` is not
/// empty; returns its pid (−1 if fork failed), for tests that signal it.
pid_t spawn_cli(std::vector<std::string> args, const std::string& tmpdir = {}) {
  args.insert(args.begin(), ISONEEDLE_CLI);
  std::vector<char*> argv;
  for (std::string& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);
  const pid_t pid = ::fork();
  if (pid == 0) {
    if (!tmpdir.empty()) ::setenv("TMPDIR", tmpdir.c_str(), 1);
    ::execv(argv[0], argv.data());
    ::_exit(127);
  }
  return pid;
}

fs::path scratch(const std::string& name) {
  const fs::path dir = fs::path(ISONEEDLE_BINARY_DIR) / "test_scratch" / "cli" / name;
  fs::remove_all(dir);
  fs::create_directories(dir);
  return dir;
}

/// tests/data/scenarios/minimal.jsonc: one tetrahedron, 1 s at 0.02 s; a step takes microseconds.
const std::string minimal = quoted((fs::path(ISONEEDLE_SOURCE_DIR) / "tests/data/scenarios/minimal.jsonc").string());

TEST(Cli, MissingScenarioFileExitsTwoNamingTheFile) {
  const fs::path dir = scratch("missing");
  const std::string missing = (dir / "no_such_scenario.jsonc").string();
  const Result r = run_cli("run " + quoted(missing) + " --out " + quoted((dir / "out").string()));
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("isoneedle: error: " + missing), std::string::npos) << r.output;
  EXPECT_FALSE(fs::exists(dir / "out"));
}

TEST(Cli, DurationThatIsNotAFiniteTimeAboveZeroExitsTwo) {
  const fs::path dir = scratch("duration");
  for (const char* bad : {"0", "nan", "inf", "-1", "-inf"}) {
    const Result r = run_cli("run " + minimal + " --duration " + bad + " --out " + quoted((dir / "out").string()));
    EXPECT_EQ(r.exit_code, 2) << bad << ": " << r.output;
    EXPECT_NE(r.output.find("--duration: expected a finite time > 0 s"), std::string::npos) << bad << ": " << r.output;
  }
  const Result short_run = run_cli("run " + minimal + " --duration 0.001 --out " + quoted((dir / "out").string()));
  EXPECT_EQ(short_run.exit_code, 2) << short_run.output;
  EXPECT_NE(short_run.output.find("the duration 0.001 s is shorter than one time step 0.02 s"), std::string::npos)
      << short_run.output;
  const Result study = run_cli("study " + minimal + " --methods none --no-plots --duration nan --out " + quoted((dir / "study").string()));
  EXPECT_EQ(study.exit_code, 2) << study.output;
  EXPECT_FALSE(fs::exists(dir / "out"));
  EXPECT_FALSE(fs::exists(dir / "study"));
}

TEST(Cli, StudyOfAScenarioWhoseNameClimbsOutOfTheOutputFolderExitsTwo) {
  const fs::path dir = scratch("traversal");
  const fs::path mesh = fs::path(ISONEEDLE_SOURCE_DIR) / "tests/data/scenarios/one_tet.msh";
  const fs::path file = dir / "evil.jsonc";
  std::ofstream(file) << nlohmann::json{{"name", "../../escape"},
                                        {"tissues", {{{"name", "block"}, {"mesh", {{"file", mesh.string()}, {"unit", "m"}}}}}}}
                             .dump();
  const fs::path out = dir / "x" / "y" / "out";
  const Result r = run_cli("study " + quoted(file.string()) + " --methods none --no-plots --duration 0.04 --out " + quoted(out.string()));
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find(file.string() + ":/name"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("../../escape"), std::string::npos) << r.output;
  EXPECT_FALSE(fs::exists(out));
  EXPECT_FALSE(fs::exists(dir / "x" / "escape"));
}

TEST(Cli, ADivergingScenarioIsANumericalErrorWithExitTwo) {
  const fs::path dir = scratch("diverging");
  const fs::path mesh = fs::path(ISONEEDLE_SOURCE_DIR) / "tests/data/scenarios/one_tet.msh";
  const fs::path file = dir / "heavy.jsonc";
  // 100 g on a free tetrahedron: it falls 80 m in 0.4 s, far out of its 1 m scene.
  std::ofstream(file) << nlohmann::json{{"gravity", {0, 0, -1000}},
                                        {"tissues", {{{"name", "block"}, {"mesh", {{"file", mesh.string()}, {"unit", "m"}}}}}}}
                             .dump();
  const Result r = run_cli("run " + quoted(file.string()) + " --duration 0.4 --out " + quoted((dir / "out").string()));
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("numerical error: step "), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("object 'block' node 0 would move to"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("the simulation diverged"), std::string::npos) << r.output;
  EXPECT_FALSE(fs::exists(dir / "out" / "summary.json")) << "a diverged run reported results";
}

TEST(Cli, BadNumbersOfOtherCommandsExitTwo) {
  const fs::path dir = scratch("options");
  const std::string out = quoted((dir / "out").string());
  for (const std::string& args : {"study " + minimal + " --methods none --no-plots --jobs -2 --out " + out,
                                  "export-system " + minimal + " --step 0 --out " + out,
                                  "export-system " + minimal + " --step 51 --out " + out,
                                  "run " + minimal + " --duration abc --out " + out,
                                  "mesh box --lo 0,0,0 --hi 1,1,1 -n 100 -o " + quoted((dir / "box.msh").string()) + " --tolerance nan",
                                  "mesh skin " + minimal + " -o " + quoted((dir / "skin.msh").string()) + " --offset nan",
                                  "mesh skin " + minimal + " -o " + quoted((dir / "skin.msh").string()) + " --smoothing 1000000000",
                                  "mesh make " + minimal + " -n 100 -o " + quoted((dir / "m.msh").string()) + " --max-runs 0"}) {
    const Result r = run_cli(args);
    EXPECT_EQ(r.exit_code, 2) << args << "\n" << r.output;
    EXPECT_EQ(r.output.find("internal error"), std::string::npos) << args << "\n" << r.output;
  }
  EXPECT_FALSE(fs::exists(dir / "out"));
}

TEST(Cli, MeshOutputsAreCheckedBeforeTheWork) {
  // A bad -o is refused before gmsh runs (a stand-in that leaves a mark would otherwise run), and
  // a gmsh that cannot run is the user's error, named, not an internal one.
  const fs::path dir = scratch("mesh_outputs");
  const fs::path mark = dir / "gmsh_ran";
  const fs::path gmsh = dir / "gmsh_marks";
  {
    std::ofstream(gmsh) << "#!/bin/sh\ntouch '" << mark.string() << "'\nexit 1\n";
  }
  fs::permissions(gmsh, fs::perms::owner_all);
  const std::string box = "mesh box --lo 0,0,0 --hi 1,1,1 -n 100 --gmsh " + quoted(gmsh.string()) + " -o ";
  for (const std::string& out : {(dir / "no_such_folder" / "m.msh").string(), (dir / "m.ply").string(), dir.string() + "/"}) {
    const Result r = run_cli(box + quoted(out));
    EXPECT_EQ(r.exit_code, 2) << out << "\n" << r.output;
    EXPECT_NE(r.output.find("--out"), std::string::npos) << r.output;
    EXPECT_FALSE(fs::exists(mark)) << "gmsh ran for an output that cannot be written: " << out;
  }
  const Result missing = run_cli("mesh box --lo 0,0,0 --hi 1,1,1 -n 100 --gmsh " + quoted((dir / "no_gmsh").string()) + " -o " +
                                 quoted((dir / "m.msh").string()));
  EXPECT_EQ(missing.exit_code, 1) << missing.output;
  EXPECT_NE(missing.output.find("isoneedle: error: cannot run gmsh"), std::string::npos) << missing.output;
  const Result skin = run_cli("mesh skin " + minimal + " -o " + quoted((dir / "skin.obj").string()));
  EXPECT_EQ(skin.exit_code, 2) << skin.output;
  EXPECT_NE(skin.output.find("unknown mesh output extension '.obj'"), std::string::npos) << skin.output;
}

TEST(Cli, MeshInfoReportsAnUnusedVertex) {
  const fs::path dir = scratch("unused_vertex");
  std::ofstream(dir / "unused.msh") << "$MeshFormat\n2.2 0 8\n$EndMeshFormat\n$Nodes\n5\n1 0 0 0\n2 1 0 0\n3 0 1 0\n"
                                       "4 0 0 1\n5 2 2 2\n$EndNodes\n$Elements\n1\n1 4 2 1 1 1 2 3 4\n$EndElements\n";
  const Result r = run_cli("mesh info " + quoted((dir / "unused.msh").string()));
  EXPECT_NE(r.output.find("1 vertices used by no element (first: 4)"), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find("no problems"), std::string::npos) << r.output;
}

// `mesh convert` takes its output as every mesh command does (-o) or as its second argument, once;
// what it writes it reads (STL in, VTU out).
TEST(Cli, MeshConvertTakesDashOAndReadsWhatItWrites) {
  const fs::path dir = scratch("convert");
  const std::string gel = quoted((fs::path(ISONEEDLE_SOURCE_DIR) / "data" / "meshes" / "gel_block.msh").string());
  const std::string stl = quoted((dir / "gel.stl").string()), vtu = quoted((dir / "gel.vtu").string());
  Result r = run_cli("mesh convert " + gel + " -o " + stl);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  r = run_cli("mesh convert " + stl + " " + vtu);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  r = run_cli("mesh info " + vtu);
  EXPECT_NE(r.output.find("surface: closed, consistently oriented"), std::string::npos) << r.output;
  r = run_cli("mesh convert " + gel + " " + stl + " -o " + vtu);
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("OUTPUT: expected the output once"), std::string::npos) << r.output;
  r = run_cli("mesh convert " + gel);
  EXPECT_EQ(r.exit_code, 2) << r.output;
}

// `info --selftest` runs the quickstart for 2 s and checks its events; a scenario whose contact
// comes later fails the check (exit 1), and the speed is reported, never judged.
TEST(Cli, InfoSelftestChecksTheQuickstartsEvents) {
  Result r = run_cli("info --selftest");
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("first contact row at 0.02 s, puncture at 0.76 s"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("step p50 "), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("selftest passed"), std::string::npos) << r.output;
  const std::string gel = quoted((fs::path(ISONEEDLE_SOURCE_DIR) / "scenarios" / "gel_straight.jsonc").string());
  r = run_cli("info --selftest --scenario " + gel);  // contact at 1.42 s
  EXPECT_EQ(r.exit_code, 1) << r.output;
  EXPECT_NE(r.output.find("selftest failed: expected contact within 0.2 s"), std::string::npos) << r.output;
  r = run_cli("info --scenario " + gel);
  EXPECT_EQ(r.exit_code, 2) << r.output;
}

TEST(Cli, ShortValidRunExitsZeroWithItsSummary) {
  const fs::path dir = scratch("valid");
  const fs::path out = dir / "out";
  const Result r = run_cli("run " + minimal + " --duration 0.1 --out " + quoted(out.string()));
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("minimal: 5 steps"), std::string::npos) << r.output;
  ASSERT_TRUE(fs::exists(out / "summary.json"));
  EXPECT_FALSE(fs::exists(out / "summary.json.tmp"));
  const nlohmann::json summary = nlohmann::json::parse(std::ifstream(out / "summary.json"));
  EXPECT_EQ(summary["steps"].get<int>(), 5);
  std::ifstream csv(out / "steps.csv");
  int lines = 0;
  for (std::string line; std::getline(csv, line);) ++lines;
  EXPECT_EQ(lines, 6) << "header and one row per step";
}

TEST(Cli, RunThatCannotWriteItsResultsFails) {
  if (!fs::exists("/dev/full")) GTEST_SKIP() << "no /dev/full";
  const fs::path out = scratch("full");
  fs::create_symlink("/dev/full", out / "steps.csv");
  const Result r = run_cli("run " + minimal + " --duration 0.1 --out " + quoted(out.string()));
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find((out / "steps.csv").string()), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find("results written"), std::string::npos) << r.output;
  EXPECT_FALSE(fs::exists(out / "summary.json"));
}

TEST(Cli, SpecialFileAsInputExitsTwoNamingIt) {
  const fs::path dir = scratch("special");
  fs::create_directories(dir / "folder.msh");
  const Result mesh = run_cli("mesh info " + quoted((dir / "folder.msh").string()));
  EXPECT_EQ(mesh.exit_code, 2) << mesh.output;
  EXPECT_NE(mesh.output.find("isoneedle: error: " + (dir / "folder.msh").string() + ": not a regular file (a directory)"),
            std::string::npos)
      << mesh.output;
  const Result scenario = run_cli("run " + quoted(dir.string()) + " --out " + quoted((dir / "out").string()));
  EXPECT_EQ(scenario.exit_code, 2) << scenario.output;
  EXPECT_NE(scenario.output.find("not a regular file (a directory); expected a scenario file"), std::string::npos) << scenario.output;
  EXPECT_FALSE(fs::exists(dir / "out"));
}

// `mesh box` with a stand-in gmsh that sleeps, stopped by SIGTERM: the CLI kills gmsh, removes
/// Waits (at most 20 s) until a run's steps.csv has grown past its first few steps.
void wait_until_steps_written(const fs::path& csv) {
  using Clock = std::chrono::steady_clock;
  for (const auto deadline = Clock::now() + std::chrono::seconds(20); Clock::now() < deadline;) {
    std::error_code ec;
    if (fs::exists(csv) && fs::file_size(csv, ec) > 4096) return;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
}

// gmsh's work folder and ends by SIGTERM (what the caller asked for), leaving nothing behind.
TEST(Cli, RunStoppedBySigtermWritesItsResultsMarkedInterrupted) {
  const fs::path dir = scratch("run_sigterm");
  const fs::path out = dir / "out";
  const std::string scenario = (fs::path(ISONEEDLE_SOURCE_DIR) / "tests/data/scenarios/held_tet.jsonc").string();
  const pid_t cli = spawn_cli({"run", scenario, "--duration", "20000", "--out", out.string()});
  ASSERT_GT(cli, 0);
  wait_until_steps_written(out / "steps.csv");  // the run has made some steps, then stop it
  ::kill(cli, SIGTERM);
  int status = 0;
  ASSERT_EQ(::waitpid(cli, &status, 0), cli);
  EXPECT_TRUE(WIFSIGNALED(status) && WTERMSIG(status) == SIGTERM) << "status " << status;
  ASSERT_TRUE(fs::exists(out / "summary.json")) << "the interrupted run left no summary";
  const nlohmann::json summary = nlohmann::json::parse(std::ifstream(out / "summary.json"));
  EXPECT_EQ(summary["status"], "interrupted");
  const int steps = summary["steps"].get<int>();
  EXPECT_GT(steps, 0);
  EXPECT_LT(steps, summary["planned_steps"].get<int>());
  std::ifstream csv(out / "steps.csv");
  int lines = 0;
  for (std::string line; std::getline(csv, line);) ++lines;
  EXPECT_EQ(lines, steps + 1) << "steps.csv (header + one line per step) and summary.json disagree";
}

TEST(Cli, StudyStoppedBySigintWritesNoSummary) {
  // A study of long runs, stopped once its run has made some steps: the run in flight ends after
  // its step with its own interrupted summary, no further run starts, the study writes no summary
  // and the CLI ends by SIGINT.
  const fs::path dir = scratch("study_sigint");
  const fs::path out = dir / "out";
  const std::string scenario = (fs::path(ISONEEDLE_SOURCE_DIR) / "tests/data/scenarios/held_tet.jsonc").string();
  const pid_t cli = spawn_cli({"study", scenario, "--methods", "none", "--trials", "3", "--jobs", "1", "--duration", "20000",
                               "--no-plots", "--out", out.string()});
  ASSERT_GT(cli, 0);
  const fs::path first = out / "runs" / "held_tet" / "none" / "trial_0";
  wait_until_steps_written(first / "steps.csv");
  ::kill(cli, SIGINT);
  int status = 0;
  ASSERT_EQ(::waitpid(cli, &status, 0), cli);
  EXPECT_TRUE(WIFSIGNALED(status) && WTERMSIG(status) == SIGINT) << "status " << status;
  EXPECT_FALSE(fs::exists(out / "summary.json")) << "an interrupted study must not report results";
  ASSERT_TRUE(fs::exists(first / "summary.json"));
  EXPECT_EQ(nlohmann::json::parse(std::ifstream(first / "summary.json"))["status"], "interrupted");
  EXPECT_FALSE(fs::exists(out / "runs" / "held_tet" / "none" / "trial_1")) << "no run may start after the stop";
}

TEST(Cli, MeshBoxStoppedBySigtermLeavesNoGmshAndNoWorkFolder) {
  const fs::path dir = scratch("mesh_box_sigterm");
  fs::create_directories(dir / "tmp");
  const fs::path pid_file = dir / "gmsh.pid";
  const fs::path gmsh = dir / "gmsh_sleeps";
  std::ofstream(gmsh) << "#!/bin/sh\necho $$ > '" << pid_file.string() << ".part'\nmv '" << pid_file.string() << ".part' '"
                      << pid_file.string() << "'\nexec sleep 30\n";
  fs::permissions(gmsh, fs::perms::owner_all);
  const pid_t cli = spawn_cli({"mesh", "box", "--lo", "0,0,0", "--hi", "1,1,1", "-n", "100", "-o", (dir / "box.msh").string(),
                              "--gmsh", gmsh.string()},
                             (dir / "tmp").string());
  ASSERT_GT(cli, 0);
  using Clock = std::chrono::steady_clock;
  pid_t gmsh_pid = 0;
  for (const auto deadline = Clock::now() + std::chrono::seconds(20); gmsh_pid == 0 && Clock::now() < deadline;) {
    std::ifstream in(pid_file);
    long pid = 0;
    if (in >> pid) gmsh_pid = static_cast<pid_t>(pid);
    else std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  ::kill(cli, SIGTERM);
  int status = 0;
  const auto stopped = Clock::now();
  ASSERT_EQ(::waitpid(cli, &status, 0), cli);
  EXPECT_LT(std::chrono::duration<double>(Clock::now() - stopped).count(), 2.0);
  ASSERT_GT(gmsh_pid, 0) << "the stand-in gmsh never started";
  EXPECT_TRUE(WIFSIGNALED(status) && WTERMSIG(status) == SIGTERM) << "status " << status;
  const bool gmsh_alive = ::kill(gmsh_pid, 0) == 0;
  EXPECT_FALSE(gmsh_alive) << "gmsh " << gmsh_pid << " outlived the CLI";
  if (gmsh_alive) ::kill(gmsh_pid, SIGKILL);
  EXPECT_TRUE(fs::is_empty(dir / "tmp")) << "gmsh's work folder was left in " << (dir / "tmp");
  EXPECT_FALSE(fs::exists(dir / "box.msh"));
}

}  // namespace
