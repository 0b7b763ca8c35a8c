// `isoneedle serve SCENARIO`: a ControlLoop behind the robot bridge's UDP protocol (docs/bridge.md).
#include <fmt/format.h>

#include <array>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <limits>
#include <memory>
#include <string>

#include "commands.hpp"
#include "stop_on_signals.hpp"
#include "isoneedle/core/error.hpp"
#include "isoneedle/host/bridge_server.hpp"
#include "isoneedle/host/control_loop.hpp"
#include "isoneedle/host/insertion_run.hpp"
#include "isoneedle/host/robot_bridge.hpp"
#include "isoneedle/host/scenario.hpp"

namespace isoneedle::cli {
namespace {

/// Rejections of one reason written to stderr before the rest are only counted.
constexpr std::uint64_t k_logged_per_reason = 10;

struct ServeArgs {
  std::string scenario, bind = "127.0.0.1", method = "iso", backend = "cpu", port_file;
  int port = host::bridge_default_port;
  double deadline_ms = 20.0, workspace_radius = 0.25, duration = -1;
  std::uint64_t max_messages = 0;
};

/// The port, written whole or not at all (a reader polling for the file never sees half of it).
void write_port_file(const std::filesystem::path& path, int port) {
  const std::filesystem::path partial = path.string() + ".partial";
  {
    std::ofstream out(partial);
    out << port << '\n';
    if (!out.flush()) throw InputError("--port-file", "cannot write " + partial.string());
  }
  std::error_code error;
  std::filesystem::rename(partial, path, error);
  if (error) throw InputError("--port-file", "cannot write " + path.string() + ": " + error.message());
}

void log_rejection(const host::BridgeReply& reply, const host::RobotBridge& bridge) {
  if (!reply.rejection) return;
  const std::uint64_t n = bridge.counters().of(*reply.rejection);
  if (n <= k_logged_per_reason)
    std::fprintf(stderr, "isoneedle serve: rejected (%s): %s\n", host::to_string(*reply.rejection), reply.message.c_str());
  if (n == k_logged_per_reason)
    std::fprintf(stderr, "isoneedle serve: further '%s' rejections are counted only\n", host::to_string(*reply.rejection));
}

void print_counters(const host::RobotBridge& bridge, const host::BridgeServerResult& result) {
  const host::BridgeCounters& c = bridge.counters();
  std::string reasons;
  for (std::size_t i = 0; i < host::bridge_rejection_count; ++i)
    reasons += fmt::format("{}{} {}", i ? ", " : "", host::to_string(static_cast<host::BridgeRejection>(i)), c.rejected[i]);
  const host::TimingStatistics t = bridge.loop().timing();
  fmt::print("isoneedle serve: stopped ({}): {} messages, {} measurements stepped, {} status requests, {} rejected\n",
             host::to_string(result.reason), c.received, c.accepted, c.status, c.rejected_total());
  fmt::print("  rejected by reason: {}\n", reasons);
  fmt::print("  replies not sent: {}{}\n", result.send_failures,
             result.send_failures ? " (last: " + result.last_send_error + ")" : std::string());
  fmt::print("  last seq {}, step {}, update p50 {:.3f} ms, p99 {:.3f} ms, max {:.3f} ms, {} over the {} ms deadline\n",
             bridge.last_seq() ? std::to_string(*bridge.last_seq()) : std::string("none"), bridge.loop().last_output().step,
             t.p50_ms, t.p99_ms, t.max_ms, t.overruns, t.deadline_ms);
  if (bridge.failure()) fmt::print("  failed: {}\n", *bridge.failure());
  std::fflush(stdout);  // a stop by signal raises it again on return: nothing buffered may be lost
}

void serve(const ServeArgs& a, const CLI::Option* duration_option) {
  if (duration_option->count() > 0 && !(std::isfinite(a.duration) && a.duration > 0))
    throw InputError("--duration", fmt::format("expected a finite time > 0 s, got {}", a.duration));
  const bool loopback = host::is_loopback_address(a.bind);  // a bad --bind fails before the meshes load
  const host::Scenario scenario = host::load_scenario(a.scenario);
  host::BridgeServerOptions server;
  server.bind = a.bind;
  server.port = a.port;
  server.max_messages = a.max_messages;
  if (duration_option->count() > 0) server.max_steps = host::run_step_count(scenario, a.duration, "--duration");
  host::ControlLoopOptions options;
  options.backend = a.backend;
  options.method = host::control_method_from_string(a.method, "--method");
  options.deadline_ms = a.deadline_ms;
  options.workspace.max_distance = a.workspace_radius;
  host::ControlLoop loop(scenario, options);
  host::RobotBridge bridge(loop);
  server.on_listening = [&](const std::string& address, int port) {
    if (!a.port_file.empty()) write_port_file(a.port_file, port);
    fmt::print("isoneedle serve: {} ({} on {}) listening on UDP {}:{}, protocol v{} (docs/bridge.md)\n", scenario.name,
               host::to_string(options.method), options.backend, address.find(':') != std::string::npos ? "[" + address + "]" : address,
               port, host::bridge_protocol_version);
    std::fflush(stdout);
    if (!loopback)
      std::fprintf(stderr, "isoneedle serve: warning: %s is not a loopback address: other machines can reach this "
                           "server, and the protocol has no authentication\n", address.c_str());
  };
  server.on_reply = [&bridge](const host::BridgeReply& reply) { log_rejection(reply, bridge); };
  // SIGINT/SIGTERM/SIGHUP end the loop within 100 ms; the counters are printed, then the process
  // ends by that signal (exit status 128 + n).
  const StopOnSignals signals;
  server.stop = StopOnSignals::flag();
  const host::BridgeServerResult result = host::serve_bridge(bridge, server);
  print_counters(bridge, result);
}

}  // namespace

void add_serve_command(CLI::App& app) {
  auto a = std::make_shared<ServeArgs>();
  CLI::App* cmd = app.add_subcommand(
      "serve", "Serve a ControlLoop to a robot over UDP: one JSON measurement in, one command out per period (docs/bridge.md)");
  cmd->add_option("scenario", a->scenario, "Scenario file (.json/.jsonc)")->required();
  cmd->add_option("--port", a->port, "UDP port, 0 to 65535; 0: the system chooses (see --port-file)")
      ->check(CLI::Range(0, 65535))
      ->capture_default_str();
  cmd->add_option("--bind", a->bind, "Numeric IPv4/IPv6 address to listen on; anything but a loopback address "
                                     "exposes the server to other machines")
      ->capture_default_str();
  cmd->add_option("--port-file", a->port_file, "Write the port listened on to this file once bound");
  cmd->add_option("--method", a->method, "Inverse controller: iso|virtual|linearized|reprojection|none")->capture_default_str();
  cmd->add_option("--backend", a->backend, "Compliance backend: cpu|vulkan|auto|checked")->capture_default_str();
  cmd->add_option("--deadline-ms", a->deadline_ms, "Per-update deadline, ms (> 0): longer updates are flagged late")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  cmd->add_option("--workspace-radius", a->workspace_radius,
                  "m (> 0): measured EE positions farther than this from the initial one are rejected")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  CLI::Option* max_messages = cmd->add_option("--max-messages", a->max_messages,
                                              "Stop after this many datagrams, >= 1 (default: serve until a signal)")
                                  ->check(CLI::Range(std::uint64_t{1}, std::numeric_limits<std::uint64_t>::max()));
  CLI::Option* duration = cmd->add_option(
      "--duration", a->duration, "Stop once this much simulated time (s, finite and > 0) has been stepped (default: until a signal)");
  duration->excludes(max_messages);
  cmd->callback([a, duration] { serve(*a, duration); });
}

}  // namespace isoneedle::cli
