#pragma once
// Reading untrusted input files whole (private to host/): the mesh readers and the scenario loader.
// A path must name a regular file (symbolic links followed): directories, FIFOs, devices and sockets
// are rejected from their std::filesystem::status, before anything opens them, so a FIFO cannot
// block and /dev/zero cannot be read forever. The size is capped (ISONEEDLE_MAX_INPUT_BYTES
// overrides the caller's default). Failures are InputErrors whose where() is the path.
#include <cstdint>
#include <filesystem>
#include <string>
#include <string_view>

namespace isoneedle::host::detail {

/// The environment variable that overrides every input size limit (a whole number of bytes >= 1).
inline constexpr const char* max_input_bytes_variable = "ISONEEDLE_MAX_INPUT_BYTES";

/// "a directory", "a FIFO (named pipe)", "a character device", ... for a non-regular file type.
std::string describe_file_type(std::filesystem::file_type type);

/// The size limit in bytes: ISONEEDLE_MAX_INPUT_BYTES when set, else `default_limit`. Throws
/// InputError(where() = "ISONEEDLE_MAX_INPUT_BYTES") for a value that is not a whole number >= 1.
std::uint64_t input_size_limit(std::uint64_t default_limit);

/// The bytes of `file`, described in messages as `kind` (e.g. "mesh file"). Throws InputError
/// (where() = file) when the path cannot be examined or opened (with the system's reason, e.g.
/// "No such file or directory", "Permission denied"), is not a regular file ("not a regular file
/// (a FIFO (named pipe)); expected a mesh file"), is larger than input_size_limit(default_limit)
/// (the message names the limit and the variable that raises it), or cannot be read.
std::string read_input_file(const std::filesystem::path& file, std::string_view kind, std::uint64_t default_limit);

}  // namespace isoneedle::host::detail
