#include <fmt/format.h>

#include "commands.hpp"
#include "isoneedle/host/backend_factory.hpp"
#include "isoneedle/host/blas.hpp"
#include "isoneedle/host/version.hpp"
#ifdef ISONEEDLE_HAVE_GPU
#include "isoneedle/core/error.hpp"
#include "isoneedle/gpu/vulkan_context.hpp"
#endif

namespace isoneedle::cli {

void add_info_command(CLI::App& app) {
  CLI::App* cmd = app.add_subcommand("info", "Version, BLAS in use, and the Vulkan devices");
  cmd->callback([] {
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
  });
}

}  // namespace isoneedle::cli
