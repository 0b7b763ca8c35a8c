#!/usr/bin/env python3
"""W = H A⁻¹ Hᵀ and W_O = H_O A⁻¹ Hᵀ with NVIDIA's libraries, on the workloads of bench_compliance.

`bench_compliance --export DIR` writes, per (mesh, m) case, the factor A = Pᵀ L D Lᵀ P that our
Vulkan backend uses, H, H_O, the CPU reference W and W_O and our timings (case.json). This script
runs the same computation on the same matrices:

    X = L⁻¹ P [Hᵀ H_Oᵀ]              one cuSPARSE SpSM (triangular solve, m + k right-hand sides)
    [W; W_O] = [X_H X_O]ᵀ D⁻¹ X_H    one GEMM (cuBLAS through CuPy), D⁻¹ a row scaling (LDLᵀ only)

with L resident on the GPU in CSR and the SpSM analysis done once, outside the timing; the dense
right-hand side P [Hᵀ H_Oᵀ] is built once too, so the timed part is zeroing the solution, the
solve, the scaling and the GEMM (CUDA events, median of --repeats after warm-up). The result is
checked against W.mtx and W_O.mtx: max |ΔW| / max |W_ref| must be ≤ --tolerance (1e-10), else
the exit code is 1. Where PyTorch can call cuDSS (torch.sparse.spsolve), its full solve of A
(its own ordering, factorization and solve in every call) is timed too, for reference, or a line
says why not.

Without CuPy, --cpu runs the same algorithm with scipy.sparse.linalg.spsolve_triangular and numpy
(the verification logic, not a peer measurement). The first line of the output names the path.
The GPU path needs numpy and CuPy only (scipy is imported by --cpu alone).

    cusparse_compliance.py CASE_DIR|ROOT... [--cpu] [--repeats 20] [--out FILE.json]

A ROOT is a folder whose subfolders are case folders (those holding case.json).
Exit codes: 0 all cases verified, 1 a case failed verification, 2 bad input or no usable path.
"""

import argparse
import json
import math
import os
import statistics
import sys
import time

import numpy as np

TOLERANCE = 1e-10
# The factor must reproduce A: ‖A v − Pᵀ L D Lᵀ P v‖∞ / ‖A v‖∞ for a random v. Rounding of the
# factorization gives ~1e-15; a wrong convention (perm inverted, D missing) gives O(1).
FACTOR_TOLERANCE = 1e-9


class Unavailable(Exception):
    """A path (CuPy/cuSPARSE, PyTorch/cuDSS) cannot run here; the message says why."""


# ---- Sparse matrices and Matrix Market ---------------------------------------------------------

class Coo:
    """A sparse matrix as (row, col, value) arrays, 0-based, no duplicates: the few operations this
    script needs, in numpy alone."""

    def __init__(self, shape, row, col, val):
        self.shape = (int(shape[0]), int(shape[1]))
        self.row, self.col, self.val = row, col, val

    @property
    def nnz(self):
        return int(self.val.size)

    def matvec(self, x):
        return np.bincount(self.row, weights=self.val * x[self.col], minlength=self.shape[0])

    def rmatvec(self, x):
        """self.T @ x"""
        return np.bincount(self.col, weights=self.val * x[self.row], minlength=self.shape[1])

    def dense(self):
        a = np.zeros(self.shape)
        np.add.at(a, (self.row, self.col), self.val)
        return a

    def diagonal(self):
        d = np.zeros(min(self.shape))
        on = self.row == self.col
        np.add.at(d, self.row[on], self.val[on])
        return d

    def csr(self):
        """(indptr, indices, data) with int32 indices, columns ascending within a row."""
        order = np.lexsort((self.col, self.row))
        row, col = self.row[order], self.col[order]
        if row.size > 1 and ((row[1:] == row[:-1]) & (col[1:] == col[:-1])).any():
            raise ValueError("duplicate entries")
        indptr = np.zeros(self.shape[0] + 1, dtype=np.int64)
        np.cumsum(np.bincount(row, minlength=self.shape[0]), out=indptr[1:])
        return indptr.astype(np.int32), col.astype(np.int32), self.val[order].copy()


def read_mtx(path):
    """A Matrix Market file: `coordinate real general|symmetric` as Coo, `array real general` as a
    dense float64 array (column-major in the file). Empty matrices (0 rows) are allowed."""
    with open(path, "rb") as f:
        data = f.read()
    lines_end = 0
    header = None
    size = None
    while size is None:
        nl = data.find(b"\n", lines_end)
        if nl < 0:
            raise ValueError(f"{path}: truncated Matrix Market header")
        line = data[lines_end:nl].decode("ascii").strip()
        lines_end = nl + 1
        if header is None:
            header = line.lower().split()
            if len(header) != 5 or header[0] != "%%matrixmarket" or header[1] != "matrix":
                raise ValueError(f"{path}: not a Matrix Market matrix ({line!r})")
            continue
        if not line or line.startswith("%"):
            continue
        size = [int(x) for x in line.split()]
    layout, field, symmetry = header[2], header[3], header[4]
    if field not in ("real", "double", "integer"):
        raise ValueError(f"{path}: field {field!r} not supported")
    body = data[lines_end:]
    values = np.fromstring(body, dtype=np.float64, sep=" ") if body.strip() else np.zeros(0)
    if layout == "array":
        rows, cols = size
        if symmetry != "general":
            raise ValueError(f"{path}: array storage must be general")
        if values.size != rows * cols:
            raise ValueError(f"{path}: {values.size} values for a {rows} by {cols} array")
        return values.reshape((rows, cols), order="F")
    if layout != "coordinate":
        raise ValueError(f"{path}: layout {layout!r} not supported")
    rows, cols, nnz = size
    if values.size != 3 * nnz:
        raise ValueError(f"{path}: expected {nnz} entries, read {values.size / 3:g}")
    triples = values.reshape((nnz, 3))
    r = triples[:, 0].astype(np.int64) - 1
    c = triples[:, 1].astype(np.int64) - 1
    v = triples[:, 2].copy()
    if nnz and (r.min() < 0 or c.min() < 0 or r.max() >= rows or c.max() >= cols):
        raise ValueError(f"{path}: an index is out of range")
    if symmetry == "symmetric":
        off = r != c
        r, c, v = np.concatenate([r, c[off]]), np.concatenate([c, r[off]]), np.concatenate([v, v[off]])
    elif symmetry != "general":
        raise ValueError(f"{path}: symmetry {symmetry!r} not supported")
    return Coo((rows, cols), r, c, v)


class FileCache:
    """Parsed files by identity (device, inode, size, mtime): the export hard-links L, D, perm and A
    into every case of one mesh, so they are read once per mesh. Holds one mesh's files at a time."""

    def __init__(self):
        self.entries = {}

    def get(self, path, parse):
        st = os.stat(path)
        key = (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)
        name = os.path.basename(path)
        hit = self.entries.get(name)
        if hit is not None and hit[0] == key:
            return hit[1]
        value = parse(path)
        self.entries[name] = (key, value)
        return value


# ---- Cases --------------------------------------------------------------------------------------

class Case:
    """One exported case: the factor, H, H_O, the reference and our timings."""

    def __init__(self, folder, cache):
        self.folder = folder
        with open(os.path.join(folder, "case.json")) as f:
            self.meta = json.load(f)
        p = lambda name: os.path.join(folder, name)
        self.L = cache.get(p("L.mtx"), read_mtx)
        self.n = self.L.shape[0]
        self.ldlt = bool(self.meta.get("ldlt", os.path.exists(p("D.mtx"))))
        self.D = cache.get(p("D.mtx"), lambda q: read_mtx(q).reshape(-1)) if self.ldlt else None
        self.perm = cache.get(p("perm.txt"), lambda q: np.loadtxt(q, dtype=np.int64, ndmin=1))
        self.A = cache.get(p("A.mtx"), read_mtx) if os.path.exists(p("A.mtx")) else None
        self.H = read_mtx(p("H.mtx"))
        self.H_O = read_mtx(p("H_O.mtx"))
        self.W_ref = read_mtx(p("W.mtx"))
        self.W_O_ref = read_mtx(p("W_O.mtx"))
        self.m = self.H.shape[0]
        self.k = self.H_O.shape[0]
        self.check_shapes()

    def label(self):
        return os.path.basename(os.path.normpath(self.folder))

    def check_shapes(self):
        n, m, k = self.n, self.m, self.k
        problems = []
        if self.L.shape != (n, n):
            problems.append(f"L is {self.L.shape}")
        if self.perm.shape != (n,) or not np.array_equal(np.sort(self.perm), np.arange(n)):
            problems.append("perm.txt is not a permutation of 0..n-1")
        if self.ldlt and (self.D is None or self.D.shape != (n,)):
            problems.append("D.mtx is not n by 1")
        if self.H.shape != (m, n) or self.H_O.shape[1] not in (n, 0):
            problems.append(f"H is {self.H.shape}, H_O {self.H_O.shape}, n = {n}")
        if self.W_ref.shape != (m, m) or self.W_O_ref.shape != (k, m):
            problems.append(f"W.mtx is {self.W_ref.shape}, W_O.mtx {self.W_O_ref.shape} for m = {m}, k = {k}")
        if not all(isinstance(x, Coo) for x in (self.L, self.H, self.H_O)):
            raise ValueError(f"{self.folder}: L.mtx, H.mtx and H_O.mtx must be in coordinate format")
        if (self.L.row < self.L.col).any():
            problems.append("L has entries above the diagonal")
        if (self.L.diagonal() == 0).any():
            problems.append("L has a zero on its diagonal")
        for key, value in (("n", n), ("m", m), ("k", k)):
            if key in self.meta and self.meta[key] != value:
                problems.append(f"case.json says {key} = {self.meta[key]}, the files {value}")
        if problems:
            raise ValueError(f"{self.folder}: " + "; ".join(problems))

    def factor_residual(self):
        """‖A v − Pᵀ L D Lᵀ P v‖∞ / ‖A v‖∞ for a fixed random v (None without A.mtx)."""
        if self.A is None:
            return None
        A = self.A
        v = np.random.default_rng(7).standard_normal(self.n)
        Av = A.matvec(v)
        if not (A.row < A.col).any():  # lower storage only: add the strictly lower part's transpose
            off = A.row != A.col
            Av += np.bincount(A.col[off], weights=A.val[off] * v[A.row[off]], minlength=self.n)
        y = self.L.rmatvec(v[self.perm])
        if self.ldlt:
            y = y * self.D
        y = self.L.matvec(y)
        back = np.empty(self.n)
        back[self.perm] = y
        return float(np.abs(Av - back).max() / max(np.abs(Av).max(), np.finfo(float).tiny))

    def rhs(self):
        """P [Hᵀ H_Oᵀ], dense n by (m + k), column-major (what SpSM and the scipy solve take)."""
        return np.asfortranarray(self.stacked().T[self.perm, :])

    def stacked(self):
        """[H; H_O] dense, (m + k) by n."""
        return np.vstack([self.H.dense(), self.H_O.dense()]) if self.k else self.H.dense()


def find_cases(paths):
    folders = []
    for path in paths:
        if os.path.isfile(os.path.join(path, "case.json")):
            folders.append(path)
        elif os.path.isdir(path):
            inside = [os.path.join(path, d) for d in sorted(os.listdir(path))
                      if os.path.isfile(os.path.join(path, d, "case.json"))]
            if not inside:
                raise ValueError(f"{path}: neither a case folder (case.json) nor a folder of case folders")
            folders.extend(inside)
        else:
            raise ValueError(f"{path}: no such folder")

    def order(folder):
        with open(os.path.join(folder, "case.json")) as f:
            meta = json.load(f)
        return (meta.get("vertices", 0), meta.get("m", 0), folder)

    return sorted(dict.fromkeys(folders), key=order)


def max_relative(a, b):
    """max |a − b| / max |b| (0 for empty matrices), the measure of bench_compliance."""
    if a.shape != b.shape:
        return math.inf
    if b.size == 0:
        return 0.0
    scale = max(float(np.abs(b).max()), np.finfo(float).tiny)
    return float(np.abs(a - b).max()) / scale


def summary(samples):
    return {"median": statistics.median(samples), "min": min(samples), "samples": len(samples)}


# ---- CPU fallback (scipy) -----------------------------------------------------------------------

def run_cpu(case, B, opts):
    """The algorithm of the GPU path with scipy and numpy: verification logic only."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve_triangular

    m = case.m
    L = sp.csr_matrix(case.L.csr()[::-1], shape=case.L.shape)
    dinv = (1.0 / case.D)[:, None] if case.ldlt else None

    def once():
        X = spsolve_triangular(L, B, lower=True, overwrite_A=True)
        right = X[:, :m] * dinv if dinv is not None else X[:, :m]
        return X.T @ right

    for _ in range(opts.warmup):
        once()
    times = []
    G = None
    for _ in range(opts.repeats):
        t0 = time.perf_counter()
        G = once()
        times.append((time.perf_counter() - t0) * 1e3)
    return {"ms": summary(times), "W": G[:m], "W_O": G[m:]}


# ---- cuSPARSE SpSM + GEMM (CuPy) ----------------------------------------------------------------

def cupy_or_reason():
    """The CuPy modules, or Unavailable with the reason."""
    try:
        import cupy
        import cupyx.scipy.sparse
        from cupy.cuda import device as cuda_device
        from cupyx import cusparse
        from cupy_backends.cuda.libs import cusparse as libcusparse
        from cupy_backends.cuda.api import runtime
    except Exception as e:  # ImportError, or a CUDA library that does not load
        raise Unavailable(f"CuPy is not installed or does not load ({type(e).__name__}: {e})")
    try:
        count = runtime.getDeviceCount()
    except Exception as e:
        raise Unavailable(f"CuPy {cupy.__version__} finds no CUDA device ({type(e).__name__}: {e})")
    if count < 1:
        raise Unavailable(f"CuPy {cupy.__version__} finds no CUDA device")
    if not cusparse.check_availability("spsm"):
        raise Unavailable(f"CuPy {cupy.__version__} with this CUDA has no cusparseSpSM (CUDA ≥ 11.3.1 needed)")
    return cupy, cupyx.scipy.sparse, cusparse, libcusparse, runtime, cuda_device


def gpu_name(cupy, runtime):
    props = runtime.getDeviceProperties(cupy.cuda.Device().id)
    name = props["name"]
    return name.decode() if isinstance(name, bytes) else str(name)


def run_cusparse(case, B, opts, modules):
    cp, cpsparse, cpcusparse, lib, runtime, cuda_device = modules
    n, m, k = case.n, case.m, case.k
    r = m + k
    indptr, indices, data = case.L.csr()
    # L resident in CSR with 32-bit indices (what the generic API takes); uploaded once.
    Lg = cpsparse.csr_matrix((cp.asarray(data), cp.asarray(indices), cp.asarray(indptr)), shape=(n, n))
    Bg = cp.asarray(B, order="F")
    Cg = cp.zeros((n, r), dtype=cp.float64, order="F")
    Yg = cp.empty((n, m), dtype=cp.float64, order="F")
    Gg = cp.empty((r, m), dtype=cp.float64)
    dinv = cp.asarray((1.0 / case.D).reshape(n, 1)) if case.ldlt else None

    handle = cuda_device.get_cusparse_handle()
    mat_L = cpcusparse.SpMatDescriptor.create(Lg)
    mat_L.set_attribute(lib.CUSPARSE_SPMAT_FILL_MODE, lib.CUSPARSE_FILL_MODE_LOWER)
    # The diagonal is stored (1 for LDLᵀ, the square roots for LLᵀ): SpSM reads it.
    mat_L.set_attribute(lib.CUSPARSE_SPMAT_DIAG_TYPE, lib.CUSPARSE_DIAG_TYPE_NON_UNIT)
    mat_B = cpcusparse.DnMatDescriptor.create(Bg)
    mat_C = cpcusparse.DnMatDescriptor.create(Cg)
    alpha = np.ones(1, dtype=np.float64)  # host scalar: the handle's default pointer mode
    alpha_ptr = alpha.ctypes.data
    op = lib.CUSPARSE_OPERATION_NON_TRANSPOSE
    value_type = getattr(runtime, "CUDA_R_64F", 1)
    alg = lib.CUSPARSE_SPSM_ALG_DEFAULT
    spsm = lib.spSM_createDescr()
    try:
        size = lib.spSM_bufferSize(handle, op, op, alpha_ptr, mat_L.desc, mat_B.desc, mat_C.desc,
                                   value_type, alg, spsm)
        work = cp.empty(max(int(size), 1), dtype=cp.int8)
        cp.cuda.Device().synchronize()
        t0 = time.perf_counter()
        lib.spSM_analysis(handle, op, op, alpha_ptr, mat_L.desc, mat_B.desc, mat_C.desc, value_type, alg,
                          spsm, work.data.ptr)
        cp.cuda.Device().synchronize()
        analysis_ms = (time.perf_counter() - t0) * 1e3

        def once():
            # SpSM is documented to need a zeroed output; zeroing is part of each solve here.
            Cg.fill(0)
            lib.spSM_solve(handle, op, op, alpha_ptr, mat_L.desc, mat_B.desc, mat_C.desc, value_type, alg,
                           spsm, work.data.ptr)
            X_H = Cg[:, :m]
            right = cp.multiply(X_H, dinv, out=Yg) if dinv is not None else X_H
            cp.matmul(Cg.T, right, out=Gg)

        start, end = cp.cuda.Event(), cp.cuda.Event()
        warm_start = time.perf_counter()
        calls = 0
        # Warm-up by count and by time: the GPU's clocks come up only after some milliseconds of work.
        while calls < opts.warmup or (time.perf_counter() - warm_start) * 1e3 < opts.warmup_ms:
            once()
            cp.cuda.Device().synchronize()
            calls += 1
        event_ms, wall_ms = [], []
        for _ in range(opts.repeats):
            t0 = time.perf_counter()
            start.record()
            once()
            end.record()
            end.synchronize()
            wall_ms.append((time.perf_counter() - t0) * 1e3)
            event_ms.append(cp.cuda.get_elapsed_time(start, end))
        G = cp.asnumpy(Gg)
    finally:
        lib.spSM_destroyDescr(spsm)
    return {"ms": summary(event_ms), "wall_ms": summary(wall_ms), "analysis_ms": analysis_ms,
            "buffer_bytes": int(size), "warmup_calls": calls, "W": G[:m], "W_O": G[m:]}


# ---- cuDSS through PyTorch ----------------------------------------------------------------------

def cudss_or_reason():
    """(torch, spsolve, takes a 2-D right-hand side) where torch.sparse.spsolve runs on the GPU
    (PyTorch calls cuDSS there), else Unavailable with the reason."""
    try:
        import torch
    except Exception as e:
        raise Unavailable(f"PyTorch is not installed ({type(e).__name__}: {e})")
    if not torch.cuda.is_available():
        raise Unavailable(f"PyTorch {torch.__version__} sees no CUDA device")
    spsolve = getattr(getattr(torch, "sparse", None), "spsolve", None)
    if spsolve is None:
        raise Unavailable(f"PyTorch {torch.__version__} has no torch.sparse.spsolve, its cuDSS entry point")
    A = torch.tensor([[4.0, 1.0], [1.0, 3.0]], dtype=torch.float64, device="cuda").to_sparse_csr()
    b = torch.tensor([[1.0, 0.0], [2.0, 1.0]], dtype=torch.float64, device="cuda")
    expected = torch.linalg.solve(A.to_dense(), b)
    errors = []
    for rhs, two_d in ((b, True), (b[:, 0].contiguous(), False)):
        try:
            x = spsolve(A, rhs)
            torch.cuda.synchronize()
            want = expected if two_d else expected[:, 0]
            if torch.allclose(x.reshape(want.shape), want, rtol=1e-12, atol=0):
                return torch, spsolve, two_d
            errors.append(f"{'2-D' if two_d else '1-D'} right-hand side: wrong result")
        except Exception as e:
            errors.append(f"{'2-D' if two_d else '1-D'} right-hand side: {str(e).splitlines()[0] if str(e) else type(e).__name__}")
    raise Unavailable(f"torch.sparse.spsolve (PyTorch {torch.__version__}) fails on a 2 by 2 CUDA system: "
                      + "; ".join(errors))


def run_cudss(case, opts, cudss):
    """W, W_O from X = A⁻¹ Hᵀ by torch.sparse.spsolve on the full A (cuDSS's ordering and
    factorization in every call: not the resident-factor computation), then [H; H_O] X."""
    torch, spsolve, two_d = cudss
    if case.A is None:
        raise Unavailable("the case has no A.mtx")
    m = case.m
    if not two_d and m > opts.cudss_max_columns:
        raise Unavailable(f"skipped: this PyTorch solves one right-hand side per call, m = {m} would be {m} "
                          f"factorizations per call (--cudss-max-columns {opts.cudss_max_columns})")
    indptr, indices, data = case.A.csr()
    At = torch.sparse_csr_tensor(torch.from_numpy(indptr.astype(np.int64)), torch.from_numpy(indices.astype(np.int64)),
                                 torch.from_numpy(data), size=case.A.shape, dtype=torch.float64, device="cuda")
    Hs = torch.from_numpy(case.stacked()).to("cuda")  # (m + k) by n
    Ht = Hs[:m].T.contiguous()  # n by m

    def once():
        if two_d:
            X = spsolve(At, Ht)
        else:
            X = torch.stack([spsolve(At, Ht[:, j].contiguous()) for j in range(m)], dim=1)
        return Hs @ X

    for _ in range(max(1, opts.cudss_warmup)):
        once()
    torch.cuda.synchronize()
    start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
    event_ms, wall_ms = [], []
    G = None
    for _ in range(opts.cudss_repeats):
        t0 = time.perf_counter()
        start.record()
        G = once()
        end.record()
        end.synchronize()
        wall_ms.append((time.perf_counter() - t0) * 1e3)
        event_ms.append(start.elapsed_time(end))
    G = G.cpu().numpy()
    W, W_O = G[:m], G[m:]
    diff = max(max_relative(W, case.W_ref), max_relative(W_O, case.W_O_ref))
    return {"ms": summary(event_ms), "wall_ms": summary(wall_ms), "rhs": "2-D" if two_d else "one column per call",
            "max_rel_diff": diff, "within_tolerance": diff <= opts.tolerance,
            "what": "torch.sparse.spsolve on A (cuDSS: ordering + factorization + solve per call), then [H; H_O] X"}


# ---- main ---------------------------------------------------------------------------------------

def parse(argv):
    ap = argparse.ArgumentParser(
        description="W and W_O with cuSPARSE SpSM + GEMM (CuPy) on bench_compliance --export cases, verified "
                    "against the CPU reference; --cpu: the same algorithm with scipy (no GPU).")
    ap.add_argument("paths", nargs="+", help="case folders (with case.json) or folders of case folders")
    ap.add_argument("--cpu", action="store_true",
                    help="run the algorithm with scipy.sparse.linalg.spsolve_triangular (tests the verification; "
                         "not a peer measurement)")
    ap.add_argument("--repeats", type=int, default=20, help="timed calls per case (median reported)")
    ap.add_argument("--warmup", type=int, default=3, help="untimed calls before the timing")
    ap.add_argument("--warmup-ms", type=float, default=500.0, help="GPU: keep warming up for at least this long")
    ap.add_argument("--cudss-repeats", type=int, default=5, help="timed cuDSS calls per case (each factorizes A)")
    ap.add_argument("--cudss-warmup", type=int, default=1, help="untimed cuDSS calls per case")
    ap.add_argument("--cudss-max-columns", type=int, default=26,
                    help="where torch.sparse.spsolve takes one right-hand side per call: largest m timed")
    ap.add_argument("--no-cudss", action="store_true", help="do not time cuDSS (a line says so)")
    ap.add_argument("--tolerance", type=float, default=TOLERANCE, help="largest accepted max relative difference")
    ap.add_argument("--out", help="JSON file for the results")
    opts = ap.parse_args(argv)
    if opts.repeats < 1 or opts.warmup < 0 or opts.cudss_repeats < 1 or opts.cudss_warmup < 0:
        ap.error("--repeats and --cudss-repeats must be ≥ 1, the warm-up counts ≥ 0")
    return opts


def main(argv):
    opts = parse(argv)
    try:
        folders = find_cases(opts.paths)
    except ValueError as e:
        print(f"cusparse_compliance: {e}", file=sys.stderr)
        return 2

    gpu = None
    if opts.cpu:
        path = "cpu-scipy"
        print("path: CPU fallback (scipy.sparse.linalg.spsolve_triangular + numpy GEMM, fp64) -- checks the "
              "verification logic; NOT a cuSPARSE or peer measurement")
        import scipy
        tools = {"numpy": np.__version__, "scipy": scipy.__version__}
        device = "CPU (scipy)"
    else:
        try:
            gpu = cupy_or_reason()
        except Unavailable as e:
            print(f"cuSPARSE: not available on this machine ({e}); --cpu runs the scipy fallback", file=sys.stderr)
            return 2
        path = "cusparse-spsm"
        cp, runtime = gpu[0], gpu[4]
        device = gpu_name(cp, runtime)
        tools = {"numpy": np.__version__, "cupy": cp.__version__,
                 "cuda_runtime": runtime.runtimeGetVersion(), "cuda_driver": runtime.driverGetVersion()}
        print(f"path: cuSPARSE SpSM + cuBLAS GEMM through CuPy {cp.__version__} (CUDA runtime "
              f"{tools['cuda_runtime']}) on {device}, fp64, L resident, SpSM analysis outside the timing")

    cudss = None
    if opts.no_cudss:
        cudss_line = "cuDSS: skipped (--no-cudss)"
    else:
        try:
            cudss = cudss_or_reason()
            cudss_line = (f"cuDSS: torch.sparse.spsolve, PyTorch {cudss[0].__version__} "
                          f"({'2-D right-hand side' if cudss[2] else 'one right-hand side per call'})")
            if opts.cpu:
                cudss, cudss_line = None, "cuDSS: skipped (--cpu asks for the CPU path only)"
        except Unavailable as e:
            cudss_line = f"cuDSS: not available on this machine ({e})"
    print(cudss_line)

    results = []
    cache = FileCache()
    all_ok = True
    for folder in folders:
        try:
            case = Case(folder, cache)
        except (OSError, ValueError, KeyError) as e:
            print(f"cusparse_compliance: {folder}: cannot read the case: {e}", file=sys.stderr)
            return 2
        residual = case.factor_residual()
        B = case.rhs()
        run = run_cpu(case, B, opts) if opts.cpu else run_cusparse(case, B, opts, gpu)
        diff_W = max_relative(run["W"], case.W_ref)
        diff_W_O = max_relative(run["W_O"], case.W_O_ref)
        factor_ok = residual is None or residual <= FACTOR_TOLERANCE
        ok = diff_W <= opts.tolerance and diff_W_O <= opts.tolerance and factor_ok
        all_ok = all_ok and ok
        ours = case.meta.get("gpu_ms", {}).get("median")
        entry = {
            "case": case.label(), "vertices": case.meta.get("vertices"), "n": case.n, "m": case.m, "k": case.k,
            "nnz_L": int(case.L.nnz), "factor": case.meta.get("factor"), "ldlt": case.ldlt,
            "ours_device": case.meta.get("device"), "ours_gpu_ms": ours,
            "ours_wall_resident_ms": case.meta.get("wall_resident_ms", {}).get("median"),
            "peer_ms": run["ms"], "ratio_peer_over_ours": run["ms"]["median"] / ours if ours else None,
            "max_rel_diff_W": diff_W, "max_rel_diff_W_O": diff_W_O, "factor_residual": residual,
            "verified": ok,
        }
        for key in ("wall_ms", "analysis_ms", "buffer_bytes", "warmup_calls"):
            if key in run:
                entry["peer_" + key] = run[key]
        if cudss is not None:
            try:
                entry["cudss"] = run_cudss(case, opts, cudss)
            except Unavailable as e:
                entry["cudss"] = {"skipped": str(e)}
            except Exception as e:  # a peer library's failure is reported, not fatal
                entry["cudss"] = {"error": f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"}
        results.append(entry)
        # One line per case as it finishes (the table follows at the end): a run cut short keeps these.
        ratio = f"{entry['ratio_peer_over_ours']:.1f}x" if entry["ratio_peer_over_ours"] else "-"
        ours_text = f"{ours:.3f}" if ours is not None else "-"
        print(f"case {case.label()}: peer {run['ms']['median']:.3f} ms, ours {ours_text} ms, "
              f"peer/ours {ratio}, max rel diff {max(diff_W, diff_W_O):.2g}", flush=True)
        if not ok:
            why = []
            if diff_W > opts.tolerance or diff_W_O > opts.tolerance:
                why.append(f"max rel diff W {diff_W:.3g}, W_O {diff_W_O:.3g} (tolerance {opts.tolerance:g})")
            if not factor_ok:
                why.append(f"the factor does not reproduce A (residual {residual:.3g} > {FACTOR_TOLERANCE:g})")
            print(f"FAILED {case.label()}: " + "; ".join(why))

    peer_name = "cpu-scipy ms" if opts.cpu else "cuSPARSE ms"
    ratio_name = "cpu/ours" if opts.cpu else "cuSP/ours"
    with_cudss = any("cudss" in r and "ms" in r["cudss"] for r in results)
    head = f"{'verts':>6} {'m':>4} {'ours ms':>9} {peer_name:>12} {ratio_name:>9} {'max rel diff':>12}"
    if with_cudss:
        head += f" {'cuDSS ms':>9} {'cuDSS diff':>10}"
    print(head)
    for r in results:
        ours = f"{r['ours_gpu_ms']:9.3f}" if r["ours_gpu_ms"] is not None else f"{'-':>9}"
        ratio = f"{r['ratio_peer_over_ours']:9.2f}" if r["ratio_peer_over_ours"] is not None else f"{'-':>9}"
        line = (f"{r['vertices']:>6} {r['m']:>4} {ours} {r['peer_ms']['median']:12.3f} {ratio} "
                f"{max(r['max_rel_diff_W'], r['max_rel_diff_W_O']):12.2e}")
        if with_cudss:
            c = r.get("cudss", {})
            line += f" {c['ms']['median']:9.3f} {c['max_rel_diff']:10.2e}" if "ms" in c else f" {'-':>9} {'-':>10}"
        print(line)
    for r in results:
        c = r.get("cudss", {})
        if "ms" in c and not c["within_tolerance"]:
            print(f"note: cuDSS on {r['case']} differs from the reference by {c['max_rel_diff']:.3g} "
                  f"(its own factorization; reported, not a failure of this script)")
        elif "skipped" in c or "error" in c:
            print(f"cuDSS on {r['case']}: {c.get('skipped') or c.get('error')}")
    ours_devices = sorted({str(r["ours_device"]) for r in results})
    print(f"ours: Vulkan gpu_ms from case.json, measured on {', '.join(ours_devices)}; peer path: {path} on {device}")
    print(f"all verified (max rel diff <= {opts.tolerance:g}, factor residual <= {FACTOR_TOLERANCE:g}): "
          f"{'yes' if all_ok else 'NO'}")

    if opts.out:
        report = {"path": path, "device": device, "tools": tools, "cudss": cudss_line, "tolerance": opts.tolerance,
                  "repeats": opts.repeats, "warmup": opts.warmup, "warmup_ms": opts.warmup_ms,
                  "all_verified": all_ok, "cases": results}
        with open(opts.out, "w") as f:
            json.dump(report, f, indent=2)
            f.write("\n")
    return 0 if all_ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
