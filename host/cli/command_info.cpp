#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <memory>
#include <vector>

#include "commands.hpp"
#include "isoneedle/core/error.hpp"
#include "isoneedle/host/insertion_simulation.hpp"
#include "isoneedle/host/scenario.hpp"
#include "isoneedle/host/backend_factory.hpp"
#include "isoneedle/host/blas.hpp"
#include "isoneedle/host/version.hpp"
#ifdef ISONEEDLE_HAVE_GPU
#include "isoneedle/gpu/vulkan_context.hpp"
#endif

namespace isoneedle::cli {
namespace {

/// The shipped quickstart scenario: installed beside the tool, else in the source tree it was built from.
std::filesystem::path quickstart_scenario() {
  for (const std::filesystem::path& dir : {std::filesystem::path(ISONEEDLE_INSTALLED_SCENARIO_DIR),
                                          std::filesystem::path(ISONEEDLE_SOURCE_DIR) / "scenarios"}) {
    std::error_code ec;
    if (std::filesystem::is_regular_file(dir / "quickstart.jsonc", ec)) return dir / "quickstart.jsonc";
  }
  throw InputError("--selftest", fmt::format("the shipped quickstart.jsonc is neither in {} nor in {}/scenarios: give "
                                             "--scenario",
                                             ISONEEDLE_INSTALLED_SCENARIO_DIR, ISONEEDLE_SOURCE_DIR));
}

/// `info --selftest`: 2 s of the quickstart (contact at once, the gel punctured at 0.76 s) with the
/// asynchronous factor update, checked for its events, and its step times against the 20 ms of a
/// 50 Hz loop. The speed is reported, not judged: a slow machine is no failure.
void selftest(const std::filesystem::path& file) {
  host::Scenario scenario = host::load_scenario(file);
  scenario.factor_update.mode = host::FactorUpdateMode::async;
  scenario.output.vtu = false;
  host::InsertionSimulation simulation(scenario);
  const int steps = static_cast<int>(std::lround(2.0 / scenario.integration.time_step));
  std::vector<double> times;
  double first_contact = -1, puncture = -1;
  for (int k = 0; k < steps; ++k) {
    const host::StepReport& r = simulation.step();
    times.push_back(r.times.total());
    if (first_contact < 0 && r.constraint_count > 0) first_contact = r.time;
    for (const auto& e : r.events)
      if (puncture < 0 && e.kind == StepEvent::Kind::puncture) puncture = r.time;
  }
  const host::StepReport& last = simulation.last_report();
  fmt::print("selftest: {} for {} steps ({} s), {} factor update, {} backend\n", file.string(), steps, steps * scenario.integration.time_step,
             "async", simulation.backend_name());
  fmt::print("  first contact row at {:.2f} s, puncture at {:.2f} s, tip-target distance at 2 s {:.3f} mm\n", first_contact,
             puncture, 1e3 * last.tip_target_distance);
  std::sort(times.begin(), times.end());
  const auto at = [&times](double p) { return times[static_cast<std::size_t>(p * static_cast<double>(times.size() - 1))]; };
  const double p50 = at(0.5);
  fmt::print("  step p50 {:.2f} ms, p99 {:.2f} ms, max {:.2f} ms: {} the 20 ms of a 50 Hz control loop on this machine\n", p50,
             at(0.99), times.back(), p50 <= 20.0 ? "within" : "OVER");
  if (!(first_contact >= 0 && first_contact <= 0.2) || !(puncture >= 0 && puncture <= 1.0) ||
      !std::isfinite(last.tip_target_distance) || last.tip_target_distance > 1e-3)
    throw Error("selftest failed: expected contact within 0.2 s, the gel punctured within 1 s and the tip within 1 mm of the "
                "target at 2 s");
  fmt::print("selftest passed\n");
}

}  // namespace

void add_info_command(CLI::App& app) {
  CLI::App* cmd = app.add_subcommand("info", "Version, BLAS in use, and the Vulkan devices");
  auto run_selftest = std::make_shared<bool>(false);
  auto scenario = std::make_shared<std::string>();
  cmd->add_flag("--selftest", *run_selftest,
                "Also run the quickstart scenario for 2 s: its events checked, its step time against the 20 ms of 50 Hz");
  cmd->add_option("--scenario", *scenario, "With --selftest: the scenario to run (default: the shipped quickstart.jsonc)");
  cmd->callback([run_selftest, scenario] {
    fmt::print("isoneedle {}\n", host::version());
    fmt::print("BLAS: {}{}\n", host::blas_vendor(),
               host::blas_is_optimized() ? "" : "  (reference BLAS: CHOLMOD's supernodal factorization will be 3.5-5x slower; install libopenblas0-pthread)");
#ifdef ISONEEDLE_HAVE_GPU
    try {
      const auto devices = gpu::list_devices();
      if (devices.empty()) fmt::print("Vulkan: no device\n");
      for (const auto& d : devices)
        fmt::print("Vulkan device {}: {} ({}), API {}, fp64 {}, {}{}\n", d.index, d.name, d.type, d.api_version,
                   d.shader_float64 ? "yes" : "no", d.usable ? "usable" : "NOT usable: ", d.unusable_reason);
    } catch (const Error& e) {
      fmt::print("Vulkan: unavailable ({})\n", e.what());
    }
#else
    fmt::print("Vulkan: not built (ISONEEDLE_BUILD_GPU=OFF)\n");
#endif
    std::string reason;
    fmt::print("--backend auto would use: {}\n", host::vulkan_available(&reason) ? "vulkan" : "cpu (" + reason + ")");
    if (!scenario->empty() && !*run_selftest) throw InputError("--scenario", "needs --selftest");
    if (*run_selftest) selftest(scenario->empty() ? quickstart_scenario() : std::filesystem::path(*scenario));
  });
}

}  // namespace isoneedle::cli
