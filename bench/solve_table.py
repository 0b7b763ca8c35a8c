#!/usr/bin/env python3
"""The solve times of several bench_compliance runs side by side (docs/BENCHMARKS.md "The solve, v3 → v4").

    solve_table.py RUN.json [RUN.json ...]

One row per case (vertices, m) of any run, one column per run: the median GPU-timestamp solve time
(gpu_solve_ms, ms; "!" after a case that did not verify, "~" after one of a one-dispatch run where
a solve fell back to one dispatch per level, so its time is not the one-dispatch solve's; "–"
where the run lacks the case), then
the ratio of the first run's time to each other's (> 1: the other is faster). A run is named by its
file name without "bench_compliance_" / "bench_" and ".json". Runs made with --level-times add one
line per case: each level's median time in µs, its tasks, and the pairs and Q entries (chain) of
its longest task, from the leaves up; then, per run, the least-squares fit over all its cases'
levels of  level µs ≈ a + b·pairs + c·chain  (what a level costs per dispatch, per pair of its
longest task — a round trip through y and shared memory — and per entry of Q along that task).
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
        return (f"{c['gpu_solve_ms']['median']:.3f}" + ("" if c["verified"] else "!") +
                ("~" if c.get("solve_dataflow_fallbacks", 0) > 0 else ""))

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
        samples = []  # (pairs, chain, µs) of every level of the run
        for k in keys:
            c = cases.get(k)
            if c is None or not c.get("level_ms"):
                continue
            per = [c.get(key, []) for key in ("level_tasks", "level_pairs", "level_chain")]
            cells = []
            for h, t in enumerate(c["level_ms"]):
                tasks, pairs, chain = (v[h] if h < len(v) else "?" for v in per)
                cells.append(f"{1000 * t:.0f}/{tasks}/{pairs}/{chain}")
                if isinstance(pairs, int) and isinstance(chain, int):
                    samples.append((pairs, chain, 1000 * t))
            print(f"\n{n}, {k[0]} vertices, m = {k[1]}: level µs/tasks/pairs/chain, leaves first: {' '.join(cells)}")
        fit = least_squares(samples)
        if fit:
            a, b, c, r2 = fit
            print(f"\n{n}: level µs ≈ {a:.2f} + {b:.3f}·pairs + {c:.4f}·chain over {len(samples)} levels (r² = {r2:.3f})")
    return 0


def least_squares(samples):
    """(a, b, c, r²) of t ≈ a + b·pairs + c·chain over (pairs, chain, t) samples; None if underdetermined."""
    if len(samples) < 4:
        return None
    rows = [(1.0, float(p), float(q)) for p, q, _ in samples]
    ts = [t for _, _, t in samples]
    m = [[sum(r[i] * r[j] for r in rows) for j in range(3)] + [sum(r[i] * t for r, t in zip(rows, ts))] for i in range(3)]
    for i in range(3):  # Gauss-Jordan with partial pivoting on the normal equations
        piv = max(range(i, 3), key=lambda k: abs(m[k][i]))
        if abs(m[piv][i]) < 1e-12 * max(1.0, abs(m[0][0])):
            return None
        m[i], m[piv] = m[piv], m[i]
        for k in range(3):
            if k != i:
                f = m[k][i] / m[i][i]
                m[k] = [x - f * y for x, y in zip(m[k], m[i])]
    a, b, c = (m[i][3] / m[i][i] for i in range(3))
    mean = sum(ts) / len(ts)
    total = sum((t - mean) ** 2 for t in ts)
    resid = sum((t - (a + b * r[1] + c * r[2])) ** 2 for r, t in zip(rows, ts))
    return a, b, c, (1.0 - resid / total) if total > 0 else 1.0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
