"""The robot bridge's client: ``python3 -m isoneedle.bridge --port N --steps K`` (docs/bridge.md).

``isoneedle serve SCENARIO`` owns a ControlLoop and answers one JSON datagram per control period
over UDP. ``BridgeClient`` is the robot's side: it numbers the measurements, sends each as one
datagram and returns the server's reply (the command, the tip, the tip-target distance, the step's
diagnostics) as a dict; an error reply raises ``BridgeError`` naming the reason.

Run as a program it is a demo robot that closes the loop: it starts at the pose the server
commands, and each period sends the last commanded pose as the measured one (a robot that tracks
its commands perfectly), printing one line per step.

Standard library only (socket, json): on a computer without the isoneedle extension, copy this
file and run ``python3 bridge.py --port N --steps K``, or import it as a module of its own.

Exit status of the demo: 0 after its steps, 1 when the server rejected a measurement, did not
answer or is not there, 2 for bad options, 130 when interrupted (Ctrl-C).
"""
import argparse
import json
import math
import socket
import sys
import time

PROTOCOL_VERSION = 1
DEFAULT_PORT = 7536
MAX_DATAGRAM_BYTES = 8192
_RECEIVE_BYTES = 65536


class BridgeError(Exception):
    """An error reply of the server: ``reason`` (e.g. "sequence", "measurement"), ``message`` and
    the whole ``reply`` dict (docs/bridge.md "Errors")."""

    def __init__(self, reply):
        self.reply = reply
        self.reason = reply.get("reason", "")
        self.message = reply.get("message", "")
        super().__init__("%s: %s" % (self.reason, self.message))


class BridgeTimeout(TimeoutError):
    """No reply within the client's timeout (the server is busy, stopped, or the datagram was lost)."""


def _numbers(values, count, name):
    """`values` (any sequence, numpy arrays included) as a list of `count` finite floats."""
    out = [float(v) for v in values]
    if len(out) != count:
        raise ValueError("%s: expected %d numbers, got %d" % (name, count, len(out)))
    if not all(math.isfinite(v) for v in out):
        raise ValueError("%s: every number must be finite, got %r" % (name, out))
    return out


def measurement_message(seq, measurement):
    """The wire message of `measurement`: a dict with "t" (s, the robot's clock), and optionally
    "ee" {"p": [x, y, z] (m), "q": [w, x, y, z]} (either or both) and "target" [x, y, z] (m)."""
    unknown = set(measurement) - {"t", "ee", "target"}
    if unknown:
        raise ValueError("measurement: unknown field(s) %s (allowed: t, ee, target)" % ", ".join(sorted(unknown)))
    if "t" not in measurement:
        raise ValueError("measurement: 't' (the robot's time stamp, s) is required")
    message = {"v": PROTOCOL_VERSION, "type": "measurement", "seq": seq, "t": _numbers([measurement["t"]], 1, "t")[0]}
    ee = measurement.get("ee")
    if ee is not None:
        message["ee"] = {}
        if ee.get("p") is not None:
            message["ee"]["p"] = _numbers(ee["p"], 3, "ee.p")
        if ee.get("q") is not None:
            message["ee"]["q"] = _numbers(ee["q"], 4, "ee.q")
    if measurement.get("target") is not None:
        message["target"] = _numbers(measurement["target"], 3, "target")
    return message


class BridgeClient:
    """One robot's connection to ``isoneedle serve`` (UDP, one request and one reply at a time).

    host, port: the server's address (a name or a numeric IPv4/IPv6 address). timeout: s to wait
    for each reply. Sequence numbers are managed: the first ``send`` continues after the server's
    last accepted one (from a status request), and every ``send`` uses the next number, accepted or
    not (the server allows gaps).
    """

    def __init__(self, host="127.0.0.1", port=DEFAULT_PORT, timeout=5.0):
        if not (isinstance(port, int) and 0 < port < 65536):
            raise ValueError("port: expected 1 to 65535, got %r" % (port,))
        if not (timeout is None or timeout > 0):
            raise ValueError("timeout: expected a time > 0 s or None, got %r" % (timeout,))
        family, kind, proto, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
        self.address = address
        self.timeout = timeout
        self.seq = None  # the next sequence number; None: asked from the server at the first send
        self._socket = socket.socket(family, kind, proto)
        self._socket.settimeout(timeout)
        self._socket.connect(address)  # only the server's datagrams are received

    def close(self):
        self._socket.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def send_raw(self, data, seq=None):
        """Sends one datagram (bytes or str, as is) and returns the reply dict, error replies
        included. With `seq`, replies to other sequence numbers (late answers to an earlier
        request that timed out) are skipped."""
        if isinstance(data, str):
            data = data.encode("utf-8")
        self._socket.send(data)
        deadline = None if self.timeout is None else time.monotonic() + self.timeout
        while True:
            if deadline is not None:
                self._socket.settimeout(max(deadline - time.monotonic(), 1e-3))
            try:
                reply = json.loads(self._socket.recv(_RECEIVE_BYTES))
            except socket.timeout:
                raise BridgeTimeout("no reply from %s:%s within %s s" % (self.address[0], self.address[1], self.timeout)) from None
            except ConnectionRefusedError:
                raise ConnectionRefusedError("no isoneedle serve at %s:%s (connection refused)" % self.address[:2]) from None
            if seq is None or reply.get("seq") in (None, seq):
                return reply

    def request(self, message, seq=None):
        """Sends `message` (a dict) as JSON and returns the reply dict, error replies included."""
        return self.send_raw(json.dumps(message, separators=(",", ":"), allow_nan=False), seq)

    def status(self):
        """The server's status: scenario, time_step, step, last_seq, the current command, counters, timing."""
        reply = self.request({"v": PROTOCOL_VERSION, "type": "status"})
        if reply.get("type") != "status":
            raise BridgeError(reply)
        return reply

    def send(self, measurement):
        """Sends one measurement (see measurement_message) and returns the command reply: "command"
        {"p", "q"}, "increment", "tip", "target", "distance", "solver", "degraded", "step_ms", ….
        Raises BridgeError for an error reply (the server's state is then unchanged), BridgeTimeout
        when no reply comes, ValueError for a measurement that cannot be sent (not finite, …)."""
        if self.seq is None:
            last = self.status()["last_seq"]
            self.seq = 0 if last is None else last + 1
        seq = self.seq
        message = measurement_message(seq, measurement)
        self.seq += 1
        reply = self.request(message, seq)
        if reply.get("type") != "command":
            raise BridgeError(reply)
        return reply


def _flags(reply):
    d = reply["degraded"]
    names = [name for name, on in (("unsafe", d["unsafe"]), ("late", d["late"]), ("saturated", d["command_saturated"])) if on]
    return "  [" + ", ".join(names) + "]" if names else ""


def run_demo(client, steps, period, realtime, out=sys.stdout):
    """The demo robot: `steps` periods from the commanded pose, each measuring the last command."""
    status = client.status()
    client.seq = 0 if status["last_seq"] is None else status["last_seq"] + 1
    pose = status["command"]
    t = (status["t"] if status["t"] is not None else 0.0) + period
    print("%s (%s), step %d: %d steps of %g s" % (status["scenario"], status["method"], status["step"], steps, period), file=out)
    start = time.monotonic()
    reply = None
    for k in range(steps):
        reply = client.send({"t": t, "ee": pose})
        pose = reply["command"]
        print("seq %d step %d t %.3f s  tip-target %.3f mm  %d rows  %.2f ms%s" % (
            reply["seq"], reply["step"], reply["t"], 1e3 * reply["distance"], reply["solver"]["rows"], reply["step_ms"],
            _flags(reply)), file=out, flush=True)
        t += period
        if realtime:
            time.sleep(max(0.0, start + (k + 1) * period - time.monotonic()))
    return reply


def main(argv=None):
    p = argparse.ArgumentParser(prog="python3 -m isoneedle.bridge",
                                description="A demo robot for `isoneedle serve`: closes the loop by measuring each "
                                            "commanded pose (docs/bridge.md).")
    p.add_argument("--host", default="127.0.0.1", help="The server's address (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help="The server's UDP port (default %d)" % DEFAULT_PORT)
    p.add_argument("--steps", type=int, default=50, help="Control periods to run, >= 1 (default 50)")
    p.add_argument("--period", type=float, default=0.02, help="s between time stamps, > 0 (default 0.02: 50 Hz)")
    p.add_argument("--realtime", action="store_true", help="Wait out each period (default: send the next at once)")
    p.add_argument("--timeout", type=float, default=5.0, help="s to wait for each reply, > 0 (default 5)")
    args = p.parse_args(argv)
    if args.steps < 1:
        p.error("--steps: expected at least 1, got %d" % args.steps)
    if not (math.isfinite(args.period) and args.period > 0):
        p.error("--period: expected a finite time > 0 s, got %s" % args.period)
    if not (math.isfinite(args.timeout) and args.timeout > 0):
        p.error("--timeout: expected a finite time > 0 s, got %s" % args.timeout)
    if not 0 < args.port < 65536:
        p.error("--port: expected 1 to 65535, got %d" % args.port)
    try:
        with BridgeClient(args.host, args.port, args.timeout) as client:
            reply = run_demo(client, args.steps, args.period, args.realtime)
    except socket.gaierror as e:
        p.error("--host: cannot resolve %r: %s" % (args.host, e))
    except (BridgeError, BridgeTimeout, ConnectionError) as e:
        print("python3 -m isoneedle.bridge: error: %s" % e, file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    print("final tip-target distance %.3f mm after step %d" % (1e3 * reply["distance"], reply["step"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
