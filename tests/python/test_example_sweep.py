"""The notebook-style example examples/python/sweep_stiffness.py, run short.

Run by ctest (python.example_sweep) as `/usr/bin/python3 -m unittest test_example_sweep` with
PYTHONPATH pointing at the built package. The example sweeps the quickstart gel's Young's modulus
(Scenario.replace) over 3 values, moves the needle's base sideways after the puncture, and plots the
tip's lateral deflection against time. Checked: the PNG is written, and, from the run's own series
(--data), a stiffer gel holds the tip more: its lateral deflection is smaller for the same motion of
the base, one modulus after the other.
"""
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import unittest

EXAMPLE = pathlib.Path(__file__).resolve().parents[2] / "examples" / "python" / "sweep_stiffness.py"


class SweepExampleTest(unittest.TestCase):
    def test_stiffer_gel_deflects_the_tip_less(self):
        with tempfile.TemporaryDirectory(prefix="isoneedle_sweep_") as tmp:
            png, data = os.path.join(tmp, "deflection.png"), os.path.join(tmp, "deflection.json")
            r = subprocess.run([sys.executable, str(EXAMPLE), png, "--duration", "1.4", "--data", data],
                               capture_output=True, text=True, timeout=500)
            self.assertEqual(r.returncode, 0, r.stdout + r.stderr)
            self.assertIn("wrote " + png, r.stdout)
            with open(png, "rb") as f:
                self.assertEqual(f.read(8), b"\x89PNG\r\n\x1a\n")
            self.assertGreater(os.path.getsize(png), 10000)
            with open(data) as f:
                result = json.load(f)
        runs = result["runs"]
        self.assertEqual(len(runs), 3)
        moduli = [run["young_modulus"] for run in runs]
        self.assertEqual(moduli, sorted(moduli))
        self.assertEqual(len(set(moduli)), 3)
        for run in runs:
            self.assertIsNotNone(run["punctured_at"], "the gel is punctured before the base moves sideways")
            self.assertLess(run["punctured_at"], result["lateral_start"])
            self.assertEqual(len(run["time"]), len(run["tip_x_mm"]))
        base = runs[0]["base_x_mm"][-1]
        for run in runs:
            self.assertAlmostEqual(run["base_x_mm"][-1], base, places=6)  # the same robot motion in every run
        final = [run["tip_x_mm"][-1] for run in runs]
        print(f"\nbase moved {base:.3f} mm sideways; tip deflection {final} mm for E = {moduli} Pa", file=sys.stderr)
        self.assertGreater(base, 0.0)
        for softer, stiffer in zip(final, final[1:]):
            self.assertGreater(stiffer, 0.0)
            self.assertLess(stiffer, softer, "a stiffer gel must hold the tip more")
        self.assertLess(final[0], base + 1e-9)


if __name__ == "__main__":
    unittest.main()
