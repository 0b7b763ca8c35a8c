"""Tests of the pybind11 module `isoneedle` (python/bindings.cpp).

Run by ctest (python.bindings) as `/usr/bin/python3 -m unittest test_bindings` with PYTHONPATH
pointing at the built module. The scenario is built here: a small tetrahedral box (MSH 2.2 ASCII
written with numpy) and a short needle whose tip starts 1 mm above its top face, so that a tip
contact row appears on the first steps; the tip punctures the surface a few steps later (then
bilateral tip and shaft rows hold it).
"""
import json
import math
import os
import pickle
import subprocess
import sys
import tempfile
import unittest

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

import isoneedle

HALF = 0.01    # m: the box spans [-HALF, HALF]^2 x [-DEPTH, 0]
DEPTH = 0.01   # m
CELLS = (4, 4, 2)


def write_box_msh(path):
    """A structured box split into 6 positively oriented tetrahedra per cell (MSH 2.2 ASCII, metres)."""
    nx, ny, nz = CELLS
    xs = np.linspace(-HALF, HALF, nx + 1)
    ys = np.linspace(-HALF, HALF, ny + 1)
    zs = np.linspace(-DEPTH, 0.0, nz + 1)
    node = lambda i, j, k: (k * (ny + 1) + j) * (nx + 1) + i
    points = np.array([[x, y, z] for z in zs for y in ys for x in xs])
    tets = []
    # Kuhn subdivision of the cube along its main diagonal c0 -> c7.
    paths = [(1, 3), (1, 5), (2, 3), (2, 6), (4, 5), (4, 6)]
    for k in range(nz):
        for j in range(ny):
            for i in range(nx):
                c = [node(i + (b & 1), j + ((b >> 1) & 1), k + ((b >> 2) & 1)) for b in range(8)]
                for a, b in paths:
                    t = [c[0], c[a], c[b], c[7]]
                    p = points[t]
                    if np.linalg.det(np.array([p[1] - p[0], p[2] - p[0], p[3] - p[0]])) < 0:
                        t[1], t[2] = t[2], t[1]
                    tets.append(t)
    with open(path, "w") as f:
        f.write("$MeshFormat\n2.2 0 8\n$EndMeshFormat\n$Nodes\n%d\n" % len(points))
        for n, p in enumerate(points):
            f.write("%d %.17g %.17g %.17g\n" % (n + 1, p[0], p[1], p[2]))
        f.write("$EndNodes\n$Elements\n%d\n" % len(tets))
        for e, t in enumerate(tets):
            f.write("%d 4 2 1 1 %d %d %d %d\n" % (e + 1, t[0] + 1, t[1] + 1, t[2] + 1, t[3] + 1))
        f.write("$EndElements\n")
    return len(points)


def write_scenario(folder):
    node_count = write_box_msh(os.path.join(folder, "box.msh"))
    scenario = {
        "name": "python_box",
        "duration": 0.4,
        "time_step": 0.02,
        "tissues": [{
            "name": "box",
            "mesh": {"file": "box.msh", "unit": "m"},
            "material": {"young_modulus": 20e3, "poisson_ratio": 0.4, "density": 1000},
            "fixed": {"box": {"min": [-1, -1, -DEPTH - 1e-4], "max": [1, 1, -DEPTH + 1e-4]}},
        }],
        # Tip at (1.2, 0.7, 1) mm: above the top face, off the grid lines.
        "needle": {"length": 0.05, "edges": 5, "base": [0.0012, 0.0007, 0.051], "direction": [0, 0, -1]},
        "robot": {"insertion_speed": 0.01, "start_time": 0.0, "insertion_depth": 0.004},
        "interaction": {"puncture_force": 0.2, "contact_distance": 0.002},  # N: punctured after a few steps
        "trajectory": {"points": [[0.0012, 0.0007, 0.0], [0.0012, 0.0007, -0.004]]},
    }
    path = os.path.join(folder, "box.jsonc")
    with open(path, "w") as f:
        f.write("// written by tests/python/test_bindings.py\n" + json.dumps(scenario, indent=1))
    return path, node_count


def csc(t):
    data, indices, indptr, shape = t
    return scipy.sparse.csc_matrix((data, indices, indptr), shape=shape)


class BindingsTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory(prefix="isoneedle_py_")
        cls.path, cls.node_count = write_scenario(cls.tmp.name)

    @classmethod
    def tearDownClass(cls):
        cls.tmp.cleanup()

    def test_load_scenario(self):
        s = isoneedle.load_scenario(self.path)
        self.assertEqual(s.name, "python_box")
        self.assertEqual(s.tissue_names, ["box"])
        self.assertAlmostEqual(s.time_step, 0.02)
        self.assertFalse(s.has_skin)

    def test_reprs_say_what_the_object_is(self):
        sim = isoneedle.InsertionSimulation(isoneedle.load_scenario(self.path))
        sim.step()
        text = repr(sim)
        self.assertTrue(text.startswith("<isoneedle.InsertionSimulation 'python_box': 1 tissues, step 1, t = "), text)
        self.assertIn("backend cpu", text)
        loop = isoneedle.ControlLoop(self.path, method="none")
        self.assertEqual(repr(loop), "<isoneedle.ControlLoop 'python_box': method none, step 0, t = 0.0000 s>")

    def test_import_without_numpy_says_what_is_missing(self):
        # A numpy that cannot be imported (a module of that name raising ImportError, first on the path).
        with tempfile.TemporaryDirectory() as hidden:
            with open(os.path.join(hidden, "numpy.py"), "w") as f:
                f.write("raise ImportError('no numpy here')\n")
            package = os.path.dirname(os.path.dirname(os.path.abspath(isoneedle.__file__)))
            env = dict(os.environ, PYTHONPATH=hidden + os.pathsep + package)
            r = subprocess.run([sys.executable, "-c", "import isoneedle"], env=env, capture_output=True, text=True)
            self.assertNotEqual(r.returncode, 0)
            self.assertIn("isoneedle needs numpy (Debian: apt-get install python3-numpy)", r.stderr)

    def test_bad_input_raises_typed_errors(self):
        with self.assertRaises(isoneedle.InputError) as ctx:
            isoneedle.load_scenario(os.path.join(self.tmp.name, "missing.jsonc"))
        self.assertIsInstance(ctx.exception, ValueError)
        self.assertIsInstance(ctx.exception, isoneedle.Error)
        with self.assertRaises(isoneedle.InputError) as ctx:
            isoneedle.parse_scenario('{"tissues": [], "duraton": 1}', "bad", self.tmp.name)
        s = isoneedle.load_scenario(self.path)
        with self.assertRaises(isoneedle.InputError):
            isoneedle.InsertionSimulation(s, backend="no_such_backend")

    def test_positions_and_step_report(self):
        sim = isoneedle.InsertionSimulation(isoneedle.load_scenario(self.path))
        self.assertTrue(sim.backend_name)
        needle = sim.needle_positions()
        self.assertEqual(needle.shape, (6, 3))
        np.testing.assert_allclose(needle[0], [0.0012, 0.0007, 0.051], atol=1e-12)
        np.testing.assert_allclose(needle[-1], [0.0012, 0.0007, 0.001], atol=1e-12)
        self.assertEqual(sim.tissue_count, 1)
        self.assertEqual(sim.tissue_name(0), "box")
        self.assertEqual(sim.tissue_positions(0).shape, (self.node_count, 3))
        with self.assertRaises(IndexError):
            sim.tissue_positions(1)
        self.assertIsNone(sim.skin_positions())
        r = sim.step()
        for key in ("step", "time", "tip", "target", "tip_target_distance", "constraint_count", "solver_status",
                    "lambda", "times_ms", "events", "insertion_depth", "factor_age", "cg_iterations", "factor_degraded",
                    "factor_wait_ms"):
            self.assertIn(key, r)
        self.assertGreaterEqual(r["factor_wait_ms"], 0.0)
        self.assertIsInstance(r["factor_degraded"], bool)
        self.assertEqual(r["step"], 1)
        self.assertAlmostEqual(r["time"], 0.02)
        self.assertEqual(r["tip"].shape, (3,))
        self.assertAlmostEqual(r["tip_target_distance"], np.linalg.norm(r["tip"] - r["target"]), places=12)
        self.assertEqual(sim.step_count, 1)
        self.assertEqual(sim.last_report()["step"], 1)
        # Arrays are copies: stepping again does not change what the caller holds.
        before = sim.needle_positions()
        kept = before.copy()
        sim.step()
        np.testing.assert_array_equal(before, kept)

    def test_step_record_is_the_row_of_steps_csv(self):
        sim = isoneedle.InsertionSimulation(isoneedle.load_scenario(self.path))
        r = sim.step()
        record = sim.last_record()
        self.assertIsInstance(record, isoneedle.StepRecord)
        self.assertAlmostEqual(record.distance_mm, 1e3 * r["tip_target_distance"], places=12)
        self.assertEqual(record.total_ms, r["times_ms"]["total"])
        self.assertEqual(record.solver_status, r["solver_status"])
        names = [name for name, _ in isoneedle.StepRecord.fields()]
        self.assertEqual(len(names), 28)
        self.assertEqual(isoneedle.steps_csv_header(), ",".join(names) + "\n")
        self.assertEqual(list(record.to_dict()), sorted(names))  # the JSON object's (sorted) keys
        self.assertEqual(len(isoneedle.steps_csv_row(record).split(",")), 28)
        self.assertIn("time_s=0.02", repr(record))

    def test_summaries_are_classes_whose_dicts_are_their_files(self):
        with tempfile.TemporaryDirectory(prefix="isoneedle_py_results_") as tmp:
            options = {"scenarios": [self.path], "methods": ["none"], "trials": 1, "plots": False, "duration": 0.06,
                       "out_dir": os.path.join(tmp, "study")}
            os.makedirs(options["out_dir"])
            trial = isoneedle.run_study_trial(options, 0, "none", 0, os.path.join(tmp, "worker"), 1)
            run = trial["summary"]
            self.assertIsInstance(run, isoneedle.RunSummary)
            folder = isoneedle.study_trial_folder(os.path.join(tmp, "worker"), "python_box", "none", 0)
            with open(os.path.join(folder, "summary.json")) as f:
                self.assertEqual(run.to_dict(), json.load(f))
            with open(os.path.join(folder, "steps.csv")) as f:
                self.assertEqual(f.readline(), isoneedle.steps_csv_header())
            self.assertEqual((run.scenario, run.status, run.steps), ("python_box", "complete", 3))
            self.assertIsInstance(run.final, isoneedle.FinalState)
            self.assertEqual(run.final.distance_mm, run.to_dict()["final"]["distance_mm"])
            self.assertIsNone(run.final.mean_von_mises_net_Pa)
            self.assertIsNone(run.backends)
            self.assertNotIn("backends", run.to_dict())
            self.assertEqual(pickle.loads(pickle.dumps(run)), run)
            self.assertTrue(repr(run).startswith("<isoneedle.RunSummary scenario='python_box' status='complete' steps=3"),
                            repr(run))
            study = isoneedle.aggregate_study(options, [trial], 1)
            self.assertIsInstance(study, isoneedle.StudySummary)
            with open(os.path.join(options["out_dir"], "summary.json")) as f:
                self.assertEqual(study.to_dict(), json.load(f))
            method = study.scenarios[0].methods[0]
            self.assertEqual((method.method, method.steps, method.per_trial[0].trial), ("none", 3, 0))
            self.assertEqual(method.step_ms_end_p50.MM, study.to_dict()["scenarios"][0]["methods"][0]["step_ms_end_p50"]["MM"])
            self.assertEqual(study.failed_trials, [])
            self.assertIsNone(study.figures)
            self.assertEqual(pickle.loads(pickle.dumps(study)), study)

    def test_command_end_effector_moves_the_base(self):
        sim = isoneedle.InsertionSimulation(isoneedle.load_scenario(self.path))
        base0 = sim.needle_positions()[0]
        sim.command_end_effector([0.0, 0.0, -2e-4], [0.0, 0.0, 0.0])
        sim.step()
        np.testing.assert_allclose(sim.needle_positions()[0] - base0, [0, 0, -2e-4], atol=1e-12)
        # Rate limit of the robot (default 50 mm/s, 1 mm per 20 ms step): scaled, same direction.
        sim.command_end_effector(np.array([0.0, 0.0, -0.1]), np.zeros(3))
        sim.step()
        np.testing.assert_allclose(sim.needle_positions()[0] - base0, [0, 0, -2e-4 - 1e-3], atol=1e-12)

    def check_system(self, r):
        """W = sum_n H_n A_n^-1 H_n^T (numpy/scipy), and the exported lambda solves W lambda = delta by its row laws."""
        system = r["system"]
        m = r["constraint_count"]
        W, delta, lam = system["W"], system["delta"], system["lambda"]
        self.assertEqual(W.shape, (m, m))
        self.assertEqual(delta.shape, (m,))
        self.assertEqual(system["object_names"][0], "needle")
        self.assertIn("box", system["object_names"])
        expected = np.zeros((m, m))
        for name, a, h in zip(system["object_names"], system["A"], system["H"]):
            A, H = csc(a), csc(h)
            self.assertEqual(A.shape[0], A.shape[1], name)
            self.assertEqual(H.shape, (m, A.shape[0]), name)
            if H.nnz == 0:
                continue
            X = scipy.sparse.linalg.splu(A.tocsc()).solve(H.T.toarray())  # A^-1 H^T
            expected += H @ X
        scale = np.linalg.norm(expected)
        self.assertGreater(scale, 0.0)
        self.assertLess(np.linalg.norm(W - expected), 1e-8 * scale)
        np.testing.assert_array_equal(lam, r["lambda"])
        self.assertEqual(r["solver_status"], "converged")
        w = W @ lam - delta
        if r["contact_rows"] == m:  # unilateral contact: lambda >= 0, w >= 0, lambda w = 0
            tol = 1e-8 * max(np.abs(delta).max(), 1e-12)
            self.assertTrue(np.all(lam >= 0.0))
            self.assertTrue(np.all(w >= -tol))
            self.assertLess(np.abs(lam * w).max(), tol * max(np.abs(lam).max(), 1.0))
        if r["contact_rows"] == 0:  # all rows bilateral: W lambda = delta
            self.assertLess(np.linalg.norm(w), 1e-8 * np.linalg.norm(delta))

    def test_w_equals_h_a_inverse_h_transpose(self):
        sim = isoneedle.InsertionSimulation(isoneedle.load_scenario(self.path))
        checked_contact = checked_bilateral = 0
        for _ in range(15):
            r = sim.step(export=True)
            if r["constraint_count"] == 0:
                continue
            self.check_system(r)
            checked_contact += r["contact_rows"] > 0
            checked_bilateral += r["tip_rows"] > 0 and r["shaft_rows"] > 0
        self.assertGreater(checked_contact, 0, "no contact row in 15 steps")
        self.assertGreater(checked_bilateral, 0, "the tip did not puncture the box in 15 steps")

    def test_closed_loop_in_a_few_lines(self):
        s = isoneedle.load_scenario(self.path)
        sim = isoneedle.InsertionSimulation(s)
        axis = s.needle_direction
        base0, tip0 = sim.needle_positions()[0], sim.needle_positions()[-1]
        for _ in range(10):
            travelled = (sim.needle_positions()[0] - base0) @ axis
            speed = min(2.0 * (s.insertion_depth - travelled), 0.02)  # m/s, proportional
            sim.command_end_effector(speed * s.time_step * axis, np.zeros(3))
            r = sim.step()
            self.assertTrue(math.isfinite(r["tip_target_distance"]))
        self.assertGreater((sim.needle_positions()[-1] - tip0) @ axis, 1e-3)  # through the top face


if __name__ == "__main__":
    unittest.main()
