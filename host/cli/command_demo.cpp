#include <fmt/format.h>

#include <memory>
#include <nlohmann/json.hpp>

#include "commands.hpp"
#include "isoneedle/host/foundation_demo.hpp"

namespace isoneedle::cli {

void add_demo_command(CLI::App& app) {
  struct Args {
    std::string out = "out/demo";
    host::FoundationDemoOptions options;
    bool no_frames = false;
  };
  auto args = std::make_shared<Args>();
  CLI::App* cmd = app.add_subcommand("demo", "Needle cantilever and tissue block settling under gravity (foundation demo)");
  cmd->add_option("--out", args->out, "Output folder")->capture_default_str();
  cmd->add_option("--duration", args->options.duration, "Simulated time in seconds")->capture_default_str();
  cmd->add_flag("--no-frames", args->no_frames, "Do not write VTU/PVD frames");
  cmd->callback([args] {
    args->options.write_frames = !args->no_frames;
    const nlohmann::json s = host::run_foundation_demo(args->out, args->options);
    fmt::print("needle tip deflection {:.4f} mm (static reference {:.4f} mm, {:+.2f} %)\n",
               s["needle"]["tip_deflection_mm"].get<double>(), s["needle"]["reference_static_deflection_mm"].get<double>(),
               100 * s["needle"]["relative_difference"].get<double>());
    fmt::print("tissue top settlement {:.4f} mm (static reference {:.4f} mm, {:+.2f} %)\n",
               s["tissue"]["top_settlement_mm"].get<double>(), s["tissue"]["reference_static_settlement_mm"].get<double>(),
               100 * s["tissue"]["relative_difference"].get<double>());
    fmt::print("results written to {}\n", args->out);
  });
}

}  // namespace isoneedle::cli
