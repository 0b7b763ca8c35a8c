#!/usr/bin/env python3
"""The solve times of several bench_compliance runs side by side (docs/BENCHMARKS.md "The solve, v3 → v4").

    solve_table.py RUN.json [RUN.json ...]

One row per case (vertices, m) of any run, one column per run: the median GPU-timestamp solve time
(gpu_solve_ms, ms; "!" after a case that did not verify, "–" where the run lacks the case), then
the ratio of the first run's time to each other's (> 1: the other is faster). A run is named by its
file name without "bench_compliance_" / "bench_" and ".json". Runs made with --level-times add one
line per case: each level's median time in µs and its tasks, from the leaves up.
Markdown on standard output; exit code 2 with the file named when a run cannot be read.
"""

import json
import os
import sys


def load(path):
    """The cases of one bench_compliance JSON; exits 2 naming the file if it is not one."""
    try:
        with open(path, encoding="utf-8") as f:
            cases = json.load(f)["cases"]
        for c in cases:
            for key in ("vertices", "m", "gpu_solve_ms", "verified"):
                if key not in c:
                    raise KeyError(f"a case without '{key}'")
            float(c["gpu_solve_ms"]["median"])
        return cases
    except (OSError, ValueError, KeyError, TypeError) as e:
        print(f"solve_table.py: {path}: not a bench_compliance JSON ({type(e).__name__}: {e})", file=sys.stderr)
        sys.exit(2)


def name_of(path):
    stem = os.path.basename(path)
    stem = stem[:-5] if stem.endswith(".json") else stem
    for prefix in ("bench_compliance_", "bench_"):
        if stem.startswith(prefix) and len(stem) > len(prefix):
            return stem[len(prefix):]
    return stem


def main(argv):
    if not argv or any(a in ("-h", "--help") for a in argv):
        print(__doc__.strip())
        return 0 if argv else 2
    runs = [(name_of(p), {(c["vertices"], c["m"]): c for c in load(p)}) for p in argv]
    keys = sorted({k for _, cases in runs for k in cases})
    if not keys:
        print("solve_table.py: the runs hold no case", file=sys.stderr)
        return 2

    def cell(c):
        if c is None:
            return "–"
        return f"{c['gpu_solve_ms']['median']:.3f}" + ("" if c["verified"] else "!")

    head = ["verts", "m", "levels"] + [n for n, _ in runs] + [f"{runs[0][0]} / {n}" for n, _ in runs[1:]]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for k in keys:
        row = [c for _, cases in runs for c in [cases.get(k)]]
        levels = next((c.get("solve_levels") for c in row if c is not None and "solve_levels" in c), "–")
        ratios = []
        for c in row[1:]:
            ok = row[0] is not None and c is not None and c["gpu_solve_ms"]["median"] > 0
            ratios.append(f"{row[0]['gpu_solve_ms']['median'] / c['gpu_solve_ms']['median']:.2f}" if ok else "–")
        print("| " + " | ".join([str(k[0]), str(k[1]), str(levels)] + [cell(c) for c in row] + ratios) + " |")
    for n, cases in runs:
        for k in keys:
            c = cases.get(k)
            if c is None or not c.get("level_ms"):
                continue
            tasks = c.get("level_tasks", [])
            levels = " ".join(f"{1000 * t:.0f}/{tasks[h] if h < len(tasks) else '?'}" for h, t in enumerate(c["level_ms"]))
            print(f"\n{n}, {k[0]} vertices, m = {k[1]}: level µs/tasks, leaves first: {levels}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
