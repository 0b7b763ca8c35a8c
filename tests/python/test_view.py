"""A run's VTU frames, its 3D picture and its ParaView script (docs/outputs.md, section 1.3-1.4).

Run by ctest (python.view) as `/usr/bin/python3 -m unittest test_view` with PYTHONPATH pointing at
the built package and ISONEEDLE_CLI at the built `isoneedle` tool. Two runs: the quickstart for 1 s
(contact from the first step, the gel punctured at 0.76 s) and gel_straight for 0.3 s (the tip
still 5 mm above the gel: no contact).
- meshio reads every frame of both runs; a frame's markers always hold the target;
- vtu/run.pvd lists every series at every frame time;
- after the puncture a coupling point carries a force and the needle a curvature;
- view.png is drawn by `run --vtu`, and the needle is drawn where the needle projects;
- open_in_paraview.py opens every series (checked against a stand-in paraview.simple);
- bad input: a folder without frames, a frame out of range, a collection pointing elsewhere.
"""
import json
import os
import subprocess
import sys
import tempfile
import unittest
import xml.etree.ElementTree as ET
from pathlib import Path

import matplotlib.image
import meshio
import numpy as np

from isoneedle import view

ROOT = Path(__file__).resolve().parents[2]
CLI = os.environ.get("ISONEEDLE_CLI", str(ROOT / "build" / "host" / "isoneedle"))


def run_cli(*args):
    return subprocess.run([CLI, *args], cwd=ROOT, capture_output=True, text=True, timeout=600)


class Frames(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory()
        cls.contact = os.path.join(cls.tmp.name, "contact")
        cls.free = os.path.join(cls.tmp.name, "free")
        r = run_cli("run", "scenarios/quickstart.jsonc", "--duration", "1", "--out", cls.contact)
        assert r.returncode == 0, r.stderr
        cls.contact_stdout = r.stdout
        r = run_cli("run", "scenarios/gel_straight.jsonc", "--duration", "0.3", "--no-view", "--out", cls.free)
        assert r.returncode == 0, r.stderr

    @classmethod
    def tearDownClass(cls):
        cls.tmp.cleanup()

    def frames(self, run_dir, series):
        return sorted(Path(run_dir, "vtu", series).glob("frame_*.vtu"))

    def test_meshio_reads_every_frame_with_and_without_contact(self):
        for run_dir in (self.contact, self.free):
            files = sorted(Path(run_dir, "vtu").glob("*/frame_*.vtu"))
            self.assertGreater(len(files), 4, run_dir)
            for f in files:
                mesh = meshio.read(f)
                self.assertGreater(len(mesh.points), 0, f)
        for f in self.frames(self.free, "markers"):
            markers = meshio.read(f)
            self.assertEqual(len(markers.points), 1, "without contact the markers are the target alone")
            self.assertEqual(markers.point_data["kind"].ravel().tolist(), [0.0])

    def test_the_collection_lists_every_series_at_every_time(self):
        root = ET.parse(os.path.join(self.contact, "vtu", "run.pvd")).getroot()
        by_time = {}
        for d in root.iter("DataSet"):
            by_time.setdefault(d.get("timestep"), []).append(d.get("name"))
            self.assertTrue(os.path.isfile(os.path.join(self.contact, "vtu", d.get("file"))), d.get("file"))
        self.assertEqual(len(by_time), len(self.frames(self.contact, "needle")))
        for names in by_time.values():
            self.assertEqual(names, ["gel", "needle", "path", "markers"])

    def test_after_the_puncture_a_coupling_point_carries_a_force(self):
        last = self.frames(self.contact, "markers")[-1]
        markers = meshio.read(last)
        kind = markers.point_data["kind"].ravel()
        self.assertEqual(kind[0], 0)
        self.assertTrue(np.all(kind[1:] == 1))
        self.assertGreaterEqual(len(kind), 2, "the gel is punctured at 0.76 s: a coupling point is laid")
        force = markers.point_data["force"]
        magnitude = markers.point_data["force_magnitude"].ravel()
        np.testing.assert_allclose(np.linalg.norm(force, axis=1), magnitude, rtol=1e-12)
        self.assertEqual(magnitude[0], 0.0, "the target carries no force")
        self.assertGreater(magnitude[1:].max(), 1e-4, "N: the tissue holds the needle at its coupling point")
        needle = meshio.read(self.frames(self.contact, "needle")[-1])
        kappa = needle.point_data["curvature"].ravel()
        self.assertEqual(kappa[0], 0.0)
        self.assertEqual(kappa[-1], 0.0)
        self.assertGreater(kappa.max(), 0.0)
        np.testing.assert_allclose(needle.point_data["bending_stress"].ravel(), 200e9 * 0.723e-3 * kappa, rtol=1e-12)

    def test_run_draws_the_picture_with_the_needle_where_it_projects(self):
        png = os.path.join(self.contact, "view.png")
        self.assertIn("3D picture written to", self.contact_stdout)
        self.assertGreater(os.path.getsize(png), 10_000)
        self.assertFalse(os.path.exists(os.path.join(self.free, "view.png")), "--no-view")
        path, pixels = view.render(self.contact, path=os.path.join(self.tmp.name, "check.png"))
        image = matplotlib.image.imread(path)[:, :, :3]
        height, width = image.shape[:2]
        # Points along the needle's projected segments: drawn black, 3 points wide.
        samples = np.concatenate([a + np.outer(np.linspace(0.1, 0.9, 5), b - a) for a, b in zip(pixels[:-1], pixels[1:])])
        inside = [(int(round(y)), int(round(x))) for x, y in samples if 0 <= x < width and 0 <= y < height]
        self.assertGreater(len(inside), 0.9 * len(samples), "the needle projects into the picture")
        dark = [image[max(y - 1, 0):y + 2, max(x - 1, 0):x + 2].mean(axis=2).min() < 0.2 for y, x in inside]
        self.assertGreater(np.mean(dark), 0.8, "needle pixels where the needle projects")
        # Elsewhere the picture is not black (it would pass the test above by itself).
        self.assertGreater(image.mean(), 0.5)

    def test_the_paraview_script_opens_every_series(self):
        # A stand-in for ParaView's paraview.simple that records what the script opens.
        fake = os.path.join(self.tmp.name, "fake_paraview")
        os.makedirs(os.path.join(fake, "paraview"), exist_ok=True)
        record = os.path.join(self.tmp.name, "opened.json")
        Path(fake, "paraview", "__init__.py").write_text("")
        Path(fake, "paraview", "simple.py").write_text(
            "import json\n"
            "opened = []\n"
            "class Proxy:\n"
            "    def __init__(self, **kw): self.__dict__.update(kw)\n"
            "    def SetRepresentationType(self, t): self.representation = t\n"
            "    def SetScalarBarVisibility(self, view, on): pass\n"
            "    def ApplyPreset(self, name, rescale): pass\n"
            "    def UpdateAnimationUsingDataTimeSteps(self): pass\n"
            "def PVDReader(registrationName, FileName):\n"
            "    opened.append(FileName)\n"
            "    json.dump(opened, open(%r, 'w'))\n"
            "    return Proxy(name=registrationName)\n"
            "def Tube(registrationName, Input): return Proxy(input=Input)\n"
            "def Show(source, view): return Proxy(source=source)\n"
            "def ColorBy(display, field): display.colour = field\n"
            "GetActiveViewOrCreate = GetColorTransferFunction = lambda *a: Proxy()\n"
            "GetAnimationScene = lambda: Proxy()\n"
            "ResetCamera = Render = lambda *a: None\n" % record)
        script = os.path.join(self.contact, "vtu", "open_in_paraview.py")
        r = subprocess.run([sys.executable, script], env={"PYTHONPATH": fake}, capture_output=True, text=True,
                           cwd=self.tmp.name, timeout=60)
        self.assertEqual(r.returncode, 0, r.stderr)
        opened = sorted(os.path.basename(p) for p in json.load(open(record)))
        self.assertEqual(opened, ["gel.pvd", "markers.pvd", "needle.pvd", "path.pvd"])

    def test_bad_input_is_named(self):
        r = run_cli("view", self.tmp.name)
        self.assertEqual(r.returncode, 2)
        self.assertIn(os.path.join(self.tmp.name, "vtu", "run.pvd"), r.stderr)
        r = subprocess.run([sys.executable, "-m", "isoneedle.view", self.contact, "--frame", "99"],
                           capture_output=True, text=True, timeout=120)
        self.assertEqual(r.returncode, 1)
        self.assertIn("frame 99: the run has", r.stderr)
        # A collection naming a file outside its folder is refused, not read.
        elsewhere = os.path.join(self.tmp.name, "elsewhere")
        os.makedirs(os.path.join(elsewhere, "vtu"))
        Path(elsewhere, "vtu", "run.pvd").write_text(
            '<VTKFile type="Collection"><Collection><DataSet timestep="0" part="0" name="needle" '
            'file="../../contact/vtu/needle/frame_00000.vtu"/></Collection></VTKFile>')
        with self.assertRaisesRegex(view.ViewError, "outside"):
            view.render(elsewhere)


if __name__ == "__main__":
    unittest.main()
