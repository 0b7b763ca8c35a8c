#include "commands.hpp"

namespace isoneedle::cli {
void add_mesh_commands(CLI::App& app) { (void)app; }
}  // namespace isoneedle::cli
