"""Tests of the embedding facade in Python (isoneedle.ControlLoop, python/bindings.cpp).

Run by ctest (python.control_loop) as `/usr/bin/python3 -m unittest test_control_loop` with PYTHONPATH
pointing at the built module. The scenario is test_bindings.py's box with a short needle above it and
a straight trajectory; the loop is closed through a simulated robot that lags one period behind its
commands, and each step's W and W_O are checked against numpy/scipy: W = sum H A^-1 H^T,
W_O = sum H_O A^-1 H^T. Also: the loop as a context manager (closed at the end of its `with` block)
and system() without record_system.
"""
import math
import pathlib
import tempfile
import unittest

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

import isoneedle
from test_bindings import csc, write_scenario


class ControlLoopTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory(prefix="isoneedle_py_loop_")
        cls.path, _ = write_scenario(cls.tmp.name)

    @classmethod
    def tearDownClass(cls):
        cls.tmp.cleanup()

    def check_compliances(self, system, m):
        W = system["W"]
        self.assertEqual(W.shape, (m, m))
        expected_W = np.zeros((m, m))
        checked_O = 0
        for name, a, h, h_o, w_o in zip(system["object_names"], system["A"], system["H"], system["H_O"],
                                        system["W_O"]):
            A, H, H_O = csc(a), csc(h), csc(h_o)
            self.assertEqual(w_o.shape, (H_O.shape[0], m), name)
            if H.nnz == 0:
                continue
            X = scipy.sparse.linalg.splu(A.tocsc()).solve(H.T.toarray())  # A^-1 H^T
            expected_W += H @ X
            if H_O.shape[0] > 0:
                expected_O = H_O @ X
                self.assertLess(np.linalg.norm(w_o - expected_O), 1e-8 * max(np.linalg.norm(expected_O), 1e-30), name)
                checked_O += 1
        scale = np.linalg.norm(expected_W)
        self.assertGreater(scale, 0.0)
        self.assertLess(np.linalg.norm(W - expected_W), 1e-8 * scale)
        return checked_O

    def test_closed_loop_through_a_lagging_robot(self):
        loop = isoneedle.ControlLoop(self.path, method="iso", deadline_ms=1e9, record_system=True)
        h = loop.time_step
        measured = loop.last_output()["command"]["position"]  # the robot starts where the needle base is
        np.testing.assert_allclose(measured, loop.initial_end_effector_position)
        first = None
        checked = 0
        for k in range(12):
            out = loop.update((k + 1) * h, ee_position=measured)
            self.assertEqual(out["step"], k + 1)
            cmd = out["command"]
            self.assertEqual(cmd["position"].shape, (3,))
            self.assertAlmostEqual(np.linalg.norm(cmd["orientation_wxyz"]), 1.0, places=12)
            self.assertTrue(math.isfinite(out["tip_target_distance"]))
            self.assertFalse(out["degraded"]["deadline_overrun"])
            self.assertFalse(out["degraded"]["late"])
            self.assertEqual(out["degraded"]["unsafe"], out["degraded"]["solver"] or out["degraded"]["regularized"])
            self.assertEqual(out["degraded"]["any"], out["degraded"]["unsafe"] or out["degraded"]["late"])
            first = out["tip_target_distance"] if first is None else first
            if out["constraint_count"] > 0:
                checked += self.check_compliances(loop.system(), out["constraint_count"])
            measured = cmd["position"] if k % 2 == 0 else measured  # the robot lags every other period
        self.assertGreater(checked, 0, "no step with constraint rows")
        self.assertLess(out["tip_target_distance"], first)
        report = loop.last_report()
        self.assertEqual(report["objective_jacobian"].shape[1], 6)
        t = loop.timing()
        self.assertEqual(t["steps"], 12)
        self.assertEqual(t["overruns"], 0)
        self.assertLessEqual(t["p50_ms"], t["p99_ms"])
        self.assertLessEqual(t["p99_ms"], t["max_ms"])

    def test_invalid_measurements_change_nothing(self):
        s = isoneedle.load_scenario(self.path)
        a = isoneedle.ControlLoop(s, workspace_radius=0.05)
        b = isoneedle.ControlLoop(s, workspace_radius=0.05)
        h = a.time_step
        a.update(h)
        b.update(h)
        base = a.last_output()["command"]["position"]
        bad = [
            (dict(time=float("nan")), "measurement.time"),
            (dict(time=h), "must increase"),
            (dict(time=2 * h, ee_position=[float("inf"), 0, 0]), "finite"),
            (dict(time=2 * h, ee_position=base, ee_orientation_wxyz=[1, 0, 0, 0.1]), "unit"),
            (dict(time=2 * h, ee_position=base + [0, 0, 0.06]), "outside the workspace"),
            (dict(time=2 * h, target=[0, float("nan"), 0]), "measurement.target"),
            (dict(time=2 * h, ee_position=[1, 2]), "expected 3 values"),
        ]
        for kwargs, message in bad:
            with self.assertRaises(isoneedle.InputError) as ctx:
                b.update(**kwargs)
            self.assertIn(message, str(ctx.exception))
        self.assertEqual(b.timing()["steps"], 1)
        ra, rb = a.update(2 * h, ee_position=base), b.update(2 * h, ee_position=base)
        np.testing.assert_array_equal(ra["command"]["position"], rb["command"]["position"])
        np.testing.assert_array_equal(ra["tip"], rb["tip"])

    def test_bad_options(self):
        with self.assertRaises(isoneedle.InputError):
            isoneedle.ControlLoop(self.path, method="no_such_method")
        with self.assertRaises(isoneedle.InputError):
            isoneedle.ControlLoop(self.path, deadline_ms=0)
        with self.assertRaises(isoneedle.InputError):
            isoneedle.ControlLoop(self.path, backend="no_such_backend")
        # None (or any non-path) is no scenario: never str(None), a file named "None".
        for not_a_path in (None, 3, [self.path]):
            with self.assertRaises(isoneedle.InputError) as ctx:
                isoneedle.ControlLoop(not_a_path)
            self.assertIn("expected a Scenario or a path", str(ctx.exception))
        self.assertIsNotNone(isoneedle.ControlLoop(pathlib.Path(self.path)))

    def test_context_manager_releases_the_loop(self):
        with isoneedle.ControlLoop(self.path, method="iso") as loop:
            self.assertFalse(loop.closed)
            out = loop.update(loop.time_step)
            self.assertEqual(out["step"], 1)
        self.assertTrue(loop.closed)
        self.assertEqual(repr(loop), "<isoneedle.ControlLoop 'python_box': closed>")
        calls = [lambda: loop.update(2 * loop.time_step), loop.timing, loop.last_output, loop.last_report,
                 loop.last_record, loop.system, loop.needle_positions, lambda: loop.tissue_positions(0),
                 lambda: loop.initial_end_effector_position]
        for call in calls:
            with self.assertRaises(isoneedle.Error) as ctx:
                call()
            self.assertIn("the control loop is closed", str(ctx.exception))
        loop.close()  # closing twice is allowed
        # What is fixed at construction stays readable.
        self.assertEqual(loop.scenario.name, "python_box")
        self.assertGreater(loop.time_step, 0)
        # An exception of the block propagates, and the loop is closed all the same.
        with self.assertRaises(ZeroDivisionError):
            with isoneedle.ControlLoop(self.path) as other:
                1 / 0
        self.assertTrue(other.closed)
        explicit = isoneedle.ControlLoop(self.path)
        explicit.close()
        with self.assertRaises(isoneedle.Error):
            explicit.update(0.02)

    def test_system_needs_record_system(self):
        with isoneedle.ControlLoop(self.path) as loop:
            loop.update(loop.time_step)
            with self.assertRaises(isoneedle.Error) as ctx:
                loop.system()
            self.assertIn("record_system=True", str(ctx.exception))
        with isoneedle.ControlLoop(self.path, record_system=True) as loop:
            with self.assertRaises(isoneedle.Error) as ctx:
                loop.system()
            self.assertIn("no update has run yet", str(ctx.exception))
            loop.update(loop.time_step)
            self.assertEqual(loop.system()["object_names"][0], "needle")


if __name__ == "__main__":
    unittest.main()
