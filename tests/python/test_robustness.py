"""Robustness of the pybind11 module `isoneedle` (python/bindings.cpp): threads and error messages.

Run by ctest (python.robustness) as `/usr/bin/python3 -m unittest test_robustness` with PYTHONPATH
pointing at the built module; the scenario is test_bindings.py's small box.
- step() releases the GIL: two Python threads stepping one simulation (or one control loop) must
  take turns (a per-object lock), not run two steps of one object at once;
- every C++ exception reaches Python as a Python exception with a non-empty, valid message, and
  an index out of range is an IndexError naming the index and the count.
"""
import os
import tempfile
import threading
import unittest

import isoneedle
from test_bindings import write_scenario


def run_in_threads(count, target):
    """Runs target(k) on `count` threads started together; returns the exceptions they raised."""
    errors = []
    barrier = threading.Barrier(count)

    def body(k):
        try:
            barrier.wait()
            target(k)
        except BaseException as e:  # noqa: BLE001 -- reported by the test
            errors.append(e)

    threads = [threading.Thread(target=body, args=(k,)) for k in range(count)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return errors


class ThreadsTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory(prefix="isoneedle_py_threads_")
        cls.path, _ = write_scenario(cls.tmp.name)

    @classmethod
    def tearDownClass(cls):
        cls.tmp.cleanup()

    def test_two_threads_stepping_one_simulation_take_turns(self):
        sim = isoneedle.InsertionSimulation(isoneedle.load_scenario(self.path))
        per_thread = 12
        seen = [[], []]

        def stepper(k):
            for _ in range(per_thread):
                seen[k].append(sim.step()["step"])
                sim.needle_positions()  # reads while the other thread steps
                sim.last_report()

        errors = run_in_threads(2, stepper)
        self.assertEqual(errors, [])
        self.assertEqual(sim.step_count, 2 * per_thread)
        # Each step ran once, whole: the reports numbered 1..24, each returned to exactly one thread.
        self.assertEqual(sorted(seen[0] + seen[1]), list(range(1, 2 * per_thread + 1)))
        for s in seen:
            self.assertEqual(s, sorted(s))

    def test_two_threads_updating_one_control_loop_take_turns(self):
        loop = isoneedle.ControlLoop(self.path, method="none", deadline_ms=1e9)
        h = loop.time_step
        lock = threading.Lock()
        clock = [0]
        steps = []

        def updater(_):
            for _ in range(8):
                with lock:  # strictly increasing measurement times, handed out in order
                    clock[0] += 1
                    t = clock[0] * h
                try:
                    steps.append(loop.update(t)["step"])
                except isoneedle.InputError:
                    pass  # the other thread's later time got in first: rejected, nothing changed
                loop.needle_positions()

        errors = run_in_threads(2, updater)
        self.assertEqual(errors, [])
        self.assertEqual(len(set(steps)), len(steps))
        self.assertEqual(loop.timing()["steps"], len(steps))


class ErrorMessageTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory(prefix="isoneedle_py_errors_")
        cls.path, _ = write_scenario(cls.tmp.name)

    @classmethod
    def tearDownClass(cls):
        cls.tmp.cleanup()

    def test_invalid_utf8_input_gives_a_readable_input_error(self):
        with self.assertRaises(isoneedle.InputError) as ctx:
            isoneedle.parse_scenario(b"\xff\xfe", "bytes", self.tmp.name)
        message = str(ctx.exception)
        self.assertTrue(message, "the message must not be empty")
        self.assertIn("bytes", message)
        self.assertIn("syntax error", message)
        message.encode("utf-8")  # valid text
        self.assertIn("\\xff", message)  # the undecodable byte is shown, escaped

    def test_index_out_of_range_is_an_index_error_naming_index_and_count(self):
        sim = isoneedle.InsertionSimulation(isoneedle.load_scenario(self.path))
        for call in (sim.tissue_punctured, sim.tissue_positions, sim.tissue_name, sim.tissue_von_mises):
            with self.assertRaises(IndexError) as ctx:
                call(12345)
            message = str(ctx.exception)
            self.assertIn("12345", message)
            self.assertIn("1 tissue", message)
            self.assertNotIn("_M_range_check", message)
        loop = isoneedle.ControlLoop(self.path, method="none")
        with self.assertRaises(IndexError) as ctx:
            loop.tissue_positions(7)
        self.assertIn("7", str(ctx.exception))
        self.assertIn("1 tissue", str(ctx.exception))

    def test_every_error_has_a_message(self):
        cases = [
            lambda: isoneedle.load_scenario(self.tmp.name + "/missing.jsonc"),
            lambda: isoneedle.parse_scenario("{", "x", self.tmp.name),
            lambda: isoneedle.parse_scenario("", "x", self.tmp.name),
            lambda: isoneedle.InsertionSimulation(isoneedle.load_scenario(self.path), backend="\xff"),
        ]
        for case in cases:
            with self.assertRaises(isoneedle.Error) as ctx:
                case()
            self.assertTrue(str(ctx.exception))


class AggregateStudyInputTest(unittest.TestCase):
    """aggregate_study takes trial records from anywhere (Dask workers): each is checked first."""

    def setUp(self):
        self.tmp = tempfile.TemporaryDirectory()
        self.path, _ = write_scenario(self.tmp.name)
        self.options = {"scenarios": [self.path], "methods": ["none"], "trials": 1, "plots": False,
                        "duration": 0.06, "out_dir": self.tmp.name + "/study"}
        os.makedirs(self.options["out_dir"])
        self.trial = isoneedle.run_study_trial(self.options, 0, "none", 0, self.tmp.name + "/worker", 1)
        self.assertFalse(self.trial["error"], self.trial["error"])

    def tearDown(self):
        self.tmp.cleanup()

    def expect_input_error(self, trials, *fragments):
        with self.assertRaises(isoneedle.InputError) as ctx:
            isoneedle.aggregate_study(self.options, trials, 1)
        for fragment in fragments:
            self.assertIn(fragment, str(ctx.exception))

    def test_a_record_that_is_no_dict_is_named(self):
        self.expect_input_error([[("scenario", 0)]], "trials[0]", "expected a dict")

    def test_a_key_of_the_wrong_type_is_named(self):
        self.trial["trial"] = "zero"
        self.expect_input_error([self.trial], "trials[0]: trial", "wrong type")

    def test_a_series_shorter_than_the_steps_is_refused(self):
        self.trial["series"]["angle"] = self.trial["series"]["angle"][:1]
        self.expect_input_error([self.trial], "series 'angle' has 1 entries")

    def test_extra_cannot_replace_what_the_summary_says(self):
        failed = dict(self.trial, error="diverged")
        with self.assertRaises(isoneedle.InputError) as ctx:
            isoneedle.aggregate_study(self.options, [failed], 1, {"status": "complete"})
        self.assertIn("key 'status' is the summary's own", str(ctx.exception))
        summary = isoneedle.aggregate_study(self.options, [self.trial], 1, {"cluster": "local"})
        self.assertEqual(summary.extra, {"cluster": "local"})
        self.assertEqual(summary.to_dict()["cluster"], "local")
        for key in ("failed_trials", "figures", "runs"):  # the summary's own, even when it leaves them out
            with self.subTest(key=key), self.assertRaises(isoneedle.InputError):
                isoneedle.aggregate_study(self.options, [self.trial], 1, {key: []})

    def test_a_study_option_of_the_wrong_type_is_named(self):
        for key, value, expected in (("trials", "3", "an integer"), ("methods", "iso", "a list of method names"),
                                     ("duration", "long", "a number (s)"), ("plots", "yes", "True or False")):
            with self.subTest(key=key):
                with self.assertRaises(isoneedle.InputError) as ctx:
                    isoneedle.load_study(dict(self.options, **{key: value}))
                self.assertIn("study options: %s: expected %s, got" % (key, expected), str(ctx.exception))

    def test_a_good_record_is_aggregated(self):
        summary = isoneedle.aggregate_study(self.options, [self.trial], 1)
        self.assertEqual(summary.status, "complete")


if __name__ == "__main__":
    unittest.main()
