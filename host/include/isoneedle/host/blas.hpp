#pragma once
/// The BLAS implementation serving this process (CHOLMOD's supernodal kernels call it) and
/// OpenBLAS's thread count. Also included by cholmod_factorization.hpp. docs/factorization.md "BLAS".
#include <string>

namespace isoneedle::host {

/// The BLAS implementation loaded in this process, found from the shared objects mapped
/// (dl_iterate_phdr, symlinks resolved) and the OpenBLAS/MKL entry points: "OpenBLAS",
/// "Intel MKL", "BLIS", "ATLAS", "reference BLAS" (Netlib, e.g. Debian's libblas3) or "unknown".
/// CHOLMOD's supernodal factorization is several times slower with the reference BLAS
/// (docs/design.md §5.3): the CLI warns when this does not return an optimized BLAS.
std::string blas_vendor();

/// True if blas_vendor() names an optimized implementation (OpenBLAS, MKL, BLIS, ATLAS).
bool blas_is_optimized();

/// Threads of OpenBLAS's own team (openblas_get_num_threads), or −1 when the BLAS in this
/// process is not OpenBLAS (no such control).
int blas_threads();
/// Sets OpenBLAS's team to `threads` (≥ 1, process-wide: openblas_set_num_threads) and returns
/// the previous count; −1 and nothing changed when the BLAS is not OpenBLAS. `isoneedle study`
/// sets 1 while it runs several simulations at once: threaded OpenBLAS called from several
/// threads at once contends for its thread team (docs/BENCHMARKS.md "Studies").
int set_blas_threads(int threads);

/// Makes sure the calling thread has OpenBLAS's working buffer before CHOLMOD's supernodal kernels
/// need it, or throws isoneedle::Error: OpenBLAS retries a failed allocation of that buffer
/// (128 MiB of address space per thread) forever, so a process under a tight `ulimit -v` hung
/// inside the factorization. Checks that the allocation can succeed, then has OpenBLAS take its
/// buffer now (a 1 × 1 dpotrf); once per thread, nothing to do for another BLAS.
void reserve_blas_buffer();

}  // namespace isoneedle::host
