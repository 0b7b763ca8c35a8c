// libFuzzer target: read_mesh(path), the entry a scenario's mesh path takes. The first input byte
// chooses the file name's extension (the four formats in either case, and names the dispatcher must
// reject) and the size limit (ISONEEDLE_MAX_INPUT_BYTES unset, or a few hundred bytes, so that the
// limit's message is reached); the rest is the file's content, written to a private temporary
// file. Only InputError may escape, and a mesh that comes back must be structurally valid.
#include <unistd.h>

#include <array>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <string_view>
#include <system_error>

#include "isoneedle/core/error.hpp"
#include "isoneedle/core/mesh_check.hpp"
#include "isoneedle/host/mesh_reader.hpp"

namespace {

namespace fs = std::filesystem;

constexpr std::array<std::string_view, 12> extensions = {
    ".msh", ".vtk", ".vtu", ".obj", ".MSH", ".Vtk", ".VTU", ".OBJ", ".stl", "", ".msh.gz", "."};

/// A folder of this process's own under the system's temporary directory, removed at exit.
const fs::path& scratch_folder() {
  static const fs::path folder = [] {
    std::string pattern = (fs::temp_directory_path() / "isoneedle-fuzz-XXXXXX").string();
    if (::mkdtemp(pattern.data()) == nullptr) {
      std::perror("fuzz_read_mesh_file: mkdtemp");
      std::abort();
    }
    std::atexit([] {
      std::error_code ignored;
      fs::remove_all(scratch_folder(), ignored);
    });
    return fs::path(pattern);
  }();
  return folder;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size == 0) return 0;
  const std::uint8_t choice = data[0];
  const std::string_view content(reinterpret_cast<const char*>(data + 1), size - 1);
  const fs::path file = scratch_folder() / (std::string("mesh") + std::string(extensions[choice % extensions.size()]));
  if (std::FILE* f = std::fopen(file.c_str(), "wb")) {
    const bool written = std::fwrite(content.data(), 1, content.size(), f) == content.size();
    if (std::fclose(f) != 0 || !written) std::abort();
  } else {
    std::abort();
  }
  if (choice & 0x80) {
    ::setenv("ISONEEDLE_MAX_INPUT_BYTES", "300", 1);
  } else {
    ::unsetenv("ISONEEDLE_MAX_INPUT_BYTES");
  }
  try {
    const isoneedle::Mesh mesh = isoneedle::host::read_mesh(file);
    if (!isoneedle::check_mesh_structure(mesh).ok()) __builtin_trap();
    // An accepted file is within the limit in force.
    if ((choice & 0x80) && content.size() > 300) __builtin_trap();
  } catch (const isoneedle::InputError&) {
  }
  return 0;
}
