#pragma once
/// The robot bridge over UDP (docs/bridge.md): a socket bound to a numeric address, and the loop
/// that answers each datagram with RobotBridge::handle's reply to its sender. POSIX sockets only.
#include <atomic>
#include <cstdint>
#include <functional>
#include <string>

#include "isoneedle/host/robot_bridge.hpp"

namespace isoneedle::host {

/// The port `isoneedle serve` listens on when none is given.
inline constexpr int bridge_default_port = 7536;

struct BridgeServerOptions {
  /// A numeric IPv4 or IPv6 address to bind: the loopback by default, so only programs on this
  /// machine reach the server; anything else (e.g. "0.0.0.0") is a deliberate choice.
  std::string bind = "127.0.0.1";
  /// UDP port, 0 to 65535; 0: the system chooses a free one (on_listening tells which).
  int port = bridge_default_port;
  /// Stop after this many datagrams (any, rejected ones included); 0: no limit.
  std::uint64_t max_messages = 0;
  /// Stop once the control loop has made this many steps; 0: no limit.
  int max_steps = 0;
  /// Polled at least every 100 ms (and after every datagram): the loop ends when it is set.
  const std::atomic<bool>* stop = nullptr;
  /// Called once the socket is bound, with the address and the port actually bound.
  std::function<void(const std::string& address, int port)> on_listening;
  /// Called after every datagram with the reply sent (for logging rejections).
  std::function<void(const BridgeReply& reply)> on_reply;
};

/// Why serve_bridge returned.
enum class BridgeStopReason { stop_requested, max_messages, max_steps };
const char* to_string(BridgeStopReason reason);

struct BridgeServerResult {
  BridgeStopReason reason = BridgeStopReason::stop_requested;
  std::uint64_t send_failures = 0;  ///< replies the system did not send (the sender's address unreachable, …)
  std::string last_send_error;      ///< the last such failure's system message
};

/// True when `address` is a loopback address (127.0.0.0/8 or ::1). Throws InputError("--bind", …)
/// when it is not a numeric IPv4 or IPv6 address.
bool is_loopback_address(const std::string& address);

/// Binds the socket and answers datagrams until a stop condition holds. Throws InputError naming
/// --bind (not a numeric address) or --port (out of range, or the system refuses to bind it:
/// in use, not permitted); the socket is closed on return and on a throw.
BridgeServerResult serve_bridge(RobotBridge& bridge, const BridgeServerOptions& options);

}  // namespace isoneedle::host
