"""`mypy --strict` on programs using the isoneedle API, through the stubs (_isoneedle.pyi, py.typed).

Run by ctest (python.typing) as `/usr/bin/python3 -m unittest test_typing` with PYTHONPATH pointing
at the built package; registered only where `python3 -m mypy` exists (Debian: python3-mypy), and
configure says so when it is not. typing/api_example.py must pass and then run; every line of
typing/api_misuse.py ending in the comment "E: text" must be reported with that text, and no other line: the
stubs give real types, not Any.
"""
import os
import re
import subprocess
import sys
import tempfile
import unittest

import isoneedle

HERE = os.path.dirname(os.path.abspath(__file__))
PACKAGE_PARENT = os.path.dirname(os.path.dirname(os.path.abspath(isoneedle.__file__)))


def mypy(path, cache):
    env = dict(os.environ, MYPYPATH=PACKAGE_PARENT)
    command = [sys.executable, "-m", "mypy", "--strict", "--cache-dir", cache, "--no-error-summary",
               "--show-error-codes", path]
    return subprocess.run(command, env=env, capture_output=True, text=True, cwd=HERE)


class TypingTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        version = subprocess.run([sys.executable, "-m", "mypy", "--version"], capture_output=True, text=True)
        print(f"\n{version.stdout.strip()}; stubs of {PACKAGE_PARENT}", file=sys.stderr)
        cls.cache = tempfile.TemporaryDirectory(prefix="isoneedle_mypy_")

    @classmethod
    def tearDownClass(cls):
        cls.cache.cleanup()

    def test_the_example_passes_strict_and_runs(self):
        path = os.path.join(HERE, "typing", "api_example.py")
        r = mypy(path, self.cache.name)
        self.assertEqual(r.returncode, 0, r.stdout + r.stderr)
        run = subprocess.run([sys.executable, path], capture_output=True, text=True)
        self.assertEqual(run.returncode, 0, run.stdout + run.stderr)
        self.assertIn("2 runs, step 1", run.stdout)

    def test_misuses_are_reported(self):
        path = os.path.join(HERE, "typing", "api_misuse.py")
        expected = {}
        with open(path) as f:
            for number, line in enumerate(f, 1):
                if "# E: " in line:
                    expected[number] = line.split("# E: ", 1)[1].strip()
        self.assertGreaterEqual(len(expected), 8)
        r = mypy(path, self.cache.name)
        self.assertEqual(r.returncode, 1, r.stdout + r.stderr)
        reported = {}
        for line in r.stdout.splitlines():
            m = re.match(r".*api_misuse\.py:(\d+): error: (.*)", line)
            if m:
                reported.setdefault(int(m.group(1)), []).append(m.group(2))
        self.assertEqual(sorted(reported), sorted(expected), r.stdout)
        for number, text in expected.items():
            self.assertTrue(any(text in message for message in reported[number]), f"line {number}: {reported[number]}")


if __name__ == "__main__":
    unittest.main()
