// libFuzzer target: parse_scenario on arbitrary text. Any input must either give a Scenario or throw
// isoneedle::InputError (naming the file and the JSON pointer); any other exception, a hang or a
// sanitizer report is a bug. Mesh paths resolve against tests/data/scenarios (they are only
// stat()ed by the parser, never read).
#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <string>

#include "isoneedle/core/error.hpp"
#include "isoneedle/host/scenario.hpp"

#ifndef ISONEEDLE_FUZZ_SCENARIO_DIR
#error "ISONEEDLE_FUZZ_SCENARIO_DIR must name tests/data/scenarios"
#endif

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  try {
    const isoneedle::host::Scenario s =
        isoneedle::host::parse_scenario(text, "fuzz.jsonc", std::filesystem::path(ISONEEDLE_FUZZ_SCENARIO_DIR));
    // What the parser accepts must hold what it promises.
    if (!(s.duration > 0) || !(s.integration.time_step > 0) || s.tissues.empty()) __builtin_trap();
  } catch (const isoneedle::InputError&) {
  }
  return 0;
}
