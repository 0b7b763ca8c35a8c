#pragma once
/// A process-wide size-class cache behind SuiteSparse's allocator hooks
/// (SuiteSparse_config.{malloc,calloc,realloc,free}_func, SuiteSparse 5.x), so that CHOLMOD's
/// per-call temporaries (the permuted transpose of A in cholmod_factorize, the dense workspaces of
/// cholmod_solve2 when their shape changes, the work arrays) are served from blocks freed by
/// earlier calls once a step has been seen: after a warm-up, a numeric factorization and its
/// solves make no heap allocation (real-time hygiene, issue #8; docs/factorization.md
/// "Allocation-free steps"). CHOLMOD stays private: this header exposes standard types only.
#include <cstddef>

namespace isoneedle::host {

/// Counters of the pool since it was installed (all calls of all threads).
struct SuiteSparsePoolStatistics {
  bool installed = false;          ///< the pool serves SuiteSparse's allocations
  std::size_t requests = 0;        ///< malloc + calloc + growing realloc calls served by the pool
  std::size_t hits = 0;            ///< of which served from a cached block (no heap allocation)
  std::size_t misses = 0;          ///< of which forwarded to the previous (upstream) allocator
  std::size_t cached_blocks = 0;   ///< free blocks held for reuse now
  std::size_t cached_bytes = 0;    ///< their capacity, bytes
  std::size_t live_blocks = 0;     ///< pool blocks handed out and not yet freed
};

/// Installs the pool into SuiteSparse_config, once per process (idempotent, thread-safe; called by
/// every CholmodFactorization constructor, so CHOLMOD never runs without it in this library). The
/// allocator functions found in SuiteSparse_config at that moment become the upstream of the pool:
/// a request the cache cannot serve is forwarded to them, so an embedding program (or a test) that
/// installed its own hooks first still sees every real allocation.
///
/// Policy: a request of n bytes is rounded up to a power of two 2^c (c ≥ 5), and the block, with a
/// 16-byte header recording c, is taken from the free list of class c or else from upstream. free()
/// puts the block back on its list; nothing is returned to the system before
/// trim_suitesparse_memory_pool(). The cache therefore holds at most the peak of the concurrently
/// live blocks per class (capacity ≤ 2 n per block; the untouched tail of a large block is never
/// made resident by the kernel). calloc zeroes the n bytes asked for; realloc keeps the block when
/// the new size fits its class. Blocks above 1 GiB bypass the cache. A block allocated before the
/// installation (no pool header) is recognised and released by the upstream functions.
/// Thread safety: one mutex guards the free lists (CHOLMOD may allocate from OpenMP threads).
void install_suitesparse_memory_pool();

/// The pool's counters (installed = false before install_suitesparse_memory_pool()).
SuiteSparsePoolStatistics suitesparse_memory_pool_statistics();

/// Releases every cached free block to the upstream allocator (blocks in use are untouched).
/// The next steps will allocate again until the cache is warm. Returns the bytes released.
std::size_t trim_suitesparse_memory_pool();

}  // namespace isoneedle::host
