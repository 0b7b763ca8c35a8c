"""Tests of the editable Scenario (python/scenario_object.cpp): to_dict, from_dict, replace.

Run by ctest (python.scenario_edit) as `/usr/bin/python3 -m unittest test_scenario_edit` with
PYTHONPATH pointing at the built module. A scenario from a dict or an edit is validated exactly as
a file is: the same InputError where ('<file>:/json/pointer') and message as the file with that
content, read by load_scenario.
"""
import copy
import json
import os
import pathlib
import pickle
import tempfile
import unittest

import numpy as np

import isoneedle
from test_bindings import write_scenario

REPOSITORY = pathlib.Path(__file__).resolve().parents[2]


class ScenarioEditTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory(prefix="isoneedle_py_edit_")
        cls.path, _ = write_scenario(cls.tmp.name)
        cls.scenario = isoneedle.load_scenario(cls.path)
        cls.files = os.path.join(cls.tmp.name, "files")
        os.makedirs(cls.files)

    @classmethod
    def tearDownClass(cls):
        cls.tmp.cleanup()

    def file_error(self, document, name="edited.jsonc"):
        """The InputError message load_scenario gives for `document` written to a file `name` (in a
        folder of its own: the box's file stays as it is)."""
        path = os.path.join(self.files, name)
        with open(path, "w") as f:
            json.dump(document, f)
        with self.assertRaises(isoneedle.InputError) as ctx:
            isoneedle.load_scenario(path)
        return str(ctx.exception)

    def test_to_dict_is_the_file_with_resolved_mesh_paths(self):
        d = self.scenario.to_dict()
        with open(self.path) as f:
            text = f.read()
        written = json.loads(text[text.index("\n") + 1:])  # the file less its comment line
        self.assertEqual(d["tissues"][0]["mesh"]["file"], os.path.join(self.tmp.name, "box.msh"))
        written["tissues"][0]["mesh"]["file"] = d["tissues"][0]["mesh"]["file"]
        self.assertEqual(d, written)
        self.assertEqual(self.scenario.base_dir, os.path.normpath(self.tmp.name))
        json.dumps(d)  # plain JSON values only
        # A copy: editing it changes nothing.
        d["duration"] = 99.0
        self.assertEqual(self.scenario.to_dict()["duration"], 0.4)

    def test_from_dict_round_trip_anywhere(self):
        d = self.scenario.to_dict()
        elsewhere = tempfile.mkdtemp(prefix="isoneedle_py_cwd_")
        cwd = os.getcwd()
        try:
            os.chdir(elsewhere)  # absolute mesh paths: the working directory does not matter
            again = isoneedle.Scenario.from_dict(d)
        finally:
            os.chdir(cwd)
            os.rmdir(elsewhere)
        self.assertEqual(again, self.scenario)
        self.assertEqual(again.name, "python_box")
        # Relative paths resolve against base_dir.
        d["tissues"][0]["mesh"]["file"] = "box.msh"
        rel = isoneedle.Scenario.from_dict(d, base_dir=pathlib.Path(self.tmp.name))
        self.assertEqual(rel, self.scenario)
        self.assertEqual(rel.base_dir, os.path.normpath(self.tmp.name))
        # The name: in messages, and its stem is the scenario's name when the dict has none.
        del d["name"]
        self.assertEqual(isoneedle.Scenario.from_dict(d, base_dir=self.tmp.name, name="sweep_3.json").name, "sweep_3")

    def test_from_dict_errors_equal_the_files(self):
        base = self.scenario.to_dict()
        cases = [
            (lambda d: d.update(duraton=1), "/duraton", "did you mean 'duration'?"),
            (lambda d: d["tissues"][0]["material"].update(poisson_ratio=0.7), "/tissues/0/material/poisson_ratio", "(-1, 0.5)"),
            (lambda d: d["needle"].update(colour="red"), "/needle/colour", "unknown field 'colour'"),
            (lambda d: d.update(time_step=5.0), "/time_step", "expected a time step <= duration"),
            (lambda d: d["tissues"][0]["mesh"].update(file="missing.msh"), "/tissues/0/mesh/file", "mesh file not found"),
            (lambda d: d.update(tissues=[]), "/tissues", "at least one tissue is required"),
        ]
        for mutate, pointer, message in cases:
            d = copy.deepcopy(base)
            mutate(d)
            with self.assertRaises(isoneedle.InputError) as ctx:
                isoneedle.Scenario.from_dict(d, base_dir=self.files, name="edited.jsonc")
            text = str(ctx.exception)
            self.assertTrue(text.startswith("edited.jsonc:" + pointer + ": "), text)
            self.assertIn(message, text)
            self.assertEqual(text, self.file_error(d))

    def test_from_dict_refuses_what_no_file_can_hold(self):
        d = self.scenario.to_dict()
        cases = [
            ({**d, "duration": float("nan")}, "scenario.json:/duration: expected a finite number"),
            ({**d, "gravity": [0, 0, float("-inf")]}, "scenario.json:/gravity/2: expected a finite number"),
            ({**d, "needle": {1: 2}}, "scenario.json:/needle: expected str keys"),
            ({**d, "name": object()}, "scenario.json:/name: expected a JSON value"),
        ]
        deep = []
        for _ in range(100):
            deep = [deep]
        cases.append(({**d, "output": deep}, "nested deeper than 64 levels"))
        for document, message in cases:
            with self.assertRaises(isoneedle.InputError) as ctx:
                isoneedle.Scenario.from_dict(document)
            self.assertIn(message, str(ctx.exception))
        with self.assertRaises(isoneedle.InputError) as ctx:
            isoneedle.Scenario.from_dict([1, 2])
        self.assertIn("scenario.json:/: expected an object", str(ctx.exception))

    def test_replace_paths_and_fields(self):
        s = self.scenario
        t = s.replace({"tissues/0/material/young_modulus": 4e4, "/needle/edges": np.int64(7),
                       "needle/base": np.array([0.0012, 0.0007, 0.052])}, duration=0.2)
        d = t.to_dict()
        self.assertEqual(d["tissues"][0]["material"]["young_modulus"], 4e4)
        self.assertEqual(d["needle"]["edges"], 7)
        self.assertEqual(d["needle"]["base"], [0.0012, 0.0007, 0.052])
        self.assertEqual(t.duration, 0.2)
        self.assertEqual(s.duration, 0.4)  # unchanged
        self.assertNotEqual(s, t)
        self.assertEqual(t.source, s.source)
        # None removes a field; objects on the way are created; '-' appends.
        u = s.replace({"interaction": None, "control/model/stiffness_scale": 2.0,
                       "trajectory/points/-": [0.0012, 0.0007, -0.006]})
        d = u.to_dict()
        self.assertNotIn("interaction", d)
        self.assertEqual(d["control"]["model"], {"stiffness_scale": 2.0})
        self.assertEqual(len(d["trajectory"]["points"]), 3)
        self.assertEqual(s.replace(output=None), s)  # removing an absent field changes nothing
        # An edit back gives an equal scenario.
        self.assertEqual(t.replace({"tissues/0/material/young_modulus": 20e3, "needle/edges": 5,
                                    "needle/base": [0.0012, 0.0007, 0.051]}, duration=0.4), s)

    def test_replace_errors_name_the_path(self):
        s = self.scenario
        cases = [
            ({"tissues/0/material/young_modulus": -1}, "box.jsonc:/tissues/0/material/young_modulus: expected a number in (0, 10000000000] Pa, got -1"),
            ({"tissues/0/material/young_modulus": "soft"}, "box.jsonc:/tissues/0/material/young_modulus: expected a number, got a string"),
            ({"tissues/3/name": "x"}, "box.jsonc:/tissues/3: no element 3: the array has 1 (0 to 0)"),
            ({"tissues/x/name": "x"}, "box.jsonc:/tissues/x: expected an array index"),
            ({"duration/x": 1}, "box.jsonc:/duration: cannot edit 'x' inside a number"),
            ({"needle/colour": "red"}, "box.jsonc:/needle/colour: unknown field 'colour'"),
            ({"": 1}, "an edit needs the path of a field"),
            ({"a~2b": 1}, "'~' in a path must be ~0"),
        ]
        for edits, message in cases:
            with self.assertRaises(isoneedle.InputError) as ctx:
                s.replace(edits)
            self.assertIn(message, str(ctx.exception))
        with self.assertRaises(isoneedle.InputError) as ctx:
            s.replace(durationn=1.0)
        self.assertIn("box.jsonc:/durationn: unknown field 'durationn' (did you mean 'duration'?)", str(ctx.exception))
        with self.assertRaises(isoneedle.InputError):
            s.replace([("duration", 1.0)])
        # The same message as the file with that content.
        d = s.to_dict()
        d["tissues"][0]["material"]["young_modulus"] = -1
        with self.assertRaises(isoneedle.InputError) as ctx:
            s.replace({"tissues/0/material/young_modulus": -1})
        self.assertEqual(str(ctx.exception), self.file_error(d, name="box.jsonc"))

    def test_edited_scenarios_run(self):
        soft = self.scenario.replace({"tissues/0/material/young_modulus": 5e3})
        stiff = self.scenario.replace({"tissues/0/material/young_modulus": 80e3})
        sims = [isoneedle.InsertionSimulation(s) for s in (soft, stiff)]
        self.assertEqual(sims[0].scenario, soft)
        moved = []
        for sim in sims:
            start = sim.tissue_positions(0)
            for _ in range(15):
                sim.step()
            moved.append(np.abs(sim.tissue_positions(0) - start).max())
        # The same open-loop insertion pushes the stiffer box less.
        self.assertGreater(moved[0], 0.0)
        self.assertLess(moved[1], moved[0])
        with isoneedle.ControlLoop(stiff, method="iso") as loop:
            self.assertEqual(loop.scenario, stiff)
            loop.update(loop.time_step)
        # A path is accepted wherever a Scenario is.
        self.assertEqual(isoneedle.InsertionSimulation(pathlib.Path(self.path)).scenario, self.scenario)

    def test_pickle_and_parse(self):
        t = self.scenario.replace(duration=0.3)
        again = pickle.loads(pickle.dumps(t))
        self.assertEqual(again, t)
        self.assertEqual(again.base_dir, t.base_dir)
        with open(self.path) as f:
            parsed = isoneedle.parse_scenario(f.read(), "box.jsonc", self.tmp.name)
        self.assertEqual(parsed, self.scenario)
        self.assertEqual(parsed.to_dict(), self.scenario.to_dict())
        with self.assertRaises(TypeError):
            hash(t)  # == compares values: unhashable, as a dict is

    def test_shipped_scenarios_round_trip(self):
        for path in sorted((REPOSITORY / "scenarios").glob("*.jsonc")):
            s = isoneedle.load_scenario(path)
            again = isoneedle.Scenario.from_dict(json.loads(json.dumps(s.to_dict())), name=path.name)
            self.assertEqual(again, s, path.name)


if __name__ == "__main__":
    unittest.main()
