#!/usr/bin/env python3
"""Test of solve_table.py on real bench_compliance runs (ctest bench.solve_table).

Two bench_compliance runs on the smallest liver (the second with --level-times and --task-rows 32),
then solve_table.py on both: its table has the case's row with both solve times and their ratio,
and the second run's level line has one time per level of that run; a file that is not a
bench_compliance JSON makes it exit 2 naming the file.

    check_solve_table.py --bench BENCH_COMPLIANCE --meshes DATA/MESHES --script solve_table.py
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bench", required=True)
    ap.add_argument("--meshes", required=True)
    ap.add_argument("--script", required=True)
    a = ap.parse_args()
    failures = []

    def check(ok, what):
        print(("ok   " if ok else "FAIL ") + what, flush=True)
        if not ok:
            failures.append(what)

    with tempfile.TemporaryDirectory() as d:
        runs = {"bench_compliance_plain.json": [], "bench_compliance_levels.json": ["--level-times", "--task-rows", "32"]}
        for name, extra in runs.items():
            cmd = [a.bench, "--meshes", a.meshes, "--sizes", "500", "--rows", "20", "--repeats", "2", "--warmup", "0",
                   "--warmup-ms", "0", "--out", os.path.join(d, name)] + extra
            p = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            if p.returncode != 0:
                print(p.stdout)
                check(False, f"{' '.join(cmd)} exits 0 (got {p.returncode})")
                return 1
        case = json.load(open(os.path.join(d, "bench_compliance_levels.json")))["cases"][0]
        paths = [os.path.join(d, n) for n in runs]
        p = subprocess.run([sys.executable, a.script] + paths, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        print(p.stdout, p.stderr)
        check(p.returncode == 0, "solve_table.py exits 0 on two runs")
        rows = [line for line in p.stdout.splitlines() if line.startswith(f"| {case['vertices']} | 20 |")]
        check(len(rows) == 1, "one row for the case")
        if rows:
            cells = [c.strip() for c in rows[0].strip("|").split("|")]
            check(len(cells) == 6, "verts, m, levels, two times and one ratio")
            check(cells[2] == str(case["solve_levels"]), "the levels of the run")
            check(cells[4] == f"{case['gpu_solve_ms']['median']:.3f}", "the second run's median solve time")
            t = [float(cells[3]), float(cells[4])]
            # The ratio is printed with two decimals (±0.005), from times printed with three.
            check(abs(float(cells[5]) - t[0] / t[1]) <= 0.005 + 0.002 * t[0] / t[1], "the ratio of the first over the second")
        levels = [line for line in p.stdout.splitlines() if line.startswith("levels, ")]
        check(len(levels) == 1 and len(levels[0].split(": ", 2)[-1].split()) == case["solve_levels"],
              "a level line with one entry per level, for the --level-times run only")
        if levels:
            first = levels[0].split(": ", 2)[-1].split()[0].split("/")
            check(first[1:] == [str(case["level_tasks"][0]), str(case["level_pairs"][0]), str(case["level_chain"][0])],
                  "the first level's tasks, pairs and chain, as the bench counted them")
        # The fit recovers known coefficients from synthetic levels (t = 3 + 0.5 pairs + 0.25 chain).
        sys.path.insert(0, os.path.dirname(os.path.abspath(a.script)))
        import solve_table  # noqa: E402
        fit = solve_table.least_squares([(p_, q_, 3 + 0.5 * p_ + 0.25 * q_) for p_, q_ in [(1, 10), (2, 7), (5, 40), (3, 3), (8, 100)]])
        check(fit is not None and all(abs(x - y) < 1e-9 for x, y in zip(fit, (3, 0.5, 0.25, 1.0))),
              f"the level fit recovers a = 3, b = 0.5, c = 0.25 exactly (got {fit})")
        check(solve_table.least_squares([(1, 2, 5.0), (2, 4, 6.0), (3, 6, 7.0), (4, 8, 8.0)]) is None,
              "collinear pairs and chain: no fit")
        # A one-dispatch case whose solves fell back is marked "~".
        fell = json.load(open(paths[0]))
        for c in fell["cases"]:
            c["solve_dataflow_fallbacks"] = 1
        fell_path = os.path.join(d, "bench_compliance_fell.json")
        with open(fell_path, "w") as f:
            json.dump(fell, f)
        p = subprocess.run([sys.executable, a.script, fell_path], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        rows = [line for line in p.stdout.splitlines() if line.startswith(f"| {case['vertices']} | 20 |")]
        check(p.returncode == 0 and len(rows) == 1 and rows[0].split("|")[4].strip().endswith("~"),
              "a case with fallbacks is marked ~")
        bad = os.path.join(d, "bench_compliance_bad.json")
        with open(bad, "w") as f:
            f.write('{"cases": [{"m": 1}]}')
        p = subprocess.run([sys.executable, a.script, paths[0], bad], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        check(p.returncode == 2 and bad in p.stderr, "a run without the bench's keys: exit 2 naming the file")
    print(f"{len(failures)} failed")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
