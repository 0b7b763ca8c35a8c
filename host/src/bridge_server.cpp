// The robot bridge's UDP loop: see bridge_server.hpp.
#include "isoneedle/host/bridge_server.hpp"

#include <arpa/inet.h>
#include <fmt/format.h>
#include <netdb.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <string_view>
#include <utility>
#include <vector>

#include "isoneedle/core/error.hpp"

namespace isoneedle::host {
namespace {

/// How long one wait for a datagram lasts before the stop flag is looked at again, ms.
constexpr int k_poll_ms = 100;
/// The receive buffer: larger than any UDP payload (65 507 bytes over IPv4), so a datagram is
/// never cut and an oversized one is seen whole (and rejected by its size).
constexpr std::size_t k_receive_bytes = 65536;

/// The numeric address `text` (no name lookup), or an InputError naming --bind.
struct addrinfo* numeric_address(const std::string& text, int port) {
  struct addrinfo hints {};
  hints.ai_family = AF_UNSPEC;
  hints.ai_socktype = SOCK_DGRAM;
  hints.ai_flags = AI_NUMERICHOST | AI_NUMERICSERV | AI_PASSIVE;
  struct addrinfo* found = nullptr;
  if (getaddrinfo(text.c_str(), std::to_string(port).c_str(), &hints, &found) != 0 || found == nullptr)
    throw InputError("--bind", "expected a numeric IPv4 or IPv6 address (e.g. 127.0.0.1, ::1, 0.0.0.0), got '" +
                                   printable(text, 64) + "'");
  return found;
}

/// A socket that closes itself.
class Socket {
public:
  explicit Socket(int fd) : m_fd(fd) {}
  ~Socket() {
    if (m_fd >= 0) ::close(m_fd);
  }
  Socket(const Socket&) = delete;
  Socket& operator=(const Socket&) = delete;
  int fd() const { return m_fd; }

private:
  int m_fd;
};

/// Binds a UDP socket to `address`:`port`; returns it and the port bound.
std::pair<int, int> bind_socket(const std::string& address, int port) {
  if (port < 0 || port > 65535) throw InputError("--port", fmt::format("expected a port from 0 to 65535, got {}", port));
  struct addrinfo* info = numeric_address(address, port);
  const int fd = ::socket(info->ai_family, info->ai_socktype | SOCK_CLOEXEC, info->ai_protocol);
  if (fd < 0) {
    const int error = errno;
    freeaddrinfo(info);
    throw Error(fmt::format("cannot open a UDP socket: {}", std::strerror(error)));
  }
  const int bound = ::bind(fd, info->ai_addr, info->ai_addrlen);
  const int bind_error = errno;
  freeaddrinfo(info);
  if (bound != 0) {
    ::close(fd);
    throw InputError("--port", fmt::format("cannot bind UDP {}:{}: {}", address, port, std::strerror(bind_error)));
  }
  struct sockaddr_storage local {};
  socklen_t length = sizeof local;
  ::getsockname(fd, reinterpret_cast<struct sockaddr*>(&local), &length);
  const int actual = local.ss_family == AF_INET6 ? ntohs(reinterpret_cast<struct sockaddr_in6*>(&local)->sin6_port)
                                                 : ntohs(reinterpret_cast<struct sockaddr_in*>(&local)->sin_port);
  return {fd, actual};
}

bool stop_condition(const RobotBridge& bridge, const BridgeServerOptions& o, BridgeStopReason& reason) {
  if (o.stop && o.stop->load()) {
    reason = BridgeStopReason::stop_requested;
    return true;
  }
  if (o.max_messages > 0 && bridge.counters().received >= o.max_messages) {
    reason = BridgeStopReason::max_messages;
    return true;
  }
  if (o.max_steps > 0 && bridge.loop().last_output().step >= o.max_steps) {
    reason = BridgeStopReason::max_steps;
    return true;
  }
  return false;
}

}  // namespace

const char* to_string(BridgeStopReason reason) {
  switch (reason) {
    case BridgeStopReason::stop_requested: return "stop requested";
    case BridgeStopReason::max_messages: return "message limit reached";
    case BridgeStopReason::max_steps: return "duration reached";
  }
  return "unknown";
}

bool is_loopback_address(const std::string& address) {
  struct addrinfo* info = numeric_address(address, 0);
  bool loopback = false;
  if (info->ai_family == AF_INET)
    loopback = (ntohl(reinterpret_cast<const struct sockaddr_in*>(info->ai_addr)->sin_addr.s_addr) >> 24) == 127;
  else if (info->ai_family == AF_INET6)
    loopback = IN6_IS_ADDR_LOOPBACK(&reinterpret_cast<const struct sockaddr_in6*>(info->ai_addr)->sin6_addr);
  freeaddrinfo(info);
  return loopback;
}

BridgeServerResult serve_bridge(RobotBridge& bridge, const BridgeServerOptions& options) {
  const auto [fd, port] = bind_socket(options.bind, options.port);
  const Socket socket(fd);
  if (options.on_listening) options.on_listening(options.bind, port);
  BridgeServerResult result;
  std::vector<char> buffer(k_receive_bytes);
  while (!stop_condition(bridge, options, result.reason)) {
    struct pollfd wait {fd, POLLIN, 0};
    const int ready = ::poll(&wait, 1, k_poll_ms);
    if (ready < 0 && errno != EINTR) {
      const int error = errno;
      throw Error(fmt::format("waiting for a datagram failed: {}", std::strerror(error)));
    }
    if (ready <= 0) continue;  // timeout or a signal: look at the stop flag
    struct sockaddr_storage from {};
    socklen_t from_length = sizeof from;
    const ssize_t n = ::recvfrom(fd, buffer.data(), buffer.size(), MSG_TRUNC, reinterpret_cast<struct sockaddr*>(&from),
                                 &from_length);
    if (n < 0) continue;  // EINTR, or an error queued by an earlier send: nothing to answer
    // With MSG_TRUNC, n is the datagram's true length; the buffer holds any UDP payload whole.
    const BridgeReply reply = bridge.handle(std::string_view(buffer.data(), std::min(static_cast<std::size_t>(n), buffer.size())));
    if (from_length > 0 &&
        ::sendto(fd, reply.text.data(), reply.text.size(), 0, reinterpret_cast<struct sockaddr*>(&from), from_length) < 0) {
      ++result.send_failures;
      result.last_send_error = std::strerror(errno);
    }
    if (options.on_reply) options.on_reply(reply);
  }
  return result;
}

}  // namespace isoneedle::host
