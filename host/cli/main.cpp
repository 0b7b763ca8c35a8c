// The isoneedle command-line tool: subcommands live in command_*.cpp.
#include <CLI/CLI.hpp>
#include <exception>
#include <iostream>

#include "commands.hpp"
#include "isoneedle/core/error.hpp"

int main(int argc, char** argv) {
  CLI::App app{"isoneedle — flexible needle steering by inverse FE simulation with isolated objective constraints"};
  app.set_version_flag("--version", ISONEEDLE_VERSION);
  app.require_subcommand(1);
  isoneedle::cli::add_demo_command(app);
  isoneedle::cli::add_mesh_commands(app);
  isoneedle::cli::add_run_commands(app);
  isoneedle::cli::add_view_command(app);
  isoneedle::cli::add_serve_command(app);
  isoneedle::cli::add_info_command(app);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    // --help and --version exit 0; a malformed command line (unknown option, a value that is not a
    // number, a missing argument) is bad input like any other: CLI11's message, exit code 2.
    return app.exit(e) == 0 ? 0 : isoneedle::cli::exit_bad_input;
  } catch (const isoneedle::InputError& e) {
    std::cerr << "isoneedle: error: " << e.what() << '\n';
    return isoneedle::cli::exit_bad_input;
  } catch (const isoneedle::NumericalError& e) {
    // The scenario's system diverged or is not positive definite (e.g. E = 1e300): bad input too.
    std::cerr << "isoneedle: numerical error: " << e.what() << '\n';
    return isoneedle::cli::exit_bad_input;
  } catch (const isoneedle::Error& e) {
    // A failure the library names (gmsh failed, a write failed, a run diverged): not a bug here.
    std::cerr << "isoneedle: error: " << e.what() << '\n';
    return 1;
  } catch (const std::exception& e) {
    std::cerr << "isoneedle: internal error: " << e.what() << '\n';
    return 1;
  }
  return 0;
}
