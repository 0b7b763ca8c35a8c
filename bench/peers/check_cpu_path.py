#!/usr/bin/env python3
"""Test of the peer comparison's export and verification (ctest bench.peers_cpu_path).

bench_compliance --export on the smallest liver, then cusparse_compliance.py --cpu on it:
  1. the exported case verifies (W and W_O within 1e-10 of the CPU reference, the factor reproduces A);
  2. the same case rewritten as an LDLᵀ factor (L scaled to a unit diagonal, D = diag(L)²: the same A,
     so the same W) verifies too, which covers the D path the LLᵀ export does not reach;
  3. W.mtx scaled by 1 + 1e-6 makes the script fail (exit code 1), so the check can fail.
Exit code 0 when all pass, 1 when one fails, 77 (ctest: skipped) when numpy or scipy is missing.

    check_cpu_path.py --bench BENCH_COMPLIANCE --meshes DATA/MESHES --script cusparse_compliance.py
"""

import argparse
import glob
import importlib
import json
import os
import shutil
import subprocess
import sys
import tempfile


def run(cmd, what):
    print(f"$ {' '.join(cmd)}", flush=True)
    p = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    print(p.stdout, end="" if p.stdout.endswith("\n") or not p.stdout else "\n", flush=True)
    print(f"[{what}: exit code {p.returncode}]", flush=True)
    return p


def write_sparse(path, coo):
    """Matrix Market coordinate, 1-based, 17 significant digits (as bench_compliance writes)."""
    with open(path, "w") as f:
        f.write("%%MatrixMarket matrix coordinate real general\n")
        f.write(f"{coo.shape[0]} {coo.shape[1]} {coo.nnz}\n")
        for r, c, v in zip(coo.row, coo.col, coo.val):
            f.write(f"{r + 1} {c + 1} {v:.17g}\n")


def write_dense(path, array):
    with open(path, "w") as f:
        f.write("%%MatrixMarket matrix array real general\n")
        f.write(f"{array.shape[0]} {array.shape[1]}\n")
        for v in array.reshape(-1, order="F"):
            f.write(f"{v:.17g}\n")


def scale_dense_file(path, factor):
    """Multiplies every value of a Matrix Market array file by `factor`, in place."""
    with open(path) as f:
        lines = f.read().splitlines()
    out, seen_size = [], False
    for line in lines:
        if line.startswith("%") or not line.strip():
            out.append(line)
        elif not seen_size:
            out.append(line)
            seen_size = True
        else:
            out.append(f"{float(line) * factor:.17g}")
    with open(path, "w") as f:
        f.write("\n".join(out) + "\n")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bench", required=True)
    ap.add_argument("--meshes", required=True)
    ap.add_argument("--script", required=True)
    ap.add_argument("--python", default=sys.executable)
    opts = ap.parse_args()
    # What the --cpu path needs, in this interpreter (it reads the files too) and in --python.
    probe = "import numpy, scipy.sparse.linalg"
    try:
        importlib.import_module("numpy")
        importlib.import_module("scipy.sparse.linalg")
        subprocess.run([opts.python, "-c", probe], check=True, capture_output=True, text=True)
    except (ImportError, subprocess.CalledProcessError) as e:
        why = e.stderr.strip().splitlines()[-1] if isinstance(e, subprocess.CalledProcessError) and e.stderr else e
        print(f"skipped: numpy/scipy missing ({why}); Debian: python3-numpy python3-scipy")
        return 77
    sys.dont_write_bytecode = True  # no __pycache__ in the source tree
    sys.path.insert(0, os.path.dirname(os.path.abspath(opts.script)))
    import cusparse_compliance as peer  # its reader, so the test reads the files as the script does

    failures, passed = [], []

    def check(condition, text):
        print(("ok: " if condition else "FAILED: ") + text, flush=True)
        (passed if condition else failures).append(text)

    with tempfile.TemporaryDirectory(prefix="isoneedle_peers_") as tmp:
        export = os.path.join(tmp, "export")
        p = run([opts.bench, "--meshes", opts.meshes, "--sizes", "500", "--rows", "20", "--repeats", "2",
                 "--warmup", "0", "--warmup-ms", "0", "--export", export, "--out", os.path.join(tmp, "bench.json")],
                "bench_compliance --export")
        check(p.returncode == 0, "bench_compliance --export ran and verified the GPU against the CPU")
        cases = sorted(glob.glob(os.path.join(export, "liver_*_m20")))
        check(len(cases) == 1, f"one case folder liver_<vertices>_m20 (found {[os.path.basename(c) for c in cases]})")
        if failures:
            return 1
        case = cases[0]
        with open(os.path.join(case, "case.json")) as f:
            meta = json.load(f)
        needed = ["L.mtx", "perm.txt", "A.mtx", "H.mtx", "H_O.mtx", "W.mtx", "W_O.mtx", "case.json"]
        if meta.get("ldlt"):
            needed.append("D.mtx")
        check(all(os.path.isfile(os.path.join(case, n)) for n in needed), f"the files {', '.join(needed)}")
        check(meta.get("m") == 20 and meta.get("k") == 10 and "median" in meta.get("gpu_ms", {})
              and "median" in meta.get("wall_resident_ms", {}), "case.json has m, k and the Vulkan timings")

        out = os.path.join(tmp, "peers.json")
        p = run([opts.python, opts.script, "--cpu", export, "--repeats", "2", "--warmup", "0", "--out", out],
                "cusparse_compliance.py --cpu")
        report = json.load(open(out)) if os.path.exists(out) else {}
        check(p.returncode == 0 and report.get("all_verified") is True,
              "the CPU path reproduces W and W_O within 1e-10 and the factor reproduces A")
        check(report.get("path") == "cpu-scipy" and "path: CPU fallback" in p.stdout, "the output names the CPU path")
        check("cuDSS:" in p.stdout, "the output has a cuDSS line")

        # The same A as an LDLᵀ factor: L = L̃ S with S = diag(L̃), so L̃ = L S⁻¹ and D = S².
        ldlt = os.path.join(tmp, "ldlt", os.path.basename(case) + "_ldlt")
        shutil.copytree(case, ldlt)
        L = peer.read_mtx(os.path.join(case, "L.mtx"))
        s = L.diagonal()
        write_sparse(os.path.join(ldlt, "L.mtx"), peer.Coo(L.shape, L.row, L.col, L.val / s[L.col]))
        write_dense(os.path.join(ldlt, "D.mtx"), (s * s).reshape(-1, 1))
        meta_ldlt = dict(meta, ldlt=True, factor="LDLt (the LLt export rescaled by this test)")
        with open(os.path.join(ldlt, "case.json"), "w") as f:
            json.dump(meta_ldlt, f)
        p = run([opts.python, opts.script, "--cpu", ldlt, "--repeats", "1", "--warmup", "0"],
                "cusparse_compliance.py --cpu, LDLt form")
        check(p.returncode == 0, "the LDLt form of the same factor verifies (D path)")

        # A reference off by 1e-6 relative must be caught.
        scale_dense_file(os.path.join(case, "W.mtx"), 1.0 + 1e-6)
        W = peer.read_mtx(os.path.join(case, "W.mtx"))
        check(W.shape == (20, 20), "W.mtx still reads after the corruption")
        out = os.path.join(tmp, "peers_corrupt.json")
        p = run([opts.python, opts.script, "--cpu", case, "--repeats", "1", "--warmup", "0", "--out", out],
                "cusparse_compliance.py --cpu, W.mtx corrupted")
        report = json.load(open(out)) if os.path.exists(out) else {}
        check(p.returncode == 1 and "FAILED" in p.stdout and report.get("all_verified") is False,
              "a W.mtx off by 1e-6 relative fails the verification (exit code 1)")
        diff = report.get("cases", [{}])[0].get("max_rel_diff_W", 0) if report.get("cases") else 0
        check(9e-7 < diff < 1.1e-6, f"the reported difference is the corruption's, ~1e-6 (got {diff:.3g})")

    print(f"peers CPU path: {len(passed)} passed, {len(failures)} failed")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
