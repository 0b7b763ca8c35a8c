#include <fmt/format.h>

#include <memory>

#include "commands.hpp"
#include "stop_on_signals.hpp"
#include "isoneedle/host/run_view.hpp"

namespace isoneedle::cli {

void add_view_command(CLI::App& app) {
  auto options = std::make_shared<host::ViewOptions>();
  auto run_dir = std::make_shared<std::string>();
  CLI::App* cmd = app.add_subcommand(
      "view", "The 3D picture of a run written with --vtu: RUN_DIR/view.png (and view.gif with --gif)");
  cmd->add_option("run_dir", *run_dir, "A run's output folder (isoneedle run --vtu --out RUN_DIR)")->required();
  cmd->add_option("--frame", options->frame, "Frame to draw (negative: from the end)")->capture_default_str();
  cmd->add_flag("--gif", options->gif, "Also write view.gif, an animation of the frames (at most 40; needs Pillow)");
  cmd->add_option("--python", options->python, "The python3 (with matplotlib, numpy and meshio) that draws")
      ->capture_default_str();
  cmd->callback([options, run_dir] {
    options->run_dir = *run_dir;
    const StopOnSignals signals;
    options->stop = StopOnSignals::flag();
    fmt::print("3D picture written to {}\n", host::write_view(*options).string());
    if (options->gif) fmt::print("animation written to {}\n", (options->run_dir / "view.gif").string());
  });
}

}  // namespace isoneedle::cli
