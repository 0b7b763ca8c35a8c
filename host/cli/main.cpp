// The isoneedle command-line tool.
#include <CLI/CLI.hpp>
#include <cstdio>
#include <exception>

int main(int argc, char** argv) {
  CLI::App app{"isoneedle — flexible needle steering by inverse FE simulation with isolated objective constraints"};
  app.set_version_flag("--version", ISONEEDLE_VERSION);
  app.require_subcommand(1);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  }
  return 0;
}
