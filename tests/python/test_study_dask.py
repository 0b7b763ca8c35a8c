"""Distributed studies (`python3 -m isoneedle.study`, python/isoneedle/study.py) on Dask.

Run by ctest (python.study_dask) as `/usr/bin/python3 -m unittest test_study_dask` with PYTHONPATH
pointing at the built package and ISONEEDLE_CLI at the built `isoneedle` command-line tool.
- A real scheduler and two worker processes (Debian's dask-scheduler / dask-worker, on 127.0.0.1
  with ports chosen by the system, found through a scheduler file): a 2-scenario x 2-method x
  2-trial study whose aggregates equal those of `isoneedle study` of the same inputs, bit for bit
  except the step times;
- a worker killed during a study: the study completes with every trial exactly once;
- the local cluster (no --scheduler) runs on its own, figures included;
- a trial that fails is retried once, then listed in the summary, and the study goes on;
- bad options exit with 2 and a message naming the option.
Every process a test starts is ended by the test, also when it fails.
"""
import contextlib
import csv
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import unittest
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PYTHON = sys.executable
GEL = "scenarios/gel_curve.jsonc"      # no respiration: its trials are the same run
LIVER = "scenarios/liver_500.jsonc"    # respiration: trial k has phase + 2 pi k / trials
# The step-time columns and keys: measured, so they differ between any two runs.
TIMING_COLUMNS = {"MM_ms_mean", "Inv_ms_mean", "FE_ms_mean", "free_motion_ms", "collision_ms", "compliance_ms",
                  "solve_ms", "correction_ms", "total_ms", "inverse_ms"}
TIMING_KEYS = {"step_ms", "step_ms_p50", "MM", "Inv", "FE", "total"}
# What says where and how a study ran, not what it found.
RUN_KEYS = {"machine", "jobs", "cluster"}


def cli():
    path = os.environ.get("ISONEEDLE_CLI", "")
    if not path or not os.access(path, os.X_OK):
        raise AssertionError("ISONEEDLE_CLI must name the built isoneedle tool (set by ctest), got %r" % path)
    return path


def run(args, timeout=300, **kwargs):
    """Runs a command in the repository root; returns the CompletedProcess (output as text)."""
    return subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=timeout, **kwargs)


def study_command(out, *args):
    return [PYTHON, "-m", "isoneedle.study", *args, "--out", str(out)]


def stop_process(process):
    """Ends a process started by a test (its own session: its children too), then reaps it."""
    if process.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGTERM)
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(process.pid, signal.SIGKILL)
            process.wait(timeout=10)


class DaskCluster:
    """dask-scheduler and `workers` dask-worker processes (one thread each, no nanny: a killed
    worker stays dead) on 127.0.0.1, with ports the system chooses."""

    def __init__(self, directory, workers):
        self.directory = Path(directory)
        self.processes = []
        self.workers = []
        self.logs = []
        try:
            self._start_all(workers)
        except BaseException:
            self.close()  # what did start is ended before the error goes on
            raise

    def _start_all(self, workers):
        scheduler_file = self.scheduler_file = self.directory / "scheduler.json"
        self.processes.append(self._start("scheduler", ["dask-scheduler", "--host", "127.0.0.1", "--port", "0",
                                                        "--no-dashboard", "--scheduler-file", str(scheduler_file)]))
        self.address = self._wait_for_address(scheduler_file)
        for k in range(workers):
            worker = self._start("worker%d" % k, ["dask-worker", "--scheduler-file", str(scheduler_file), "--host", "127.0.0.1",
                                                  "--nthreads", "1", "--no-nanny", "--no-dashboard", "--name", "worker%d" % k,
                                                  "--local-directory", str(self.directory / "workers"),
                                                  "--death-timeout", "60"])
            self.processes.append(worker)
            self.workers.append(worker)
        self._wait_for_workers(workers)

    def _start(self, name, command):
        log = open(self.directory / (name + ".log"), "w")
        self.logs.append(log)
        # TMPDIR and the workers' folders inside the test's folder: a killed worker's leftovers go with it.
        environment = dict(os.environ, TMPDIR=str(self.directory))
        return subprocess.Popen(command, cwd=self.directory, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                                env=environment)

    def _wait_for_address(self, scheduler_file, timeout=60):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if scheduler_file.exists():
                with contextlib.suppress(ValueError, KeyError):
                    return json.loads(scheduler_file.read_text())["address"]
            if self.processes[0].poll() is not None:
                break
            time.sleep(0.2)
        raise AssertionError("dask-scheduler did not start:\n" + self.log("scheduler"))

    def _wait_for_workers(self, count, timeout=90):
        from distributed import Client

        with Client(self.address, timeout=30) as client:
            try:
                client.wait_for_workers(count, timeout=timeout)
            except Exception as e:
                raise AssertionError("%d dask-worker processes did not connect: %s\n%s" % (
                    count, e, "\n".join(self.log("worker%d" % k) for k in range(count)))) from e

    def log(self, name):
        path = self.directory / (name + ".log")
        return "--- %s ---\n%s" % (name, path.read_text() if path.exists() else "(no log)")

    def close(self):
        for process in reversed(self.processes):
            stop_process(process)
        for log in self.logs:
            log.close()


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def without(value, keys):
    """`value` with the given keys removed at every level (JSON objects)."""
    if isinstance(value, dict):
        return {k: without(v, keys) for k, v in value.items() if k not in keys}
    if isinstance(value, list):
        return [without(v, keys) for v in value]
    return value


class DistributedStudyTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.scratch = tempfile.mkdtemp(prefix="isoneedle-study-")
        cls.addClassCleanup(shutil.rmtree, cls.scratch, True)
        cls.cluster = DaskCluster(cls.scratch, 2)
        cls.addClassCleanup(cls.cluster.close)

    def assert_same_rows(self, ours, theirs, what):
        self.assertEqual(len(ours), len(theirs), what)
        self.assertGreater(len(ours), 0, what)
        self.assertEqual(list(ours[0].keys()), list(theirs[0].keys()), what)
        for k, (a, b) in enumerate(zip(ours, theirs)):
            for column in a:
                if column not in TIMING_COLUMNS:
                    self.assertEqual(a[column], b[column], "%s row %d column %s" % (what, k, column))

    def test_aggregates_equal_the_cli_study(self):
        args = [GEL, LIVER, "--methods", "iso,virtual", "--trials", "2", "--duration", "0.2", "--no-plots"]
        dask_out, cli_out = Path(self.scratch) / "dask", Path(self.scratch) / "cli"
        ours = run(study_command(dask_out, *args, "--scheduler", self.cluster.address))
        self.assertEqual(ours.returncode, 0, ours.stdout + ours.stderr + self.cluster.log("worker0") + self.cluster.log("worker1"))
        theirs = run([cli(), "study", *args, "--jobs", "2", "--out", str(cli_out)])
        self.assertEqual(theirs.returncode, 0, theirs.stdout + theirs.stderr)
        self.assertIn("8/8", ours.stderr, "the progress bar counts the trials")

        # The same files, and the same results in them.
        def files(root):
            return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())
        self.assertEqual(files(dask_out), files(cli_out))
        for scenario in ("gel_curve", "liver_500"):
            for method in ("iso", "virtual"):
                name = "%s_%s.csv" % (scenario, method)
                self.assert_same_rows(read_csv(dask_out / name), read_csv(cli_out / name), name)
                for k in range(2):
                    run_dir = Path("runs") / scenario / method / ("trial_%d" % k)
                    self.assert_same_rows(read_csv(dask_out / run_dir / "steps.csv"), read_csv(cli_out / run_dir / "steps.csv"),
                                          str(run_dir / "steps.csv"))
                    a, b = (json.loads((d / run_dir / "summary.json").read_text()) for d in (dask_out, cli_out))
                    self.assertEqual(without(a, TIMING_KEYS), without(b, TIMING_KEYS), str(run_dir / "summary.json"))
        a, b = (json.loads((d / "summary.json").read_text()) for d in (dask_out, cli_out))
        self.assertEqual(without(a, TIMING_KEYS | RUN_KEYS), without(b, TIMING_KEYS | RUN_KEYS))
        self.assertEqual(a["status"], "complete")
        self.assertNotIn("failed_trials", a)
        self.assertEqual(a["cluster"]["scheduler"], self.cluster.address)
        self.assertEqual(a["cluster"]["workers"], 2)
        # The trials are the study's: the liver's two respiration phases give two different runs,
        # the gel's two trials the same one.
        for scenario in a["scenarios"]:
            for method in scenario["methods"]:
                finals = [t["final_distance_mm"] for t in method["per_trial"]]
                self.assertEqual([t["trial"] for t in method["per_trial"]], [0, 1])
                if scenario["name"] == "liver_500":
                    self.assertNotEqual(finals[0], finals[1], "respiration phase per trial")
                else:
                    self.assertEqual(finals[0], finals[1])


class WorkerLostTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.scratch = tempfile.mkdtemp(prefix="isoneedle-study-lost-")
        cls.addClassCleanup(shutil.rmtree, cls.scratch, True)
        cls.cluster = DaskCluster(cls.scratch, 2)
        cls.addClassCleanup(cls.cluster.close)

    def test_a_worker_killed_mid_study_has_its_trials_run_elsewhere(self):
        trials = 6
        out = Path(self.scratch) / "out"
        client = subprocess.Popen(study_command(out, GEL, "--methods", "iso,virtual", "--trials", str(trials), "--duration", "0.3",
                                                "--no-plots", "--scheduler-file", str(self.cluster.scheduler_file)),
                                  cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
        self.addCleanup(stop_process, client)
        # Kill worker 1 once the first result is in: the study is under way, worker 1 has a trial
        # in flight and others queued.
        deadline = time.monotonic() + 240
        while not list(out.glob("runs/*/*/*/summary.json")):
            if client.poll() is not None:  # (reading its output before it ends would wait for the end)
                self.fail("the study ended before any trial was written: " + "".join(client.communicate()))
            self.assertLess(time.monotonic(), deadline, "no trial finished in time")
            time.sleep(0.05)
        self.cluster.workers[1].kill()
        self.cluster.workers[1].wait(timeout=10)
        written_at_kill = len(list(out.glob("runs/*/*/*/summary.json")))
        self.assertLess(written_at_kill, 2 * trials, "the worker must be lost while trials remain")
        stdout, stderr = client.communicate(timeout=300)
        self.assertEqual(client.returncode, 0, stdout + stderr + self.cluster.log("worker0"))
        summary = json.loads((out / "summary.json").read_text())
        self.assertEqual(summary["status"], "complete")
        self.assertNotIn("failed_trials", summary)
        for method in summary["scenarios"][0]["methods"]:
            self.assertEqual([t["trial"] for t in method["per_trial"]], list(range(trials)), method["method"])
        for method in ("iso", "virtual"):
            folders = sorted(p.name for p in (out / "runs" / "gel_curve" / method).iterdir())
            self.assertEqual(folders, ["trial_%d" % k for k in range(trials)])
            for k in range(trials):
                rows = read_csv(out / "runs" / "gel_curve" / method / ("trial_%d" % k) / "steps.csv")
                self.assertEqual(len(rows), 15, "one row per step, written once")


class LocalClusterTest(unittest.TestCase):
    def test_without_a_scheduler_a_local_cluster_runs_the_study(self):
        with tempfile.TemporaryDirectory(prefix="isoneedle-study-local-") as scratch:
            out = Path(scratch) / "out"
            r = run(study_command(out, GEL, "--methods", "iso", "--trials", "2", "--duration", "0.2", "--jobs", "2"),
                    env=dict(os.environ, TMPDIR=scratch))  # the local cluster's worker folders in the test's
            self.assertEqual(r.returncode, 0, r.stdout + r.stderr)
            summary = json.loads((out / "summary.json").read_text())
            self.assertEqual(summary["status"], "complete")
            self.assertEqual(summary["cluster"]["scheduler"], "local")
            self.assertEqual(summary["cluster"]["workers"], 2)
            self.assertEqual(summary["jobs"], 2)
            method = summary["scenarios"][0]["methods"][0]
            self.assertEqual(method["steps"], 10)
            self.assertEqual([t["trial"] for t in method["per_trial"]], [0, 1])
            self.assertEqual(len(read_csv(out / "gel_curve_iso.csv")), 10)
            for f in ("timing.png", "end_errors.png", "gel_curve_errors.png", "runs/gel_curve/iso/trial_1/steps.csv"):
                self.assertTrue((out / f).is_file(), f)
            self.assertEqual(summary["figures"], ["timing.png", "end_errors.png", "gel_curve_errors.png"])
            self.assertIn("gel_curve", r.stdout)


# The trial function of FailedTrialTest (module level: Dask pickles the function of a task, by
# reference for a module's): trial 1 of iso fails every time, trial 0 of iso the first time only.
FLAKY_CALLS, FLAKY_LOCK = {}, threading.Lock()


def flaky_trial(options, scenario, scenario_name, method, trial, runs_per_host):
    from isoneedle import study

    with FLAKY_LOCK:
        FLAKY_CALLS[(method, trial)] = FLAKY_CALLS.get((method, trial), 0) + 1
        attempt = FLAKY_CALLS[(method, trial)]
    if (method, trial) == ("iso", 1) or ((method, trial) == ("iso", 0) and attempt == 1):
        raise study.TrialFailed("scenario %s, method %s, trial %d: injected failure %d" % (scenario_name, method, trial, attempt))
    return FLAKY_REAL_TRIAL[0](options, scenario, scenario_name, method, trial, runs_per_host)


FLAKY_REAL_TRIAL = []


class FailedTrialTest(unittest.TestCase):
    def test_a_failed_trial_is_retried_once_then_listed_and_the_study_goes_on(self):
        # In-process workers, so that the trial function can be replaced by one that fails.
        from distributed import Client, LocalCluster
        import isoneedle
        from isoneedle import study

        FLAKY_CALLS.clear()
        with tempfile.TemporaryDirectory(prefix="isoneedle-study-fail-") as scratch:
            out = Path(scratch) / "out"
            args = study.parse_arguments([str(ROOT / GEL), "--methods", "iso,virtual", "--trials", "2", "--duration", "0.1",
                                          "--no-plots", "--out", str(out)])
            options, names = study._prepare(args)
            original, study.run_trial = study.run_trial, flaky_trial
            FLAKY_REAL_TRIAL[:] = [original]
            stderr = io.StringIO()
            try:
                with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None,
                                  local_directory=scratch) as cluster, \
                        Client(cluster) as client, contextlib.redirect_stderr(stderr):
                    summary, failures = study.run_distributed_study(client, args, options, names,
                                                                    study._cluster_description(client, None))
            finally:
                study.run_trial = original
            self.assertEqual(FLAKY_CALLS[("iso", 1)], 2, "retried once, then given up")
            self.assertEqual(FLAKY_CALLS[("iso", 0)], 2, "the retry succeeded")
            self.assertEqual(FLAKY_CALLS[("virtual", 0)], 1)
            self.assertEqual(summary.status, "incomplete")
            self.assertEqual(len(summary.failed_trials), 1)
            failed = summary.failed_trials[0]
            self.assertEqual((failed.scenario, failed.method, failed.trial), ("gel_curve", "iso", 1))
            self.assertIn("injected failure 2", failed.error)
            self.assertIn("trial failed after 2 tries: scenario gel_curve, method iso, trial 1", stderr.getvalue())
            iso, virtual = summary.scenarios[0].methods
            self.assertEqual([t.trial for t in iso.per_trial], [0])
            self.assertEqual([t.trial for t in virtual.per_trial], [0, 1])
            self.assertEqual(summary.to_dict(), json.loads((out / "summary.json").read_text()))
            self.assertFalse((out / "runs" / "gel_curve" / "iso" / "trial_1").exists())
            self.assertTrue((out / "runs" / "gel_curve" / "iso" / "trial_0" / "summary.json").is_file())
            self.assertEqual(json.loads((out / "summary.json").read_text())["status"], "incomplete")
            self.assertIsInstance(isoneedle.__version__, str)


class BadOptionsTest(unittest.TestCase):
    def test_bad_options_exit_with_2_and_name_the_problem(self):
        with tempfile.TemporaryDirectory(prefix="isoneedle-study-bad-") as scratch:
            out = Path(scratch) / "out"
            garbage, no_address = Path(scratch) / "garbage.json", Path(scratch) / "list.json"
            garbage.write_bytes(b"\x00\xff not json")
            no_address.write_text("[1, 2]")
            cases = [
                ([GEL, "--scheduler-file", str(garbage)], "expected the JSON that dask-scheduler writes"),
                ([GEL, "--scheduler-file", str(no_address)], "an \"address\" string"),
                ([GEL, "--trials", "0"], "--trials"),
                ([GEL, "--trials", "two"], "--trials"),
                ([GEL, "--methods", "iso,sideways"], "--methods"),
                ([GEL, "--duration", "nan"], "--duration"),
                ([GEL, "--jobs", "-1"], "--jobs"),
                ([GEL, "--jobs", "2", "--scheduler", "tcp://127.0.0.1:1"], "--jobs"),
                ([GEL, "--scheduler", "127.0.0.1 8786"], "--scheduler"),
                ([GEL, "--scheduler-file", "no_such_scheduler.json"], "--scheduler-file"),
                (["scenarios/no_such_scenario.jsonc"], "no_such_scenario.jsonc"),
                ([GEL, "--backend", "abacus"], "abacus"),
                ([GEL, "--scheduler", "tcp://127.0.0.1:9", "--connect-timeout", "2"], "--scheduler"),
            ]
            for args, named in cases:
                r = run(study_command(out, *args), timeout=120)
                self.assertEqual(r.returncode, 2, "%s: %s%s" % (args, r.stdout, r.stderr))
                self.assertIn(named, r.stderr, args)
                self.assertFalse((out / "summary.json").exists())


if __name__ == "__main__":
    unittest.main()
