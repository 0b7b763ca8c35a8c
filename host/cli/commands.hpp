#pragma once
// Each file command_<name>.cpp adds one group of subcommands to the isoneedle CLI.
#include <CLI/CLI.hpp>

namespace isoneedle::cli {

/// `isoneedle mesh info|make|box|skin|convert`.
void add_mesh_commands(CLI::App& app);
/// `isoneedle demo`: the foundation demo (needle cantilever, tissue block under gravity).
void add_demo_command(CLI::App& app);

/// `isoneedle run SCENARIO`, `isoneedle export-system SCENARIO --step K` and
/// `isoneedle study SCENARIO...` (trials × methods, aggregated, with figures).
void add_run_commands(CLI::App& app);
/// `isoneedle view RUN_DIR`: the 3D picture of a run's VTU frames.
void add_view_command(CLI::App& app);
/// `isoneedle serve SCENARIO`: a ControlLoop behind the robot bridge's UDP protocol (docs/bridge.md).
void add_serve_command(CLI::App& app);
/// `isoneedle info`: version, BLAS, Vulkan devices.
void add_info_command(CLI::App& app);

/// Exit code for bad input (a file, a scenario, a parameter, a malformed command line, an output
/// file that cannot be written: every InputError); 1 is reserved for internal errors.
inline constexpr int exit_bad_input = 2;

}  // namespace isoneedle::cli
