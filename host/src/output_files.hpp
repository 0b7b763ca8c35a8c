#pragma once
// Output folders and files of the runs (private to host/): failures are InputErrors naming the path.
#include <filesystem>
#include <fstream>
#include <string>
#include <string_view>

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

/// What a failed write says: the cause is not kept by the stream.
inline constexpr const char* write_failed = "writing failed (no space left on the device, or an I/O error)";

/// Throws InputError(path) when a write into `out` has failed so far (e.g. after each row of a long run).
inline void check_output_file(const std::ofstream& out, const std::filesystem::path& path) {
  if (!out) throw InputError(path.string(), write_failed);
}

/// Flushes and closes `out`, then throws InputError(path) if any write, the flush or the close failed.
inline void close_output_file(std::ofstream& out, const std::filesystem::path& path) {
  out.flush();
  out.close();
  if (out.fail()) throw InputError(path.string(), write_failed);
}

/// Writes `text` to `path` atomically: into `path`.tmp, flushed, closed and checked, then renamed
/// over `path` (a reader sees the old file or the complete new one, never a part). On failure the
/// .tmp file is removed and InputError names the file that failed.
inline void write_file_atomically(const std::filesystem::path& path, std::string_view text) {
  const std::filesystem::path tmp = path.string() + ".tmp";
  std::error_code ec;
  try {
    std::ofstream out = open_output_file(tmp);
    out.write(text.data(), static_cast<std::streamsize>(text.size()));
    close_output_file(out, tmp);
  } catch (...) {
    std::filesystem::remove(tmp, ec);
    throw;
  }
  std::filesystem::rename(tmp, path, ec);
  if (ec) {
    std::error_code ignored;
    std::filesystem::remove(tmp, ignored);
    throw InputError(path.string(), "cannot rename " + tmp.filename().string() + " into place: " + ec.message());
  }
}

/// Removes `path` if it exists (a result of an earlier run that must not pass for this run's).
inline void remove_stale_output(const std::filesystem::path& path) {
  std::error_code ec;
  std::filesystem::remove(path, ec);
  if (ec && ec != std::errc::no_such_file_or_directory)
    throw InputError(path.string(), "cannot remove the result of an earlier run: " + ec.message());
}

}  // namespace isoneedle::host::detail
