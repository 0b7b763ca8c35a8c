#pragma once
// A full disk, injected: while alive, files of this process may not grow past `bytes`
// (RLIMIT_FSIZE, with SIGXFSZ ignored so that a write past it fails with EFBIG).
#include <sys/resource.h>

#include <csignal>

namespace isoneedle::test {

class FileSizeLimit {
public:
  explicit FileSizeLimit(rlim_t bytes) {
    getrlimit(RLIMIT_FSIZE, &m_saved);
    m_handler = std::signal(SIGXFSZ, SIG_IGN);
    rlimit limit = m_saved;
    limit.rlim_cur = bytes;
    setrlimit(RLIMIT_FSIZE, &limit);
  }
  ~FileSizeLimit() {
    setrlimit(RLIMIT_FSIZE, &m_saved);
    std::signal(SIGXFSZ, m_handler);
  }
  FileSizeLimit(const FileSizeLimit&) = delete;
  FileSizeLimit& operator=(const FileSizeLimit&) = delete;

private:
  rlimit m_saved{};
  void (*m_handler)(int) = nullptr;
};

}  // namespace isoneedle::test
