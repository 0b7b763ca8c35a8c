"""The robot bridge: `isoneedle serve` and its client isoneedle.bridge (docs/bridge.md).

Run by ctest (python.bridge) as `/usr/bin/python3 -m unittest test_bridge` with PYTHONPATH pointing
at the built package and ISONEEDLE_CLI at the built `isoneedle` command-line tool.
- `isoneedle serve` of gel_curve on 127.0.0.1 with a port the system chooses (--port-file): 50
  periods closed through BridgeClient give the numbers of a direct isoneedle.ControlLoop of the same
  scenario fed the same measurements, bit for bit (the server only forwards);
- malformed, oversized, non-finite, wrong-version and out-of-order messages get error replies
  naming their reason, are counted in the status and in the counters printed at SIGTERM, and leave
  the loop as it was;
- the demo robot (`python3 -m isoneedle.bridge`) against a server that stops after --max-messages;
- bad options of `serve` exit with 2 and a message naming the option.
The scenario's wall-clock cap of the constraint solve (solver.time_limit_ms) is raised in the
copy both runs use, so that no result depends on the machine's speed; no timing is asserted, and
every socket waits generously. Every server a test starts is ended by the test, also when it fails.
"""
import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import unittest
from pathlib import Path

import isoneedle
from isoneedle.bridge import BridgeClient, BridgeError

ROOT = Path(__file__).resolve().parents[2]
PYTHON = sys.executable
TIMEOUT = 120.0  # s: the longest wait for a reply or a server start on a loaded machine
STEPS = 50


def cli():
    path = os.environ.get("ISONEEDLE_CLI", "")
    if not path or not os.access(path, os.X_OK):
        raise AssertionError("ISONEEDLE_CLI must name the built isoneedle tool (set by ctest), got %r" % path)
    return path


def write_scenario(directory):
    """scenarios/gel_curve.jsonc with its mesh path absolute and no wall-clock cap on the solve."""
    text = (ROOT / "scenarios" / "gel_curve.jsonc").read_text()
    mesh = '"../data/meshes/gel_block.msh"'
    limit = '"time_limit_ms": 5.0'
    assert mesh in text and limit in text, "gel_curve.jsonc changed: update test_bridge.py"
    text = text.replace(mesh, json.dumps(str(ROOT / "data" / "meshes" / "gel_block.msh")))
    text = text.replace(limit, '"time_limit_ms": 1e9')
    path = Path(directory) / "gel_curve.jsonc"
    path.write_text(text)
    return path


class Server:
    """`isoneedle serve SCENARIO --port 0 --port-file F ARGS`, in its own session; stop() ends it."""

    def __init__(self, directory, scenario, *args):
        self.port_file = Path(directory) / ("port_%d" % time.monotonic_ns())
        self.stdout = open(Path(directory) / (self.port_file.name + ".out"), "w+")
        self.stderr = open(Path(directory) / (self.port_file.name + ".err"), "w+")
        self.process = subprocess.Popen(
            [cli(), "serve", str(scenario), "--port", "0", "--port-file", str(self.port_file), "--deadline-ms", "1e9", *args],
            cwd=ROOT, stdout=self.stdout, stderr=self.stderr, stdin=subprocess.DEVNULL, start_new_session=True)
        self.port = None

    def wait_for_port(self):
        deadline = time.monotonic() + TIMEOUT
        while not self.port_file.exists():
            if self.process.poll() is not None:
                raise AssertionError("isoneedle serve exited with %s before listening:\n%s" % (self.process.returncode, self.output()))
            if time.monotonic() > deadline:
                raise AssertionError("isoneedle serve did not write its port file within %s s" % TIMEOUT)
            time.sleep(0.05)
        self.port = int(self.port_file.read_text())
        return self.port

    def output(self):
        for f in (self.stdout, self.stderr):
            f.flush()
        return Path(self.stdout.name).read_text() + Path(self.stderr.name).read_text()

    def stop(self, sig=signal.SIGTERM):
        """Ends the server (and anything of its session), reaps it; returns its exit status."""
        if self.process.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.process.pid, sig)
            try:
                self.process.wait(timeout=TIMEOUT)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait(timeout=TIMEOUT)
        return self.process.returncode

    def close(self):
        self.stop(signal.SIGKILL)
        self.stdout.close()
        self.stderr.close()


class BridgeTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory(prefix="isoneedle_py_bridge_")
        cls.scenario = write_scenario(cls.tmp.name)

    @classmethod
    def tearDownClass(cls):
        cls.tmp.cleanup()

    def start(self, *args):
        server = Server(self.tmp.name, self.scenario, *args)
        self.addCleanup(server.close)  # runs also when the test fails
        server.wait_for_port()
        return server

    def assertSame(self, got, expected, what):
        """The same doubles, bit for bit: JSON carries each as the shortest text that reads back
        as it, and the server only forwards."""
        self.assertEqual(list(got), [float(x) for x in expected], what)

    def test_closed_loop_equals_a_direct_control_loop_and_bad_messages_change_nothing(self):
        server = self.start()
        direct = isoneedle.ControlLoop(str(self.scenario), method="iso", deadline_ms=1e9)
        h = direct.time_step
        with BridgeClient("127.0.0.1", server.port, timeout=TIMEOUT) as client:
            status = client.status()
            self.assertEqual((status["scenario"], status["method"], status["step"]), ("gel_curve", "iso", 0))
            self.assertIsNone(status["last_seq"])
            self.assertEqual(status["time_step"], h)
            pose = status["command"]
            expected_pose = direct.last_output()["command"]
            self.assertSame(pose["p"], expected_pose["position"], "initial position")
            rejected = {}
            first_distance = None
            for k in range(STEPS):
                t = (k + 1) * h
                if k == 30:
                    rejected = self.send_bad_messages(client, pose, t, k * h, k)
                reply = client.send({"t": t, "ee": pose})
                out = direct.update(t, ee_position=expected_pose["position"],
                                    ee_orientation_wxyz=expected_pose["orientation_wxyz"])
                self.assertEqual(reply["step"], out["step"])
                self.assertEqual(reply["seq"], k)
                self.assertSame(reply["command"]["p"], out["command"]["position"], "command position, step %d" % (k + 1))
                self.assertSame(reply["command"]["q"], out["command"]["orientation_wxyz"], "command q, step %d" % (k + 1))
                self.assertSame(reply["increment"], out["increment"], "increment, step %d" % (k + 1))
                self.assertSame(reply["tip"], out["tip"], "tip, step %d" % (k + 1))
                self.assertSame(reply["target"], out["target"], "target, step %d" % (k + 1))
                self.assertSame([reply["distance"]], [out["tip_target_distance"]], "distance, step %d" % (k + 1))
                self.assertEqual(reply["solver"]["rows"], out["constraint_count"])
                self.assertEqual(reply["solver"]["status"], out["solver_status"])
                self.assertEqual(reply["degraded"]["unsafe"], out["degraded"]["unsafe"])
                self.assertFalse(reply["degraded"]["late"])
                first_distance = reply["distance"] if first_distance is None else first_distance
                pose, expected_pose = reply["command"], out["command"]
            self.assertGreater(reply["solver"]["rows"], 0, "the needle touches the gel within %d steps" % STEPS)
            self.assertLess(reply["distance"], first_distance, "the tip approaches the target")
            counters = client.status()["counters"]
        self.assertEqual(counters["accepted"], STEPS)
        self.assertEqual(counters["rejected_total"], sum(rejected.values()))
        for reason, n in rejected.items():
            self.assertEqual(counters["rejected"][reason], n, reason)
        self.assertEqual(server.stop(signal.SIGTERM), -signal.SIGTERM, server.output())
        printed = server.output()
        self.assertIn("isoneedle serve: stopped (stop requested): %d messages, %d measurements stepped"
                      % (counters["received"], STEPS), printed)
        self.assertIn("rejected by reason: too_large 1, invalid_json 2, non_finite 2, version 1, schema 2, sequence 2, "
                      "measurement 3, step_failed 0", printed)
        self.assertIn("isoneedle serve: rejected (sequence): seq", printed)

    def send_bad_messages(self, client, pose, t, last_t, k):
        """Every kind of bad message at period k (the last accepted measurement: seq k - 1, stamp
        last_t; the valid one would be seq k, stamp t); returns {reason: count}."""
        good = {"v": 1, "type": "measurement", "seq": k, "t": t, "ee": pose}

        def variant(**changes):
            m = dict(good, **changes)
            return json.dumps({key: value for key, value in m.items() if value is not None})

        cases = [
            (b" " * 9000, "too_large", "9000 bytes, at most 8192", None),
            (b"{", "invalid_json", "not a JSON document", None),
            ('{"v": 1, "v": 1, "type": "status"}', "invalid_json", "duplicate field 'v'", None),
            (json.dumps(dict(good, t=float("nan"))), "non_finite", "NaN and Infinity are not JSON numbers", None),
            ('{"v": 1, "type": "measurement", "seq": %d, "t": 1e999}' % k, "non_finite", "outside the range of a double", None),
            (variant(v=2), "version", "unsupported protocol version 2", k),
            (variant(seq=None), "schema", "missing field 'seq'", None),
            (variant(ee={"p": pose["p"][:2]}), "schema", "'ee.p' must be an array of 3 numbers", k),
            (variant(seq=k - 1), "sequence", "is not after the last accepted seq %d (a duplicate)" % (k - 1), k - 1),
            (variant(seq=k - 5), "sequence", "(out of order)", k - 5),
            (variant(t=last_t), "measurement", "measurement.time: must increase", k),
            (variant(ee={"p": [0.0, 0.0, 1.0]}), "measurement", "outside the workspace", k),
        ]
        before = client.status()
        counts = {}
        for data, reason, text, seq in cases:
            reply = client.send_raw(data)
            self.assertEqual(reply["type"], "error", (data[:80], reply))
            self.assertEqual(reply["reason"], reason, (data[:80], reply))
            self.assertIn(text, reply["message"])
            self.assertEqual(reply["seq"], seq, (data[:80], reply))
            self.assertEqual(reply["last_seq"], k - 1)
            counts[reason] = counts.get(reason, 0) + 1
        with self.assertRaises(BridgeError) as ctx:  # through send(): the error reply is raised
            client.send({"t": last_t, "ee": pose})
        self.assertEqual(ctx.exception.reason, "measurement")
        counts["measurement"] += 1
        client.seq = k  # send() used k for the rejected one; the loop goes on with it
        after = client.status()
        for key in ("step", "time", "t", "last_seq", "command", "tip"):
            self.assertEqual(after[key], before[key], key)
        self.assertEqual(after["counters"]["rejected_total"], before["counters"]["rejected_total"] + len(cases) + 1)
        return counts

    def test_demo_robot_against_a_server_with_a_message_limit(self):
        # 1 status request of the demo + 6 measurements: the server stops by itself, exit 0.
        server = self.start("--max-messages", "7")
        demo = subprocess.run([PYTHON, "-m", "isoneedle.bridge", "--port", str(server.port), "--steps", "6",
                               "--timeout", str(TIMEOUT)], cwd=ROOT, capture_output=True, text=True, timeout=2 * TIMEOUT)
        self.assertEqual(demo.returncode, 0, demo.stdout + demo.stderr)
        self.assertIn("gel_curve (iso), step 0: 6 steps of 0.02 s", demo.stdout)
        self.assertIn("seq 5 step 6 t 0.120 s", demo.stdout)
        self.assertIn("final tip-target distance", demo.stdout)
        server.process.wait(timeout=TIMEOUT)
        self.assertEqual(server.process.returncode, 0, server.output())
        self.assertIn("stopped (message limit reached): 7 messages, 6 measurements stepped, 1 status requests, 0 rejected",
                      server.output())
        # Nobody listens there any more: the demo says so and exits 1.
        gone = subprocess.run([PYTHON, "-m", "isoneedle.bridge", "--port", str(server.port), "--steps", "1",
                               "--timeout", "5"], cwd=ROOT, capture_output=True, text=True, timeout=TIMEOUT)
        self.assertEqual(gone.returncode, 1, gone.stdout + gone.stderr)
        self.assertIn("error:", gone.stderr)

    def test_bad_options_exit_two(self):
        cases = [
            (["--bind", "localhost"], "--bind: expected a numeric IPv4 or IPv6 address"),
            (["--port", "70000"], "--port"),
            (["--method", "sideways"], "--method"),
            (["--duration", "0"], "--duration: expected a finite time > 0 s"),
            (["--duration", "1", "--max-messages", "3"], "excludes"),
            (["--max-messages", "0"], "--max-messages"),
        ]
        for args, message in cases:
            r = subprocess.run([cli(), "serve", str(self.scenario), *args], cwd=ROOT, capture_output=True, text=True,
                               timeout=TIMEOUT, stdin=subprocess.DEVNULL)
            self.assertEqual(r.returncode, 2, (args, r.stdout, r.stderr))
            self.assertIn(message, r.stderr, args)
        demo = subprocess.run([PYTHON, "-m", "isoneedle.bridge", "--steps", "0"], cwd=ROOT, capture_output=True, text=True,
                              timeout=TIMEOUT)
        self.assertEqual(demo.returncode, 2)
        self.assertIn("--steps: expected at least 1", demo.stderr)


if __name__ == "__main__":
    unittest.main()
