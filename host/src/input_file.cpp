// Reading untrusted input files whole (see input_file.hpp).
#include "input_file.hpp"

#include <fcntl.h>
#include <fmt/format.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <charconv>
#include <cstdlib>
#include <cstring>
#include <system_error>

#include "isoneedle/core/error.hpp"

namespace isoneedle::host::detail {
namespace {

namespace fs = std::filesystem;

/// Closes a file descriptor on every exit path.
class FileDescriptor {
public:
  explicit FileDescriptor(int fd) : m_fd(fd) {}
  ~FileDescriptor() {
    if (m_fd >= 0) ::close(m_fd);
  }
  FileDescriptor(const FileDescriptor&) = delete;
  FileDescriptor& operator=(const FileDescriptor&) = delete;
  int get() const { return m_fd; }

private:
  int m_fd;
};

fs::file_type type_of(mode_t mode) {
  if (S_ISREG(mode)) return fs::file_type::regular;
  if (S_ISDIR(mode)) return fs::file_type::directory;
  if (S_ISFIFO(mode)) return fs::file_type::fifo;
  if (S_ISCHR(mode)) return fs::file_type::character;
  if (S_ISBLK(mode)) return fs::file_type::block;
  if (S_ISSOCK(mode)) return fs::file_type::socket;
  return fs::file_type::unknown;
}

[[noreturn]] void fail_not_regular(const fs::path& file, std::string_view kind, fs::file_type type) {
  throw InputError(file.string(), fmt::format("not a regular file ({}); expected a {}", describe_file_type(type), kind));
}

/// "2147483648 bytes (2 GiB)" for whole GiB / MiB / KiB, else "N bytes".
std::string bytes_text(std::uint64_t n) {
  const char* units[] = {"GiB", "MiB", "KiB"};
  const int shifts[] = {30, 20, 10};
  for (int k = 0; k < 3; ++k)
    if (n >= (std::uint64_t{1} << shifts[k]) && n % (std::uint64_t{1} << shifts[k]) == 0)
      return fmt::format("{} bytes ({} {})", n, n >> shifts[k], units[k]);
  return fmt::format("{} bytes", n);
}

[[noreturn]] void fail_too_large(const fs::path& file, std::string_view kind, std::uint64_t size, std::uint64_t limit,
                                 std::uint64_t default_limit, bool grew) {
  const bool from_environment = std::getenv(max_input_bytes_variable) != nullptr;
  throw InputError(file.string(),
                   fmt::format("the {} is {}{} bytes, above the limit of {}, {}; set the environment variable "
                               "{} to a larger number of bytes to read it",
                               kind, grew ? "at least " : "", size, bytes_text(limit),
                               from_environment ? fmt::format("set by {} (the default is {})", max_input_bytes_variable,
                                                              bytes_text(default_limit))
                                                : fmt::format("the default for a {}", kind),
                               max_input_bytes_variable));
}

}  // namespace

std::string describe_file_type(fs::file_type type) {
  switch (type) {
    case fs::file_type::regular: return "a regular file";
    case fs::file_type::directory: return "a directory";
    case fs::file_type::fifo: return "a FIFO (named pipe)";
    case fs::file_type::character: return "a character device";
    case fs::file_type::block: return "a block device";
    case fs::file_type::socket: return "a socket";
    case fs::file_type::symlink: return "a symbolic link";
    case fs::file_type::not_found: return "nothing (not found)";
    default: return "a special file";
  }
}

std::uint64_t input_size_limit(std::uint64_t default_limit) {
  const char* text = std::getenv(max_input_bytes_variable);
  if (text == nullptr) return default_limit;
  const std::string_view value(text);
  std::uint64_t limit = 0;
  const auto [end, ec] = std::from_chars(value.data(), value.data() + value.size(), limit);
  if (value.empty() || ec != std::errc() || end != value.data() + value.size() || limit == 0)
    throw InputError(max_input_bytes_variable,
                     fmt::format("expected a whole number of bytes >= 1 (the size limit of input files), got '{}'", value));
  return limit;
}

std::string read_input_file(const fs::path& file, std::string_view kind, std::uint64_t default_limit) {
  const std::uint64_t limit = input_size_limit(default_limit);

  // 1. The type, from the path alone (symbolic links followed): nothing is opened yet.
  std::error_code ec;
  const fs::file_status status = fs::status(file, ec);
  if (ec) throw InputError(file.string(), fmt::format("cannot open the {} for reading: {}", kind, ec.message()));
  if (status.type() != fs::file_type::regular) fail_not_regular(file, kind, status.type());

  // 2. Open without blocking (the path may have been replaced by a FIFO since) and without becoming
  //    a controlling terminal, then check the opened file itself.
  const FileDescriptor fd(::open(file.c_str(), O_RDONLY | O_CLOEXEC | O_NOCTTY | O_NONBLOCK));
  if (fd.get() < 0) {
    const int error = errno;
    throw InputError(file.string(), fmt::format("cannot open the {} for reading: {}", kind, std::strerror(error)));
  }
  struct stat info {};
  if (::fstat(fd.get(), &info) != 0) {
    const int error = errno;
    throw InputError(file.string(), fmt::format("cannot examine the {}: {}", kind, std::strerror(error)));
  }
  if (!S_ISREG(info.st_mode)) fail_not_regular(file, kind, type_of(info.st_mode));
  const auto size = static_cast<std::uint64_t>(info.st_size);
  if (size > limit) fail_too_large(file, kind, size, limit, default_limit, false);

  // 3. Read it, never more than limit + 1 bytes (a file that grows while it is read).
  std::string bytes(static_cast<std::size_t>(size), '\0');
  std::size_t got = 0;
  for (;;) {
    if (got == bytes.size()) {
      if (bytes.size() > limit) break;
      bytes.resize(static_cast<std::size_t>(std::min<std::uint64_t>(limit + 1, bytes.size() + 65536)));
    }
    const ssize_t n = ::read(fd.get(), bytes.data() + got, bytes.size() - got);
    if (n < 0) {
      if (errno == EINTR) continue;
      const int error = errno;
      throw InputError(file.string(), fmt::format("read error in the {}: {}", kind, std::strerror(error)));
    }
    if (n == 0) break;
    got += static_cast<std::size_t>(n);
  }
  bytes.resize(got);
  if (got > limit) fail_too_large(file, kind, got, limit, default_limit, true);
  return bytes;
}

}  // namespace isoneedle::host::detail
