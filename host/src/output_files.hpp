#pragma once
// Output folders and files of the runs (private to host/): failures are InputErrors naming the path.
#include <filesystem>
#include <fstream>

#include "isoneedle/core/error.hpp"

namespace isoneedle::host::detail {

inline void create_output_folder(const std::filesystem::path& dir) {
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) throw InputError(dir.string(), "cannot create output folder: " + ec.message());
}

inline std::ofstream open_output_file(const std::filesystem::path& path) {
  std::ofstream out(path);
  if (!out) throw InputError(path.string(), "cannot open for writing");
  return out;
}

}  // namespace isoneedle::host::detail
