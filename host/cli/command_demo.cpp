#include "commands.hpp"

namespace isoneedle::cli {
void add_demo_command(CLI::App& app) { (void)app; }
}  // namespace isoneedle::cli
