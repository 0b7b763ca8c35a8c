#pragma once
/// The robot bridge's protocol (docs/bridge.md): versioned JSON messages, one per datagram, between
/// a robot program and a ControlLoop. One measurement in, one reply out per control period. This
/// class parses, validates and encodes; it owns no socket (`isoneedle serve` adds the UDP loop), so
/// every rule is testable on strings. A rejected message changes nothing but the counters: the next
/// valid message gets the reply it would have got without the rejected one.
#include <array>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>

#include "isoneedle/host/control_loop.hpp"

namespace isoneedle::host {

/// The protocol version: every message carries `"v": 1`.
inline constexpr int bridge_protocol_version = 1;
/// The largest datagram accepted, bytes (a measurement takes about 200).
inline constexpr std::size_t bridge_max_datagram_bytes = 8192;
/// The largest sequence number, 2^53 − 1 (every integer up to it is exact in a JSON double).
inline constexpr std::uint64_t bridge_max_seq = (std::uint64_t{1} << 53) - 1;

/// Why a message was rejected, in the order the checks run (docs/bridge.md "Errors").
enum class BridgeRejection {
  too_large,     ///< the datagram is longer than bridge_max_datagram_bytes
  invalid_json,  ///< not one JSON document (syntax, invalid UTF-8, duplicate key, nested too deep)
  non_finite,    ///< a number is NaN or ±Infinity (not JSON) or outside a double's range (1e999)
  version,       ///< "v" is missing or not bridge_protocol_version
  schema,        ///< not an object, unknown "type", a field missing, unknown or of the wrong type
  sequence,      ///< "seq" is not after the last accepted one (a duplicate or out of order)
  measurement,   ///< the ControlLoop rejects the measurement (time not increasing, workspace, quaternion)
  step_failed,   ///< the control loop's step failed (now or at an earlier message): restart the server
};
inline constexpr std::size_t bridge_rejection_count = 8;

/// The reason's wire name: "too_large", "invalid_json", ….
const char* to_string(BridgeRejection reason);

/// What the bridge has handled so far.
struct BridgeCounters {
  std::uint64_t received = 0;  ///< messages handled (every datagram, rejected ones included)
  std::uint64_t accepted = 0;  ///< measurements stepped (one ControlLoop update each)
  std::uint64_t status = 0;    ///< status requests answered
  std::array<std::uint64_t, bridge_rejection_count> rejected{};  ///< per BridgeRejection
  std::uint64_t rejected_total() const;
  std::uint64_t of(BridgeRejection reason) const { return rejected[static_cast<std::size_t>(reason)]; }
};

/// The outcome of one message.
struct BridgeReply {
  std::string text;                          ///< the reply datagram: one JSON document, no newline
  std::optional<BridgeRejection> rejection;  ///< set when the message was rejected (text is an error reply)
  std::string message;                       ///< the rejection's message (empty when accepted)
};

/// The protocol endpoint around one ControlLoop (not thread-safe, like the loop).
class RobotBridge {
public:
  /// `loop` must outlive the bridge; the bridge is its only caller of update().
  explicit RobotBridge(ControlLoop& loop);

  /// Handles one datagram and returns the reply to send. Never throws for any input: a message
  /// that is not a valid measurement or status request gets an error reply naming the reason.
  BridgeReply handle(std::string_view datagram);

  const BridgeCounters& counters() const { return m_counters; }
  /// The sequence number of the last accepted measurement (empty before the first).
  std::optional<std::uint64_t> last_seq() const { return m_last_seq; }
  /// Set once a step has failed: every later measurement that passes the other checks is answered
  /// with step_failed.
  const std::optional<std::string>& failure() const { return m_failure; }
  const ControlLoop& loop() const { return m_loop; }

private:
  BridgeReply reject(BridgeRejection reason, const std::string& message, const std::optional<std::uint64_t>& seq);
  BridgeReply step(std::uint64_t seq, const Measurement& measurement);
  BridgeReply status() const;

  ControlLoop& m_loop;
  BridgeCounters m_counters;
  std::optional<std::uint64_t> m_last_seq;
  std::optional<std::string> m_failure;
};

}  // namespace isoneedle::host
