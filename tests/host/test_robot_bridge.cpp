// The robot bridge (host/robot_bridge.hpp, host/bridge_server.hpp; docs/bridge.md): replies that
// carry the ControlLoop's output bit for bit, every rejection reason with its counter, the state
// unchanged by rejected messages, status requests, a step that fails; and the UDP loop on the
// loopback (port chosen by the system, stop flag, message limit, an oversized datagram).
#include <arpa/inet.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <unistd.h>

#include <atomic>
#include <cstdint>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>
#include <vector>

#include "isoneedle/core/error.hpp"
#include "isoneedle/host/bridge_server.hpp"
#include "isoneedle/host/control_loop.hpp"
#include "isoneedle/host/robot_bridge.hpp"
#include "support/insertion_scenarios.hpp"

namespace isoneedle::host {
namespace {

using Json = nlohmann::json;

/// The block scenario with a static target 12 mm deep, slightly off-axis (test_control_loop.cpp).
Scenario steered(const std::string& name) {
  Scenario s = test::block_scenario(test::scratch_dir("bridge_" + name));
  s.trajectory->points = {Vec3(0, 0, 0), Vec3(0.6e-3, 0, -0.012)};
  s.trajectory->target_speed = 0;
  s.trajectory->target_tissue = "gel";
  return s;
}

ControlLoopOptions options() {
  ControlLoopOptions o;
  o.deadline_ms = 1e9;  // no update is late: replies differ only in step_ms
  o.workspace.max_distance = 0.1;
  return o;
}

Json pose(const EndEffectorPose& p) {
  const Quat& q = p.orientation;
  return {{"p", {p.position.x(), p.position.y(), p.position.z()}}, {"q", {q.w(), q.x(), q.y(), q.z()}}};
}

/// The measurement a robot that reached the last command sends at period k (t = 0.02 (k + 1)).
Json tracked(const ControlLoop& loop, std::uint64_t seq, int k) {
  return {{"v", 1}, {"type", "measurement"}, {"seq", seq}, {"t", 0.02 * (k + 1)}, {"ee", pose(loop.last_output().command)}};
}

Json parsed(const BridgeReply& reply) { return Json::parse(reply.text); }

/// A command reply without its wall time (the only field two equal steps may differ in).
Json without_time(const BridgeReply& reply) {
  Json j = parsed(reply);
  j.erase("step_ms");
  return j;
}

Vec3 vec3(const Json& j) { return {j[0].get<double>(), j[1].get<double>(), j[2].get<double>()}; }

TEST(RobotBridge, CommandReplyCarriesTheControlLoopsOutputBitForBit) {
  const Scenario s = steered("reply");
  ControlLoop direct(s, options()), served(s, options());
  RobotBridge bridge(served);
  const Json status = parsed(bridge.handle(R"({"v": 1, "type": "status"})"));
  EXPECT_EQ(status["type"], "status");
  EXPECT_EQ(status["step"], 0);
  EXPECT_TRUE(status["last_seq"].is_null());
  EXPECT_EQ(vec3(status["command"]["p"]), s.needle.base);
  EXPECT_EQ(status["time_step"], 0.02);
  for (int k = 0; k < 16; ++k) {
    const Json m = tracked(served, 7 + 3 * static_cast<std::uint64_t>(k), k);  // gaps in seq are allowed
    Measurement measurement;
    measurement.time = 0.02 * (k + 1);
    measurement.end_effector = direct.last_output().command;
    const ControlOutput& out = direct.update(measurement);
    const BridgeReply reply = bridge.handle(m.dump());
    ASSERT_FALSE(reply.rejection) << reply.text;
    const Json r = parsed(reply);
    EXPECT_EQ(r["v"], 1);
    EXPECT_EQ(r["type"], "command");
    EXPECT_EQ(r["seq"], m["seq"]);
    EXPECT_EQ(r["step"], k + 1);
    EXPECT_EQ(r["t"], measurement.time);
    EXPECT_EQ(r["time"], out.time);
    EXPECT_EQ(vec3(r["command"]["p"]), out.command.position) << "step " << k + 1;
    const Json& q = r["command"]["q"];
    EXPECT_EQ(Eigen::Vector4d(q[0].get<double>(), q[1].get<double>(), q[2].get<double>(), q[3].get<double>()),
              Eigen::Vector4d(out.command.orientation.w(), out.command.orientation.x(), out.command.orientation.y(),
                              out.command.orientation.z()));
    for (int i = 0; i < 6; ++i) EXPECT_EQ(r["increment"][static_cast<std::size_t>(i)].get<double>(), out.increment[i]);
    EXPECT_EQ(vec3(r["tip"]), out.tip);
    EXPECT_EQ(vec3(r["target"]), out.target);
    EXPECT_EQ(r["distance"], out.tip_target_distance);
    EXPECT_EQ(r["tip_angle"], out.tip_angle);
    EXPECT_EQ(r["solver"]["status"], std::string(to_string(out.solver_status)));
    EXPECT_EQ(r["solver"]["iterations"], out.solver_iterations);
    EXPECT_EQ(r["solver"]["rows"], out.constraint_count);
    EXPECT_EQ(r["degraded"]["unsafe"], out.degraded.unsafe());
    EXPECT_EQ(r["degraded"]["command_saturated"], out.degraded.command_saturated);
    EXPECT_FALSE(r["degraded"]["late"].get<bool>());
    EXPECT_GT(r["step_ms"].get<double>(), 0.0);
  }
  EXPECT_GT(served.last_output().constraint_count, 0) << "the needle is in the gel";
  EXPECT_EQ(bridge.last_seq(), 7u + 3u * 15u);
  EXPECT_EQ(bridge.counters().received, 17u);
  EXPECT_EQ(bridge.counters().accepted, 16u);
  EXPECT_EQ(bridge.counters().status, 1u);
  EXPECT_EQ(bridge.counters().rejected_total(), 0u);
}

TEST(RobotBridge, DatagramOfExactlyTheLimitIsAcceptedOneByteMoreIsNot) {
  const Scenario s = steered("size");
  ControlLoop loop(s, options());
  RobotBridge bridge(loop);
  std::string text = tracked(loop, 1, 0).dump();
  text.resize(bridge_max_datagram_bytes + 1, ' ');  // JSON allows trailing white space
  const BridgeReply big = bridge.handle(text);
  ASSERT_EQ(big.rejection, BridgeRejection::too_large);
  EXPECT_NE(big.message.find("8193 bytes, at most 8192"), std::string::npos) << big.message;
  text.pop_back();
  const BridgeReply fits = bridge.handle(text);
  EXPECT_FALSE(fits.rejection) << fits.text;
  EXPECT_EQ(loop.last_output().step, 1);
}

struct Bad {
  std::string text;
  BridgeRejection reason;
  std::string expected;  ///< in the message
  bool names_seq;        ///< the error reply carries the message's seq
};

/// Every way to be rejected, for a bridge whose last accepted measurement had seq `last` and stamp
/// `last_t` (the measurement `good` would be accepted).
std::vector<Bad> bad_messages(const Json& good, std::uint64_t last, double last_t, const Scenario& s) {
  using R = BridgeRejection;
  auto with = [&](const std::string& pointer, const Json& value) {
    Json m = good;
    m[Json::json_pointer(pointer)] = value;
    return m.dump();
  };
  auto without = [&](const std::string& key) {
    Json m = good;
    m.erase(key);
    return m.dump();
  };
  const std::string text = good.dump();
  std::string spliced = text;  // "t": NaN, as Python's json.dumps writes it
  const std::string t_field = "\"t\":" + good["t"].dump();
  spliced.replace(spliced.find(t_field), t_field.size(), "\"t\":NaN");
  return {
      {std::string(bridge_max_datagram_bytes + 1, ' '), R::too_large, "at most 8192", false},
      {"", R::invalid_json, "not a JSON document", false},
      {text.substr(0, text.size() - 1), R::invalid_json, "not a JSON document", false},
      {"measurement please", R::invalid_json, "not a JSON document", false},
      {"\"\xff\"", R::invalid_json, "not a JSON document", false},
      {R"({"v": 1, "v": 1, "type": "status"})", R::invalid_json, "duplicate field 'v'", false},
      {R"({"v": 1, "type": "status", "x": [[[[[[[[[1]]]]]]]]]})", R::invalid_json, "nested deeper than 8", false},
      {spliced, R::non_finite, "NaN and Infinity are not JSON", false},
      {R"({"v": 1, "type": "measurement", "seq": 99, "t": Infinity})", R::non_finite, "NaN and Infinity", false},
      {R"({"v": 1, "type": "measurement", "seq": 99, "t": 1, "target": [0, -Infinity, 0]})", R::non_finite, "NaN", false},
      {R"({"v": 1, "type": "measurement", "seq": 99, "t": 1e999})", R::non_finite, "outside the range of a double", false},
      {without("v"), R::version, "missing field 'v'", true},
      {with("/v", 2), R::version, "unsupported protocol version 2", true},
      {with("/v", "1"), R::version, "unsupported protocol version \"1\"", true},
      {"[1, 2]", R::schema, "expected a JSON object, got an array", false},
      {"3", R::schema, "expected a JSON object, got a number", false},
      {without("type"), R::schema, "missing field 'type'", true},
      {with("/type", "command"), R::schema, "unknown type 'command'", true},
      {with("/type", 5), R::schema, "unknown type a number", true},
      {with("/x", 1), R::schema, "unknown field 'x' in a measurement", true},
      {R"({"v": 1, "type": "status", "seq": 1})", R::schema, "unknown field 'seq' in a status request", true},
      {without("seq"), R::schema, "missing field 'seq'", false},
      {with("/seq", -1), R::schema, "'seq' must be an integer from 0 to 9007199254740991, got -1", false},
      {with("/seq", 1.5), R::schema, "'seq' must be an integer", false},
      {with("/seq", "5"), R::schema, "got a string", false},
      {with("/seq", bridge_max_seq + 1), R::schema, "got 9007199254740992", false},
      {without("t"), R::schema, "missing field 't'", true},
      {with("/t", "0.1"), R::schema, "'t' must be a number (s), got a string", true},
      {with("/ee", Json::array()), R::schema, "'ee' must be an object", true},
      {with("/ee", Json::object()), R::schema, "'ee' must have 'p'", true},
      {with("/ee/r", 1), R::schema, "unknown field 'r' in 'ee'", true},
      {with("/ee/p", {1, 2}), R::schema, "'ee.p' must be an array of 3 numbers (m, world), got an array of 2 values", true},
      {with("/ee/p/2", "0"), R::schema, "'ee.p' must be an array of 3 numbers", true},
      {with("/ee/q", {1, 0, 0}), R::schema, "'ee.q' must be an array of 4 numbers (w, x, y, z)", true},
      {with("/target", 0.01), R::schema, "'target' must be an array of 3 numbers (m, world), got a number", true},
      {with("/seq", last), R::sequence, "is not after the last accepted seq " + std::to_string(last) + " (a duplicate)", true},
      {with("/seq", last - 1), R::sequence, "(out of order)", true},
      {with("/t", last_t), R::measurement, "measurement.time: must increase", true},
      {with("/ee/p/2", s.needle.base.z() + 0.15), R::measurement, "measurement.end_effector.position: outside the workspace",
       true},
      {with("/ee/q", {1, 0, 0, 0.1}), R::measurement, "measurement.end_effector.orientation: quaternion must be unit", true},
      {with("/target", {0, 0, 0}), R::measurement, "measurement.target: must be at least 1e-6 m", true},
  };
}

TEST(RobotBridge, EveryRejectionIsNamedCountedAndChangesNothing) {
  const Scenario s = steered("rejections");
  ControlLoop reference_loop(s, options()), loop(s, options());
  RobotBridge reference(reference_loop), bridge(loop);
  const int periods = 16, bad_at = 12;  // after puncture: tip and shaft rows are active
  std::size_t rejected = 0;
  for (int k = 0; k < periods; ++k) {
    const auto seq = static_cast<std::uint64_t>(10 * (k + 1));
    const Json good = tracked(loop, seq, k);
    if (k == bad_at) {
      Json status_before = parsed(bridge.handle(R"({"v":1,"type":"status"})"));
      for (const Bad& b : bad_messages(good, 10 * k, 0.02 * k, s)) {
        const BridgeCounters before = bridge.counters();
        const BridgeReply reply = bridge.handle(b.text);
        ASSERT_EQ(reply.rejection, b.reason) << b.text << " -> " << reply.text;
        const Json r = parsed(reply);
        EXPECT_EQ(r["v"], 1);
        EXPECT_EQ(r["type"], "error");
        EXPECT_EQ(r["reason"], to_string(b.reason));
        EXPECT_EQ(r["message"], reply.message);
        EXPECT_NE(reply.message.find(b.expected), std::string::npos) << b.text << " -> " << reply.message;
        EXPECT_EQ(r["seq"].is_null(), !b.names_seq) << b.text << " -> " << reply.text;
        EXPECT_EQ(r["last_seq"], 10 * k);
        EXPECT_EQ(bridge.counters().of(b.reason), before.of(b.reason) + 1) << b.text;
        EXPECT_EQ(bridge.counters().rejected_total(), before.rejected_total() + 1) << b.text;
        EXPECT_EQ(bridge.counters().received, before.received + 1);
        EXPECT_EQ(bridge.counters().accepted, before.accepted);
        EXPECT_EQ(loop.last_output().step, k);
        ++rejected;
      }
      for (std::size_t i = 0; i < bridge_rejection_count - 1; ++i)  // all but step_failed
        EXPECT_GT(bridge.counters().rejected[i], 0u) << to_string(static_cast<BridgeRejection>(i));
      EXPECT_EQ(bridge.counters().of(BridgeRejection::step_failed), 0u);
      // Nothing but the counters changed: the status says the same, the next reply is the same.
      Json status_after = parsed(bridge.handle(R"({"v":1,"type":"status"})"));
      status_before.erase("counters");
      status_after.erase("counters");
      EXPECT_EQ(status_after, status_before);
    }
    const BridgeReply expected = reference.handle(tracked(reference_loop, seq, k).dump());
    const BridgeReply got = bridge.handle(good.dump());
    ASSERT_FALSE(got.rejection) << got.text;
    EXPECT_EQ(without_time(got), without_time(expected)) << "period " << k;
  }
  EXPECT_EQ(bridge.counters().rejected_total(), rejected);
  EXPECT_EQ(bridge.counters().accepted, static_cast<std::uint64_t>(periods));
  EXPECT_EQ(bridge.counters().status, 2u);
  const Json counters = parsed(bridge.handle(R"({"v":1,"type":"status"})"))["counters"];
  EXPECT_EQ(counters["received"], bridge.counters().received);
  EXPECT_EQ(counters["accepted"], periods);
  EXPECT_EQ(counters["status"], 3);
  EXPECT_EQ(counters["rejected_total"], rejected);
  EXPECT_EQ(counters["rejected"]["sequence"], 2);
  EXPECT_EQ(counters["rejected"].size(), bridge_rejection_count);
}

TEST(RobotBridge, PoseWithoutOrientationOrPositionTakesTheRestFromTheLastCommand) {
  const Scenario s = steered("partial_pose");
  ControlLoop full_loop(s, options()), partial_loop(s, options());
  RobotBridge full(full_loop), partial(partial_loop);
  for (int k = 0; k < 6; ++k) {
    const auto seq = static_cast<std::uint64_t>(k + 1);
    Json m = tracked(partial_loop, seq, k);
    m["ee"].erase(k % 2 == 0 ? "q" : "p");
    EXPECT_EQ(without_time(partial.handle(m.dump())), without_time(full.handle(tracked(full_loop, seq, k).dump())));
  }
  // No pose at all: the robot is taken to have reached the last command, as in ControlLoop.
  Json m = tracked(partial_loop, 7, 6);
  m.erase("ee");
  const Json r = parsed(partial.handle(m.dump()));
  EXPECT_EQ(r["type"], "command");
  EXPECT_EQ(r["step"], 7);
}

TEST(RobotBridge, MeasuredTargetReachesTheControlLoop) {
  const Scenario s = steered("target");
  ControlLoop loop(s, options());
  RobotBridge bridge(loop);
  Json m = tracked(loop, 1, 0);
  m["target"] = {0.001, 0.0, -0.012};
  const Json r = parsed(bridge.handle(m.dump()));
  EXPECT_LT((vec3(r["target"]) - Vec3(0.001, 0.0, -0.012)).norm(), 1e-15);
  EXPECT_EQ(vec3(r["target"]), loop.last_output().target);
}

TEST(RobotBridge, AFailedStepIsReportedForEveryLaterMeasurement) {
  // A free tetrahedron under 1000 m/s² of gravity leaves its scene within 0.4 s: the step throws.
  const std::filesystem::path dir = test::scratch_dir("bridge_failed");
  const std::filesystem::path mesh = std::filesystem::path(ISONEEDLE_SOURCE_DIR) / "tests/data/scenarios/one_tet.msh";
  std::ofstream(dir / "heavy.jsonc") << Json{{"gravity", {0, 0, -1000}},
                                               {"tissues", {{{"name", "block"}, {"mesh", {{"file", mesh.string()}, {"unit", "m"}}}}}}}
                                            .dump();
  ControlLoopOptions o = options();
  o.method = ControlMethod::none;
  ControlLoop loop(dir / "heavy.jsonc", o);
  RobotBridge bridge(loop);
  std::uint64_t seq = 0;
  BridgeReply reply;
  do {
    ++seq;
    reply = bridge.handle(Json{{"v", 1}, {"type", "measurement"}, {"seq", seq}, {"t", 0.02 * static_cast<double>(seq)}}.dump());
  } while (!reply.rejection && seq < 100);
  ASSERT_EQ(reply.rejection, BridgeRejection::step_failed) << reply.text;
  EXPECT_NE(reply.message.find("failed at seq " + std::to_string(seq)), std::string::npos) << reply.message;
  EXPECT_NE(reply.message.find("diverged"), std::string::npos) << reply.message;
  EXPECT_EQ(bridge.last_seq(), seq - 1);
  ASSERT_TRUE(bridge.failure());
  const BridgeReply later =
      bridge.handle(Json{{"v", 1}, {"type", "measurement"}, {"seq", seq + 1}, {"t", 10.0}}.dump());
  EXPECT_EQ(later.rejection, BridgeRejection::step_failed);
  EXPECT_EQ(later.message, reply.message);
  // The checks before the step still name their own reasons.
  const BridgeReply duplicate =
      bridge.handle(Json{{"v", 1}, {"type", "measurement"}, {"seq", seq - 1}, {"t", 10.0}}.dump());
  EXPECT_EQ(duplicate.rejection, BridgeRejection::sequence);
  EXPECT_EQ(bridge.counters().of(BridgeRejection::step_failed), 2u);
  const Json status = parsed(bridge.handle(R"({"v":1,"type":"status"})"));
  EXPECT_EQ(status["failed"], reply.message);
}

// ---- the UDP loop ---------------------------------------------------------------------------

/// A client socket on the loopback with a generous receive timeout (no timing is asserted).
class Client {
public:
  explicit Client(int port) : m_fd(::socket(AF_INET, SOCK_DGRAM, 0)) {
    struct timeval timeout {60, 0};
    ::setsockopt(m_fd, SOL_SOCKET, SO_RCVTIMEO, &timeout, sizeof timeout);
    m_server.sin_family = AF_INET;
    m_server.sin_port = htons(static_cast<std::uint16_t>(port));
    m_server.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  }
  ~Client() { ::close(m_fd); }
  Client(const Client&) = delete;
  Client& operator=(const Client&) = delete;
  Json request(const std::string& text) {
    ::sendto(m_fd, text.data(), text.size(), 0, reinterpret_cast<const sockaddr*>(&m_server), sizeof m_server);
    std::string buffer(65536, '\0');
    const ssize_t n = ::recv(m_fd, buffer.data(), buffer.size(), 0);
    if (n < 0) return Json();  // no reply within the timeout
    return Json::parse(buffer.substr(0, static_cast<std::size_t>(n)));
  }

private:
  int m_fd;
  sockaddr_in m_server{};
};

TEST(BridgeServer, AnswersOverUdpAndStopsOnItsFlagOrItsLimit) {
  const Scenario s = steered("udp");
  ControlLoop loop(s, options());
  RobotBridge bridge(loop);
  std::atomic<bool> stop{false};
  std::atomic<int> port{-1};
  BridgeServerOptions o;
  o.port = 0;
  o.stop = &stop;
  o.on_listening = [&](const std::string&, int p) { port = p; };
  std::uint64_t replies = 0;
  o.on_reply = [&](const BridgeReply&) { ++replies; };
  BridgeServerResult result;
  std::thread server([&] {
    try {
      result = serve_bridge(bridge, o);
    } catch (const std::exception& e) {
      ADD_FAILURE() << e.what();
      port = 0;
    }
  });
  while (port < 0) std::this_thread::yield();
  if (port <= 0) {
    server.join();
    FAIL() << "the server did not start";
  }
  {
    Client client(port);
    const Json first = client.request(tracked(loop, 1, 0).dump());
    EXPECT_EQ(first["type"], "command") << first.dump();
    EXPECT_EQ(first["seq"], 1);
    // Larger than the limit but a valid UDP datagram: rejected by its size, answered.
    const Json big = client.request(std::string(9000, ' '));
    EXPECT_EQ(big["reason"], "too_large") << big.dump();
    const Json duplicate = client.request(Json{{"v", 1}, {"type", "measurement"}, {"seq", 1}, {"t", 1.0}}.dump());
    EXPECT_EQ(duplicate["reason"], "sequence");
    const Json status = client.request(R"({"v":1,"type":"status"})");
    EXPECT_EQ(status["counters"]["received"], 4);
    EXPECT_EQ(status["counters"]["rejected"]["too_large"], 1);
  }
  stop = true;
  server.join();
  EXPECT_EQ(result.reason, BridgeStopReason::stop_requested);
  EXPECT_EQ(result.send_failures, 0u);
  EXPECT_EQ(replies, 4u);

  // A message limit: the loop returns after the second datagram.
  BridgeServerOptions limited;
  limited.port = 0;
  limited.max_messages = bridge.counters().received + 2;
  std::atomic<int> limited_port{-1};
  limited.on_listening = [&](const std::string&, int p) { limited_port = p; };
  std::thread second([&] {
    try {
      result = serve_bridge(bridge, limited);
    } catch (const std::exception& e) {
      ADD_FAILURE() << e.what();
      limited_port = 0;
    }
  });
  while (limited_port < 0) std::this_thread::yield();
  if (limited_port <= 0) {
    second.join();
    FAIL() << "the server did not start";
  }
  {
    Client client(limited_port);
    EXPECT_EQ(client.request(R"({"v":1,"type":"status"})")["type"], "status");
    EXPECT_EQ(client.request(tracked(loop, 2, 1).dump())["step"], 2);
  }
  second.join();
  EXPECT_EQ(result.reason, BridgeStopReason::max_messages);
}

TEST(BridgeServer, BadAddressesAndPortsAreInputErrors) {
  EXPECT_TRUE(is_loopback_address("127.0.0.1"));
  EXPECT_TRUE(is_loopback_address("127.1.2.3"));
  EXPECT_TRUE(is_loopback_address("::1"));
  EXPECT_FALSE(is_loopback_address("0.0.0.0"));
  EXPECT_FALSE(is_loopback_address("::"));
  for (const std::string bad : {"localhost", "", "127.0.0.256", "1.2.3.4.5", "example.org", "::1::"}) {
    try {
      is_loopback_address(bad);
      ADD_FAILURE() << "accepted --bind " << bad;
    } catch (const InputError& e) {
      EXPECT_EQ(e.where(), "--bind");
      EXPECT_NE(std::string(e.what()).find("numeric IPv4 or IPv6 address"), std::string::npos) << e.what();
    }
  }
  const Scenario s = steered("ports");
  ControlLoop loop(s, options());
  RobotBridge bridge(loop);
  BridgeServerOptions o;
  o.port = 70000;
  EXPECT_THROW(serve_bridge(bridge, o), InputError);
  // A port in use: the second bind fails, naming --port and the system's reason.
  const int fd = ::socket(AF_INET, SOCK_DGRAM, 0);
  sockaddr_in address{};
  address.sin_family = AF_INET;
  address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  ASSERT_EQ(::bind(fd, reinterpret_cast<const sockaddr*>(&address), sizeof address), 0);
  socklen_t length = sizeof address;
  ::getsockname(fd, reinterpret_cast<sockaddr*>(&address), &length);
  o.port = ntohs(address.sin_port);
  try {
    serve_bridge(bridge, o);
    ADD_FAILURE() << "bound a port in use";
  } catch (const InputError& e) {
    EXPECT_EQ(e.where(), "--port");
    EXPECT_NE(std::string(e.what()).find("Address already in use"), std::string::npos) << e.what();
  }
  ::close(fd);
}

}  // namespace
}  // namespace isoneedle::host
